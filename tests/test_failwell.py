"""Runs that fail well: random config corruptions, geometry and memory refusals, --check, the
watchdog, checkpoints, SIGINT/SIGTERM and --resume, atomic writes."""
import copy
import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import ROOT
from scc_taichi import config, io, resources

PY = sys.executable
BASES = {name: json.loads((ROOT / "configs" / f"{name}.json").read_text()) for name in ("slump", "lbox_coarse")}

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**12, 10**12)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6)


@st.composite
def corrupted(draw):
    base = copy.deepcopy(BASES[draw(st.sampled_from(sorted(BASES)))])
    for _ in range(draw(st.integers(1, 3))):
        sec = draw(st.sampled_from(["scene", "material", "numerics", "run", "gravity", "top"]))
        action = draw(st.sampled_from(["set", "delete", "add"]))
        if sec == "top":
            key = draw(st.sampled_from(["scene", "material", "numerics", "run", "gravity", "extra"]))
            if action == "delete":
                base.pop(key, None)
            else:
                base[key] = draw(json_values)
            continue
        if sec == "gravity":
            base["gravity"] = draw(json_values)
            continue
        section = base.setdefault(sec, {})
        if not isinstance(section, dict):
            continue
        keys = sorted(section) or ["x"]
        key = draw(st.sampled_from(keys)) if action != "add" else draw(st.text(min_size=1, max_size=8))
        if action == "delete":
            section.pop(key, None)
        else:
            section[key] = draw(json_values)
    return base


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(corrupted())
def test_random_corruptions_of_a_valid_config_never_raise_a_traceback(raw):
    try:
        cfg = config.from_dict(raw)
    except config.ConfigError as e:
        msg = str(e)
        assert msg and "\n" not in msg and ("allowed" in msg or "missing" in msg or "must be" in msg), msg
        return
    try:
        resources.check_memory(cfg)
    except config.ConfigError as e:
        assert "numerics.dx" in str(e)


def _main(args, timeout=600, **kw):
    return subprocess.run([PY, str(ROOT / "main.py"), *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, check=False, **kw)


@pytest.mark.parametrize("sets,field", [
    (["numerics.dx=0.008"], "numerics.dx"),                               # coarser than the cone's gap allows
    (["scene.base_diameter=5", "scene.top_diameter=4", "scene.height=5", "numerics.dx=0.0002"], "numerics.dx"),
    (["run.checkpoint_interval=-1"], "run.checkpoint_interval"),
])
def test_geometry_memory_and_checkpoint_refusals(tmp_path, sets, field):
    args = ["--config", "configs/slump_coarse.json", "--out", str(tmp_path / "out")]
    for s in sets:
        args += ["--set", s]
    r = _main(args)
    assert r.returncode == 2, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert field in line and "allowed" in line
    assert not (tmp_path / "out").exists()


def test_memory_estimate_scales_with_particles():
    cfg = config.load(ROOT / "configs" / "slump.json")
    n = int(resources.fluid_area(cfg) / cfg.numerics.dx**2)
    assert n == pytest.approx(11250, rel=1e-3)
    a = resources.estimate_bytes(cfg, n, 2000) - resources.RUNTIME_BYTES
    b = resources.estimate_bytes(cfg, 4 * n, 8000) - resources.RUNTIME_BYTES
    assert b == pytest.approx(4 * a, rel=1e-3)
    assert 10 * 2**20 < a < 200 * 2**20  # tens of MB for the paper's slump


def test_check_prints_the_resolved_run_and_writes_nothing(tmp_path):
    r = _main(["--config", "configs/slump_coarse.json", "--check", "--out", str(tmp_path / "out")])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout[r.stdout.index("{"):])
    d = out["derived"]
    assert d["fluid_particles"] == 1250 and d["memory_estimate_bytes"] > 0
    assert 0 < d["dt_cfl_at_sqrt_gH_s"] < d["dt_max_s"] and d["dt_explicit_viscous_bound_s"] < 1e-5
    assert out["config"]["numerics"]["dx"] == 0.006
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
@pytest.mark.parametrize("sets,expect", [
    # the explicit viscous step at a fixed dt of 3.4 ms (4 dt_CFL, 1e4 x its bound at mu_0 = 1000 mu_p):
    # diverges within ~16 steps, and the watchdog says so (the implicit step runs this dt to 1 s)
    (["numerics.viscous=\"explicit\"", "numerics.dt_fixed=0.0034"],
         ("NaN", "collapsed", "did not converge", "left the domain")),
    (["numerics.ppe_max_iter=2"], ("pressure CG did not converge",)),
    (["numerics.dt_min=0.009"], ("time step collapsed",)),
])
def test_watchdog_stops_keeps_outputs_and_exits_nonzero(tmp_path, sets, expect):
    from scc_taichi import app

    cfg = config.load(ROOT / "configs" / "slump_coarse.json",
                      sets + ["run.t_end=1.0", "run.checkpoint_interval=0.0005", "run.frame_interval=0.05",
                              "run.progress_interval=0"])
    res = app.run(cfg, str(tmp_path), log=lambda *a: None)
    s = res.summary
    assert s["status"] == "failed" and app.exit_code(res) == 1
    assert any(e in s["message"] for e in expect), s["message"]
    assert "at t = " in s["message"]
    d = res.run_dir
    assert (d / "timeseries.csv").exists() and (d / "summary.json").exists()
    assert list((d / "frames").glob("velocity_*.png"))
    if s["steps"] > 3:
        assert (d / "checkpoint.npz").exists() and (d / "checkpoint.json").exists()


