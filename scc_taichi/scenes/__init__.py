"""Scenes: geometry, particles and events from the config, returned as NumPy data.

Each scene declares only what it needs: its fluid particles, its wall segments, the domain the
particles may occupy (the cell grid is sized from it) and the view for frames. A new scene is one
function here, one entry in SCENES and one JSON file.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..boundary import Circle, Wall


@dataclass
class Scene:
    name: str
    fluid: np.ndarray                      # (N, 2) positions [m]
    walls: list                            # list[Wall]
    domain: tuple                          # (xmin, xmax, ymin, ymax) the fluid may occupy [m]
    view: tuple                            # (xmin, xmax, ymin, ymax) rendered [m]
    velocity: np.ndarray | None = None     # (N, 2) initial velocity [m/s]
    pressure: np.ndarray | None = None     # (N,) initial pressure (warm start) [Pa]
    periodic_x: tuple | None = None        # (x0, x1) periodic interval [m]
    gravity: tuple | None = None           # overrides the config's gravity (e.g. a driving force)
    circles: list = field(default_factory=list)  # list[Circle]: bars across the section
    info: dict = field(default_factory=dict)


def lattice_in(polygon: np.ndarray, dx: float, y0: float = 0.0, x_origin: float = 0.0) -> np.ndarray:
    """Square lattice points (centres (i + 1/2) dx) inside a polygon given as (M, 2) vertices."""
    from matplotlib.path import Path

    lo, hi = polygon.min(0), polygon.max(0)
    i0 = int(np.floor((lo[0] - x_origin) / dx)) - 1
    i1 = int(np.ceil((hi[0] - x_origin) / dx)) + 1
    j0 = int(np.floor((lo[1] - y0) / dx)) - 1
    j1 = int(np.ceil((hi[1] - y0) / dx)) + 1
    xs = x_origin + (np.arange(i0, i1) + 0.5) * dx
    ys = y0 + (np.arange(j0, j1) + 0.5) * dx
    X, Y = np.meshgrid(xs, ys)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    inside = Path(polygon).contains_points(pts, radius=-1e-9 * dx)
    return pts[inside]


def hydrostatic(x: np.ndarray, top: float, rho: float, g: float) -> np.ndarray:
    return rho * g * np.clip(top - x[:, 1], 0.0, None)


def slump(cfg) -> Scene:
    """BS EN 12350-8 slump flow, vertical section: a trapezoid of concrete in two inclined cone
    walls on a floor. The cone starts ``gap`` above the floor, is held for ``hold_time`` and then
    rises at ``lift_speed``."""
    s, dx = cfg.scene, cfg.numerics.dx
    rb, rt, H = s.base_diameter / 2, s.top_diameter / 2, s.height
    poly = np.array([[-rb, 0.0], [rb, 0.0], [rt, H], [-rt, H]])
    fluid = lattice_in(poly, dx)  # centres at (i + 1/2) dx: symmetric about the axis
    slope = (rb - rt) / H  # inward x per unit height

    def side(sign):
        # cone wall along the trapezoid's side, from y = gap to y = H + gap
        a = (sign * (rb - slope * s.gap), s.gap)
        b = (sign * (rb - slope * (H + s.gap)), H + s.gap)
        return Wall(a, b, name="cone_left" if sign < 0 else "cone_right", velocity=(0.0, s.lift_speed),
                    t_start=s.hold_time, rule=s.cone_wall)

    L = s.floor_half_length
    walls = [Wall((-L, 0.0), (L, 0.0), name="floor"), side(-1), side(+1)]
    rho, g = cfg.material.density, -cfg.gravity[1]
    top = H + s.headroom
    domain = (-L, L, 0.0, top)
    view = (-L, L, -0.02, max(0.35, top))
    return Scene("slump", fluid, walls, domain, view, pressure=hydrostatic(fluid, H, rho, g),
                 info={"area": float(0.5 * (2 * rb + 2 * rt) * H), "cone_top": H + s.gap})


def bar_clear_gap(s) -> float | None:
    """The clear gap [m] between the L-box bars (and from the floor and the top of the opening)."""
    return (s.trough_height - s.bars * s.bar_diameter) / (s.bars + 1) if s.bars else None


def lbox_bars(s) -> list:
    """The bars of an L-box section: ``bars`` circles of ``bar_diameter`` at ``bar_offset``
    downstream of the gate, spaced evenly over the gate opening (equal clear gaps from the floor,
    between the bars and up to the top of the opening)."""
    n, d = s.bars, s.bar_diameter
    if n == 0:
        return []
    gap = bar_clear_gap(s)
    x = s.hopper_length + s.bar_offset
    return [Circle((x, gap + 0.5 * d + k * (gap + d)), 0.5 * d, name=f"bar_{k + 1}") for k in range(n)]


def lbox(cfg) -> Scene:
    """BS EN 12350-10 L-box, vertical section along the flow: a vertical section (hopper) of
    ``hopper_length`` x ``hopper_height`` filled to ``fill_height``, a horizontal trough of
    ``trough_length`` x ``trough_height`` beyond a gate, and bars (circles) just behind the gate.
    x runs along the flow from the hopper's back wall, y up from the floor; the gate stands at
    x = hopper_length over the opening, is held for ``gate_time`` and then lifted at
    ``gate_speed`` by ``gate_lift`` (it slides up along the hopper's front wall)."""
    s, dx = cfg.scene, cfg.numerics.dx
    Lh, Hh, Lt, Ht = s.hopper_length, s.hopper_height, s.trough_length, s.trough_height
    x_end = Lh + Lt
    fluid = lattice_in(np.array([[0, 0], [Lh, 0], [Lh, s.fill_height], [0, s.fill_height]], float), dx)
    walls = [
        Wall((Lh, Ht), (Lh, Hh), name="hopper_front", rule=s.hopper_wall),  # first: where the lifted gate overlaps it, it mirrors
        Wall((Lh, 0.0), (Lh, Ht), name="gate", velocity=(0.0, s.gate_speed), t_start=s.gate_time,
             t_stop=s.gate_time + s.gate_lift / s.gate_speed, rule=s.gate_wall),
        Wall((0.0, 0.0), (x_end, 0.0), name="floor"),
        Wall((0.0, Hh), (0.0, 0.0), name="back", rule=s.hopper_wall),
        Wall((x_end, 0.0), (x_end, Ht), name="end"),
    ]
    bars = lbox_bars(s)
    rho, g = cfg.material.density, -cfg.gravity[1]
    top = Hh + s.headroom
    pad = 0.02
    return Scene("lbox", fluid, walls, (0.0, x_end, 0.0, top), (-pad, x_end + pad, -pad, top + pad),
                 pressure=hydrostatic(fluid, s.fill_height, rho, g), circles=bars,
                 info={"area": float(Lh * s.fill_height), "gate_x": Lh, "x_end": x_end,
                       "gate_open_time": s.gate_time + min(s.gate_lift, Ht) / s.gate_speed,
                       "bar_clear_gap": bar_clear_gap(s)})


def dam_break(cfg) -> Scene:
    """Newtonian water column (width a, height 2a) collapsing in a tank: the classic SPH benchmark
    (Martin & Moyce 1952; Koshizuka & Oka 1996)."""
    s, dx = cfg.scene, cfg.numerics.dx
    a, hgt, Lt, Ht = s.column_width, s.column_height, s.tank_length, s.tank_height
    poly = np.array([[0, 0], [a, 0], [a, hgt], [0, hgt]], float)
    fluid = lattice_in(poly, dx)
    walls = [Wall((0.0, 0.0), (Lt, 0.0), name="floor"), Wall((0.0, 0.0), (0.0, Ht), name="left"),
             Wall((Lt, 0.0), (Lt, Ht), name="right")]
    rho, g = cfg.material.density, -cfg.gravity[1]
    # the surge runs up the end wall and sheds spray above it: the domain is taller than the tank
    top = Ht + 2.0 * hgt
    return Scene("dam_break", fluid, walls, (0.0, Lt, 0.0, top), (-0.01, Lt + 0.01, -0.01, Ht + hgt),
                 pressure=hydrostatic(fluid, hgt, rho, g), info={"column_width": a, "column_height": hgt})


def tank(cfg) -> Scene:
    """A fluid column at rest in a tank (hydrostatic test)."""
    s, dx = cfg.scene, cfg.numerics.dx
    W, H, Hw = s.width, s.fluid_height, s.wall_height
    fluid = lattice_in(np.array([[0, 0], [W, 0], [W, H], [0, H]], float), dx)
    walls = [Wall((0.0, 0.0), (W, 0.0), name="floor"), Wall((0.0, 0.0), (0.0, Hw), name="left"),
             Wall((W, 0.0), (W, Hw), name="right")]
    rho, g = cfg.material.density, -cfg.gravity[1]
    return Scene("tank", fluid, walls, (0.0, W, 0.0, Hw), (-0.01, W + 0.01, -0.01, Hw + 0.01),
                 pressure=hydrostatic(fluid, H, rho, g), info={"fluid_height": H, "width": W})


def plates(cfg) -> Scene:
    """Flow between two fixed plates at y = -H and y = H, periodic in x, driven by a body force
    along x (gravity is replaced by it)."""
    s, dx = cfg.scene, cfg.numerics.dx
    H, L = s.gap / 2, s.length
    fluid = lattice_in(np.array([[0, -H], [L, -H], [L, H], [0, H]], float), dx, y0=-H)
    ext = 4.0 * dx * 2.0 * 2.0  # walls reach past the periodic ends (their ghosts need mirrors)
    walls = [Wall((-ext, -H), (L + ext, -H), name="bottom"), Wall((L + ext, H), (-ext, H), name="top")]
    return Scene("plates", fluid, walls, (0.0, L, -H, H), (0.0, L, -H, H), periodic_x=(0.0, L),
                 gravity=(s.body_force, 0.0), info={"half_gap": H})


SCENES = {"slump": slump, "lbox": lbox, "dam_break": dam_break, "tank": tank, "plates": plates}


def build(cfg) -> Scene:
    return SCENES[cfg.scene_type](cfg)
