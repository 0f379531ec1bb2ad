"""L-box: PL, H1, H2, T200, T400, the apparent yield stress (with the floor stress of the resting
layer's budget, method.md eq. (46b)) and the wall corrections for 0, 2 and 3
bars, each run in several rounding-level realisations, and the resting profiles against the static
yield-stress layer.

    python -m benchmarks.lbox [--config lbox_coarse] [--repeats 3] [--workers 2] [--dx 0.004]
    python -m benchmarks.lbox --from outputs/sweeps/lbox_coarse_bars_<stamp> [...]   # tabulate finished sweeps
    python -m benchmarks.lbox --config lbox --repeats 1                  # the 2 mm configs: lbox_lbox.json
    python -m benchmarks.lbox --series                                   # PL and T400 against dx, from those files

The cases are a sweep (scc_taichi.sweep: scene.bars = 0, 2, 3 and ``repeats`` realisations,
run.realisation = 0 .. N-1) on a LocalCluster, each run to rest on its levels (front, H1 and H2:
method.md eq. (47)) or its config's t_end. Writes benchmarks/results/lbox.json (every run and each
case's mean and standard deviation; lbox_<config>[_<dx>mm].json for another config or dx) and lbox.png (PL of every realisation against the bars; the
resting free surfaces against the static layer h^2 = H2^2 + 2 tau_y (x_end - x) / (rho g), the
yield-stress solution through the depth at the end wall) and each case's static prediction
(:func:`static_levels`: H1, H2 and PL of a resting yield-stress layer of the hopper's area), and
prints the table. ``--series`` reads the finished results of each resolution (lbox.json at 4 mm,
lbox_lbox_<dx>mm.json, lbox_lbox.json at 2 mm) and writes lbox_series.json and lbox_series.png: PL
(mean and sd of the realisations) and T400 against dx per bar count, with the static layer's PL."""
import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from ._common import RESULTS, ROOT, machine, table, write

BARS = [0, 2, 3]


def run_sweep(base: str, repeats: int, workers, dx, bars=None, extra=()) -> Path:
    from scc_taichi import sweep

    sets = ["run.vtk_interval=0"] + ([f"numerics.dx={dx}"] if dx else []) + list(extra)
    spec = {"base": str(ROOT / "configs" / f"{base}.json"), "set": sets,
            "axes": [{"key": "scene.bars", "values": bars or BARS}], "repeats": repeats,
            "output_dir": str(ROOT / "outputs" / "sweeps"), "name": f"{base}_bars"}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "lbox_sweep.json"
        path.write_text(json.dumps(spec))
        folder, _, complete = sweep.run(sweep.load(path), workers=workers)
    if not complete:
        sys.exit(130)
    return folder


def runs_of(folder: Path) -> list[dict]:
    """Each point's run: its summary.json's measures and final profile."""
    from scc_taichi import sweep

    out = []
    for row in sweep.read_results(folder / "results.csv"):
        run_dir = Path(row["run_dir"]) if row.get("run_dir") else None
        s = json.loads((run_dir / "summary.json").read_text()) if run_dir and (run_dir / "summary.json").exists() else {}
        cfg = json.loads((run_dir / "config.json").read_text()) if run_dir else {}
        layer = s.get("resting_layer") or {}  # method.md eq. (46b)
        out.append({"bars": int(row["scene.bars"]), "realisation": int(row.get("run.realisation") or 0),
                    "status": row["status"], "t_s": s.get("time_s"), "steps": s.get("steps"),
                    "wall_s": s.get("wall_time_s"), "particles": s.get("particles"),
                    "dx_mm": 1e3 * cfg.get("numerics", {}).get("dx", float("nan")),
                    "H1_mm": 1e3 * s["H1_m"] if "H1_m" in s else None, "H2_mm": 1e3 * s["H2_m"] if "H2_m" in s else None,
                    "PL": s.get("passing_ratio_PL"), "T200_s": s.get("T200_s"), "T400_s": s.get("T400_s"),
                    "apparent_tau_y_Pa": s.get("apparent_yield_stress_Pa"),
                    "floor_tau_Pa": layer.get("floor_Pa"), "floor_row_tau_Pa": layer.get("floor_row_Pa"),
                    "front_mm": 1e3 * s.get("front_final_m", np.nan),
                    "reached_end": s.get("reached_end"),
                    "tau_y_Pa": cfg.get("material", {}).get("yield_stress"),
                    "rho": cfg.get("material", {}).get("density"), "scene": cfg.get("scene"),
                    "wall_corrections": s.get("wall_corrections"), "profile": s.get("final_profile"),
                    "run_dir": str(run_dir) if run_dir else ""})
    return out


