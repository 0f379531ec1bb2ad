"""The slump-flow test's measures (BS EN 12350-8, EN 206) on the axisymmetric slump: the spread
diameter SF, T500, the EN 206 classes, the final profile h(r), and the analytic diameter of
Roussel & Coussot (2005) beside them.

In an axisymmetric scene a particle's x[:, 0] is its radius r >= 0 [m] and x[:, 1] its height z
[m]; each particle stands for a ring of mass 2 pi rho dx^2 r0 [kg] (r0 its initial radius,
``sim.ring_r0`` by particle id; method.md eq. (50)), which weighs the kinetic energy. The measures
are method.md section 13's "Slump flow", the reference its eq. (56).
"""
from __future__ import annotations

import math

import numpy as np

from .. import io
from ..metrics import Metrics, column_top, contiguous_extent, kinetic_energy, line_plot, slump_flow_analytic_diameter
from ..report import slump_flow_class, viscosity_class
from .slump import SlumpMetrics, cone_volume

T500_DIAMETER = 0.5  # m: T500 is the time to a 500 mm diameter


def time_to_reach(rows: list[dict], key: str, level: float) -> float | None:
    """The first time [s] at which rows[key] reaches ``level``, linear between the sample before and
    the first sample at or past it (the first sample's time if that one is already there); None if
    it never does."""
    prev = None
    for r in rows:
        if r[key] >= level:
            if prev is None or prev[key] >= r[key]:
                return float(r["time"])
            f = (level - prev[key]) / (r[key] - prev[key])
            return float(prev["time"] + f * (r["time"] - prev["time"]))
        prev = r
    return None


class SlumpFlowMetrics(Metrics):
    """The diameter of the concrete disc on the board: twice the outer edge of the body on the floor
    from the axis out (:func:`contiguous_extent` on r >= 0: particles within 4 dx of the floor,
    binned by dx, gaps of up to 3 bins bridged; a particle thrown clear does not count), so with
    r_max its outermost particle D = 2 (r_max + dx/2) (method.md eq. (44) revolved)."""

    columns = Metrics.columns[:2] + ["diameter", "front_radius"] + Metrics.columns[2:]

    def __init__(self, cfg, scene, sim):
        super().__init__(cfg, scene, sim)
        self.final_profile = None  # (r, h) of the last summary

    def front_radius(self, x: np.ndarray) -> float:
        """Radius [m] of the body's outer edge on the floor."""
        return contiguous_extent(x, self.dx, 4.0 * self.dx)[1]

    def front(self, x):
        return self.front_radius(x)

    def ring_masses(self, pid: np.ndarray) -> np.ndarray:
        """Mass [kg] of each particle's ring, 2 pi rho dx^2 r0 (method.md eq. (50))."""
        return 2.0 * math.pi * self.cfg.material.density * self.dx**2 * np.asarray(self.sim.ring_r0)[pid]

    def sample(self, snap, info):
        row = super().sample(snap, info)
        rf = self.front_radius(snap["x"])
        row.update(diameter=2.0 * rf, front_radius=rf,
                   kinetic_energy=kinetic_energy(snap["u"], self.ring_masses(snap["pid"])))
        return row

    ready_for_rest = SlumpMetrics.ready_for_rest  # the cone's lower edge has cleared the concrete

    def profile(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The free surface h(r) [m] of the body over the board at r_k = k dx [m], k = 0 .. n - 1 (n dx the
        front radius): the top of the particle stack standing on the floor over the band [r_k - dx,
        r_k + dx) (:func:`column_top`); a band of 2 dx, as H1's (method.md eq. (46)), holds a whole
        stack of the disordered pile, where one of dx can catch a stack's lower half."""
        n = max(1, int(round(self.front_radius(x) / self.dx)))
        r = np.arange(n) * self.dx
        h = np.array([column_top(x, rk - self.dx, rk + self.dx, self.dx) for rk in r])
        return r, h

    def cone_volume(self) -> float:
        """The concrete's volume [m^3]: the cone's (slump.cone_volume)."""
        return cone_volume(self.cfg.scene)

    def analytic_diameter(self) -> float:
        """Roussel & Coussot (2005) final diameter [m] for the cone's volume (method.md eq. (56))."""
        m = self.cfg.material
        return slump_flow_analytic_diameter(m.density, abs(self.cfg.gravity[1]), self.cone_volume(), m.yield_stress)

    def t500(self, rows) -> float | None:
        """T500 [s]: from the start of the lift (scene.hold_time) to the diameter reaching 500 mm,
        linear between the two samples around it (:func:`time_to_reach`); None if it never does."""
        t = time_to_reach(rows, "diameter", T500_DIAMETER)
        return None if t is None else max(0.0, t - self.cfg.scene.hold_time)

    def summary(self, rows, snap):
        """SF [mm] (unrounded; the class rounds it to 10 mm as the standard reports it), T500, the EN 206
        slump-flow and viscosity classes (report.slump_flow_class, report.viscosity_class) and the
        analytic diameter; the final profile is kept for :meth:`plots` (profile.csv)."""
        self.final_profile = self.profile(snap["x"])
        d = rows[-1]["diameter"] if rows else 2.0 * self.front_radius(snap["x"])
        t500 = self.t500(rows)
        analytic = self.analytic_diameter()
        return {"geometry": "axisymmetric", "SF_mm": 1e3 * d, "final_diameter_m": d, "T500_s": t500,
                "slump_flow_class": slump_flow_class(d), "viscosity_class": viscosity_class(t500),
                "analytic_diameter_m": analytic,
                "diameter_relative_difference": (d - analytic) / analytic if math.isfinite(analytic) else None,
                "cone_volume_m3": self.cone_volume(), "max_height_m": float(self.final_profile[1].max())}

    def plots(self, rows, run_dir):
        """diameter_vs_time.png (with the 500 mm level and the analytic diameter) and profile.csv
        (r_m, h_m: the final h(r), after :meth:`summary`)."""
        out = [line_plot(run_dir / "diameter_vs_time.png", rows, "diameter", "slump-flow diameter [m]",
                         ref=self.analytic_diameter(), ref_label="analytic final diameter (Roussel & Coussot 2005)",
                         marks=[(T500_DIAMETER, "500 mm (T500)")])]
        if self.final_profile is not None:
            r, h = self.final_profile
            io.write_csv(run_dir / "profile.csv", [{"r_m": a, "h_m": b} for a, b in zip(r, h)], ["r_m", "h_m"])
            out.append(run_dir / "profile.csv")
        return out
