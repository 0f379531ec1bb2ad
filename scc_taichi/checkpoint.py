"""Checkpoints: everything a run needs to go on from where it stopped.

A checkpoint is two files in the run folder, each written atomically: ``checkpoint.npz`` (the
fluid particles' positions, velocities, pressures, ids and last accelerations (the viscous CG's
initial guess), in their current slot order, so that a resumed run repeats the uninterrupted one
to the bit) and ``checkpoint.json`` (time, step, next
time step, counters, and the run loop's own state: the time-series rows so far, the front history
and how many frames were written). Images, neighbour tables, smoothing-length levels and viscosities
are rebuilt from these at every step, so they are not stored.
"""
import io as _io
import json
from pathlib import Path

import numpy as np

from . import io
from .state import PERSISTENT

NPZ, META = "checkpoint.npz", "checkpoint.json"
VERSION = 1


def save(run_dir: Path, sim, loop_state: dict) -> None:
    st = sim.state
    nf = st.n_fluid
    s = st.export()
    arrays = {k: s[k] for k in PERSISTENT}
    buf = _io.BytesIO()
    np.savez(buf, **arrays)
    io.atomic_write_bytes(Path(run_dir) / NPZ, buf.getvalue())
    meta = {"version": VERSION, "t": sim.t, "step": sim.step_count, "dt": sim.dt, "particles": nf,
            "timings": dict(sim.timings), "cg_shortfalls": dict(sim.cg_shortfalls),
            "cg_iterations": dict(sim.cg_iterations),
            "wall_corrections": sim.wall_corrections, "redos": sim.redos, "dt_bounds": dict(sim.dt_bounds),
            "dt_bound": sim.dt_bound,
            "ppe_ssor_estimate": sim.ppe_ssor_estimate, "visc_ssor_estimate": sim.visc_ssor_estimate,
            "visc_ssor_count": sim.visc_ssor_count, "visc_deflation_blocked_until": sim.visc_deflation_blocked_until,
            "visc_deflation_fallbacks": sim.visc_deflation_fallbacks,
            "loop": loop_state}
    io.write_json(Path(run_dir) / META, meta)


class CheckpointError(ValueError):
    """A run folder that cannot be resumed (one line for the user)."""


def load(run_dir: Path) -> tuple[dict, dict]:
    """(arrays, meta) of a run folder's checkpoint."""
    run_dir = Path(run_dir)
    if not (run_dir / META).is_file() or not (run_dir / NPZ).is_file():
        raise CheckpointError(f"--resume: no checkpoint in {run_dir} (checkpoint.json and checkpoint.npz)")
    try:
        meta = json.loads((run_dir / META).read_text())
        with np.load(run_dir / NPZ) as z:
            arrays = {k: z[k] for k in ("x", "u", "p", "pid")}
            for k in ("a_last", "fs"):  # the viscous CG's predictor, the free-surface flags (older
                if k in z:              # checkpoints lack them)
                    arrays[k] = z[k]
    except (OSError, ValueError, KeyError) as e:
        raise CheckpointError(f"--resume: the checkpoint in {run_dir} cannot be read ({e.__class__.__name__})") from None
    if meta.get("version") != VERSION:
        raise CheckpointError(f"--resume: checkpoint version {meta.get('version')!r}; this build reads {VERSION}")
    return arrays, meta


def restore(sim, arrays: dict, meta: dict) -> None:
    """Put a checkpoint's state into a freshly built solver of the same config."""
    st = sim.state
    if meta["particles"] != st.n_fluid or len(arrays["x"]) != st.n_fluid:
        raise CheckpointError(f"--resume: the checkpoint holds {meta['particles']} particles but the run's "
                              f"config builds {st.n_fluid}")
    st.load(arrays["x"], arrays["u"], arrays["p"], arrays["pid"], arrays.get("a_last"), arrays.get("fs"))
    sim.t, sim.step_count, sim.dt = float(meta["t"]), int(meta["step"]), float(meta["dt"])
    sim.timings.update(meta["timings"])
    sim.cg_shortfalls.update(meta["cg_shortfalls"])
    sim.cg_iterations.update(meta.get("cg_iterations", {}))
    sim.wall_corrections = int(meta["wall_corrections"])
    sim.redos = int(meta.get("redos", 0))
    sim.dt_bounds.update(meta.get("dt_bounds", {}))
    sim.dt_bound = meta.get("dt_bound", sim.dt_bound)
    sim.ppe_ssor_estimate = meta.get("ppe_ssor_estimate", 0)
    sim.visc_ssor_estimate = meta.get("visc_ssor_estimate", 0)
    sim.visc_ssor_count = meta.get("visc_ssor_count", 0)
    sim.visc_deflation_blocked_until = int(meta.get("visc_deflation_blocked_until", 0))
    sim.visc_deflation_fallbacks = int(meta.get("visc_deflation_fallbacks", 0))
    sim.bnd.set_time(sim.t)
