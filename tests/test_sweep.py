"""Sweeps (scc_taichi/sweep.py): the sweep file and its grid, a point's row from its run, results.csv
and the maps, and (slow) real sweeps on a LocalCluster of 2 workers: a failing point recorded while
the others finish, --resume running only what is missing, SIGINT stopping cleanly, a dead worker's
point run again."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT

from scc_taichi import config, sweep

BASE = str(ROOT / "configs" / "slump_flow.json")
FAST_SET = ["numerics.dx=0.006", "run.t_end=0.4"]


def _write_sweep(tmp_path, axes, sets=FAST_SET, name="s"):
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({"base": BASE, "set": sets, "axes": axes, "output_dir": str(tmp_path / "out"),
                                "name": name}))
    return path


def _cli(*args, timeout=240):
    return subprocess.run([sys.executable, "main.py", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def test_axes_and_grid(tmp_path):
    sw = sweep.load(_write_sweep(tmp_path, [
        {"key": "material.yield_stress", "start": 20, "stop": 120, "num": 3},
        {"key": "material.plastic_viscosity", "start": 10, "stop": 1000, "num": 3, "spacing": "log"},
        {"key": "scene.cone_wall", "values": ["free_slip", "no_slip"]}]))
    assert sw.axes[0][1] == (20.0, 70.0, 120.0)
    assert sw.axes[1][1] == pytest.approx((10.0, 100.0, 1000.0))
    pts = sw.points()
    assert len(pts) == 18 and pts[0]["id"] == "p0000" and pts[-1]["id"] == "p0017"
    # the first axis varies slowest; each point's config carries its values and the sweep's set
    assert pts[1]["values"] == {"material.yield_stress": 20.0, "material.plastic_viscosity": 10.0,
                                "scene.cone_wall": "no_slip"}
    assert pts[6]["config"]["material"]["yield_stress"] == 70.0
    assert pts[6]["config"]["numerics"]["dx"] == 0.006 and pts[6]["config"]["scene"]["geometry"] == "axisymmetric"
    assert config.from_dict(pts[17]["config"]).scene.cone_wall == "no_slip"


BAD_AXES = [
    ([{"key": "material.yield_strength", "values": [1]}], "sweep.axes[0].key: 'material.yield_strength' is not a "
                                                          "parameter of a slump config"),
    ([{"key": "material.yield_stress", "start": 1, "stop": 2, "num": 0}], "sweep.axes[0].num: got 0"),
    ([{"key": "material.yield_stress", "start": 0, "stop": 2, "num": 3, "spacing": "log"}], "log spacing"),
    ([{"key": "material.yield_stress", "values": [1]}, {"key": "material.yield_stress", "values": [2]}],
     "swept twice"),
    ([], "sweep.axes: missing"),
    ([{"key": "run.threads", "values": [1, 2]}], "run.threads is set by the sweep for every point"),
]


def test_bad_sweep_refused(tmp_path):
    for axes, msg in BAD_AXES:
        with pytest.raises(config.ConfigError) as e:
            sweep.load(_write_sweep(tmp_path, axes))
        assert msg in str(e.value) and "\n" not in str(e.value)


def test_bad_sweep_one_line_exit_2(tmp_path):
    path = _write_sweep(tmp_path, [{"key": "material.yield_stress", "values": [50]}], sets=["numerics.dx=5"])
    r = _cli("--sweep", str(path))
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "error: numerics.dx: got 5.0; allowed: a number in [0.0002, 0.1] m"], r.stderr


def test_refused_point_is_a_row(tmp_path):
    """A point whose config the run refuses (exit code 2) is a row with the error line."""
    sw = sweep.load(_write_sweep(tmp_path, [{"key": "material.yield_stress", "values": [-5.0]}]))
    p = sw.points()[0]
    p.update(dir=str(tmp_path / "p"), threads=1)
    row = sweep.run_point(p)
    assert row["status"] == "refused"
    assert row["message"] == "material.yield_stress: got -5.0; allowed: a number in [0, 100000] Pa"
    assert row["material.yield_stress"] == -5.0 and row["point_wall_s"] > 0


def test_finished_row(tmp_path):
    """A final row is kept by --resume; an interrupted one (or none) is run again."""
    p = {"id": "p0000", "values": {}, "dir": str(tmp_path)}
    assert sweep.finished_row(p) is None
    (tmp_path / "row.json").write_text(json.dumps({"point": "p0000", "status": "interrupted"}))
    assert sweep.finished_row(p) is None
    run = tmp_path / "slump_flow_x"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps({"status": "failed", "message": "blew up", "SF_mm": 1.0}))
    assert sweep.finished_row(p)["message"] == "blew up"  # finished, not yet recorded when it stopped


def test_results_and_maps(tmp_path):
    """results.csv reads back as written; the maps are drawn with a failed point among them."""
    from scc_taichi import io

    sw = sweep.load(_write_sweep(tmp_path, [{"key": "material.yield_stress", "values": [30.0, 60.0, 90.0]},
                                            {"key": "material.plastic_viscosity", "values": [20.0, 60.0]}]))
    rows = []
    for p in sw.points():
        ty, mu = p["values"].values()
        rows.append({"point": p["id"], **p["values"], "status": "rest", "SF_mm": 800 - 3 * ty,
                     "T500_s": 0.02 * mu + 0.01 * ty, "steps": 10, "message": ""})
    rows[-1].update(status="failed", SF_mm=None, T500_s=None, message="time step collapsed")
    io.write_csv(tmp_path / "results.csv", rows, sweep.columns(sw, rows))
    back = sweep.read_results(tmp_path / "results.csv")
    assert back[0]["SF_mm"] == 710.0 and back[-1]["SF_mm"] is None and back[-1]["message"] == "time step collapsed"
    assert "passing_ratio_PL" not in back[0]  # no column the scene does not give
    maps = sweep.write_maps(sw, back, tmp_path / "maps")
    assert {m.name for m in maps} == {"SF_mm.png", "T500_s.png"} and all(m.stat().st_size > 5000 for m in maps)
    z = sweep.grid(sw, back, "SF_mm")
    assert z.shape == (3, 2) and z[0, 0] == 710.0 and z[2, 1] != z[2, 1]  # NaN where it failed


def test_grid_of_a_log_axis_read_back(tmp_path):
    """results.csv keeps 7 digits: a log-spaced axis's values read back still find their nodes; a
    failed point's measure (its state when it stopped) is not mapped."""
    from scc_taichi import io

    sw = sweep.load(_write_sweep(tmp_path, [{"key": "material.yield_stress", "values": [40.0, 80.0]},
                                            {"key": "material.plastic_viscosity", "start": 20, "stop": 100,
                                             "num": 3, "spacing": "log"}]))
    rows = [{"point": p["id"], **p["values"], "status": "rest", "SF_mm": 600.0 + k} for k, p in enumerate(sw.points())]
    rows[4]["status"] = "failed"
    io.write_csv(tmp_path / "results.csv", rows, sweep.columns(sw, rows))
    z = sweep.grid(sw, sweep.read_results(tmp_path / "results.csv"), "SF_mm")
    assert z[0].tolist() == [600.0, 601.0, 602.0] and z[1, 0] == 603.0 and z[1, 1] != z[1, 1]


