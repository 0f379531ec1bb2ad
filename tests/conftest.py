"""Test fixtures: Taichi is started here (CPU, f32), never at import of the package."""
import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def fresh_taichi():
    """A new Taichi runtime (CPU, f32): the fields of every simulator built before are gone. In
    one runtime each further simulator compiles all its kernels anew (their fields are new SNode
    trees); in a fresh one its SNode trees get the ids an earlier runtime gave them, so a simulator
    of sizes built before (in this process or an earlier one) takes its kernels from the offline
    cache."""
    from scc_taichi import runtime

    runtime.init("cpu", "f32")


@pytest.fixture(autouse=True)
def taichi_cpu():
    fresh_taichi()
    yield


def make_config(scene: dict, material: dict | None = None, numerics: dict | None = None, run: dict | None = None,
                gravity=None):
    from scc_taichi import config

    raw = {"scene": scene, "material": material or {}, "numerics": numerics or {}, "run": run or {}}
    if gravity is not None:
        raw["gravity"] = gravity
    return config.from_dict(raw)


WATER = {"density": 1000.0, "plastic_viscosity": 1e-3, "yield_stress": 0.0}
TABLE1 = {"density": 2380.0, "plastic_viscosity": 48.4, "yield_stress": 56.3}
os.environ.setdefault("MPLBACKEND", "Agg")


def cross_shear_flow(s, wall: float, stress_slope: float, mu_p: float, tau_y: float, mu0: float):
    """Steady velocity [m/s] at distance |s| from the centre of a channel (plates) or pipe of the
    Cross model itself (method.md eq. (5), not its Bingham limit), no slip at |s| = wall, under the
    shear stress stress_slope |s| [Pa] (plates: rho G; pipe: rho G / 2): gammadot(s) from
    mu_eff(gammadot) gammadot = stress_slope s, u its integral from the wall."""
    from scipy.optimize import brentq

    from scc_taichi.rheology import cross_np

    ss = np.linspace(0.0, wall, 2001)
    gd = np.array([0.0] + [brentq(lambda g, t=stress_slope * x: float(cross_np(g, mu_p, tau_y, mu0)) * g - t,
                                  0.0, 1e6) for x in ss[1:]])
    u = np.concatenate([[0.0], np.cumsum(0.5 * (gd[1:] + gd[:-1]) * np.diff(ss))])
    return np.interp(np.abs(s), ss, u[-1] - u)


def assert_plug_and_shear_layer(s, gammadot, stress_slope: float, mu_p: float, tau_y: float, dx: float):
    """The steady plates or pipe flow's shear rate (the shear stress stress_slope |s|, as in
    :func:`cross_shear_flow`) 3 dx either side of the plug's edge s_p = tau_y / stress_slope (about
    the kernel's 3h: the kernel-averaged shear rate smears the kink there): the plug's core below
    0.05 1/s, the sheared layer within 10 % of the Bingham rate (stress_slope |s| - tau_y) / mu_p."""
    s = np.abs(s)
    edge = tau_y / stress_slope
    assert gammadot[s < edge - 3 * dx].max() < 0.05
    layer = s > edge + 3 * dx
    err = np.abs(gammadot[layer] / ((stress_slope * s[layer] - tau_y) / mu_p) - 1.0).max()
    assert err < 0.10, err
