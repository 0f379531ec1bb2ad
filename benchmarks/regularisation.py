"""The regularisation: the final spread against mu_0 / mu_p (the Cross model's viscosity at rest,
method.md eq. (5)), and how fast the pile still spreads at its end.

    python -m benchmarks.regularisation             # writes benchmarks/results/regularisation.json
    python -m benchmarks.regularisation text mix    # only the cases whose label holds these words;
                                                    # their rows replace theirs in the file

Each run is one app run with frames off, to rest (its config's at-rest test) or t_end: the plane
slump (configs/slump.json) with the Table 1 mix at 4 and 2 mm and with the paper's text mix
(4 Pa s, 200 Pa) at 4 mm, and the axisymmetric slump flow (configs/slump_flow.json) at 2 mm, at
mu_0 / mu_p = 10^3 (the Table 1 mix's mu_0 from the mix, method.md eq. (5b)), 10^4 and 10^5
(10^5 at 4 mm only); and the text mix about its own mu_0 from the mix (1.5625e6 mu_p) at 1/4, 1
and 4 times it, and its 200 Pa at 10 and 30 Pa s with theirs; the text mix's cases three
realisations each (run.realisation 0-2: the spread's scatter from rounding-level start states,
against which the mu_0 dependence is judged). Per run: where it stopped, the
spread (SF) against the analytic value, and the spreading rate over its last 5 simulated seconds;
per case, the spread's change from one mu_0 to the next (of the realisations' means); per plane
pile at rest, its shape against the yield shape (:func:`pile_shape`).
"""
import csv
import json
import sys
import time
from pathlib import Path

from scc_taichi.rheology import mu0_of

from ._common import ROOT, machine, table, write

TEXT_MIX = ["material.plastic_viscosity=4", "material.yield_stress=200", "run.t_end=30"]
TEXT_MIX_MU0 = mu0_of(4.0, 200.0) / 4.0   # eq. (5b)'s mu_0 / mu_p for the text mix: 1.5625e6
# (label, config, overrides, mu_0 / mu_p values, realisations)
CASES = [("plane, Table 1, 4 mm", "slump.json", ["numerics.dx=0.004"], [1e3, 1e4, 1e5], 1),
         ("plane, text mix, 4 mm", "slump.json", ["numerics.dx=0.004", *TEXT_MIX], [1e3, 1e4, 1e5], 3),
         ("plane, text mix, 4 mm, about (5b)", "slump.json", ["numerics.dx=0.004", *TEXT_MIX],
          [TEXT_MIX_MU0 / 4, TEXT_MIX_MU0, 4 * TEXT_MIX_MU0], 3),
         # the text mix's yield stress at 2.5 and 7.5 times its viscosity, mu_0 from the mix (5b): the collapse's inertia
         ("plane, 10 Pa s / 200 Pa (text mix tau_y), 4 mm", "slump.json",
          ["numerics.dx=0.004", *TEXT_MIX, "material.plastic_viscosity=10"], [None], 3),
         ("plane, 30 Pa s / 200 Pa (text mix tau_y), 4 mm", "slump.json",
          ["numerics.dx=0.004", *TEXT_MIX, "material.plastic_viscosity=30"], [None], 3),
         ("slump flow, Table 1, 2 mm", "slump_flow.json", [], [1e3, 1e4], 1),
         ("plane, Table 1, 2 mm", "slump.json", [], [1e3, 1e4], 1)]
RATE_WINDOW = 5.0   # s


def pile_shape(run_dir: Path) -> dict:
    """The resting plane pile against the yield shape (method.md eq. (45)'s h^2 = 2 tau_y (R - |x|) /
    (rho g)): its peak height beside the yield shape's (columns every 2 dx, from the final
    checkpoint), and, the mean of both flanks of the summary's ``resting_pile`` (method.md eq. (46b)),
    the yield stress its flanks' surface implies (``flank_tau_y_Pa``, the thin-layer reading) and
    the floor stress it rests on (``flank_floor_Pa``, the floor's shear on it; ``flank_floor_row_Pa``,
    the floor row's Cross stress): a pile resting on the yield shape rests on ~tau_y, one carried
    past it by inertia rests below yield."""
    import numpy as np

    from scc_taichi.metrics import column_top

    cfg = json.loads((run_dir / "config.json").read_text())
    summary = json.loads((run_dir / "summary.json").read_text())
    analytic = summary["analytic_spread_2d_m"]  # eq. (45), 2 R
    x = np.load(run_dir / "checkpoint.npz")["x"]
    dx, tau_y, rho = cfg["numerics"]["dx"], cfg["material"]["yield_stress"], cfg["material"]["density"]
    g = abs(cfg["gravity"][1])
    edges = np.arange(x[:, 0].min(), x[:, 0].max() + 2 * dx, 2 * dx)
    h = np.array([column_top(x, a, b, dx) for a, b in zip(edges[:-1], edges[1:])])
    flanks = [f for f in (summary.get("resting_pile") or {}).values() if f]

    def mean(key):
        v = [f[key] for f in flanks if f[key] is not None]
        return float(np.mean(v)) if v else None

    return {"peak_m": float(h.max()), "peak_static_m": float(np.sqrt(tau_y * analytic / (rho * g))),
            "flank_tau_y_Pa": mean("thin_layer_Pa"), "flank_floor_Pa": mean("floor_Pa"),
            "flank_floor_row_Pa": mean("floor_row_Pa")}