def _write_repeats(tmp_path, axes, repeats):
    path = _write_sweep(tmp_path, axes)
    raw = json.loads(path.read_text())
    path.write_text(json.dumps({**raw, "repeats": repeats}))
    return path


def test_repeats_are_realisations_the_maps_average(tmp_path):
    """repeats: N runs of each mix as the last axis run.realisation = 0 .. N-1 (0 the plain run); the
    maps and grid() give the mean of a mix's finished realisations, drawn over the other axes."""
    from scc_taichi import io

    sw = sweep.load(_write_repeats(tmp_path, [{"key": "material.yield_stress", "values": [30.0, 60.0]},
                                              {"key": "material.plastic_viscosity", "values": [20.0, 60.0]}], 3))
    assert sw.axes[-1] == ("run.realisation", (0, 1, 2)) and [k for k, _ in sw.mapped()] == [
        "material.yield_stress", "material.plastic_viscosity"]
    pts = sw.points()
    assert len(pts) == 12 and [p["config"]["run"]["realisation"] for p in pts[:3]] == [0, 1, 2]
    rows = [{"point": p["id"], **p["values"], "status": "rest",
             "SF_mm": 700.0 - p["values"]["material.yield_stress"] + 10.0 * p["values"]["run.realisation"]}
            for p in pts]
    rows[2]["status"] = "failed"  # the mean is over the realisations that finished
    io.write_csv(tmp_path / "results.csv", rows, sweep.columns(sw, rows))
    back = sweep.read_results(tmp_path / "results.csv")
    z = sweep.grid(sw, back, "SF_mm")
    assert z.tolist() == [[675.0, 680.0], [650.0, 650.0]]
    assert {m.name for m in sweep.write_maps(sw, back, tmp_path / "maps")} == {"SF_mm.png"}
    one = sweep.load(_write_repeats(tmp_path, [{"key": "material.yield_stress", "values": [30.0, 60.0, 90.0]}], 2))
    rows = [{"point": p["id"], **p["values"], "status": "rest", "SF_mm": 600.0 + p["values"]["run.realisation"]}
            for p in one.points()]
    assert [m.name for m in sweep.write_maps(one, rows, tmp_path / "maps1")] == ["SF_mm.png"]  # a line, not a map


