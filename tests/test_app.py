"""End to end: a coarse slump run and its outputs, the renderer fallback, bad input."""
import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from conftest import ROOT, TABLE1, WATER, make_config

PY = sys.executable


@pytest.mark.slow
def test_coarse_slump_end_to_end(tmp_path):
    from scc_taichi import app, config

    cfg = config.load(ROOT / "configs" / "slump_coarse.json", ["run.frame_interval=1.0", "run.progress_interval=0"])
    dx = cfg.numerics.dx
    res = app.run(cfg, str(tmp_path), log=lambda *a: None)
    d = res.run_dir
    assert d.parent == tmp_path
    s = json.loads((d / "summary.json").read_text())
    assert s["status"] == "rest", s["message"]
    assert res.ok
    # files are there and well formed
    for f in ("config.json", "timeseries.csv", "spread_vs_time.png", "velocity.gif", "pressure.gif",
              "shear_rate.gif"):
        assert (d / f).stat().st_size > 0, f
    frames = sorted((d / "frames").glob("velocity_*.png"))
    assert len(frames) >= 3
    im = Image.open(frames[-1])
    assert im.size[0] > 300 and np.asarray(im).std() > 5  # a picture, not a blank
    gif = Image.open(d / "velocity.gif")
    assert getattr(gif, "n_frames", 1) == len(frames)
    rows = list(csv.DictReader(open(d / "timeseries.csv")))
    cols = rows[0].keys()
    for c in ("time", "spread", "left_front", "right_front", "max_speed", "kinetic_energy", "ppe_iterations", "dt"):
        assert c in cols
    t = np.array([float(r["time"]) for r in rows])
    spread = np.array([float(r["spread"]) for r in rows])
    assert np.all(np.diff(t) > 0)
    # the spread grows (up to a front particle settling back, measured 0.52 dx once) and stops
    assert np.all(np.diff(spread) > -dx)
    assert spread[-1] > 0.5
    late = t > t[-1] - 0.5
    before = spread[t <= t[-1] - 0.5][-1]
    assert abs(spread[-1] - before) <= 0.001 * 0.5 + 1e-6        # the rest criterion: < 1 mm/s
    assert spread[late].max() - spread[late].min() < 0.5 * dx   # and no jump inside the window
    # the summary's numbers
    assert s["particles"] > 600 and s["steps"] > 100
    # every step is counted once by the bound that set its dt; the collapse is CFL- or force-bound
    bounds = s["steps_by_dt_bound"]
    assert sum(bounds.values()) == s["steps"] and bounds["initial"] == 1
    assert bounds.get("cfl", 0) + bounds.get("force", 0) > 0.2 * s["steps"]
    assert abs(s["analytic_spread_2d_m"] - 1.236) < 0.002
    assert s["final_spread_m"] == pytest.approx(spread[-1], rel=1e-5)
    assert s["T500_s"] is not None and 0.1 < s["T500_s"] < 3.0
    assert s["spread_relative_difference"] == pytest.approx((spread[-1] - 1.2363) / 1.2363, abs=2e-3)
    # the 6 mm pile stops short of the analytic plane spread where the 1 mm/s rest test catches it in
    # a pause of its creep: realisation 0 (this test) -10.1 % at 15.8 s, realisations 1-3
    # (run.realisation) -5.1 / -7.7 / -6.8 % at 28.9 / 24.4 / 21.0 s (an earlier build stopped one
    # realisation in the pause at -15.1 %); past the analytic value or 15 % short is not the pile
    # (the accuracy of the slump is tested at 3 mm in the axisymmetric test, test_axisym.py)
    assert -0.15 < s["spread_relative_difference"] < 0.001
    resolved = json.loads((d / "config.json").read_text())
    assert resolved["numerics"]["dx"] == dx and resolved["material"]["yield_stress"] == 56.3
    assert resolved["derived"]["fluid_particles"] == s["particles"]
    # the report: the measures and the analytic reference as in the summary, the files it links there
    from test_report import check_report

    page = check_report(d)
    shown = {src for src, *_ in page.nums}
    assert {"summary:final_spread_m", "summary:T500_s", "summary:analytic_spread_2d_m",
            "summary:spread_relative_difference"} <= shown
    assert {"spread_vs_time.png", "velocity.gif", f"frames/velocity_{len(frames) - 1:04d}.png"} <= set(page.links)


def _main(args, env=None, timeout=300):
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([PY, str(ROOT / "main.py"), *args], capture_output=True, text=True, env=e,
                          timeout=timeout, cwd=ROOT)


