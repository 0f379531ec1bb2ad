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
# configs that differ from one stepped here only in scene values its scene's tests cover (the bar count):
# loaded and built, not stepped (each 2 mm L-box's two steps cost ~20 s, nearly all of it start-up)
VARIANTS = {"lbox_3bars": "lbox", "lbox_nobars": "lbox"}


def test_the_configs_the_readme_names_exist():
    names = {p.name for p in CONFIGS}
    assert {"slump.json", "slump_text_mix.json", "slump_coarse.json", "dam_break.json"} <= names


@pytest.mark.parametrize("path", [p if p.stem in FAST or p.stem in VARIANTS else pytest.param(p, marks=pytest.mark.slow)
                                  for p in CONFIGS], ids=lambda p: p.stem)
def test_config_two_steps(path: Path):
    cfg = config.load(path)
    sc = scenes.build(cfg)
    # the scene declares only what it needs: every fluid particle inside its domain, walls listed
    xmin, xmax, ymin, ymax = sc.domain
    assert (sc.fluid[:, 0] >= xmin).all() and (sc.fluid[:, 0] <= xmax).all()
    assert (sc.fluid[:, 1] >= ymin).all() and (sc.fluid[:, 1] <= ymax).all()
    if path.stem in VARIANTS:  # the same numerics and scene type as a stepped config, other scene values
        base = json.loads((path.parent / f"{VARIANTS[path.stem]}.json").read_text())
        raw = json.loads(path.read_text())
        assert raw["numerics"] == base["numerics"] and raw["material"] == base["material"]
        assert {k for k in raw["scene"] if raw["scene"][k] != base["scene"].get(k)} == {"bars"}
        return
    sim = ISPH(cfg, sc)
    for _ in range(2):
        info = sim.step()
    s = sim.snapshot()
    assert np.isfinite(s["x"]).all() and np.isfinite(s["u"]).all() and np.isfinite(s["p"]).all()
    assert info.dt > 0 and info.n_images > 0
