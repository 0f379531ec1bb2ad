"""The ISPH core against exact solutions: PPE operator and CG, hydrostatic tank, Bingham plates."""
import math

import numpy as np
import pytest

from conftest import TABLE1, WATER, assert_plug_and_shear_layer, cross_shear_flow, fresh_taichi, make_config
from scc_taichi import scenes
from scc_taichi.solver import ISPH


def _sim(cfg, cold=False):
    """A simulator in a fresh Taichi runtime: an earlier one's fields are no longer readable."""
    fresh_taichi()
    sc = scenes.build(cfg)
    if cold:
        sc.pressure = None
    return ISPH(cfg, sc)


def _prepare(sim):
    """Images, neighbours and the PPE coefficients at the initial configuration."""
    sim.find_neighbours()
    sim.assemble_ppe(1e-3)


def _run(sim, t_end, check=None):
    n0 = sim.state.n_fluid
    while sim.t < t_end - 1e-12:
        sim.step()
        if check is not None:
            check(sim)
    assert sim.state.n_fluid == n0
    return sim.snapshot()


# ---------------------------------------------------------------------------------- PPE
def test_blended_free_surface_rows():
    """numerics.free_surface_blend: a PPE row with surface weight theta in (0, 1) keeps its
    couplings and gets theta / (1 - theta) times its weight sum added to its diagonal (compacted
    D_i = sum_k w_ik / (1 - theta)); rows with theta >= 0.999 are Dirichlet, those with theta = 0
    plain; on a jittered tank some rows lie in between."""
    cfg = make_config({"type": "tank", "width": 0.1, "fluid_height": 0.06}, dict(TABLE1, mu0_ratio=1000.0),
                      {"dx": 0.004, "free_surface_blend": 0.3})
    sim = _sim(cfg)
    rng = np.random.default_rng(5)
    x = sim.state.x.to_numpy()
    nf = sim.state.n_fluid
    x[:nf] += rng.uniform(-0.12, 0.12, (nf, 2)).astype(np.float32) * 0.004
    sim.state.x.from_numpy(x)
    _prepare(sim)
    theta = sim.nbrs.theta.to_numpy()
    fixed = sim.cg_p.op.fixed.to_numpy()
    np.testing.assert_array_equal(fixed, (theta >= 0.999).astype(np.int32))
    part = (theta > 0) & (theta < 0.999)
    assert part.sum() >= 10 and fixed.sum() >= 2
    sim.cg_p.prepare(0.0, False, "ssor", 1.5)
    D = sim.cg_p.op.D.to_numpy().reshape(nf, -1)[:, 0]
    nn = sim.nbrs.nn.to_numpy()
    w = sim.cg_p.op.w.to_numpy()
    nbr = sim.nbrs.nbr.to_numpy()
    src = sim.state.src.to_numpy()
    ws = np.array([w[i, : nn[i]].sum() for i in range(nf)])
    # a row's own mirror images (p = p_i + cp) leave its diagonal
    own = np.array([w[i, : nn[i]][src[nbr[i, : nn[i]]] == i].sum() for i in range(nf)])
    np.testing.assert_allclose(D[part], ws[part] / (1.0 - theta[part]) - own[part], rtol=2e-5)
    plain = theta == 0
    np.testing.assert_allclose(D[plain], ws[plain] - own[plain], rtol=2e-5)


def test_ppe_operator_is_the_laplacian():
    """(M p)_i = -div((1/rho) grad p)_i: for p = x^2 + y^2 that is -4/rho away from the boundary."""
    cfg = make_config({"type": "tank", "width": 0.1, "fluid_height": 0.1}, WATER, {"dx": 0.004})
    sim = _sim(cfg)
    _prepare(sim)
    x = sim.state.x.to_numpy()
    p = (x[:, 0] ** 2 + x[:, 1] ** 2)
    sim.state.p.from_numpy(p.astype(np.float32))
    cg = sim.cg_p
    cg.x.from_numpy(p[: cg.n, None].astype(np.float32))
    cg.op.fixed.fill(0)
    cg.op.apply_to(cg.x, cg.b, 0.0, False)
    # images carry p_src, not p at their own position: use interior rows only (whole support in fluid)
    xf = x[: cg.n]
    R = sim.R
    inner = (xf[:, 0] > R) & (xf[:, 0] < 0.1 - R) & (xf[:, 1] > R) & (xf[:, 1] < 0.1 - R)
    Mp = cg.b.to_numpy()[inner, 0]
    assert inner.sum() > 100
    np.testing.assert_allclose(Mp, -4.0 / 1000.0, rtol=0.02)


