"""Stability maps of the slump: the mixes (mu_p x tau_y) and the time step.

    python -m benchmarks.stability            # both parts
    python -m benchmarks.stability mix        # the mix map: benchmarks/results/stability.{json,csv,png}
    python -m benchmarks.stability dt         # the time-step map: benchmarks/results/stability_dt.{json,csv,png}
    python -m benchmarks.stability states     # the smallest step from many start states: results/stability_states.json

1. The mix map. configs/slump.json (default numerics) over plastic viscosity mu_p x yield stress
   tau_y, each cell one run of the app (its own process, ``MIX_WORKERS`` at a time): at 4 mm the
   whole grid to rest or ``T_END_4MM``; at 2 mm the grid's corners, middle and the paper's text mix
   (4 Pa s, 200 Pa) to ``T_END_2MM`` (the collapse, where runs blow up). A Newtonian cell (tau_y = 0)
   never comes to rest: it runs ``T_NEWTONIAN`` s on a floor of ``FLOOR_NEWTONIAN`` m a side. Each
   cell: rest / t_end / failed (the solver's message), the simulated time, the spread and, with a
   yield stress, its difference from the plane analytic spread (method.md eq. (45)) and, at rest,
   the floor stress its flanks rest on over tau_y (eq. (46b)): ~1 on the yield shape, below 1
   where the collapse carried the pile past it.
2. The time-step map. Each case starts from the same state: the default slump at dx = 6 mm run
   (adaptively) to t = 0.3 s, when the concrete is slumping at ~0.5 m/s under the rising cone. It
   then takes ``STEPS`` steps at the fixed dt = m * dt_CFL, dt_CFL = C h_0 / sqrt(g H) (C = 0.2, H
   the cone height), with mu_0 = r mu_p, explicit and implicit viscous step. A case is stable when
   the solver's watchdog (NaN/Inf, domain exit, CG failure) stays silent and the largest speed
   stays below 2 sqrt(g H); it drifted when the speed passed 2 sqrt(g H) but stayed below
   10 sqrt(g H), and diverged past that or on the watchdog. The explicit step's bound
   dt <= 0.125 rho h_0^2 / mu_0 is drawn on the map.
3. The start states. The time-step map starts from one state; a mode that grows per step may live
   in a particle arrangement that state does not have. The default slump (implicit step) at 6 and
   4 mm is run adaptively through ``STATE_TIMES``; from each of those states it takes
   ``STATE_STEPS`` steps of the smallest dt of the map (4^-7 dt_CFL: the flow barely moves), and
   the growth is the largest speed over them against the state's; the state is put back and the
   run goes on adaptively. A state ``grows`` past a factor ``GROWS``: a mode grows there per step.
"""
import csv
import math
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

from ._common import RESULTS, ROOT, machine, table, write

CONFIG = ROOT / "configs" / "slump.json"
MU_P = [4.0, 10.0, 30.0, 100.0, 150.0]     # Pa s: the range of real SCC mixes
TAU_Y = [0.0, 50.0, 100.0, 200.0, 250.0]   # Pa
CELLS_2MM = [(4.0, 0.0), (4.0, 250.0), (150.0, 0.0), (150.0, 250.0), (30.0, 100.0), (4.0, 200.0)]
T_END_4MM, T_END_2MM = 30.0, 3.0
T_NEWTONIAN, FLOOR_NEWTONIAN = 3.0, 2.0
MIX_WORKERS = 2
DX = 0.006
T_START = 0.3
STEPS = 300
MULTIPLES = [4.0**k for k in range(-7, 2)]   # 6e-5 ... 4 x the CFL step
RATIOS = [1.0, 10.0, 100.0, 1000.0]
STATE_DX = [0.006, 0.004]
STATE_TIMES = [0.2, 0.25, 0.28, 0.3, 0.32, 0.35, 0.4, 0.45, 0.5, 0.6, 0.7, 0.8]
STATE_STEPS = 120
GROWS = 10.0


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


def _reload(sim, snap):
    """The fluid of a snapshot back into the solver, in particle-id order (positions, velocities,
    pressures; the image slots cleared)."""
    order = np.argsort(snap["pid"])
    sim.state.load(snap["x"][order], snap["u"][order], snap["p"][order])


