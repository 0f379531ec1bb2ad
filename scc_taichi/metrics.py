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
               "images", "free_surface", "wall_s"]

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


def column_top(x: np.ndarray, x0: float, x1: float, dx: float, max_gap: int = 3) -> float:
    """Height [m] of the free surface over the band x0 <= x < x1: the top of the stack of particles
    that stands on the floor there (bins of dx in y, gaps of up to ``max_gap`` bins allowed), so
    that a drop or a splash above the body does not count. 0 where no particle is on the floor."""
    y = x[(x[:, 0] >= x0) & (x[:, 0] < x1), 1]
    if y.size == 0:
        return 0.0
    k = np.floor(y / dx).astype(np.int64)
    occ = set(k.tolist())
    if not any(b in occ for b in range(max_gap + 1)):
        return 0.0
    top = next(b for b in range(max_gap + 1) if b in occ)
    while (n := next((top + g for g in range(1, max_gap + 2) if top + g in occ), None)) is not None:
        top = n
    return float(y[k <= top].max() + 0.5 * dx)


class LBoxMetrics(Metrics):
    """The L-box measures (BS EN 12350-10), in the section: H1, the concrete depth left in the
    vertical section (the mean of the column heights across it); H2, the depth at the end wall
    (over the last ``3 dx`` of the trough); the passing ratio PL = H2/H1; the front, the distance
    from the gate to the leading edge of the concrete body on the floor; T200 and T400, when the
    front reaches 200 and 400 mm; and the apparent yield stress of the resting layer."""

    columns = Metrics.columns[:2] + ["front", "H1", "H2", "PL"] + Metrics.columns[2:]

    def __init__(self, cfg, scene, sim):
        super().__init__(cfg, scene, sim)
        self.gate_x, self.x_end = scene.info["gate_x"], scene.info["x_end"]

    def front(self, x):
        lo, hi = contiguous_extent(x, self.dx, 4.0 * self.dx, centre=0.5 * self.gate_x)
        return max(0.0, hi - self.gate_x)

    def heights(self, x):
        d = self.dx
        n1 = max(1, int(round(self.gate_x / (2 * d))))
        edges = np.linspace(0.0, self.gate_x, n1 + 1)
        h1 = float(np.mean([column_top(x, a, b, d) for a, b in zip(edges[:-1], edges[1:])]))
        h2 = column_top(x, self.x_end - 3 * d, self.x_end + d, d)
        return h1, h2

    def sample(self, snap, info):
        row = super().sample(snap, info)
        h1, h2 = self.heights(snap["x"])
        row.update(front=self.front(snap["x"]), H1=h1, H2=h2, PL=h2 / h1 if h1 > 0 else 0.0)
        return row

    def ready_for_rest(self, t, snap):
        return t >= self.scene.info["gate_open_time"]

    def profile(self, x):
        """The free surface along the whole box: (station x, column height) every 2 dx."""
        d = 2 * self.dx
        edges = np.arange(0.0, self.x_end + 1e-9, d)
        return [[round(float(0.5 * (a + b)), 6), round(column_top(x, a, b, self.dx), 6)]
                for a, b in zip(edges[:-1], edges[1:])]

    def summary(self, rows, snap):
        x = snap["x"]
        h1, h2 = self.heights(x)
        trough_length = self.x_end - self.gate_x
        reach = lambda dist: next((r["time"] for r in rows if r["front"] >= dist), None)  # noqa: E731
        end_t = reach(trough_length - self.dx)
        return {"H1_m": h1, "H2_m": h2, "passing_ratio_PL": h2 / h1 if h1 > 0 else 0.0,
                "apparent_yield_stress_Pa": self.apparent_yield_stress(x),
                "T200_s": reach(0.2), "T400_s": reach(0.4), "front_final_m": self.front(x),
                "reached_end": end_t is not None, "reached_end_s": end_t,
                "bars": self.cfg.scene.bars, "bar_clear_gap_m": self.scene.info["bar_clear_gap"],
                "fraction_past_gate": float(np.mean(x[:, 0] > self.gate_x)),
                "final_profile": self.profile(x)}

    def apparent_yield_stress(self, x):
        """The yield stress that the resting surface in the trough implies: a thin layer of a
        yield-stress fluid at rest has d(h^2)/dx = -2 tau_y / (rho g), so a straight-line fit of
        h^2 over the trough (from 100 mm past the gate to 50 mm before the end, where the layer is
        thicker than 2 dx) gives tau_y. None if the concrete did not cover that stretch. Compare
        with material.yield_stress: the ratio says how stiff the discrete mix behaves."""
        prof = np.array(self.profile(x))
        sel = (prof[:, 0] > self.gate_x + 0.1) & (prof[:, 0] < self.x_end - 0.05) & (prof[:, 1] > 2 * self.dx)
        if sel.sum() < 5:
            return None
        slope = np.polyfit(prof[sel, 0], prof[sel, 1] ** 2, 1)[0]
        rho_g = self.cfg.material.density * abs(self.cfg.gravity[1])
        return float(max(0.0, -slope) * rho_g / 2.0)

    def plots(self, rows, run_dir):
        return [_line_plot(run_dir / "front_vs_time.png", rows, "front", "front from the gate [m]",
                           ref=self.x_end - self.gate_x, ref_label="end wall"),
                self._profile_plot(run_dir / "profile.png", rows)]

    def _profile_plot(self, path, rows):
        from matplotlib.patches import Circle

        s = self.cfg.scene
        prof = np.array(self.profile(self.sim.snapshot()["x"]))
        fig, ax = _figure((9, 4))
        ax.fill_between(prof[:, 0], 0.0, prof[:, 1], color="0.75", step="mid", label="concrete (final)")
        ax.plot(prof[:, 0], prof[:, 1], color="k", lw=1.2, drawstyle="steps-mid")
        Lh, Ht = self.gate_x, s.trough_height
        ax.plot([0, 0, Lh + (s.trough_length), Lh + s.trough_length], [min(s.fill_height + 0.02, s.hopper_height), 0, 0, Ht],
                color="k", lw=2)
        ax.plot([Lh, Lh], [Ht, s.hopper_height], color="k", lw=2)
        for c in self.scene.circles:
            ax.add_patch(Circle(c.centre, c.radius, color="0.2"))
        last = rows[-1] if rows else {}
        ax.set_title(f"final free surface at t = {last.get('time', 0):.2f} s: H1 = {last.get('H1', 0) * 1e3:.0f} mm, "
                     f"H2 = {last.get('H2', 0) * 1e3:.0f} mm, PL = {last.get('PL', 0):.2f}")
        ax.set_xlabel("x from the back wall [m]")
        ax.set_ylabel("height [m]")
        ax.set_aspect("equal")
        ax.set_ylim(-0.01, max(0.2, float(prof[:, 1].max()) + 0.02))
        ax.grid(alpha=0.3)
        return _save_figure(fig, path)


