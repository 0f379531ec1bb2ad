"""The axisymmetric slump-flow test's outputs on synthetic states: the Roussel & Coussot diameter,
SF, T500 and the EN 206 classes, profile.csv, the mirrored section frame, the top and 3D views, the
report's classes and the closing line."""
import csv
import math
import re
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from conftest import TABLE1, make_config

DX = 0.005


def _cfg():
    return make_config({"type": "slump", "geometry": "axisymmetric"}, TABLE1, {"dx": DX})


def _disc(R=0.3, H0=0.04, dx=DX):
    """Particles of a cone-shaped disc h(r) = H0 (1 - r / R) on the board (r = (i + 1/2) dx, z =
    (j + 1/2) dx under h), a drop thrown clear on the floor 10 dx past the edge, a splash 5 dx over the
    axis column; the column tops h_k [m] that column_top gives (top particle + dx/2)."""
    pts, tops = [], []
    for i in range(int(round(R / dx))):
        r = (i + 0.5) * dx
        n = max(1, int(H0 * (1 - r / R) / dx))
        pts += [(r, (j + 0.5) * dx) for j in range(n)]
        tops.append(n * dx)
    body = len(pts)
    pts += [(R + 10.5 * dx, 0.5 * dx), (0.5 * dx, tops[0] + 5 * dx)]
    return np.array(pts), np.array(tops), body


def _metrics(x):
    from scc_taichi.scenes.slump_flow_metrics import SlumpFlowMetrics

    sim = SimpleNamespace(ring_r0=x[:, 0].copy(), mass=TABLE1["density"] * DX**2, R=2 * DX)
    scene = SimpleNamespace(axisymmetric=True, view=(0.0, 0.45, -0.02, 0.35))
    return SlumpFlowMetrics(_cfg(), scene, sim)


def _info():
    return SimpleNamespace(t=1.0, step=10, dt=1e-3, ppe_iter=5, visc_iter=7, n_images=0, n_free=0)


def _rows(final, t500=None, hold=0.1):
    """Samples every 0.01 s of a diameter rising linearly from 0.2 m to ``final``, through 0.5 m t500
    after the lift (at 0.1 m/s without t500), and staying there for 0.1 s."""
    a = 0.1 if t500 is None else 0.3 / (t500 + hold)  # m/s
    n = int(math.ceil((final - 0.2) / a / 0.01)) + 10
    return [{"time": 0.01 * k, "diameter": min(final, 0.2 + a * 0.01 * k)} for k in range(n + 1)]


def test_roussel_coussot_diameter_of_the_table1_mix():
    from scc_taichi.metrics import slump_flow_analytic_diameter
    from scc_taichi.scenes.slump import cone_volume

    V = cone_volume(SimpleNamespace(base_diameter=0.2, top_diameter=0.1, height=0.3))
    assert V == pytest.approx(5.498e-3, rel=1e-3)
    d = slump_flow_analytic_diameter(2380.0, 9.81, V, 56.3)
    assert d == pytest.approx(0.590, abs=0.002)
    # the pancake's volume from its profile h = sqrt(2 tau_y (R - r) / (rho g)) is V
    R = d / 2
    r = np.linspace(0, R, 200001)
    h = np.sqrt(2 * 56.3 * (R - r) / (2380.0 * 9.81))
    assert np.trapezoid(2 * np.pi * r * h, r) == pytest.approx(V, rel=1e-4)
    assert slump_flow_analytic_diameter(2380.0, 9.81, 2 * V, 56.3) == pytest.approx(d * 2**0.4, rel=1e-12)
    assert slump_flow_analytic_diameter(2380.0, 9.81, V, 0.0) == math.inf


def test_diameter_profile_and_ring_energy_of_a_known_disc(tmp_path):
    x, tops, body = _disc()
    m = _metrics(x)
    u = np.tile([0.02, -0.01], (len(x), 1))
    row = m.sample({"x": x, "u": u, "pid": np.arange(len(x))}, _info())
    # the body's edge: the drop thrown clear does not count
    assert row["front_radius"] == pytest.approx(0.3, abs=1e-9) and row["diameter"] == pytest.approx(0.6, abs=1e-9)
    assert m.front(x) == row["front_radius"]
    ring = 2 * np.pi * TABLE1["density"] * DX**2 * x[:, 0]
    assert row["kinetic_energy"] == pytest.approx(0.5 * 5e-4 * ring.sum(), rel=1e-9)
    r, h = m.profile(x)
    # at r = k dx the higher of the two columns beside it (the splash does not count)
    assert np.allclose(r, np.arange(60) * DX) and np.allclose(h, np.maximum(tops, np.r_[tops[0], tops[:-1]]))
    rows = _rows(0.6)
    s = m.summary(rows, {"x": x})
    assert s["SF_mm"] == pytest.approx(600.0) and s["final_diameter_m"] == pytest.approx(0.6)
    assert s["max_height_m"] == pytest.approx(tops.max()) and s["geometry"] == "axisymmetric"
    assert s["cone_volume_m3"] == pytest.approx(5.498e-3, rel=1e-3)
    assert s["diameter_relative_difference"] == pytest.approx(0.6 / s["analytic_diameter_m"] - 1)
    m.plots(rows, tmp_path)
    with open(tmp_path / "profile.csv") as f:
        back = list(csv.DictReader(f))
    assert [float(b["r_m"]) for b in back] == pytest.approx(r, rel=1e-6)
    assert [float(b["h_m"]) for b in back] == pytest.approx(h, rel=1e-6)
    assert Image.open(tmp_path / "diameter_vs_time.png").size[0] > 300