def _floor_divergence(wall_velocity, field):
    """div u of the PPE's floor rows (the solver's own assembly, eq. (16b)) for a velocity field
    of the fluid particles, in a tank of water without gravity."""
    cfg = make_config({"type": "tank", "width": 0.1, "fluid_height": 0.06}, WATER,
                      {"dx": 0.004, "wall_velocity": wall_velocity, "viscous": "explicit"}, gravity=[0.0, 0.0])
    sim = _sim(cfg)
    sim.find_neighbours()
    nf, dt = sim.state.n_fluid, 1e-3
    x = sim.state.x.to_numpy()

    def rhs(u_fluid):
        u = np.zeros_like(x)
        u[:nf] = u_fluid
        sim.state.u.from_numpy(u.astype(np.float32))
        sim.state.p.fill(0.0)
        sim._velocity_ppe(dt, 0.0, True)
        return sim.cg_p.b.to_numpy()[:nf, 0]

    xf = x[:nf]
    div = -dt * (rhs(field(xf)) - rhs(np.zeros((nf, 2))))
    floor = (xf[:, 1] < sim.R) & (xf[:, 0] > sim.R) & (xf[:, 0] < 0.1 - sim.R)
    assert floor.sum() >= 20
    return div[floor], sim.R


@pytest.mark.parametrize("wall_velocity", ["no_slip", "paper"])
def test_divergence_extends_the_flow_through_the_wall(wall_velocity):
    """eq. (16b): the PPE's divergence extends each source's velocity linearly to its image (its
    fluid-only gradient (16c)), the normal part mirrored. A stagnation flow on the floor whose first
    layer slips, u = (a (x - x_c), -a y) (as a fast thin jet's), is divergence-free; the floor rows read
    it so to 1e-6 a (the no-slip rule's odd extension: 0.53 a of compression). A resolved no-slip
    flow, u = a (x - x_c) y / H, v = -a y^2 / (2 H), within 10 % of its largest rate a R / H (0.07: v's
    curvature, which the mirrored normal part does not extend; the no-slip rule gives the same)."""
    a, H, xc = 2.0, 0.02, 0.05
    slip, _ = _floor_divergence(wall_velocity, lambda x: np.stack([a * (x[:, 0] - xc), -a * x[:, 1]], axis=1))
    assert np.abs(slip).max() < 1e-3 * a, np.abs(slip).max() / a
    stuck, R = _floor_divergence(wall_velocity, lambda x: np.stack([a * (x[:, 0] - xc) * x[:, 1] / H,
                                                                 -a * x[:, 1] ** 2 / (2 * H)], axis=1))
    assert np.abs(stuck).max() < 0.1 * a * R / H, np.abs(stuck).max() / (a * R / H)


def _manufactured(sim):
    """b = M p for a smooth pressure that is 0 on the free surface; returns that pressure."""
    cg = sim.cg_p
    fs = sim.state.fs.to_numpy().astype(bool)
    x = sim.state.x.to_numpy()[: cg.n]
    p_exact = 1000 * 9.81 * (x[fs, 1].mean() - x[:, 1]) * (1.0 + 0.5 * np.sin(np.pi * x[:, 0] / 0.1))
    p_exact[fs[: cg.n]] = 0.0
    cg.x.from_numpy(p_exact[:, None].astype(np.float32))
    cg.op.apply_to(cg.x, cg.b, 0.0, False)
    return p_exact


