"""The lubrication model behind benchmarks.creep (how long the Cross pile itself takes to come to
rest): its rheology table, thin-film flux and spread measures against closed forms."""
import math

import numpy as np
import pytest

from benchmarks import creep
from scc_taichi.rheology import cross_np

MU_P, TAU_Y = 48.4, 56.3


@pytest.mark.parametrize("ratio", [100.0, 1000.0, 10000.0])
def test_cross_inverse_matches_the_model_and_its_rate_at_yield(ratio):
    """gammadot(tau) inverts tau = mu_eff(gammadot) gammadot (rheology.cross_np) to 0.1 %; at
    tau = tau_y the Cross fluid flows at ~tau_y / sqrt(mu_0 mu_p) (K gammadot ~ sqrt(mu_0 / mu_p)),
    30x faster than tau_y / mu_0 at mu_0 = 1000 mu_p."""
    mu0 = ratio * MU_P
    film = creep.CrossFilm(MU_P, TAU_Y, mu0)
    gd = np.logspace(-6, 2, 50)
    tau = gd * cross_np(gd, MU_P, TAU_Y, mu0)
    assert film.gammadot(tau) == pytest.approx(gd, rel=1e-3)
    at_yield = float(film.gammadot(np.array([TAU_Y]))[0])
    assert at_yield == pytest.approx(TAU_Y / math.sqrt(mu0 * MU_P), rel=0.06)
    assert at_yield > 0.1 * math.sqrt(ratio) * TAU_Y / mu0


def test_film_flux_has_the_newtonian_and_bingham_limits():
    """G(tau) = int_0^tau t gammadot dt: tau^3 / (3 mu_0) far below the yield stress (a film of the
    unyielded viscosity: q = rho g h^3 |h_x| / (3 mu_0)); far above it the Bingham flux's leading
    term (tau^3 / 3 - tau_y tau^2 / 2) / mu_p (the yield stress's cubic correction ignored: 3 %)."""
    mu0 = 1000.0 * MU_P
    film = creep.CrossFilm(MU_P, TAU_Y, mu0)
    low = np.array([1e-3, 1e-2, 0.05]) * TAU_Y
    assert film.G(low) == pytest.approx(low**3 / (3.0 * mu0), rel=0.05)
    high = np.array([20.0, 50.0]) * TAU_Y
    bingham = (high**3 / 3.0 - TAU_Y * high**2 / 2.0) / MU_P
    assert film.G(high) == pytest.approx(bingham, rel=0.03)


def test_moment_spread_reads_the_yield_shape_and_the_threshold_front():
    """The yield shape h = c sqrt(L - |x|) of a given spread and area: its area is kept, its second
    moment gives the spread back (0.5 % on 2 mm cells), and the thickness-threshold front sits
    where h falls through the threshold."""
    dx = 0.002
    x = (np.arange(425) + 0.5) * dx
    spread, area = 1.1, 0.045
    h = creep.yield_shape(x, spread, area)
    assert 2.0 * h.sum() * dx == pytest.approx(area, rel=0.01)
    assert creep.moment_spread(x, h) == pytest.approx(spread, rel=0.005)
    c = 0.5 * area / (2.0 / 3.0 * (0.5 * spread) ** 1.5)
    thick = 0.005
    expected = 0.5 * spread - (thick / c) ** 2
    assert creep.front(x, h, thick) == pytest.approx(expected, abs=dx)


def test_film_spreads_ever_slower_and_less_when_stiffer():
    """From the yield shape of the 3 s spread the Cross film spreads, ever slower;
    a stiffer regularisation (larger mu_0) creeps less."""
    rows = creep.spread_history(1000.0, 20.0, dx=0.008, every=1.0)
    s = np.array([r[3] for r in rows])
    assert np.all(np.diff(s) > 0)
    rates = np.diff(s)
    assert rates[-1] < 0.5 * rates[0]
    stiff = creep.spread_history(10000.0, 20.0, dx=0.008, every=1.0)
    assert stiff[-1][3] < rows[-1][3]
