"""One run: config -> scene -> solver -> step loop -> metrics and frames -> the run folder.

At rest (``run.stop_at_rest``): after ``rest_min_time`` and once the scene allows it (the slump
cone has cleared the concrete), the largest particle speed is below ``rest_speed`` and the
scene's front (the slump spread) has stayed within ``rest_front_speed * rest_window`` over the
last ``rest_window`` seconds (the range of every sample in that window, not only its two ends).
"""
import math
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import checkpoint, io, metrics, render, scenes
from .solver import ISPH, SolverError


@dataclass
class RunResult:
    run_dir: Path
    summary: dict
    ok: bool
    final: dict | None = None  # the last snapshot (x, u, p, gammadot, mu, fs, lev, pid of the fluid)


def _frame_times(run, t_end):
    ts = set(round(float(t), 9) for t in run.frame_times if t <= t_end)
    if run.frame_interval > 0:
        n = int(math.floor(t_end / run.frame_interval + 1e-9))
        ts.update(round(k * run.frame_interval, 9) for k in range(n + 1))
    return sorted(ts)


def _fmt_eta(seconds):
    if not math.isfinite(seconds):
        return "?"
    m, s = divmod(int(seconds), 60)
    return f"{m}:{s:02d}"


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


NU_AT_REST_MIN = 1e-3  # m^2/s: below it a resting free surface is not stable (benchmarks.projection_modes)


def low_viscosity_notice(cfg) -> str:
    """One line for a Newtonian liquid thin enough that a free surface at rest goes unstable."""
    m = cfg.material
    nu = m.plastic_viscosity / m.density
    if m.yield_stress > 0 or nu >= NU_AT_REST_MIN:
        return ""
    head = f"notice: nu = mu_p / rho = {nu:.2g} m^2/s is below {NU_AT_REST_MIN:g} m^2/s (README, 'Stability'): "
    if cfg.numerics.pressure_gradient == "corrected":
        return head + ("too thin to damp the free-surface mode of the corrected pressure gradient, expect a blow-up "
                       "after a few hundred steps; flows run with numerics.pressure_gradient = symmetric and "
                       "numerics.negative_pressure = clamp, as configs/dam_break.json does")
    return head + ("with the symmetric pressure gradient flows run (the dam break is validated), but a free surface "
                   "at rest is not held")


