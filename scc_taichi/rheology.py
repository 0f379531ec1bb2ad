"""Cross model (regularised Bingham), the 2D shear-rate magnitude and a pair's viscosity
(method.md eqs. (4)-(5), (24b)).

mu_eff = mu_p + (mu_0 - mu_p) / (1 + K gammadot^n),  K = mu_0 / tau_y  [Pa s]
gammadot = sqrt(2 (du/dx)^2 + 2 (dv/dy)^2 + (du/dy + dv/dx)^2)       [1/s]

tau_y = 0 gives a Newtonian fluid of viscosity mu_p.
"""

import numpy as np
import taichi as ti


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