@pytest.mark.slow
def test_the_default_implicit_step_is_stable_where_explicit_diverges(tmp_path):
    from scc_taichi import app

    cfg = config.load(ROOT / "configs" / "slump_coarse.json",
                      ["run.t_end=0.3", "run.render=false", "run.progress_interval=0"])
    res = app.run(cfg, str(tmp_path), log=lambda *a: None)
    bound = json.loads((res.run_dir / "config.json").read_text())["derived"]["explicit_viscous_dt_bound"]
    assert res.ok and res.summary["mean_dt_s"] > 1000 * bound  # 1000x the explicit bound, no blow-up


def _rows(d):
    return list(csv.DictReader(open(d / "timeseries.csv")))


@pytest.mark.slow
@pytest.mark.parametrize("case", [("configs/slump_coarse.json", "final_spread_m", "spread"),
                                  ("configs/slump_flow.json", "SF_mm", "diameter")], ids=["plane", "axisymmetric"])
def test_sigint_checkpoints_and_resume_ends_like_an_uninterrupted_run(tmp_path, case):
    cfg, measure, column = case
    common = ["--config", cfg, "--set", "run.t_end=0.6", "--set", "run.progress_interval=0",
              "--set", "run.frame_interval=0.3", "--set", "run.checkpoint_interval=0.15", "--set", "numerics.dx=0.006"]
    ref = _main(common + ["--out", str(tmp_path / "ref")])
    assert ref.returncode == 0, ref.stderr[-2000:]
    (rd,) = list((tmp_path / "ref").iterdir())
    p = subprocess.Popen([PY, str(ROOT / "main.py"), *common, "--out", str(tmp_path / "cut")], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while time.time() - t0 < 300:
        runs = list((tmp_path / "cut").glob("*/checkpoint.json")) if (tmp_path / "cut").exists() else []
        if runs and json.loads(runs[0].read_text())["solver"]["t"] >= 0.3:
            break
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 130, err[-2000:]
    assert "--resume" in out
    (cd,) = list((tmp_path / "cut").iterdir())
    s = json.loads((cd / "summary.json").read_text())
    assert s["status"] == "interrupted" and 0.3 <= s["time_s"] < 0.6
    meta = json.loads((cd / "checkpoint.json").read_text())
    assert meta["solver"]["t"] == pytest.approx(s["time_s"])  # the checkpoint is of the last step taken
    assert len(_rows(cd)) == len(meta["loop"]["rows"])
    r = _main(["--resume", str(cd)])
    assert r.returncode == 0, r.stderr[-2000:]
    a, b = json.loads((rd / "summary.json").read_text()), json.loads((cd / "summary.json").read_text())
    assert b["status"] == "t_end" and b["steps"] == a["steps"]
    # the same physics to the bit (runs are reproducible and the checkpoint holds the whole state)
    assert b[measure] == a[measure] and b["time_s"] == a["time_s"]
    ra, rb = _rows(rd), _rows(cd)
    assert len(ra) == len(rb) and ra[-1][column] == rb[-1][column]
    assert len(list((cd / "frames").glob("velocity_*.png"))) == len(list((rd / "frames").glob("velocity_*.png")))


@pytest.mark.slow
def test_sigterm_also_checkpoints(tmp_path):
    p = subprocess.Popen([PY, str(ROOT / "main.py"), "--config", "configs/slump_coarse.json", "--out", str(tmp_path),
                          "--set", "run.progress_interval=0", "--set", "run.render=false"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while time.time() - t0 < 300 and not list(tmp_path.glob("*/checkpoint.json")):
        time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 130, err[-2000:]
    (d,) = list(tmp_path.iterdir())
    assert json.loads((d / "summary.json").read_text())["message"] == "stopped by SIGTERM"


def test_resume_refuses_a_folder_without_checkpoint_and_other_overrides(tmp_path):
    r = _main(["--resume", str(tmp_path)])
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    r = _main(["--resume", str(tmp_path), "--set", "numerics.cfl=0.1"])
    assert r.returncode == 2 and "only run.t_end" in r.stderr


def test_a_write_that_fails_midway_leaves_the_old_file_whole(tmp_path, monkeypatch):
    path = tmp_path / "timeseries.csv"
    io.write_csv(path, [{"a": 1.0, "b": 2.0}], ["a", "b"])
    before = path.read_bytes()

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        io.write_csv(path, [{"a": 3.0, "b": 4.0}] * 1000, ["a", "b"])
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["timeseries.csv"]  # no temporary left behind
    assert np.isfinite(float(before.decode().splitlines()[1].split(",")[0]))