@pytest.mark.parametrize("preconditioner", ["jacobi", "ssor", "deflated", "ssor_deflated"])
def test_cg_recovers_manufactured_pressure(preconditioner):
    cfg = make_config({"type": "tank", "width": 0.1, "fluid_height": 0.1}, WATER,
                      {"dx": 0.004, "preconditioner": preconditioner})
    sim = _sim(cfg)
    _prepare(sim)
    cg = sim.cg_p
    p_exact = _manufactured(sim)
    cg.x.fill(0.0)
    # every stopping test is on the true residual; in f32 the Jacobi-type iterations (jacobi,
    # deflated) reach ~7e-6 here, the SSOR split system 4e-7
    tol = 1e-6 if preconditioner == "ssor" else 1e-5
    it, res = cg.solve(0.0, False, preconditioner, 1.5, tol, 2000)
    assert res <= tol
    got = cg.x.to_numpy()[:, 0]
    err = np.abs(got - p_exact).max() / np.abs(p_exact).max()
    assert err < 2e-4, err
    if preconditioner in ("deflated", "ssor_deflated"):
        assert cg.coarse > 0  # the coarse space was built, not the SSOR fallback
    if preconditioner in ("ssor", "deflated", "ssor_deflated"):
        sim2 = _sim(make_config({"type": "tank", "width": 0.1, "fluid_height": 0.1}, WATER, {"dx": 0.004}))
        _prepare(sim2)
        sim2.cg_p.x.from_numpy(p_exact[:, None].astype(np.float32))
        sim2.cg_p.op.apply_to(sim2.cg_p.x, sim2.cg_p.b, 0.0, False)
        sim2.cg_p.x.fill(0.0)
        it_jacobi, _ = sim2.cg_p.solve(0.0, False, "jacobi", 1.5, 1e-5, 2000)  # its true floor
        assert it < 0.6 * it_jacobi, (it, it_jacobi)


@pytest.mark.slow
def test_deflated_cg_steps_like_ssor_and_auto_switches():
    """Both systems deflated (the viscous one with the no-slip rule blocks) give the SSOR run's
    velocities to within the solver tolerances; auto deflates the PPE while SSOR would need many
    iterations and goes back to SSOR when it would not."""
    def run(pre, steps=6):
        cfg = make_config({"type": "tank", "width": 0.1, "fluid_height": 0.1}, dict(TABLE1, mu0_ratio=1000.0),
                          {"dx": 0.004, "wall_velocity": "no_slip", "preconditioner": pre})
        sim = _sim(cfg, cold=True)  # cold start: the PPE has work to do
        for _ in range(steps):
            sim.step()
        return sim, sim.state.u.to_numpy()[: sim.state.n_fluid], (sim.cg_p.coarse, sim.cg_u.coarse)
    u_ref = run("ssor")[1]
    scale = np.abs(u_ref).max()
    assert scale > 1e-4
    for pre in ("deflated", "ssor_deflated"):
        _, u, coarse = run(pre)
        assert coarse[0] > 0 and coarse[1] > 0
        assert np.abs(u - u_ref).max() < 1e-3 * scale, pre
    auto = run("auto", steps=1)[0]
    assert auto.cg_p.coarse == 0 and auto.policy.ppe_estimate == auto.last.ppe_iter  # the first step measures
    assert auto.cg_u.coarse == 0 and auto.policy.visc_count == 0  # the first step's count is no measure
    auto.policy.ppe_estimate = 1000
    auto.step()
    assert auto.cg_p.coarse > 0 and auto.cg_u.coarse == 0  # deflated PPE; viscosity: SSOR
    assert auto.policy.ppe_estimate == 2 * auto.last.ppe_iter
    assert auto.policy.visc_count == auto.last.visc_iter  # SSOR counts from the second step on
    assert auto.policy.visc_estimate == 0  # the smaller of the last two steps' counts
    auto.policy.ppe_estimate = 0
    auto.policy.visc_estimate = 1000
    auto.step()
    assert auto.cg_p.coarse == 0 and auto.cg_u.coarse > 0  # SSOR PPE; viscosity: SSOR deflated
    assert auto.policy.visc_count == 4 * auto.last.visc_iter
    auto.policy.visc_estimate = 0
    auto.step()
    assert auto.cg_u.coarse == 0