def test_bad_repeats_refused(tmp_path):
    axes = [{"key": "material.yield_stress", "values": [30.0]}]
    for rep, msg in ((0, "sweep.repeats: got 0; allowed: an integer in [1, 100]"),
                     (2.5, "sweep.repeats: got 2.5"), (True, "sweep.repeats: got True")):
        with pytest.raises(config.ConfigError, match=msg.replace("[", r"\[").replace("]", r"\]")):
            sweep.load(_write_repeats(tmp_path, axes, rep))
    with pytest.raises(config.ConfigError, match="run.realisation is also an axis"):
        sweep.load(_write_repeats(tmp_path, axes + [{"key": "run.realisation", "values": [0, 1]}], 2))


def test_sf_class_bounds():
    """The SF map's boundaries sit between the EN 206 classes as report.slump_flow_class rounds."""
    from scc_taichi.report import slump_flow_class

    for b, _ in sweep.SF_BOUNDS:
        lo, hi = slump_flow_class((b - 1) / 1e3), slump_flow_class((b + 1) / 1e3)
        assert lo != hi, b


# ----------------------------------------------------------------------------------------------
# Real sweeps (slow)
# ----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def two_by_two(tmp_path_factory):
    """A 2 x 2 sweep on a LocalCluster of 2 workers: mu_p 20 / 50 Pa s x numerics.dt_min 1e-7 / 0.005 s
    (0.005 s is above the first step's 4 ms: the watchdog stops those two points at once)."""
    tmp = tmp_path_factory.mktemp("sweep")
    path = _write_sweep(tmp, [{"key": "material.plastic_viscosity", "values": [20.0, 50.0]},
                              {"key": "numerics.dt_min", "values": [1e-7, 0.005]}])
    t0 = time.perf_counter()
    r = _cli("--sweep", str(path), "--workers", "2")
    wall = time.perf_counter() - t0
    assert r.returncode == 0, r.stdout + r.stderr
    (folder,) = (tmp / "out").iterdir()
    return folder, r.stdout, wall


