"""The axisymmetric slump-flow test (configs/slump_flow.json): the diameter SF against Roussel &
Coussot's 590 mm per particle size, T500, and the wall time beside the plane section's.

    python -m benchmarks.slump_flow series [dx_mm ...]   # default 6 4 3 2; writes results/slump_flow_series.{json,png}
    python -m benchmarks.slump_flow speed                # the plane default, then the axisymmetric default, in
                                                         # one process: steps, wall time, SF history; results/slump_flow_speed.json

Both modes run without frames (``run.render=false``): the figures are the solver's.
"""
import csv
import sys

from ._common import RESULTS, ROOT, machine, table, write


def one(config: str, dx_mm: float | None = None, extra=()):
    from scc_taichi import app, config as cfgmod

    sets = ["run.render=false", "run.progress_interval=0", *extra]
    if dx_mm is not None:
        sets.append(f"numerics.dx={dx_mm / 1000}")
    cfg = cfgmod.load(ROOT / "configs" / config, sets)
    res = app.run(cfg, str(ROOT / "outputs" / "benchmarks"), log=lambda *a: None)
    s = res.summary
    row = {"config": config, "dx_mm": 1000 * cfg.numerics.dx, "particles": s["particles"], "status": s["status"],
           "t_end_s": s["time_s"], "steps": s["steps"], "wall_s": s["wall_time_s"],
           "max_neighbours": s.get("max_neighbours"), "wall_corrections": s["wall_corrections"],
           "run_dir": str(res.run_dir)}
    if "SF_mm" in s:
        row.update(SF_mm=s["SF_mm"], analytic_mm=1000 * s["analytic_diameter_m"],
                   rel_diff=s["diameter_relative_difference"], T500_s=s["T500_s"],
                   classes=f"{s['slump_flow_class']} {s['viscosity_class']}")
        rows = list(csv.DictReader(open(res.run_dir / "timeseries.csv")))
        row["history"] = [[round(float(r["time"]), 3), round(1000 * float(r["diameter"]), 1)]
                          for r in rows[:: max(1, len(rows) // 60)]]
    else:
        row.update(final_spread_m=s["final_spread_m"], rel_diff=s["spread_relative_difference"], T500_s=s["T500_s"])
    return row


def plot(rows, path):
    from scc_taichi.metrics import figure, save_figure

    fig, ax = figure((7, 4))
    for r in rows:
        t, d = zip(*r["history"])
        ax.plot(t, d, lw=1.5, label=f"{r['dx_mm']:g} mm: SF {r['SF_mm']:.0f} mm ({100 * r['rel_diff']:+.1f} %)")
    ax.axhline(rows[0]["analytic_mm"], color="k", ls="--", lw=1, label=f"Roussel & Coussot {rows[0]['analytic_mm']:.0f} mm")
    ax.axhline(500, color="0.5", ls=":", lw=1, label="500 mm (T500)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("spread diameter [mm]")
    ax.set_xlim(0, max(r["t_end_s"] for r in rows))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    return save_figure(fig, path)


COLS = ["config", "dx_mm", "particles", "status", "t_end_s", "steps", "wall_s", "max_neighbours", "SF_mm",
        "rel_diff", "T500_s", "classes", "final_spread_m", "wall_corrections"]


def main(argv):
    from scc_taichi import runtime

    runtime.init("cpu", "f32")
    mode = argv[0] if argv else "series"
    if mode == "series":
        dxs = [float(a) for a in argv[1:]] or [6.0, 4.0, 3.0, 2.0]
        rows = [one("slump_flow.json", d) for d in dxs]
        print(table(rows, COLS))
        print(f"written: {write('slump_flow_series', {'machine': machine(), 'rows': rows})}")
        print(f"written: {plot(rows, RESULTS / 'slump_flow_series.png')}")
    elif mode == "speed":
        rows = [one("slump.json"), one("slump_flow.json")]
        print(table(rows, COLS))
        print(f"written: {write('slump_flow_speed', {'machine': machine(), 'rows': rows})}")
    else:
        raise SystemExit(f"unknown mode {mode!r}: series or speed")


if __name__ == "__main__":
    main(sys.argv[1:])
