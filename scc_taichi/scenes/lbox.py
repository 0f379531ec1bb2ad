"""The L-box test (BS EN 12350-10), vertical section along the flow: parameters, checks,
particles, walls and bars, and the H1, H2, passing ratio, T200 and T400 it reports."""
from __future__ import annotations

import numpy as np

from ..boundary import Circle, Wall
from ..metrics import (Metrics, column_top, contiguous_extent, figure, layer_budget, layer_columns, line_plot,
                       save_figure)
from ..params import ConfigError, P
from .base import Scene, SceneType, check_resolution, hydrostatic, lattice_in

PARAMS = (
    P("hopper_length", 0.1, float, "m", "vertical section, inside length in the flow direction (BS EN 12350-10: 100 mm)",
      lo=0.01, hi=5.0),
    P("hopper_height", 0.6, float, "m", "vertical section height (600 mm)", lo=0.05, hi=10.0),
    P("fill_height", 0.6, float, "m", "concrete level in the vertical section at the start", lo=0.01, hi=10.0),
    P("trough_length", 0.7, float, "m", "horizontal section length from the gate to the end wall (about 700 mm)",
      lo=0.05, hi=20.0),
    P("trough_height", 0.15, float, "m", "horizontal section height = gate opening (150 mm)", lo=0.01, hi=5.0),
    P("gate_time", 0.1, float, "s", "the gate is held closed for this long", lo=0.0, hi=100.0),
    P("gate_speed", 0.5, float, "m/s", "gate lift speed", lo=0.001, hi=100.0),
    P("gate_lift", 0.2, float, "m", "how far the gate is lifted (>= trough_height opens it fully)",
      lo=0.001, hi=10.0),
    P("gate_wall", "free_slip", str, "-", "mirror velocity rule on the gate (no slip would drag concrete up)",
      choices=("free_slip", "paper", "no_slip")),
    P("hopper_wall", "free_slip", str, "-",
      "mirror velocity rule on the vertical section's walls (a wetted mould, as the slump cone; no slip leaves films that a 2D section cannot resolve)",
      choices=("free_slip", "paper", "no_slip")),
    P("bars", 3, int, "-", "bars behind the gate: 0, 2 (the standard's 2-bar variant) or 3", lo=0, hi=10),
    P("bar_diameter", 0.012, float, "m", "bar diameter (12 mm)", lo=0.001, hi=0.1),
    P("bar_offset", 0.025, float, "m", "bar centres downstream of the gate", lo=0.0, hi=1.0),
    P("headroom", 0.02, float, "m", "domain height above the vertical section", lo=0.0, hi=10.0),
)


def check(s: dict, dx: float):
    """Geometry an L-box can hold, at a particle size that resolves it."""
    if s["fill_height"] > s["hopper_height"]:
        raise ConfigError(f"scene.fill_height: got {s['fill_height']:g}; allowed: up to scene.hopper_height "
                          f"({s['hopper_height']:g} m)")
    if s["trough_height"] >= s["hopper_height"]:
        raise ConfigError(f"scene.trough_height: got {s['trough_height']:g}; allowed: below scene.hopper_height "
                          f"({s['hopper_height']:g} m)")
    n, d = s["bars"], s["bar_diameter"]
    if n:
        gap = clear_gap(s["trough_height"], n, d)
        if gap <= 0:
            raise ConfigError(f"scene.bars: {n} bars of {d * 1e3:g} mm do not fit the {s['trough_height'] * 1e3:g} mm "
                              f"gate opening; allowed: at most {int(s['trough_height'] / d) - 1}")
        if gap < 3 * dx:
            raise ConfigError(f"numerics.dx: got {dx:g}; allowed: at most a third of the {gap * 1e3:.1f} mm clear "
                              f"gap between the bars ({gap / 3:.4g} m)")
        if s["bar_offset"] < 0.5 * d + 2 * dx:
            raise ConfigError(f"scene.bar_offset: got {s['bar_offset']:g}; allowed: at least half a bar plus "
                              f"2 dx behind the gate ({0.5 * d + 2 * dx:g} m)")
        if s["bar_offset"] + 0.5 * d + 2 * dx > s["trough_length"]:
            raise ConfigError(f"scene.bar_offset: got {s['bar_offset']:g}; allowed: bars inside the trough "
                              f"(below {s['trough_length'] - 0.5 * d - 2 * dx:g} m)")
    if min(s["hopper_length"], s["trough_height"]) < 5 * dx:
        raise ConfigError(f"numerics.dx: got {dx:g}; allowed: at most a fifth of the hopper length and the trough "
                          f"height ({min(s['hopper_length'], s['trough_height']) / 5:.4g} m)")
    check_resolution(s, dx, "hopper_length")


def clear_gap(height: float, bars: int, diameter: float) -> float:
    """The clear gap [m] between ``bars`` bars of ``diameter`` spaced evenly over an opening of
    ``height`` (and from the floor and the top of the opening)."""
    return (height - bars * diameter) / (bars + 1)


def bar_clear_gap(s) -> float | None:
    """The clear gap [m] between the L-box bars of the scene section ``s`` (None: no bars)."""
    return clear_gap(s.trough_height, s.bars, s.bar_diameter) if s.bars else None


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


