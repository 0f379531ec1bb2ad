"""Parameter sweeps: a grid of ordinary runs on Dask distributed (docs/sweeps.md).

A sweep file names a base config, fixed overrides and axes over any config key::

    {"base": "slump_flow.json", "set": ["numerics.dx=0.006"],
     "axes": [{"key": "material.yield_stress", "start": 20, "stop": 120, "num": 5},
              {"key": "material.plastic_viscosity", "values": [20, 50, 100]}]}

The points are the grid of the axes (the first axis varies slowest). Each point is a normal run in
its own process (``python -m scc_taichi``, so a fresh Taichi runtime) and its own folder,
``points/pNNNN/``, under the sweep's folder; a Dask task starts it and turns its summary.json (or
its refusal, exit code 2) into a row of results.csv. A point's Taichi threads are its worker's
share of the machine's cores. A failed or refused point is a row with its message; a point whose
worker dies is run once more; SIGINT stops the sweep, and ``--resume SWEEP_DIR`` runs only the
points without a finished row.
"""
from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import config, io, report
from .config import ConfigError

SWEEP_KEYS = ("base", "set", "axes", "repeats", "output_dir", "name")
REPEAT_KEY = "run.realisation"  # the axis of a sweep's repeats: the maps and the fit average over it
SPACINGS = ("linear", "log")
DONE = ("rest", "t_end", "failed", "refused")  # a row with one of these is final; others are run again
FINISHED = ("rest", "t_end")  # a row whose measures are the run's result
# the measures a row takes from a run's summary.json, where the scene has them
MEASURES = ("SF_mm", "T500_s", "slump_flow_class", "viscosity_class", "final_spread_m", "passing_ratio_PL",
            "H1_m", "H2_m", "T200_s", "T400_s", "apparent_yield_stress_Pa", "analytic_diameter_m",
            "diameter_relative_difference", "analytic_spread_2d_m", "spread_relative_difference", "wall_corrections",
            "steps", "wall_time_s")
# settings of a sweep's runs that change how they run, not what they compute
EXECUTION = (
    "run.render=false", "run.gif=false", "run.vtk_interval=0", "run.progress_interval=0", "run.checkpoint_interval=0")
EXECUTION_KEYS = (*(e.split("=")[0] for e in EXECUTION), "run.threads")  # not an axis: the sweep sets them


@dataclass(frozen=True)
class Sweep:
    """A resolved sweep: the base config (raw, with the sweep's ``set`` applied), the axes as
    (key, values), its name and the folder its sweep folders go under."""
    base: dict
    axes: tuple
    name: str
    output_dir: str
    source: str = ""

    def points(self) -> list[dict]:
        """The grid: each point's id, its axis values and its raw config."""
        out = []
        for k, combo in enumerate(itertools.product(*(v for _, v in self.axes))):
            raw = json.loads(json.dumps(self.base))
            values = {}
            for (key, _), v in zip(self.axes, combo):
                config.apply_override(raw, f"{key}={json.dumps(v)}")
                values[key] = v
            out.append({"id": f"p{k:04d}", "values": values, "config": raw})
        return out

    def mapped(self) -> list:
        """The axes the maps and the fit are drawn over: all but the repeats' (run.realisation)."""
        return [a for a in self.axes if a[0] != REPEAT_KEY]

    def as_dict(self) -> dict:
        return {"source": self.source, "name": self.name, "output_dir": self.output_dir, "base": self.base,
                "axes": [{"key": k, "values": list(v)} for k, v in self.axes]}


def axis_values(where: str, spec) -> list:
    """An axis's values: a list as given, or start / stop / num with linear (default) or log spacing."""
    if isinstance(spec.get("values"), list):
        extra = set(spec) - {"key", "values"}
        if extra or not spec["values"]:
            raise ConfigError(f"{where}: give either values (a non-empty list) or start, stop, num and spacing")
        return list(spec["values"])
    extra = set(spec) - {"key", "start", "stop", "num", "spacing"}
    if extra:
        raise ConfigError(f"{where}.{sorted(extra)[0]}: unknown key; allowed: key, values or start, stop, num, spacing")
    try:
        a, b, n = float(spec["start"]), float(spec["stop"]), spec["num"]
    except (KeyError, TypeError, ValueError):
        raise ConfigError(f"{where}: give values (a list) or numbers start, stop and an integer num") from None
    spacing = spec.get("spacing", "linear")
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError(f"{where}.num: got {n!r}; allowed: an integer >= 1")
    if spacing not in SPACINGS:
        raise ConfigError(f"{where}.spacing: got {spacing!r}; allowed: one of 'linear', 'log'")
    if spacing == "log":
        if a <= 0 or b <= 0:
            raise ConfigError(f"{where}: log spacing needs start and stop > 0")
        return [float(v) for v in np.geomspace(a, b, n)]
    return [float(v) for v in np.linspace(a, b, n)]


