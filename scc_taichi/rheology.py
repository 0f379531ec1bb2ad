"""Cross model (regularised Bingham), the 2D shear-rate magnitude and a pair's viscosity
(method.md eqs. (4)-(5), (24b)).

mu_eff = mu_p + (mu_0 - mu_p) / (1 + K gammadot^n),  K = mu_0 / tau_y  [Pa s]
gammadot = sqrt(2 (du/dx)^2 + 2 (dv/dy)^2 + (du/dy + dv/dx)^2)       [1/s]

tau_y = 0 gives a Newtonian fluid of viscosity mu_p.
mu_0 from the mix (eq. (5b)): max(1000 mu_p, tau_y^2 / (mu_p gammadot_y^2)), gammadot_y = 0.04 1/s.
"""

import numpy as np
import taichi as ti


MU0_RATIO_FLOOR = 1000.0   # eq. (5b): the least mu_0 / mu_p
YIELD_CREEP_RATE = 0.04    # eq. (5b): the largest shear rate [1/s] at which the regularised mix carries tau_y


def mu0_of(mu_p: float, tau_y: float, ratio: float | None = None) -> float:
    """The Cross model's viscosity at rest mu_0 [Pa s] (method.md eq. (5b)). With ``ratio``
    (material.mu0_ratio) it is ratio * mu_p; without, it is chosen from the mix: at least 1000 mu_p,
    and large enough that a stress of tau_y shears the regularised mix no faster than
    gammadot_y = 0.04 1/s. That rate is tau_y / sqrt(mu_0 mu_p) (n = 1, mu_0 >> mu_p), so
    mu_0 >= tau_y^2 / (mu_p gammadot_y^2). The Table 1 mix (48.4 Pa s, 56.3 Pa) gets the floor,
    1000 mu_p (0.037 1/s at yield); the text mix (4 Pa s, 200 Pa) 1.56e6 mu_p, where 1000 mu_p
    would let it flow at 1.6 1/s under its yield stress."""
    if ratio is not None:
        return ratio * mu_p
    return max(MU0_RATIO_FLOOR * mu_p, tau_y * tau_y / (mu_p * YIELD_CREEP_RATE**2))


def cross_np(gammadot, mu_p: float, tau_y: float, mu0: float, n: float = 1.0):
    """Effective viscosity of the Cross model [Pa s]; NumPy twin of :func:`cross`."""
    g = np.asarray(gammadot, dtype=np.float64)
    if tau_y <= 0.0:
        return np.full_like(g, mu_p)
    K = mu0 / tau_y
    return mu_p + (mu0 - mu_p) / (1.0 + K * g**n)


def shear_rate_np(L):
    """gammadot from velocity gradients L[..., a, b] = du_a/dx_b."""
    L = np.asarray(L)
    return np.sqrt(2 * L[..., 0, 0] ** 2 + 2 * L[..., 1, 1] ** 2 + (L[..., 0, 1] + L[..., 1, 0]) ** 2)


@ti.func
def cross(gammadot, mu_p, tau_y, mu0, n):
    mu = mu_p
    if tau_y > 0.0:
        mu = mu_p + (mu0 - mu_p) / (1.0 + (mu0 / tau_y) * ti.pow(gammadot, n))
    return mu


@ti.func
def shear_rate(L):
    """L is a 2x2 ti.Matrix of du_a/dx_b."""
    s = L[0, 1] + L[1, 0]
    return ti.sqrt(2.0 * L[0, 0] ** 2 + 2.0 * L[1, 1] ** 2 + s * s)


@ti.func
def pair_viscosity(mu_i, mu_j):
    """The viscosity between two particles in the viscous operator (eq. (24b)): the harmonic mean
    2 mu_i mu_j / (mu_i + mu_j). Across a yield surface mu_eff changes by up to mu_0 / mu_p in one
    spacing; where the plastic part dominates (mu ~ tau_y / gammadot, gammadot linear between the
    two) the harmonic mean is mu at the pair's mean shear rate, where the arithmetic mean would
    hand the yielded particle half the plug's viscosity."""
    return 2.0 * mu_i * mu_j / (mu_i + mu_j)
