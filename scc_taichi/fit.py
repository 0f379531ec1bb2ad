"""The mix from measured values: tau_y and mu_p fitted to a slump flow (and L-box) measured on site,
over a sweep's results (docs/sweeps.md).

A measured file::

    {"sweep": "sweep_slump.json",
     "measured": {"SF_mm": {"value": 680, "sigma": 15}, "T500_s": {"value": 3.2, "sigma": 0.3}},
     "lbox": "lbox_coarse.json"}

``sweep``: a sweep file (run first, on the cluster of --scheduler / --workers) or an existing
results.csv, or a list of them (an L-box sweep beside the slump one gives PL, T200, T400 over the
same parameters). ``measured``: results.csv columns with their value and standard uncertainty
sigma. Optional: ``parameters`` (default tau_y and mu_p), ``config`` (the config the fitted mix is
written into; default the first sweep's base), ``lbox`` (an L-box config run for the fitted mix:
the predicted PL, T200, T400).

Each measure is a smoothing thin-plate spline (scipy.interpolate.RBFInterpolator) over the
parameters in coordinates scaled to [0, 1] (logarithmic for a parameter whose values are all
positive), from the points that finished (status rest or t_end); its smoothing is the one that
predicts each mix best from the others (leave-one-out), and that rms residual s_k is the mixes'
scatter about the trend (the runs of one mix, a sweep's repeats, enter as their mean; at 6 mm the
slump flow's SF scatters by some 40 mm from mix to mix: docs/sweeps.md). The misfit chi2(theta) = sum_k (f_k(theta) - m_k)^2 / (sigma_k^2 + s_k^2) is
minimised (L-BFGS-B, from the best node of a dense grid) inside the box the sweep spans; the
confidence region is chi2 - chi2_min <= the chi-square quantile of 2 degrees of freedom at 68.3 %
(2.30).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import config, io, report, sweep
from .config import ConfigError

FILE_KEYS = ("sweep", "measured", "parameters", "config", "lbox")
PARAMETERS = ("material.yield_stress", "material.plastic_viscosity")
LEVEL = 0.683  # the confidence region's probability
GRID = 121  # nodes per parameter of the dense misfit grid
SHORT = {"material.yield_stress": ("tau_y", "Pa"), "material.plastic_viscosity": ("mu_p", "Pa s")}


@dataclass
class Measured:
    """A measured file, checked: the values (key: (value, sigma)), the sweeps, the parameters, the
    config the fitted mix goes into and the L-box config to run for it (or None)."""
    values: dict
    sweeps: list
    parameters: tuple = PARAMETERS
    config: Path | None = None
    lbox: Path | None = None


def _short(key: str) -> str:
    return SHORT.get(key, (key, ""))[0]


def _unit(key: str) -> str:
    return SHORT.get(key, ("", ""))[1]


def load(path: str | Path) -> Measured:
    """Read and check a measured file; paths in it are relative to it."""
    path = Path(path)
    raw = config.read_object(path, "--fit", FILE_KEYS, "fit")
    rel = lambda p: p if Path(p).is_absolute() else path.parent / p  # noqa: E731
    src = raw.get("sweep")
    src = [src] if isinstance(src, str) else src
    if not isinstance(src, list) or not src or not all(isinstance(s, str) for s in src):
        raise ConfigError("fit.sweep: missing; allowed: a sweep file or a results.csv, or a list of them")
    meas = raw.get("measured")
    if not isinstance(meas, dict) or not meas:
        raise ConfigError("fit.measured: missing; allowed: {\"SF_mm\": {\"value\": 680, \"sigma\": 15}, ...}")
    values = {}
    for k, v in meas.items():
        ok = isinstance(v, dict) and set(v) == {"value", "sigma"} and all(
            isinstance(v[q], (int, float)) and not isinstance(v[q], bool) and math.isfinite(v[q]) for q in v)
        if not ok or v["sigma"] <= 0:
            raise ConfigError(f"fit.measured.{k}: allowed: {{\"value\": number, \"sigma\": number > 0}}")
        values[k] = (float(v["value"]), float(v["sigma"]))
    params = tuple(raw.get("parameters", PARAMETERS))
    if len(params) != 2 or not all(isinstance(p, str) for p in params):
        raise ConfigError("fit.parameters: allowed: two config keys, e.g. [\"material.yield_stress\", "
                          "\"material.plastic_viscosity\"]")
    for key in ("config", "lbox"):
        if key in raw and not isinstance(raw[key], str):
            raise ConfigError(f"fit.{key}: allowed: the path of a config")
    return Measured(values, [rel(s) for s in src], params, rel(raw["config"]) if "config" in raw else None,
                    rel(raw["lbox"]) if "lbox" in raw else None)


SMOOTHING = (0.0, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 100.0)  # candidates of RBFInterpolator's smoothing


def smoothed(u: np.ndarray, y: np.ndarray):
    """The thin-plate spline through (u, y) with the smoothing of SMOOTHING that predicts each point
    best from the others (leave-one-out), and that rms leave-one-out residual: the scatter of the
    runs about the smooth trend (0 smoothing interpolates; the largest tends to a plane)."""
    from scipy.interpolate import RBFInterpolator

    best = None
    for s in SMOOTHING:
        res = []
        try:
            for i in range(len(y)):
                keep = np.arange(len(y)) != i
                res.append(RBFInterpolator(u[keep], y[keep], kernel="thin_plate_spline", smoothing=s)(u[i:i + 1])[0]
                           - y[i])
        except np.linalg.LinAlgError:  # a leave-one-out subset on a line: no spline through it
            continue
        rms = float(np.sqrt(np.mean(np.square(res))))
        if best is None or rms < best[1] * (1 - 1e-6):
            best = (s, rms)
    if best is None:
        raise ConfigError("--fit: the sweep's points leave no smooth fit of a measure (too few, or on a line)")
    return RBFInterpolator(u, y, kernel="thin_plate_spline", smoothing=best[0]), best[1]


class Surrogate:
    """Each measure over the two parameters (the module docstring): ``f(key, theta)`` with theta of
    shape (n, 2) in the parameters' units; ``scatter[key]``: the rms scatter of the mixes' values
    about it; the runs of one mix (a sweep's repeats, run.realisation) enter as their mean, and
    ``repeat_sd[key]`` is one run's standard deviation about that mean (None without repeats)."""

    def __init__(self, rows: list[dict], params: tuple, keys):
        self.params = params
        for p in params:
            if not any(p in r for r in rows):
                raise ConfigError(f"--fit: the sweep's results have no column {p}; sweep it (fit.parameters)")
        ok = [r for r in rows if r.get("status") in sweep.FINISHED
              and all(isinstance(r.get(p), float | int) for p in params)]
        if not ok:
            raise ConfigError("--fit: the sweep has no finished point")
        # any other swept config key (section.key columns) must hold one value: the fit would average over it
        for c in sorted({c for r in ok for c in r if c.count(".") == 1 and c not in (*params, sweep.REPEAT_KEY)}):
            vals = {json.dumps(r.get(c)) for r in ok}
            if len(vals) > 1:
                raise ConfigError(f"--fit: the sweep also varies {c} ({', '.join(sorted(vals))}); fit over a sweep of "
                                  f"{params[0]} and {params[1]} (and repeats) alone")
        theta = np.array([[r[p] for p in params] for r in ok], float)
        self.log = [bool(np.all(theta[:, j] > 0)) for j in range(2)]
        self.span = theta.min(axis=0), theta.max(axis=0)  # the models' [0, 1] coordinates
        if np.any(self.span[1] <= self.span[0]):
            raise ConfigError(f"--fit: the sweep must vary both {params[0]} and {params[1]}")
        self.nodes, self.data, self.models, self.scatter, self.repeat_sd = {}, {}, {}, {}, {}
        for k in keys:
            groups: dict[tuple, list] = {}  # the runs of one mix (a sweep's repeats) -> their mean
            for t, r in zip(theta, ok):
                if isinstance(r.get(k), float | int):
                    groups.setdefault(tuple(t), []).append(float(r[k]))
            if len(groups) < 4:
                raise ConfigError(f"--fit: the sweep gives {k} at {len(groups)} points; it needs 4 or more")
            nodes = np.array(list(groups), float)
            if np.linalg.matrix_rank(nodes - nodes.mean(axis=0)) < 2:
                raise ConfigError(f"--fit: the sweep gives {k} only along a line of ({_short(params[0])}, "
                                  f"{_short(params[1])}); it must vary both where {k} is given")
            self.nodes[k] = nodes
            self.data[k] = np.array([np.mean(v) for v in groups.values()])
            # the pooled standard deviation of one run about its mix's mean (None without repeats)
            dof = sum(len(v) - 1 for v in groups.values())
            self.repeat_sd[k] = (math.sqrt(sum(np.sum((np.array(v) - np.mean(v)) ** 2) for v in groups.values()) / dof)
                                 if dof else None)
            self.models[k], self.scatter[k] = smoothed(self.scale(self.nodes[k], *self.span), self.data[k])
        # the fit's box: where every measure has points around it (the intersection of their spans)
        self.lo = np.max([t.min(axis=0) for t in self.nodes.values()], axis=0)
        self.hi = np.min([t.max(axis=0) for t in self.nodes.values()], axis=0)
        if np.any(self.hi <= self.lo):
            raise ConfigError(f"--fit: the measures {', '.join(keys)} are given over ranges of the parameters that do "
                              "not overlap; sweep them over the same mixes")

    def scale(self, theta, lo, hi):
        """Parameters -> [0, 1] coordinates of the box [lo, hi] (log where all values are positive)."""
        theta = np.atleast_2d(np.asarray(theta, float))
        f = [np.log if lg else np.asarray for lg in self.log]
        return np.stack([(f[j](theta[:, j]) - f[j](lo[j])) / (f[j](hi[j]) - f[j](lo[j])) for j in range(2)], axis=1)

    def unscale(self, u):
        """[0, 1] coordinates of the fit's box -> parameters."""
        u = np.atleast_2d(np.asarray(u, float))
        out = []
        for j in range(2):
            a, b = (np.log(self.lo[j]), np.log(self.hi[j])) if self.log[j] else (self.lo[j], self.hi[j])
            x = a + u[:, j] * (b - a)
            out.append(np.exp(x) if self.log[j] else x)
        return np.stack(out, axis=1)

    def __call__(self, key, theta):
        """Measure ``key`` at parameters theta (n, 2)."""
        return self.models[key](self.scale(theta, *self.span))


@dataclass
class Fit:
    """A fit's result: the best parameters, chi2 there, the predicted measures, the 68.3 % interval of
    each parameter (the region's extent), the dense grid's chi2 and the warnings."""
    best: np.ndarray
    chi2_min: float
    predicted: dict
    intervals: list
    theta_grid: np.ndarray  # (GRID, GRID, 2)
    chi2_grid: np.ndarray   # (GRID, GRID)
    bound: float
    surrogate: Surrogate
    sigma: dict  # key: the misfit's sigma, hypot(the measurement's, the runs' scatter)
    warnings: list = field(default_factory=list)


def check_inside(surr: Surrogate, measured: Measured):
    """Refuse (ConfigError, one line) a measurement that lies outside what the sweep gives by more
    than its sigma: the fit would extrapolate."""
    for k, (v, s) in measured.values.items():
        y = surr.data[k]
        if v < y.min() - s or v > y.max() + s:
            span = ", ".join(f"{_short(p)} {lo:g}-{hi:g}" for p, lo, hi in zip(surr.params, surr.lo, surr.hi))
            raise ConfigError(f"--fit: {k} = {v:g} +- {s:g} lies outside the sweep ({k} {y.min():.4g} to "
                              f"{y.max():.4g} over {span}); widen the sweep")


def fit(rows: list[dict], measured: Measured) -> Fit:
    """Minimise the weighted misfit over the sweep's box (the module docstring)."""
    from scipy.optimize import minimize
    from scipy.stats import chi2

    for k in measured.values:
        if not any(isinstance(r.get(k), float | int) for r in rows):
            raise ConfigError(f"fit.measured.{k}: the sweep's results have no {k}")
    surr = Surrogate(rows, measured.parameters, list(measured.values))
    check_inside(surr, measured)

    sigma = {k: math.hypot(s, surr.scatter[k]) for k, (_, s) in measured.values.items()}

    def misfit_u(u):
        th = surr.unscale(u)
        return sum(((surr(k, th) - v) / sigma[k]) ** 2 for k, (v, _) in measured.values.items())

    g = np.linspace(0.0, 1.0, GRID)
    U = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    c = misfit_u(U)
    u0 = U[int(np.argmin(c))]
    res = minimize(lambda u: float(misfit_u(u[None])[0]), u0, method="L-BFGS-B", bounds=[(0, 1), (0, 1)])
    u_best = res.x if res.fun <= c.min() else u0
    best = surr.unscale(u_best)[0]
    chi2_min = float(misfit_u(u_best[None])[0])
    bound = float(chi2.ppf(LEVEL, df=2))
    theta = surr.unscale(U)
    inside = c - chi2_min <= bound
    # the region's extent on the dense grid, and the best mix (a region narrower than a grid cell holds no node)
    intervals = [(float(min(best[j], theta[inside, j].min(initial=np.inf))),
                  float(max(best[j], theta[inside, j].max(initial=-np.inf)))) for j in range(2)]
    predicted = {k: float(surr(k, best[None])[0]) for k in measured.values}
    result = Fit(best, chi2_min, predicted, intervals, theta.reshape(GRID, GRID, 2), c.reshape(GRID, GRID), bound,
                 surr, sigma)
    result.warnings = _warnings(surr, measured, result, u_best, U, inside)
    return result


def _warnings(surr, measured, res, u_best, U, inside) -> list[str]:
    """The fit's caveats: a measure the sweep hardly changes, a parameter the region does not pin
    down, a best mix on the sweep's edge."""
    out = []
    theta = surr.unscale(U)
    for k in measured.values:
        f, s = surr(k, theta), res.sigma[k]
        if f.max() - f.min() < 2 * s:
            out.append(f"{k} changes by {f.max() - f.min():.3g} over the sweep, less than 2 sigma ({2 * s:.3g}, "
                       f"the runs' scatter {surr.scatter[k]:.3g} included): it hardly constrains the fit")
    for j, p in enumerate(surr.params):
        uj = U[inside, j]
        if uj.size and uj.max() - uj.min() >= 0.5:
            lo, hi = res.intervals[j]
            out.append(f"{_short(p)} is not identifiable from these measures: its {LEVEL:.1%} region spans "
                       f"{lo:.3g}-{hi:.3g} {_unit(p)}, {100 * (uj.max() - uj.min()):.0f} % of the sweep")
        if min(u_best[j], 1 - u_best[j]) < 1e-3:
            out.append(f"the best {_short(p)} lies on the sweep's edge ({res.best[j]:.3g} {_unit(p)}): the mix may "
                       "lie outside it; widen the sweep")
        elif uj.size and (uj.min() <= 0.0 or uj.max() >= 1.0):
            lo, hi = res.intervals[j]
            out.append(f"the {LEVEL:.1%} region of {_short(p)} ({lo:.3g}-{hi:.3g} {_unit(p)}) is cut by the sweep's "
                       "edge: the interval is wider than it says; widen the sweep")
    return out


def misfit_map(res: Fit, surr: Surrogate, measured: Measured, path: Path) -> Path:
    """misfit.png: log10(chi2 - chi2_min) over the two parameters, the confidence region's
    contour, the line along which each measure equals its measured value, the sweep's points and
    the best mix."""
    from matplotlib.ticker import FixedLocator, NullLocator

    from .metrics import figure, save_figure

    fig, ax = figure((7, 5.2))
    X, Y = res.theta_grid[..., 0], res.theta_grid[..., 1]
    d = np.log10(np.maximum(res.chi2_grid - res.chi2_min, 1e-3))
    cf = ax.contourf(X, Y, d, levels=np.linspace(-3, max(0.5, d.max()), 20), cmap="magma_r")
    fig.colorbar(cf, ax=ax, label="log10(chi2 - chi2_min)")
    ax.contour(X, Y, d, levels=[math.log10(res.bound)], colors="c", linewidths=2)
    ax.plot([], [], "c-", lw=2, label=f"{LEVEL:.1%} region (chi2 - chi2_min = {res.bound:.2f})")
    for (k, (v, s)), col in zip(measured.values.items(), ("w", "lime", "orange", "y", "pink")):
        f = surr(k, res.theta_grid.reshape(-1, 2)).reshape(X.shape)
        if f.min() < v < f.max():
            ax.contour(X, Y, f, levels=[v], colors=col, linestyles="--", linewidths=1.2)
            ax.plot([], [], "--", color=col, label=f"{k} = {v:g} +- {s:g}")
    nodes = np.concatenate(list(surr.nodes.values()))
    ax.plot(nodes[:, 0], nodes[:, 1], "k.", ms=5, label="sweep points")
    ax.plot(*res.best, "*", color="gold", mec="k", ms=16,
            label=f"best: {_short(surr.params[0])} {res.best[0]:.1f}, {_short(surr.params[1])} {res.best[1]:.1f}")
    for j, (axis, set_scale) in enumerate(((ax.xaxis, ax.set_xscale), (ax.yaxis, ax.set_yscale))):
        if surr.log[j]:  # the fit's coordinates, ticked at the sweep's values
            set_scale("log")
            axis.set_major_locator(FixedLocator(sorted(set(nodes[:, j]))))
            axis.set_major_formatter(lambda v, _: f"{v:.3g}")
            axis.set_minor_locator(NullLocator())
    ax.set_xlim(surr.lo[0], surr.hi[0])
    ax.set_ylim(surr.lo[1], surr.hi[1])
    ax.set_xlabel(sweep._label(surr.params[0]))
    ax.set_ylabel(sweep._label(surr.params[1]))
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    ax.set_title("misfit of the measured values")
    return save_figure(fig, path)


def _rows_of(source: Path, out_root, scheduler, workers) -> tuple[list[dict], Path | None]:
    """A source's rows (a results.csv read, a sweep file run) and the sweep.json beside them."""
    if source.suffix == ".csv":
        if not source.exists():
            raise ConfigError(f"fit.sweep: file not found: {source}")
        folder = source.parent
        return sweep.read_results(source), folder / "sweep.json" if (folder / "sweep.json").exists() else None
    folder, rows, complete = sweep.run(sweep.load(source), out_root, scheduler, workers)
    if not complete:
        raise KeyboardInterrupt
    return sweep.read_results(folder / "results.csv"), folder / "sweep.json"


def fitted_config(base: dict, params: tuple, best) -> dict:
    """``base`` (raw) with the fitted parameters (4 significant digits)."""
    raw = json.loads(json.dumps(base))
    raw.pop("derived", None)
    for p, v in zip(params, best):
        config.apply_override(raw, f"{p}={float(f'{v:.4g}')}")
    config.from_dict(raw)  # a config that runs
    return raw


def command(path, out_root=None, scheduler=None, workers=None, log=print) -> int:
    """--fit FILE: the fit folder (fit.json, misfit.png, fitted_config.json, the L-box run on request)."""
    measured = load(path)
    rows, base_src = [], None
    try:
        for src in measured.sweeps:
            r, sj = _rows_of(Path(src), None, scheduler, workers)
            rows += r
            base_src = base_src or sj
    except KeyboardInterrupt:
        log("fit: the sweep was interrupted; finish it with --resume and fit its results.csv")
        return 130
    res = fit(rows, measured)
    if measured.config is not None:
        base = config.read_json(measured.config, "fit.config")
    elif base_src is not None:
        base = json.loads(Path(base_src).read_text())["base"]
    else:
        raise ConfigError("fit.config: a results.csv without its sweep.json: name the config the fitted mix goes into")
    surr = res.surrogate
    folder = io.new_run_dir(out_root or "outputs/fits", "fit")
    cfg = fitted_config(base, measured.parameters, res.best)
    io.write_json(folder / "fitted_config.json", cfg)
    misfit_map(res, surr, measured, folder / "misfit.png")
    out = {"measured": {k: {"value": v, "sigma": s} for k, (v, s) in measured.values.items()},
           "parameters": list(measured.parameters), "best": [float(b) for b in res.best],
           "interval_68": res.intervals, "chi2_min": res.chi2_min, "chi2_bound": res.bound,
           "predicted": res.predicted, "sigma_used": res.sigma, "scatter_of_runs": surr.scatter,
           "repeat_sd": surr.repeat_sd,
           "warnings": res.warnings, "sweeps": [str(s) for s in measured.sweeps]}
    for (p, b), (lo, hi) in zip(zip(measured.parameters, res.best), res.intervals):
        log(f"fit: {_short(p)} = {b:.4g} {_unit(p)} (68.3 % region {lo:.4g}-{hi:.4g})")
    log("fit: predicted " + ", ".join(f"{k} {v:.4g} (measured {measured.values[k][0]:g})"
                                      for k, v in res.predicted.items()) + f"; chi2_min {res.chi2_min:.3g}")
    for w in res.warnings:
        log(f"warning: {w}")
    if measured.lbox is not None:
        out["lbox"] = predict_lbox(measured, res.best, folder, log)
    io.write_json(folder / "fit.json", out)
    log(f"fit: {folder / 'fit.json'}, {folder / 'misfit.png'}, ready config {folder / 'fitted_config.json'}")
    return 0


def predict_lbox(measured: Measured, best, folder: Path, log) -> dict:
    """The L-box config run for the fitted mix (its own process, as a sweep point): PL, T200, T400
    and the passing-ability class."""
    raw = fitted_config(config.read_json(measured.lbox, "fit.lbox"), measured.parameters, best)
    point = {"id": "lbox", "values": {}, "config": raw, "dir": str(folder / "lbox"), "threads": sweep.machine_cores()}
    log(f"fit: running the L-box ({measured.lbox}) for the fitted mix ...")
    row = sweep.run_point(point)
    pl = row.get("passing_ratio_PL")
    bars = config.from_dict(raw).scene.bars  # the scene's default where the config leaves it out
    finished = row["status"] in sweep.FINISHED
    out = {"status": row["status"], "message": row.get("message", ""), "PL": pl, "T200_s": row.get("T200_s"),
           "T400_s": row.get("T400_s"), "bars": bars,
           "passing_class": report.passing_class(pl, bars) if finished else None,
           "run_dir": row.get("run_dir")}
    log(f"fit: L-box with {bars} bars: {row['status']}, PL = {pl if pl is None else round(pl, 3)}, "
        f"class {out['passing_class'] or 'none'}")
    return out