def _check_key(where: str, key, base: dict):
    """``key`` is section.key of a parameter that the base config's scene type has."""
    if not isinstance(key, str) or key.count(".") != 1:
        raise ConfigError(f"{where}.key: got {key!r}; allowed: section.key, e.g. material.yield_stress")
    sec, name = key.split(".")
    scene_type = base.get("scene", {}).get("type") if isinstance(base.get("scene"), dict) else None
    params = config.SCENE_PARAMS.get(scene_type, ()) if sec == "scene" else config.SECTIONS.get(sec, ())
    if name not in {p.key for p in params}:
        raise ConfigError(f"{where}.key: {key!r} is not a parameter of a {scene_type} config")


def load(path: str | Path) -> Sweep:
    """Read and check a sweep file (one-line ConfigError on anything wrong)."""
    path = Path(path)
    raw = config.read_object(path, "--sweep", SWEEP_KEYS, "sweep")
    if not isinstance(raw.get("base"), str):
        raise ConfigError("sweep.base: missing; allowed: the path of a config (relative to the sweep file)")
    base_path = (path.parent / raw["base"]) if not Path(raw["base"]).is_absolute() else Path(raw["base"])
    base = config.read_json(base_path, "sweep.base")
    if not isinstance(base, dict):
        raise ConfigError(f"sweep.base: {base_path} is not a config object")
    base.pop("derived", None)
    sets = raw.get("set", [])
    if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
        raise ConfigError("sweep.set: allowed: a list of 'section.key=value' strings")
    for s in sets:
        config.apply_override(base, s)
    config.from_dict(base, str(base_path))  # the base itself must be a valid config
    axes_raw = raw.get("axes")
    if not isinstance(axes_raw, list) or not axes_raw:
        raise ConfigError("sweep.axes: missing; allowed: a list of {key, values} or {key, start, stop, num, spacing}")
    axes, seen = [], set()
    for i, spec in enumerate(axes_raw):
        where = f"sweep.axes[{i}]"
        if not isinstance(spec, dict):
            raise ConfigError(f"{where}: must be an object with key and values (or start, stop, num)")
        _check_key(where, spec.get("key"), base)
        if spec["key"] in seen:
            raise ConfigError(f"{where}.key: {spec['key']} is swept twice")
        if spec["key"] in EXECUTION_KEYS:
            raise ConfigError(f"{where}.key: {spec['key']} is set by the sweep for every point (how a point runs, not "
                              "what it computes); allowed: any other key")
        seen.add(spec["key"])
        values = axis_values(where, spec)
        if len({float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else json.dumps(v)
                for v in values}) < len(values):
            raise ConfigError(f"{where}: a value is given twice ({spec['key']}: {values}); allowed: distinct values "
                              "(a mix run again is a repeat: sweep.repeats)")
        axes.append((spec["key"], tuple(values)))
    repeats = raw.get("repeats", 1)
    if not isinstance(repeats, int) or isinstance(repeats, bool) or not 1 <= repeats <= 100:
        raise ConfigError(f"sweep.repeats: got {repeats!r}; allowed: an integer in [1, 100]")
    if repeats > 1:
        if REPEAT_KEY in seen:
            raise ConfigError(f"sweep.repeats: {REPEAT_KEY} is also an axis; give one of the two")
        axes.append((REPEAT_KEY, tuple(range(repeats))))
    name = raw.get("name", path.stem)
    out = raw.get("output_dir", "outputs/sweeps")
    if not isinstance(name, str) or not isinstance(out, str):
        raise ConfigError("sweep.name, sweep.output_dir: allowed: strings")
    return Sweep(base, tuple(axes), name, out, str(path))