def static_levels(scene: dict, tau_y: float, rho: float, g: float = 9.81) -> dict:
    """The L-box at rest as a thin plane yield-stress layer (no inertia): downstream of the bars
    h^2 = H2^2 + 2 tau_y (x_end - x) / (rho g) (a no-slip floor at yield), upstream the same law from
    the level past the bars raised by the bars' step dh = 2 tau_y d / (g_c rho g) (the plastic limit
    of the slots between bars: length d, the bar diameter, clear gap g_c; 0 without bars), and the
    section's area that of the filled hopper. Where even H2 = 0 holds more than that area the front
    stops short of the end wall, at x_f: h^2 = 2 tau_y (x_f - x) / (rho g) (past the bars, if it
    stops past them). H1 is the mean depth over the hopper, H2 the depth at the end wall [m]; PL = H2
    / H1; front_mm the front's distance from the gate at rest (the trough's length when it reaches
    the end wall)."""
    from scipy.optimize import brentq

    lh, x_end = scene["hopper_length"], scene["hopper_length"] + scene["trough_length"]
    x_b = lh + scene["bar_offset"]
    n = scene["bars"]
    gap = (scene["trough_height"] - n * scene["bar_diameter"]) / (n + 1)
    step = 2.0 * tau_y * scene["bar_diameter"] / gap / (rho * g) if n else 0.0
    x = np.linspace(0.0, x_end, 8001)
    k = 2.0 * tau_y / (rho * g)

    def h_of(h2, x_f=x_end):
        h = np.sqrt(np.maximum(h2 * h2 + k * (x_f - x), 0.0))
        up = x < x_b
        hb = np.sqrt(max(h2 * h2 + k * (x_f - x_b), 0.0)) + step
        h[up] = np.sqrt(hb * hb + k * (x_b - x[up]))
        return h

    area = lh * scene["fill_height"]
    if np.trapezoid(h_of(0.0), x) <= area:
        h2, x_f = brentq(lambda v: np.trapezoid(h_of(v), x) - area, 0.0, scene["fill_height"]), x_end
    else:
        h2, x_f = 0.0, brentq(lambda xf: np.trapezoid(h_of(0.0, xf), x) - area, x_b, x_end)
    h1 = float(h_of(h2, x_f)[x <= lh].mean())
    return {"H1_mm": 1e3 * h1, "H2_mm": 1e3 * h2, "PL": h2 / h1, "bar_step_mm": 1e3 * step,
            "front_mm": 1e3 * (x_f - lh)}


def cases(runs: list[dict]) -> list[dict]:
    """Per bar count: the mean and standard deviation (ddof 1) of each measure over its realisations."""
    out = []
    for b in BARS:
        rs = [r for r in runs if r["bars"] == b and r["status"] in ("rest", "t_end")]
        if not rs:
            continue
        c = {"bars": b, "runs": len(rs), "at_rest": sum(r["status"] == "rest" for r in rs),
             "static": static_levels(rs[0]["scene"], rs[0]["tau_y_Pa"], rs[0]["rho"])}
        for k in ("t_s", "H1_mm", "H2_mm", "PL", "T200_s", "T400_s", "front_mm", "apparent_tau_y_Pa", "floor_tau_Pa",
                  "floor_row_tau_Pa", "wall_corrections", "wall_s"):
            v = np.array([r[k] for r in rs if r[k] is not None], float)
            c[k] = float(v.mean()) if len(v) else None
            c[k + "_sd"] = float(v.std(ddof=1)) if len(v) > 1 else None
            c[k + "_range"] = [float(v.min()), float(v.max())] if len(v) else None
        out.append(c)
    return out