@pytest.mark.slow
def test_a_stalled_deflated_viscous_solve_is_redone_with_ssor(tmp_path):
    """A deflated viscous solve that ends far short of its tolerance (here made to: its result
    reported as 1e-2) is solved again with SSOR from the same initial guess, so the step is the
    SSOR step; auto then keeps SSOR for 200 steps, and the block survives a checkpoint."""
    def run(stall):
        cfg = make_config({"type": "tank", "width": 0.1, "fluid_height": 0.1}, dict(TABLE1, mu0_ratio=1000.0),
                          {"dx": 0.004, "wall_velocity": "no_slip"})
        sim = _sim(cfg, cold=True)
        sim.step()
        if stall:
            real = sim.cg_u.iterate

            def stalled(kind, tol, max_iter):
                it, res = real(kind, tol, max_iter)
                return (it, 1e-2) if kind == 4 else (it, res)
            sim.cg_u.iterate = stalled
            sim.policy.visc_estimate = 1000  # deflate
        sim.step()
        return sim, sim.state.u.to_numpy()[: sim.state.n_fluid]
    ref, u_ref = run(False)
    sim, u = run(True)
    assert ref.policy.fallbacks == 0 and sim.policy.fallbacks == 1
    assert sim.cg_u.coarse == 0 and sim.policy.blocked_until == sim.step_count - 1 + 200
    assert np.abs(u - u_ref).max() < 1e-4 * np.abs(u_ref).max()  # the SSOR step
    sim.policy.visc_estimate = 1000
    sim.step()
    assert sim.cg_u.coarse == 0  # blocked: SSOR
    from scc_taichi import checkpoint
    checkpoint.save(tmp_path, sim, {})
    blocked = sim.policy.blocked_until
    again = _sim(sim.cfg)
    checkpoint.restore(again, *checkpoint.load(tmp_path))
    assert again.policy.blocked_until == blocked
    assert again.policy.fallbacks == 1


@pytest.mark.slow
def test_ssor_deflation_cuts_the_stiff_viscous_iterations():
    """A creeping layer's viscous system (mu_0 = 1000 mu_p at dt = 20 ms: dt mu_0 / (rho h^2) ~ 1e4,
    a slow sideways creep over a 1 m x 0.1 m layer on a no-slip floor) keeps SSOR-CG on smooth
    error that the coarse aggregates hold: SSOR deflated reaches the same solution in fewer
    iterations (measured 32 / 19 at 1e-4; the 2 mm slump at 60 s: 66 / 23 at 1e-5). The system is
    the one the step assembles, solved from its own initial guess by each preconditioner. (At
    1e-5 in f32 the deflated solves stop near 2.5e-5: they test b - M x itself, whose f32 floor
    in so stiff a system is there; the Eisenstat SSOR tests its split residual.)"""
    cfg = make_config({"type": "tank", "width": 1.0, "fluid_height": 0.1}, dict(TABLE1, mu0_ratio=1000.0),
                      {"dx": 0.004, "wall_velocity": "no_slip", "dt_fixed": 0.02, "preconditioner": "ssor_deflated"})
    sim = _sim(cfg)
    num = cfg.numerics
    n = sim.state.n_fluid
    x = sim.state.x.to_numpy()
    u = np.zeros((sim.state.n_total, 2), np.float32)  # a slow sideways creep over the whole layer
    u[:n, 0] = 1e-3 * np.sin(np.pi * x[:n, 0] / 1.0) * x[:n, 1] / 0.1
    sim.state.u.from_numpy(u)
    sim.find_neighbours()
    sim.predict(0.02)
    cg = sim.cg_u
    x0 = cg.x.to_numpy()
    sols, its = {}, {}
    for pre in ("ssor", "ssor_deflated"):
        cg.x.from_numpy(x0)
        its[pre], res = cg.solve(1.0, True, pre, num.ssor_omega, 1e-4, 2000)
        assert res <= 1e-4
        sols[pre] = cg.x.to_numpy()
    assert cg.coarse > 0
    assert its["ssor"] >= 25 and its["ssor_deflated"] < 0.7 * its["ssor"], its  # measured 32 / 19
    scale = np.abs(sols["ssor"]).max()
    assert np.abs(sols["ssor_deflated"] - sols["ssor"]).max() < 1e-2 * scale


