"""report.html: a run on one page, written into every run folder at the end of the run.

The page is self-contained (its style inline, no script, nothing fetched) and links only files of
the run folder, by relative paths, so the folder can be moved or zipped. It shows the run's status
(with the watchdog's message when it failed), the mix and the numerics, the test's measures and
the EN 206 classes (assigned to the axisymmetric slump only: a plane section's spread, T500 and PL
are not the standard's), the analytic reference and the difference, the plots, the axisymmetric
slump's top and 3D views, key frames (at ``run.frame_times`` and the final state), the GIFs, the
wall time per stage and the files. Every number on it comes from summary.json or config.json: the
element that shows it carries ``data-src="summary:KEY"`` (or ``config:SECTION.KEY``), which
tests/test_report.py checks.
"""
from __future__ import annotations

import html
import math
from pathlib import Path

from . import io

# EN 206 (Table 13-15 of EN 206:2013+A2:2021): slump-flow classes by the spread diameter [mm],
# viscosity classes by T500 [s], passing-ability classes by the L-box PL with 2 or 3 bars
SF_CLASSES = (("SF1", 550, 650), ("SF2", 660, 750), ("SF3", 760, 850))
VS_T500_S = 2.0   # VS1: T500 < 2 s, VS2: T500 >= 2 s
PA_PL_MIN = 0.80  # PA1: PL >= 0.80 with 2 bars, PA2: with 3 bars


def slump_flow_class(diameter_m: float | None) -> str | None:
    """EN 206 slump-flow class of a slump-flow diameter (rounded to 10 mm, as the standard
    reports it); None outside the classes."""
    if diameter_m is None or not math.isfinite(diameter_m):
        return None
    d = 10 * round(diameter_m * 100)  # mm, to 10 mm
    return next((c for c, lo, hi in SF_CLASSES if lo <= d <= hi), None)


def viscosity_class(t500_s: float | None) -> str | None:
    if t500_s is None:
        return None
    return "VS1" if t500_s < VS_T500_S else "VS2"


def passing_class(pl: float | None, bars: int) -> str | None:
    """PA1 (PL >= 0.80 with 2 bars) or PA2 (with 3 bars); None otherwise."""
    if pl is None or pl < PA_PL_MIN or bars not in (2, 3):
        return None
    return "PA1" if bars == 2 else "PA2"


# summary key: (label, unit, scale of the shown number)
MEASURES = {
    "SF_mm": ("slump-flow diameter SF", "mm", 1.0),
    "final_diameter_m": ("diameter at the end", "m", 1.0),
    "final_spread_m": ("spread at the end (plane section)", "m", 1.0),
    "T500_s": ("T500 (the plane spread reaching 500 mm)", "s", 1.0),
    "cone_volume_m3": ("concrete volume (the cone's)", "L", 1e3),
    "max_height_m": ("height of the pile at the end", "m", 1.0),
    "H1_m": ("H1, depth left in the vertical part", "m", 1.0),
    "H2_m": ("H2, depth at the end wall", "m", 1.0),
    "passing_ratio_PL": ("passing ratio PL = H2 / H1", "-", 1.0),
    "T200_s": ("T200, front 200 mm past the gate", "s", 1.0),
    "T400_s": ("T400, front 400 mm past the gate", "s", 1.0),
    "reached_end_s": ("front at the end wall", "s", 1.0),
    "front_final_m": ("front at the end", "m", 1.0),
    "fraction_past_gate": ("fraction of the concrete past the gate", "%", 100.0),
    "apparent_yield_stress_Pa": ("apparent yield stress of the resting layer (its surface, thin-layer)", "Pa", 1.0),
    "floor_stress_Pa": ("floor stress under the resting layer (the yield stress where it stopped by yield)", "Pa", 1.0),
    "bar_clear_gap_m": ("clear gap between bars", "m", 1.0),
    "front_reached_wall_s": ("surge front at the far wall", "s", 1.0),
    "surface_level_m": ("free-surface level", "m", 1.0),
    "pressure_max_relative_error": ("largest pressure error against hydrostatics", "%", 100.0),
    "max_speed_m_s": ("largest speed at the end", "m/s", 1.0),
}
AXISYMMETRIC_LABELS = {"T500_s": "T500 (from the start of the lift to a 500 mm diameter)"}
REFERENCE = {  # the analytic reference and the relative difference, where a scene has one
    "analytic_diameter_m": ("analytic final diameter (Roussel & Coussot 2005)", "m", 1.0),
    "diameter_relative_difference": ("diameter against it", "%", 100.0),
    "analytic_spread_2d_m": ("2D analytic final plane spread (Coussot, Proust & Ancey 1996)", "m", 1.0),
    "spread_relative_difference": ("spread against it", "%", 100.0),
}
MATERIAL = {"density": ("density", "kg/m3"), "plastic_viscosity": ("plastic viscosity mu_p", "Pa s"),
            "yield_stress": ("yield stress tau_y", "Pa")}
