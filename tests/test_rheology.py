"""Cross model: Taichi against its NumPy twin, and its two limits."""
import numpy as np
import taichi as ti

from scc_taichi.rheology import cross, cross_np, shear_rate, shear_rate_np

MU_P, TAU_Y, MU0 = 48.4, 56.3, 48400.0


def _taichi_cross(g, mu_p, tau_y, mu0, n=1.0):
    out = np.zeros_like(g, dtype=np.float32)

    @ti.kernel
    def k(gs: ti.types.ndarray(), o: ti.types.ndarray()):
        for i in range(gs.shape[0]):
            o[i] = cross(gs[i], mu_p, tau_y, mu0, n)

    k(g.astype(np.float32), out)
    return out


def test_cross_matches_numpy_twin():
    g = np.logspace(-6, 4, 200)
    for n in (1.0, 0.7):
        np.testing.assert_allclose(_taichi_cross(g, MU_P, TAU_Y, MU0, n), cross_np(g, MU_P, TAU_Y, MU0, n), rtol=1e-4)


def test_cross_limits():
    # gammadot -> 0: the unyielded viscosity mu_0
    assert abs(cross_np(1e-9, MU_P, TAU_Y, MU0) - MU0) / MU0 < 1e-5
    # high rates: Bingham, mu ~ mu_p + tau_y / gammadot (relative error ~ mu_0/(K gammadot) -> 0)
    for g in (10.0, 100.0, 1000.0):
        bingham = MU_P + TAU_Y / g
        assert abs(cross_np(g, MU_P, TAU_Y, MU0) - bingham) / bingham < 2e-3
    # the stress mu gammadot approaches tau_y + mu_p gammadot
    g = 50.0
    assert abs(cross_np(g, MU_P, TAU_Y, MU0) * g - (TAU_Y + MU_P * g)) < 0.1
    # tau_y = 0 is Newtonian
    np.testing.assert_allclose(cross_np(np.array([1e-3, 1.0, 1e3]), MU_P, 0.0, MU0), MU_P)
    np.testing.assert_allclose(_taichi_cross(np.array([1e-3, 1.0, 1e3]), MU_P, 0.0, MU0), MU_P, rtol=1e-6)


def test_shear_rate_definition():
    rng = np.random.default_rng(0)
    L = rng.normal(size=(50, 2, 2)).astype(np.float32)
    out = np.zeros(50, np.float32)

    @ti.kernel
    def k(ls: ti.types.ndarray(), o: ti.types.ndarray()):
        for i in range(ls.shape[0]):
            m = ti.Matrix([[ls[i, 0, 0], ls[i, 0, 1]], [ls[i, 1, 0], ls[i, 1, 1]]])
            o[i] = shear_rate(m)

    k(L, out)
    np.testing.assert_allclose(out, shear_rate_np(L), rtol=1e-5)
    # simple shear du/dy = s gives gammadot = s; rigid rotation gives 0
    assert abs(shear_rate_np(np.array([[0.0, 3.0], [0.0, 0.0]])) - 3.0) < 1e-12
    assert shear_rate_np(np.array([[0.0, 1.0], [-1.0, 0.0]])) == 0.0
    # gammadot = sqrt(0.5 gamma_ab gamma_ab)
    G = L + np.swapaxes(L, 1, 2)
    np.testing.assert_allclose(shear_rate_np(L), np.sqrt(0.5 * np.sum(G * G, axis=(1, 2))), rtol=1e-5)


def test_mu0_from_the_mix_holds_every_mix_to_its_creep_rate_at_yield():
    """eq. (5b): without material.mu0_ratio, mu_0 makes the Cross fluid carry a stress of tau_y at
    no more than gammadot_y = 0.04 1/s for every SCC mix (mu_p 4-150 Pa s, tau_y 10-250 Pa; the
    shear rate solved from the model itself), and is never below 1000 mu_p. The Table 1 mix gets
    exactly 1000 mu_p (its rate at yield 0.037 1/s), so its validated runs are unchanged; the paper's
    text mix (4 Pa s, 200 Pa) would shear at 1.6 1/s under its yield stress with 1000 mu_p."""
    from scipy.optimize import brentq

    from scc_taichi.rheology import YIELD_CREEP_RATE, mu0_of

    def rate_at(tau, mu_p, tau_y, mu0):
        return brentq(lambda g: g * cross_np(g, mu_p, tau_y, mu0) - tau, 1e-14, 1e6, rtol=1e-12)

    assert mu0_of(MU_P, TAU_Y) == 1000.0 * MU_P
    assert mu0_of(MU_P, TAU_Y, 1e4) == 1e4 * MU_P  # an explicit ratio is kept
    assert mu0_of(4.0, 0.0) == 4000.0  # Newtonian: mu_0 unused by (5), the floor
    assert rate_at(200.0, 4.0, 200.0, 1000.0 * 4.0) > 1.5  # the text mix at the old fixed ratio
    for mu_p in (4.0, 10.0, 30.0, 48.4, 100.0, 150.0):
        for tau_y in (10.0, 56.3, 100.0, 200.0, 250.0):
            mu0 = mu0_of(mu_p, tau_y)
            assert mu0 >= 1000.0 * mu_p
            g = rate_at(tau_y, mu_p, tau_y, mu0)
            assert g <= YIELD_CREEP_RATE * 1.001, (mu_p, tau_y, g)
            if mu0 > 1000.0 * mu_p:  # where the rule, not the floor, sets mu_0 the rate is the target's
                assert g > 0.95 * YIELD_CREEP_RATE, (mu_p, tau_y, g)
