"""The default scheme where methods fail: the projection's spectrum (method.md eq. (22b)), thin
liquids at rest (the surface-wave bound (49)) and steps made smaller."""
import math

import numpy as np
import pytest

from conftest import TABLE1, WATER, fresh_taichi, make_config
from scc_taichi import scenes
from scc_taichi.solver import ISPH, SolverError

TANK = {"type": "tank", "width": 0.1, "fluid_height": 0.1, "wall_height": 0.12}


def _sim(material=WATER, **numerics):
    fresh_taichi()
    cfg = make_config(TANK, material, {"dx": 0.004, **numerics})
    return ISPH(cfg, scenes.build(cfg))


def _max_speed_over(sim, t_end):
    """The largest particle speed over the second half of [t, t_end]; a failure is returned as its message."""
    late, t_half = 0.0, 0.5 * (sim.t + t_end)
    try:
        while sim.t < t_end - 1e-12:
            info = sim.step()
            if sim.t >= t_half:
                late = max(late, info.max_speed)
    except SolverError as e:
        return str(e)
    return late


@pytest.mark.parametrize("jitter", [0.0, 0.15])
def test_the_stabilised_projection_grows_no_mode(jitter):
    """K = -A^-1 D G of the resting water column (25 x 25 particles, free-surface rows Dirichlet):
    with (22b) every eigenvalue lies in [0, 2) (no mode grows, whatever dt), also with the particles
    jittered by 0.15 dx; the corrected gradient has eigenvalues below 0 on the layer under the
    surface (measured -0.0064 / -0.019), which the incremental step grows by 1 + sqrt(-lambda)."""
    from benchmarks.projection_modes import operators

    sim = _sim()
    if jitter:
        x = sim.state.x.to_numpy()
        nf = sim.state.n_fluid
        x[:nf] += jitter * 0.004 * np.random.default_rng(1).standard_normal((nf, 2))
        sim.state.x.from_numpy(x)
    lam = {}
    for grad in ("stabilised", "corrected"):
        D, G, A, fs = operators(sim, grad)
        Ii = ~fs
        K = -np.linalg.solve(A[np.ix_(Ii, Ii)], D[Ii]) @ G[:, Ii]
        lam[grad] = np.linalg.eigvals(K)
    assert lam["stabilised"].real.min() > -1e-4, lam["stabilised"].real.min()   # measured >= 0 (1e-7 rounding)
    assert lam["stabilised"].real.max() < 1.3, lam["stabilised"].real.max()      # measured 1.05 / 1.11
    assert lam["corrected"].real.min() < -3e-3                                   # the defect it mends


def test_the_stabilised_gradient_is_exact_for_a_linear_pressure():
    """(22b) adds nothing to a linear field: grad p / rho of p = a + b.x (images included) is
    b / rho at every particle, the top layers (truncated support) included, to rounding."""
    sim = _sim()
    sim.find_neighbours()
    nf = sim.state.n_fluid
    x = sim.state.x.to_numpy()[: nf + sim.state.n_img[None]]
    b = np.array([300.0, -9810.0])
    p = sim.state.p.to_numpy()
    p[: len(x)] = 500.0 + x @ b
    sim.state.p.from_numpy(p)
    sim.p_old.from_numpy(np.zeros_like(p))
    sim.pressure_acceleration()
    acc = sim.acc.to_numpy()
    err = np.abs(acc[:nf] - b / sim.rho).max() / (np.linalg.norm(b) / sim.rho)
    assert err < 1e-4, err


def test_the_surface_wave_bound_only_binds_thin_liquids():
    """nu_c = sqrt(g) (h_0 / pi)^(3/2) (1.9e-4 m^2/s at 4 mm): water and 0.05 Pa s take the bound
    (0.44 ms at 4 mm, the first step's too), 0.5 Pa s and every SCC mix (the text mix's 4 Pa s
    included) do not. (Water at rest under it: test_isph.test_hydrostatic_tank_after_one_second.)"""
    water = _sim()
    assert water.wave_dt == pytest.approx(0.02 * math.sqrt(water.h0 / 9.81), rel=1e-6)
    assert water.dt == water.wave_dt
    assert _sim(dict(WATER, plastic_viscosity=0.05)).wave_dt < 1e-3
    assert math.isinf(_sim(dict(WATER, plastic_viscosity=0.5)).wave_dt)
    assert math.isinf(_sim(dict(TABLE1, plastic_viscosity=4.0, yield_stress=200.0)).wave_dt)


@pytest.mark.slow
def test_a_smaller_step_does_not_blow_up_water():
    """The defect of the corrected gradient: a fixed dt of 0.25 ms (a quarter of the bound) blows
    the resting column up within 0.3 s (the mode grows per step); the default scheme holds it."""
    fixed = {"dt_fixed": 2.5e-4}
    late = _max_speed_over(_sim(**fixed), 0.3)
    assert not isinstance(late, str), late
    assert late < 1e-4 * math.sqrt(9.81 * 0.1), late
    bad = _max_speed_over(_sim(pressure_gradient="corrected", **fixed), 0.3)
    assert isinstance(bad, str) or bad > 1e-2, bad