NUMERICS = ("dx", "kernel", "viscous", "pressure_gradient", "free_surface_blend", "cfl", "dt_max", "precision",
            "preconditioner")
RUN_FIGURES = {"particles": ("particles", "", 1.0), "steps": ("steps", "", 1.0),
               "time_s": ("simulated time", "s", 1.0), "wall_time_s": ("wall time", "s", 1.0),
               "first_step_s": ("start-up (to the end of the first step)", "s", 1.0),
               "mean_dt_s": ("mean time step", "ms", 1e3),
               "wall_s_per_simulated_s": ("wall seconds per simulated second", "", 1.0),
               "wall_corrections": ("particles put back across a wall", "", 1.0)}
STATUS = {"rest": "at rest", "t_end": "reached run.t_end", "failed": "failed (stopped by the watchdog)",
          "interrupted": "interrupted (a checkpoint is in the folder: --resume goes on)"}
PLOTS = ("spread_vs_time.png", "diameter_vs_time.png", "front_vs_time.png", "profile.png")
VIEWS = {"top_view": "top view, coloured by height", "surface_3d": "3D view of the free surface"}  # axisymmetric
GIF_FIELDS = ("velocity", "pressure", "shear_rate", "viscosity")

CSS = """body{font-family:system-ui,sans-serif;margin:24px auto;max-width:1100px;color:#111;line-height:1.4}
h1{font-size:1.5em;margin-bottom:0}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:6px 0}td,th{border:1px solid #ddd;padding:3px 8px;text-align:left}
td.n{text-align:right;font-variant-numeric:tabular-nums}.status{font-weight:bold;padding:6px 10px;display:inline-block}
.ok{background:#e3f4e3}.bad{background:#fbe3e3}.note{color:#555;font-size:.92em}
img{max-width:100%}figure{display:inline-block;margin:4px;vertical-align:top}figcaption{font-size:.9em;color:#444}
.cols{display:flex;gap:28px;flex-wrap:wrap;align-items:flex-start}
.frames img{width:340px}.gifs img{width:520px}"""