def test_t500_is_interpolated_from_the_start_of_the_lift():
    x, _, _ = _disc()
    m = _metrics(x)
    rows = [{"time": 0.5, "diameter": 0.45}, {"time": 0.6, "diameter": 0.55}, {"time": 0.7, "diameter": 0.58}]
    assert m.t500(rows) == pytest.approx(0.55 - 0.1)  # hold_time 0.1 s
    assert m.t500(rows[1:]) == pytest.approx(0.6 - 0.1)  # already past 500 mm at the first sample
    assert m.t500([{"time": 1.0, "diameter": 0.49}]) is None
    assert m.summary([{"time": 1.0, "diameter": 0.49}], {"x": x})["T500_s"] is None


@pytest.mark.parametrize("final,t500,sf,vs", [(0.544, 1.5, None, "VS1"), (0.545, 1.98, "SF1", "VS1"),
                                              (0.654, 2.02, "SF1", "VS2"), (0.656, 0.8, "SF2", "VS1"),
                                              (0.755, 3.0, "SF3", "VS2"), (0.856, 1.0, None, "VS1"),
                                              (0.45, None, None, None)])
def test_classes_at_their_edges(final, t500, sf, vs):
    x, _, _ = _disc()
    s = _metrics(x).summary(_rows(final, t500), {"x": x})
    assert s["final_diameter_m"] == pytest.approx(final)
    assert s["T500_s"] == (None if t500 is None else pytest.approx(t500, abs=1e-9))
    assert (s["slump_flow_class"], s["viscosity_class"]) == (sf, vs)


def _axi_scene():
    from scc_taichi.boundary import Wall

    walls = [Wall((0.0, 0.0), (0.4, 0.0), name="floor"), Wall((0.0, 0.35), (0.0, 0.0), name="axis"),
             Wall((0.1, 0.01), (0.05, 0.31), name="cone_right", velocity=(0.0, 0.1), t_start=0.1)]
    return SimpleNamespace(axisymmetric=True, view=(0.0, 0.4, -0.02, 0.35), walls=walls, circles=[])


@pytest.mark.parametrize("backend", ["matplotlib", "ggui"])
def test_the_section_frame_is_mirrored_about_the_axis(backend):
    from scc_taichi import render

    scene = _axi_scene()
    # a lopsided body: a low layer out to 0.25 m and a column at r = 0.05-0.08 m
    g = np.arange(0.0025, 0.25, 0.005)
    x = np.array([(r, z) for r in g for z in (0.0025, 0.0075)] + [(r, z) for r in g[10:16] for z in g[2:20]])
    v = x[:, 0] * 4  # a field that grows with r
    segs = render.section_outline(scene, 0.0)
    assert len(segs) == 4  # floor and cone, and their mirror images; no axis
    try:
        rend = render.Renderer(render.section_view(scene), (520, 300), 2 * len(x), 0.005, backend, len(segs))
    except RuntimeError as e:
        pytest.skip(str(e))
    try:
        img = rend.frame(render.section_points(scene, x), render.section_values(scene, v), "velocity", (0.0, 1.0),
                         0.0, segs)
    finally:
        rend.close()
    a = np.asarray(img)[render.TOP_H:, :rend.layout.plot_w].astype(int)
    ink = (a.min(axis=2) < 200)  # anything not white
    w = ink.shape[1] // 2
    left, right = ink[:, :w], ink[:, -w:][:, ::-1]
    assert right.sum() > 1000 and left.sum() > 1000
    iou = (left & right).sum() / (left | right).sum()
    assert iou > 0.9, iou
    # and the colours agree across it (the same field value at r and -r)
    both = left & right
    assert np.abs(a[:, :w][both] - a[:, -w:][:, ::-1][both]).mean() < 12
    # no axis line drawn: the column at the axis is white above the body
    top = int(0.2 * a.shape[0])
    assert not ink[:top, w - 2:w + 2].any()


