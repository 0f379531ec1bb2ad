"""One run: config -> scene -> solver -> step loop -> metrics and frames -> the run folder.

At rest (``run.stop_at_rest``): after ``rest_min_time`` and once the scene allows it (the slump
cone has cleared the concrete), the largest particle speed is below ``rest_speed`` and the
scene's front (the slump spread) has stayed within ``rest_front_speed * rest_window`` over the
last ``rest_window`` seconds (the range of every sample in that window, not only its two ends).
"""
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import checkpoint, io, metrics, progress, render, report, scenes, vtk
from .scenes.slump_flow_metrics import SlumpFlowMetrics
from .solver import ISPH, SolverError


@dataclass
class RunResult:
    run_dir: Path
    summary: dict
    ok: bool
    final: dict | None = None  # the last snapshot (x, u, p, gammadot, mu, fs, lev, pid of the fluid)


def _interval_times(interval, t_end, extra=()):
    """0, interval, 2 interval, ... up to t_end, and the ``extra`` times up to t_end, sorted."""
    ts = set(round(float(t), 9) for t in extra if t <= t_end)
    if interval > 0:
        n = int(math.floor(t_end / interval + 1e-9))
        ts.update(round(k * interval, 9) for k in range(n + 1))
    return sorted(ts)


def _frame_times(run, t_end):
    return _interval_times(run.frame_interval, t_end, run.frame_times)


def _say(*args):
    print(*args, flush=True)


class _Signals:
    """SIGINT and SIGTERM set a flag that the step loop reads between steps (a step is never cut
    in half); the old handlers come back afterwards."""

    def __init__(self):
        self.caught = None
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.caught = signal.Signals(signum).name

    def __exit__(self, *exc):
        for sig, h in self._old.items():
            signal.signal(sig, h)
        return False


def run(cfg, out_root: str | None = None, log=_say, resume_dir: str | Path | None = None) -> RunResult:
    """Run a config into a new folder under ``out_root`` or, with ``resume_dir``, go on from the
    checkpoint in that folder (written every ``run.checkpoint_interval`` simulated seconds, and on
    SIGINT/SIGTERM), appending to what is there."""
    job = _Run(cfg, log)
    job.set_up(out_root, resume_dir)
    with _Signals() as sigs:
        try:
            while job.sim.t < job.r.t_end - 1e-12 and job.sim.step_count < job.r.max_steps:
                info = job.step()
                at_rest = job.sample(info)
                job.checkpoint_if_due()
                if at_rest:
                    job.status = "rest"
                    break
                if sigs.caught:
                    job.interrupt(sigs.caught)
                    break
                job.progress(info)
        except SolverError as e:
            job.fail(e)
        finally:
            job.bar.close()
    return job.finish()


