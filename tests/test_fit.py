"""The fit (scc_taichi/fit.py): on smooth measures (its own accuracy) and on real solver output: tests/data/fit_grid.csv is a 4 x 4 sweep of the
axisymmetric slump flow at 3 mm to rest, three realisations of each mix (tau_y 35-80 Pa x mu_p 25-70
Pa s, tests/data/fit_sweep.json), and fit_truth.csv three realisations of a mix off its nodes (tau_y
57 Pa, mu_p 48 Pa s, fit_truth.json), both made by ``python -m benchmarks.fit_fixture`` (the sweep
itself runs end to end in tests/test_sweep.py)."""
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

from scc_taichi import config, fit, sweep

DATA = ROOT / "tests" / "data"
TRUE_TAU_Y, TRUE_MU_P = 57.0, 48.0


def _truth():
    """The truth's measured values: the mean of its realisations (tests/data/fit_truth.csv)."""
    rows = sweep.read_results(DATA / "fit_truth.csv")
    assert len(rows) == 3 and all(r["status"] == "rest" for r in rows)
    assert all(r["material.yield_stress"] == TRUE_TAU_Y and r["material.plastic_viscosity"] == TRUE_MU_P for r in rows)
    return {k: float(np.mean([r[k] for r in rows])) for k in ("SF_mm", "T500_s")}


def _measured(tmp_path, values, **extra):
    path = tmp_path / "measured.json"
    path.write_text(json.dumps({"sweep": str(DATA / "fit_grid.csv"), "config": str(ROOT / "configs" / "slump_flow.json"),
                                "measured": {k: {"value": v, "sigma": s} for k, (v, s) in values.items()}, **extra}))
    return path


def test_fixture_is_the_grid():
    rows = sweep.read_results(DATA / "fit_grid.csv")
    assert len(rows) == 48 and all(r["status"] in ("rest", "t_end") for r in rows)
    taus = sorted({r["material.yield_stress"] for r in rows})
    mus = sorted({r["material.plastic_viscosity"] for r in rows})
    assert taus == [35, 50, 65, 80] and mus == [25, 40, 55, 70]
    assert sorted({r["run.realisation"] for r in rows}) == [0, 1, 2]  # three realisations of each mix
    assert TRUE_TAU_Y not in taus and TRUE_MU_P not in mus  # the truth is off the nodes


def _smooth_rows():
    """A 4 x 4 table of smooth measures, not solver output: SF from Roussel & Coussot's diameter
    (metrics.slump_flow_analytic_diameter, the slump cone's 5.5 L) and T500 = 0.03 s/(Pa s) mu_p
    (tau_y / 50 Pa)^0.3, on the fixture's nodes: the fit's own accuracy, without the runs' scatter."""
    from scc_taichi.metrics import slump_flow_analytic_diameter

    def measures(tau, mu):
        return {"SF_mm": 1e3 * slump_flow_analytic_diameter(2380.0, 9.81, 5.5e-3, tau),
                "T500_s": 0.03 * mu * (tau / 50.0) ** 0.3}

    rows = [{"material.yield_stress": t, "material.plastic_viscosity": m, "status": "rest", **measures(t, m)}
            for t in (35.0, 50.0, 65.0, 80.0) for m in (25.0, 40.0, 55.0, 70.0)]
    return rows, measures(TRUE_TAU_Y, TRUE_MU_P)


def test_fit_recovers_a_smooth_mix_off_the_grid(tmp_path):
    """The interpolant and the minimiser: a mix off the nodes given back within 5 % in tau_y and 10 %
    in mu_p (here well within 1 %) from smooth measures, the truth inside the confidence region."""
    rows, truth = _smooth_rows()
    m = fit.load(_measured(tmp_path, {"SF_mm": (truth["SF_mm"], 10.0), "T500_s": (truth["T500_s"], 0.1)}))
    res = fit.fit(rows, m)
    tau, mu = res.best
    assert abs(tau / TRUE_TAU_Y - 1) < 0.01 and abs(mu / TRUE_MU_P - 1) < 0.01, (tau, mu)
    (tlo, thi), (mlo, mhi) = res.intervals
    assert tlo <= TRUE_TAU_Y <= thi and mlo <= TRUE_MU_P <= mhi, res.intervals
    assert res.surrogate.scatter["SF_mm"] < 2.0 and not res.warnings, res.warnings