def from_folder(sweep_dir: str | Path) -> Sweep:
    """The sweep that a sweep folder's sweep.json records (for --resume)."""
    d = config.read_json(Path(sweep_dir) / "sweep.json", "--resume")
    return Sweep(d["base"], tuple((a["key"], tuple(a["values"])) for a in d["axes"]), d["name"], d["output_dir"],
                 d.get("source", ""))


# ----------------------------------------------------------------------------------------------
# One point: a task on a worker
# ----------------------------------------------------------------------------------------------

def _die_with_parent():
    """Linux: the run gets SIGTERM (checkpoint and stop) when the worker that started it dies."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _latest_summary(point_dir: Path, before=frozenset()) -> tuple[Path | None, dict | None]:
    """The newest run folder under a point's folder that has a summary.json, and the summary; with
    ``before`` (the run folders there before a run), only a folder that run made."""
    found = sorted(f for f in point_dir.glob("*/summary.json") if f.parent not in before)
    if not found:
        return None, None
    return found[-1].parent, json.loads(found[-1].read_text())


def row_from_summary(point: dict, summary: dict, run_dir: Path) -> dict:
    """A results.csv row from a run's summary.json."""
    row = {"point": point["id"], **point["values"], "status": summary.get("status"),
           "message": summary.get("message", ""), "run_dir": str(run_dir)}
    row.update({k: summary[k] for k in MEASURES if k in summary})
    return row