def fmt(v, scale: float = 1.0) -> str:
    """A number as the page shows it: 4 significant digits (integers as they are)."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int) and scale == 1.0:
        return f"{v:,}".replace(",", "\u2009") if abs(v) >= 10000 else str(v)
    x = float(v) * scale
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    return f"{x:.4g}" if 1e-3 <= abs(x) < 1e5 else f"{x:.3e}"


def _num(src: str, v, scale: float = 1.0) -> str:
    if v is None:
        return f'<span data-src="{src}" data-none="1">-</span>'
    return f'<span class="num" data-src="{src}" data-scale="{scale:g}">{fmt(v, scale)}</span>'


def _rows(items) -> str:
    return "\n".join(f"<tr><td>{html.escape(a)}</td><td class=\"n\">{b}</td><td>{html.escape(c)}</td></tr>"
                     for a, b, c in items)


def _table(head, items) -> str:
    h = "".join(f"<th>{html.escape(x)}</th>" for x in head)
    return f"<table><tr>{h}</tr>\n{_rows(items)}\n</table>"


def key_frames(summary: dict, config: dict) -> list[int]:
    """Indices of the frames to show: the first frame drawn at or after each of run.frame_times,
    and the last (the final state); without frame_times, four frames evenly over the run."""
    ts = summary.get("frame_times_s") or []
    if not ts:
        return []
    wanted = sorted(t for t in config.get("run", {}).get("frame_times", []) if t <= ts[-1] + 1e-9)
    if wanted:
        idx = [next(k for k, t in enumerate(ts) if t >= w - 1e-9) for w in wanted]
    else:
        idx = [round(j * (len(ts) - 1) / 3) for j in range(3)]
    return sorted(set(idx + [len(ts) - 1]))


def _classes(summary: dict, config: dict) -> str:
    """The EN 206 classes of the run's measures: the axisymmetric slump's SF and T500; none for a
    plane section (its spread, T500 and PL are not the standard's)."""
    sc = config.get("scene", {})
    plane = summary.get("geometry", "plane") == "plane"
    rows = []  # (what, class, note)
    if sc.get("type") == "slump":
        d, t5 = summary.get("final_diameter_m"), summary.get("T500_s")
        rows.append(("slump flow (SF1 550-650, SF2 660-750, SF3 760-850 mm)", None if plane else slump_flow_class(d),
                     "SF rounded to 10 mm, as EN 12350-8 reports it"))
        rows.append(("viscosity, T500 (VS1 < 2 s, VS2 >= 2 s)", None if plane else viscosity_class(t5),
                     "T500 from the start of the lift" if t5 is not None else "500 mm not reached"))
    elif sc.get("type") == "lbox":
        rows.append(("passing ability, PL >= 0.80 (PA1 with 2 bars, PA2 with 3)",
                     None if plane else passing_class(summary.get("passing_ratio_PL"), int(sc.get("bars", 0))), ""))
    else:
        return '<p class="note">EN 206 classes: none for this scene.</p>'
    why = ("not assigned: a plane section's spread, T500 and PL are not the standard's (README, "
           "\u201cA plane 2D section\u201d)")
    items = [(what, html.escape(c or "none"), why if plane else note) for what, c, note in rows]
    return _table(("EN 206 class", "class", ""), items)


def _figure(rel: str, caption: str) -> str:
    r = html.escape(rel, quote=True)
    return f'<figure><a href="{r}"><img src="{r}" alt="{html.escape(caption)}"></a><figcaption>{caption}</figcaption></figure>'


def page(run_dir: Path, summary: dict, config: dict) -> str:
    """The report page of a run folder (the files it links: those that exist there)."""
    run_dir = Path(run_dir)
    st = summary.get("status", "")
    mat, num, run = config.get("material", {}), config.get("numerics", {}), config.get("run", {})
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>scc-taichi: {html.escape(run_dir.name)}</title><style>{CSS}</style></head><body>",
           f"<h1>scc-taichi: {html.escape(str(summary.get('scene', '')))} run</h1>",
           f'<p class="note">{html.escape(run_dir.name)}</p>']
    cls = "ok" if st in ("rest", "t_end") else "bad"
    out.append(f'<p class="status {cls}" data-status="{html.escape(st)}">{html.escape(STATUS.get(st, st))} '
               f'at t = {_num("summary:time_s", summary.get("time_s"))} s</p>')
    if summary.get("message"):
        out.append(f'<p class="bad" data-message="1">{html.escape(summary["message"])}</p>')

    out.append('<h2>Mix and numerics</h2><div class="cols">')
    items = [(lab, _num(f"config:material.{k}", mat.get(k)), u) for k, (lab, u) in MATERIAL.items() if k in mat]
    if mat.get("yield_stress") and "mu0" in config.get("derived", {}):
        items.append(("Cross mu_0 (method.md eq. (5b))", _num("config:derived.mu0", config["derived"]["mu0"]), "Pa s"))
    out.append(_table(("material", "value", "unit"), items))
    items = []
    for k in NUMERICS:
        if k in num:
            v = num[k]
            items.append((k, _num(f"config:numerics.{k}", v) if isinstance(v, (int, float)) else html.escape(str(v)),
                          "m" if k == "dx" else ("s" if k == "dt_max" else "")))
    items += [(lab, _num(f"summary:{k}", summary.get(k), s), u) for k, (lab, u, s) in RUN_FIGURES.items()
              if k in summary]
    out.append(_table(("numerics and run", "value", "unit"), items))
    out.append("</div>")

    out.append('<h2>Measures and the analytic reference</h2><div class="cols">')
    axi = summary.get("geometry") == "axisymmetric"
    items = [(AXISYMMETRIC_LABELS.get(k, lab) if axi else lab, _num(f"summary:{k}", summary[k], s), u)
             for k, (lab, u, s) in MEASURES.items() if k in summary and not isinstance(summary[k], (list, dict, bool))]
    if "bars" in summary:
        items.append(("bars", _num("summary:bars", summary["bars"]), ""))
    out.append(_table(("measure", "value", "unit"), items) if items else "<p>none</p>")
    ref = [(lab, _num(f"summary:{k}", summary[k], s), u) for k, (lab, u, s) in REFERENCE.items() if k in summary]
    if ref:
        out.append(_table(("analytic reference", "value", "unit"), ref))
    out.append("</div>")
    out.append("<h2>EN 206 classes</h2>")
    out.append(_classes(summary, config))

    plots = [p for p in PLOTS if (run_dir / p).exists()]
    if plots:
        out.append("<h2>Plots</h2>")
        out += [_figure(p, p) for p in plots]
    views = [v for v in VIEWS if (run_dir / f"{v}.png").exists()]
    if views:
        out.append("<h2>The disc at the end</h2>")
        out += [_figure(f"{v}.png", f"{VIEWS[v]} (the profile h(r) revolved)") for v in views]

    ts = summary.get("frame_times_s") or []
    fields = [f for f in run.get("fields", []) if (run_dir / "frames" / f"{f}_0000.png").exists()]
    kf = key_frames(summary, config)
    if fields and kf:
        out.append('<h2>Key frames</h2><div class="frames">')
        for k in kf:
            for f in fields:
                rel = f"frames/{f}_{k:04d}.png"
                if (run_dir / rel).exists():
                    out.append(_figure(rel, f'{f}, t = {_num(f"summary:frame_times_s[{k}]", ts[k])} s'))
            for v in VIEWS:
                rel = f"frames/{v}_{k:04d}.png"
                if (run_dir / rel).exists():
                    out.append(_figure(rel, f'{VIEWS[v]}, t = {_num(f"summary:frame_times_s[{k}]", ts[k])} s'))
        out.append("</div>")
    gifs = [f"{f}.gif" for f in GIF_FIELDS if (run_dir / f"{f}.gif").exists()]
    if gifs:
        out.append('<h2>Animations</h2><div class="gifs">')
        out += [_figure(g, g) for g in gifs]
        out.append("</div>")

    stages = summary.get("stage_seconds") or {}
    if stages:
        out.append("<h2>Wall time per stage</h2>")
        steps = max(1, int(summary.get("steps", 1)))
        items = [(k, _num(f"summary:stage_seconds.{k}", v), "s") for k, v in stages.items()]
        out.append(_table(("stage", "wall", "unit"), items))
        out.append(f'<p class="note">over {_num("summary:steps", steps)} steps; '
                   f'{_num("summary:us_per_particle_step", summary.get("us_per_particle_step"))} us per '
                   "particle-step</p>")

    files = [f for f in ("summary.json", "timeseries.csv", "profile.csv", "config.json", "run.pvd")
             if (run_dir / f).exists()]
    out.append("<h2>Files</h2><ul>")
    out += [f'<li><a href="{f}">{f}</a>' + (" (ParaView: File, Open, run.pvd, Apply)" if f == "run.pvd" else "")
            + "</li>" for f in files]
    out.append("</ul></body></html>")
    return "\n".join(out) + "\n"


def write(run_dir: Path, summary: dict, config: dict) -> Path:
    path = Path(run_dir) / "report.html"
    io.atomic_write_bytes(path, page(run_dir, summary, config).encode())
    return path
