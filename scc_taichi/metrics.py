"""What each test reports: spread, fronts and T500 for the slump, surge front for the dam break,
pressure error for the tank, profile error for the plates. A scene's metrics sample the particle
state into time-series rows and write the summary numbers."""
import math

import numpy as np


def slump_analytic_spread(rho: float, g: float, area: float, tau_y: float) -> float:
    """Total final spread 2L of a thin 2D yield-stress layer at rest (Coussot, Proust & Ancey 1996):
    h(x) = sqrt(2 tau_y (L - |x|) / (rho g)) with section area A gives L = (9 rho g A^2 / (32 tau_y))^(1/3)."""
    if tau_y <= 0:
        return float("inf")
    return 2.0 * (9.0 * rho * g * area**2 / (32.0 * tau_y)) ** (1.0 / 3.0)


def kinetic_energy(u: np.ndarray, mass: float) -> float:
    return float(0.5 * mass * np.sum(u * u))


class Metrics:
    """Base: a row per sample with time, max speed, kinetic energy, CG iterations and dt."""

    columns = ["time", "step", "dt", "max_speed", "kinetic_energy", "ppe_iterations", "visc_iterations",
               "images", "free_surface"]

    def __init__(self, cfg, scene, sim):
        self.cfg, self.scene, self.sim = cfg, scene, sim
        self.dx = cfg.numerics.dx

    def front(self, x: np.ndarray) -> float | None:
        """The quantity whose rate decides 'at rest' (None: use the speed alone)."""
        return None

    def sample(self, snap: dict, info) -> dict:
        u = snap["u"]
        return {"time": info.t, "step": info.step, "dt": info.dt, "max_speed": float(np.linalg.norm(u, axis=1).max()),
                "kinetic_energy": kinetic_energy(u, self.sim.mass), "ppe_iterations": info.ppe_iter,
                "visc_iterations": info.visc_iter, "images": info.n_images, "free_surface": info.n_free}

    def ready_for_rest(self, t: float, snap: dict) -> bool:
        return True

    def summary(self, rows: list[dict], snap: dict) -> dict:
        return {}

    def plots(self, rows, run_dir):
        return []


def contiguous_extent(x: np.ndarray, dx: float, layer: float, centre: float = 0.0, max_gap: int = 3):
    """Left and right edge [m] of the body of fluid on the floor: particles within ``layer`` of the
    floor, binned by dx along x, and the run of occupied bins (gaps of up to ``max_gap`` bins
    allowed) that holds the centre. A particle thrown clear of the body does not move the front."""
    near = x[x[:, 1] < layer, 0]
    if near.size == 0:
        return centre, centre
    k = np.floor((near - centre) / dx).astype(np.int64)
    occ = set(k.tolist())
    lo = hi = 0 if 0 in occ else min(occ, key=abs)
    step = lambda e, d: next((e + d * g for g in range(1, max_gap + 2) if e + d * g in occ), None)  # noqa: E731
    while (n := step(lo, -1)) is not None:
        lo = n
    while (n := step(hi, 1)) is not None:
        hi = n
    sel = near[(k >= lo) & (k <= hi)]
    return float(sel.min() - 0.5 * dx), float(sel.max() + 0.5 * dx)


class SlumpMetrics(Metrics):
    """Spread: the width of the concrete body on the floor (see :func:`contiguous_extent`)."""

    columns = Metrics.columns[:2] + ["spread", "left_front", "right_front"] + Metrics.columns[2:]

    def extent(self, x):
        return contiguous_extent(x, self.dx, 4.0 * self.dx)

    def front(self, x):
        lo, hi = self.extent(x)
        return hi - lo

    def sample(self, snap, info):
        row = super().sample(snap, info)
        lo, hi = self.extent(snap["x"])
        row.update(spread=hi - lo, left_front=lo, right_front=hi)
        return row

    def ready_for_rest(self, t, snap):
        # the cone's lower edge has cleared the concrete
        s = self.cfg.scene
        lift = s.lift_speed * max(0.0, t - s.hold_time)
        return s.gap + lift > float(snap["x"][:, 1].max()) + self.sim.R

    def analytic_spread(self) -> float:
        m = self.cfg.material
        return slump_analytic_spread(m.density, abs(self.cfg.gravity[1]), self.scene.info["area"], m.yield_stress)

    def summary(self, rows, snap):
        area = self.scene.info["area"]
        analytic = self.analytic_spread()
        final = rows[-1]["spread"] if rows else float("nan")
        t500 = next((r["time"] for r in rows if r["spread"] >= 0.5), None)
        return {"final_spread_m": final, "T500_s": t500, "analytic_spread_2d_m": analytic,
                "spread_relative_difference": (final - analytic) / analytic if math.isfinite(analytic) else None,
                "section_area_m2": area, "max_height_m": float(snap["x"][:, 1].max() + 0.5 * self.dx)}

    def plots(self, rows, run_dir):
        return [_line_plot(run_dir / "spread_vs_time.png", rows, "spread", "spread [m]",
                           ref=self.analytic_spread(),
                           ref_label="2D analytic final spread")]


class DamBreakMetrics(Metrics):
    columns = Metrics.columns[:2] + ["front", "front_over_a", "T_star"] + Metrics.columns[2:]

    def front(self, x):
        return float(x[:, 0].max() + 0.5 * self.dx)

    def sample(self, snap, info):
        row = super().sample(snap, info)
        a = self.scene.info["column_width"]
        g = abs(self.cfg.gravity[1])
        z = self.front(snap["x"])
        row.update(front=z, front_over_a=z / a, T_star=info.t * math.sqrt(2 * g / a))
        return row

    def summary(self, rows, snap):
        arrived = next((r["time"] for r in rows if r["front"] >= self.cfg.scene.tank_length - self.dx), None)
        return {"front_final_m": rows[-1]["front"] if rows else None, "front_reached_wall_s": arrived}

    def plots(self, rows, run_dir):
        return [_line_plot(run_dir / "front_vs_time.png", rows, "front_over_a", "surge front Z/a", x="T_star",
                           xlabel="T = t sqrt(2g/a)")]


class TankMetrics(Metrics):
    def summary(self, rows, snap):
        x, p = snap["x"], snap["p"]
        fs = snap["fs"].astype(bool)
        ys = float(x[fs, 1].mean()) if fs.any() else float(x[:, 1].max())
        below = x[:, 1] < ys - 1.5 * self.dx
        exact = self.cfg.material.density * abs(self.cfg.gravity[1]) * (ys - x[below, 1])
        rel = np.abs(p[below] - exact) / np.maximum(exact, 1e-12)
        return {"surface_level_m": ys, "pressure_max_relative_error": float(rel.max()) if below.any() else None,
                "max_speed_m_s": float(np.linalg.norm(snap["u"], axis=1).max())}


class PlatesMetrics(Metrics):
    pass


def for_scene(cfg, scene, sim) -> Metrics:
    return {"slump": SlumpMetrics, "dam_break": DamBreakMetrics, "tank": TankMetrics,
            "plates": PlatesMetrics}[cfg.scene_type](cfg, scene, sim)


def _line_plot(path, rows, key, ylabel, x="time", xlabel="time [s]", ref=None, ref_label=""):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from PIL import Image

    from . import io

    fig = Figure(figsize=(7, 4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    ax.plot([r[x] for r in rows], [r[key] for r in rows], lw=1.8, label="scc-taichi")
    if ref is not None and math.isfinite(ref):
        ax.axhline(ref, color="k", ls="--", lw=1, label=f"{ref_label} ({ref:.3f})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.canvas.draw()
    img = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy())
    io.save_png(path, img)
    return path
