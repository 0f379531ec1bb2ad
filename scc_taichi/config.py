"""Typed, frozen run configuration.

Every parameter is declared once (section, key, default, allowed range or choices, unit,
description): the material, numerics and run sections below, each scene's parameters in its
module under scenes/ (with that scene's own checks). That one declaration drives the JSON key,
the validation and the ``--check`` listing. Unknown keys, wrong types, NaN and out-of-range
values are rejected with a one-line :class:`ConfigError` that names the field and what is allowed.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from .params import ConfigError, P, Param  # noqa: F401  (config.ConfigError, config.Param, config.P)
from .scenes import SCENE_TYPES

SCENES = tuple(SCENE_TYPES)

# ----------------------------------------------------------------------------------------------
# The declarations. Units are SI.
# ----------------------------------------------------------------------------------------------
SECTIONS: dict[str, tuple[Param, ...]] = {
    "material": (
        P("density", 2380.0, float, "kg/m^3", "fresh concrete density rho", lo=1.0, hi=1e5, lo_open=True),
        P("plastic_viscosity", 48.4, float, "Pa s", "plastic viscosity mu_p", lo=1e-6, hi=1e5),
        P("yield_stress", 56.3, float, "Pa", "yield stress tau_y (0 = Newtonian)", lo=0.0, hi=1e5),
        P("mu0_ratio", None, float, "-", "Cross regularisation mu_0 / mu_p (unyielded viscosity); "
          "null: from the mix, max(1000, (tau_y / (mu_p 0.04 1/s))^2) (method.md eq. (5b))",
          lo=1.0, hi=1e8, nullable=True),
        P("cross_exponent", 1.0, float, "-", "Cross exponent n (method.md eq. (5))", lo=0.1, hi=4.0),
    ),
    "numerics": (
        P("dx", 0.004, float, "m", "initial particle spacing", lo=2e-4, hi=0.1),
        P("kernel", "quintic", str, "-", "SPH kernel", choices=("quintic", "cubic", "wendland")),
        P("h0_over_dx", 1.2, float, "-", "base smoothing length h_0 / dx", lo=0.8, hi=2.5),
        P("dynamic_h", True, bool, "-", "raise h of particles with too few neighbours (101-level table)"),
        P("h_max_over_h0", 1.12, float, "-", "largest smoothing length h_max / h_0", lo=1.0, hi=2.0),
        P("free_surface_div_r", 1.5, float, "-",
          "a particle is on the free surface when div r < this (2 inside, 2D)", lo=0.5, hi=1.95),
        P("free_surface_blend", 0.15, float, "-",
          "blend the PPE's free-surface rows in over this width in div r below free_surface_div_r and "
          "over the scan cone's edge (0 = off: p = 0 on a flagged particle, the paper): a particle's "
          "pressure follows its surroundings instead of jumping when its flag flips", lo=0.0, hi=0.5),
        P("cfl", 0.2, float, "-", "CFL number C in dt = C h_min / max|u|", lo=0.01, hi=1.0, lo_open=True),
        P("force_factor", 0.25, float, "-", "dt <= factor * sqrt(h_min / max|a|)", lo=0.01, hi=1.0),
        P("force_bound", "gravity", str, "-",
          "max|a| of the force bound: gravity (max of the particles' acceleration and |g|) or net "
          "(the particles' acceleration alone: long steps once the flow is quasi-static)",
          choices=("gravity", "net")),
        P("dt_max", 0.004, float, "s", "upper bound of the time step", lo=1e-7, hi=0.1),
        P("dt_fixed", 0.0, float, "s",
          "a fixed time step, no CFL, force or viscous bound (0 = adaptive; for stability studies)",
          lo=0.0, hi=0.1),
        P("dt_min", 1e-7, float, "s", "a time step below this stops the run as collapsed", lo=1e-12, hi=1e-2),
        P("viscous", "implicit", str, "-", "viscous step: implicit (CG, default) or explicit (paper)",
          choices=("implicit", "explicit")),
        P("viscous_dt_factor", 0.125, float, "-", "explicit viscous bound dt <= f rho h^2 / mu_max",
          lo=0.001, hi=100.0),
        P("wall_model", "mirror", str, "-",
          "walls: mirror particles (the paper) or repulsive (a Lennard-Jones boundary force, Monaghan "
          "1994, without images: the foil of benchmarks.foils)", choices=("mirror", "repulsive")),
        P("wall_velocity", "paper", str, "-",
          "mirror velocity: paper ((u_wall.n) n: zero on fixed walls), no_slip (2 u_wall - u_f) or "
          "free_slip (u_f reflected)", choices=("paper", "no_slip", "free_slip")),
        P("wall_min_distance", 0.0, float, "dx",
          "a fluid particle closer than this to a wall or bar is moved out to it (0 = only particles "
          "that cross a wall are put back)", lo=0.0, hi=0.5),
        P("projection", "incremental", str, "-",
          "incremental: u* carries -grad p^n and the PPE corrects it (Goda 1979); paper: u* = u^n + dt g",
          choices=("incremental", "paper")),
        P("pressure_gradient", "stabilised", str, "-",
          "stabilised: the corrected gradient plus the symmetric form's surface term on p's departure from "
          "its local linear fit (method.md eq. (22b): exact for linear p, a projection that no mode outgrows); "
          "corrected: L_i sum V (p_j - p_i) gW (Bonet & Lok 1999); symmetric: sum m (p_i + p_j)/rho^2 gW "
          "(the paper)", choices=("stabilised", "corrected", "symmetric")),
        P("velocity_gradient", "corrected", str, "-",
          "grad u for the shear rate: corrected (L_i sum V (u_j - u_i) gW: exact for linear u, also where "
          "the free surface or a thin layer truncates the kernel) or plain (method.md eq. (21))",
          choices=("corrected", "plain")),
        P("shifting", "fickian", str, "-",
          "particle shifting: fickian (Lind et al. 2012; Skillen et al. 2013) or none (the paper)",
          choices=("fickian", "none")),
        P("negative_pressure", "clamp", str, "-",
          "clamp the PPE's pressure at 0 (the mix takes no tension: thin jets, films and fast fronts stay "
          "stable), or keep it", choices=("clamp", "keep")),
        P("ppe_tol", 1e-5, float, "-", "PPE CG relative residual tolerance", lo=1e-12, hi=0.1),
        P("ppe_max_iter", 1000, int, "-", "PPE CG iteration limit", lo=1, hi=100000),
        P("visc_tol", 1e-5, float, "-", "implicit viscous CG relative residual tolerance", lo=1e-12, hi=0.1),
        P("preconditioner", "auto", str, "-", "CG preconditioner of both systems: auto (method.md section 7.5: "
          "each system deflated while SSOR would take long, else SSOR), ssor (Eisenstat form), deflated "
          "(Jacobi with a coarse aggregate space), ssor_deflated (SSOR with it) or jacobi",
          choices=("auto", "ssor", "deflated", "ssor_deflated", "jacobi")),
        P("ssor_omega", 1.5, float, "-", "SSOR relaxation factor", lo=0.1, hi=1.95),
        P("precision", "f32", str, "-", "floating point precision of all fields", choices=("f32", "f64")),
        P("sort_every", 20, int, "steps", "reorder fluid particles by cell every this many steps", lo=1, hi=100000),
        P("image_capacity_factor", 1.5, float, "-", "safety factor of the mirror-particle buffer", lo=1.0, hi=20.0),
        P("neighbour_capacity_factor", 1.6, float, "-", "safety factor of the neighbour table width",
          lo=1.0, hi=10.0),
    ),
    "run": (
        P("t_end", 10.0, float, "s", "simulated time limit", lo=0.0, hi=1e4, lo_open=True),
        P("max_steps", 10_000_000, int, "-", "step limit", lo=1, hi=10**9),
        P("stop_at_rest", True, bool, "-", "stop once the flow has come to rest (method.md eq. (47))"),
        P("rest_speed", 0.01, float, "m/s", "at rest: max particle speed below this ...", lo=0.0, hi=10.0),
        P("rest_front_speed", 0.001, float, "m/s", "... and front speed below this over rest_window",
          lo=0.0, hi=10.0),
        P("rest_window", 0.5, float, "s", "window over which the front speed is measured", lo=0.01, hi=100.0),
        P("rest_min_time", 0.5, float, "s", "never at rest before this time", lo=0.0, hi=1e4),
        P("frame_interval", 0.1, float, "s", "simulated time between frames (0 = no frames)", lo=0.0, hi=1e4),
        P("frame_times", [], list, "s", "extra frame times (e.g. the paper's figure times)"),
        P("vtk_interval", 0.0, float, "s", "simulated time between VTK frames for ParaView (0 = none)",
          lo=0.0, hi=1e4),
        P("fields", ["velocity", "pressure", "shear_rate"], list, "-", "fields to render"),
        P("resolution", [960, 540], list, "px", "frame size (width, height)", length=2),
        P("gif", True, bool, "-", "assemble a GIF per field"),
        P("render", True, bool, "-", "write frames at all"),
        P("renderer", "auto", str, "-", "auto (GGUI, else matplotlib), ggui or matplotlib",
          choices=("auto", "ggui", "matplotlib")),
        P("output_dir", "outputs", str, "-", "folder under which each run gets a new folder"),
        P("name", "", str, "-", "run-folder prefix (default: the scene type)"),
        P("progress_interval", 5.0, float, "s", "wall seconds between progress lines (0 = none)", lo=0.0, hi=1e5),
        P("checkpoint_interval", 1.0, float, "s",
          "simulated time between checkpoints (0 = only on SIGINT/SIGTERM); see --resume", lo=0.0, hi=1e4),
        P("threads", 0, int, "-", "CPU threads for Taichi (0 = Taichi's default)", lo=0, hi=1024),
        P("realisation", 0, int, "-",
          "0: the particles as the scene builds them; k >= 1: each start position moved by a random amount of "
          "up to 1e-4 dx (seed k): another realisation of the same run, for its run-to-run scatter (a sweep's "
          "repeats)", lo=0, hi=10**6),
    ),
}

# Scene parameters, per scene type, as each scene module declares them (scenes/). Geometry in metres.
SCENE_PARAMS: dict[str, tuple[Param, ...]] = {name: t.params for name, t in SCENE_TYPES.items()}

GRAVITY_DEFAULT = [0.0, -9.81]
TOP_KEYS = ("scene", "material", "numerics", "run", "gravity")



class Section:
    """A frozen attribute view of one validated section."""

    def __init__(self, name: str, values: dict):
        object.__setattr__(self, "_name", name)
        object.__setattr__(self, "_values", MappingProxyType(dict(values)))

    def __getattr__(self, key):
        try:
            return self._values[key]
        except KeyError:
            raise AttributeError(f"{self._name}.{key}") from None

    def __setattr__(self, key, value):
        raise AttributeError("configuration is frozen")

    def as_dict(self):
        return {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in self._values.items()}


@dataclass(frozen=True)
class Config:
    scene_type: str
    scene: Section
    material: Section
    numerics: Section
    run: Section
    gravity: tuple
    source: str = ""
    derived: dict = field(default_factory=dict, compare=False)

    def as_dict(self) -> dict:
        sc = self.scene.as_dict()
        sc = {"type": self.scene_type, **sc}
        return {"scene": sc, "material": self.material.as_dict(), "numerics": self.numerics.as_dict(),
                "run": self.run.as_dict(), "gravity": list(self.gravity)}


def _fmt_range(p: Param) -> str:
    if p.choices:
        return "one of " + ", ".join(repr(c) for c in p.choices)
    if p.kind is bool:
        return "true or false"
    if p.kind is str:
        return "a string"
    if p.kind is list:
        n = f"{p.length} " if p.length else ""
        return f"a list of {n}values"
    lo = "-inf" if p.lo is None else f"{p.lo:g}"
    hi = "inf" if p.hi is None else f"{p.hi:g}"
    lb = "(" if p.lo_open else "["
    kind = "an integer" if p.kind is int else "a number"
    unit = f" {p.unit}" if p.unit and p.unit != "-" else ""
    return f"{kind} in {lb}{lo}, {hi}]{unit}"


def _check_value(where: str, p: Param, v):
    bad = lambda: ConfigError(f"{where}: got {v!r}; allowed: {_fmt_range(p)}{' or null' if p.nullable else ''}")  # noqa: E731
    if v is None and p.nullable:
        return None
    if p.kind is bool:
        if not isinstance(v, bool):
            raise bad()
        return v
    if p.kind is str:
        if not isinstance(v, str):
            raise bad()
        if p.choices and v not in p.choices:
            raise bad()
        return v
    if p.kind is list:
        if not isinstance(v, list):
            raise bad()
        if p.length is not None and len(v) != p.length:
            raise bad()
        return list(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise bad()
    if p.kind is int:
        if isinstance(v, float):
            if not v.is_integer():
                raise bad()
            v = int(v)
    else:
        v = float(v)
    if not math.isfinite(v):
        raise bad()
    if p.lo is not None and (v < p.lo or (p.lo_open and v == p.lo)):
        raise bad()
    if p.hi is not None and v > p.hi:
        raise bad()
    return v


def _key(k) -> str:
    """A key as it can be shown on one line (quoted if it is not a plain name)."""
    return k if isinstance(k, str) and k.isidentifier() else json.dumps(k)


def _validate_section(name: str, params: tuple[Param, ...], given: dict) -> dict:
    if not isinstance(given, dict):
        raise ConfigError(f"{name}: must be an object of settings, got {type(given).__name__}")
    known = {p.key: p for p in params}
    for k in given:
        if k not in known:
            close = [q for q in known if q.startswith(k[:3])] or sorted(known)
            raise ConfigError(f"{name}.{_key(k)}: unknown key; allowed keys: {', '.join(sorted(close))}")
    out = {}
    for p in params:
        v = given.get(p.key, p.default)
        out[p.key] = _check_value(f"{name}.{p.key}", p, v)
    return out


def _check_lists(run: dict):
    allowed_fields = ("velocity", "pressure", "shear_rate", "viscosity")
    for f in run["fields"]:
        if f not in allowed_fields:
            raise ConfigError(f"run.fields: got {f!r}; allowed: {', '.join(allowed_fields)}")
    for i, t in enumerate(run["frame_times"]):
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
            raise ConfigError(f"run.frame_times[{i}]: got {t!r}; allowed: a number >= 0 s")
    w, h = run["resolution"]
    for v in (w, h):
        if isinstance(v, bool) or not isinstance(v, int) or not 64 <= v <= 8192:
            raise ConfigError(f"run.resolution: got {run['resolution']!r}; allowed: two integers in [64, 8192] px")


# the numerics an axisymmetric run has (method.md section 13): the others have no cylindrical form here
AXISYMMETRIC_NUMERICS = {"viscous": ("implicit",), "wall_model": ("mirror",),
                         "pressure_gradient": ("stabilised", "corrected")}


def _check_axisymmetric(numerics: dict):
    for key, allowed in AXISYMMETRIC_NUMERICS.items():
        if numerics[key] not in allowed:
            raise ConfigError(f"numerics.{key}: got {numerics[key]!r}; allowed with scene.geometry "
                              f"'axisymmetric': {', '.join(repr(a) for a in allowed)}")


def apply_override(raw: dict, assignment: str) -> None:
    """Apply ``section.key=value`` (value parsed as JSON, else taken as a string) to a raw dict."""
    if "=" not in assignment:
        raise ConfigError(f"--set {assignment!r}: expected section.key=value")
    path, text = assignment.split("=", 1)
    parts = path.strip().split(".")
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"--set {assignment!r}: expected section.key=value, e.g. numerics.cfl=0.1")
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text
    sec, key = parts
    if sec not in ("scene", "material", "numerics", "run"):
        raise ConfigError(f"--set {path}: unknown section {sec!r}; allowed: scene, material, numerics, run")
    raw.setdefault(sec, {})
    if not isinstance(raw[sec], dict):
        raise ConfigError(f"{sec}: must be an object of settings")
    raw[sec][key] = value


def from_dict(raw: Any, source: str = "") -> Config:
    if not isinstance(raw, dict):
        raise ConfigError("config: the top level must be a JSON object")
    for k in raw:
        if k not in TOP_KEYS:
            raise ConfigError(f"{_key(k)}: unknown top-level key; allowed: {', '.join(TOP_KEYS)}")
    scene_raw = raw.get("scene")
    if not isinstance(scene_raw, dict) or "type" not in scene_raw:
        raise ConfigError(f"scene.type: missing; allowed: one of {', '.join(SCENES)}")
    st = scene_raw["type"]
    if st not in SCENES:
        raise ConfigError(f"scene.type: got {st!r}; allowed: one of {', '.join(SCENES)}")
    scene = _validate_section("scene", SCENE_PARAMS[st], {k: v for k, v in scene_raw.items() if k != "type"})
    material = _validate_section("material", SECTIONS["material"], raw.get("material", {}))
    numerics = _validate_section("numerics", SECTIONS["numerics"], raw.get("numerics", {}))
    run = _validate_section("run", SECTIONS["run"], raw.get("run", {}))
    _check_lists(run)
    g = raw.get("gravity", GRAVITY_DEFAULT)
    if (not isinstance(g, list) or len(g) != 2
            or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c)
                       and abs(c) <= 1000 for c in g)):
        raise ConfigError(f"gravity: got {g!r}; allowed: a list of 2 numbers in [-1000, 1000] m/s^2")
    if numerics["dt_min"] >= numerics["dt_max"]:
        raise ConfigError(f"numerics.dt_min: got {numerics['dt_min']:g}; allowed: below numerics.dt_max "
                          f"({numerics['dt_max']:g} s)")
    SCENE_TYPES[st].check(scene, numerics["dx"])  # the scene's own geometry and resolution checks
    if scene.get("geometry") == "axisymmetric":
        _check_axisymmetric(numerics)
    cfg = Config(st, Section("scene", scene), Section("material", material), Section("numerics", numerics),
                 Section("run", run), tuple(float(c) for c in g), source)
    return cfg


def read_json(path: str | Path, what: str = "--config") -> Any:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{what}: file not found: {path}") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as e:
        raise ConfigError(f"{what}: cannot read {path}: {e.__class__.__name__}") from None
    try:
        return json.loads(text, parse_constant=lambda c: float("nan"))
    except json.JSONDecodeError as e:
        raise ConfigError(f"{what}: {path} is not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    except RecursionError:
        raise ConfigError(f"{what}: {path} is nested too deeply") from None


def read_object(path: str | Path, what: str, keys, prefix: str) -> dict:
    """A JSON file whose top level is an object with only ``keys`` (one-line ConfigError otherwise;
    an unknown key is named as ``prefix.key``)."""
    raw = read_json(path, what)
    if not isinstance(raw, dict):
        raise ConfigError(f"{what}: the top level must be a JSON object")
    for k in raw:
        if k not in keys:
            raise ConfigError(f"{prefix}.{k}: unknown key; allowed: {', '.join(keys)}")
    return raw


def load(path: str | Path, overrides: list[str] | None = None) -> Config:
    raw = read_json(path)
    for o in overrides or []:
        if isinstance(raw, dict):
            apply_override(raw, o)
    return from_dict(raw, str(path))


def describe() -> str:
    """All parameters as a Markdown table (for the README)."""
    rows = ["| key | default | allowed | meaning |", "|---|---|---|---|"]
    for sec, params in list(SECTIONS.items()) + [(f"scene ({k})", v) for k, v in SCENE_PARAMS.items()]:
        for p in params:
            doc = p.doc.replace("|", "\\|")
            rows.append(f"| {sec}.{p.key} | {json.dumps(p.default)} | {_fmt_range(p)} | {doc} |")
    return "\n".join(rows)
