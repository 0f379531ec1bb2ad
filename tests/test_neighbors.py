"""Neighbour search against brute force, with smoothing lengths that differ between particles."""
import numpy as np

from scc_taichi import kernels as K
from scc_taichi.neighbors import NeighbourSearch
from scc_taichi.state import ParticleState


def _setup(n=600, width=200, seed=1, n_min=20):
    rng = np.random.default_rng(seed)
    dx = 0.01
    # a dense blob and a sparse fringe: the fringe needs larger h
    core = rng.uniform(0.2, 0.6, size=(n // 2, 2))
    fringe = rng.uniform(0.0, 0.8, size=(n - n // 2, 2))
    x = np.vstack([core, fringe]).astype(np.float32)
    st = ParticleState(len(x), 8)
    st.load(x)
    tab = K.KernelTable("quintic", 1.0 * dx * 2, 1.5 * dx * 2)
    nb = NeighbourSearch(st, tab, (0.0, 0.8, 0.0, 0.8), width, n_min, True, dx * dx)
    return st, tab, nb, x


def test_levels_follow_the_neighbour_count_rule():
    st, tab, nb, x = _setup()
    nb.build(1.5)
    lev = st.lev.to_numpy()[: st.n_fluid]
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    R = tab.support * tab.h
    counts = (d[:, :, None] < R[None, None, :]).sum(axis=1)  # (n, levels)
    enough = counts >= nb.n_min
    expected = np.where(enough.any(axis=1), enough.argmax(axis=1), K.N_LEVELS - 1)
    assert len(np.unique(lev)) > 10, "the test set should mix many smoothing lengths"
    np.testing.assert_array_equal(lev, expected)


def test_table_equals_brute_force_with_mixed_h():
    st, tab, nb, x = _setup()
    nb.build(1.5)
    assert nb.overflow[None] == 0
    lev = st.lev.to_numpy()[: st.n_fluid]
    h = tab.h[lev]
    nn = nb.nn.to_numpy()
    nbr = nb.nbr.to_numpy()
    gw = nb.gw.to_numpy()
    for i in range(st.n_fluid):
        rij = x[i] - x
        r = np.linalg.norm(rij, axis=1)
        R = tab.support * np.maximum(h[i], h)
        expect = set(np.nonzero((r < R) & (r > 0))[0])
        got = nbr[i, : nn[i]]
        assert len(got) == len(set(got)), f"duplicate neighbour in row {i}"
        assert set(got) == expect, f"row {i}"
        # the symmetrised gradient 0.5 (grad W(h_i) + grad W(h_j))
        if len(got) == 0:
            continue
        j = got
        dw = 0.5 * (K.dwdr_np("quintic", r[j], h[i]) + K.dwdr_np("quintic", r[j], h[j]))
        ref = (dw / r[j])[:, None] * rij[j]
        np.testing.assert_allclose(gw[i, : nn[i]], ref, rtol=2e-3, atol=2e-3 * np.abs(ref).max())


def test_overflow_is_reported_not_dropped():
    st, tab, nb, x = _setup(width=10)
    outside, overflow = nb.build(1.5)
    assert overflow > 0
    assert nb.max_nn[None] == 10


def test_particles_outside_the_grid_are_reported():
    st, tab, nb, x = _setup()
    y = x.copy()
    y[0] = (5.0, 5.0)
    st.load(y)
    outside, _ = nb.build(1.5)
    assert outside == 1
