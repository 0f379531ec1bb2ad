"""The slump-flow test (BS EN 12350-8): parameters, checks, particles and walls, and the measures.

Two geometries (``scene.geometry``): ``plane``, the paper's vertical section through the cone's
axis (a 2D flow: the spread and T500 of a section), and ``axisymmetric``, the cone itself in the
(r, z) half-plane (method.md section 13: the standard's diameter SF, T500 and the EN 206 classes,
measured by :class:`~scc_taichi.scenes.slump_flow_metrics.SlumpFlowMetrics`)."""
from __future__ import annotations

import math

import numpy as np

from ..boundary import Wall
from ..metrics import Metrics, contiguous_extent, layer_budget, layer_columns, line_plot, slump_analytic_spread
from ..params import ConfigError, P
from .base import Scene, SceneType, check_resolution, hydrostatic, lattice_in

PARAMS = (
    P("base_diameter", 0.2, float, "m", "cone base diameter (BS EN 12350-8: 200 mm)", lo=0.01, hi=5.0),
    P("top_diameter", 0.1, float, "m", "cone top diameter (100 mm)", lo=0.0, hi=5.0),
    P("height", 0.3, float, "m", "cone height (300 mm)", lo=0.01, hi=5.0),
    P("gap", 0.01, float, "m", "cone lower edge above the floor", lo=0.0, hi=1.0),
    P("hold_time", 0.1, float, "s", "cone held for this long", lo=0.0, hi=100.0),
    P("lift_speed", 0.1, float, "m/s", "cone lift speed", lo=0.0, hi=100.0),
    P("floor_half_length", 0.85, float, "m", "floor extends this far each side of the axis",
      lo=0.01, hi=100.0),
    P("headroom", 0.05, float, "m", "domain height above the cone top", lo=0.0, hi=100.0),
    P("cone_wall", "free_slip", str, "-", "mirror velocity rule on the cone (the standard wets the cone)",
      choices=("free_slip", "paper", "no_slip")),
    P("geometry", "plane", str, "-", "plane: the vertical section (the paper); axisymmetric: the cone in (r, z), "
      "the standard's test (diameter SF, T500, EN 206 classes)", choices=("plane", "axisymmetric")),
)


def check(s: dict, dx: float):
    """A cone narrower at the top, and a particle size that resolves its gap and its top."""
    if s["top_diameter"] >= s["base_diameter"]:
        raise ConfigError(f"scene.top_diameter: got {s['top_diameter']:g}; allowed: below "
                          f"scene.base_diameter ({s['base_diameter']:g} m)")
    if s["gap"] > 0 and dx > s["gap"] / 1.5:
        raise ConfigError(f"numerics.dx: got {dx:g}; allowed: at most two thirds of the cone's gap above the "
                          f"floor ({s['gap'] / 1.5:.4g} m; coarser runs blew up squeezing through it)")
    check_resolution(s, dx, "top_diameter")
    check_resolution(s, dx, "base_diameter")


