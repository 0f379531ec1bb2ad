"""The regularisation: the final spread against mu_0 / mu_p (the Cross model's viscosity at rest,
method.md eq. (5)), and how fast the pile still spreads at its end.

    python -m benchmarks.regularisation      # writes benchmarks/results/regularisation.json

Each case is one run of the app with frames off, to rest (its config's at-rest test) or t_end:
the plane slump (configs/slump.json) with the Table 1 mix at 4 and 2 mm and with the paper's
text mix (4 Pa s, 200 Pa) at 4 mm, and the axisymmetric slump flow (configs/slump_flow.json) at
2 mm, at mu_0 / mu_p = 10^3 (the default), 10^4 and 10^5 (10^5 at 4 mm only). Per run: where it
stopped, the spread (SF) against the analytic value, and the spreading rate over its last 5
simulated seconds; per case, the spread's change from one mu_0 to the next.
"""
import csv
import sys
import time
from pathlib import Path

from ._common import ROOT, machine, table, write

TEXT_MIX = ["material.plastic_viscosity=4", "material.yield_stress=200", "run.t_end=30"]
CASES = [("plane, Table 1, 4 mm", "slump.json", ["numerics.dx=0.004"], [1e3, 1e4, 1e5]),
         ("plane, text mix, 4 mm", "slump.json", ["numerics.dx=0.004", *TEXT_MIX], [1e3, 1e4, 1e5]),
         ("slump flow, Table 1, 2 mm", "slump_flow.json", [], [1e3, 1e4]),
         ("plane, Table 1, 2 mm", "slump.json", [], [1e3, 1e4])]
RATE_WINDOW = 5.0   # s


def one(label, config, sets, ratio):
    """One run (benchmarks.slump_flow.one, VTK off) and its spreading rate from the run's time series."""
    from .slump_flow import one as run_one

    r = run_one(config, extra=["run.vtk_interval=0", f"material.mu0_ratio={ratio:g}", *sets])
    rows = list(csv.DictReader(open(Path(r["run_dir"]) / "timeseries.csv")))
    key = "diameter" if "SF_mm" in r else "spread"
    t = [float(row["time"]) for row in rows]
    d = [float(row[key]) for row in rows]
    rate = None  # over the last RATE_WINDOW s of a run at least 3 windows long (a short run's window is its collapse)
    if t[-1] >= 3 * RATE_WINDOW:
        k = next(i for i, ti in enumerate(t) if ti >= t[-1] - RATE_WINDOW)
        rate = 1e3 * (d[-1] - d[k]) / (t[-1] - t[k])
    spread = r["SF_mm"] / 1e3 if "SF_mm" in r else r["final_spread_m"]
    return {"case": label, "mu0_ratio": ratio, "status": r["status"], "t_s": r["t_end_s"], "steps": r["steps"],
            "spread_m": spread, "difference": r["rel_diff"], "rate_mm_per_s": rate,
            "T500_s": r["T500_s"], "wall_corrections": r["wall_corrections"], "wall_s": r["wall_s"]}


def main(argv=None):
    from scc_taichi import runtime

    runtime.init("cpu", "f32")
    rows = []
    t0 = time.perf_counter()
    for label, config, sets, ratios in CASES:
        case = []
        for ratio in ratios:
            r = one(label, config, sets, ratio)
            r["change_from_previous"] = (r["spread_m"] / case[-1]["spread_m"] - 1.0) if case else None
            case.append(r)
            print(f"  {label}, mu_0 = {ratio:g} mu_p: {r['status']} at {r['t_s']:.1f} s, {r['spread_m']:.4f} m "
                  f"({100 * r['difference']:+.1f} %), {r['rate_mm_per_s']} mm/s over the last {RATE_WINDOW:g} s, "
                  f"{r['wall_s']:.0f} s wall", flush=True)
        rows += case
    print(table(rows, ["case", "mu0_ratio", "status", "t_s", "steps", "spread_m", "difference", "change_from_previous",
                       "rate_mm_per_s", "T500_s", "wall_corrections", "wall_s"]))
    path = write("regularisation", {"machine": machine(), "rate_window_s": RATE_WINDOW, "rows": rows,
                                    "wall_s": time.perf_counter() - t0})
    print(f"written: {path}")


if __name__ == "__main__":
    main(sys.argv[1:])