def build(cfg) -> Scene:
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
                 info={"area": float(fluid_area(s)), "gate_x": Lh, "x_end": x_end,
                       "gate_open_time": s.gate_time + min(s.gate_lift, Ht) / s.gate_speed,
                       "bar_clear_gap": bar_clear_gap(s)})


class LBoxMetrics(Metrics):
    """The L-box measures (BS EN 12350-10), in the section: H1, the concrete depth left in the
    vertical section (the mean of the column heights across it); H2, the depth at the end wall
    (over the last ``3 dx`` of the trough); the passing ratio PL = H2/H1; the front, the distance
    from the gate to the leading edge of the concrete body on the floor; T200 and T400, when the
    front reaches 200 and 400 mm; and the resting layer's apparent yield stress and stress budget."""

    columns = Metrics.columns[:2] + ["front", "H1", "H2", "PL"] + Metrics.columns[2:]

    def __init__(self, cfg, scene, sim):
        super().__init__(cfg, scene, sim)
        self.gate_x, self.x_end = scene.info["gate_x"], scene.info["x_end"]

    def front(self, x):
        lo, hi = contiguous_extent(x, self.dx, 4.0 * self.dx, centre=0.5 * self.gate_x)
        return max(0.0, hi - self.gate_x)

    def rest_levels(self, x, row):
        """At rest (method.md eq. (47)): the front, H1 and H2 all still (the front stops at the end wall
        while the levels go on settling); the sample ``row`` has them."""
        return row["front"], row["H1"], row["H2"]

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

    def _profile_edges(self):
        return np.arange(0.0, self.x_end + 1e-9, 2 * self.dx)

    def profile(self, x):
        """The free surface along the whole box: (station x, column height) every 2 dx."""
        edges = self._profile_edges()
        return [[round(float(0.5 * (a + b)), 6), round(column_top(x, a, b, self.dx), 6)]
                for a, b in zip(edges[:-1], edges[1:])]

    def summary(self, rows, snap):
        x = snap["x"]
        h1, h2 = self.heights(x)
        trough_length = self.x_end - self.gate_x
        reach = lambda dist: next((r["time"] for r in rows if r["front"] >= dist), None)  # noqa: E731
        end_t = reach(trough_length - self.dx)
        layer = self.resting_layer(snap)
        return {"H1_m": h1, "H2_m": h2, "passing_ratio_PL": h2 / h1 if h1 > 0 else 0.0,
                "apparent_yield_stress_Pa": max(0.0, layer["thin_layer_Pa"]) if layer else None,
                "floor_stress_Pa": layer["floor_Pa"] if layer else None, "resting_layer": layer,
                "T200_s": reach(0.2), "T400_s": reach(0.4), "front_final_m": self.front(x),
                "reached_end": end_t is not None, "reached_end_s": end_t,
                "bars": self.cfg.scene.bars, "bar_clear_gap_m": self.scene.info["bar_clear_gap"],
                "fraction_past_gate": float(np.mean(x[:, 0] > self.gate_x)),
                "final_profile": self.profile(x)}

    def resting_layer(self, snap) -> dict | None:
        """The resting layer in the trough, from 100 mm past the gate to 50 mm before the end wall or,
        where the concrete stopped short of it, before the front (the nose, where the thin-layer
        solution's slope is unbounded, is a few particles high), where the layer is thicker than
        2 dx, in the profile's columns: its stress budget (:func:`~scc_taichi.metrics.layer_budget`,
        method.md eq. (46b)). ``thin_layer_Pa`` is the apparent yield stress (46): a thin layer of a
        yield-stress fluid at rest has d(h^2)/dx = -2 tau_y / (rho g). ``floor_Pa`` is the shear the
        floor exerts on the layer: at rest on the yield shape it is tau_y; the surface reads steeper
        than the floor holds where the pressure is not hydrostatic from the particles' top, where the
        plug carries longitudinal stress and where the pressure gradient (22b) pushes less than the
        pressure does (method.md section 10). None if the concrete did not cover that stretch."""
        x = snap["x"]
        front = self.gate_x + self.front(x)
        end = self.x_end if front >= self.x_end - self.dx else front  # reached the end wall as in summary()
        cols = layer_columns(x, snap["p"], snap["tau"], self.sim.wall_traction(), self._profile_edges(), self.dx)
        sel = (cols["x"] > self.gate_x + 0.1) & (cols["x"] < end - 0.05) & (cols["h"] > 2 * self.dx)
        rho_g = self.cfg.material.density * abs(self.cfg.gravity[1])
        return layer_budget(cols, sel, rho_g)

    def plots(self, rows, run_dir):
        return [line_plot(run_dir / "front_vs_time.png", rows, "front", "front from the gate [m]",
                           ref=self.x_end - self.gate_x, ref_label="end wall"),
                self._profile_plot(run_dir / "profile.png", rows)]

    def _profile_plot(self, path, rows):
        from matplotlib.patches import Circle

        s = self.cfg.scene
        prof = np.array(self.profile(self.sim.snapshot()["x"]))
        fig, ax = figure((9, 4))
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
        return save_figure(fig, path)


def fluid_area(s) -> float:
    return s.hopper_length * s.fill_height


TYPE = SceneType("lbox", PARAMS, check, build, LBoxMetrics, fluid_area)
