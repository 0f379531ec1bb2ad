"""A resting layer's stress budget (method.md eq. (46b), metrics.layer_budget): on layers built by
hand, and on plane slump piles at rest, one stopped by yield, one carried past its yield shape."""
import numpy as np
import pytest

from conftest import ROOT
from scc_taichi import config


def _layer(h_of_x, dx, length=0.6):
    """Particles on a dx lattice under the surface h(x) on a floor at y = 0, 0 <= x < length."""
    xs = (np.arange(int(round(length / dx))) + 0.5) * dx
    pts = [(a, (j + 0.5) * dx) for a in xs for j in range(int(h_of_x(a) / dx))]
    return np.array(pts)


@pytest.mark.parametrize("downhill", [1.0, -1.0])
def test_a_resting_layer_budget_reads_the_floor_stress_from_pressure_and_longitudinal_stress(downhill):
    """metrics.layer_budget (method.md eq. (46b)) on layers built by hand (rho g = 2380 x 9.81, dx = 2
    mm): a layer on the yield shape of 60 Pa under hydrostatic pressure reads 60 Pa from its surface,
    its pressure and its floor budget (measured 59.5-59.8 Pa: the columns quantised to dx), and the floor row's
    shear as set; a flat layer 70 mm deep whose plug carries tau_xx = k x reads no slope and a floor
    stress of k H; ``downhill`` -1 (the surface rising with x, a pile's left flank) reads the same."""
    from scc_taichi.metrics import layer_budget, layer_columns

    rho_g, dx, tau0, L = 2380 * 9.81, 0.002, 60.0, 0.6

    def flip(v):  # the layer mirrored about x = L/2 when the surface rises with x
        return v if downhill > 0 else L - v

    h = lambda a: np.sqrt(0.05**2 + 2 * tau0 * (L - flip(a)) / rho_g)  # noqa: E731
    x = _layer(h, dx, L)
    top = np.array([h(a) for a in x[:, 0]])
    p = rho_g * (np.floor(top / dx) * dx - x[:, 1])  # zero at the layer's discrete top (dx/2 above the top row)
    tau = np.zeros((len(x), 2, 2))
    tau[:, 0, 1] = tau[:, 1, 0] = -downhill * tau0
    edges = np.arange(0.0, L + 1e-9, 2 * dx)
    cols = layer_columns(x, p, tau, edges, dx)
    sel = (cols["x"] > 0.1) & (cols["x"] < L - 0.1)
    b = layer_budget(cols, sel, rho_g, downhill)
    for k in ("thin_layer_Pa", "pressure_Pa", "floor_Pa"):
        assert b[k] == pytest.approx(tau0, rel=0.02), (k, b)
    assert b["floor_Pa"] == b["pressure_Pa"]  # no longitudinal stress
    assert b["floor_row_Pa"] == pytest.approx(tau0)

    H, k = 0.07, 200.0  # Pa/m: tau_xx from -60 to +60 Pa along the layer
    x = _layer(lambda a: H, dx, L)
    p = rho_g * (H - x[:, 1])
    tau = np.zeros((len(x), 2, 2))
    tau[:, 0, 0] = downhill * k * (x[:, 0] - L / 2)
    cols = layer_columns(x, p, tau, edges, dx)
    b = layer_budget(cols, sel, rho_g, downhill)
    assert abs(b["thin_layer_Pa"]) < 1e-6 and abs(b["pressure_Pa"]) < 1e-6
    assert b["floor_Pa"] == pytest.approx(k * H, rel=1e-4)
    assert b["floor_row_Pa"] == 0.0
    assert layer_budget(cols, cols["x"] < 4 * dx, rho_g) is None  # fewer than 5 columns


@pytest.mark.slow
@pytest.mark.parametrize("mu_p, lo, hi", [(30.0, 0.85, 1.05), (4.0, 0.2, 0.5)])
def test_a_slump_pile_rests_on_its_yield_stress_or_below_it_when_inertia_carried_it(tmp_path, mu_p, lo, hi):
    """The plane slump at 4 mm with the text mix's 200 Pa (mu_0 from the mix, eq. (5b)), to rest: at
    30 Pa s the slow collapse stops on the yield shape and the pile rests on a floor stress near
    tau_y (measured 185 / 187 Pa by the flanks' budget, 184 / 183 Pa by the floor row's Cross
    stress; the surface reads 236 / 238 Pa); at 4 Pa s (the paper's text mix, 24.7 % past the
    analytic spread) the collapse carries the pile past it and it rests well below yield (68 / 71
    Pa and 71 / 73 Pa): a plug at rest, not a mix that yields below its yield stress. Both flanks,
    the budget within 10 % of the floor row's stress."""
    from scc_taichi import app

    tau_y = 200.0
    cfg = config.load(ROOT / "configs" / "slump.json",
                      ["numerics.dx=0.004", f"material.plastic_viscosity={mu_p}", f"material.yield_stress={tau_y}",
                       "run.t_end=30", "run.render=false", "run.vtk_interval=0", "run.progress_interval=0"])
    res = app.run(cfg, str(tmp_path), log=lambda *a: None)
    s = res.summary
    assert s["status"] == "rest", s["message"]
    for side in ("left", "right"):
        b = s["resting_pile"][side]
        assert lo * tau_y <= b["floor_Pa"] <= hi * tau_y, (side, b)
        assert b["floor_Pa"] == pytest.approx(b["floor_row_Pa"], rel=0.10), (side, b)
