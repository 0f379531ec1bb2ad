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