def test_fit_recovers_a_real_mix_off_the_grid(tmp_path):
    """Real solver output (3 mm, three realisations of each mix): the truth's mean SF and T500, with
    sigmas of about one run's scatter, give back its tau_y within 5 % and mu_p within 10 % (measured:
    55.9 Pa, -1.9 %; 44.6 Pa s, -7.0 %), the truth inside the 68.3 % region. One run's scatter about
    its mix's mean (pooled over the grid): ~10 mm in SF, ~0.2 s in T500 (T500 is ill-conditioned
    where SF ends near 500 mm: the front creeps past it)."""
    t = _truth()
    m = fit.load(_measured(tmp_path, {"SF_mm": (t["SF_mm"], 5.0), "T500_s": (t["T500_s"], 0.05)}))
    rows = sweep.read_results(DATA / "fit_grid.csv")
    res = fit.fit(rows, m)
    tau, mu = res.best
    assert abs(tau / TRUE_TAU_Y - 1) < 0.05 and abs(mu / TRUE_MU_P - 1) < 0.10, (tau, mu)
    (tlo, thi), (mlo, mhi) = res.intervals
    assert tlo <= TRUE_TAU_Y <= thi and mlo <= TRUE_MU_P <= mhi, res.intervals
    assert not any(w.startswith("tau_y is not identifiable") for w in res.warnings), res.warnings
    sd = res.surrogate.repeat_sd
    assert 3.0 < sd["SF_mm"] < 15.0 and 0.02 < sd["T500_s"] < 0.4, sd


def test_sf_alone_leaves_mu_p_unidentified(tmp_path):
    rows, truth = _smooth_rows()
    m = fit.load(_measured(tmp_path, {"SF_mm": (truth["SF_mm"], 5.0)}))
    res = fit.fit(rows, m)
    assert any(w.startswith("mu_p is not identifiable") for w in res.warnings), res.warnings
    assert not any(w.startswith("tau_y is not") for w in res.warnings)
    assert abs(res.best[0] / TRUE_TAU_Y - 1) < 0.1  # SF alone still gives tau_y


def test_insensitive_measure_warned(tmp_path):
    """A measure with a sigma larger than its change over the sweep is flagged."""
    rows, truth = _smooth_rows()
    m = fit.load(_measured(tmp_path, {"SF_mm": (truth["SF_mm"], 10.0), "T500_s": (truth["T500_s"], 20.0)}))
    res = fit.fit(rows, m)
    assert any(w.startswith("T500_s changes by") for w in res.warnings), res.warnings