def run_point(point: dict) -> dict:
    """Run one point (a Dask task): write its config into ``point["dir"]``, run it as
    ``python -m scc_taichi`` with ``point["threads"]`` Taichi threads, and return its row. Exit code
    0 or 1 (the watchdog stopped it: status failed) or 130 (interrupted): the row is made from the run's
    summary.json; 2: the config was refused, status refused with the error line; anything else (the
    process crashed): status crashed with the end of its output."""
    d = Path(point["dir"])
    d.mkdir(parents=True, exist_ok=True)
    cfg_path = d / "config_in.json"
    io.write_json(cfg_path, point["config"])
    sets = [*EXECUTION, f"run.threads={point['threads']}"]
    cmd = [sys.executable, "-m", "scc_taichi", "--config", str(cfg_path), "--out", str(d)]
    cmd += [a for s in sets for a in ("--set", s)]
    env = dict(os.environ, TI_NUM_THREADS=str(point["threads"]), MPLBACKEND="Agg",
               PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")]))
    before = frozenset(p for p in d.iterdir() if p.is_dir())
    t0 = time.perf_counter()
    with open(d / "log.txt", "w") as log:
        proc = subprocess.run(cmd, stdout=log, stderr=subprocess.PIPE, text=True, env=env,
                              preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        log.write(proc.stderr)
    wall = time.perf_counter() - t0
    run_dir, summary = _latest_summary(d, before)  # not an earlier attempt's (a crash exits 1 as well)
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    if proc.returncode == 2:
        msg = lines[-1].removeprefix("error: ") if lines else "refused"
        row = {"point": point["id"], **point["values"], "status": "refused", "message": msg, "run_dir": ""}
    elif proc.returncode in (0, 1, 130) and summary is not None:
        row = row_from_summary(point, summary, run_dir)
    else:
        tail = " | ".join(lines[-3:]) if lines else ""
        row = {"point": point["id"], **point["values"], "status": "crashed",
               "message": f"exit code {proc.returncode}: {tail}"[:500], "run_dir": str(run_dir or "")}
    row["point_wall_s"] = wall
    return row


def finished_row(point: dict) -> dict | None:
    """The point's final row (row.json, or a finished summary.json that the sweep had not yet
    recorded when it stopped); None when the point has to be run (again)."""
    d = Path(point["dir"])
    if (d / "row.json").exists():
        row = json.loads((d / "row.json").read_text())
        if row.get("status") in DONE:
            return row
    run_dir, summary = _latest_summary(d)
    if summary is not None and summary.get("status") in DONE:
        return row_from_summary(point, summary, run_dir)
    return None


# ----------------------------------------------------------------------------------------------
# Execution on Dask distributed
# ----------------------------------------------------------------------------------------------

def machine_cores() -> int:
    """The cores this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class Cluster:
    """A Dask client: on a LocalCluster of ``workers`` one-thread worker processes (default one per
    core), or on the existing scheduler at ``address`` (its workers as they are)."""

    def __init__(self, address: str | None = None, workers: int | None = None):
        import logging

        import dask
        from distributed import Client, LocalCluster

        self.local = None
        if address:
            self.client = Client(address, timeout="30s")
        else:
            # a dead worker fails its task at once (run_points retries the point itself, once), and a
            # worker holds only the task it runs, so that no queued point dies with it
            dask.config.set({"distributed.scheduler.allowed-failures": 0,
                             "distributed.scheduler.worker-saturation": 1.0})
            self.local = LocalCluster(n_workers=workers or machine_cores(), threads_per_worker=1, processes=True,
                                      dashboard_address=":0", silence_logs=logging.ERROR)
            self.client = Client(self.local)

    def slots(self) -> int:
        """Points that run at once: the task threads of all workers."""
        return max(1, sum(self.client.nthreads().values()))

    def threads_per_point(self) -> int:
        """Taichi threads for each point: on every host its cores over the task threads of the
        workers there (one on a LocalCluster with a worker per core), the least over the hosts."""
        cores = self.client.run(machine_cores)
        hosts: dict[str, list[int]] = {}
        for addr, n in self.client.nthreads().items():
            host = addr.rsplit(":", 1)[0]
            c, s = hosts.get(host, [0, 0])
            hosts[host] = [max(c, cores.get(addr, 1)), s + n]
        return max(1, min((c // max(1, s) for c, s in hosts.values()), default=1))

    def close(self):
        self.client.close()
        if self.local is not None:
            self.local.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _clock(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Progress:
    """The sweep's progress line: points done (of them failed), running, waiting, and the ETA from the
    throughput measured so far (points finished by this invocation per wall second)."""

    def __init__(self, total: int, done_before: int, slots: int, log):
        self.total, self.before, self.slots, self.log = total, done_before, slots, log
        self.t0 = time.perf_counter()
        self.done = self.failed = 0

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        left = self.total - self.before - self.done
        running = min(left, self.slots)
        eta = _clock(left * elapsed / self.done) if self.done else "after the first point"
        return (f"sweep: {self.before + self.done}/{self.total} done ({self.failed} failed), {running} running, "
                f"{left - running} waiting; {_clock(elapsed)} elapsed, ETA {eta}")


def run_points(points: list[dict], cluster: Cluster, record, log=print, runner=run_point,
               progress_interval: float = 10.0, done_before: int = 0) -> bool:
    """Run the points on the cluster, ``record(row)`` as each one ends; a point whose worker died is
    submitted once more (a second death is a crashed row). False when SIGINT stopped it (the points
    not finished are cancelled; their runs get SIGTERM with their workers and stop with a checkpoint)."""
    from distributed.scheduler import KilledWorker

    client = cluster.client
    prog = Progress(len(points) + done_before, done_before, cluster.slots(), log)
    tag = f"{os.getpid()}-{time.time_ns()}"
    futures = {}
    for p in points:
        futures[client.submit(runner, p, key=f"scc-point-{p['id']}-{tag}-1", pure=False)] = (p, 1)
    last = time.perf_counter()
    log(prog.line())
    # SIGINT sets a flag the loop reads (a KeyboardInterrupt raised inside the Dask client's calls
    # could be swallowed there: a sweep once ran on to its end after Ctrl-C)
    stop = []
    old_handler = signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    try:
        while futures:
            if stop:
                raise KeyboardInterrupt
            time.sleep(0.2)
            for f in [f for f in futures if f.done()]:
                p, attempt = futures.pop(f)
                try:
                    row = f.result()
                except KilledWorker as e:
                    if attempt == 1:
                        log(f"sweep: the worker running {p['id']} died; running it again")
                        futures[client.submit(runner, p, key=f"scc-point-{p['id']}-{tag}-2", pure=False)] = (p, 2)
                        continue
                    row = {"point": p["id"], **p["values"], "status": "crashed",
                           "message": f"its worker died twice ({e.__class__.__name__})"}
                except Exception as e:  # a fault of the task itself, not of the run
                    row = {"point": p["id"], **p["values"], "status": "crashed",
                           "message": f"{e.__class__.__name__}: {e}"[:500]}
                row["attempts"] = attempt
                record(row)
                prog.done += 1
                prog.failed += row["status"] not in FINISHED
                log(f"  {p['id']} {_values_text(p['values'])}: {row['status']}"
                    + (f" ({row['message']})" if row.get("message") else ""))
                log(prog.line())
                last = time.perf_counter()
            if progress_interval and time.perf_counter() - last > progress_interval:
                log(prog.line())
                last = time.perf_counter()
    except KeyboardInterrupt:
        client.cancel(list(futures))
        return False
    finally:
        signal.signal(signal.SIGINT, old_handler)
    return True


def _values_text(values: dict) -> str:
    return ", ".join(f"{k.split('.')[-1]} = {v:g}" if isinstance(v, (int, float)) else f"{k.split('.')[-1]} = {v}"
                     for k, v in values.items())


# ----------------------------------------------------------------------------------------------
# results.csv and the maps
# ----------------------------------------------------------------------------------------------

def columns(sweep: Sweep, rows: list[dict]) -> list[str]:
    """results.csv's columns: the point, the inputs, its status, the measures that some row has, the
    run's steps and wall time, the point's wall time (process start and compile included), attempts,
    the message and the run folder."""
    have = {k for r in rows for k, v in r.items() if v is not None}
    measures = [k for k in MEASURES if k in have and k not in ("steps", "wall_time_s")]
    return (["point", *(k for k, _ in sweep.axes), "status", *measures, "steps", "wall_time_s", "point_wall_s",
             "attempts", "message", "run_dir"])


def read_results(path: str | Path) -> list[dict]:
    """results.csv as rows of numbers (float where a cell parses as one), strings and None (empty)."""
    import csv

    def cell(v):
        if v == "":
            return None
        try:
            return float(v)
        except ValueError:
            return v

    with open(path, newline="") as f:
        return [{k: cell(v) for k, v in r.items()} for r in csv.DictReader(f)]


# measure: (label, class boundaries as (value, 'below|above') for the map: SF rounded to 10 mm as
# report.slump_flow_class rounds it, so the SF1|SF2 boundary is at 655 mm)
SF_BOUNDS = [(report.SF_CLASSES[0][1] - 5, f"|{report.SF_CLASSES[0][0]}")] + [
    ((a[2] + b[1]) / 2, f"{a[0]}|{b[0]}") for a, b in zip(report.SF_CLASSES, report.SF_CLASSES[1:])] + [
    (report.SF_CLASSES[-1][2] + 5, f"{report.SF_CLASSES[-1][0]}|")]
MAPS = {
    "SF_mm": ("slump-flow diameter SF [mm]", SF_BOUNDS),
    "T500_s": ("T500 [s]", [(report.VS_T500_S, "VS1|VS2")]),
    "final_spread_m": ("final plane spread [m]", []),
    "passing_ratio_PL": ("passing ratio PL", [(report.PA_PL_MIN, "PL = 0.80 (PA1 2 bars, PA2 3 bars)")]),
    "T200_s": ("T200 [s]", []),
    "T400_s": ("T400 [s]", []),
    "diameter_relative_difference": ("SF against Roussel & Coussot [-]", []),
}


def _label(key: str) -> str:
    return {"material.yield_stress": "yield stress tau_y [Pa]",
            "material.plastic_viscosity": "plastic viscosity mu_p [Pa s]"}.get(key, key)


def _is_log(values) -> bool:
    v = np.asarray(values, float)
    if len(v) < 3 or np.any(v <= 0):
        return False
    return bool(np.allclose(np.diff(np.log(v)), np.log(v[1] / v[0]), rtol=1e-6)
                and not np.allclose(np.diff(v), v[1] - v[0], rtol=1e-6))


def _axis_scale(axis, set_scale, values):
    """A log axis where the values are log-spaced, ticked at the values in plain numbers."""
    if _is_log(values):
        from matplotlib.ticker import FixedLocator, NullLocator

        set_scale("log")
        axis.set_major_locator(FixedLocator(list(values)))
        axis.set_major_formatter(lambda v, _: f"{v:.3g}")
        axis.set_minor_locator(NullLocator())


def grid(sweep: Sweep, rows: list[dict], key: str):
    """The measure ``key`` over the two leading axes as an array [len(axis 0), len(axis 1)] (NaN where
    no point finished, status rest or t_end, with a value): the mean over the repeats (the axis
    run.realisation) that finished, at the first value of any other further axis."""
    axes = sweep.mapped()
    (_, v0), (_, v1) = axes[:2]
    z = np.full((len(v0), len(v1)), np.nan)
    for (i, j), ys in _cells(axes, axes[:2], rows, key).items():
        z[i, j] = np.mean(ys)
    return z


def _cells(axes, drawn, rows, key) -> dict[tuple, list]:
    """The finished rows' values of ``key`` by their indices along the ``drawn`` axes, the rows at the
    first value of every other axis of ``axes`` (the repeats' axis is not among them: its runs share a
    cell)."""
    out: dict[tuple, list] = {}
    for r in rows:
        if not isinstance(r.get(key), (int, float)) or r.get("status") not in FINISHED:
            continue
        if any(_index(v, r.get(k)) != 0 for k, v in axes if (k, v) not in drawn):
            continue
        idx = tuple(_index(v, r.get(k)) for k, v in drawn)
        if None not in idx:
            out.setdefault(idx, []).append(r[key])
    return out


def _index(values, v) -> int | None:
    """The index of ``v`` among an axis's values (numbers to results.csv's 7 digits), or None."""
    for i, a in enumerate(values):
        if a == v or (isinstance(a, (int, float)) and isinstance(v, (int, float)) and math.isclose(a, v, rel_tol=1e-6)):
            return i
    return None


def write_maps(sweep: Sweep, rows: list[dict], folder: Path) -> list[Path]:
    """maps/<measure>.png: each measure over the two leading axes as filled contours, the EN 206 class
    boundaries drawn as labelled lines, the points as dots (a cross where it failed); with one
    axis, the measure along it."""
    from .metrics import figure, save_figure

    folder.mkdir(exist_ok=True)
    out = []
    axes = sweep.mapped()
    repeats = dict(sweep.axes).get(REPEAT_KEY)
    line = len(axes) == 1 or min(len(v) for _, v in axes[:2]) < 2
    # a line along the first axis with more than one value; else a map over the two leading axes
    drawn = [next((a for a in axes if len(a[1]) > 1), axes[0])] if line else axes[:2]
    numeric = all(all(isinstance(v, (int, float)) for v in vals) for _, vals in drawn)
    for key, (label, bounds) in MAPS.items():
        if not any(isinstance(r.get(key), (int, float)) and r.get("status") in FINISHED for r in rows) or not numeric:
            continue
        fig, ax = figure((7, 5))
        if line:
            (k0, v0), = drawn
            ys = {i: v for (i,), v in _cells(axes, drawn, rows, key).items()}
            pts = sorted((v0[i], float(np.mean(ys[i]))) for i in ys)  # along the axis, in any order given
            ax.plot(*zip(*pts), "o-", label=f"mean of {len(repeats)} realisations" if repeats else None)
            if repeats:
                ax.plot([v0[i] for i in sorted(ys) for _ in ys[i]], [y for i in sorted(ys) for y in ys[i]], "k.",
                        ms=3, label="each realisation")
                ax.legend(fontsize=8)
            for b, name in bounds:
                ax.axhline(b, color="k", ls="--", lw=1)
                ax.annotate(name, (pts[0][0], b), fontsize=8)
            ax.set_xlabel(_label(k0))
            ax.set_ylabel(label)
            _axis_scale(ax.xaxis, ax.set_xscale, v0)
        else:
            (k0, v0), (k1, v1) = axes[:2]
            o0, o1 = np.argsort(v0), np.argsort(v1)  # values in any order: the contours want them sorted
            z = grid(sweep, rows, key)[o0][:, o1]
            v0, v1 = [v0[i] for i in o0], [v1[i] for i in o1]
            X, Y = np.meshgrid(v0, v1, indexing="ij")
            zm = np.ma.masked_invalid(z)
            if zm.count() >= 4 and np.nanmax(z) > np.nanmin(z):
                cf = ax.contourf(X, Y, zm, levels=12, cmap="viridis")
                fig.colorbar(cf, ax=ax, label=label)
                lines = [b for b, _ in bounds if np.nanmin(z) < b < np.nanmax(z)]
                if lines:
                    cs = ax.contour(X, Y, zm, levels=lines, colors="w", linewidths=1.6, linestyles="--")
                    names = {b: n for b, n in bounds}
                    ax.clabel(cs, fmt=lambda v: names.get(v, f"{v:g}"), fontsize=8)
            ok = np.isfinite(z)
            ax.plot(X[ok], Y[ok], "k.", ms=4)
            ax.plot(X[~ok], Y[~ok], "rx", ms=7, label="failed / no value")
            if (~ok).any():
                ax.legend(loc="upper right", fontsize=8)
            ax.set_xlabel(_label(k0))
            ax.set_ylabel(_label(k1))
            _axis_scale(ax.xaxis, ax.set_xscale, v0)
            _axis_scale(ax.yaxis, ax.set_yscale, v1)
            extra = ", ".join([_values_text({k: v[0]}) for k, v in axes[2:]]
                              + ([f"mean of {len(repeats)} realisations"] if repeats else []))
            ax.set_title(label + (f" ({extra})" if extra else ""))
        out.append(save_figure(fig, folder / f"{key}.png"))
    return out


# ----------------------------------------------------------------------------------------------
# The command
# ----------------------------------------------------------------------------------------------

def run(sweep: Sweep, out_root: str | None = None, scheduler: str | None = None, workers: int | None = None,
        resume_dir: str | Path | None = None, log=print, runner=run_point, progress_interval: float = 10.0,
        threads: int | None = None):
    """Run (or, with ``resume_dir``, finish) a sweep; its folder, rows and whether it ran to the end.
    results.csv is rewritten as each point ends, the maps at the end (also after SIGINT). ``threads``:
    each point's Taichi threads (default :meth:`Cluster.threads_per_point`; benchmarks.sweep sets 1)."""
    if resume_dir is not None:
        folder = Path(resume_dir)
    else:
        folder = io.new_run_dir(out_root or sweep.output_dir, sweep.name)
        io.write_json(folder / "sweep.json", sweep.as_dict())
    points = sweep.points()
    for p in points:
        p["dir"] = str(folder / "points" / p["id"])
    rows = {p["id"]: finished_row(p) if resume_dir is not None else None for p in points}
    todo = [p for p in points if rows[p["id"]] is None]
    done_before = len(points) - len(todo)
    log(f"sweep {sweep.name}: {len(points)} points over {', '.join(k for k, _ in sweep.axes)} -> {folder}"
        + (f" ({done_before} finished before, {len(todo)} to run)" if resume_dir is not None else ""))

    def table():
        return [rows[p["id"]] or {"point": p["id"], **p["values"], "status": "not run"} for p in points]

    def record(row):
        rows[row["point"]] = row
        (folder / "points" / row["point"]).mkdir(parents=True, exist_ok=True)  # a task that failed before its run
        io.write_json(folder / "points" / row["point"] / "row.json", row)
        all_rows = table()
        io.write_csv(folder / "results.csv", all_rows, columns(sweep, all_rows))

    complete = True
    if todo:
        try:
            with Cluster(scheduler, workers) as cluster:
                threads = threads or cluster.threads_per_point()
                for p in todo:
                    p["threads"] = threads
                log(f"sweep: {cluster.slots()} points at a time, {threads} Taichi thread(s) each"
                    + (f", on {scheduler}" if scheduler else ", on a LocalCluster"))
                complete = run_points(todo, cluster, record, log, runner, progress_interval, done_before)
        except KeyboardInterrupt:  # Ctrl-C while the cluster starts or stops (run_points handles its own)
            complete = False
    all_rows = table()
    io.write_csv(folder / "results.csv", all_rows, columns(sweep, all_rows))
    if len(sweep.axes):
        write_maps(sweep, all_rows, folder / "maps")
    failed = sum(r["status"] not in (*FINISHED, "not run") for r in all_rows)
    if complete:
        log(f"sweep done: {len(points)} points, {failed} failed; {folder / 'results.csv'}, maps in {folder / 'maps'}")
    else:
        log(f"sweep interrupted: {sum(r['status'] in DONE for r in all_rows)} of {len(points)} points finished; "
            f"go on with: python main.py --resume {folder}")
    return folder, all_rows, complete
