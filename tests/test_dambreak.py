"""The dam break (configs/dam_break.json, the classic SPH benchmark) against Martin & Moyce (1952)."""
import math

import numpy as np

from conftest import ROOT

# Martin & Moyce (1952), Fig. 3, n^2 = 2, a = 2.25 in: (T = t sqrt(2 g / a), Z = front / a)
MARTIN_MOYCE = [(0.832, 1.217), (1.219, 1.474), (1.997, 2.292), (2.547, 2.995), (3.345, 4.134)]


def test_dam_break_surge_front_reaches_the_wall_with_the_experiment():
    """dx = 5 mm (800 particles) to T = 3.5: no blow-up, the surge front never moves back by more
    than a particle, leads the experiment by 5-30 % at T = 0.8-2.5 (SPH fronts run ahead of Martin
    & Moyce's, whose gate took time to lift; 4 and 2 mm give the same curve, benchmarks.dambreak)
    and reaches the end wall (Z = 4) by T = 3.5, as the experiment's front does by T = 3.35."""
    from scc_taichi import config, metrics, scenes
    from scc_taichi.solver import ISPH

    cfg = config.load(ROOT / "configs" / "dam_break.json", ["numerics.dx=0.005"])
    scene = scenes.build(cfg)
    sim = ISPH(cfg, scene)
    mets = metrics.for_scene(cfg, scene, sim)
    a = cfg.scene.column_width
    tscale = math.sqrt(2 * 9.81 / a)
    T, Z = [], []
    while sim.t * tscale < 3.5:
        sim.step()
        T.append(sim.t * tscale)
        Z.append(mets.front(sim.snapshot()["x"]) / a)
    T, Z = np.array(T), np.array(Z)
    assert np.all(np.diff(Z) > -cfg.numerics.dx / a - 1e-9)
    for t_mm, z_mm in MARTIN_MOYCE[:4]:
        lead = np.interp(t_mm, T, Z) / z_mm - 1.0
        assert 0.05 < lead < 0.30, (t_mm, lead)
    assert Z[-1] >= 4.0 - 1.01 * cfg.numerics.dx / a
