"""Mirror images: positions across inclined and moving walls, corners, velocity and pressure rules."""
import math

import numpy as np
import pytest

from scc_taichi.boundary import Boundary, Wall, image_capacity
from scc_taichi.state import ParticleState


def _images(x, walls, rule, t=0.0, g=(0.0, -9.81), rho=1000.0, R=0.01):
    st = ParticleState(len(x), 64)
    st.load(np.asarray(x, np.float32), u=np.tile([[0.3, -0.2]], (len(x), 1)).astype(np.float32))
    b = Boundary(st, walls, R, rule, rho, g)
    b.set_time(t)
    assert b.build() == 0
    b.images_velocity(0.0)
    n = st.n_img[None]
    sl = slice(st.n_fluid, st.n_fluid + n)
    return {k: getattr(st, k).to_numpy()[sl] for k in ("x", "u", "src", "cp", "A")}


def test_inclined_wall_mirror_and_rules():
    ang = math.radians(30)
    a, b = (0.0, 0.0), (math.cos(ang), math.sin(ang))
    n = np.array([-math.sin(ang), math.cos(ang)])  # left normal of a->b
    xf = 0.5 * np.array(b) + 0.004 * n
    for rule in ("paper", "no_slip", "free_slip"):
        im = _images([xf], [Wall(a, b)], rule)
        assert len(im["x"]) == 1
        np.testing.assert_allclose(im["x"][0], xf - 2 * 0.004 * n, atol=1e-6)
        assert im["src"][0] == 0
        # hydrostatic rule: p_m = p_f + rho g . (r_m - r_f)
        assert im["cp"][0] == pytest.approx(1000 * np.dot([0, -9.81], im["x"][0] - xf), rel=1e-4)
        u = np.array([0.3, -0.2])
        expect = {"paper": np.zeros(2), "no_slip": -u, "free_slip": u - 2 * np.dot(u, n) * n}[rule]
        np.testing.assert_allclose(im["u"][0], expect, atol=1e-6)


def test_moving_wall_lends_its_velocity():
    w = Wall((0.0, 0.0), (1.0, 0.0), velocity=(0.2, 0.1), t_start=0.1)
    xf = [[0.5, 0.003]]
    im = _images(xf, [w], "paper", t=0.5)
    # the wall has moved up by 0.1 * 0.4 m: the particle is now on its other side, 0.037 m away: no image
    assert len(im["x"]) == 0
    im = _images([[0.5, 0.043]], [w], "paper", t=0.5)
    np.testing.assert_allclose(im["x"][0], [0.5, 2 * 0.04 - 0.043], atol=1e-6)
    np.testing.assert_allclose(im["u"][0], [0.0, 0.1], atol=1e-6)       # paper: the normal part only
    im = _images([[0.5, 0.043]], [w], "no_slip", t=0.5)
    np.testing.assert_allclose(im["u"][0], [0.4 - 0.3, 0.2 + 0.2], atol=1e-6)  # 2 u_w - u_f


def test_corner_gets_three_images_and_far_particles_none():
    walls = [Wall((0.0, 0.0), (1.0, 0.0)), Wall((0.0, 0.0), (0.0, 1.0))]
    im = _images([[0.003, 0.004]], walls, "no_slip")
    got = sorted(map(tuple, np.round(im["x"], 6)))
    assert got == sorted([(0.003, -0.004), (-0.003, 0.004), (-0.003, -0.004)])
    corner = np.argmin(np.abs(im["x"][:, 0] + 0.003) + np.abs(im["x"][:, 1] + 0.004))
    np.testing.assert_allclose(im["A"][corner], -np.eye(2), atol=1e-6)
    assert len(_images([[0.5, 0.5]], walls, "no_slip")["x"]) == 0


def test_capacity_estimate_covers_a_full_strip():
    walls = [Wall((0.0, 0.0), (0.1, 0.0))]
    cap = image_capacity(walls, 0.01, 0.002, 1.0)
    # a filled strip of height R above the wall needs (0.1/dx) * (R/dx) images
    assert cap >= (0.1 / 0.002) * (0.01 / 0.002)


def _circle_images(x, circle, rule):
    from scc_taichi.boundary import Circle  # noqa: F401

    st = ParticleState(len(x), 64)
    st.load(np.asarray(x, np.float32), u=np.tile([[0.3, -0.2]], (len(x), 1)).astype(np.float32))
    b = Boundary(st, [], 0.01, rule, 1000.0, (0.0, -9.81), circles=[circle])
    assert b.build() == 0
    b.images_velocity(0.0)
    sl = slice(st.n_fluid, st.n_fluid + st.n_img[None])
    return {k: getattr(st, k).to_numpy()[sl] for k in ("x", "u", "src", "cp")}, b, st


