"""The L-box (BS EN 12350-10): geometry, gate images, a coarse run's walls and bars, PL against
the yield stress, and the gate and bars in the frames."""
import json

import numpy as np
import pytest
from PIL import Image

from conftest import ROOT, fresh_taichi
from scc_taichi import config, scenes

# A reduced box for the tests: 300 mm of concrete in the vertical section, a 450 mm trough and
# dx = 5 mm (1,200 particles), so that a run of 1.5-2.5 s takes ~15 s here.
SMALL = ["numerics.dx=0.005", "scene.fill_height=0.3", "scene.hopper_height=0.35", "scene.trough_length=0.45",
         "run.progress_interval=0"]


def test_lbox_configs_geometry():
    cfg = config.load(ROOT / "configs" / "lbox.json")
    s = cfg.scene
    sc = scenes.build(cfg)
    n = len(sc.fluid)
    assert 15000 <= n <= 18000  # the issue: about 15,000-18,000 particles at dx = 2 mm
    assert n == pytest.approx(s.hopper_length * s.fill_height / cfg.numerics.dx**2, rel=1e-9)
    x = sc.fluid
    assert x[:, 0].min() > 0 and x[:, 0].max() < s.hopper_length and x[:, 1].max() < s.fill_height
    assert [w.name for w in sc.walls] == ["hopper_front", "gate", "floor", "back", "end"]
    assert sc.domain == pytest.approx((0.0, s.hopper_length + s.trough_length, 0.0, s.hopper_height + s.headroom))
    # bars: evenly spaced over the 150 mm opening, clear gaps equal, downstream of the gate
    for name, nbars, gap in (("lbox", 2, 0.042), ("lbox_3bars", 3, 0.0285), ("lbox_nobars", 0, None)):
        c = config.load(ROOT / "configs" / f"{name}.json")
        bars = scenes.build(c).circles
        assert len(bars) == nbars
        if nbars:
            ys = np.array([b.centre[1] for b in bars])
            a = bars[0].radius
            gaps = np.array([ys[0] - a] + list(np.diff(ys) - 2 * a) + [c.scene.trough_height - ys[-1] - a])
            assert gaps == pytest.approx(gap, abs=1e-9)
            assert all(b.centre[0] == pytest.approx(c.scene.hopper_length + c.scene.bar_offset) for b in bars)
    # the gate opens at gate_time and is fully open after lifting past the opening
    gate = sc.walls[1]
    assert gate.endpoints(s.gate_time)[0][1] == 0.0
    t_open = s.gate_time + s.trough_height / s.gate_speed
    assert gate.endpoints(t_open)[0][1] == pytest.approx(s.trough_height)


@pytest.mark.parametrize("sets,field", [
    (["scene.fill_height=0.7"], "scene.fill_height"),
    (["scene.bars=12"], "scene.bars"),
    (["numerics.dx=0.012", "scene.bars=3"], "numerics.dx"),
    (["scene.bar_offset=0.001"], "scene.bar_offset"),
    (["scene.trough_height=0.7"], "scene.trough_height"),
])
def test_lbox_bad_geometry_is_one_clear_error(sets, field):
    with pytest.raises(config.ConfigError) as e:
        config.load(ROOT / "configs" / "lbox.json", sets)
    msg = str(e.value)
    assert msg.startswith(field) and "allowed" in msg and "\n" not in msg


def test_gate_sliding_past_the_front_wall_gives_one_image_per_particle():
    """Where the lifted gate overlaps the hopper's front wall (same line), a particle beside them
    has one mirror image across that line, not two coincident ones and a 'corner' image on
    itself."""
    from scc_taichi.boundary import Boundary
    from scc_taichi.state import ParticleState

    cfg = config.load(ROOT / "configs" / "lbox_coarse.json")
    sc = scenes.build(cfg)
    x = np.array([[0.098, 0.2], [0.103, 0.2], [0.098, 0.4]])  # hopper side, trough side, above the gate
    st = ParticleState(len(x), 64)
    st.load(x)
    b = Boundary(st, sc.walls, 0.01, "no_slip", 2380.0, (0.0, -9.81))
    t = cfg.scene.gate_time + 0.2  # gate spans y in [0.1, 0.25]: overlaps the front wall on [0.15, 0.25]
    b.set_time(t)
    b.build()
    img = st.images("x")
    src = st.images("src")
    for i in range(3):
        mine = img[src == i]
        assert len(mine) == 1, (i, mine)
        assert mine[0] == pytest.approx([0.2 - x[i, 0], x[i, 1]], abs=1e-6)