class _Run:
    """One run's solver, run folder and loop state, and the phases of ``run`` that act on them."""

    def __init__(self, cfg, log):
        """Build the scene and the solver; the loop state of a run at its start."""
        self.t_wall0 = time.perf_counter()
        self.cfg, self.r, self.log = cfg, cfg.run, log
        self.scene = scenes.build(cfg)
        self.sim = ISPH(cfg, self.scene)
        self.status, self.message = "t_end", ""
        self.rows, self.fronts = [], []  # fronts: (t, front)
        self.sample_dt = min(0.01, self.r.t_end / 100)
        self.next_sample, self.next_frame = 0.0, 0
        self.t_first_step, self.wall_before = None, 0.0
        self.frame_t = []  # simulated time of each frame drawn [s]
        self.interactive = log is _say and sys.stdout.isatty()  # a terminal: the progress bar
        self.next_ckpt = self.r.checkpoint_interval if self.r.checkpoint_interval > 0 else math.inf

    # set-up

    def set_up(self, out_root, resume_dir):
        """Open the run folder (a new one, or ``resume_dir`` with its checkpoint loaded), announce
        the run, set up the metrics and the renderer, and draw the frame at t = 0 of a new run."""
        loop = self._resume(resume_dir) if resume_dir is not None else self._fresh(out_root)
        sim, cfg = self.sim, self.cfg
        self.log(f"scc-taichi: {cfg.scene_type}, {sim.state.n_fluid} particles, dx = {cfg.numerics.dx * 1e3:g} mm "
                 f"-> {self.run_dir}")
        self.mets = metrics.for_scene(cfg, self.scene, sim)
        self._set_up_frames()
        self.vtk_ts = _interval_times(self.r.vtk_interval, self.r.t_end)
        self.next_vtk, vtk_entries = 0, []
        if loop is not None:
            self._restore_loop(loop)
            self.next_vtk, vtk_entries = loop.get("next_vtk", 0), loop.get("vtk_entries", [])
        self.vtk = vtk.Writer(self.run_dir, self.scene, sim.table.h_tab.to_numpy(), vtk_entries) if self.vtk_ts else None
        snap = sim.snapshot()
        if loop is None and self.frame_ts and self.frame_ts[0] <= 0.0:
            self.draw(snap, 0.0, views=0.0 in self.r.frame_times)
            self.next_frame = 1
        if loop is None and self.vtk:
            self.vtk.frame(snap, 0.0)
            self.next_vtk = 1
        self.bar = progress.Progress(self.r.t_end, self.r.progress_interval, self.log, self.interactive, sim.t)

    def _fresh(self, out_root):
        """A new run folder with the resolved config (config.json); no loop state."""
        r = self.r
        self.run_dir = io.new_run_dir(out_root or r.output_dir, r.name or self.cfg.scene_type)
        resolved = self.cfg.as_dict()
        resolved["derived"] = self.sim.describe()
        io.write_json(self.run_dir / "config.json", resolved)
        return None

    def _resume(self, resume_dir):
        """Put the checkpoint of ``resume_dir`` into the solver; its loop state."""
        self.run_dir = Path(resume_dir)
        arrays, meta = checkpoint.load(self.run_dir)
        checkpoint.restore(self.sim, arrays, meta)
        self.log(f"scc-taichi: resuming {self.run_dir} at t = {self.sim.t:.3f} s, step {self.sim.step_count}")
        return meta["loop"]

    def _set_up_frames(self):
        """The renderer (when the run renders fields), the colour ranges and the frame times; for an
        axisymmetric scene the section frames mirrored about the axis, for the axisymmetric slump the
        3D view too."""
        r, scene = self.r, self.scene
        self.renderer = self.surface = None
        self.frame_paths = {f: [] for f in r.fields}
        if r.render and r.fields:
            n = len(render.section_points(scene, self.scene.fluid))
            self.renderer = render.Renderer(render.section_view(scene), r.resolution, n, self.cfg.numerics.dx,
                                            r.renderer, len(render.section_outline(scene, 0.0)))
            if self.renderer.notice:
                self.log(self.renderer.notice)
            (self.run_dir / "frames").mkdir(exist_ok=True)
            if isinstance(self.mets, SlumpFlowMetrics):
                self.surface = render.SurfaceView(scene.view[1], scene.view[3], self.renderer)
        self.ranges = render.field_ranges(self.cfg, scene)
        self.frame_ts = _frame_times(r, r.t_end) if self.renderer else []

    def _restore_loop(self, loop):
        """The loop state that ``save_checkpoint`` wrote."""
        self.rows, self.fronts = loop["rows"], [(t, tuple(f) if isinstance(f, (list, tuple)) else (f,)) for t, f in loop["fronts"]]
        self.next_sample, self.next_frame = loop["next_sample"], loop["next_frame"]
        self.t_first_step, self.wall_before = loop["first_step_s"], loop["wall_s"]
        self.next_ckpt = loop["next_checkpoint"]
        for f in self.frame_paths:
            self.frame_paths[f] = [self.run_dir / "frames" / f"{f}_{k:04d}.png" for k in range(loop["frames"])]
        self.frame_t = list(loop.get("frame_t", []))

    # the step loop

    def wall(self):
        """Wall-clock seconds of the run so far, the runs before a resume included."""
        return self.wall_before + time.perf_counter() - self.t_wall0

    def step(self):
        """One solver step (the first one's wall time is kept); its step info."""
        info = self.sim.step()
        if self.t_first_step is None:
            self.t_first_step = time.perf_counter() - self.t_wall0
        return info

    def sample(self, info) -> bool:
        """A time-series row and the front when a sample or a frame is due, and the frame; whether
        the run is at rest (``run.stop_at_rest``)."""
        sim, ft = self.sim, self.frame_ts
        need_frame = self.next_frame < len(ft) and sim.t >= ft[self.next_frame] - 1e-9
        need_vtk = self.next_vtk < len(self.vtk_ts) and sim.t >= self.vtk_ts[self.next_vtk] - 1e-9
        if not (sim.t >= self.next_sample - 1e-12 or need_frame or need_vtk):
            return False
        snap = sim.snapshot()
        row = self.mets.sample(snap, info)
        row["wall_s"] = self.wall()
        self.rows.append(row)
        self.next_sample = sim.t + self.sample_dt
        if len(self.rows) % 200 == 0:  # a long run's time series is readable while it runs
            io.write_csv(self.run_dir / "timeseries.csv", self.rows, self.mets.columns)
        f = self.mets.rest_levels(snap["x"], row)
        if f is not None:
            self.fronts.append((sim.t, f))
        if need_frame:
            self.frame(snap)
        if need_vtk:
            self.vtk.frame(snap, sim.t)
            while self.next_vtk < len(self.vtk_ts) and self.vtk_ts[self.next_vtk] <= sim.t + 1e-9:
                self.next_vtk += 1
        return self.r.stop_at_rest and at_rest(self.cfg, self.mets, snap, row, self.fronts, sim.t)

    def frame(self, snap):
        """Draw the frame due now and skip the frame times it covers (the views too where one of them
        is in ``run.frame_times``)."""
        covered = []
        while self.next_frame < len(self.frame_ts) and self.frame_ts[self.next_frame] <= self.sim.t + 1e-9:
            covered.append(self.frame_ts[self.next_frame])
            self.next_frame += 1
        wanted = {round(float(t), 9) for t in self.r.frame_times}
        self.draw(snap, self.sim.t, views=any(t in wanted for t in covered))

    def draw(self, snap, t, views=False):
        """One PNG per field of ``run.fields`` into frames/; with ``views`` (the axisymmetric slump) the
        top view and the 3D view of the same index."""
        cfg, r, scene = self.cfg, self.r, self.scene
        walls = render.section_outline(scene, t)
        values = {"velocity": np.linalg.norm(snap["u"], axis=1), "pressure": snap["p"],
                  "shear_rate": snap["gammadot"], "viscosity": snap["mu"]}
        x = render.section_points(scene, snap["x"])
        k = len(self.frame_paths[r.fields[0]])
        for f in r.fields:
            img = self.renderer.frame(x, render.section_values(scene, values[f]), f, self.ranges[f], t, walls,
                                      title=cfg.scene_type)
            path = self.run_dir / "frames" / f"{f}_{k:04d}.png"
            io.save_png(path, img)
            self.frame_paths[f].append(path)
        self.frame_t.append(float(t))
        if views and self.surface:
            self.draw_views(snap, t, self.run_dir / "frames", f"_{k:04d}")

    def draw_views(self, snap, t, folder, suffix=""):
        """The axisymmetric slump's top view and 3D view of the free surface (top_view, surface_3d)."""
        r, h = self.mets.profile(snap["x"])
        front = self.mets.front_radius(snap["x"])
        top = render.top_view(r, h, front, self.scene.view[1], self.renderer.layout.plot_h, t, 2 * front)
        io.save_png(folder / f"top_view{suffix}.png", top)
        io.save_png(folder / f"surface_3d{suffix}.png", self.surface.frame(r, h, front, t))

    def checkpoint_if_due(self):
        """A checkpoint every ``run.checkpoint_interval`` simulated seconds."""
        if self.sim.t >= self.next_ckpt - 1e-12:
            self.next_ckpt = self.sim.t + self.r.checkpoint_interval
            self.save_checkpoint()

    def save_checkpoint(self):
        """The solver's state and the loop state (checkpoint.npz, checkpoint.json), and the time series."""
        r = self.r
        n_frames = len(self.frame_paths[r.fields[0]]) if r.fields else 0
        checkpoint.save(self.run_dir, self.sim, {
            "rows": self.rows, "fronts": self.fronts, "next_sample": self.next_sample, "next_frame": self.next_frame,
            "frames": n_frames, "first_step_s": self.t_first_step, "wall_s": self.wall(),
            "next_checkpoint": self.next_ckpt, "frame_t": self.frame_t, "next_vtk": self.next_vtk,
            "vtk_entries": self.vtk.entries if self.vtk else []})
        io.write_csv(self.run_dir / "timeseries.csv", self.rows, self.mets.columns)

    def interrupt(self, signame):
        """Stop on SIGINT/SIGTERM: a checkpoint, and how to go on."""
        self.status, self.message = "interrupted", f"stopped by {signame}"
        self.save_checkpoint()
        self.log(f"interrupted ({signame}) at t = {self.sim.t:.4f} s: checkpoint written; "
                 f"go on with: python main.py --resume {self.run_dir}")

    def fail(self, e):
        """Stop on a solver error (the watchdog): the message, and where the last checkpoint is."""
        self.status, self.message = "failed", str(e)
        self.log(f"error: {self.message}")
        if (self.run_dir / checkpoint.META).exists():
            self.log(f"  the last checkpoint (before the failure) is in {self.run_dir}")

    def progress(self, info):
        """The progress bar (a terminal) or a line every ``run.progress_interval`` wall seconds."""
        self.bar.update(self.sim.t, self.sim.step_count, self.wall(), info)

    # the end

    def finish(self) -> RunResult:
        """The final frame, timeseries.csv, the plots, the GIFs and summary.json, the closing log
        lines; the run's result."""
        sim, r, renderer = self.sim, self.r, self.renderer
        snap = sim.snapshot()
        if renderer and self.status != "interrupted" and (not self.frame_paths[r.fields[0]]
                                                          or self.status in ("rest", "failed")):
            self.draw(snap, sim.t)  # the final state (an interrupted run draws it when it ends)
        if self.vtk and self.status != "interrupted" and (not self.vtk.entries or self.vtk.entries[-1][0] < sim.t - 1e-9):
            self.vtk.frame(snap, sim.t)
        wall = self.wall()
        io.write_csv(self.run_dir / "timeseries.csv", self.rows, self.mets.columns)
        summary = self.summary(snap, wall)
        if self.rows:
            self.mets.plots(self.rows, self.run_dir)
        if self.surface and self.status != "interrupted":
            self.draw_views(snap, sim.t, self.run_dir)  # the final state: top_view.png, surface_3d.png
        if renderer and r.gif:
            for f, paths in self.frame_paths.items():
                if paths:
                    render.save_gif(self.run_dir / f"{f}.gif", paths)
        io.write_json(self.run_dir / "summary.json", summary)
        report.write(self.run_dir, summary, self.cfg.as_dict())
        if renderer:
            renderer.close()
        self._report(summary, wall)
        return RunResult(self.run_dir, summary, self.status in ("rest", "t_end"), snap)

    def _report(self, summary, wall):
        """The closing log lines: how the run ended, and the slump's headline numbers."""
        sim = self.sim
        self.log(f"done ({self.status}) in {wall:.1f} s: {sim.step_count} steps to t = {sim.t:.3f} s; "
                 f"results in {self.run_dir}")
        if "SF_mm" in summary:
            self.log(progress.slump_flow_line(summary))
            return
        for k in ("final_spread_m", "analytic_spread_2d_m", "spread_relative_difference", "T500_s"):
            if k in summary:
                v = summary[k]
                self.log(f"  {k} = {v:.4g}" if isinstance(v, float) else f"  {k} = {v}")

    def summary(self, snap, wall) -> dict:
        """summary.json: the run's status and times, the solver's counters and the scene's metrics."""
        sim = self.sim
        stats = sim.stats()
        head = {k: stats.pop(k) for k in ("steps", "particles", "mirror_particles_last_step")}
        summary = {"scene": self.cfg.scene_type, "status": self.status, "message": self.message, "time_s": sim.t,
                   **head, "walls": len(self.scene.walls), "wall_time_s": wall, "first_step_s": self.t_first_step,
                   "mean_dt_s": sim.t / max(1, sim.step_count),
                   "wall_s_per_simulated_s": wall / sim.t if sim.t > 0 else None,
                   **stats, "renderer": self.renderer.backend if self.renderer else None,
                   "frame_times_s": list(self.frame_t), "vtk_frames": len(self.vtk.entries) if self.vtk else 0}
        summary.update(self.mets.summary(self.rows, snap))
        return summary


