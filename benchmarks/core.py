"""Core validation figures: hydrostatic tank (errors, ms/step) and Bingham plates (profile error).

    python -m benchmarks.core            # prints a table, writes benchmarks/results/core.json
"""
import math
import time

import numpy as np

from ._common import machine, table, write


def _timed(sim, t_end):
    """Run to t_end after one (compiling) step; returns (wall seconds, timed steps)."""
    sim.step()
    t0 = time.perf_counter()
    n0 = sim.step_count
    while sim.t < t_end:
        sim.step()
    return time.perf_counter() - t0, sim.step_count - n0


def hydrostatic(dx, t_end=1.0):
    from scc_taichi import config, scenes
    from scc_taichi.solver import ISPH

    cfg = config.from_dict({"scene": {"type": "tank", "width": 0.1, "fluid_height": 0.1, "wall_height": 0.12},
                            "material": {"density": 1000, "plastic_viscosity": 1e-3, "yield_stress": 0},
                            "numerics": {"dx": dx}})
    sim = ISPH(cfg, scenes.build(cfg))
    wall, steps = _timed(sim, t_end)
    s = sim.snapshot()
    x, p = s["x"], s["p"]
    ys = x[s["fs"].astype(bool), 1].mean()
    below = x[:, 1] < ys - 1.5 * dx
    ex = 1000 * 9.81 * (ys - x[below, 1])
    return {"case": "hydrostatic", "dx_mm": dx * 1e3, "particles": sim.state.n_fluid, "steps": steps,
            "ms_per_step": 1e3 * wall / steps, "us_per_particle_step": 1e6 * wall / steps / sim.state.n_fluid,
            "p_max_rel_err": float((np.abs(p[below] - ex) / ex).max()),
            "p_err_vs_fill_height": float(np.abs(p[below] - 1000 * 9.81 * (0.1 - x[below, 1])).max() / (1000 * 9.81 * 0.1)),
            "max_speed_over_sqrt_gH": float(np.linalg.norm(s["u"], axis=1).max() / math.sqrt(9.81 * 0.1)),
            "wall_corrections": sim.wall_corrections}


def bingham(dx, mu0_ratio, t_end=1.0):
    from scc_taichi import config, scenes
    from scc_taichi.solver import ISPH

    H, rho, mu_p, tau = 0.025, 2380.0, 48.4, 56.3
    G = tau / (0.4 * H) / rho
    cfg = config.from_dict({"scene": {"type": "plates", "gap": 2 * H, "length": 0.02, "body_force": G},
                            "material": {"density": rho, "plastic_viscosity": mu_p, "yield_stress": tau,
                                         "mu0_ratio": mu0_ratio},
                            "numerics": {"dx": dx, "wall_velocity": "no_slip"}})
    sim = ISPH(cfg, scenes.build(cfg))
    wall, steps = _timed(sim, t_end)
    s = sim.snapshot()
    y, u = np.abs(s["x"][:, 1]), s["u"][:, 0]
    y0 = tau / (rho * G)
    ue = np.where(y < y0, rho * G / (2 * mu_p) * (H**2 - y0**2) - tau / mu_p * (H - y0),
                  rho * G / (2 * mu_p) * (H**2 - y**2) - tau / mu_p * (H - y))
    return {"case": "bingham", "dx_mm": dx * 1e3, "mu0_ratio": mu0_ratio, "particles": sim.state.n_fluid,
            "steps": sim.step_count, "ms_per_step": 1e3 * wall / steps,
            "l2_rel_err": float(math.sqrt(np.mean((u - ue) ** 2) / np.mean(ue**2))),
            "mean_visc_iterations": None if sim.last is None else sim.last.visc_iter}


def main():
    from scc_taichi import runtime

    runtime.init("cpu", "f32")
    rows = [hydrostatic(0.004), hydrostatic(0.002)]
    rows += [bingham(dx, r) for dx in (0.002, 0.001) for r in (100.0, 1000.0)]
    print(table(rows, ["case", "dx_mm", "mu0_ratio", "particles", "steps", "ms_per_step", "us_per_particle_step",
                       "p_max_rel_err", "p_err_vs_fill_height", "max_speed_over_sqrt_gH", "l2_rel_err"]))
    path = write("core", {"machine": machine(), "rows": rows})
    print(f"written: {path}")


if __name__ == "__main__":
    main()
