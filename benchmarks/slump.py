"""Slump-flow accuracy and wall time at several particle sizes.

    python -m benchmarks.slump [dx_mm ...]     # default 8 6 4; writes benchmarks/results/slump.json
"""
import sys

from ._common import machine, table, write


def one(dx_mm, extra=()):
    from scc_taichi import app, config
    from ._common import ROOT

    cfg = config.load(ROOT / "configs" / "slump.json",
                      [f"numerics.dx={dx_mm / 1000}", "run.render=false", "run.progress_interval=0",
                       "run.t_end=20", *extra])
    res = app.run(cfg, str(ROOT / "outputs" / "benchmarks"), log=lambda *a: None)
    s = res.summary
    return {"dx_mm": dx_mm, "particles": s["particles"], "status": s["status"], "t_rest_s": s["time_s"],
            "steps": s["steps"], "wall_s": s["wall_time_s"], "final_spread_m": s["final_spread_m"],
            "analytic_m": s["analytic_spread_2d_m"], "rel_diff": s["spread_relative_difference"],
            "T500_s": s["T500_s"], "wall_corrections": s["wall_corrections"], "run_dir": str(res.run_dir)}


def main(argv):
    from scc_taichi import runtime

    runtime.init("cpu", "f32")
    dxs = [float(a) for a in argv] or [8.0, 6.0, 4.0]
    rows = [one(d) for d in dxs]
    print(table(rows, ["dx_mm", "particles", "status", "t_rest_s", "steps", "wall_s", "final_spread_m",
                       "analytic_m", "rel_diff", "T500_s", "wall_corrections"]))
    print(f"written: {write('slump', {'machine': machine(), 'rows': rows})}")


if __name__ == "__main__":
    main(sys.argv[1:])
