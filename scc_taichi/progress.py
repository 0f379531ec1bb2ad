"""How far a run is: a progress bar on a terminal (rich), one line every ``run.progress_interval``
wall seconds otherwise (CI, a redirected log), each with an ETA that :class:`Eta` estimates.

The ETA is the wall time to ``run.t_end`` (a run that comes to rest stops earlier). The wall time
per simulated second falls by an order of magnitude over a slump (the collapse takes 1 ms steps,
the creeping pile 25 ms ones) and then levels off, so neither the current dt nor the recent rate
alone can be extrapolated. :class:`Eta` gives a range and its middle: the low end lets the fall go
on (the wall time since the first step fitted as a power of the simulated time over the last half
of the run so far, w ~ t^b, extrapolated to t_end), the high end holds the recent rate (the wall
time per simulated second over the last quarter of the simulated time so far); the ETA is their
geometric mean. The README ("Output files") gives its error on the default run.
"""
from __future__ import annotations

import bisect
import math
import time

ETA_MIN_FRACTION = 0.02  # no ETA before 2 % of t_end ...
ETA_MIN_WALL_S = 10.0    # ... nor before 10 wall seconds past the first step
RECENT = 0.25            # the recent rate: over the last quarter of the simulated time so far


class Eta:
    """Wall seconds to t_end from (simulated time, wall time) samples (:meth:`add`; the first one
    is the origin: the end of the first step, after the start-up)."""

    def __init__(self, t_end: float, min_fraction: float = ETA_MIN_FRACTION, min_wall: float = ETA_MIN_WALL_S):
        self.t_end, self.min_fraction, self.min_wall = float(t_end), min_fraction, min_wall
        self.t, self.w = [], []  # simulated time [s], wall time [s]
        self.spacing = self.t_end / 4000  # the history keeps samples this far apart in simulated time
        self.latest = None  # the last sample (t, wall)

    def add(self, t: float, wall: float) -> None:
        if self.latest is not None and t <= self.latest[0]:
            return
        self.latest = (float(t), float(wall))
        if not self.t or t >= self.t[-1] + self.spacing:
            self.t.append(float(t))
            self.w.append(float(wall))

    def _at(self, t: float) -> int:
        return min(bisect.bisect_left(self.t, t), len(self.t) - 1)

    def exponent(self) -> float | None:
        """b of w ~ t^b over the last half of the run so far (t and w counted from the origin)."""
        if len(self.t) < 3:
            return None
        t0, w0 = self.t[0], self.w[0]
        t, w = self.latest[0] - t0, self.latest[1] - w0
        k = self._at(t0 + 0.5 * t)
        th, wh = self.t[k] - t0, self.w[k] - w0
        if th <= 0 or wh <= 0 or w <= wh or t <= th:
            return None
        return math.log(w / wh) / math.log(t / th)

    def range(self) -> tuple[float, float] | None:
        """(low, high) wall seconds to t_end, or None while there is no estimate: before
        ``min_fraction`` of t_end or ``min_wall`` seconds past the origin."""
        if len(self.t) < 3:
            return None
        (t0, w0), (t1, w1) = (self.t[0], self.w[0]), self.latest
        if t1 < self.min_fraction * self.t_end or w1 - w0 < self.min_wall:
            return None
        if t1 >= self.t_end:
            return 0.0, 0.0
        b = self.exponent()
        k = self._at(t1 - RECENT * (t1 - t0))
        if b is None or not 0.0 < b < 3.0 or self.t[k] >= t1:
            return None
        fall = (w1 - w0) * (((self.t_end - t0) / (t1 - t0)) ** b - 1.0)
        flat = (w1 - self.w[k]) / (t1 - self.t[k]) * (self.t_end - t1)
        return min(fall, flat), max(fall, flat)

    def eta(self) -> float | None:
        """The ETA [s]: the geometric mean of :meth:`range`."""
        r = self.range()
        return None if r is None else math.sqrt(r[0] * r[1])

    def text(self) -> str:
        """'ETA m:ss (m:ss-m:ss)', or 'ETA --' while there is none."""
        r = self.range()
        if r is None:
            return "ETA --"
        return f"ETA {fmt_duration(math.sqrt(r[0] * r[1]))} ({fmt_duration(r[0])}-{fmt_duration(r[1])})"


