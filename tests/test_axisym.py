"""The axisymmetric geometry (method.md section 13) against exact solutions: the operators on
manufactured fields (particles next to the axis included), the projection's spectrum, the
hydrostatic cylinder."""
import math

import numpy as np
import pytest

from conftest import TABLE1, WATER, assert_plug_and_shear_layer, cross_shear_flow, fresh_taichi, make_config
from scc_taichi import config, scenes
from scc_taichi.params import ConfigError
from scc_taichi.solver import ISPH

W, H, DX = 0.06, 0.06, 0.003
CYL = {"type": "tank", "width": W, "fluid_height": H, "wall_height": 0.08, "geometry": "axisymmetric"}


def _sim(scene=CYL, material=WATER, gravity=None, **numerics):
    fresh_taichi()
    cfg = make_config(scene, material, {"dx": DX, **numerics}, gravity=gravity)
    return ISPH(cfg, scenes.build(cfg))


def _interior(sim, x, walls=("right",)):
    """Particles whose support is clear of the right wall and the top (the axis and floor images
    extend a field symmetric in r and z exactly: they stay in)."""
    return (x[:, 0] < W - sim.R) & (x[:, 1] < H - sim.R)


def _set(field, values, n):
    a = field.to_numpy()
    a[:n] = values
    field.from_numpy(a)


# manufactured pressures, even in r (as a pressure on the axis is) and their 3D Laplacians
FIELDS = {"r^2 + z^2": (lambda r, z: r**2 + z**2, lambda r, z: 6.0 + 0 * r),
          "r^2 z^2 / H^2": (lambda r, z: r**2 * z**2 / H**2, lambda r, z: (4.0 * z**2 + 2.0 * r**2) / H**2),
          "r^4 / H^2 + z^2": (lambda r, z: r**4 / H**2 + z**2, lambda r, z: 16.0 * r**2 / H**2 + 2.0)}


def test_the_pressure_laplacian_has_its_hoop_term():
    """The PPE rows (eq. (52)) as a Laplacian, -rho (A p)_i / (V_i r_i), on the particles clear of
    the right wall and the top, near the axis included (their images across the axis complete
    the support): p = r^2 + z^2 gives 6 (a plane operator 4), r^2 z^2 / H^2 gives (4 z^2 + 2 r^2) / H^2,
    r^4 / H^2 + z^2 gives 16 r^2 / H^2 + 2, each within 2 % of its scale (6, the largest
    exact value) from the second column on (on a lattice: the plane Shao-Lo form itself
    is off by tens of % on disordered particles, axis or not). The
    column next to the axis (r = dx / 2) is off by more: the flux form's weights (r_i + r_k) / 2
    meet |r|'s kink inside its support (method.md section 13); measured 19 / 8.6 / 5.7 %, and it
    is held to that (25 %). Measured from the second column on: 1.5 / 1.3 / 0.6 %."""
    sim = _sim(gravity=[0.0, 0.0])
    sim.find_neighbours()
    nf, ni = sim.state.n_fluid, sim.state.n_img[None]
    x = sim.state.x.to_numpy()[: nf + ni]
    ok = _interior(sim, x[:nf])
    first = ok & (x[:nf, 0] < DX)
    rest = ok & ~first
    assert first.sum() >= 10 and (rest & (x[:nf, 0] < 2 * DX)).sum() >= 10
    nn, nbr, src = sim.nbrs.nn.to_numpy(), sim.nbrs.nbr.to_numpy(), sim.state.src.to_numpy()
    phi = sim.state.vol.to_numpy()[:nf] * np.maximum(x[:nf, 0], 0.25 * DX)
    for name, (f, lap_exact) in FIELDS.items():
        p = f(x[:, 0], x[:, 1])   # even in r and z: every image's value is its source's
        _set(sim.state.p, p, nf + ni)
        sim.assemble_ppe(1.0)
        w = sim.cg_p.op.w.to_numpy()
        lap = np.array([-sim.rho * np.sum(w[i, :nn[i]] * (p[i] - p[src[nbr[i, :nn[i]]]])) / phi[i] for i in range(nf)])
        exact = lap_exact(x[:nf, 0], x[:nf, 1])
        scale = np.abs(exact[ok]).max()
        err = np.abs(lap - exact) / scale
        assert err[rest].max() < 0.02, (name, err[rest].max())
        assert err[first].max() < 0.25, (name, err[first].max())