@pytest.mark.slow
def test_renderer_falls_back_without_vulkan(tmp_path):
    r = _main(["--config", "configs/tank.json", "--out", str(tmp_path), "--set", "run.t_end=0.02",
               "--set", "run.frame_interval=0.01", "--set", "run.progress_interval=0"],
              env={"VK_ICD_FILENAMES": "/nonexistent/icd.json"})
    assert r.returncode == 0, r.stderr[-2000:]
    notices = [line for line in r.stdout.splitlines() if "GGUI unavailable" in line]
    assert len(notices) == 1 and "matplotlib" in notices[0]
    (d,) = list(tmp_path.iterdir())
    s = json.loads((d / "summary.json").read_text())
    assert s["renderer"] == "matplotlib"
    frames = sorted((d / "frames").glob("pressure_*.png"))
    assert len(frames) >= 2 and np.asarray(Image.open(frames[0])).std() > 5


@pytest.mark.parametrize("args,field", [
    (["--set", "numerics.cfll=0.1"], "numerics.cfll"),
    (["--set", "numerics.cfl=-1"], "numerics.cfl"),
    (["--set", "material.yield_stress=NaN"], "material.yield_stress"),
    (["--set", "numerics.kernel=\"gaussian\""], "numerics.kernel"),
])
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, args, field):
    r = _main(["--config", "configs/slump_coarse.json", "--out", str(tmp_path / "out"), *args])
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and field in err[0] and "allowed" in err[0], r.stderr
    assert not (tmp_path / "out").exists()


def test_missing_and_malformed_config(tmp_path):
    r = _main(["--config", str(tmp_path / "nope.json")])
    assert r.returncode == 2 and "not found" in r.stderr
    bad = tmp_path / "bad.json"
    bad.write_text("{\"scene\": {\"type\": \"slump\",}")
    r = _main(["--config", str(bad)])
    assert r.returncode == 2 and "not valid JSON" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_gpu_request_starts_and_reports_without_cuda(tmp_path):
    r = _main(["--config", "configs/tank.json", "--arch", "gpu", "--out", str(tmp_path), "--set", "run.t_end=0.01",
               "--set", "run.render=false", "--set", "run.progress_interval=0"])
    assert r.returncode == 0, r.stderr[-2000:]
    if not os.path.exists("/dev/nvidia0"):  # no NVIDIA device: the run says so and goes on on the CPU
        assert "no CUDA GPU is available here; running on the CPU" in r.stdout
    assert (next(tmp_path.iterdir()) / "summary.json").exists()


def test_at_rest_needs_the_front_still_over_the_whole_window():
    """A front that creeps 1 mm/s and is then knocked back to where it was two seconds before is
    not at rest: the test takes the range of every sample in the window, not its two ends."""
    from scc_taichi import app

    cfg = make_config({"type": "slump"}, TABLE1, {}, {"rest_front_speed": 2e-4, "rest_window": 2.0, "rest_min_time": 0.5})

    class Ready:
        def ready_for_rest(self, t, snap):
            return True

    row = {"max_speed": 1e-3}
    creep = [(0.1 * k, 0.5 + 1e-3 * 0.1 * k) for k in range(51)]  # 0 .. 5 s at 1 mm/s
    assert not app.at_rest(cfg, Ready(), None, row, creep, 5.0)
    knocked = creep[:-1] + [(5.0, creep[30][1])]  # the last sample back at the value of t = 3 s
    assert not app.at_rest(cfg, Ready(), None, row, knocked, 5.0)
    still = [(0.1 * k, 0.5 + (1e-3 * 0.1 * k if k < 20 else 2e-3 + 1e-5 * (k % 3))) for k in range(51)]
    assert app.at_rest(cfg, Ready(), None, row, still, 5.0)
    assert not app.at_rest(cfg, Ready(), None, {"max_speed": 0.02}, still, 5.0)  # a fast particle
    assert not app.at_rest(cfg, Ready(), None, row, still[:15], 1.4)  # no full window yet
    # several levels (the L-box: front, H1, H2): the front stopped at the end wall while H1 settles
    settling = [(t, (0.6, 0.1 - 5e-4 * t, 0.06)) for t, _ in creep]
    assert not app.at_rest(cfg, Ready(), None, row, settling, 5.0)
    assert app.at_rest(cfg, Ready(), None, row, [(t, (0.6, 0.1, f)) for t, f in still], 5.0)


def test_the_lbox_rests_on_its_levels():
    """The L-box's rest levels are the front and both depths, H1 and H2, of the sample just taken
    (method.md eq. (47)); the slump's is its front alone."""
    from scc_taichi import config, scenes
    from scc_taichi.scenes.lbox import LBoxMetrics
    from scc_taichi.scenes.slump import SlumpMetrics

    cfg = config.load(ROOT / "configs" / "lbox_coarse.json")
    scene = scenes.build(cfg)
    row = {"front": 0.61, "H1": 0.097, "H2": 0.066, "PL": 0.68}
    assert LBoxMetrics(cfg, scene, None).rest_levels(scene.fluid, row) == (0.61, 0.097, 0.066)
    cfg = config.load(ROOT / "configs" / "slump_coarse.json")
    scene = scenes.build(cfg)
    m = SlumpMetrics(cfg, scene, None)
    assert m.rest_levels(scene.fluid, {}) == (m.front(scene.fluid),)