def _coloured(img) -> int:
    """Pixels of the picture (no title strip, no colour bar) that are coloured (not grey or white)."""
    from scc_taichi import render

    a = np.asarray(img)[render.TOP_H:, :img.width - render.BAR_W].astype(int)
    return int(((a.max(axis=2) - a.min(axis=2)) > 40).sum())


def _pancake(R):
    r = (np.arange(int(round(R / DX))) + 0.5) * DX
    return r, np.sqrt(2 * 56.3 * (R - r) / (2380.0 * 9.81))


def test_top_view_is_the_disc_with_its_area(tmp_path):
    from scc_taichi import io, render

    areas = []
    for R in (0.15, 0.3):
        r, h = _pancake(R)
        path = tmp_path / f"top_{R}.png"
        io.save_png(path, render.top_view(r, h, R, 0.45, 300, 2.0, 2 * R))
        img = Image.open(path).convert("RGB")
        assert path.stat().st_size > 1000 and img.size == (300 + render.BAR_W, 300 + render.TOP_H)
        areas.append(_coloured(img))
        px = 300 / 0.9
        assert areas[-1] == pytest.approx(np.pi * (R * px) ** 2, rel=0.12)
    assert areas[1] / areas[0] == pytest.approx(4.0, rel=0.12)
    # the centre, the highest point, has the colour of the top of the range
    lo, hi = render.height_range_mm(_pancake(0.3)[1])
    assert (lo, hi) == (0.0, 40.0)


@pytest.mark.parametrize("backend", ["matplotlib", "ggui"])
def test_3d_view_is_the_disc_with_its_area(tmp_path, backend):
    from scc_taichi import io, render

    try:
        rend = render.Renderer((-0.45, 0.45, -0.02, 0.35), (540, 300), 1, 0.005, backend)
    except RuntimeError as e:
        pytest.skip(str(e))
    areas = []
    try:
        view = render.SurfaceView(0.45, 0.35, rend)
        for R in (0.15, 0.3):
            r, h = _pancake(R)
            path = tmp_path / f"surface_{R}.png"
            io.save_png(path, view.frame(r, h, R, 2.0))
            assert path.stat().st_size > 1000
            areas.append(_coloured(Image.open(path).convert("RGB")))
    finally:
        rend.close()
    assert view.backend == backend
    assert areas[0] > 500
    assert 3.0 < areas[1] / areas[0] < 5.0, areas  # in perspective, about R^2


def test_the_mesh_is_the_surface_of_revolution():
    from scc_taichi import render

    view = render.SurfaceView(0.45, 0.35, render.Renderer((-0.45, 0.45, 0.0, 0.35), (300, 200), 1, 0.005,
                                                          "matplotlib"))
    r, h = _pancake(0.3)
    verts, nrm, col, tri = view.mesh(r, h, 0.3)
    rho = np.hypot(verts[:, 0], verts[:, 1])
    assert rho.max() == pytest.approx(0.3) and verts[:, 2].max() == pytest.approx(np.interp(0, r, h), rel=1e-6)
    assert np.allclose(verts[:, 2], render.revolved_height(rho, r, h, 0.3 + 1e-12), atol=1e-9)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0) and (nrm[:, 2] > 0).all()
    # the normal leans outwards where the surface falls
    mid = (rho > 0.1) & (rho < 0.25)
    assert (np.sum(nrm[mid, :2] * verts[mid, :2], axis=1) > 0).all()
    assert tri.max() < len(verts) and len(tri) == 2 * (view.N_R - 1) * view.N_A


def _classes(run_dir) -> list:
    """The class cells of the page's EN 206 table."""
    return re.findall(r'<td class="n">(SF\d|VS\d|none)</td>', (run_dir / "report.html").read_text())


def _axi_report(tmp_path, sf_m, t500):
    from test_report import _fake_run

    summary, cfg = _fake_run(tmp_path)
    for k in ("final_spread_m", "analytic_spread_2d_m", "spread_relative_difference"):
        summary.pop(k)
    (tmp_path / "spread_vs_time.png").unlink()
    for f in ("diameter_vs_time.png", "top_view.png", "surface_3d.png", "frames/top_view_0001.png", "profile.csv"):
        (tmp_path / f).write_bytes(b"x")
    summary.update(geometry="axisymmetric", SF_mm=1e3 * sf_m, final_diameter_m=sf_m, T500_s=t500,
                   analytic_diameter_m=0.5899, diameter_relative_difference=sf_m / 0.5899 - 1,
                   cone_volume_m3=5.498e-3)
    return summary, cfg