# ---------------------------------------------------------------------------------- hydrostatic
@pytest.mark.slow
def test_hydrostatic_tank_after_one_second():
    H, W, dx = 0.1, 0.1, 0.004
    # Water, default numerics: the stabilised gradient (22b) and the surface-wave bound (49) (0.44 ms
    # steps); tighter CG tolerances than the defaults keep the seed of any surface wave at rounding
    # (measured max speed 2.8e-6 m/s at 1 s, 3.1e-5 m/s at 10 s: benchmarks.projection_modes)
    cfg = make_config({"type": "tank", "width": W, "fluid_height": H, "wall_height": 0.12}, WATER,
                      {"dx": dx, "ppe_tol": 3e-6, "visc_tol": 1e-7})
    sim = _sim(cfg)  # the scene starts at rest with the hydrostatic pressure of the fill height H

    def inside(s):
        x = s.state.x.to_numpy()[: s.state.n_fluid]
        assert x[:, 0].min() > 0 and x[:, 0].max() < W and x[:, 1].min() > 0, "a particle crossed a wall"

    snap = _run(sim, 1.0, inside)
    assert sim.wall_corrections == 0  # the mirror walls alone kept every particle in
    x, p, u = snap["x"], snap["p"], snap["u"]
    speed = np.linalg.norm(u, axis=1).max()
    assert speed < 1e-4 * math.sqrt(9.81 * H), speed  # measured 2.8e-6 m/s (the corrected gradient: up to 1.5e-3)
    # p = 0 is imposed at the free-surface particles' centres: that level (not the fill height H,
    # dx/2 above it) is the surface of the discrete problem, so the solver moves p there
    ys = x[snap["fs"].astype(bool), 1].mean()
    assert abs(ys - (H - dx / 2)) < 0.25 * dx
    below = x[:, 1] < ys - 1.5 * dx  # away from the top two layers
    exact = 1000 * 9.81 * (ys - x[below, 1])
    rel = np.abs(p[below] - exact) / exact
    assert rel.max() < 0.02, rel.max()


# ---------------------------------------------------------------------------------- Bingham plates
def _bingham_profile(y, H, rho, G, mu_p, tau_y):
    y = np.abs(y)
    y0 = tau_y / (rho * G)
    u = rho * G / (2 * mu_p) * (H**2 - y**2) - tau_y / mu_p * (H - y)
    u0 = rho * G / (2 * mu_p) * (H**2 - y0**2) - tau_y / mu_p * (H - y0)
    return np.where(y < y0, u0, u)


