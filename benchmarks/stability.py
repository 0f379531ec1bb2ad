"""Stability map: fixed time step (a multiple of the CFL step) against mu_0/mu_p, explicit and
implicit viscous step, on the slump in full flow.

    python -m benchmarks.stability        # writes benchmarks/results/stability.{json,csv,png}

Each case starts from the same state: the default slump at dx = 6 mm run (adaptively, implicit)
to t = 0.3 s, when the concrete is slumping at ~0.5 m/s under the rising cone. It then takes
``STEPS`` steps at the fixed dt = m * dt_CFL, dt_CFL = C h_0 / sqrt(g H) (C = 0.2, H the cone
height: the CFL step at the free-fall speed of the fill), with mu_0 = r mu_p. A case is stable
when the solver's watchdog (NaN/Inf, domain exit, CG failure) stays silent and the largest speed
stays below 2 sqrt(g H); it drifted when the speed passed 2 sqrt(g H) but stayed below 10 sqrt(g H),
and diverged past that or on the watchdog. (Drift is what very small steps do here: a free-surface
particle (p = 0 row) gains ~0.02 m/s per step whatever dt, from the approximate projection that
each step repeats; at dt = 5e-8 s that is 4e5 m/s^2.) The explicit step's bound dt <= 0.125 rho h_0^2 / mu_0 is drawn on the
map.
"""
import csv
import math
import sys

import numpy as np

from ._common import RESULTS, ROOT, machine, table, write

CONFIG = ROOT / "configs" / "slump.json"
DX = 0.006
T_START = 0.3
STEPS = 300
MULTIPLES = [4.0**k for k in range(-7, 2)]   # 6e-5 ... 4 x the CFL step
RATIOS = [1.0, 10.0, 100.0, 1000.0]


def _cfg(extra=()):
    from scc_taichi import config

    return config.load(CONFIG, [f"numerics.dx={DX}", *extra])


def start_state():
    from scc_taichi import scenes
    from scc_taichi.solver import ISPH

    cfg = _cfg()
    sim = ISPH(cfg, scenes.build(cfg))
    while sim.t < T_START:
        sim.step()
    return sim.snapshot(), sim.t


def group(snap, t0, viscous, ratio, dt_cfl, u_ref):
    """Every multiple for one (viscous step, mu_0/mu_p): one solver (its kernels compile once),
    reset to the start state for each time step."""
    from scc_taichi import scenes
    from scc_taichi.solver import ISPH, SolverError

    cfg = _cfg([f"numerics.viscous={viscous}", f"material.mu0_ratio={ratio}", "numerics.dt_min=1e-12"])
    sim = ISPH(cfg, scenes.build(cfg))
    order = np.argsort(snap["pid"])
    bound = sim.viscous_bound(sim.mu0)
    rows = []
    for multiple in MULTIPLES:
        dt = multiple * dt_cfl
        sim.state.load(snap["x"][order], snap["u"][order], snap["p"][order])
        sim.t, sim.step_count, sim.dt, sim.wall_corrections = t0, 0, dt, 0
        sim.next_dt = lambda *a, dt=dt: dt  # the fixed step of numerics.dt_fixed, without a new solver
        why, max_u, outcome = "", 0.0, "stable"
        try:
            for _ in range(STEPS):
                info = sim.step()
                max_u = max(max_u, info.max_speed)
                if not math.isfinite(info.max_speed) or info.max_speed > 10.0 * u_ref:
                    why, outcome = f"max speed {info.max_speed:.3g} m/s", "diverged"
                    break
        except SolverError as e:
            why, outcome = str(e).split(" at t =")[0], "diverged"
        if outcome == "stable" and max_u > 2.0 * u_ref:
            outcome, why = "drift", f"max speed {max_u:.3g} m/s after {STEPS} steps"
        rows.append({"viscous": viscous, "mu0_ratio": ratio, "dt_over_cfl": multiple, "dt_s": dt,
                     "explicit_bound_over_cfl": bound / dt_cfl, "outcome": outcome, "stable": outcome == "stable",
                     "steps": sim.step_count, "max_speed": max_u, "failure": why})
    return rows


def plot(rows, dt_cfl, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for ax, v in zip(axes, ("explicit", "implicit")):
        for r in rows:
            if r["viscous"] != v:
                continue
            m, c = {"stable": ("o", "tab:green"), "drift": ("s", "tab:orange"), "diverged": ("x", "tab:red")}[r["outcome"]]
            ax.scatter(r["dt_over_cfl"], r["mu0_ratio"], marker=m, s=60, c=c)
        ratios = np.array(RATIOS)
        b = [r["explicit_bound_over_cfl"] for r in rows if r["viscous"] == "explicit"]
        rs = [r["mu0_ratio"] for r in rows if r["viscous"] == "explicit"]
        pairs = sorted(set(zip(rs, b)))
        ax.plot([p[1] for p in pairs], [p[0] for p in pairs], "k--", lw=1, label="explicit bound 0.125 rho h^2/mu_0")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("dt / dt_CFL")
        ax.set_title(f"{v} viscous step")
        ax.set_ylim(ratios.min() / 2, ratios.max() * 2)
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="lower left", fontsize=8)
    axes[0].set_ylabel("mu_0 / mu_p")
    fig.suptitle(f"slump, dx = {DX * 1e3:g} mm, {STEPS} steps from t = {T_START} s (o stable; square: drift past 2 sqrt(gH); x diverged: watchdog or past 10 sqrt(gH)); "
                 f"dt_CFL = {dt_cfl * 1e3:.3f} ms", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    from scc_taichi import runtime

    runtime.init("cpu", "f32")
    cfg = _cfg()
    h0 = cfg.numerics.h0_over_dx * DX
    u_ref = math.sqrt(9.81 * cfg.scene.height)
    dt_cfl = cfg.numerics.cfl * h0 / u_ref
    snap, t0 = start_state()
    rows = [row for v in ("explicit", "implicit") for r in RATIOS for row in group(snap, t0, v, r, dt_cfl, u_ref)]
    print(table(rows, ["viscous", "mu0_ratio", "dt_over_cfl", "dt_s", "explicit_bound_over_cfl", "outcome", "max_speed",
                       "failure"]))
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(RESULTS / "stability.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot(rows, dt_cfl, RESULTS / "stability.png")
    print(f"written: {write('stability', {'machine': machine(), 'dx': DX, 'dt_cfl_s': dt_cfl, 'rows': rows})}, "
          f"{RESULTS / 'stability.csv'}, {RESULTS / 'stability.png'}")


if __name__ == "__main__":
    main(sys.argv[1:])