def _run_checked(cfg, t_end):
    """Step a scene to t_end checking every step: particles kept, finite, inside the box, never in a
    bar, and through the line of the gate only below its lower edge (the opening)."""
    from scc_taichi.solver import ISPH

    sc = scenes.build(cfg)
    sim = ISPH(cfg, sc)
    s = cfg.scene
    gate = sc.walls[1]
    xg, x_end = s.hopper_length, s.hopper_length + s.trough_length
    n0 = sim.state.n_fluid
    pid0 = np.sort(sim.snapshot()["pid"])
    prev = sim.snapshot()
    prev_pos = prev["x"][np.argsort(prev["pid"])]
    crossings = 0
    while sim.t < t_end:
        sim.step()
        snap = sim.snapshot()
        x = snap["x"][np.argsort(snap["pid"])]
        assert np.isfinite(x).all() and np.isfinite(snap["u"]).all()
        assert (x[:, 0] > 0).all() and (x[:, 0] < x_end).all() and (x[:, 1] > 0).all()
        for c in sc.circles:
            assert (np.linalg.norm(x - np.asarray(c.centre), axis=1) > c.radius).all()
        if sim.t <= s.gate_time:
            assert (x[:, 0] < xg).all()
        # the gate line x = xg is crossed only under the gate's lower edge (at most dx of motion)
        side0, side1 = prev_pos[:, 0] < xg, x[:, 0] < xg
        cross = side0 != side1
        if cross.any():
            edge = min(gate.endpoints(sim.t)[0][1], s.trough_height)
            y = 0.5 * (prev_pos[cross, 1] + x[cross, 1])
            assert (y < edge + cfg.numerics.dx).all(), (sim.t, y.max(), edge)
            crossings += int(cross.sum())
        prev_pos = x
    assert sim.state.n_fluid == n0 and (np.sort(sim.snapshot()["pid"]) == pid0).all()
    return sim, crossings


@pytest.mark.slow
def test_coarse_lbox_keeps_every_particle_in_the_box_and_out_of_the_bars():
    cfg = config.load(ROOT / "configs" / "lbox_coarse.json", SMALL + ["material.yield_stress=20", "scene.bars=2"])
    sim, crossings = _run_checked(cfg, 1.2)
    assert crossings > 100  # the concrete did flow under the gate
    x = sim.snapshot()["x"]
    assert (x[:, 0] > cfg.scene.hopper_length + cfg.scene.bar_offset + 0.01).sum() > 100  # and past the bars
    # the mirror particles did the work: the safety net put back under 0.05 % of particle-steps
    assert sim.wall_corrections < 5e-4 * sim.step_count * sim.state.n_fluid


@pytest.mark.slow
def test_passing_ratio_falls_as_the_yield_stress_rises(tmp_path):
    from scc_taichi import app

    out = {}
    for tau in (20.0, 50.0, 200.0):
        cfg = config.load(ROOT / "configs" / "lbox_coarse.json",
                          SMALL + [f"material.yield_stress={tau}", "scene.bars=0", "run.t_end=2", "run.render=false"])
        fresh_taichi()  # the second and third runs take the first one's kernels from the offline cache
        res = app.run(cfg, str(tmp_path), log=lambda *a: None)
        assert res.ok, res.summary["message"]
        out[tau] = res.summary
    lo, mid, hi = out[20.0], out[50.0], out[200.0]
    assert lo["passing_ratio_PL"] > mid["passing_ratio_PL"] > hi["passing_ratio_PL"]
    # the 20 Pa mix reaches the end wall and levels out; the 200 Pa mix stops short of it
    assert lo["reached_end"] and lo["passing_ratio_PL"] > 0.5
    assert not hi["reached_end"] and hi["passing_ratio_PL"] < lo["passing_ratio_PL"]
    assert hi["front_final_m"] < 0.9 * cfg.scene.trough_length < lo["front_final_m"]
    assert hi["H1_m"] > lo["H1_m"]  # more is left behind in the vertical section
    for s in (lo, hi):
        assert s["T200_s"] is not None and s["T200_s"] > cfg.scene.gate_time
        prof = np.array(s["final_profile"])
        assert prof[:, 1].max() <= cfg.scene.fill_height + 0.01 and (prof[:, 1] >= 0).all()
    assert lo["T200_s"] < hi["T200_s"]