def group(snap, t0, viscous, ratio, dt_cfl, u_ref):
    """Every multiple for one (viscous step, mu_0/mu_p): one solver (its kernels compile once),
    reset to the start state for each time step."""
    from scc_taichi import scenes
    from scc_taichi.solver import ISPH, SolverError

    cfg = _cfg([f"numerics.viscous={viscous}", f"material.mu0_ratio={ratio}", "numerics.dt_min=1e-12"])
    sim = ISPH(cfg, scenes.build(cfg))
    bound = sim.viscous_bound(sim.mu0)
    rows = []
    for multiple in MULTIPLES:
        dt = multiple * dt_cfl
        _reload(sim, snap)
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


def mix_cell(dx: float, mu_p: float, tau_y: float) -> dict:
    """One cell of the mix map: the app's run of configs/slump.json with this mix (in a worker process)."""
    from scc_taichi import app, config, runtime

    runtime.init("cpu", "f32")
    t_end = T_END_4MM if dx > 0.003 else T_END_2MM
    if tau_y == 0:
        t_end = min(T_NEWTONIAN, t_end)
    sets = [f"numerics.dx={dx}", f"material.plastic_viscosity={mu_p}", f"material.yield_stress={tau_y}",
            "run.render=false", "run.progress_interval=0", "run.checkpoint_interval=0", "run.vtk_interval=0",
            f"run.t_end={t_end}"]
    if tau_y == 0:
        sets.append(f"scene.floor_half_length={FLOOR_NEWTONIAN}")
    cfg = config.load(CONFIG, sets)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        res = app.run(cfg, tmp, log=lambda *a: None)
    s = res.summary
    floor = s.get("floor_stress_Pa")  # the flanks' mean, method.md eq. (46b)
    floor = floor / tau_y if floor is not None and tau_y > 0 and s["status"] == "rest" else None
    return {"dx_mm": dx * 1e3, "mu_p": mu_p, "tau_y": tau_y, "status": s["status"], "t_s": s["time_s"],
            "steps": s["steps"], "spread_m": s.get("final_spread_m"), "analytic_m": s.get("analytic_spread_2d_m"),
            "difference": s.get("spread_relative_difference") if tau_y > 0 else None,
            "floor_ratio": floor, "T500_s": s.get("T500_s"), "wall_corrections": s.get("wall_corrections"),
            "wall_s": time.perf_counter() - t0, "message": s.get("message", "")}


def mix_map() -> list[dict]:
    cells = [(0.004, m, t) for m in MU_P for t in TAU_Y] + [(0.002, m, t) for m, t in CELLS_2MM]
    with ProcessPoolExecutor(MIX_WORKERS, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(mix_cell, *c) for c in cells]
        rows = []
        for f in futures:
            rows.append(f.result())
            r = rows[-1]
            print(f"  {r['dx_mm']:g} mm, {r['mu_p']:g} Pa s, {r['tau_y']:g} Pa: {r['status']} at {r['t_s']:.2f} s, "
                  f"spread {r['spread_m']}, difference {r['difference']}, {r['wall_s']:.0f} s wall", flush=True)
    return rows


