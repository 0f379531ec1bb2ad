"""The paper's method choices against their foils on the slump, each failure measured by a number.

    python -m benchmarks.foils         # writes benchmarks/results/foils.json and foils/*.png

At dx = 4 mm (configs/slump.json otherwise), to rest or 30 s:

- quintic against cubic spline kernel: clumping, the fraction of particles whose nearest
  neighbour is closer than 0.6 dx, and the smallest pair distance;
- dynamic against fixed smoothing length: free-surface roughness, the RMS of the top particles'
  heights (per 2 dx bin) about their 5-bin running mean, in dx, and surface particles that left
  the body (farther than 2 dx from any other particle);
- mirror particles against a repulsive (Lennard-Jones, Monaghan 1994) wall: wall penetration
  (particles the safety net had to put back, per 1,000 particle-steps), pressure noise (RMS of
  p - rho g (y_top(x) - y) over the particles below the top two layers, relative to rho g h_max),
  and the spread it gives;

and for each, the final spread against the 2D analytic value. The final pressure frame of each
run goes to benchmarks/results/foils/<case>.png.
"""
import shutil
import sys

import numpy as np

from ._common import RESULTS, ROOT, machine, table, write

CASES = [
    ("default (quintic, dynamic h, mirror walls)", "default", []),
    ("cubic spline kernel", "cubic", ["numerics.kernel=cubic"]),
    ("fixed smoothing length", "fixed_h", ["numerics.dynamic_h=false"]),
    ("repulsive walls", "repulsive", ["numerics.wall_model=repulsive"]),
]


def nearest(x):
    """Distance of each particle to its nearest other particle (grid search, no SciPy needed)."""
    n = len(x)
    h = np.ptp(x, axis=0).max() / max(1.0, np.sqrt(n)) * 2.0
    keys = np.floor(x / h).astype(np.int64)
    cells = {}
    for i, k in enumerate(map(tuple, keys)):
        cells.setdefault(k, []).append(i)
    d = np.full(n, np.inf)
    for (cx, cy), idx in cells.items():
        cand = [j for ox in (-1, 0, 1) for oy in (-1, 0, 1) for j in cells.get((cx + ox, cy + oy), [])]
        c = np.array(cand)
        for i in idx:
            r = np.hypot(*(x[c] - x[i]).T)
            r[c == i] = np.inf
            d[i] = min(d[i], r.min())
    return d


def surface_roughness(x, dx):
    bins = np.floor(x[:, 0] / (2 * dx)).astype(int)
    tops = {}
    for b, y in zip(bins, x[:, 1]):
        if y > tops.get(b, -np.inf):
            tops[b] = y
    ks = sorted(tops)
    ys = np.array([tops[k] for k in ks])
    if len(ys) < 7:
        return float("nan")
    mean = np.convolve(ys, np.ones(5) / 5, mode="same")
    return float(np.sqrt(np.mean((ys[2:-2] - mean[2:-2]) ** 2)) / dx)


def pressure_noise(x, p, rho, g, dx):
    bins = np.floor(x[:, 0] / (2 * dx)).astype(int)
    top = {}
    for b, y in zip(bins, x[:, 1]):
        top[b] = max(top.get(b, -np.inf), y)
    ytop = np.array([top[b] for b in bins]) + 0.5 * dx
    depth = ytop - x[:, 1]
    deep = depth > 2.5 * dx
    hyd = rho * g * (ytop - 0.5 * dx - x[:, 1])
    hmax = float(depth.max())
    return float(np.sqrt(np.mean((p[deep] - hyd[deep]) ** 2)) / (rho * g * hmax))


def one(label, key, extra, out_dir):
    from scc_taichi import app, config

    cfg = config.load(ROOT / "configs" / "slump.json",
                      ["numerics.dx=0.004", "run.t_end=30", "run.progress_interval=0", "run.frame_interval=0",
                       "run.frame_times=[]", 'run.fields=["pressure"]', "run.gif=false", "run.checkpoint_interval=0",
                       *extra])
    res = app.run(cfg, str(ROOT / "outputs" / "benchmarks"), log=lambda *a: None)
    s, snap = res.summary, res.final
    x, p = snap["x"], snap["p"]
    dx = cfg.numerics.dx
    dn = nearest(x)
    frames = sorted((res.run_dir / "frames").glob("pressure_*.png"))
    if frames:
        shutil.copy(frames[-1], out_dir / f"{key}.png")
    return {"case": label, "key": key, "status": s["status"], "message": s["message"][:160], "t_s": s["time_s"],
            "steps": s["steps"], "wall_s": s["wall_time_s"], "final_spread_m": s["final_spread_m"],
            "err_analytic": s["spread_relative_difference"],
            "clumped_fraction": float(np.mean(dn < 0.6 * dx)), "min_pair_distance_over_dx": float(dn.min() / dx),
            "surface_roughness_dx": surface_roughness(x, dx), "detached": int(np.sum(dn > 2 * dx)),
            "penetrations_per_1000_particle_steps": 1e3 * s["wall_corrections"] / max(1, s["steps"] * s["particles"]),
            "pressure_noise": pressure_noise(x, p, cfg.material.density, 9.81, dx),
            "max_height_mm": 1e3 * s["max_height_m"], "frame": f"benchmarks/results/foils/{key}.png"}


def main(argv=None):
    from scc_taichi import runtime

    runtime.init("cpu", "f32")
    out_dir = RESULTS / "foils"
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = [one(*c, out_dir) for c in CASES]
    print(table(rows, ["case", "status", "t_s", "wall_s", "final_spread_m", "err_analytic", "clumped_fraction",
                       "min_pair_distance_over_dx", "surface_roughness_dx", "detached",
                       "penetrations_per_1000_particle_steps", "pressure_noise", "max_height_mm"]))
    print(f"written: {write('foils', {'machine': machine(), 'dx': 0.004, 'rows': rows})}, frames in {out_dir}")


if __name__ == "__main__":
    main(sys.argv[1:])