def fmt_duration(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "--"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """The run's progress: :meth:`update` after every step, :meth:`close` at the end. ``interactive``:
    a rich progress bar (simulated time as the bar, steps per second, the ETA), redrawn 4 times a
    second; else a line through ``log`` every ``interval`` wall seconds. interval 0: nothing."""

    def __init__(self, t_end: float, interval: float, log, interactive: bool, t_start: float = 0.0):
        self.t_end, self.interval, self.log = t_end, interval, log
        self.eta = Eta(t_end)
        self.last_line = time.perf_counter()
        self.recent = []  # (wall, step) of the last few seconds, for steps per second
        self.bar = None
        if interval > 0 and interactive:
            from rich.progress import BarColumn, Progress as RichProgress, TextColumn, TimeElapsedColumn

            self.bar = RichProgress(
                TextColumn("t = {task.completed:7.3f} / {task.total:g} s"), BarColumn(),
                TextColumn("{task.percentage:5.1f} %"), TextColumn("step {task.fields[step]}"),
                TextColumn("{task.fields[rate]} steps/s"), TextColumn("{task.fields[eta]}"),
                TextColumn("elapsed"), TimeElapsedColumn(), refresh_per_second=4, transient=False)
            self.task = self.bar.add_task("run", total=t_end, completed=t_start, step=0, rate="--", eta="ETA --")
            self.bar.start()

    def steps_per_second(self, now: float, step: int) -> float | None:
        self.recent.append((now, step))
        while len(self.recent) > 2 and now - self.recent[1][0] > 5.0:  # the last ~5 wall seconds
            self.recent.pop(0)
        (w0, s0), (w1, s1) = self.recent[0], self.recent[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 and s1 > s0 else None

    def update(self, t: float, step: int, wall: float, info=None) -> None:
        if self.interval <= 0:
            return
        self.eta.add(t, wall)
        now = time.perf_counter()
        if self.bar is not None:
            rate = self.steps_per_second(now, step)
            self.bar.update(self.task, completed=min(t, self.t_end), step=step,
                            rate="--" if rate is None else f"{rate:.1f}", eta=self.eta.text())
            return
        if now - self.last_line < self.interval:
            return
        self.last_line = now
        line = f"  t = {t:7.3f} s  step {step:6d}"
        if info is not None:
            line += (f"  dt = {info.dt:.2e} s  PPE {info.ppe_iter:4d} it  visc {info.visc_iter:4d} it  "
                     f"max|u| = {info.max_speed:.3f} m/s")
        self.log(line + f"  wall {wall:6.1f} s  {self.eta.text()}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None


def slump_flow_line(summary: dict) -> str:
    """The axisymmetric slump's closing line: SF [mm] with its EN 206 class, T500 [s] with its
    viscosity class, and the analytic diameter (Roussel & Coussot 2005) with the difference, e.g.
    '  SF = 587 mm (SF1), T500 = 1.42 s (VS1); analytic 590 mm (-0.5 %)'."""
    t5 = summary.get("T500_s")
    line = (f"  SF = {summary['SF_mm']:.0f} mm ({summary.get('slump_flow_class') or 'no SF class'}), "
            + (f"T500 = {t5:.2f} s ({summary.get('viscosity_class')})" if t5 is not None else
               "T500 = - (500 mm not reached)"))
    d, rel = summary.get("analytic_diameter_m"), summary.get("diameter_relative_difference")
    if d is not None and rel is not None:
        line += f"; analytic {1e3 * d:.0f} mm ({100 * rel:+.1f} %)"
    return line
