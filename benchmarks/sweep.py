"""The sweep's speed-up and its SF against Roussel & Coussot along tau_y.

    python -m benchmarks.sweep

The same 8-point sweep (the axisymmetric slump flow at 6 mm to rest, tau_y 30-100 Pa, mu_p 48.4
Pa s) in one call: serially (a LocalCluster of 1 worker: one point at a time, each with all the
cores as Taichi threads), serially with one Taichi thread a point, and twice on a LocalCluster of 2
workers (two points at a time, one Taichi thread each), interleaved (serial, 2 workers, serial with
one thread, 2 workers) so that the other jobs of a shared machine weigh on both alike. Writes benchmarks/results/sweep.json (both wall times, the speed-up, each point's SF
and the analytic diameter D = 2 R, R = (225 rho g V^2 / (128 pi^2 tau_y))^(1/5): method.md eq.
(56)) and sweep_sf_vs_rc.png, and prints the figures."""
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from benchmarks._common import RESULTS, machine, write

from scc_taichi import sweep

TAU_Y = [30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0]  # Pa
SWEEP = {"base": str(Path(__file__).resolve().parents[1] / "configs" / "slump_flow.json"),
         "set": ["numerics.dx=0.006", "run.t_end=15.0"],
         "axes": [{"key": "material.yield_stress", "values": TAU_Y}], "name": "bench_sweep"}


def timed(sw, out, workers, threads=None):
    t0 = time.perf_counter()
    folder, rows, complete = sweep.run(sw, out, workers=workers, progress_interval=0, threads=threads)
    assert complete
    return time.perf_counter() - t0, folder, rows


def plot(rows, path):
    from scc_taichi.metrics import figure, save_figure

    fig, ax = figure((7, 4.5))
    ax.plot(TAU_Y, [r["SF_mm"] for r in rows], "o-", label="scc-taichi, axisymmetric, 6 mm (SF at rest, or at t_end = 15 s)")
    ax.plot(TAU_Y, [1e3 * r["analytic_diameter_m"] for r in rows], "k--",
            label="Roussel & Coussot (2005): 2 (225 rho g V^2 / (128 pi^2 tau_y))^(1/5)")
    for b, name in sweep.SF_BOUNDS:
        ax.axhline(b, color="0.6", ls=":", lw=1)
        ax.annotate(name, (TAU_Y[-1], b), fontsize=8, ha="right", va="bottom")
    ax.set_xlabel("yield stress tau_y [Pa]")
    ax.set_ylabel("slump-flow diameter SF [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def main():
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench_sweep.json"
        path.write_text(json.dumps(SWEEP))
        sw = sweep.load(path)
        out = str(RESULTS.parent.parent / "outputs" / "sweeps")
        # interleaved, so that the other jobs of a shared machine weigh on both alike
        load0 = os.getloadavg()
        t_serial, f1, rows1 = timed(sw, out, 1)
        t_par_a, f2, rows2 = timed(sw, out, 2)
        t_serial1, f0, rows0 = timed(sw, out, 1, threads=1)
        t_par_b, f3, _ = timed(sw, out, 2)
        load1 = os.getloadavg()
        t_par = 0.5 * (t_par_a + t_par_b)
    pts = [{"tau_y_Pa": r["material.yield_stress"], "status": r["status"], "SF_mm": r["SF_mm"],
            "SF_serial_mm": s["SF_mm"], "T500_s": r["T500_s"], "analytic_mm": 1e3 * r["analytic_diameter_m"],
            "relative_difference": r["diameter_relative_difference"], "steps": r["steps"],
            "point_wall_serial_s": s["point_wall_s"], "point_wall_serial_1_thread_s": s1["point_wall_s"],
            "point_wall_2_workers_s": r["point_wall_s"]}
           for r, s, s1 in zip(rows2, rows1, rows0)]
    res = {"machine": machine(), "load_average_before_after": [load0, load1], "points": len(pts),
           "serial_wall_s": t_serial, "serial_1_thread_wall_s": t_serial1, "two_workers_wall_s": t_par,
           "two_workers_wall_each_s": [t_par_a, t_par_b],
           "speed_up": t_serial / t_par, "speed_up_against_1_thread": t_serial1 / t_par,
           "same_SF_serial_and_parallel": all(p["SF_mm"] == p["SF_serial_mm"] for p in pts),
           "sweep_folders": [str(f1), str(f2), str(f0), str(f3)], "per_point": pts,
           "note": "serial: a LocalCluster of 1 worker, each point with all cores as Taichi threads; serial 1 thread: "
                   "the same with one Taichi thread a point; 2 workers: one Taichi thread per point, the mean of two "
                   "runs; the order serial, 2 workers, serial 1 thread, 2 workers"}
    write("sweep", res)
    plot(rows2, RESULTS / "sweep_sf_vs_rc.png")
    print(f"8 points: serial {t_serial:.1f} s (1 point at a time, {sweep.machine_cores()} Taichi threads), "
          f"2 workers {t_par:.1f} s ({t_par_a:.1f}, {t_par_b:.1f}): speed-up {t_serial / t_par:.2f}x; against serial with 1 thread a point "
          f"({t_serial1:.1f} s): {t_serial1 / t_par:.2f}x; load average {load0[0]:.1f} -> {load1[0]:.1f}")
    for p in pts:
        print(f"  tau_y {p['tau_y_Pa']:5.1f} Pa: SF {p['SF_mm']:.0f} mm, R&C {p['analytic_mm']:.0f} mm "
              f"({100 * p['relative_difference']:+.1f} %), T500 {p['T500_s']}, {p['status']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
