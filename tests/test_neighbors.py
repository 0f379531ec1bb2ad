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


def _slab(dx=0.01, nx=24, ny=8):
    """A lattice block (no walls): its outer ring is free surface, its inside is not."""
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"), -1).reshape(-1, 2)
    x = ((g + 0.5) * dx + 0.1).astype(np.float32)
    st = ParticleState(len(x), 8)
    st.load(x)
    tab = K.KernelTable("quintic", 1.2 * dx, 1.2 * dx)
    nb = NeighbourSearch(st, tab, (0.0, 0.5, 0.0, 0.3), 120, 1, False, dx * dx)
    top = int(np.flatnonzero((g[:, 0] == nx // 2) & (g[:, 1] == ny - 1))[0])
    ring = (g[:, 0] == 0) | (g[:, 0] == nx - 1) | (g[:, 1] == 0) | (g[:, 1] == ny - 1)
    return st, nb, top, ring


def test_free_surface_flag_follows_div_r():
    """The flag of method.md eq. (12): on the outer ring of a lattice block only; a particle of
    the top row is on the surface exactly while div r is below the threshold."""
    st, nb, i, ring = _slab()
    nb.build(1.5)
    d = float(st.div_r.to_numpy()[i])
    assert d < 1.4
    np.testing.assert_array_equal(st.fs.to_numpy(), ring.astype(np.int32))  # the outer ring, nothing inside
    for thr, expect in ((d - 0.01, 0), (d + 0.01, 1)):
        nb.build(thr)
        assert st.fs.to_numpy()[i] == expect, thr


def test_blended_surface_weight_follows_a_particle_into_the_scan_cone():
    """numerics.free_surface_blend: the surface weight theta is 1 on the outer ring of a lattice
    block and 0 inside, like the flag; and as a particle comes down onto the middle of the top row
    from above, the flag of the top particle under it drops 1 -> 0 at once (the particle enters
    its scan cone), while theta falls in steps no larger than the motion's."""
    dx = 0.01
    g = np.stack(np.meshgrid(np.arange(24), np.arange(8), indexing="ij"), -1).reshape(-1, 2)
    lattice = ((g + 0.5) * dx + 0.1).astype(np.float32)
    i = int(np.flatnonzero((g[:, 0] == 12) & (g[:, 1] == 7))[0])
    x = np.vstack([lattice, lattice[i] + [0.0, 4.0 * dx]]).astype(np.float32)  # the visitor, out of reach
    st = ParticleState(len(x), 8)
    st.load(x)
    nb = NeighbourSearch(st, K.KernelTable("quintic", 1.2 * dx, 1.2 * dx), (0.0, 0.5, 0.0, 0.3), 120, 1, False,
                         dx * dx)
    ring = (g[:, 0] == 0) | (g[:, 0] == 23) | (g[:, 1] == 0) | (g[:, 1] == 7)
    nb.build(1.5, 0.15)
    th = nb.theta.to_numpy()[: len(g)]
    np.testing.assert_array_equal(th[ring], 1.0)
    np.testing.assert_array_equal(th[~ring], 0.0)
    thetas, flags = [], []
    for h in np.linspace(3.2, 1.6, 41) * dx:  # the scan radius is 2 h_0 = 2.4 dx
        x[-1] = lattice[i] + [0.0, h]
        st.x.from_numpy(x)
        nb.build(1.5, 0.15)
        thetas.append(float(nb.theta.to_numpy()[i]))
        flags.append(int(st.fs.to_numpy()[i]))
    thetas = np.array(thetas)
    assert flags[0] == 1 and flags[-1] == 0 and thetas[0] == 1.0 and thetas[-1] == 0.0
    assert np.abs(np.diff(flags)).max() == 1           # the flag jumps ...
    assert np.abs(np.diff(thetas)).max() < 0.2         # ... theta does not (0.04 dx per step)
    assert (np.diff(thetas) <= 1e-6).all()             # and falls steadily as the visitor comes in


def _thin_wall_table(x, walls, circles=()):
    """The neighbour table of particles ``x`` beside thin walls (and bars), their images included."""
    from scc_taichi.boundary import Boundary

    dx = 0.01
    x = np.asarray(x, np.float32)
    st = ParticleState(len(x), 4096)
    st.load(x)
    tab = K.KernelTable("quintic", 1.2 * dx, 1.2 * dx)
    nb = NeighbourSearch(st, tab, (-0.5, 0.5, -0.5, 0.5), 200, 1, False, dx * dx)
    bnd = Boundary(st, walls, tab.support * tab.h_max, "no_slip", 1000.0, (0.0, -9.81), circles=circles)
    nb.see_walls(bnd)
    bnd.set_time(0.0)
    assert bnd.build() == 0
    nb.build(1.5)
    n = st.n_fluid
    xs = st.x.to_numpy()[: n + st.n_img[None]]
    src = st.src.to_numpy()[: n + st.n_img[None]]
    rows = [nb.nbr.to_numpy()[i, : nb.nn.to_numpy()[i]] for i in range(n)]
    return xs, src, rows


def test_no_pair_sees_across_a_thin_wall():
    """A zero-thickness wall (the cone's side, the L-box's hopper front) with fluid on both sides:
    no fluid pair across it and no image for a particle on the image's own side of the wall
    (method.md eq. (15b)); pairs around the wall's end still see each other."""
    from scc_taichi.boundary import Wall

    dx = 0.01
    g = np.arange(-0.1, 0.1 + 1e-9, dx)
    x = np.array([(a + 0.5 * dx, b) for a in g for b in g if abs(a + 0.5 * dx) > 0.2 * dx], np.float32)
    wall = Wall((0.0, -0.05), (0.0, 0.2))  # x = 0 from y = -0.05 up, open below
    xs, src, rows = _thin_wall_table(x, [wall])
    n = len(x)
    crossings = below = 0
    for i, row in enumerate(rows):
        for j in row:
            if j < n:
                if np.sign(xs[i, 0]) != np.sign(xs[j, 0]):
                    # a fluid pair across x = 0 must pass below the wall's end
                    yc = xs[i, 1] + (xs[j, 1] - xs[i, 1]) * (0 - xs[i, 0]) / (xs[j, 0] - xs[i, 0])
                    assert yc < -0.05 + 1e-6, (i, j)  # (through its end point: open)
                    below += 1
            else:  # an image: its source on i's side, the image itself on the other
                assert np.sign(xs[src[j], 0]) == np.sign(xs[i, 0]), (i, j)
                assert np.sign(xs[j, 0]) != np.sign(xs[i, 0]), (i, j)
                crossings += 1
    assert crossings > 100 and below > 10  # both kinds of pair are there to check


def test_no_fluid_pair_through_a_bar():
    """Two particles on either side of a bar see each other only around it, not through it."""
    from scc_taichi.boundary import Circle

    dx = 0.01
    x = np.array([(-0.017, 0.0), (0.017, 0.0), (-0.015, 0.03), (0.015, 0.03)], np.float32)  # pairs 0.034, 0.03 apart (support 0.036)
    xs, src, rows = _thin_wall_table(x, [], circles=[Circle((0.0, 0.0), 0.015)])
    fluid = [set(int(j) for j in row if j < len(x)) for row in rows]
    assert 1 not in fluid[0] and 0 not in fluid[1]  # through the bar's centre
    assert 3 in fluid[2] and 2 in fluid[3]          # the chord above it misses the bar


def test_an_image_off_the_grid_is_kept_a_fluid_particle_off_it_is_counted():
    """An image beyond the grid (a lifted cone's side above the domain mirrors a particle near the
    top) lands in the edge cell, where its neighbours still find it; a fluid particle off the grid
    is counted (the step stops)."""
    dx = 0.01
    x = np.array([[0.05, 0.425], [0.05, 0.2]], np.float32)
    st = ParticleState(len(x), 8)
    st.load(x)
    tab = K.KernelTable("quintic", 1.2 * dx, 1.2 * dx)
    nb = NeighbourSearch(st, tab, (0.0, 0.4, 0.0, 0.4), 50, 1, False, dx * dx)
    assert nb.ny * nb.cell < 0.44  # the grid's 12 cells of 0.036 m end at 0.432 m
    xs = st.x.to_numpy()
    xs[2] = (0.05, 0.44)  # an image above the grid, 1.5 cm from particle 0
    st.x.from_numpy(xs)
    src = st.src.to_numpy()
    src[2] = 1
    st.src.from_numpy(src)
    st.vol.from_numpy(np.ones(st.n_total, np.float32))
    st.n_img[None] = 1
    outside, overflow = nb.build(1.5)
    assert outside == 0 and overflow == 0
    assert 2 in nb.nbr.to_numpy()[0, : nb.nn.to_numpy()[0]]
    xs[1] = (0.05, 0.46)  # now a fluid particle off the grid
    st.x.from_numpy(xs)
    assert nb.build(1.5)[0] == 1
