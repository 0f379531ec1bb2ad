"""The ETA and the progress display: exact where the cost per simulated second is constant, a range
that holds the truth on the default slump's recorded wall times, no ETA before it can be estimated."""
import numpy as np
import pytest

# wall time [s] against simulated time [s] of `main.py --config configs/slump.json` (2 mm, frames
# on, 2-core VM), from its timeseries.csv: the first row is the end of the first step
DEFAULT_RUN = [(0.004, 7.2), (0.102, 13.2), (0.2, 17.9), (0.307, 24.0), (0.5, 37.3), (0.76, 51.6), (1.001, 60.3),
               (1.502, 69.9), (2.003, 74.7), (3.001, 83.5), (4.006, 94.9), (5.003, 103.2), (6.009, 110.6),
               (8.003, 124.4), (10.005, 136.1), (12.011, 144.7), (15.012, 155.8), (20.015, 174.1), (25.004, 192.3),
               (30.017, 205.1), (35.035, 222.2), (40.004, 235.7), (45.004, 252.0), (50.002, 266.5),
               (55.006, 280.9), (60.02, 305.9)]


def _fed(curve, t_stop, t_end, n=400):
    """An Eta fed with ``curve`` (t, w) interpolated on n points up to t_stop."""
    from scc_taichi.progress import Eta

    t, w = np.array(curve).T
    e = Eta(t_end)
    for ti in np.linspace(t[0], t_stop, n):
        e.add(ti, float(np.interp(ti, t, w)))
    return e


def test_constant_cost_gives_the_exact_eta():
    e = _fed([(0.0, 3.0), (100.0, 503.0)], 40.0, 100.0)  # 5 wall s per simulated s after 3 s of start-up
    assert e.exponent() == pytest.approx(1.0, rel=1e-9)
    lo, hi = e.range()
    assert lo == pytest.approx(300.0, rel=1e-6) and hi == pytest.approx(300.0, rel=1e-6)
    assert e.text() == "ETA 5:00 (5:00-5:00)"


def test_falling_cost_is_bracketed():
    """w = 20 sqrt(t): the low end (the fall goes on) is exact, the high end (the recent rate held)
    above it."""
    curve = [(t, 20 * np.sqrt(t)) for t in np.linspace(0, 100, 2001)]
    e = _fed(curve, 25.0, 100.0, n=2001)
    lo, hi = e.range()
    assert lo == pytest.approx(20 * (10 - 5), rel=1e-3)
    assert hi > 1.2 * lo and lo < e.eta() < hi


def test_no_eta_before_it_can_be_estimated():
    from scc_taichi.progress import Eta

    e = Eta(60.0)
    assert e.eta() is None and e.text() == "ETA --"
    e.add(0.0, 5.0)
    e.add(1.0, 30.0)
    e.add(1.1, 31.0)
    assert e.range() is None  # t < 2 % of t_end
    e = Eta(60.0)
    for t in np.linspace(0, 3, 50):
        e.add(t, 5.0 + 2.0 * t)  # 6 wall seconds past the first step: under 10
    assert e.range() is None
    e.add(3.1, 12.0)  # t not past the last sample: ignored
    e.add(3.5, 16.0)
    assert e.range() is not None


@pytest.mark.parametrize("fraction,low,high", [(0.1, 0.3, 1.6), (0.5, 0.6, 1.1)])
def test_the_default_run_eta_at_10_and_50_percent(fraction, low, high):
    """On the default run's recorded wall times: at 10 % of t_end the ETA range holds the actual
    remaining time (195 s) and its middle is +42 %; at 50 % it is -27 % (the last 10 simulated
    seconds ran slower than the 10 before them, which no estimate from the past sees)."""
    t, w = np.array(DEFAULT_RUN).T
    ts = fraction * 60.0
    actual = w[-1] - np.interp(ts, t, w)
    e = _fed(DEFAULT_RUN, ts, 60.0)
    lo, hi = e.range()
    assert low * actual < e.eta() < high * actual
    if fraction == 0.1:
        assert lo < actual < hi


def test_log_lines_without_a_terminal():
    from scc_taichi.progress import Progress

    class Info:
        dt, ppe_iter, visc_iter, max_speed = 1e-3, 12, 7, 0.25

    lines = []
    p = Progress(10.0, 1e-9, lines.append, interactive=False)
    assert p.bar is None
    p.update(0.001, 1, 5.0, Info())
    for k, t in enumerate(np.linspace(0.01, 1.0, 30)):
        p.update(float(t), k + 2, 5.0 + 20.0 * t, Info())
    assert lines[0].endswith("ETA --") and "dt = 1.00e-03 s" in lines[0] and "step      1" in lines[0]
    assert lines[-1].endswith("ETA 3:00 (3:00-3:00)")  # 20 wall s per simulated s, 9 s to go
    quiet = []
    Progress(10.0, 0.0, quiet.append, interactive=False).update(1.0, 1, 1.0)
    assert quiet == []


def test_the_bar_shows_simulated_time_steps_per_second_and_the_eta():
    from scc_taichi.progress import Progress

    p = Progress(10.0, 5.0, print, interactive=True)
    try:
        for k, t in enumerate(np.linspace(0.0, 2.0, 40)):
            p.update(float(t), k + 1, 2.0 + 20.0 * t)
        task = p.bar.tasks[0]
        assert task.completed == pytest.approx(2.0) and task.total == 10.0
        assert task.fields["step"] == 40 and task.fields["eta"] == "ETA 2:40 (2:40-2:40)"
        assert float(task.fields["rate"]) > 0
    finally:
        p.close()
    assert p.bar is None
