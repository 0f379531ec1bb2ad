"""Long runs without blow-up, drift or particle loss; and what each scene models.

    python -m benchmarks.longrun          # writes benchmarks/results/longrun.json

- 10 s of the L-box (lbox_coarse: 4 mm, 2 bars; at-rest stop off): particles kept, the largest
  speed and the levels H1, H2 over the last 5 s (a resting pile must not drift), safety-net use;
- 10 s of a resting column: a 0.1 m water column and a 0.1 m column of the Table 1 mix in a tank
  (4 mm): the largest speed, the mean particle displacement, the pressure error against
  rho g (y_s - y), the free-surface level;
- "no more than the scene needs": particles, mirror particles and wall segments per scene, and the
  same run in a larger domain (slump: floor twice as long; tank: walls three times as high), which
  must give the same result.
"""
import math
import sys

import numpy as np

from ._common import ROOT, machine, table, write


def _sim(cfg):
    from scc_taichi import scenes
    from scc_taichi.solver import ISPH

    return ISPH(cfg, scenes.build(cfg))


def lbox_10s():
    from scc_taichi import config, metrics
    from scc_taichi.solver import SolverError

    cfg = config.load(ROOT / "configs" / "lbox_coarse.json")
    sim = _sim(cfg)
    m = metrics.for_scene(cfg, sim.scene, sim)
    n0 = sim.state.n_fluid
    hist = []
    max_images = 0
    failure = ""
    try:
        while sim.t < 10.0:
            info = sim.step()
            max_images = max(max_images, info.n_images)
            if not hist or sim.t - hist[-1][0] >= 0.1:
                x = sim.state.fluid("x")
                h1, h2 = m.heights(x)
                hist.append((sim.t, info.max_speed, h1, h2, m.front(x)))
    except SolverError as e:
        failure = str(e)
    h = np.array(hist)
    late = h[h[:, 0] >= 5.0]
    return {"case": "L-box 10 s", "particles": n0, "particles_end": sim.state.n_fluid, "steps": sim.step_count,
            "t_s": sim.t, "max_speed_last_5s": float(late[:, 1].max()), "max_speed_end": float(h[-1, 1]),
            "H1_drift_last_5s_mm": float(1e3 * (late[:, 2].max() - late[:, 2].min())),
            "H2_drift_last_5s_mm": float(1e3 * (late[:, 3].max() - late[:, 3].min())),
            "front_drift_last_5s_mm": float(1e3 * (late[:, 4].max() - late[:, 4].min())),
            "wall_corrections": sim.wall_corrections, "max_mirror_particles": max_images,
            "walls": len(sim.scene.walls), "bars": len(sim.scene.circles), "failure": failure[:200]}


def column_10s(material, label):
    from scc_taichi import config
    from scc_taichi.solver import SolverError

    cfg = config.from_dict({"scene": {"type": "tank", "width": 0.1, "fluid_height": 0.1, "wall_height": 0.12},
                            "material": material, "numerics": {"dx": 0.004}})
    sim = _sim(cfg)
    x0 = sim.snapshot()
    order0 = np.argsort(x0["pid"])
    max_u = 0.0
    max_images = 0
    failure = ""
    try:
        while sim.t < 10.0:
            info = sim.step()
            max_u = max(max_u, info.max_speed) if sim.t > 1.0 else max_u
            max_images = max(max_images, info.n_images)
    except SolverError as e:
        failure = str(e)
    s = sim.snapshot()
    order = np.argsort(s["pid"])
    disp = np.linalg.norm(s["x"][order] - x0["x"][order0], axis=1)
    rho = material["density"]
    ys = s["x"][s["fs"].astype(bool), 1].mean()
    below = s["x"][:, 1] < ys - 1.5 * cfg.numerics.dx
    ex = rho * 9.81 * (ys - s["x"][below, 1])
    return {"case": f"resting column, {label}, 10 s", "particles": sim.state.n_fluid, "particles_end": sim.state.n_fluid,
            "steps": sim.step_count, "t_s": sim.t, "max_speed_after_1s": max_u,
            "max_speed_over_sqrt_gH": max_u / math.sqrt(9.81 * 0.1),
            "mean_displacement_mm": float(1e3 * disp.mean()), "max_displacement_mm": float(1e3 * disp.max()),
            "p_max_rel_err": float((np.abs(s["p"][below] - ex) / ex).max()),
            "surface_level_mm": float(1e3 * ys), "wall_corrections": sim.wall_corrections,
            "max_mirror_particles": max_images, "walls": len(sim.scene.walls), "failure": failure[:200]}


def domain_pairs():
    """The same run in the scene's domain and in a larger one."""
    from scc_taichi import app, config

    out = []
    for name, base, big, t_end in (
            ("slump 6 mm", "slump_coarse.json", ["scene.floor_half_length=1.7"], 20.0),
            ("tank 4 mm (Table 1 mix column)", "tank.json",
             ["scene.wall_height=0.36", "material.density=2380", "material.plastic_viscosity=48.4",
              "material.yield_stress=56.3"], 2.0)):
        res = []
        for extra in ([], big):
            mix = [e for e in big if e.startswith("material.")] if name.startswith("tank") else []
            cfg = config.load(ROOT / "configs" / base, ["run.render=false", "run.progress_interval=0",
                                                       f"run.t_end={t_end}", *mix, *extra])
            r = app.run(cfg, str(ROOT / "outputs" / "benchmarks"), log=lambda *a: None)
            res.append((cfg, r.summary, r.run_dir))
        (c0, s0, d0), (c1, s1, d1) = res
        row = {"case": name, "larger": " ".join(e for e in big if not e.startswith("material.")),
               "particles": s0["particles"], "walls": s0["walls"],
               "mirror_particles": s0["mirror_particles_last_step"],
               "mirror_particles_larger": s1["mirror_particles_last_step"],
               "wall_s": s0["wall_time_s"], "wall_s_larger": s1["wall_time_s"]}
        if "final_spread_m" in s0:
            row.update(result=s0["final_spread_m"], result_larger=s1["final_spread_m"], quantity="final spread [m]")
        else:
            import csv

            def last(d):
                with open(d / "timeseries.csv") as f:
                    return float(list(csv.DictReader(f))[-1]["max_speed"])
            row.update(result=last(d0), result_larger=last(d1), quantity="max speed at t_end [m/s]")
        row["relative_change"] = (row["result_larger"] - row["result"]) / row["result"] if row["result"] else 0.0
        out.append(row)
    return out


def main(argv=None):
    from scc_taichi import runtime

    runtime.init("cpu", "f32")
    rows = [lbox_10s(),
            column_10s({"density": 1000.0, "plastic_viscosity": 1e-3, "yield_stress": 0.0}, "water"),
            column_10s({"density": 2380.0, "plastic_viscosity": 48.4, "yield_stress": 56.3}, "Table 1 mix")]
    print(table(rows, ["case", "t_s", "failure", "particles", "particles_end", "steps", "max_speed_last_5s", "max_speed_after_1s",
                       "H1_drift_last_5s_mm", "H2_drift_last_5s_mm", "front_drift_last_5s_mm",
                       "mean_displacement_mm", "p_max_rel_err", "wall_corrections", "max_mirror_particles", "walls"]))
    dom = domain_pairs()
    print(table(dom, ["case", "larger", "particles", "walls", "mirror_particles", "mirror_particles_larger", "quantity",
                      "result", "result_larger", "relative_change", "wall_s", "wall_s_larger"]))
    print(f"written: {write('longrun', {'machine': machine(), 'long_runs': rows, 'domain': dom})}")


if __name__ == "__main__":
    main(sys.argv[1:])
