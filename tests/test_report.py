"""report.html: the page parses, every number on it is the summary's (or the config's), every file it
links exists in the run folder; the EN 206 classes at their limits."""
import json
import math
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

from conftest import ROOT


class _Page(HTMLParser):
    """The numbers (data-src, shown text) and the links (href, src) of a page; fails on mismatched tags."""

    VOID = {"meta", "img", "br", "hr", "link", "input"}

    def __init__(self):
        super().__init__()
        self.stack, self.nums, self.links, self.status, self.text = [], [], [], None, []
        self._num = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag not in self.VOID:
            self.stack.append(tag)
        for k in ("href", "src"):
            if k in a:
                self.links.append(a[k])
        if "data-status" in a:
            self.status = a["data-status"]
        if "data-src" in a:
            self._num = [a["data-src"], float(a.get("data-scale", 1)), "", "data-none" in a]

    def handle_endtag(self, tag):
        assert self.stack and self.stack[-1] == tag, f"</{tag}> closes <{self.stack[-1] if self.stack else None}>"
        self.stack.pop()
        if tag == "span" and self._num is not None:
            self.nums.append(tuple(self._num))
            self._num = None

    def handle_data(self, data):
        self.text.append(data)
        if self._num is not None:
            self._num[2] += data


def _source(src, summary, config):
    kind, key = src.split(":", 1)
    if kind == "config":
        sec, k = key.split(".", 1)
        return config[sec][k]
    m = re.fullmatch(r"(\w+)\[(\d+)\]", key)
    if m:
        return summary[m.group(1)][int(m.group(2))]
    v = summary
    for part in key.split("."):
        v = v[part]
    return v


def check_report(run_dir, summary=None, config=None) -> _Page:
    """The checks of the page in ``run_dir`` against its summary.json and config.json."""
    run_dir = Path(run_dir)
    summary = summary or json.loads((run_dir / "summary.json").read_text())
    config = config or json.loads((run_dir / "config.json").read_text())
    p = _Page()
    text = (run_dir / "report.html").read_text()
    assert text.startswith("<!DOCTYPE html>")
    p.feed(text)
    p.close()
    assert p.stack == [], p.stack
    assert p.status == summary["status"]
    for src, scale, shown, none in p.nums:
        v = _source(src, summary, config)
        if none:
            assert v is None, src
            continue
        x = float(shown.replace("\u2009", ""))
        want = float(v) * scale
        assert x == pytest.approx(want, rel=5e-4, abs=1e-12), (src, shown, v)  # 4 significant digits
    for link in p.links:
        assert not re.match(r"^[a-z]+:|^/", link), link  # relative, inside the folder
        assert (run_dir / link).is_file(), link
    return p


def _fake_run(tmp_path, status="t_end", message=""):
    """A slump run folder as app.run leaves it: frames at 0, 0.5, 1.0, 1.5 s, GIFs, the plot."""
    from scc_taichi import config as C

    cfg = C.load(ROOT / "configs" / "slump.json").as_dict()
    cfg["run"]["frame_times"] = [0.5, 1.0]
    cfg["derived"] = {"mu0": 48400.0}  # app.run writes the solver's resolved values (method.md eq. (5b))
    (tmp_path / "frames").mkdir()
    times = [0.0, 0.5, 1.0, 1.5]
    for f in ("velocity", "pressure", "shear_rate"):
        for k in range(len(times)):
            (tmp_path / "frames" / f"{f}_{k:04d}.png").write_bytes(b"png")
        (tmp_path / f"{f}.gif").write_bytes(b"gif")
    (tmp_path / "spread_vs_time.png").write_bytes(b"png")
    for f in ("summary.json", "timeseries.csv", "config.json"):
        (tmp_path / f).write_text("{}")
    summary = {"scene": "slump", "status": status, "message": message, "time_s": 1.5, "steps": 812,
               "particles": 11250, "wall_time_s": 61.25, "first_step_s": 5.5, "mean_dt_s": 0.00185,
               "wall_s_per_simulated_s": 40.83, "us_per_particle_step": 4.21, "wall_corrections": 0,
               "stage_seconds": {"neighbours": 12.0, "viscous": 30.5, "ppe_assembly": 2.0, "ppe_solve": 9.75,
                                 "rest": 1.5},
               "final_spread_m": 0.90412, "T500_s": 0.7385, "analytic_spread_2d_m": 1.2363,
               "spread_relative_difference": -0.26869, "max_height_m": 0.0781, "frame_times_s": times}
    return summary, cfg


def test_page_numbers_links_and_key_frames(tmp_path):
    from scc_taichi import report

    summary, cfg = _fake_run(tmp_path)
    report.write(tmp_path, summary, cfg)
    p = check_report(tmp_path, summary, cfg)
    shown = {src for src, *_ in p.nums}
    for key in ("final_spread_m", "T500_s", "analytic_spread_2d_m", "spread_relative_difference", "particles",
                "steps", "wall_time_s", "stage_seconds.viscous"):
        assert f"summary:{key}" in shown, key
    for key in ("material.density", "material.plastic_viscosity", "material.yield_stress", "derived.mu0", "numerics.dx"):
        assert f"config:{key}" in shown, key
    # the relative difference in per cent, to 4 digits
    assert ("summary:spread_relative_difference", 100.0, "-26.87", False) in p.nums
    # key frames: those for run.frame_times (0.5, 1.0 s) and the final state, every field
    frames = sorted({link for link in p.links if link.startswith("frames/")})
    assert frames == sorted(f"frames/{f}_{k:04d}.png" for f in ("velocity", "pressure", "shear_rate")
                            for k in (1, 2, 3))
    assert {"velocity.gif", "pressure.gif", "shear_rate.gif", "spread_vs_time.png", "summary.json"} <= set(p.links)
    text = " ".join(p.text)
    assert "not assigned: a plane section" in text  # no EN 206 class from a plane section


def test_a_failed_run_says_so_with_its_message(tmp_path):
    from scc_taichi import report

    msg = "NaN in the pressure at t = 0.0512 s (step 88)"
    summary, cfg = _fake_run(tmp_path, "failed", msg)
    summary["T500_s"] = None
    (tmp_path / "velocity.gif").unlink()
    report.write(tmp_path, summary, cfg)
    p = check_report(tmp_path, summary, cfg)
    page = (tmp_path / "report.html").read_text()
    assert "failed (stopped by the watchdog)" in page and msg in page and 'class="status bad"' in page
    assert "velocity.gif" not in p.links  # a file that is not there is not linked
    assert ("summary:T500_s", 1.0, "-", True) in p.nums


@pytest.mark.parametrize("d,cls", [(0.544, None), (0.545, "SF1"), (0.650, "SF1"), (0.654, "SF1"), (0.656, "SF2"),
                                   (0.750, "SF2"), (0.760, "SF3"), (0.850, "SF3"), (0.856, None),
                                   (float("nan"), None)])
def test_slump_flow_classes(d, cls):
    from scc_taichi import report

    assert report.slump_flow_class(d) == cls


def test_viscosity_and_passing_classes():
    from scc_taichi import report

    assert report.viscosity_class(1.99) == "VS1" and report.viscosity_class(2.0) == "VS2"
    assert report.viscosity_class(None) is None
    assert report.passing_class(0.80, 2) == "PA1" and report.passing_class(0.80, 3) == "PA2"
    assert report.passing_class(0.79, 3) is None and report.passing_class(0.9, 0) is None
    assert report.fmt(1.23456) == "1.235" and report.fmt(12) == "12" and math.isclose(float(report.fmt(-0.26869, 100)),
                                                                                      -26.87)