def test_bar_mirror_is_radial():
    from scc_taichi.boundary import Circle

    c = Circle((0.2, 0.05), 0.006)
    n = np.array([0.6, 0.8])
    xf = np.array(c.centre) + (0.006 + 0.003) * n
    for rule in ("paper", "no_slip", "free_slip"):
        im, _, _ = _circle_images([xf], c, rule)
        assert len(im["x"]) == 1
        np.testing.assert_allclose(im["x"][0], np.array(c.centre) + (0.006 - 0.003) * n, atol=1e-6)
        u = np.array([0.3, -0.2])
        expect = {"paper": np.zeros(2), "no_slip": -u, "free_slip": u - 2 * np.dot(u, n) * n}[rule]
        np.testing.assert_allclose(im["u"][0], expect, atol=1e-6)
    far = np.array(c.centre) + 0.02 * n
    assert len(_circle_images([far], c, "paper")[0]["x"]) == 0


def test_particle_inside_a_bar_is_put_back_outside():
    from scc_taichi.boundary import Circle

    c = Circle((0.0, 0.0), 0.006)
    _, b, st = _circle_images([[0.004, 0.0]], c, "paper")
    x = st.x.to_numpy()
    st.x_old.from_numpy(x[: st.n_fluid])
    st.u.from_numpy(np.tile([[-0.5, 0.1]], (st.n_total, 1)).astype(np.float32))
    assert b.keep_out(0.0, 0.001, 0.0) == 1
    xn = st.x.to_numpy()[0]
    assert np.linalg.norm(xn) == pytest.approx(0.008, abs=1e-6)
    assert st.u.to_numpy()[0][0] >= 0.0  # the inward normal velocity is removed


def test_repulsive_wall_foil_pushes_out_and_makes_no_images():
    """wall_model = repulsive (the foil of benchmarks.foils): no mirror images of straight walls;
    a particle closer than r0 is pushed away along the normal, one farther is left alone."""
    dx = 0.002
    x = np.array([[0.05, 0.3 * dx], [0.06, 0.8 * dx]], np.float32)
    st = ParticleState(len(x), 64)
    st.load(x)
    b = Boundary(st, [Wall((0.0, 0.0), (0.1, 0.0), "floor")], 0.01, "no_slip", 1000.0, (0.0, -9.81),
                 mirror_walls=False)
    b.set_time(0.0)
    assert b.build() == 0 and st.n_img[None] == 0
    D, r0 = 5 * 9.81 * 0.1, 0.5 * dx
    b.repulse(1e-4, D, r0)
    u = st.u.to_numpy()[:2]
    q = r0 / (0.3 * dx)
    assert u[0, 0] == 0.0 and u[0, 1] == pytest.approx(1e-4 * D * (q**12 - q**4) / (0.3 * dx), rel=1e-4)
    assert np.all(u[1] == 0.0)


def _after_keep_out(x_old, x_new, u, walls, d_min, circles=()):
    st = ParticleState(len(x_new), 64)
    st.load(np.asarray(x_new, np.float32), u=np.asarray(u, np.float32))
    st.x_old.from_numpy(np.asarray(x_old, np.float32))
    b = Boundary(st, walls, 0.01, "no_slip", 1000.0, (0.0, -9.81), circles=circles)
    b.set_time(0.0)
    crossed = b.keep_out(0.0, 0.0, d_min)
    nf = st.n_fluid
    return crossed, int(b.n_clamped[None]), st.x.to_numpy()[:nf], st.u.to_numpy()[:nf]


def test_keep_out_moves_a_particle_too_close_to_a_wall_out_to_the_least_distance():
    floor = [Wall((0.0, 0.0), (1.0, 0.0))]
    d_min = 0.0005
    # on the wall, a hair above it, at the limit's far side, and across it (reflected, then clamped)
    x_old = [[0.2, 0.001], [0.4, 0.001], [0.6, 0.001], [0.8, 0.001]]
    x_new = [[0.2, 0.0], [0.4, 1e-9], [0.6, 0.0007], [0.8, -0.0001]]
    u = [[0.1, -0.05], [0.1, -0.05], [0.1, -0.05], [0.1, -0.05]]
    crossed, clamped, x, v = _after_keep_out(x_old, x_new, u, floor, d_min)
    assert crossed == 1 and clamped == 3
    np.testing.assert_allclose(x[:, 1], [d_min, d_min, 0.0007, d_min], atol=1e-9)
    np.testing.assert_allclose(x[:, 0], [0.2, 0.4, 0.6, 0.8], atol=1e-7)
    # the moved ones lose their velocity into the wall and keep the tangential part
    np.testing.assert_allclose(v[[0, 1, 3]], [[0.1, 0.0]] * 3, atol=1e-7)
    np.testing.assert_allclose(v[2], [0.1, -0.05], atol=1e-7)
    # d_min = 0: only the crossing is put back, as before
    crossed, clamped, x, _ = _after_keep_out(x_old, x_new, u, floor, 0.0)
    assert crossed == 1 and clamped == 0
    np.testing.assert_allclose(x[:, 1], [0.0, 1e-9, 0.0007, 0.0001], atol=1e-9)


