"""What every scene shares: the :class:`Scene` a builder returns, the :class:`SceneType` a scene
module declares, and the helpers the builders and checks use."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..params import ConfigError


@dataclass
class Scene:
    name: str
    fluid: np.ndarray                      # (N, 2) positions [m]
    walls: list                            # list[Wall]
    domain: tuple                          # (xmin, xmax, ymin, ymax) the fluid may occupy [m]
    view: tuple                            # (xmin, xmax, ymin, ymax) rendered [m]
    velocity: np.ndarray | None = None     # (N, 2) initial velocity [m/s]
    pressure: np.ndarray | None = None     # (N,) initial pressure (warm start) [Pa]
    periodic: tuple | None = None          # (axis, lo, hi): periodic along x (0) or y (1) in [lo, hi) [m]
    gravity: tuple | None = None           # overrides the config's gravity (e.g. a driving force)
    circles: list = field(default_factory=list)  # list[Circle]: bars across the section
    axisymmetric: bool = False             # x = (r, z) in a meridional half-plane r >= 0 (method.md section 13)
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SceneType:
    """Everything particular to one scene type, declared in its module and registered in
    ``scenes.SCENE_TYPES`` under ``name`` (the config's ``scene.type``)."""

    name: str
    params: tuple           # tuple[Param, ...]: the keys of the config's scene section
    check: Callable         # (validated scene values: dict, dx) -> None; raises ConfigError
    build: Callable         # cfg -> Scene
    metrics: Callable       # (cfg, scene, sim) -> the Metrics that measures a run (a Metrics subclass)
    fluid_area: Callable    # the config's scene section -> the fluid's area at the start [m^2]


def check_resolution(s: dict, dx: float, key: str) -> None:
    """``dx`` at most a quarter of the scene length ``s[key]``."""
    if s[key] < 4 * dx:
        raise ConfigError(f"numerics.dx: got {dx:g}; allowed: at most a quarter of scene.{key} ({s[key] / 4:.4g} m)")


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