def test_bingham_plates_steady_profile():
    H, dx = 0.025, 0.001
    rho, mu_p, tau_y = TABLE1["density"], TABLE1["plastic_viscosity"], TABLE1["yield_stress"]
    G = tau_y / (0.4 * H) / rho  # plug half-width 0.4 H
    cfg = make_config({"type": "plates", "gap": 2 * H, "length": 0.02, "body_force": G},
                      dict(TABLE1, mu0_ratio=1000.0), {"dx": dx, "wall_velocity": "no_slip"})
    sim = _sim(cfg)
    bound = sim.describe()["explicit_viscous_dt_bound"]

    def inside(s):
        y = s.state.x.to_numpy()[: s.state.n_fluid, 1]
        assert np.abs(y).max() < H, "a particle crossed a plate"
        # mu_0 = 1000 mu_p runs at the CFL/force step, far above the explicit viscous bound
        assert s.last.dt > 1e4 * bound

    snap = _run(sim, 1.0, inside)
    assert sim.wall_corrections == 0
    # steady: the plates' shear on the fluid (their images through the viscous operator, method.md
    # eq. (46b)) holds the body force rho G over the gap, rho G H on each plate
    f = sim.wall_traction()
    lower = snap["x"][:, 1] < 0
    for side in (lower, ~lower):
        assert -f[side, 0].sum() / cfg.scene.length == pytest.approx(rho * G * H, rel=0.01)  # measured 1.0003
    assert abs(f[:, 1].sum()) < 1e-3 * rho * G * H * cfg.scene.length
    y, u = snap["x"][:, 1], snap["u"][:, 0]
    # against the Cross model's own plates flow (the discretisation's error; measured L2 2.3 %, the
    # plug 3.0 % fast) and its Bingham limit (2.9 %; the regularisation's creep adds 0.8 % to the plug)
    ue = cross_shear_flow(y, H, rho * G, mu_p, tau_y, 1000.0 * mu_p)
    l2 = math.sqrt(np.mean((u - ue) ** 2) / np.mean(ue**2))
    assert l2 < 0.03, l2
    ub = _bingham_profile(y, H, rho, G, mu_p, tau_y)
    assert math.sqrt(np.mean((u - ub) ** 2) / np.mean(ub**2)) < 0.04
    assert np.abs(snap["u"][:, 1]).max() < 1e-3 * ue.max()
    # the plug's core (measured 0.010 1/s) and the shear layer (measured -1.0 to +4.3 % of the
    # Bingham rate; the arithmetic pair mean, stiffer beside the plug: -13 %)
    assert_plug_and_shear_layer(y, snap["gammadot"], rho * G, mu_p, tau_y, dx)


@pytest.mark.parametrize("mu0_ratio", [1e3, 1e4])
def test_bingham_plates_near_yield(mu0_ratio):
    """A shear layer 5 dx thick beside a plug 0.8 of the gap (the state of a pile or an L-box layer
    about to stop): the flow rate within 10 % of the Cross model's own plates solution at both
    mu_0. The pair viscosity (eq. (24b)) decides it: measured 1.049 / 1.072 of the exact mean
    velocity at mu_0 = 10^3 / 10^4 mu_p with the harmonic mean; the arithmetic mean, which gives
    the yielded particle next to the plug half the plug's viscosity, 0.760 / 0.491."""
    H, dx = 0.025, 0.001
    rho, mu_p, tau_y = TABLE1["density"], TABLE1["plastic_viscosity"], TABLE1["yield_stress"]
    G = tau_y / (0.8 * H) / rho
    cfg = make_config({"type": "plates", "gap": 2 * H, "length": 0.02, "body_force": G},
                      dict(TABLE1, mu0_ratio=mu0_ratio), {"dx": dx, "wall_velocity": "no_slip"})
    snap = _run(_sim(cfg), 0.5)
    y, u = snap["x"][:, 1], snap["u"][:, 0]
    ue = cross_shear_flow(y, H, rho * G, mu_p, tau_y, mu0_ratio * mu_p)
    assert u.mean() / ue.mean() == pytest.approx(1.0, abs=0.10), u.mean() / ue.mean()


def test_explicit_viscosity_respects_its_bound():
    cfg = make_config({"type": "plates", "gap": 0.02, "length": 0.02, "body_force": 2.0},
                      dict(TABLE1, yield_stress=0.0, plastic_viscosity=20.0), {"dx": 0.002, "viscous": "explicit"})
    sim = _sim(cfg)
    h0 = sim.h0
    for _ in range(60):
        info = sim.step()
        mu_max = float(sim.max_mu[None])
        assert info.dt <= 0.125 * 2380 * h0**2 / 20.0 * (1 + 1e-6)
        assert mu_max == pytest.approx(20.0, rel=1e-5)
    assert np.isfinite(sim.snapshot()["u"]).all()