def test_keep_out_puts_back_a_particle_that_left_through_a_corner():
    """A step that takes a particle out through the corner of a floor and an end wall ends beyond
    both walls' feet; the net finds where its path met a segment and puts it back inside (the
    2 mm L-box with 3 bars lost a particle below the end wall's foot at 13.7 s). A particle that
    passes the free end of a wall (a gap) is left alone."""
    walls = [Wall((0.0, 0.0), (0.8, 0.0)), Wall((0.8, 0.0), (0.8, 0.15))]
    for x_old, x_new in (([0.799, 0.0005], [0.8015, -0.0010]),   # meets the floor first
                         ([0.7995, 0.002], [0.8010, -0.0005])):  # meets the end wall first
        crossed, _, x, v = _after_keep_out([x_old], [x_new], [[1.0, -1.0]], walls, 0.0)
        assert crossed == 2, (x_old, crossed)
        assert 0.0 < x[0, 0] < 0.8 and x[0, 1] > 0.0, x
        assert v[0, 0] == pytest.approx(0.0, abs=1e-7) and v[0, 1] == pytest.approx(0.0, abs=1e-7)
    gate = [Wall((0.5, 0.01), (0.5, 0.3))]  # its lower end 10 mm above the floor
    crossed, _, x, _ = _after_keep_out([[0.499, 0.005]], [[0.501, 0.004]], [[1.0, 0.0]], gate, 0.0)
    assert crossed == 0 and x[0, 0] == pytest.approx(0.501, abs=1e-7)


def test_keep_out_clamps_on_the_side_the_particle_is_on_and_around_bars():
    from scc_taichi.boundary import Circle

    gate = [Wall((0.5, 0.0), (0.5, 1.0))]  # fluid on both sides of a two-sided wall
    crossed, clamped, x, _ = _after_keep_out([[0.49, 0.3], [0.51, 0.3]], [[0.4999, 0.3], [0.5002, 0.3]],
                                             [[0.0, 0.0], [0.0, 0.0]], gate, 0.001)
    assert crossed == 0 and clamped == 2
    np.testing.assert_allclose(x[:, 0], [0.499, 0.501], atol=1e-7)
    bar = [Circle((0.3, 0.3), 0.01)]
    crossed, clamped, x, v = _after_keep_out([[0.3, 0.3115]], [[0.3, 0.3102]], [[0.0, -0.2]], [], 0.0005, bar)
    assert crossed == 0 and clamped == 1
    np.testing.assert_allclose(x[0], [0.3, 0.3105], atol=1e-7)
    np.testing.assert_allclose(v[0], [0.0, 0.0], atol=1e-7)


def test_state_load_export_and_permute_keep_each_particle_whole():
    """The particle state goes in and out through one kernel each; the cell sort's permutation
    moves every persistent field of a particle together and leaves the image slots alone."""
    rng = np.random.default_rng(3)
    n = 50
    st = ParticleState(n, 16)
    x, u, a = (rng.random((n, 2)).astype(np.float32) for _ in range(3))
    p = rng.random(n).astype(np.float32)
    fs = (rng.random(n) < 0.3).astype(np.int32)
    st.load(x, u, p, a_last=a, fs=fs)
    out = st.export()
    for k, v in (("x", x), ("u", u), ("p", p), ("a_last", a), ("fs", fs), ("pid", np.arange(n))):
        np.testing.assert_array_equal(out[k], v, err_msg=k)
    img = st.x.to_numpy()[n:]
    assert (img == 0).all()  # the image slots are cleared
    st.x[n] = [7.0, 8.0]     # an image slot's value must survive the permutation
    order = rng.permutation(n)
    st.permute_fluid(order)
    moved = st.export()
    for k, v in (("x", x), ("u", u), ("p", p), ("a_last", a), ("fs", fs), ("pid", np.arange(n))):
        np.testing.assert_array_equal(moved[k], v[order], err_msg=k)
    assert tuple(st.x[n]) == (7.0, 8.0)