def test_the_divergence_and_shear_rate_have_their_hoop_terms():
    """u = (a r, -2 a z) has zero divergence and shear rate sqrt(12) a (sqrt(10) a without
    D_thetatheta = u_r / r); u = (a r, 0) has divergence 2 a (a plane operator gives a). The
    divergence from the PPE's right-hand side (eq. (51): b_i = -V_i div(r u)_i / dt with no
    gravity and p = 0), the shear rate from the viscosity kernel (eq. (54)); within 2 % of a on
    the particles clear of the right wall, the top and the floor (whose images take the wall's
    velocity, not the field's), the column next to the axis included. Measured: 2e-6 a and
    0.12 % (divergences), 1e-7 (shear rate)."""
    sim = _sim(gravity=[0.0, 0.0])
    sim.find_neighbours()
    nf, ni = sim.state.n_fluid, sim.state.n_img[None]
    x = sim.state.x.to_numpy()[: nf + ni]
    ok = _interior(sim, x[:nf]) & (x[:nf, 1] > sim.R)
    assert (x[:nf][ok, 0] < DX).sum() >= 5
    a = 2.0
    r_i = np.maximum(x[:nf, 0], 0.25 * DX)
    vol = sim.state.vol.to_numpy()[:nf]
    for uz, div_exact in ((-2.0, 0.0), (0.0, 2.0 * a)):
        u = np.column_stack([a * x[:nf, 0], uz * a * x[:nf, 1]])
        _set(sim.state.u, u, nf)
        _set(sim.state.p, 0.0, nf + ni)
        sim.bnd.images_velocity(0.0)  # the axis images: u_r -> -u_r, the field's own extension
        sim.assemble_ppe(1.0)
        div = -sim.cg_p.b.to_numpy()[:nf, 0] / (vol * r_i)
        err = np.abs(div[ok] - div_exact) / a
        assert err.max() < 0.02, (uz, err.max())
        if uz:
            sim.compute_viscosity()
            gd = sim.state.gammadot.to_numpy()[:nf]
            rel = np.abs(gd[ok] - math.sqrt(12) * a) / (math.sqrt(12) * a)
            assert rel.max() < 0.02, rel.max()


def test_the_axisymmetric_projection_grows_no_mode():
    """K = -A^-1 D G of the resting water cylinder with the axisymmetric rows (eqs. (51)-(52)):
    eigenvalues in [0, 1.3) and the incremental step's growth per step at most 1 + 1e-9, on a
    lattice. The divergence's point form div u + u_r / r in place of the flux form (1/r) div(r u)
    had a mode on the two columns next to the axis that grew by 1.025 a step (the water
    cylinder blew up at 0.3 s)."""
    from benchmarks.projection_modes import axisymmetric_operators, spectrum

    sim = _sim(scene=dict(CYL, width=0.05, fluid_height=0.05), dx=0.005)
    r, _, _ = spectrum(*axisymmetric_operators(sim))
    assert r["lambda_min"] > -1e-4 and r["lambda_max"] < 1.3, r
    assert r["growth_per_step_incremental"] < 1.0 + 1e-9, r


@pytest.mark.slow
def test_hydrostatic_cylinder_after_one_second():
    """Water at rest in a cylinder (radius 60 mm, depth 60 mm, 3 mm): after 1 s the pressure
    within 2 % of rho g (h - z) below the top two layers, no particle across the axis or a wall,
    no wall correction, the largest speed below 1e-4 sqrt(g h). Measured: 0.6 %, 1.4e-5 m/s."""
    sim = _sim(ppe_tol=3e-6, visc_tol=1e-7)

    def inside():
        x = sim.state.x.to_numpy()[: sim.state.n_fluid]
        assert x[:, 0].min() > 0 and x[:, 0].max() < W and x[:, 1].min() > 0, "a particle crossed a wall"

    while sim.t < 1.0:
        sim.step()
        inside()
    assert sim.wall_corrections == 0
    snap = sim.snapshot()
    x, p, u = snap["x"], snap["p"], snap["u"]
    speed = np.linalg.norm(u, axis=1).max()
    assert speed < 1e-4 * math.sqrt(9.81 * H), speed
    ys = x[snap["fs"].astype(bool), 1].mean()
    below = x[:, 1] < ys - 1.5 * DX
    exact = 1000 * 9.81 * (ys - x[below, 1])
    rel = np.abs(p[below] - exact) / exact
    assert rel.max() < 0.02, rel.max()


def test_axisymmetric_numerics_are_checked():
    """The options without a cylindrical form here are refused in one line naming the field."""
    base = {"scene": dict(CYL), "material": TABLE1}
    for key, value in (("viscous", "explicit"), ("wall_model", "repulsive"), ("pressure_gradient", "symmetric")):
        with pytest.raises(ConfigError, match=f"numerics.{key}: got '{value}'; allowed with scene.geometry"):
            config.from_dict(dict(base, numerics={key: value}))


def _buckingham_reiner(r, R, rho, G, mu_p, tau_y):
    """Bingham flow in a pipe of radius R under a body force G [m/s^2] along it: tau = rho G r / 2,
    plug radius r_p = 2 tau_y / (rho G); u = rho G (R^2 - r^2) / (4 mu_p) - tau_y (R - r) / mu_p
    outside the plug, u(r_p) inside."""
    rp = 2 * tau_y / (rho * G)
    u = lambda s: rho * G * (R**2 - s**2) / (4 * mu_p) - tau_y * (R - s) / mu_p  # noqa: E731
    return np.where(r < rp, u(rp), u(r))