def one(label, config, sets, ratio, realisation=0):
    """One run (benchmarks.slump_flow.one, VTK off) and its spreading rate from the run's time series."""
    from .slump_flow import one as run_one

    mu0 = [] if ratio is None else [f"material.mu0_ratio={ratio!r}"]  # None: mu_0 from the mix (5b)
    r = run_one(config, extra=["run.vtk_interval=0", *mu0, f"run.realisation={realisation}", *sets])
    if ratio is None:
        cfg = json.loads((Path(r["run_dir"]) / "config.json").read_text())
        ratio = cfg["derived"]["mu0"] / cfg["material"]["plastic_viscosity"]
    rows = list(csv.DictReader(open(Path(r["run_dir"]) / "timeseries.csv")))
    key = "diameter" if "SF_mm" in r else "spread"
    t = [float(row["time"]) for row in rows]
    d = [float(row[key]) for row in rows]
    rate = None  # over the last RATE_WINDOW s of a run at least 3 windows long (a short run's window is its collapse)
    if t[-1] >= 3 * RATE_WINDOW:
        k = next(i for i, ti in enumerate(t) if ti >= t[-1] - RATE_WINDOW)
        rate = 1e3 * (d[-1] - d[k]) / (t[-1] - t[k])
    spread = r["SF_mm"] / 1e3 if "SF_mm" in r else r["final_spread_m"]
    shape = pile_shape(Path(r["run_dir"])) if "SF_mm" not in r and r["status"] == "rest" else {}
    return {"case": label, "mu0_ratio": ratio, "realisation": realisation, "status": r["status"], "t_s": r["t_end_s"], "steps": r["steps"],
            "spread_m": spread, "difference": r["rel_diff"], "rate_mm_per_s": rate,
            "T500_s": r["T500_s"], "wall_corrections": r["wall_corrections"], "wall_s": r["wall_s"], **shape}


def main(argv=None):
    import numpy as np

    from scc_taichi import runtime

    from ._common import RESULTS

    words = list(argv or [])
    chosen = [c for c in CASES if all(w in c[0] for w in words)]
    if not chosen:
        sys.exit(f"no case's label holds {' '.join(words)!r}; cases: {'; '.join(c[0] for c in CASES)}")
    runtime.init("cpu", "f32")
    rows = []
    t0 = time.perf_counter()
    for label, config, sets, ratios, realisations in chosen:
        prev = None
        for ratio in ratios:
            runs = []
            for k in range(realisations):
                r = one(label, config, sets, ratio, k)
                runs.append(r)
                print(f"  {label}, mu_0 = {r['mu0_ratio']:g} mu_p, realisation {k}: {r['status']} at {r['t_s']:.1f} s, "
                      f"{r['spread_m']:.4f} m ({100 * r['difference']:+.1f} %), {r['rate_mm_per_s']} mm/s over the "
                      f"last {RATE_WINDOW:g} s, {r['wall_s']:.0f} s wall", flush=True)
            mean = float(np.mean([r["spread_m"] for r in runs]))
            for r in runs:
                r["spread_mean_m"] = mean
                r["spread_sd_m"] = float(np.std([q["spread_m"] for q in runs], ddof=1)) if len(runs) > 1 else None
                r["change_from_previous"] = mean / prev - 1.0 if prev else None
            prev = mean
            rows += runs
    print(table(rows, ["case", "mu0_ratio", "realisation", "status", "t_s", "steps", "spread_m", "difference",
                       "spread_mean_m", "spread_sd_m", "change_from_previous", "rate_mm_per_s", "T500_s",
                       "peak_m", "peak_static_m", "flank_tau_y_Pa", "flank_floor_Pa", "flank_floor_row_Pa", "wall_corrections",
                       "wall_s"]))
    path = RESULTS / "regularisation.json"
    if words and path.exists():  # keep the other cases' rows
        old = json.loads(path.read_text())
        kept = [r for r in old["rows"] if r["case"] not in {c[0] for c in chosen}]
        for r in kept:  # rows of one realisation
            r.setdefault("realisation", 0)
            r.setdefault("spread_mean_m", r["spread_m"])
            r.setdefault("spread_sd_m", None)
        order = [c[0] for c in CASES]
        rows = sorted(kept + rows, key=lambda r: order.index(r["case"]) if r["case"] in order else len(order))
    path = write("regularisation", {"machine": machine(), "rate_window_s": RATE_WINDOW, "rows": rows,
                                    "wall_s": time.perf_counter() - t0})
    print(f"written: {path}")


if __name__ == "__main__":
    main(sys.argv[1:])