@pytest.mark.slow
def test_lbox_run_folder_and_the_gate_and_bars_in_the_frames(tmp_path):
    from scc_taichi import app, render

    cfg = config.load(ROOT / "configs" / "lbox_coarse.json",
                      SMALL + ["scene.bars=3", "numerics.dx=0.004", "run.t_end=0.15", "run.frame_interval=0.1",
                               "run.frame_times=[0.0]"])
    res = app.run(cfg, str(tmp_path), log=lambda *a: None)
    d = res.run_dir
    for f in ("summary.json", "timeseries.csv", "profile.png", "front_vs_time.png", "velocity.gif"):
        assert (d / f).stat().st_size > 0, f
    s = json.loads((d / "summary.json").read_text())
    for k in ("H1_m", "H2_m", "passing_ratio_PL", "T200_s", "T400_s", "reached_end", "final_profile"):
        assert k in s
    header = (d / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert {"front", "H1", "H2", "PL"} <= set(header)
    # the first frame (t = 0): dark pixels on each bar's outline and along the closed gate
    sc = scenes.build(cfg)
    im = np.asarray(Image.open(d / "frames" / "velocity_0000.png").convert("RGB")).astype(int)
    lay = render.Layout(sc.view, *cfg.run.resolution)

    def px(x, y):
        u, v = lay.normalised(np.array([[x, y]]))[0]
        return int(round(u * (lay.plot_w - 1))), render.TOP_H + int(round((1 - v) * (lay.plot_h - 1)))

    def line_near(x, y, r=2):
        """A pixel of the outline colour (dark grey, R = G = B) near (x, y): particles at rest are
        dark purple in the velocity map, so the test tells the two apart."""
        i, j = px(x, y)
        patch = im[j - r: j + r + 1, i - r: i + r + 1].reshape(-1, 3)
        grey = (np.ptp(patch, axis=1) < 10) & (patch.max(axis=1) < 90)
        return bool(grey.any())

    for c in sc.circles:
        cx, cy = c.centre
        for ang in (0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi):
            assert line_near(cx + c.radius * np.cos(ang), cy + c.radius * np.sin(ang))
        i, j = px(cx, cy)
        assert im[j, i].min() > 200  # the bar's inside is empty (no particle there)
    gx = cfg.scene.hopper_length
    for y in (0.03, 0.07, 0.12):
        assert line_near(gx, y)
    assert not line_near(gx + 0.1, 0.07)  # and no outline in the open trough


@pytest.mark.slow
def test_the_lbox_rests_when_its_levels_do_not_when_its_front_does(tmp_path):
    """The reduced box (5 mm, 2 bars; the L-box configs' at-rest test: 0.2 mm/s over 2 s): the front
    reaches the end wall at ~3.5 s and stands still from 4 s, while H1 falls and H2 rises for ten
    seconds more (at rest at 13.9 s with PL 0.59, measured). A front-only test stopped it by ~6 s;
    the levels hold it to ~14 s (the 4 mm box: 3.9 s against 11.9-14.9 s, apparent yield stress 89
    against 59-64 Pa, docs/benchmarks.md). Under the gravity force bound (the L-box configs') the
    safety net puts back none."""
    from scc_taichi import app

    cfg = config.load(ROOT / "configs" / "lbox_coarse.json",
                      SMALL + ["scene.bars=2", "run.render=false", "run.vtk_interval=0"])
    res = app.run(cfg, str(tmp_path), log=lambda *a: None)
    s = res.summary
    assert s["status"] == "rest", s["message"]
    assert s["reached_end"] and s["reached_end_s"] < 4.0
    assert s["time_s"] > 10.0  # the levels, not the front, decided
    assert 0.5 <= s["passing_ratio_PL"] <= 0.7
    assert s["wall_corrections"] == 0  # the safety net did not fire


@pytest.mark.slow
def test_a_stiff_mix_stops_short_of_the_end_wall_on_its_static_layer(tmp_path):
    """A slow, viscous front that stops by yield (the full box at 5 mm, no bars, 300 Pa / 100 Pa s,
    20 s, the front within 0.3 mm/s of still): the concrete stops short of the end wall on the
    plane yield-stress layer of the hopper's area (benchmarks.lbox.static_levels: front 580 mm past
    the gate, H1 127 mm), and its resting surface, away from the gate and the front's nose, gives
    back the yield stress set. Measured: 312 Pa, front 560 mm, H1 131 mm (at 4 mm, at rest at 58 s:
    299 Pa, 572 mm, 128 mm). The floor holds the layer at or below the yield stress (method.md eq.
    (46b): measured 277 Pa, the floor row's Cross stress 281 Pa); the surface's 312 Pa is steeper than
    the floor holds (method.md section 10)."""
    from benchmarks.lbox import static_levels
    from scc_taichi import app

    tau_y = 300.0
    cfg = config.load(ROOT / "configs" / "lbox_coarse.json",
                      ["numerics.dx=0.005", "scene.bars=0", f"material.yield_stress={tau_y}",
                       "material.plastic_viscosity=100", "run.t_end=20", "run.render=false", "run.vtk_interval=0",
                       "run.progress_interval=0"])
    res = app.run(cfg, str(tmp_path), log=lambda *a: None)
    s = res.summary
    assert res.ok, s["message"]
    static = static_levels(cfg.as_dict()["scene"], tau_y, cfg.material.density)
    assert not s["reached_end"]
    assert s["front_final_m"] * 1e3 == pytest.approx(static["front_mm"], rel=0.06)
    assert s["H1_m"] * 1e3 == pytest.approx(static["H1_mm"], rel=0.06)
    assert s["apparent_yield_stress_Pa"] == pytest.approx(tau_y, rel=0.10)
    layer = s["resting_layer"]
    assert layer["floor_Pa"] == pytest.approx(layer["floor_row_Pa"], rel=0.10)
    assert layer["floor_Pa"] <= 1.05 * tau_y and layer["floor_row_Pa"] <= 1.05 * tau_y
    assert s["wall_corrections"] == 0