@pytest.mark.slow
def test_bingham_pipe_against_buckingham_reiner():
    """The Table-1 mix in a pipe of radius 25 mm, periodic along its axis, driven by a body force
    that puts the plug edge at 0.4 R: after 1 s the axial velocity within 3 % (relative L2) of the
    Cross model's own pipe flow, 4 % of the Buckingham-Reiner profile (its Bingham limit), the plug
    and the shear layer as below; no particle across the axis or the pipe wall. Measured: L2 2.6 %
    (Cross) / 3.2 % (Buckingham-Reiner), the mean velocity 2.4 % high (the arithmetic pair mean,
    stiffer beside the plug than eq. (24b): L2 1.2 %)."""
    R, dx = 0.025, 0.001
    rho, mu_p, tau_y = TABLE1["density"], TABLE1["plastic_viscosity"], TABLE1["yield_stress"]
    G = 2 * tau_y / (0.4 * R) / rho
    fresh_taichi()
    cfg = make_config({"type": "plates", "gap": 2 * R, "length": 0.02, "body_force": G, "geometry": "axisymmetric"},
                      dict(TABLE1, mu0_ratio=1000.0), {"dx": dx, "wall_velocity": "no_slip"})
    sim = ISPH(cfg, scenes.build(cfg))
    while sim.t < 1.0:
        sim.step()
        r = sim.state.x.to_numpy()[: sim.state.n_fluid, 0]
        assert r.min() > 0 and r.max() < R, "a particle crossed the axis or the pipe wall"
    assert sim.wall_corrections == 0
    snap = sim.snapshot()
    r, u = snap["x"][:, 0], snap["u"][:, 1]
    # against the Cross model's own pipe flow (the discretisation's error) and its Bingham limit
    ue = cross_shear_flow(r, R, rho * G / 2, mu_p, tau_y, 1000.0 * mu_p)
    l2 = math.sqrt(np.mean((u - ue) ** 2) / np.mean(ue**2))
    assert l2 < 0.03, l2
    ub = _buckingham_reiner(r, R, rho, G, mu_p, tau_y)
    assert math.sqrt(np.mean((u - ub) ** 2) / np.mean(ub**2)) < 0.04
    assert np.abs(snap["u"][:, 0]).max() < 1e-3 * ue.max()
    # the plug's core (measured 0.010 1/s) and the shear layer (measured +1.1 to +4.0 % of the
    # Bingham rate)
    assert_plug_and_shear_layer(r, snap["gammadot"], rho * G / 2, mu_p, tau_y, dx)


@pytest.mark.slow
def test_coarse_slump_flow_spreads_to_the_yield_stress_disc(tmp_path):
    """configs/slump_flow.json at 3 mm to rest: the diameter SF within 5 % of Roussel & Coussot's
    590 mm (eq. (56)), T500 between 2.1 and 2.7 s, the classes those values give, no particle across
    the axis, the spread only growing (a run that sprays or shrinks is not a slump). Five
    realisations (run.realisation 0-4) gave SF 573 / 573 / 573 / 605 / 579 mm (-2.9 to +2.5 %: each
    ends where its creep passes the at-rest test, realisation 3 at 54 s, the others at 22-34 s),
    T500 2.31-2.52 s, the diameter at t = 1 s 434-435 mm; the 2 mm default -1.0 %, 2.46 s. (At 4
    and 6 mm the pile pauses near 500 mm and the at-rest test can stop a realisation there: an
    earlier build gave 518-564 and 506-607 mm over six each, too wide for a test.)"""
    import csv
    import json

    from conftest import ROOT
    from scc_taichi import app
    from scc_taichi.report import slump_flow_class, viscosity_class

    cfg = config.load(ROOT / "configs" / "slump_flow.json",
                      ["numerics.dx=0.003", "run.render=false", "run.progress_interval=0"])
    res = app.run(cfg, str(tmp_path), log=lambda *a: None)
    s = json.loads((res.run_dir / "summary.json").read_text())
    assert s["status"] == "rest", s["message"]
    assert abs(s["SF_mm"] / 590.0 - 1.0) < 0.05, s["SF_mm"]
    assert abs(s["analytic_diameter_m"] - 0.590) < 0.002
    assert 2.1 < s["T500_s"] < 2.7, s["T500_s"]
    assert s["slump_flow_class"] == slump_flow_class(s["SF_mm"] / 1000.0)
    assert s["viscosity_class"] == viscosity_class(s["T500_s"])
    assert s["wall_corrections"] <= 3
    rows = list(csv.DictReader(open(res.run_dir / "timeseries.csv")))
    d = np.array([float(r["diameter"]) for r in rows])
    assert np.all(np.diff(d) > -2 * 0.003), np.diff(d).min()  # no step back of more than a particle
    t = np.array([float(r["time"]) for r in rows])
    assert 0.425 < np.interp(1.0, t, d) < 0.440, np.interp(1.0, t, d)
