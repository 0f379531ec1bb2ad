"""The hydrostatic tank: a fluid column at rest, and its pressure against rho g depth; with
``scene.geometry`` axisymmetric, a cylinder of radius ``width`` (its left wall the axis)."""
from __future__ import annotations

import numpy as np

from ..boundary import Wall
from ..metrics import Metrics
from ..params import ConfigError, P
from .base import Scene, SceneType, check_resolution, hydrostatic, lattice_in

PARAMS = (
    P("width", 0.1, float, "m", "tank width", lo=0.005, hi=10.0),
    P("fluid_height", 0.1, float, "m", "fluid depth H", lo=0.005, hi=10.0),
    P("wall_height", 0.12, float, "m", "tank wall height", lo=0.005, hi=10.0),
    P("geometry", "plane", str, "-", "plane (a 2D tank) or axisymmetric (a cylinder of radius width)",
      choices=("plane", "axisymmetric")),
)


def check(s: dict, dx: float):
    """Walls that can hold the fluid, and a particle size that resolves the tank."""
    if s["fluid_height"] > s["wall_height"]:
        raise ConfigError(f"scene.fluid_height: got {s['fluid_height']:g}; allowed: up to scene.wall_height "
                          f"({s['wall_height']:g} m)")
    check_resolution(s, dx, "width")


def build(cfg) -> Scene:
    """A fluid column at rest in a tank (hydrostatic test)."""
    s, dx = cfg.scene, cfg.numerics.dx
    W, H, Hw = s.width, s.fluid_height, s.wall_height
    fluid = lattice_in(np.array([[0, 0], [W, 0], [W, H], [0, H]], float), dx)
    axi = s.geometry == "axisymmetric"
    walls = [Wall((0.0, 0.0), (W, 0.0), name="floor"),
             Wall((0.0, 0.0), (0.0, Hw), name="axis" if axi else "left", rule="symmetry" if axi else ""),
             Wall((W, 0.0), (W, Hw), name="right")]
    rho, g = cfg.material.density, -cfg.gravity[1]
    return Scene("tank", fluid, walls, (0.0, W, 0.0, Hw), (-0.01, W + 0.01, -0.01, Hw + 0.01),
                 pressure=hydrostatic(fluid, H, rho, g), axisymmetric=axi, info={"fluid_height": H, "width": W})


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


def fluid_area(s) -> float:
    return s.width * s.fluid_height


TYPE = SceneType("tank", PARAMS, check, build, TankMetrics, fluid_area)