def plot_mix(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), sharey=True)
    colour = {"rest": "tab:green", "t_end": "tab:blue", "failed": "tab:red"}
    for ax, dx in zip(axes, (4.0, 2.0)):
        for r in rows:
            if r["dx_mm"] != dx:
                continue
            ax.scatter(r["mu_p"], r["tau_y"], s=260, c=colour.get(r["status"], "grey"),
                       marker="x" if r["status"] == "failed" else "o", alpha=0.8)
            label = f"{r['t_s']:.1f} s"
            if r["difference"] is not None and r["status"] != "failed":
                label += f"\n{100 * r['difference']:+.1f} %"
            if r.get("floor_ratio") is not None:
                label += f"\nfloor {r['floor_ratio']:.2f} tau_y"
            ax.annotate(label, (r["mu_p"], r["tau_y"]), textcoords="offset points", xytext=(0, 12), ha="center",
                        fontsize=7)
        ax.set_xscale("log")
        ax.set_xlabel("plastic viscosity mu_p [Pa s]")
        ax.set_title(f"dx = {dx:g} mm ({'to rest or ' + str(T_END_4MM) if dx == 4.0 else 'to ' + str(T_END_2MM)} s)")
        ax.set_ylim(-30, 290)
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("yield stress tau_y [Pa]")
    fig.suptitle("slump (configs/slump.json, default numerics): green at rest, blue ran to t_end, red x blew up; label: "
                 "simulated time, spread against the plane analytic value, at rest the floor stress the flanks rest on",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main_mix():
    t0 = time.perf_counter()
    rows = mix_map()
    cols = ["dx_mm", "mu_p", "tau_y", "status", "t_s", "steps", "spread_m", "analytic_m", "difference", "floor_ratio",
            "T500_s", "wall_corrections", "wall_s", "message"]
    print(table(rows, cols))
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(RESULTS / "stability.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    plot_mix(rows, RESULTS / "stability.png")
    from scc_taichi import runtime

    runtime.init("cpu", "f32")
    print(f"written: {write('stability', {'machine': machine(), 'rows': rows, 'wall_s': time.perf_counter() - t0})}, "
          f"{RESULTS / 'stability.csv'}, {RESULTS / 'stability.png'}")


def main(argv=None):
    argv = list(argv or [])
    parts = argv or ["mix", "dt", "states"]
    if "mix" in parts:
        main_mix()
    if "dt" in parts:
        main_dt()
    if "states" in parts:
        main_states()


def states(dx: float) -> list[dict]:
    """The smallest step of the map from each of STATE_TIMES (part 3 of the module's docstring)."""
    from scc_taichi import config, scenes
    from scc_taichi.solver import ISPH, SolverError

    cfg = config.load(CONFIG, [f"numerics.dx={dx}", "numerics.dt_min=1e-12"])
    sim = ISPH(cfg, scenes.build(cfg))
    dt = MULTIPLES[0] * cfg.numerics.cfl * sim.h0 / math.sqrt(9.81 * cfg.scene.height)
    adaptive = sim.next_dt
    rows = []
    for t_state in STATE_TIMES:
        while sim.t < t_state:
            sim.step()
        snap, t0, n0, dt0, u0 = sim.snapshot(), sim.t, sim.step_count, sim.dt, sim.last.max_speed
        sim.next_dt, sim.dt = (lambda *a: dt), dt
        top, why = 0.0, ""
        try:
            for _ in range(STATE_STEPS):
                top = max(top, sim.step().max_speed)
        except SolverError as e:
            why, top = str(e).split(" at t =")[0], math.inf
        g = top / u0
        rows.append({"dx_mm": dx * 1e3, "t_s": t0, "speed_m_s": u0, "growth": g, "grows": g > GROWS, "failure": why})
        _reload(sim, snap)
        sim.t, sim.step_count, sim.dt, sim.next_dt = t0, n0, dt0, adaptive
    return rows


def main_states():
    from scc_taichi import runtime

    runtime.init("cpu", "f32")
    t0 = time.perf_counter()
    rows = [r for dx in STATE_DX for r in states(dx)]
    print(table(rows, ["dx_mm", "t_s", "speed_m_s", "growth", "grows", "failure"]))
    for dx in STATE_DX:
        g = [r for r in rows if r["dx_mm"] == dx * 1e3]
        print(f"  {dx * 1e3:g} mm: {sum(r['grows'] for r in g)} of {len(g)} states grow past {GROWS:g}x in {STATE_STEPS} "
              f"steps of {MULTIPLES[0]:.3g} dt_CFL")
    print(f"written: {write('stability_states', {'machine': machine(), 'steps': STATE_STEPS, 'dt_over_cfl': MULTIPLES[0], 'grows_past': GROWS, 'rows': rows, 'wall_s': time.perf_counter() - t0})}")


def main_dt():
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
    with open(RESULTS / "stability_dt.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot(rows, dt_cfl, RESULTS / "stability_dt.png")
    print(f"written: {write('stability_dt', {'machine': machine(), 'dx': DX, 'dt_cfl_s': dt_cfl, 'rows': rows})}, "
          f"{RESULTS / 'stability_dt.csv'}, {RESULTS / 'stability_dt.png'}")


if __name__ == "__main__":
    main(sys.argv[1:])