@pytest.mark.slow
def test_runs_are_reproducible():
    """Same config, same result to the bit: image generation, binning and the CG's reductions
    run in a fixed order (a chaotic flow would otherwise amplify summation-order noise)."""
    from scc_taichi import config
    from conftest import ROOT

    cfg = config.load(ROOT / "configs" / "slump_coarse.json")
    snaps = []
    for _ in range(2):
        sim = _sim(cfg)
        for _ in range(60):
            sim.step()
        snaps.append(sim.snapshot())
    np.testing.assert_array_equal(snaps[0]["x"], snaps[1]["x"])
    np.testing.assert_array_equal(snaps[0]["p"], snaps[1]["p"])


# ---------------------------------------------------------------------------------- CG, time step, shear rate
@pytest.mark.parametrize("wall_velocity", ["no_slip", "free_slip"])
def test_viscous_cg_solves_the_assembled_system(wall_velocity):
    """The implicit viscous system (2D unknowns, wall rules on the images, own images on the
    diagonal): SSOR in Eisenstat's form and Jacobi reach the same x, and M x = b holds when checked
    straight from the neighbour table (not from the CG's compacted rows)."""
    cfg = make_config({"type": "tank", "width": 0.1, "fluid_height": 0.06}, dict(TABLE1, mu0_ratio=1000.0),
                      {"dx": 0.004, "wall_velocity": wall_velocity})
    sols = {}
    for pc in ("jacobi", "ssor"):
        sim = _sim(cfg)
        _prepare(sim)
        rng = np.random.default_rng(3)
        u = rng.normal(0.0, 0.05, (sim.state.n_total, 2)).astype(np.float32)
        sim.state.u.from_numpy(u)
        sim.bnd.images_velocity(0.0)
        sim.compute_viscosity()
        sim.bnd.images_copy_scalars()
        sim.assemble_viscous(2e-3)
        cg = sim.cg_u
        b = cg.b.to_numpy()
        it, res = cg.solve(1.0, True, pc, 1.5, 1e-6, 5000)
        assert res <= 1e-6 * 1.01, (pc, res)
        cg.op.apply_to(cg.x, cg.Aq, 1.0, True)
        true = np.linalg.norm(cg.Aq.to_numpy() - b) / np.linalg.norm(b)
        assert true < 5e-6, (pc, true)  # f32: the recurrence and the recomputed residual agree
        sols[pc] = (cg.x.to_numpy(), it)
    x_j, it_j = sols["jacobi"]
    x_s, it_s = sols["ssor"]
    assert np.abs(x_j - x_s).max() < 1e-4 * np.abs(x_j).max()
    assert it_s < 0.6 * it_j, (it_s, it_j)


@pytest.mark.slow
def test_a_moving_wall_limits_dt_only_while_it_touches_the_fluid():
    """The lifted cone moves at 0.1 m/s: while it mirrors particles, dt <= C h / 0.1 m/s; once
    clear of the concrete it only may not move more than R/2 in a step."""
    from scc_taichi import config
    from scc_taichi.solver.isph import DT_GROWTH
    from conftest import ROOT

    cfg = config.load(ROOT / "configs" / "slump_coarse.json", ["numerics.dx=0.006"])
    sim = _sim(cfg)
    while sim.t < 0.15:
        sim.step()
    lift = cfg.scene.lift_speed
    touching = sim.bnd.walls_in_contact()
    assert any(touching[:2])  # the two cone walls still mirror concrete at 0.15 s
    cfl_wall = cfg.numerics.cfl * sim.h0 / lift
    assert sim.next_dt(1.0, 0.0, 0.0, 0.0) == pytest.approx(cfl_wall) and sim.dt_bound == "cfl_wall"
    # the bound that set dt is named: the particles' CFL condition, the force condition, growth
    assert sim.next_dt(1.0, 2 * lift, 0.0, 0.0) == pytest.approx(cfl_wall / 2) and sim.dt_bound == "cfl"
    a = 1e4
    assert sim.next_dt(1.0, 0.0, a, 0.0) == pytest.approx(cfg.numerics.force_factor * math.sqrt(sim.h0 / a))
    assert sim.dt_bound == "force"
    assert sim.next_dt(1e-5, 0.0, 0.0, 0.0) == pytest.approx(1e-5 * DT_GROWTH)
    assert sim.dt_bound == "growth"
    sim.bnd.walls_in_contact = lambda: [False] * len(sim.scene.walls)
    dt_clear = sim.next_dt(1.0, 0.0, 0.0, 0.0)
    assert dt_clear == pytest.approx(min(cfg.numerics.dt_max, 0.5 * sim.R / lift))
    assert sim.dt_bound == ("wall_clear" if 0.5 * sim.R / lift < cfg.numerics.dt_max else "dt_max")
    assert dt_clear > 1.3 * cfl_wall


