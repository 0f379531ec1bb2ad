"""ParaView output: the VTK files read back (meshio) give the snapshot's arrays, the walls where
they are at the frame's time, and run.pvd the frames' times."""
import json
import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from conftest import ROOT, TABLE1, WATER, make_config


def _snapshot(n, rng):
    return {"x": rng.random((n, 2)).astype(np.float32), "u": rng.normal(size=(n, 2)).astype(np.float32),
            "p": rng.random(n).astype(np.float32) * 1e3, "gammadot": rng.random(n).astype(np.float32),
            "mu": rng.random(n).astype(np.float32) * 50, "fs": (rng.random(n) > 0.8).astype(np.int32),
            "lev": rng.integers(0, 101, n).astype(np.int32), "pid": rng.permutation(n).astype(np.int32)}


def _pvd(path):
    return [(float(d.get("timestep")), int(d.get("part")), d.get("file")) for d in ET.parse(path).iter("DataSet")]


def _check_particles(path, snap, h_levels):
    m = meshio.read(path)
    n = len(snap["x"])
    assert m.points.shape == (n, 3) and np.all(m.points[:, 2] == 0)
    np.testing.assert_array_equal(m.points[:, :2], snap["x"])
    d = m.point_data
    np.testing.assert_array_equal(d["velocity"][:, :2], snap["u"])
    assert np.all(d["velocity"][:, 2] == 0)
    for name, key in (("pressure", "p"), ("shear_rate", "gammadot"), ("viscosity", "mu"), ("particle_id", "pid")):
        np.testing.assert_array_equal(d[name], snap[key], err_msg=name)
    np.testing.assert_array_equal(d["free_surface"], snap["fs"].astype(bool).astype(np.uint8))
    np.testing.assert_allclose(d["smoothing_length"], np.asarray(h_levels)[snap["lev"]], rtol=1e-6)
    assert m.cells[0].type == "vertex" and len(m.cells[0].data) == n


def test_frames_read_back_with_the_walls_where_they_are(tmp_path):
    """The slump's cone lifts at 0.1 m/s after 0.1 s: the walls file of a frame at t = 0.6 s has the
    cone 50 mm up; the particle file holds the snapshot's arrays exactly; run.pvd lists both files
    of every frame with its time."""
    from scc_taichi import scenes, vtk

    cfg = make_config({"type": "slump"}, TABLE1, {"dx": 0.006})
    scene = scenes.build(cfg)
    rng = np.random.default_rng(3)
    snap = _snapshot(len(scene.fluid), rng)
    h = np.linspace(0.006, 0.009, 101)
    w = vtk.Writer(tmp_path, scene, h)
    w.frame(snap, 0.0)
    files = w.frame(snap, 0.6)
    _check_particles(files[0], snap, h)
    walls = meshio.read(files[1])
    lines = walls.cells[0]
    assert lines.type == "line" and len(lines.data) == len(scene.walls) == 3
    np.testing.assert_array_equal(walls.cell_data["part"][0], [0, 1, 2])
    for k, wall in enumerate(scene.walls):
        a, b = walls.points[lines.data[k]]
        np.testing.assert_allclose(a[:2], wall.endpoints(0.6)[0], atol=1e-12)
        np.testing.assert_allclose(b[:2], wall.endpoints(0.6)[1], atol=1e-12)
    cone = walls.points[lines.data[1]][:, 1]
    np.testing.assert_allclose(cone[0] - scene.walls[1].a[1], 0.05, atol=1e-9)
    entries = _pvd(tmp_path / "run.pvd")
    assert entries == [(0.0, 0, "vtk/particles_0000.vtu"), (0.0, 1, "vtk/walls_0000.vtu"),
                       (0.6, 0, "vtk/particles_0001.vtu"), (0.6, 1, "vtk/walls_0001.vtu")]
    assert not list(tmp_path.glob("**/.*.tmp")) and not list((tmp_path / "vtk").glob(".*"))


def test_lbox_bars_are_polygons_with_their_own_part():
    from scc_taichi import render, scenes, vtk

    cfg = make_config({"type": "lbox", "bars": 3}, TABLE1, {"dx": 0.005, "negative_pressure": "clamp"})
    scene = scenes.build(cfg)
    segs = render.outline(scene, 0.0)
    pts, lines = vtk.outline_lines(segs)
    nw = len(scene.walls)
    assert len(lines) == nw + 3 * render.CIRCLE_SEGMENTS
    for c in scene.circles:  # every bar vertex on its circle
        on = np.isclose(np.hypot(pts[:, 0] - c.centre[0], pts[:, 1] - c.centre[1]), c.radius, rtol=1e-9)
        assert on.sum() == 2 * render.CIRCLE_SEGMENTS