def build(cfg) -> Scene:
    """BS EN 12350-8 slump flow, vertical section: a trapezoid of concrete in two inclined cone
    walls on a floor. The cone starts ``gap`` above the floor, is held for ``hold_time`` and then
    rises at ``lift_speed``."""
    s, dx = cfg.scene, cfg.numerics.dx
    rb, rt, H = s.base_diameter / 2, s.top_diameter / 2, s.height
    axi = s.geometry == "axisymmetric"
    poly = np.array([[0.0 if axi else -rb, 0.0], [rb, 0.0], [rt, H], [0.0 if axi else -rt, H]])
    fluid = lattice_in(poly, dx)  # centres at (i + 1/2) dx: symmetric about the axis
    slope = (rb - rt) / H  # inward x per unit height

    def side(sign):
        # cone wall along the trapezoid's side, from y = gap to y = H + gap
        a = (sign * (rb - slope * s.gap), s.gap)
        b = (sign * (rb - slope * (H + s.gap)), H + s.gap)
        return Wall(a, b, name="cone_left" if sign < 0 else "cone_right", velocity=(0.0, s.lift_speed),
                    t_start=s.hold_time, rule=s.cone_wall)

    L = s.floor_half_length
    rho, g = cfg.material.density, -cfg.gravity[1]
    top = H + s.headroom
    if axi:  # the half-plane r >= 0: the axis is a symmetry line
        walls = [Wall((0.0, 0.0), (L, 0.0), name="floor"), Wall((0.0, top), (0.0, 0.0), name="axis", rule="symmetry"),
                 side(+1)]
        domain, view = (0.0, L, 0.0, top), (0.0, L, -0.02, max(0.35, top))
    else:
        walls = [Wall((-L, 0.0), (L, 0.0), name="floor"), side(-1), side(+1)]
        domain, view = (-L, L, 0.0, top), (-L, L, -0.02, max(0.35, top))
    return Scene("slump", fluid, walls, domain, view, pressure=hydrostatic(fluid, H, rho, g), axisymmetric=axi,
                 info={"area": float(fluid_area(s)), "cone_top": H + s.gap,
                       "cone_volume": float(cone_volume(s))})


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
                "section_area_m2": area, "max_height_m": float(snap["x"][:, 1].max() + 0.5 * self.dx),
                **self._pile(snap)}

    def _pile(self, snap) -> dict:
        pile = self.resting_pile(snap)
        floors = [f["floor_Pa"] for f in pile.values() if f]
        return {"floor_stress_Pa": float(np.mean(floors)) if floors else None, "resting_pile": pile}

    def resting_pile(self, snap) -> dict:
        """Each flank's stress budget (method.md eq. (46b), :func:`~scc_taichi.metrics.layer_budget`), from
        50 mm off the pile's centre to where it is 3 dx high, in columns of 2 dx: a pile resting on the
        yield shape (45) rests on a floor stress of tau_y; one carried past it by the collapse rests
        below yield."""
        x = snap["x"]
        edges = np.arange(x[:, 0].min(), x[:, 0].max() + 2 * self.dx, 2 * self.dx)
        cols = layer_columns(x, snap["p"], snap["tau"], self.sim.wall_traction(), edges, self.dx)
        on = cols["h"] > 0
        if not on.any():
            return {"left": None, "right": None}
        centre = 0.5 * (cols["x"][on].min() + cols["x"][on].max())
        rho_g = self.cfg.material.density * abs(self.cfg.gravity[1])
        away = (np.abs(cols["x"] - centre) > 0.05) & (cols["h"] > 3 * self.dx)
        return {"left": layer_budget(cols, away & (cols["x"] < centre), rho_g, -1.0),
                "right": layer_budget(cols, away & (cols["x"] > centre), rho_g, 1.0)}

    def plots(self, rows, run_dir):
        return [line_plot(run_dir / "spread_vs_time.png", rows, "spread", "spread [m]",
                           ref=self.analytic_spread(),
                           ref_label="2D analytic final spread")]


def fluid_area(s) -> float:
    """The concrete's area in the scene's plane: the section (plane), the half-section (axisymmetric)."""
    full = 0.5 * (s.base_diameter + s.top_diameter) * s.height
    return 0.5 * full if s.geometry == "axisymmetric" else full


def cone_volume(s) -> float:
    """The frustum's volume pi H (R_b^2 + R_b R_t + R_t^2) / 3 [m^3] (5.50 L for the standard cone)."""
    rb, rt = s.base_diameter / 2, s.top_diameter / 2
    return math.pi * s.height * (rb * rb + rb * rt + rt * rt) / 3.0


def metrics(cfg, scene, sim):
    """The plane section's spread, or the standard's diameter for the axisymmetric cone."""
    if scene.axisymmetric:
        from .slump_flow_metrics import SlumpFlowMetrics

        return SlumpFlowMetrics(cfg, scene, sim)
    return SlumpMetrics(cfg, scene, sim)


TYPE = SceneType("slump", PARAMS, check, build, metrics, fluid_area)
