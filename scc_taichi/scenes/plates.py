"""Flow between two fixed plates, periodic along them and driven by a body force (the Bingham
and Newtonian profiles of the core tests); with ``scene.geometry`` axisymmetric, the flow in a
pipe of diameter ``gap`` along its axis (the Buckingham-Reiner profile)."""
from __future__ import annotations

import numpy as np

from ..boundary import Wall
from ..metrics import Metrics
from ..params import P
from .base import Scene, SceneType, check_resolution, lattice_in

PARAMS = (
    P("gap", 0.05, float, "m", "distance between the plates 2H", lo=0.001, hi=10.0),
    P("length", 0.04, float, "m", "periodic length in the flow direction", lo=0.001, hi=10.0),
    P("body_force", 2.0, float, "m/s^2", "driving body force per unit mass along the flow", lo=0.0, hi=1e4),
    P("geometry", "plane", str, "-", "plane (two plates, flow along x) or axisymmetric (a pipe of diameter gap, "
      "flow along its axis z)", choices=("plane", "axisymmetric")),
)


def check(s: dict, dx: float):
    """A particle size that resolves the gap."""
    check_resolution(s, dx, "gap")


def build(cfg) -> Scene:
    """Flow between two fixed plates at y = -H and y = H, periodic in x, driven by a body force
    along x (gravity is replaced by it)."""
    s, dx = cfg.scene, cfg.numerics.dx
    H, L = s.gap / 2, s.length
    ext = 4.0 * dx * 2.0 * 2.0  # walls reach past the periodic ends (their ghosts need mirrors)
    if s.geometry == "axisymmetric":  # the pipe: r in [0, H], periodic in z, the axis a symmetry line
        fluid = lattice_in(np.array([[0, 0], [H, 0], [H, L], [0, L]], float), dx)
        walls = [Wall((H, -ext), (H, L + ext), name="pipe"), Wall((0.0, L + ext), (0.0, -ext), name="axis", rule="symmetry")]
        return Scene("plates", fluid, walls, (0.0, H, 0.0, L), (0.0, H, 0.0, L), periodic=(1, 0.0, L),
                     gravity=(0.0, s.body_force), axisymmetric=True, info={"half_gap": H})
    fluid = lattice_in(np.array([[0, -H], [L, -H], [L, H], [0, H]], float), dx, y0=-H)
    walls = [Wall((-ext, -H), (L + ext, -H), name="bottom"), Wall((L + ext, H), (-ext, H), name="top")]
    return Scene("plates", fluid, walls, (0.0, L, -H, H), (0.0, L, -H, H), periodic=(0, 0.0, L),
                 gravity=(s.body_force, 0.0), info={"half_gap": H})


class PlatesMetrics(Metrics):
    pass


def fluid_area(s) -> float:
    return s.gap * s.length * (0.5 if s.geometry == "axisymmetric" else 1.0)


TYPE = SceneType("plates", PARAMS, check, build, PlatesMetrics, fluid_area)