def test_the_solver_kernel_is_the_operator_whose_spectrum_is_tested():
    """The solver's gradient of a rough pressure field (random, images carrying their source's
    value) equals G p of the matrices above, so the spectrum test speaks for the kernel."""
    from benchmarks.projection_modes import operators

    sim = _sim()
    D, G, A, fs = operators(sim, "stabilised")  # leaves the neighbour table at the current positions
    nf = sim.state.n_fluid
    q = np.random.default_rng(2).uniform(0.0, 1000.0, nf)
    p = sim.state.p.to_numpy()
    src = sim.state.src.to_numpy()
    n_all = nf + sim.state.n_img[None]
    p[:nf] = q
    p[nf:n_all] = q[src[nf:n_all]]
    sim.state.p.from_numpy(p)
    sim.p_old.from_numpy(np.zeros_like(p))
    sim.pressure_acceleration()
    acc = sim.acc.to_numpy()[:nf].reshape(-1)
    ref = G @ q
    assert np.abs(acc - ref).max() < 1e-4 * np.abs(ref).max()


def test_the_incremental_step_is_stable_up_to_lambda_four_thirds():
    """Eq. (22c) against the step itself: one mode of K = lam (a 1 x 1 system), the incremental
    map (u, s) -> (u', s') iterated; it grows exactly where growth() says, past lam = 4/3."""
    from benchmarks.projection_modes import growth

    for lam in (0.5, 1.0, 1.3, 1.36, 1.9, -0.02):
        # D = 1, G = -lam, A = 1 (K = -A^-1 D G = lam): u* = u - G s, ds = -A^-1 D u*, u' = u* - G ds
        u, s = 1.0, 0.0
        for _ in range(400):
            us = u + lam * s
            ds = -us
            u, s = us + lam * ds, s + ds
        rate = (abs(u) + abs(s)) ** (1 / 400)
        assert rate == pytest.approx(growth(lam), rel=0.02, abs=0.02), lam
        assert (rate > 1.0) == (lam > 4 / 3 or lam < 0), lam
    assert growth(1.9, incremental=False) < 1 < growth(1.9)


@pytest.mark.parametrize("t_start", [0.3, 0.6])
def test_a_smaller_step_does_not_blow_up_the_slump(t_start):
    """configs/slump.json at 6 mm, slumping under the rising cone at t = 0.3 s (spreading at 0.6 s),
    then 150 steps of the fixed dt = 4^-7 dt_CFL (4e-8 s: the flow barely moves): the largest speed
    stays near the slump's 0.6 m/s. A mode that grows per step shows here and not at the adaptive
    dt; the corner images across the no-slip floor and the free-slip cone taking the no-slip corner
    rule (16) while the floor's images took (16b) grew one 4 % a step from 0.3 s (18 m/s after 86
    steps); without the shift's close-pair push (43) one grew from 0.6 s on particles 0.28-0.45 dx
    apart near the floor (23.5 m/s after 150 steps)."""
    from conftest import ROOT
    from scc_taichi import config

    fresh_taichi()
    cfg = config.load(ROOT / "configs" / "slump.json", ["numerics.dx=0.006", "numerics.dt_min=1e-12"])
    sim = ISPH(cfg, scenes.build(cfg))
    while sim.t < t_start:
        sim.step()
    dt_cfl = cfg.numerics.cfl * sim.h0 / math.sqrt(9.81 * cfg.scene.height)
    dt = 4.0 ** -7 * dt_cfl
    sim.next_dt = lambda *a: dt
    speeds = [sim.step().max_speed for _ in range(150)]
    assert max(speeds) < 1.0, (max(speeds), int(np.argmax(speeds)))


def test_the_thin_liquid_sheet_keeps_no_clump():
    """configs/slump.json at 4 mm with the 4 Pa s liquid (tau_y = 0, a 2 m floor): the sheet that
    leaves the cone has near-zero pressure, where grad W -> 0 lets particles merge; the shift's
    close-pair push (method.md eq. (43)) keeps every pair at least 0.3 dx apart (measured 0.39 dx at
    t = 0.3 s; without the push 87 particles had a neighbour within 0.3 dx, the closest 3e-4 dx),
    and the run goes on past 0.51 s, where a particle beside such a clump was thrown out of the
    domain, at speeds below 2 sqrt(2 g H) (the collapse's free-fall speed, twice)."""
    from scipy.spatial import cKDTree

    from conftest import ROOT
    from scc_taichi import config

    fresh_taichi()
    cfg = config.load(ROOT / "configs" / "slump.json", ["numerics.dx=0.004", "material.plastic_viscosity=4",
                                                         "material.yield_stress=0", "scene.floor_half_length=2.0"])
    sim = ISPH(cfg, scenes.build(cfg))
    while sim.t < 0.3:
        sim.step()
    x = sim.state.x.to_numpy()[: sim.state.n_fluid]
    d, _ = cKDTree(x).query(x, 2)
    assert d[:, 1].min() > 0.3 * sim.dx, (d[:, 1].min() / sim.dx, int((d[:, 1] < 0.3 * sim.dx).sum()))
    speeds = []
    while sim.t < 0.7:
        speeds.append(sim.step().max_speed)
    assert max(speeds) < 2.0 * math.sqrt(2.0 * 9.81 * cfg.scene.height), max(speeds)