def plot(runs: list[dict], path: Path) -> Path:
    from scc_taichi.metrics import figure, save_figure

    fig, a = figure((12, 4.2))
    a.remove()
    a, b = fig.add_subplot(121), fig.add_subplot(122)
    if any(r["reached_end"] for r in runs):
        for r in runs:
            if r["PL"] is not None:
                a.plot(r["bars"] + 0.06 * (r["realisation"] - 1), r["PL"], "o", color=f"C{r['bars']}")
        a.axhline(0.8, color="k", ls="--", lw=1)
        a.annotate("PL = 0.80 (PA1 / PA2)", (0, 0.805), fontsize=8)
        a.set_ylabel("passing ratio PL = H2 / H1")
        a.set_title(f"PL of each realisation, dx = {runs[0]['dx_mm']:g} mm")
    else:  # no front reached the end wall (PL = 0): where each stopped, against the static layer's front
        for r in runs:
            a.plot(r["bars"] + 0.06 * (r["realisation"] - 1), r["front_mm"], "o", color=f"C{r['bars']}")
        for b_ in sorted({r["bars"] for r in runs}):
            r0 = next(r for r in runs if r["bars"] == b_)
            a.plot([b_ - 0.2, b_ + 0.2], [static_levels(r0["scene"], r0["tau_y_Pa"], r0["rho"])["front_mm"]] * 2, "k--",
                   lw=1, label="static layer's front" if b_ == runs[0]["bars"] else None)
        a.set_ylabel("front at rest, from the gate [mm]")
        a.set_title(f"where each realisation's front stopped, dx = {runs[0]['dx_mm']:g} mm")
        a.legend(fontsize=8)
    a.set_xticks(BARS)
    a.set_xlabel("bars")
    a.grid(alpha=0.3)
    for r in runs:
        if not r["profile"]:
            continue
        p = np.array(r["profile"])
        x_end = p[-1, 0]
        ls = "-" if r["realisation"] == 0 else ":"
        b.plot(p[:, 0], 1e3 * p[:, 1], ls, color=f"C{r['bars']}", lw=1,
               label=f"{r['bars']} bars" if r["realisation"] == 0 else None)
        if r["realisation"] == 0 and r["H2_mm"] is not None and r["tau_y_Pa"]:
            # through H2 at the end wall or, where the front stopped short of it, through the surface 50 mm
            # before the front (where the apparent yield stress's fit ends; the nose is a few particles high)
            x_f, h_f = x_end, r["H2_mm"] / 1e3
            if not r["reached_end"]:
                k = int(np.argmin(np.abs(p[:, 0] - (r["scene"]["hopper_length"] + r["front_mm"] / 1e3 - 0.05))))
                x_f, h_f = p[k, 0], p[k, 1]
            xs = np.linspace(0.2, x_f, 50)
            h = np.sqrt(h_f**2 + 2 * r["tau_y_Pa"] * (x_f - xs) / (r["rho"] * 9.81))
            b.plot(xs, 1e3 * h, "--", color=f"C{r['bars']}", lw=1.5,
                   label=(f"static layer through H2 (or 50 mm before the front), tau_y {r['tau_y_Pa']:g} Pa"
                          if r["bars"] == max(q["bars"] for q in runs) else None))
    b.set_xlabel("x from the back wall [m]")
    b.set_ylabel("free surface [mm]")
    b.set_title("resting free surfaces (dotted: other realisations)")
    b.set_ylim(0, max(140.0, 1e3 * max((max(p[1] for p in r["profile"]) for r in runs if r["profile"]), default=0) + 10))
    b.grid(alpha=0.3)
    b.legend(fontsize=8)
    return save_figure(fig, path)


def result_name(config: str, dx=None, tag: str = "") -> str:
    """lbox for the default (lbox_coarse at its dx); lbox_<config>[_<dx>mm][_<tag>] otherwise."""
    return ("lbox" + ("" if config == "lbox_coarse" else f"_{config}") + (f"_{1e3 * dx:g}mm" if dx else "")
            + (f"_{tag}" if tag else ""))


# the resolutions of the series: (result file, dx in mm)
SERIES = [(result_name("lbox_coarse"), 4.0), (result_name("lbox", 0.0028), 2.8), (result_name("lbox"), 2.0),
          (result_name("lbox", 0.0015), 1.5)]


def series() -> dict:
    """Each bar count's PL, T400, apparent tau_y and put-back count at every resolution on file,
    and the change from the next coarser one."""
    rows = []
    for name, dx in SERIES:
        path = RESULTS / f"{name}.json"
        if not path.exists():
            continue
        for c in json.loads(path.read_text())["cases"]:
            rows.append({"bars": c["bars"], "dx_mm": dx, "runs": c["runs"], "at_rest": c["at_rest"],
                         "PL": c["PL"], "PL_sd": c["PL_sd"], "PL_static": c["static"]["PL"],
                         "T200_s": c["T200_s"], "T400_s": c["T400_s"], "T400_s_sd": c["T400_s_sd"],
                         "apparent_tau_y_Pa": c["apparent_tau_y_Pa"], "floor_tau_Pa": c.get("floor_tau_Pa"),
                         "wall_corrections_max": c["wall_corrections_range"][1], "wall_s": c["wall_s"]})
    for b in BARS:
        prev = None
        for r in (r for r in rows if r["bars"] == b):
            r["dPL"] = r["PL"] - prev["PL"] if prev else None
            r["dT400_s"] = r["T400_s"] - prev["T400_s"] if prev and r["T400_s"] and prev["T400_s"] else None
            prev = r
    return {"machine": machine(), "rows": rows}


