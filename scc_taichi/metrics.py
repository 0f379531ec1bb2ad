"""What a run reports: the :class:`Metrics` base (time, speed, energy, CG iterations per sample)
and the helpers the scenes' own measures share (the front of a body on the floor, the height of a
column, the analytic slump spread and slump-flow diameter, plots). Each scene's Metrics subclass is in its module under
scenes/ (spread and T500 for the slump, H1, H2 and PL for the L-box, the surge front for the dam
break, the pressure error for the tank); :func:`for_scene` picks it. A scene's metrics sample the
particle state into time-series rows and write the summary numbers."""
import math

import numpy as np


def slump_analytic_spread(rho: float, g: float, area: float, tau_y: float) -> float:
    """Total final spread 2L of a thin 2D yield-stress layer at rest (Coussot, Proust & Ancey 1996):
    h(x) = sqrt(2 tau_y (L - |x|) / (rho g)) with section area A gives L = (9 rho g A^2 / (32 tau_y))^(1/3)."""
    if tau_y <= 0:
        return float("inf")
    return 2.0 * (9.0 * rho * g * area**2 / (32.0 * tau_y)) ** (1.0 / 3.0)


def slump_flow_analytic_diameter(rho: float, g: float, volume: float, tau_y: float) -> float:
    """Final diameter 2R [m] of an axisymmetric yield-stress pancake at rest (Roussel & Coussot 2005,
    the slump-flow limit of a thin layer, h(r) = sqrt(2 tau_y (R - r) / (rho g)) revolved):
    R = (225 rho g V^2 / (128 pi^2 tau_y))^(1/5) for the volume V [m^3] (method.md eq. (56)); 0.590 m
    for the Table 1 mix in the Abrams cone (V = 5.50 L)."""
    if tau_y <= 0:
        return float("inf")
    return 2.0 * (225.0 * rho * g * volume**2 / (128.0 * math.pi**2 * tau_y)) ** 0.2


def kinetic_energy(u: np.ndarray, mass) -> float:
    """0.5 sum m |u|^2 [J, or J per radian for rings]: ``mass`` one particle mass [kg] or one per
    particle, (N,)."""
    return float(0.5 * np.sum(np.reshape(mass, (-1, 1)) * u * u))


class Metrics:
    """Base: a row per sample with time, max speed, kinetic energy, CG iterations and dt."""

    columns = ["time", "step", "dt", "max_speed", "kinetic_energy", "ppe_iterations", "visc_iterations",
               "images", "free_surface", "wall_s"]

    def __init__(self, cfg, scene, sim):
        self.cfg, self.scene, self.sim = cfg, scene, sim
        self.dx = cfg.numerics.dx

    def front(self, x: np.ndarray) -> float | None:
        """The scene's front [m] (None: the scene has none)."""
        return None

    def rest_levels(self, x: np.ndarray, row: dict) -> tuple | None:
        """The quantities [m] whose rates decide 'at rest' (method.md eq. (47)) at the state whose
        positions are ``x`` and whose :meth:`sample` is ``row``: the front (None: the speed alone
        decides)."""
        f = self.front(x)
        return None if f is None else (f,)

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


def layer_columns(x: np.ndarray, p: np.ndarray, tau: np.ndarray, wall: np.ndarray, edges: np.ndarray,
                  dx: float) -> dict:
    """Per column [edges[k], edges[k+1]) of a layer on the floor (method.md eq. (46b)): its centre, its
    height (:func:`column_top`), the pressure force P = int p dy [N/m] (each particle dx^2 of
    section, over the column's width), the walls' x-traction on it [Pa] (the particles'
    ``wall`` forces, :meth:`~scc_taichi.solver.isph.ISPH.wall_traction`, over the column's width)
    and the mean shear stress tau_xy [Pa] of its particles within dx of the floor (NaN where none)."""
    a, b = edges[:-1], edges[1:]
    k = np.searchsorted(edges, x[:, 0], side="right") - 1
    inside = (k >= 0) & (k < len(a))
    k, xs = k[inside], x[inside]
    width = b - a
    n = len(a)
    low = xs[:, 1] < dx
    cnt = np.bincount(k[low], None, n)
    floor = np.where(cnt > 0, np.bincount(k[low], tau[inside, 0, 1][low], n) / np.maximum(cnt, 1), np.nan)
    return {"x": 0.5 * (a + b), "h": np.array([column_top(x, lo, hi, dx) for lo, hi in zip(a, b)]),
            "P": np.bincount(k, p[inside], n) * dx * dx / width, "wall": np.bincount(k, wall[inside, 0], n) / width,
            "floor_row": floor}


def layer_budget(cols: dict, sel: np.ndarray, rho_g: float, downhill: float = 1.0) -> dict | None:
    """What a layer at rest says it rests on, over the columns ``sel`` of :func:`layer_columns`
    (method.md eq. (46b)), each [Pa] and positive where the floor holds the layer back against its
    downhill direction (``downhill`` = +1 where the surface falls with x, -1 where it rises):
    ``thin_layer_Pa``, -(rho g / 2) d(h^2)/dx, the yield stress the thin-layer solution (45) reads
    from the surface; ``pressure_Pa``, -dP/dx, what the particles' pressure pushes; ``floor_Pa``,
    the floor's shear on the layer (the walls' traction over the columns, mean); ``floor_row_Pa``,
    the floor row's mean |tau_xy|, the same stress by the viscosity law. Line fits against x; None
    with fewer than 5 columns."""
    if sel.sum() < 5:
        return None
    xc = cols["x"][sel]

    def slope(v):
        return -downhill * float(np.polyfit(xc, v, 1)[0])

    row = cols["floor_row"][sel]
    return {"thin_layer_Pa": slope(cols["h"][sel] ** 2) * rho_g / 2.0, "pressure_Pa": slope(cols["P"][sel]),
            "floor_Pa": -downhill * float(cols["wall"][sel].mean()),
            "floor_row_Pa": float(np.nanmean(np.abs(row))) if np.isfinite(row).any() else None}


def for_scene(cfg, scene, sim) -> Metrics:
    from .scenes import SCENE_TYPES

    return SCENE_TYPES[cfg.scene_type].metrics(cfg, scene, sim)


def figure(size):
    """A headless matplotlib figure (Agg) and its one axes."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=100)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(111)


def save_figure(fig, path):
    """Draw the figure and write it as a PNG (atomically)."""
    from PIL import Image

    from . import io

    fig.tight_layout()
    fig.canvas.draw()
    io.save_png(path, Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()))
    return path


def line_plot(path, rows, key, ylabel, x="time", xlabel="time [s]", ref=None, ref_label="", marks=()):
    """``key`` against ``x`` over the rows, with the reference ``ref`` dashed and ``marks``, further
    (value, label) levels, dotted."""
    fig, ax = figure((7, 4))
    ax.plot([r[x] for r in rows], [r[key] for r in rows], lw=1.8, label="scc-taichi")
    if ref is not None and math.isfinite(ref):
        ax.axhline(ref, color="k", ls="--", lw=1, label=f"{ref_label} ({ref:.3f})")
    for value, label in marks:
        ax.axhline(value, color="0.45", ls=":", lw=1.2, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    return save_figure(fig, path)
