"""Every shipped config loads, builds its scene and takes two finite steps (PySPH-style smoke run)."""
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT
from scc_taichi import config, scenes
from scc_taichi.solver import ISPH

# the run configs (configs/ also holds a sweep file and a measured file: no scene of their own)
CONFIGS = sorted(p for p in (ROOT / "configs").glob("*.json") if "scene" in json.loads(p.read_text()))
# the 2 mm configs (10,000-15,000 particles) and those with kernels no fast test compiles run in the slow tier
FAST = {"slump_coarse", "lbox_coarse", "tank"}


def test_the_configs_the_readme_names_exist():
    names = {p.name for p in CONFIGS}
    assert {"slump.json", "slump_text_mix.json", "slump_coarse.json", "dam_break.json"} <= names


@pytest.mark.parametrize("path", [p if p.stem in FAST else pytest.param(p, marks=pytest.mark.slow) for p in CONFIGS],
                         ids=lambda p: p.stem)
def test_config_two_steps(path: Path):
    cfg = config.load(path)
    sc = scenes.build(cfg)
    # the scene declares only what it needs: every fluid particle inside its domain, walls listed
    xmin, xmax, ymin, ymax = sc.domain
    assert (sc.fluid[:, 0] >= xmin).all() and (sc.fluid[:, 0] <= xmax).all()
    assert (sc.fluid[:, 1] >= ymin).all() and (sc.fluid[:, 1] <= ymax).all()
    sim = ISPH(cfg, sc)
    for _ in range(2):
        info = sim.step()
    s = sim.snapshot()
    assert np.isfinite(s["x"]).all() and np.isfinite(s["u"]).all() and np.isfinite(s["p"]).all()
    assert info.dt > 0 and info.n_images > 0