def plot_series(rows: list[dict], path: Path) -> Path:
    from scc_taichi.metrics import figure, save_figure

    fig, a = figure((12, 4.2))
    a.remove()
    a, b = fig.add_subplot(121), fig.add_subplot(122)
    for bars in BARS:
        rs = [r for r in rows if r["bars"] == bars]
        if not rs:
            continue
        dx = [r["dx_mm"] for r in rs]
        a.errorbar(dx, [r["PL"] for r in rs], yerr=[r["PL_sd"] or 0 for r in rs], fmt="o-", color=f"C{bars}",
                   capsize=3, label=f"{bars} bars")
        a.axhline(rs[0]["PL_static"], color=f"C{bars}", ls="--", lw=1)
        b.errorbar(dx, [r["T400_s"] for r in rs], yerr=[r["T400_s_sd"] or 0 for r in rs], fmt="o-",
                   color=f"C{bars}", capsize=3, label=f"{bars} bars")
    a.set_xlabel("dx [mm]")
    a.set_ylabel("PL = H2 / H1 (mean +- sd of the realisations)")
    a.set_title("PL against resolution (dashed: the static layer)")
    b.set_xlabel("dx [mm]")
    b.set_ylabel("T400 [s]")
    b.set_title("T400 against resolution")
    for ax in (a, b):
        ax.invert_xaxis()
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="lbox_coarse")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--dx", type=float, default=None)
    ap.add_argument("--bars", type=int, nargs="+", choices=BARS, default=None, help="only these bar counts")
    ap.add_argument("--set", dest="sets", action="append", default=[],
                    help="a further config override for every run (a study: numerics.dt_max=0.002); needs --tag")
    ap.add_argument("--tag", default="", help="suffix of the result files of a study run with --set")
    ap.add_argument("--from", dest="folders", nargs="+", default=None,
                    help="finished sweep folders to tabulate together (e.g. more realisations of the same cases)")
    ap.add_argument("--series", action="store_true",
                    help="tabulate and plot the finished resolutions on file (lbox_series.json / .png)")
    args = ap.parse_args(argv)
    if args.sets and not args.tag:
        ap.error("--set needs --tag (the study's result files must not replace the benchmark's)")
    if args.series:
        out = series()
        print(table(out["rows"], ["bars", "dx_mm", "runs", "at_rest", "PL", "PL_sd", "dPL", "PL_static", "T200_s",
                                  "T400_s", "dT400_s", "apparent_tau_y_Pa", "floor_tau_Pa", "wall_corrections_max", "wall_s"]))
        png = plot_series(out["rows"], RESULTS / "lbox_series.png")
        print(f"written: {write('lbox_series', out)}, {png}")
        return
    folders = [Path(f) for f in args.folders] if args.folders else [run_sweep(args.config, args.repeats, args.workers,
                                                                               args.dx, args.bars, args.sets)]
    runs = sorted((r for f in folders for r in runs_of(f)), key=lambda r: (BARS.index(r["bars"]), r["realisation"]))
    per_case = cases(runs)
    cols = ["bars", "realisation", "status", "t_s", "steps", "wall_s", "H1_mm", "H2_mm", "PL", "T200_s", "T400_s",
            "front_mm", "apparent_tau_y_Pa", "floor_tau_Pa", "floor_row_tau_Pa", "wall_corrections"]
    print(table(runs, cols))
    for c in per_case:
        fl = c["floor_tau_Pa_range"]  # None from the summaries of builds without the stress budget
        print(f"{c['bars']} bars ({c['runs']} runs, {c['at_rest']} at rest): PL {c['PL']:.3f} +- {c['PL_sd'] or 0:.3f} "
              f"({c['PL_range'][0]:.3f}-{c['PL_range'][1]:.3f}), apparent tau_y {c['apparent_tau_y_Pa_range'][0]:.1f}-"
              f"{c['apparent_tau_y_Pa_range'][1]:.1f} Pa"
              + (f" (the floor's {fl[0]:.1f}-{fl[1]:.1f} Pa)" if fl else "") +
              f", corrections {c['wall_corrections_range'][0]:.0f}-"
              f"{c['wall_corrections_range'][1]:.0f}, at rest at {c['t_s_range'][0]:.1f}-{c['t_s_range'][1]:.1f} s; "
              f"static layer: H1 {c['static']['H1_mm']:.1f} mm, H2 {c['static']['H2_mm']:.1f} mm, PL {c['static']['PL']:.3f} "
              f"(bar step {c['static']['bar_step_mm']:.2f} mm), front {c['front_mm']:.0f} mm (static {c['static']['front_mm']:.0f} mm)")
    name = result_name(args.config, args.dx, args.tag)
    png = plot(runs, RESULTS / f"{name}.png")
    print(f"written: {write(name, {'machine': machine(), 'sweeps': [str(f) for f in folders], 'cases': per_case, 'runs': runs})}, {png}")


if __name__ == "__main__":
    main(sys.argv[1:])
