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
def test_a_resting_layer_budget_reads_its_surface_pressure_and_floor(downhill):
    """metrics.layer_budget (method.md eq. (46b)) on a layer built by hand (rho g = 2380 x 9.81, dx =
    2 mm) on the yield shape of 60 Pa, under hydrostatic pressure from its discrete top, its floor
    row's particles each pulled back by 60 Pa x dx and sheared at 60 Pa: the surface and the
    pressure read 60 Pa (measured 59.8 / 59.5 Pa: the columns quantised to dx), the floor and its
    row 60 Pa; ``downhill`` -1 (the surface rising with x, a pile's left flank) reads the same."""
    from scc_taichi.metrics import layer_budget, layer_columns

    rho_g, dx, tau0, L = 2380 * 9.81, 0.002, 60.0, 0.6

    def flip(v):  # the layer mirrored about x = L/2 when the surface rises with x
        return v if downhill > 0 else L - v

    h = lambda a: np.sqrt(0.05**2 + 2 * tau0 * (L - flip(a)) / rho_g)  # noqa: E731
    x = _layer(h, dx, L)
    top = np.array([h(a) for a in x[:, 0]])
    p = rho_g * (np.floor(top / dx) * dx - x[:, 1])  # zero at the layer's discrete top (dx/2 above the top row)
    floor_row = x[:, 1] < dx
    tau = np.zeros((len(x), 2, 2))
    tau[floor_row, 0, 1] = tau[floor_row, 1, 0] = -downhill * tau0
    wall = np.zeros((len(x), 2))
    wall[floor_row, 0] = -downhill * tau0 * dx  # N/m: one floor particle per dx of floor
    edges = np.arange(0.0, L + 1e-9, 2 * dx)
    cols = layer_columns(x, p, tau, wall, edges, dx)
    sel = (cols["x"] > 0.1) & (cols["x"] < L - 0.1)
    b = layer_budget(cols, sel, rho_g, downhill)
    for k in ("thin_layer_Pa", "pressure_Pa"):
        assert b[k] == pytest.approx(tau0, rel=0.02), (k, b)
    assert b["floor_Pa"] == pytest.approx(tau0) and b["floor_row_Pa"] == pytest.approx(tau0)
    assert layer_budget(cols, cols["x"] < 4 * dx, rho_g) is None  # fewer than 5 columns


@pytest.mark.slow
@pytest.mark.parametrize("mu_p, lo, hi", [(30.0, 0.90, 1.05), (4.0, 0.2, 0.5)])
def test_a_slump_pile_rests_on_its_yield_stress_or_below_it_when_inertia_carried_it(tmp_path, mu_p, lo, hi):
    """The plane slump at 4 mm with the text mix's 200 Pa (mu_0 from the mix, eq. (5b)), to rest. At
    30 Pa s the slow collapse stops on the yield shape: the floor holds each flank at tau_y (measured
    196 / 194 Pa, the floor row's Cross stress 184 / 183 Pa), though the surface reads 236 / 238 Pa
    (method.md section 10). At 4 Pa s (the paper's text mix, 24.7 % past the analytic spread) the
    collapse carries the pile past it and it rests well below yield (75 / 64 Pa, the floor row 73 /
    71 Pa): a plug at rest, not a mix that yields below its yield stress."""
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
        assert b["floor_Pa"] == pytest.approx(b["floor_row_Pa"], rel=0.15), (side, b)
    assert s["floor_stress_Pa"] == pytest.approx(np.mean([s["resting_pile"][k]["floor_Pa"] for k in ("left", "right")]))
