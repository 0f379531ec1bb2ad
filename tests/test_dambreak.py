"""The dam break (configs/dam_break.json, the classic SPH benchmark) against Martin & Moyce (1952)."""
import numpy as np
import pytest

from conftest import ROOT


@pytest.mark.slow
def test_dam_break_surge_front_reaches_the_wall_with_the_experiment():
    """dx = 5 mm (800 particles) to T = 3.5, the default scheme: no blow-up, the surge front moves
    back by more than a particle at most three times and by less than 5 particles (its tip breaking off), leads the experiment by 5-30 % at T = 0.8-2.5 (SPH fronts run ahead of Martin
    & Moyce's, whose gate took time to lift; 4 and 2 mm give the same curve, benchmarks.dambreak)
    and reaches the end wall (Z = 4) by T = 3.5, as the experiment's front does by T = 3.35."""
    from scc_taichi import config, metrics, scenes
    from scc_taichi.scenes.dam_break import MARTIN_MOYCE
    from scc_taichi.solver import ISPH

    cfg = config.load(ROOT / "configs" / "dam_break.json", ["numerics.dx=0.005"])
    scene = scenes.build(cfg)
    sim = ISPH(cfg, scene)
    mets = metrics.for_scene(cfg, scene, sim)
    a = cfg.scene.column_width
    T, Z = [], []
    while not T or T[-1] < 3.5:
        info = sim.step()
        row = mets.sample(sim.snapshot(), info)
        T.append(row["T_star"])
        Z.append(row["front_over_a"])
    T, Z = np.array(T), np.array(Z)
    # the surge's thin tip breaks off the body for a step (T = 1.58: 0.19 a) or for good (T = 1.68:
    # a 3.5 dx piece, gaps of more than 3 dx in the floor layer): at most a few such steps back, none
    # longer than the tip (5 dx), and the body's edge otherwise only advances
    back = -np.diff(Z) * a / cfg.numerics.dx
    assert np.count_nonzero(back > 1.0) <= 3 and back.max() < 5.0, back.max()
    for t_mm, z_mm in MARTIN_MOYCE[:4]:
        lead = np.interp(t_mm, T, Z) / z_mm - 1.0
        assert 0.05 < lead < 0.30, (t_mm, lead)
    assert Z[-1] >= 4.0 - 1.01 * cfg.numerics.dx / a


def test_dam_break_front_ignores_a_particle_thrown_ahead():
    """The front is the edge of the body of water on the floor: a droplet or a lone particle
    running ahead along the floor does not move it (it did, as the farthest particle, before)."""
    from scc_taichi import config, metrics, scenes

    cfg = config.load(ROOT / "configs" / "dam_break.json")
    scene = scenes.build(cfg)
    mets = metrics.for_scene(cfg, scene, None)
    x = scene.fluid
    edge = mets.front(x)
    assert abs(edge - (x[:, 0].max() + 0.5 * cfg.numerics.dx)) < 1e-9
    lone = np.vstack([x, [[0.3, 0.5 * cfg.numerics.dx]], [[0.25, 0.1]]])
    assert mets.front(lone) == edge