@pytest.mark.parametrize("gradient, tol", [("corrected", 0.02), ("plain", None)])
def test_shear_rate_of_a_linear_flow_at_the_free_surface(gradient, tol):
    """u = (a y, 0) has gammadot = |a| everywhere. The corrected gradient gets it on the free
    surface, where the kernel is cut; the plain SPH gradient (method.md eq. (9)) misses part of
    it there (that softer surface layer made the slump's spread ~10 % short)."""
    cfg = make_config({"type": "tank", "width": 0.1, "fluid_height": 0.05}, dict(TABLE1, mu0_ratio=1000.0),
                      {"dx": 0.004, "wall_velocity": "free_slip", "velocity_gradient": gradient})
    sim = _sim(cfg)
    _prepare(sim)
    a = 2.0
    x = sim.state.x.to_numpy()
    u = np.zeros_like(x)
    u[:, 0] = a * x[:, 1]
    sim.state.u.from_numpy(u.astype(np.float32))
    sim.bnd.images_velocity(0.0)
    nf = sim.state.n_fluid
    sim.compute_viscosity()
    gd = sim.state.gammadot.to_numpy()
    fs = sim.state.fs.to_numpy().astype(bool)
    xf = x[:nf]
    away = (xf[:, 0] > sim.R) & (xf[:, 0] < 0.1 - sim.R)  # the side walls' free-slip images bend u
    top = fs & away
    assert top.sum() > 10
    err = np.abs(gd[top] - a) / a
    if tol is not None:
        assert err.max() < tol, err.max()
    else:
        assert np.median(gd[top]) < 0.8 * a  # the plain gradient loses a fifth or more on the surface


@pytest.mark.slow
def test_fixed_time_step_bypasses_every_bound():
    """numerics.dt_fixed (stability studies): every step takes it, even past the explicit bound,
    which the watchdog then catches as a diverged step."""
    from scc_taichi.solver import SolverError

    cfg = make_config({"type": "plates", "gap": 0.02, "length": 0.02, "body_force": 2.0},
                      dict(TABLE1, yield_stress=0.0, plastic_viscosity=20.0),
                      {"dx": 0.002, "viscous": "explicit", "dt_fixed": 2e-3})
    sim = _sim(cfg)
    bound = sim.viscous_bound(20.0)
    assert 20 * bound < 2e-3 < 30 * bound  # far past the explicit bound (8.6e-5 s)
    # the watchdog catches the divergence as NaN, as particles leaving, or as particles piling up
    with pytest.raises(SolverError, match="NaN or infinite|left the domain|piling up"):
        for _ in range(400):
            assert sim.step().dt == pytest.approx(2e-3)
    cfg = make_config({"type": "plates", "gap": 0.02, "length": 0.02, "body_force": 2.0},
                      dict(TABLE1, yield_stress=0.0, plastic_viscosity=20.0), {"dx": 0.002, "dt_fixed": 2e-3})
    sim = _sim(cfg)  # the implicit default at the same step
    for _ in range(400):
        assert sim.step().dt == pytest.approx(2e-3)
    assert np.isfinite(sim.snapshot()["u"]).all()