@pytest.mark.slow
def test_sweep_2x2_failed_point_recorded(two_by_two):
    folder, out, wall = two_by_two
    rows = sweep.read_results(folder / "results.csv")
    assert [r["point"] for r in rows] == ["p0000", "p0001", "p0002", "p0003"]
    ok = [r for r in rows if r["numerics.dt_min"] == 1e-7]
    bad = [r for r in rows if r["numerics.dt_min"] == 0.005]
    for r in ok:
        assert r["status"] == "t_end" and 250 < r["SF_mm"] < 700 and r["steps"] > 10 and not r["message"]
        assert Path(r["run_dir"], "summary.json").exists() and r["attempts"] == 1
    # the more viscous mix has spread less at the same time (at 0.4 s it is the viscosity that acts,
    # single 6 mm runs: 20 / 50 / 80 Pa s 379 / 278 / 295 mm; the yield stress hardly yet: the
    # running diameter with 30 / 100 Pa 325 / 326 mm; with eq. (16b) the gap measured 8 %)
    assert ok[0]["SF_mm"] > 1.04 * ok[1]["SF_mm"]
    for r in bad:
        assert r["status"] == "failed" and r["message"].startswith("time step collapsed"), r
    assert "2 points at a time, 1 Taichi thread(s) each, on a LocalCluster" in out
    assert "sweep: 4/4 done (2 failed), 0 running, 0 waiting" in out
    assert (folder / "maps" / "SF_mm.png").stat().st_size > 5000


@pytest.mark.slow
def test_resume_runs_only_what_is_missing(two_by_two):
    folder, _, _ = two_by_two
    points = folder / "points"
    (points / "p0000" / "row.json").unlink()  # as if p0000 had not finished
    for run in (points / "p0000").glob("*/summary.json"):
        run.unlink()
    before = {p: (points / p / "row.json").stat().st_mtime_ns for p in ("p0001", "p0002", "p0003")}
    r = _cli("--resume", str(folder))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "(3 finished before, 1 to run)" in r.stdout and "sweep: 4/4 done" in r.stdout
    assert {p: (points / p / "row.json").stat().st_mtime_ns for p in before} == before
    rows = sweep.read_results(folder / "results.csv")
    assert rows[0]["status"] == "t_end" and rows[0]["SF_mm"] > 300
    assert [r["status"] for r in rows[1:]] == ["failed", "t_end", "failed"]


