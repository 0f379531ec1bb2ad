"""Configuration: every key declared once, unknown keys and bad values rejected by name."""
import json
import math

import numpy as np
import pytest
from conftest import ROOT

from scc_taichi import config
from scc_taichi.config import ConfigError


def test_defaults_resolve():
    cfg = config.from_dict({"scene": {"type": "slump"}})
    assert cfg.material.density == 2380.0 and cfg.material.plastic_viscosity == 48.4
    assert cfg.material.yield_stress == 56.3 and cfg.numerics.cfl == 0.2
    assert cfg.scene.base_diameter == 0.2 and cfg.scene.height == 0.3
    with pytest.raises(AttributeError):
        cfg.numerics.cfl = 0.3
    with pytest.raises(AttributeError):
        _ = cfg.numerics.no_such_key


@pytest.mark.parametrize("raw,msg", [
    ({"scene": {"type": "slump", "heigth": 0.3}}, "scene.heigth: unknown key"),
    ({"scene": {"type": "cube"}}, "scene.type"),
    ({"scene": {"type": "slump"}, "numerics": {"dx": 0.0}}, "numerics.dx"),
    ({"scene": {"type": "slump"}, "numerics": {"dx": "2mm"}}, "numerics.dx"),
    ({"scene": {"type": "slump"}, "material": {"density": -5}}, "material.density"),
    ({"scene": {"type": "slump"}, "material": {"yield_stress": math.nan}}, "material.yield_stress"),
    ({"scene": {"type": "slump"}, "material": {"mu0_ratio": 0.5}},
     "material.mu0_ratio: got 0.5; allowed: a number in [1, 1e+08] or null"),
    ({"scene": {"type": "slump"}, "numerics": {"ppe_max_iter": 2.5}}, "numerics.ppe_max_iter"),
    ({"scene": {"type": "slump"}, "numerics": {"dynamic_h": 1}}, "numerics.dynamic_h"),
    ({"scene": {"type": "slump"}, "run": {"fields": ["speed"]}}, "run.fields"),
    ({"scene": {"type": "slump"}, "gravity": [0, "down"]}, "gravity"),
    ({"scene": {"type": "slump", "top_diameter": 0.3}}, "scene.top_diameter"),
    ({"scene": {"type": "slump"}, "extra": 1}, "extra: unknown top-level key"),
    ({"scene": {"type": "slump"}, "numerics": {"two_thread_cg": True}}, "numerics.two_thread_cg: unknown key"),
])
def test_rejections_name_the_field(raw, msg):
    with pytest.raises(ConfigError) as e:
        config.from_dict(raw)
    assert msg in str(e.value)
    assert "\n" not in str(e.value)


def test_mu0_ratio_is_null_by_default_and_overrides_the_mix_rule():
    """material.mu0_ratio absent or null: mu_0 from the mix (method.md eq. (5b)); a number sets it."""
    cfg = config.from_dict({"scene": {"type": "slump"}})
    assert cfg.material.mu0_ratio is None
    cfg = config.from_dict({"scene": {"type": "slump"}, "material": {"mu0_ratio": None}})
    assert cfg.material.mu0_ratio is None
    assert config.from_dict({"scene": {"type": "slump"}, "material": {"mu0_ratio": 1e4}}).material.mu0_ratio == 1e4


def test_overrides_go_through_the_same_checks(tmp_path):
    p = tmp_path / "c.json"
    p.write_text('{"scene": {"type": "slump"}}')
    cfg = config.load(p, ["numerics.cfl=0.1", "run.name=abc"])
    assert cfg.numerics.cfl == 0.1 and cfg.run.name == "abc"
    with pytest.raises(ConfigError, match="numerics.cfl"):
        config.load(p, ["numerics.cfl=5"])
    with pytest.raises(ConfigError, match="expected section.key=value"):
        config.load(p, ["cfl=0.1"])


def test_every_parameter_has_unit_and_description():
    for params in list(config.SECTIONS.values()) + list(config.SCENE_PARAMS.values()):
        for p in params:
            assert p.unit and p.doc, p.key
            if p.kind in (int, float):
                assert p.lo is not None and p.hi is not None, p.key


def test_realisation_moves_the_start_positions_by_a_rounding_level_amount():
    """run.realisation k >= 1: every fluid particle moved by at most 1e-4 dx, differently for each k,
    the same for the same k; 0 is the lattice as built."""
    from scc_taichi import scenes

    raw = json.loads((ROOT / "configs" / "slump_flow.json").read_text())
    raw["numerics"]["dx"] = 0.006

    def fluid(k):
        r = json.loads(json.dumps(raw))
        r["run"]["realisation"] = k
        return scenes.build(config.from_dict(r)).fluid

    x0, x1, x2 = fluid(0), fluid(1), fluid(2)
    d1 = np.abs(x1 - x0)
    assert d1.max() <= 1e-4 * 0.006 and d1.min() < d1.max() and np.median(d1) > 1e-5 * 0.006
    assert not np.array_equal(x1, x2) and np.array_equal(x1, fluid(1))
    assert x1.shape == x0.shape and (x1[:, 0] > 0).all()