def test_outside_the_sweep_refused_one_line(tmp_path):
    path = _measured(tmp_path, {"SF_mm": (900.0, 15.0), "T500_s": (1.5, 0.3)})
    r = subprocess.run([sys.executable, "main.py", "--fit", str(path)], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("error: --fit: SF_mm = 900 +- 15 lies outside the sweep (SF_mm ")
    assert lines[0].endswith("; widen the sweep")


def test_fit_command_writes_its_folder(tmp_path):
    """--fit: fit.json, misfit.png and the fitted mix as a config that loads."""
    t = _truth()
    path = _measured(tmp_path, {"SF_mm": (t["SF_mm"], 10.0), "T500_s": (t["T500_s"], 0.1)})
    lines = []
    assert fit.command(path, str(tmp_path / "fits"), log=lines.append) == 0
    (folder,) = (tmp_path / "fits").iterdir()
    out = json.loads((folder / "fit.json").read_text())
    cfg = config.load(folder / "fitted_config.json")
    assert cfg.material.yield_stress == pytest.approx(out["best"][0], rel=1e-3)
    assert cfg.material.plastic_viscosity == pytest.approx(out["best"][1], rel=1e-3)
    assert cfg.scene.geometry == "axisymmetric"
    assert (folder / "misfit.png").stat().st_size > 10000
    assert any(ln.startswith("fit: tau_y = ") for ln in lines)


def test_bad_measured_file(tmp_path):
    path = tmp_path / "m.json"
    for raw, msg in (({"sweep": "x.csv", "measured": {"SF_mm": {"value": 600}}}, "fit.measured.SF_mm: allowed"),
                     ({"measured": {}}, "fit.sweep: missing"),
                     ({"sweep": "x.csv", "measured": {"SF_mm": {"value": 6, "sigma": 1}}, "extra": 1}, "fit.extra")):
        path.write_text(json.dumps(raw))
        with pytest.raises(config.ConfigError, match=msg):
            fit.load(path)


def test_surrogate_smoothing():
    """Smooth measures are interpolated (no smoothing: through the nodes); noisy ones are smoothed,
    and the scatter is the noise's size."""
    rows, _ = _smooth_rows()
    s = fit.Surrogate(rows, fit.PARAMETERS, ["SF_mm"])
    assert np.allclose(s("SF_mm", s.nodes["SF_mm"]), s.data["SF_mm"], atol=0.5)
    rng = np.random.default_rng(1)
    for r in rows:
        r["SF_mm"] += rng.normal(0.0, 30.0)
    s = fit.Surrogate(rows, fit.PARAMETERS, ["SF_mm"])
    assert 15.0 < s.scatter["SF_mm"] < 60.0


def test_repeats_enter_as_their_mean():
    """The runs of one mix (a sweep's repeats) are one node at their mean; repeat_sd is one run's
    pooled standard deviation about it (None without repeats)."""
    rows, _ = _smooth_rows()
    offsets = (-6.0, 0.0, 6.0)  # three realisations of each mix, sd 6 mm about the mix's value
    reps = [{**r, "SF_mm": r["SF_mm"] + d, "run.realisation": k} for r in rows for k, d in enumerate(offsets)]
    s = fit.Surrogate(reps, fit.PARAMETERS, ["SF_mm"])
    plain = fit.Surrogate(rows, fit.PARAMETERS, ["SF_mm"])
    assert len(s.nodes["SF_mm"]) == 16 and np.allclose(s.data["SF_mm"], plain.data["SF_mm"])
    assert s.repeat_sd["SF_mm"] == pytest.approx(6.0) and plain.repeat_sd["SF_mm"] is None


def test_a_sweep_that_varies_another_key_is_refused():
    """The fit averages only over repeats: a sweep that also varies another key is refused, as is a
    measure given only along a line of the parameters, or a parameter that is no column."""
    rows, truth = _smooth_rows()
    m = fit.Measured({"SF_mm": (truth["SF_mm"], 10.0)}, [])
    two = [{**r, "scene.cone_wall": w, "SF_mm": r["SF_mm"] + (60.0 if w == "no_slip" else 0.0)}
           for r in rows for w in ("free_slip", "no_slip")]
    with pytest.raises(config.ConfigError, match="the sweep also varies scene.cone_wall"):
        fit.fit(two, m)
    line = [r for r in rows if r["material.yield_stress"] == 35.0] + [
        {k: v for k, v in r.items() if k != "SF_mm"} for r in rows if r["material.yield_stress"] != 35.0]
    with pytest.raises(config.ConfigError, match="only along a line"):
        fit.fit(line, m)
    with pytest.raises(config.ConfigError, match="no column material.cross_exponent"):
        fit.fit(rows, fit.Measured({"SF_mm": (truth["SF_mm"], 10.0)}, [],
                                   ("material.yield_stress", "material.cross_exponent")))


def test_a_narrow_region_holds_the_best_mix():
    """A measurement sigma far below the grid's spacing: the interval still holds the best mix."""
    rows, truth = _smooth_rows()
    res = fit.fit(rows, fit.Measured({"SF_mm": (truth["SF_mm"], 0.01), "T500_s": (truth["T500_s"], 1e-4)}, []))
    for (lo, hi), b in zip(res.intervals, res.best):
        assert lo <= b <= hi