def exit_code(result: RunResult) -> int:
    """0 done (rest or t_end), 1 failed (the watchdog stopped it), 130 interrupted."""
    st = result.summary.get("status")
    return 0 if result.ok else (130 if st == "interrupted" else 1)


def at_rest(cfg, mets, snap, row, fronts, t) -> bool:
    """The at-rest test (method.md eq. (47)) at time t: the scene allows it, the largest speed of
    the last sample ``row`` is below run.rest_speed, and each of the scene's rest levels (the front;
    the L-box: the front, H1 and H2) has stayed within rest_front_speed * rest_window over every
    sample of the last rest_window (``fronts``: (t, levels))."""
    r = cfg.run
    if t < r.rest_min_time or not mets.ready_for_rest(t, snap):
        return False
    if row["max_speed"] >= r.rest_speed:
        return False
    if fronts:
        start = [k for k, (tt, _) in enumerate(fronts) if tt <= t - r.rest_window]
        if not start:
            return False
        # every sample of the window, not only its ends: a front particle knocked back by a step
        # can bring the front to where it was two seconds before while it still creeps
        seen = np.array([f for (_, f) in fronts[start[-1]:]])
        if np.any(seen.max(axis=0) - seen.min(axis=0) > r.rest_front_speed * r.rest_window):
            return False
    return True