@pytest.mark.slow
def test_sigint_stops_cleanly(tmp_path):
    """SIGINT to the sweep: exit 130, the running point stopped with a checkpoint (SIGTERM from its
    worker going away), results.csv with the points not finished, and how to go on."""
    path = _write_sweep(tmp_path, [{"key": "material.yield_stress", "values": [50.0, 60.0, 70.0]}],
                        sets=["numerics.dx=0.006", "run.t_end=300", "run.stop_at_rest=false"])
    proc = subprocess.Popen([sys.executable, "main.py", "--sweep", str(path), "--workers", "1"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # SIGINT once the first point's run is stepping (its time series is written at its 200th sample,
    # t = 2 s of 300): not while it still compiles its kernels (an empty Taichi cache)
    deadline = time.time() + 150
    folder = None
    while time.time() < deadline:
        found = list((tmp_path / "out").glob("*/points/p0000/*/timeseries.csv"))
        if found:
            folder = found[0].parents[3]
            break
        time.sleep(0.2)
    assert folder is not None
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, out + err
    assert f"go on with: python main.py --resume {folder}" in out
    rows = sweep.read_results(folder / "results.csv")
    assert [r["status"] for r in rows] == ["not run"] * 3
    # the point's run writes its checkpoint as it stops (after the kernels it is compiling: with an
    # empty Taichi cache on a loaded machine that can take a minute)
    deadline = time.time() + 90
    while time.time() < deadline and not list(folder.glob("points/p0000/*/summary.json")):
        time.sleep(0.5)
    (summary,) = folder.glob("points/p0000/*/summary.json")
    s = json.loads(summary.read_text())
    assert s["status"] == "interrupted" and s["message"] == "stopped by SIGTERM"
    assert sweep.finished_row({"id": "p0000", "values": {}, "dir": str(folder / "points" / "p0000")}) is None


def _die_first_time(point):
    """A runner whose first call for a point kills its worker process."""
    marker = Path(point["dir"]) / "tried"
    Path(point["dir"]).mkdir(parents=True, exist_ok=True)
    if not marker.exists():
        marker.write_text("1")
        os._exit(1)
    return {"point": point["id"], **point["values"], "status": "rest", "SF_mm": 600.0, "message": ""}


@pytest.mark.slow
def test_dead_worker_point_retried_once(tmp_path):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    sw = sweep.load(_write_sweep(tmp_path, [{"key": "material.yield_stress", "values": [50.0, 60.0]}]))
    lines = []
    folder, rows, complete = sweep.run(sw, str(tmp_path / "out"), workers=2, runner=_die_first_time, log=lines.append)
    assert complete and [r["status"] for r in rows] == ["rest", "rest"] and [r["attempts"] for r in rows] == [2, 2]
    assert sum("died; running it again" in ln for ln in lines) == 2


def test_maps_with_a_string_axis_and_a_single_valued_axis(tmp_path):
    """A third axis of strings is named in the map's title; a leading axis of one value gives a line
    along the other axis, at the first value of the rest (not their mean)."""
    sw = sweep.load(_write_sweep(tmp_path, [{"key": "material.yield_stress", "values": [30.0, 60.0]},
                                            {"key": "material.plastic_viscosity", "values": [20.0, 60.0]},
                                            {"key": "scene.cone_wall", "values": ["free_slip", "no_slip"]}]))
    rows = [{"point": p["id"], **p["values"], "status": "rest",
             "SF_mm": 700.0 - p["values"]["material.yield_stress"] + (60.0 if p["values"]["scene.cone_wall"] == "no_slip" else 0)}
            for p in sw.points()]
    assert {m.name for m in sweep.write_maps(sw, rows, tmp_path / "maps")} == {"SF_mm.png"}
    assert sweep.grid(sw, rows, "SF_mm").tolist() == [[670.0, 670.0], [640.0, 640.0]]  # free_slip only
    one = sweep.load(_write_sweep(tmp_path, [{"key": "material.yield_stress", "values": [50.0]},
                                             {"key": "material.plastic_viscosity", "values": [20.0, 50.0, 100.0]},
                                             {"key": "scene.cone_wall", "values": ["free_slip", "no_slip"]}]))
    rows = [{"point": p["id"], **p["values"], "status": "rest", "SF_mm": 600.0 + p["values"]["material.plastic_viscosity"]}
            for p in one.points()]
    assert [m.name for m in sweep.write_maps(one, rows, tmp_path / "maps1")] == ["SF_mm.png"]


def test_a_value_given_twice_is_refused(tmp_path):
    for axis in ({"key": "material.yield_stress", "values": [50, 50.0]},
                 {"key": "material.yield_stress", "start": 50, "stop": 50, "num": 2}):
        with pytest.raises(config.ConfigError, match="a value is given twice"):
            sweep.load(_write_sweep(tmp_path, [axis]))


def test_a_map_over_values_in_any_order(tmp_path):
    """Axis values given out of order: grid() keeps the axes' order, the map sorts them (a contour
    over unsorted nodes folds)."""
    sw = sweep.load(_write_sweep(tmp_path, [{"key": "material.yield_stress", "values": [90.0, 30.0, 60.0]},
                                            {"key": "material.plastic_viscosity", "values": [60.0, 20.0]}]))
    rows = [{"point": p["id"], **p["values"], "status": "rest", "SF_mm": 800.0 - 3 * p["values"]["material.yield_stress"]}
            for p in sw.points()]
    assert sweep.grid(sw, rows, "SF_mm")[:, 0].tolist() == [530.0, 710.0, 620.0]
    assert [m.name for m in sweep.write_maps(sw, rows, tmp_path / "maps")] == ["SF_mm.png"]
