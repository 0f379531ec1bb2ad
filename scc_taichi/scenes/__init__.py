"""Scenes: geometry, particles and events from the config, returned as NumPy data.

A scene is one module here (slump, lbox, dam_break, tank, plates) that declares, as its
:class:`SceneType` ``TYPE``, everything particular to it: its parameters (the config's ``scene``
section), its checks, its builder, its measures (a :class:`~scc_taichi.metrics.Metrics` subclass)
and its fluid area (for the memory estimate). A builder declares only what the scene needs: its
fluid particles, its wall segments, the domain the particles may occupy (the cell grid is sized
from it) and the view for frames. A new scene is one module, its entry in ``SCENE_TYPES`` below
and one JSON file under configs/.
"""
from __future__ import annotations

import numpy as np

from . import dam_break, lbox, plates, slump, tank
from .base import Scene, SceneType, check_resolution, hydrostatic, lattice_in  # noqa: F401
from .lbox import bar_clear_gap, lbox_bars  # noqa: F401

# The registry: scene.type -> its declaration, in the order the config lists them.
SCENE_TYPES: dict[str, SceneType] = {t.name: t for t in (slump.TYPE, lbox.TYPE, dam_break.TYPE, tank.TYPE,
                                                          plates.TYPE)}


REALISATION_AMPLITUDE = 1e-4  # dx: a realisation's largest move of a start position


def build(cfg) -> Scene:
    """The scene of ``cfg``; with ``run.realisation`` k >= 1 each fluid particle's start position moved by
    a uniform random amount in [-a, a]^2, a = 1e-4 dx (NumPy's default generator seeded k): a change far
    below any length of the flow (0.3 um at 3 mm) but above the rounding of an f32 coordinate, which
    the flow then amplifies as rounding differences do: another realisation of the same run."""
    scene = SCENE_TYPES[cfg.scene_type].build(cfg)
    k = cfg.run.realisation
    if k:
        a = REALISATION_AMPLITUDE * cfg.numerics.dx
        scene.fluid = scene.fluid + np.random.default_rng(k).uniform(-a, a, scene.fluid.shape)
    return scene
