"""The dam break against Martin & Moyce (1952): surge front Z = x/a against T = t sqrt(2 g / a).

    python -m benchmarks.dambreak        # writes benchmarks/results/dambreak.json

configs/dam_break.json (water, a = 0.1 m, column 2a, tank 4a, free-slip walls, the default scheme:
the stabilised pressure gradient (method.md eq. (22b)), negative pressure clamped, the surface-wave
bound (49)) at dx = 5, 4 and 2 mm to t_end = 0.3 s, and, at 4 mm, with the paper's symmetric
pressure gradient and with the paper's negative pressures kept: how far each gets, and the front against the experiment (Fig. 3, n^2 = 2,
a = 2.25 in; the values as digitised for PySPH's dam-break example). The mean |lead| over
T = 0.83-2.55 (the experiment's points before the front reaches the end wall) is the figure.
"""
import sys
import time

import numpy as np

from ._common import ROOT, machine, table, write

CASES = [("config, dx 5 mm", ["numerics.dx=0.005"]), ("config, dx 4 mm", []), ("config, dx 2 mm", ["numerics.dx=0.002"]),
         ("symmetric gradient (the paper's), dx 4 mm", ["numerics.pressure_gradient=symmetric"]),
         ("negative pressure kept (the paper's), dx 4 mm", ["numerics.negative_pressure=keep"])]


def run_case(label, sets):
    from scc_taichi import config, metrics, scenes
    from scc_taichi.scenes.dam_break import MARTIN_MOYCE
    from scc_taichi.solver import ISPH, SolverError

    cfg = config.load(ROOT / "configs" / "dam_break.json", sets)
    scene = scenes.build(cfg)
    sim = ISPH(cfg, scene)
    mets = metrics.for_scene(cfg, scene, sim)
    a = cfg.scene.column_width
    T, Z = [0.0], [mets.front(sim.snapshot()["x"]) / a]
    failure = ""
    t0 = time.perf_counter()
    try:
        while sim.t < cfg.run.t_end:
            info = sim.step()
            s = mets.sample(sim.snapshot(), info)
            T.append(s["T_star"])
            Z.append(s["front_over_a"])
    except SolverError as e:
        failure = str(e)[:200]
    wall = time.perf_counter() - t0
    row = {"case": label, "particles": sim.state.n_fluid, "steps": sim.step_count, "t_reached_s": sim.t,
           "T_reached": T[-1], "status": "failed" if failure else "t_end", "wall_s": wall,
           "wall_corrections": sim.wall_corrections, "failure": failure}
    for t_mm, z_mm in MARTIN_MOYCE:
        key = f"Z_at_T{t_mm:g}"
        if T[-1] >= t_mm:
            z = float(np.interp(t_mm, T, Z))
            row[key] = z
            row[f"lead_at_T{t_mm:g}"] = z / z_mm - 1.0
        else:
            row[key] = None
    wall_T = next((t for t, z in zip(T, Z) if z >= 4.0 - 1.01 * cfg.numerics.dx / a), None)
    row["T_front_at_wall"] = wall_T
    leads = [row.get(f"lead_at_T{t:g}") for t, _ in MARTIN_MOYCE if t <= 2.6]
    row["mean_abs_lead"] = float(np.mean(np.abs(leads))) if None not in leads else None
    return row


def main(argv=None):
    from scc_taichi import runtime
    from scc_taichi.scenes.dam_break import MARTIN_MOYCE

    runtime.init("cpu", "f32")
    rows = [run_case(label, sets) for label, sets in CASES]
    exp = {"case": "Martin & Moyce (1952)", **{f"Z_at_T{t:g}": z for t, z in MARTIN_MOYCE}, "T_front_at_wall": 3.345}
    cols = ["case", "particles", "status", "T_reached", "steps", "wall_s"] + \
        [f"Z_at_T{t:g}" for t, _ in MARTIN_MOYCE] + ["T_front_at_wall", "mean_abs_lead", "wall_corrections"]
    print(table(rows + [exp], cols))
    for r in rows:
        leads = [f"{100 * r[f'lead_at_T{t:g}']:+.1f} %" for t, _ in MARTIN_MOYCE if r.get(f"lead_at_T{t:g}") is not None]
        print(f"{r['case']}: front against the experiment at T = 0.83 ... 3.35: {', '.join(leads)}"
              + (f"; failed: {r['failure']}" if r["failure"] else ""))
    print(f"written: {write('dambreak', {'machine': machine(), 'martin_moyce': MARTIN_MOYCE, 'rows': rows})}")


if __name__ == "__main__":
    main(sys.argv[1:])