def test_report_assigns_the_classes_to_the_axisymmetric_slump(tmp_path):
    from scc_taichi import report
    from test_report import check_report

    d = tmp_path / "a"
    d.mkdir()
    summary, cfg = _axi_report(d, 0.6021, 1.42)
    report.write(d, summary, cfg)
    p = check_report(d, summary, cfg)
    text = " ".join(p.text)
    assert "not assigned" not in text and _classes(d) == ["SF1", "VS1"]
    shown = {src for src, *_ in p.nums}
    assert {"summary:SF_mm", "summary:T500_s", "summary:analytic_diameter_m",
            "summary:diameter_relative_difference", "summary:final_diameter_m"} <= shown
    assert {"diameter_vs_time.png", "top_view.png", "surface_3d.png", "frames/top_view_0001.png",
            "profile.csv"} <= set(p.links)
    assert "from the start of the lift to a 500 mm diameter" in text
    # SF3 and VS2, and no class outside the classes
    for name, sf_m, t500, want in (("b", 0.80, 2.5, ["SF3", "VS2"]), ("c", 0.52, 2.5, ["none", "VS2"])):
        d = tmp_path / name
        d.mkdir()
        summary, cfg = _axi_report(d, sf_m, t500)
        report.write(d, summary, cfg)
        check_report(d, summary, cfg)
        assert _classes(d) == want


def test_report_keeps_plane_runs_unclassed(tmp_path):
    from scc_taichi import report
    from test_report import _fake_run, check_report

    summary, cfg = _fake_run(tmp_path)
    summary["final_spread_m"] = 0.60  # an SF1 diameter, were it one
    report.write(tmp_path, summary, cfg)
    text = " ".join(check_report(tmp_path, summary, cfg).text)
    assert "not assigned: a plane section" in text and _classes(tmp_path) == ["none", "none"]


def test_the_closing_line_gives_sf_t500_and_the_classes():
    from scc_taichi.progress import slump_flow_line

    s = {"SF_mm": 603.4, "T500_s": 1.234, "slump_flow_class": "SF1", "viscosity_class": "VS1",
         "analytic_diameter_m": 0.5899, "diameter_relative_difference": 0.0229}
    assert slump_flow_line(s) == "  SF = 603 mm (SF1), T500 = 1.23 s (VS1); analytic 590 mm (+2.3 %)"
    s.update(SF_mm=480.0, T500_s=None, slump_flow_class=None, viscosity_class=None)
    assert slump_flow_line(s).startswith("  SF = 480 mm (no SF class), T500 = - (500 mm not reached)")


def test_a_run_draws_the_mirrored_section_and_the_views_at_the_frame_times(tmp_path):
    """app's drawing phases on the axisymmetric slump (no solver: the built scene's particles): the
    section frames hold each particle and its mirror image, the top and 3D views come at
    run.frame_times only, with the frame's index."""
    from scc_taichi import app, metrics, render, scenes
    from scc_taichi.scenes.slump_flow_metrics import SlumpFlowMetrics

    cfg = make_config({"type": "slump", "geometry": "axisymmetric"}, TABLE1, {"dx": 0.006},
                      {"frame_times": [0.5], "resolution": [480, 270], "renderer": "matplotlib"})
    job = app._Run.__new__(app._Run)
    job.cfg, job.r, job.log, job.run_dir = cfg, cfg.run, [].append, tmp_path
    job.scene = scenes.build(cfg)
    x = job.scene.fluid
    job.sim = SimpleNamespace(state=SimpleNamespace(n_fluid=len(x)), ring_r0=x[:, 0].copy(), mass=1.0, R=0.012, t=0.0)
    job.mets = metrics.for_scene(cfg, job.scene, job.sim)
    assert isinstance(job.mets, SlumpFlowMetrics)
    job._set_up_frames()
    job.frame_t, job.next_frame = [], 0
    n = len(x)
    snap = {"x": x, "u": np.zeros_like(x), "p": np.zeros(n), "gammadot": np.ones(n), "mu": np.ones(n),
            "pid": np.arange(n)}
    try:
        for t in (0.0, 0.5, 0.6):
            job.sim.t = t
            job.next_frame = job.frame_ts.index(t)
            job.frame(snap)
    finally:
        job.renderer.close()
    assert job.renderer.n == 2 * n
    frames = tmp_path / "frames"
    assert sorted(p.name for p in frames.glob("*_000?.png") if p.name.startswith(("top", "surface"))) == \
        ["surface_3d_0001.png", "top_view_0001.png"]
    a = np.asarray(Image.open(frames / "velocity_0001.png").convert("RGB"))
    ink = a[render.TOP_H:, :job.renderer.layout.plot_w].min(axis=2) < 200
    w = ink.shape[1] // 2
    assert ink[:, :w].sum() > 500 and (ink[:, :w] & ink[:, -w:][:, ::-1]).sum() > 0.9 * ink[:, :w].sum()