def run(cfg, out_root: str | None = None, log=_say, resume_dir: str | Path | None = None) -> RunResult:
    """Run a config into a new folder under ``out_root`` or, with ``resume_dir``, go on from the
    checkpoint in that folder (written every ``run.checkpoint_interval`` simulated seconds, and on
    SIGINT/SIGTERM), appending to what is there."""
    t_wall0 = time.perf_counter()
    scene = scenes.build(cfg)
    sim = ISPH(cfg, scene)
    r = cfg.run
    loop = None
    if resume_dir is not None:
        run_dir = Path(resume_dir)
        arrays, meta = checkpoint.load(run_dir)
        checkpoint.restore(sim, arrays, meta)
        loop = meta["loop"]
        log(f"scc-taichi: resuming {run_dir} at t = {sim.t:.3f} s, step {sim.step_count}")
    else:
        run_dir = io.new_run_dir(out_root or r.output_dir, r.name or cfg.scene_type)
        resolved = cfg.as_dict()
        resolved["derived"] = sim.describe()
        io.write_json(run_dir / "config.json", resolved)
    log(f"scc-taichi: {cfg.scene_type}, {sim.state.n_fluid} particles, dx = {cfg.numerics.dx * 1e3:g} mm -> {run_dir}")
    note = low_viscosity_notice(cfg)
    if note:
        log(note)

    mets = metrics.for_scene(cfg, scene, sim)
    renderer = None
    frame_paths = {f: [] for f in r.fields}
    if r.render and r.fields:
        renderer = render.Renderer(scene.view, r.resolution, sim.state.n_fluid, cfg.numerics.dx, r.renderer,
                                   len(render.outline(scene, 0.0)))
        if renderer.notice:
            log(renderer.notice)
        (run_dir / "frames").mkdir(exist_ok=True)
    ranges = render.field_ranges(cfg, scene)
    frame_ts = _frame_times(r, r.t_end) if renderer else []
    next_frame = 0

    rows = []
    fronts = []  # (t, front)
    sample_dt = min(0.01, r.t_end / 100)
    next_sample = 0.0
    status, message = "t_end", ""
    last_progress = time.perf_counter()
    t_first_step = None
    wall_before = 0.0
    next_ckpt = r.checkpoint_interval if r.checkpoint_interval > 0 else math.inf
    if loop is not None:
        rows, fronts = loop["rows"], [tuple(f) for f in loop["fronts"]]
        next_sample, next_frame, t_first_step = loop["next_sample"], loop["next_frame"], loop["first_step_s"]
        wall_before, next_ckpt = loop["wall_s"], loop["next_checkpoint"]
        for f in frame_paths:
            frame_paths[f] = [run_dir / "frames" / f"{f}_{k:04d}.png" for k in range(loop["frames"])]

    def draw(snap, t):
        walls = render.outline(scene, t)
        values = {"velocity": np.linalg.norm(snap["u"], axis=1), "pressure": snap["p"],
                  "shear_rate": snap["gammadot"], "viscosity": snap["mu"]}
        k = len(frame_paths[r.fields[0]])
        for f in r.fields:
            img = renderer.frame(snap["x"], values[f], f, ranges[f], t, walls, title=cfg.scene_type)
            path = run_dir / "frames" / f"{f}_{k:04d}.png"
            io.save_png(path, img)
            frame_paths[f].append(path)

    def save_checkpoint():
        n_frames = len(frame_paths[r.fields[0]]) if r.fields else 0
        checkpoint.save(run_dir, sim, {"rows": rows, "fronts": fronts, "next_sample": next_sample,
                                       "next_frame": next_frame, "frames": n_frames, "first_step_s": t_first_step,
                                       "wall_s": wall_before + time.perf_counter() - t_wall0,
                                       "next_checkpoint": next_ckpt})
        io.write_csv(run_dir / "timeseries.csv", rows, mets.columns)

    snap = sim.snapshot()
    if loop is None and frame_ts and frame_ts[0] <= 0.0:
        draw(snap, 0.0)
        next_frame = 1
    with _Signals() as sigs:
        try:
            while sim.t < r.t_end - 1e-12 and sim.step_count < r.max_steps:
                info = sim.step()
                if t_first_step is None:
                    t_first_step = time.perf_counter() - t_wall0
                need_frame = next_frame < len(frame_ts) and sim.t >= frame_ts[next_frame] - 1e-9
                at_rest = False
                if sim.t >= next_sample - 1e-12 or need_frame:
                    snap = sim.snapshot()
                    row = mets.sample(snap, info)
                    row["wall_s"] = wall_before + time.perf_counter() - t_wall0
                    rows.append(row)
                    next_sample = sim.t + sample_dt
                    if len(rows) % 200 == 0:  # a long run's time series is readable while it runs
                        io.write_csv(run_dir / "timeseries.csv", rows, mets.columns)
                    f = mets.front(snap["x"])
                    if f is not None:
                        fronts.append((sim.t, f))
                    if need_frame:
                        draw(snap, sim.t)
                        while next_frame < len(frame_ts) and frame_ts[next_frame] <= sim.t + 1e-9:
                            next_frame += 1
                    at_rest = r.stop_at_rest and _at_rest(cfg, mets, snap, row, fronts, sim.t)
                if sim.t >= next_ckpt - 1e-12:
                    next_ckpt = sim.t + r.checkpoint_interval
                    save_checkpoint()
                if at_rest:
                    status = "rest"
                    break
                if sigs.caught:
                    status, message = "interrupted", f"stopped by {sigs.caught}"
                    save_checkpoint()
                    log(f"interrupted ({sigs.caught}) at t = {sim.t:.4f} s: checkpoint written; "
                        f"go on with: python main.py --resume {run_dir}")
                    break
                now = time.perf_counter()
                if r.progress_interval > 0 and now - last_progress >= r.progress_interval:
                    last_progress = now
                    el = now - t_wall0
                    eta = el / sim.t * (r.t_end - sim.t) if sim.t > 0 else float("inf")
                    log(f"  t = {sim.t:7.3f} s  step {sim.step_count:6d}  dt = {info.dt:.2e} s  "
                        f"PPE {info.ppe_iter:4d} it  visc {info.visc_iter:4d} it  max|u| = {info.max_speed:.3f} m/s  "
                        f"wall {el:6.1f} s  ETA <= {_fmt_eta(eta)}")
        except SolverError as e:
            status, message = "failed", str(e)
            log(f"error: {message}")
            if (run_dir / checkpoint.META).exists():
                log(f"  the last checkpoint (before the failure) is in {run_dir}")

    snap = sim.snapshot()
    if renderer and status != "interrupted" and (not frame_paths[r.fields[0]] or status in ("rest", "failed")):
        draw(snap, sim.t)  # the final state (an interrupted run draws it when it ends)
    wall = wall_before + time.perf_counter() - t_wall0
    cols = mets.columns
    io.write_csv(run_dir / "timeseries.csv", rows, cols)
    summary = {"scene": cfg.scene_type, "status": status, "message": message, "time_s": sim.t,
               "steps": sim.step_count, "particles": sim.state.n_fluid,
               "mirror_particles_last_step": sim.last.n_images if sim.last else 0,
               "walls": len(scene.walls), "wall_time_s": wall, "first_step_s": t_first_step,
               "mean_dt_s": sim.t / max(1, sim.step_count),
               "wall_s_per_simulated_s": wall / sim.t if sim.t > 0 else None,
               "us_per_particle_step": 1e6 * sum(sim.timings.values()) / max(1, sim.step_count * sim.state.n_fluid),
               "stage_seconds": dict(sim.timings), "cg_shortfalls": dict(sim.cg_shortfalls),
               "cg_iterations_per_step": {k: v / max(1, sim.step_count) for k, v in sim.cg_iterations.items()},
               "wall_corrections": sim.wall_corrections, "steps_redone": sim.redos,
               "viscous_deflation_fallbacks": sim.visc_deflation_fallbacks,
               # the PPE's CG on two threads (numerics.two_thread_cg): whether it ran so at the end,
               # and the solves whose barrier waited in vain and were redone serially
               "two_thread_cg": sim.cg_p.two_threads, "two_thread_cg_failures": sim.cg_p.par_failures,
               "steps_by_dt_bound": {k: v for k, v in sim.dt_bounds.items() if v},
               "renderer": renderer.backend if renderer else None}
    summary.update(mets.summary(rows, snap))
    if rows:
        mets.plots(rows, run_dir)
    if renderer and r.gif:
        for f, paths in frame_paths.items():
            if paths:
                render.save_gif(run_dir / f"{f}.gif", paths)
    io.write_json(run_dir / "summary.json", summary)
    if renderer:
        renderer.close()
    log(f"done ({status}) in {wall:.1f} s: {sim.step_count} steps to t = {sim.t:.3f} s; results in {run_dir}")
    for k in ("final_spread_m", "analytic_spread_2d_m", "spread_relative_difference", "T500_s"):
        if k in summary:
            v = summary[k]
            log(f"  {k} = {v:.4g}" if isinstance(v, float) else f"  {k} = {v}")
    return RunResult(run_dir, summary, status in ("rest", "t_end"), snap)


def exit_code(result: RunResult) -> int:
    """0 done (rest or t_end), 1 failed (the watchdog stopped it), 130 interrupted."""
    st = result.summary.get("status")
    return 0 if result.ok else (130 if st == "interrupted" else 1)


def _at_rest(cfg, mets, snap, row, fronts, t) -> bool:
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
        seen = [f for (_, f) in fronts[start[-1]:]]
        if max(seen) - min(seen) > r.rest_front_speed * r.rest_window:
            return False
    return True
