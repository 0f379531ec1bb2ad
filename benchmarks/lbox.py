"""L-box: passing ratio, T200/T400 and wall time for the bar variants and mixes.

    python -m benchmarks.lbox [config ...]   # default: lbox_coarse with 0, 2 and 3 bars;
                                             # writes benchmarks/results/lbox.json
"""
import sys

from ._common import machine, table, write

CASES = {
    "0 bars": ["scene.bars=0"],
    "2 bars": ["scene.bars=2"],
    "3 bars": ["scene.bars=3"],
}


def one(label, sets, base="lbox_coarse"):
    from scc_taichi import app, config

    from ._common import ROOT

    cfg = config.load(ROOT / "configs" / f"{base}.json",
                      ["run.render=false", "run.vtk_interval=0", "run.progress_interval=0", "run.t_end=20", *sets])
    res = app.run(cfg, str(ROOT / "outputs" / "benchmarks"), log=lambda *a: None)
    s = res.summary
    return {"case": label, "config": base, "dx_mm": cfg.numerics.dx * 1e3, "particles": s["particles"],
            "status": s["status"], "t_end_s": s["time_s"], "steps": s["steps"], "wall_s": s["wall_time_s"],
            "H1_m": s["H1_m"], "H2_m": s["H2_m"], "PL": s["passing_ratio_PL"], "T200_s": s["T200_s"],
            "T400_s": s["T400_s"], "reached_end_s": s["reached_end_s"],
            "apparent_tau_y_Pa": s["apparent_yield_stress_Pa"], "tau_y_Pa": cfg.material.yield_stress,
            "wall_corrections": s["wall_corrections"], "message": s["message"], "run_dir": str(res.run_dir)}


def main(argv):
    from scc_taichi import runtime

    runtime.init("cpu", "f32")
    rows = [one(k, v) for k, v in CASES.items()]
    print(table(rows, ["case", "dx_mm", "particles", "status", "t_end_s", "steps", "wall_s", "H1_m", "H2_m", "PL",
                       "T200_s", "T400_s", "apparent_tau_y_Pa", "wall_corrections"]))
    print(f"written: {write('lbox', {'machine': machine(), 'rows': rows})}")


if __name__ == "__main__":
    main(sys.argv[1:])
