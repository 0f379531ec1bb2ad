"""Kernel table: moments on a lattice for every level, and agreement with the analytic kernel."""
import numpy as np
import pytest
import taichi as ti

from scc_taichi import kernels as K


@ti.kernel
def _lattice_moments(tab: ti.template(), dx: float, n: int, out: ti.types.ndarray()):
    """out[level] = (sum V W, M_xx, M_xy, M_yx, M_yy) with M = sum V r_ij (x) grad_i W_ij at the origin."""
    for lev in range(K.N_LEVELS):
        s0 = 0.0
        M = ti.Matrix.zero(float, 2, 2)
        for a, b in ti.ndrange((-n, n + 1), (-n, n + 1)):
            xj = ti.Vector([a * dx, b * dx])
            rij = -xj
            r = rij.norm()
            s0 += dx * dx * tab.w(lev, r)
            if r > 0.0:
                g = tab.dwdr(lev, r) / r * rij
                M += dx * dx * rij.outer_product(g)
        out[lev, 0] = s0
        out[lev, 1] = M[0, 0]
        out[lev, 2] = M[0, 1]
        out[lev, 3] = M[1, 0]
        out[lev, 4] = M[1, 1]


def _moments(kind, h0_over_dx, h_max_over_h0, dx=0.002):
    tab = K.KernelTable(kind, h0_over_dx * dx, h_max_over_h0 * h0_over_dx * dx)
    out = np.zeros((K.N_LEVELS, 5), dtype=np.float32)
    n = int(np.ceil(tab.support * tab.h_max / dx)) + 1
    _lattice_moments(tab, dx, n, out)
    return out


def test_default_quintic_table_moments_every_level():
    """The default table (quintic, h_0/dx and h_max/h_0 from the config): every one of the 101
    levels has sum V W = 1 and sum V r_ij (x) grad W_ij = -I within 1e-3 on a square lattice."""
    from scc_taichi.config import SECTIONS

    d = {p.key: p.default for p in SECTIONS["numerics"]}
    assert d["kernel"] == "quintic"
    out = _moments("quintic", d["h0_over_dx"], d["h_max_over_h0"])
    np.testing.assert_allclose(out[:, 0], 1.0, atol=1e-3)            # zeroth moment
    np.testing.assert_allclose(out[:, 1], -1.0, atol=1e-3)           # first moment of the gradient
    np.testing.assert_allclose(out[:, 4], -1.0, atol=1e-3)
    np.testing.assert_allclose(out[:, 2:4], 0.0, atol=1e-3)


@pytest.mark.parametrize("kind,h0_over_dx,tol", [("wendland", 2.0, 6e-3), ("cubic", 1.3, 2e-2)])
def test_alternative_kernels_moments(kind, h0_over_dx, tol):
    """The foils are less exact on a lattice: the tolerance is the measured error, rounded up."""
    out = _moments(kind, h0_over_dx, 1.3)
    np.testing.assert_allclose(out[:, 0], 1.0, atol=tol)
    np.testing.assert_allclose(out[:, 1], -1.0, atol=tol)
    np.testing.assert_allclose(out[:, 4], -1.0, atol=tol)
    np.testing.assert_allclose(out[:, 2:4], 0.0, atol=1e-4)


@pytest.mark.parametrize("kind", ["quintic", "cubic", "wendland"])
def test_table_matches_analytic(kind):
    h0 = 0.0024
    tab = K.KernelTable(kind, h0, 1.3 * h0)
    w_field = ti.field(float, shape=(K.N_LEVELS, 200))
    dw_field = ti.field(float, shape=(K.N_LEVELS, 200))
    q = np.linspace(0.0, tab.support * 1.05, 200)

    @ti.kernel
    def look(qs: ti.types.ndarray()):
        for lev, k in w_field:
            r = qs[k] * tab.h_tab[lev]
            w_field[lev, k] = tab.w(lev, r)
            dw_field[lev, k] = tab.dwdr(lev, r)

    look(q.astype(np.float32))
    for lev in (0, 37, 100):
        h = tab.h[lev]
        w_ref = K.w_np(kind, q * h, h)
        dw_ref = K.dwdr_np(kind, q * h, h)
        np.testing.assert_allclose(w_field.to_numpy()[lev], w_ref, atol=1e-5 * w_ref.max(), rtol=0)
        np.testing.assert_allclose(dw_field.to_numpy()[lev], dw_ref, atol=1e-4 * np.abs(dw_ref).max(), rtol=0)
    # beyond the support both vanish
    assert np.all(w_field.to_numpy()[:, q > tab.support] == 0.0)


def test_normalisation_integral():
    """The continuous kernels integrate to one (checks the constants s)."""
    for kind in ("quintic", "cubic", "wendland"):
        r = np.linspace(0, K.SUPPORT[kind], 20001)
        integral = np.trapezoid(2 * np.pi * r * K.w_np(kind, r, 1.0), r)
        assert abs(integral - 1.0) < 1e-6, kind


def test_levels_are_linear_101():
    h = K.levels(1.0, 1.5)
    assert len(h) == 101 and h[0] == 1.0 and abs(h[-1] - 1.5) < 1e-12
    np.testing.assert_allclose(np.diff(h), 0.005)