def test_revolve_keeps_radius_height_and_the_radial_velocity():
    from scc_taichi import vtk

    x = np.array([[0.1, 0.02], [0.3, 0.05]])
    data = {"velocity": np.array([[0.2, -0.1, 0.0], [0.0, 0.3, 0.0]]), "pressure": np.array([5.0, 7.0])}
    pts, d = vtk.revolve(x, data, n=8)
    assert pts.shape == (16, 3)
    np.testing.assert_allclose(np.hypot(pts[:, 0], pts[:, 2]), np.repeat([0.1, 0.3], 8))
    np.testing.assert_allclose(pts[:, 1], np.repeat([0.02, 0.05], 8))
    v = d["velocity"]
    np.testing.assert_allclose(np.hypot(v[:, 0], v[:, 2]), np.repeat([0.2, 0.0], 8), atol=1e-15)
    np.testing.assert_allclose(v[:, 1], np.repeat([-0.1, 0.3], 8))
    # the velocity is radial: parallel to the point's (x, z)
    np.testing.assert_allclose(v[:8, 0] * pts[:8, 2] - v[:8, 2] * pts[:8, 0], 0, atol=1e-15)
    np.testing.assert_array_equal(d["pressure"], np.repeat([5.0, 7.0], 8))
    assert len(np.unique(np.round(pts[:8], 12), axis=0)) == 8


def test_a_run_writes_a_time_series_that_matches_its_state(tmp_path):
    """configs/tank.json with run.vtk_interval = 0.01 s to t = 0.03 s: a frame at 0 and at the
    first step past each 0.01 s, the last one the run's final state, its smoothing length within
    the solver's levels; the run's report.html checked against its summary (test_report)."""
    from test_report import check_report

    from scc_taichi import app, config

    cfg = config.load(ROOT / "configs" / "tank.json", ["run.t_end=0.03", "run.vtk_interval=0.01",
                                                       "run.frame_interval=0.01", "run.renderer=\"matplotlib\"",
                                                       "run.progress_interval=0"])
    res = app.run(cfg, str(tmp_path), log=lambda *a: None)
    d = res.run_dir
    entries = _pvd(d / "run.pvd")
    times = [t for t, part, _ in entries if part == 0]
    assert len(times) == 4 and times[0] == 0.0 and np.all(np.diff(times) > 0)
    for k, due in enumerate((0.01, 0.02, 0.03)):  # the first step at or past each due time
        assert due - 1e-9 <= times[k + 1] < due + 0.01
    assert times[-1] == pytest.approx(res.summary["time_s"], abs=1e-9)
    for _, _, f in entries:
        assert (d / f).is_file()
    s = json.loads((d / "summary.json").read_text())
    assert s["vtk_frames"] == 4
    derived = json.loads((d / "config.json").read_text())["derived"]
    last = meshio.read(d / entries[-2][2])
    snap = res.final
    np.testing.assert_array_equal(last.points[:, :2], snap["x"])
    np.testing.assert_array_equal(last.point_data["pressure"], snap["p"])
    np.testing.assert_array_equal(last.point_data["particle_id"], snap["pid"])
    h = last.point_data["smoothing_length"]
    assert np.all(h >= derived["h0"] * (1 - 1e-6)) and np.all(h <= derived["h_max"] * (1 + 1e-6))
    p = check_report(d)
    assert {"frames/pressure_0000.png", "pressure.gif", "run.pvd"} <= set(p.links)
    assert any(src == "summary:pressure_max_relative_error" for src, *_ in p.nums)
    assert len(s["frame_times_s"]) == 4


def test_vtk_interval_off_by_default_and_range_checked():
    from scc_taichi import config

    for name in ("slump.json", "slump_coarse.json", "lbox.json"):
        assert config.load(ROOT / "configs" / name).run.vtk_interval == 0.0
    with pytest.raises(config.ConfigError, match=r"run.vtk_interval: got -0.1; allowed: a number in \[0, 10000\] s"):
        make_config({"type": "tank"}, WATER, run={"vtk_interval": -0.1})