# Martin & Moyce (1952), Fig. 3, n^2 = 2, a = 2.25 in: (T = t sqrt(2 g / a), Z = front / a), the values as
# digitised for PySPH's dam-break example
MARTIN_MOYCE = ((0.832, 1.217), (1.219, 1.474), (1.997, 2.292), (2.547, 2.995), (3.345, 4.134))


class DamBreakMetrics(Metrics):
    columns = Metrics.columns[:2] + ["front", "front_over_a", "T_star"] + Metrics.columns[2:]

    def front(self, x):
        """The right edge of the body of water on the floor (:func:`contiguous_extent`: a droplet
        thrown ahead, or a single particle running along the floor, does not move it)."""
        a = self.scene.info["column_width"]
        return contiguous_extent(x, self.dx, 4.0 * self.dx, centre=0.5 * a)[1]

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
    return {"slump": SlumpMetrics, "lbox": LBoxMetrics, "dam_break": DamBreakMetrics, "tank": TankMetrics,
            "plates": PlatesMetrics}[cfg.scene_type](cfg, scene, sim)


def _figure(size):
    """A headless matplotlib figure (Agg) and its one axes."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=100)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(111)


def _save_figure(fig, path):
    """Draw the figure and write it as a PNG (atomically)."""
    from PIL import Image

    from . import io

    fig.tight_layout()
    fig.canvas.draw()
    io.save_png(path, Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()))
    return path


def _line_plot(path, rows, key, ylabel, x="time", xlabel="time [s]", ref=None, ref_label=""):
    fig, ax = _figure((7, 4))
    ax.plot([r[x] for r in rows], [r[key] for r in rows], lw=1.8, label="scc-taichi")
    if ref is not None and math.isfinite(ref):
        ax.axhline(ref, color="k", ls="--", lw=1, label=f"{ref_label} ({ref:.3f})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    return _save_figure(fig, path)
