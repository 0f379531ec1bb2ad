"""Incompressible SPH with a three-step projection (method.md section 6).

One step n -> n+1 is :meth:`ISPH.step`, its stages in order:

0. images (mirrors, ghosts), cell sort, smoothing-length levels, neighbour table and free
   surface, all at r^n (the operators of stages 1-3 are evaluated on r^n);
1. body force, u* (eq. (26); incremental: with -grad p^n / rho);
2. viscous stress, u** (implicit: eq. (27), the Morris operator with mu_eff lagged to u^n;
   explicit, the paper: eq. (29));
3. pressure: the PPE (eq. (30), incremental in p^{n+1} - p^n) and the projection
   u^{n+1} = u** - dt grad p / rho (eq. (31));
4. positions (eq. (32), the trapezoid rule);
5. particle shifting (eq. (43));
6. the wall safety net, and the next dt (section 8).

The scheme (incremental or the paper's projection, implicit or explicit viscosity, the pressure
gradient's form, ...) is fixed for a run: the kernels read it at compile time.
"""

import math
import time
from dataclasses import dataclass

import numpy as np
import taichi as ti

from .. import kernels as K
from ..boundary import Boundary, image_capacity
from ..neighbors import NeighbourSearch
from ..rheology import cross, mu0_of, pair_viscosity, shear_rate
from ..state import ParticleState, np_real
from .cg import CG
from .policy import PreconditionerPolicy
from .precond import DEFLATED, DEFLATION_CELLS, PRECONDITIONERS, SSOR, SSOR_DEFLATED

# what set a step's dt (next_dt; 'initial': the first step's)
DT_BOUNDS = ("dt_max", "growth", "wall_clear", "cfl", "cfl_wall", "force", "viscous", "surface_wave", "fixed",
             "initial")
STAGES = ("neighbours", "viscous", "ppe_assembly", "ppe_solve", "rest")  # timed parts of a step, in order
DT_GROWTH = 1.25        # largest ratio dt_{n+1} / dt_n (section 8)
N_MIN_FRACTION = 0.75   # N_min as a fraction of the full lattice's neighbour count at h_0 (section 2)
VISC_MAX_ITER = 2000    # the viscous CG's iteration limit
SHIFT_A = 2.0           # A in D = A h U dt of the Fickian shift (eq. (43))
SHIFT_MAX = 0.1         # the largest shift of a step, in dx
SHIFT_CLOSE = 0.5       # pairs closer than this (in dx) are pushed apart by the shift
SHIFT_B = 0.5           # the close-pair push per step, in U dt
WAVE_FACTOR = 0.02      # C_w of the surface-wave bound dt <= C_w sqrt(h_0 / g) (eq. (49), measured on resting water)
AXIS_R_MIN = 0.25       # axisymmetric: the radius in the 1/r terms is at least this, in dx (the wall safety
                        # net keeps particles numerics.wall_min_distance off the axis; method.md section 13)


class SolverError(RuntimeError):
    """The run cannot go on; the message says what and where."""


@dataclass
class StepInfo:
    t: float
    dt: float
    step: int
    ppe_iter: int
    ppe_res: float
    visc_iter: int
    visc_res: float
    max_speed: float
    n_images: int
    n_free: int
    timings: dict
    dt_bound: str = ""  # what set this step's dt (see DT_BOUNDS)


@ti.data_oriented
class ISPH:
    def __init__(self, cfg, scene):
        num, mat = cfg.numerics, cfg.material
        self.cfg, self.scene = cfg, scene
        self.dx = num.dx
        self.rho = mat.density
        self.mass = self.rho * self.dx**2
        self.V = self.dx**2
        self.mu_p, self.tau_y = mat.plastic_viscosity, mat.yield_stress
        self.mu0 = mu0_of(mat.plastic_viscosity, mat.yield_stress, mat.mu0_ratio)
        self.n_cross = mat.cross_exponent
        self.g = np.asarray(cfg.gravity, dtype=float) if scene.gravity is None else np.asarray(scene.gravity, float)
        self.h0 = num.h0_over_dx * self.dx
        self.h_max = self.h0 * (num.h_max_over_h0 if num.dynamic_h else 1.0)
        self.table = K.KernelTable(num.kernel, self.h0, self.h_max)
        self.R = self.table.support * self.h_max
        n_lattice = K.lattice_neighbour_count(num.kernel, num.h0_over_dx)
        self.n_min = max(1, int(round(N_MIN_FRACTION * n_lattice)))
        n_f = len(scene.fluid)
        if n_f == 0:
            raise SolverError("the scene holds no fluid particle")
        # a periodic direction's ghosts: two end strips as wide as the domain across it
        ghost_h = 0.0
        if scene.periodic is not None:
            ghost_h = (scene.domain[3] - scene.domain[2]) if scene.periodic[0] == 0 else (scene.domain[1] - scene.domain[0])
        cap = image_capacity(list(scene.walls) + list(scene.circles), self.R, self.dx, num.image_capacity_factor,
                             ghost_h)
        self.state = st = ParticleState(n_f, cap)
        width = int(math.ceil(num.neighbour_capacity_factor * math.pi * (self.R / self.dx) ** 2)) + 8
        xmin, xmax, ymin, ymax = scene.domain
        m = self.R * 1.05
        self.bounds = (xmin - m, xmax + m, ymin - m, ymax + m)
        self.nbrs = NeighbourSearch(st, self.table, self.bounds, width, self.n_min, num.dynamic_h, self.V)
        self.bnd = Boundary(st, scene.walls, self.R, num.wall_velocity, self.rho, self.g,
                            scene.periodic, scene.circles, mirror_walls=num.wall_model == "mirror")
        self.nbrs.see_walls(self.bnd)
        # the scheme, fixed for the run (compile-time in the kernels)
        self.implicit = num.viscous == "implicit"
        self.incremental = num.projection == "incremental"
        self.p_corrected = num.pressure_gradient in ("corrected", "stabilised")
        self.p_stabilised = num.pressure_gradient == "stabilised"
        self.u_corrected = num.velocity_gradient == "corrected"
        self.repulsive = num.wall_model == "repulsive"
        self.clamp = num.negative_pressure == "clamp"
        self.blend = float(num.free_surface_blend)  # 0 keeps the paper's Dirichlet rows
        # repulsive-wall foil (eq. (20)): D = 5 g H (Monaghan 1994; H the fluid's height), r0 = dx / 2
        # (the fluid's first layer stands dx / 2 off a wall)
        H = float(np.ptp(scene.fluid[:, 1])) + self.dx
        self.repulsion = (5.0 * float(np.linalg.norm(self.g)) * H, 0.5 * self.dx)
        coarse = DEFLATION_CELLS * self.dx if num.preconditioner in ("deflated", "ssor_deflated", "auto") else 0.0
        self.cg_p = CG(st, self.nbrs, 1, coarse)
        # axisymmetric (method.md section 13): x = (r, z); particle i is a ring of volume 2 pi dx^2 r0_i,
        # r0_i its radius at the start (ring_r0, by particle id), and plane volume dx^2 r0_i / r_i (eq. (50))
        self.axi = bool(scene.axisymmetric)
        self.r_min = AXIS_R_MIN * self.dx
        self.ring_r0 = np.asarray(scene.fluid[:, 0], dtype=float).copy() if self.axi else np.ones(n_f)
        self.r0 = ti.field(float, shape=n_f if self.axi else 1)
        if self.axi:
            self.r0.from_numpy(self.ring_r0.astype(np_real()))
        self.cg_u = CG(st, self.nbrs, 2, coarse, row_diag=self.axi) if self.implicit else None
        self.policy = PreconditionerPolicy(num.preconditioner)
        self.acc = ti.Vector.field(2, float, shape=n_f)   # scratch: accelerations, shifts [m/s^2 | m]
        self.du = ti.Vector.field(2, float, shape=n_f)    # scratch: velocity increments [m/s]
        self.grad_f = ti.Matrix.field(2, 2, float, shape=n_f)  # eq. (16c)'s grad u, at image sources [1/s]
        self.img_c = ti.Vector.field(2, float, shape=max(1, cap))  # scratch: images' constant velocity parts
        self.p_old = ti.field(float, shape=st.n_total)  # p^n of every slot (incremental projection)
        self.max_u = ti.field(float, shape=())
        self.max_a = ti.field(float, shape=())
        self.max_mu = ti.field(float, shape=())
        self.bad = ti.field(ti.i32, shape=())
        st.load(scene.fluid, scene.velocity, scene.pressure)
        self.t = 0.0
        self.step_count = 0
        # the surface-wave bound (eq. (49)) holds where viscosity does not damp a wave of the
        # particle scale: nu_p below sqrt(g) (h_0 / pi)^(3/2)
        g_abs = float(np.linalg.norm(self.g))
        nu_c = math.sqrt(g_abs) * (self.h0 / math.pi) ** 1.5
        self.wave_dt = WAVE_FACTOR * math.sqrt(self.h0 / g_abs) if g_abs > 0 and self.mu_p / self.rho < nu_c else math.inf
        self.dt = self.initial_dt()
        self.last = None
        self.cg_shortfalls = {"pressure": 0, "viscous": 0}
        self.cg_iterations = {"pressure": 0, "viscous": 0}  # summed over the run's steps
        self.wall_corrections = 0  # particles put back by Boundary.keep_out (should stay 0)
        self.max_neighbours = 0    # the most neighbours a particle had (the table holds nbrs.width)
        self.dt_bounds = dict.fromkeys(DT_BOUNDS, 0)  # steps taken, by the bound that set their dt
        self.dt_bound = "fixed" if num.dt_fixed > 0 else "initial"  # ... of the next step
        self.timings = {k: 0.0 for k in STAGES}
        self._visc_kind = SSOR
        self._ppe_kind = None  # the PPE's preconditioner kind where its rows were built beside the viscous solve

    # ================================================================== the step
    def step(self) -> StepInfo:
        """One step n -> n+1: the stages of method.md section 6, in order."""
        dt, bound = self.dt, self.dt_bound
        marks = [time.perf_counter()]
        self.find_neighbours()                          # stage 0, at r^n
        marks.append(time.perf_counter())
        self.predict(dt)                                # stages 1-2: u* (26), mu_eff (5), the viscous system (27)
        visc_it, visc_res = self.viscous_solve(dt)      # stage 2: u** (29) or (27)
        marks.append(time.perf_counter())
        nfs = self.assemble_pressure(dt)                # stage 3: the PPE (30) from div u**
        marks.append(time.perf_counter())
        ppe_it, ppe_res = self.pressure_solve(nfs)      # stage 3: p^{n+1}
        marks.append(time.perf_counter())
        self.project_and_move(dt)                       # stages 3-4: u^{n+1} (31), r^{n+1} (32)
        self.shift_particles(dt)                        # stage 5: (43)
        self.keep_off_walls(dt)                         # stage 6: the safety net
        self.advance(dt, bound)                         # t^{n+1}, the next dt (section 8)
        marks.append(time.perf_counter())
        tm = {k: b - a for k, a, b in zip(STAGES, marks, marks[1:])}
        for k, v in tm.items():
            self.timings[k] += v
        self.cg_iterations["pressure"] += ppe_it
        self.cg_iterations["viscous"] += visc_it
        self.last = StepInfo(self.t, dt, self.step_count, ppe_it, ppe_res, visc_it, visc_res,
                             float(self.max_u[None]), int(self.state.n_img[None]), int(nfs), tm, bound)
        return self.last

    # ================================================================== the stages
    def find_neighbours(self):
        """Stage 0: the images of r^n, the neighbour table, smoothing-length levels (section 2),
        div r, the free surface and the gradient correction (eqs. (8)-(14))."""
        num = self.cfg.numerics
        if self.step_count % num.sort_every == 0:
            self._sort_fluid()
        self.bnd.set_time(self.t)
        if self.axi:
            self._plane_volumes()
        over = self.bnd.build()
        if over:
            raise SolverError(f"mirror-particle buffer full ({self.state.image_capacity} slots, {over} more "
                              f"needed) at t = {self.t:.4f} s; raise numerics.image_capacity_factor")
        outside, overflow = self.nbrs.build(num.free_surface_div_r, num.free_surface_blend)
        if outside:
            raise SolverError(f"{outside} particle(s) left the domain {self._fmt_bounds()} at t = {self.t:.4f} s"
                              f"{self._where_bad()}")
        self.max_neighbours = max(self.max_neighbours, int(self.nbrs.max_nn[None]))
        if overflow:
            speed = self.last.max_speed if self.last else 0.0
            raise SolverError(f"{overflow} particle(s) have more than {self.nbrs.width} neighbours at "
                              f"t = {self.t:.4f} s (max speed {speed:.3g} m/s); raise "
                              f"numerics.neighbour_capacity_factor, or, if the flow is diverging (particles "
                              f"piling up), shorten the time step")

    def predict(self, dt: float):
        """Stages 1-2 up to the viscous solve: u* and, implicit, the viscous system (one launch)."""
        if self.implicit:
            self._visc_kind = PRECONDITIONERS[self.policy.for_viscous(self.step_count)]
        omega = self.cfg.numerics.ssor_omega if self._visc_kind >= SSOR else 1.0
        self._predict(dt, float(self.g[0]), float(self.g[1]), self._image_shift(dt), *self.repulsion, omega)
        if self.implicit:
            self._visc_kind = self.cg_u.deflate(self._visc_kind)

    def viscous_solve(self, dt: float) -> tuple[int, float]:
        """Stage 2: u** (implicit: the CG on eq. (27), from u^n + dt a^{n-1}; explicit: eq. (29))."""
        if not self.implicit:
            self._explicit_viscous(dt)
            return 0, 0.0
        num = self.cfg.numerics
        if self._visc_kind == SSOR:
            it, res = self._ssor_beside_ppe_rows(num.visc_tol)
        else:
            it, res = self.cg_u.iterate(self._visc_kind, num.visc_tol, VISC_MAX_ITER)
        if self._visc_kind == SSOR_DEFLATED and self.policy.stalled(res, num.visc_tol):
            # the coarse correction can stall (the L-box's first steps): the same system again
            # with SSOR (the same compaction) from the same initial guess
            self.policy.fell_back(self.step_count)
            self._visc_guess(dt)
            it2, res = self.cg_u.iterate(SSOR, num.visc_tol, VISC_MAX_ITER)
            it += it2
            self.cg_u.coarse = 0
        self._check_cg("viscous", it, res, num.visc_tol, VISC_MAX_ITER)
        self.policy.viscous_solved(self.step_count, it, self.cg_u.coarse > 0)
        return it, res

    def _ssor_beside_ppe_rows(self, tol: float) -> tuple[int, float]:
        """The serial SSOR viscous solve on one thread while a second builds the PPE's rows,
        compacts them and sets up their coarse space (none of which depends on u**): the same
        arithmetic as in turn. Where the solve is deflated (its kernels parallel), stage 3 builds
        the rows itself."""
        num = self.cfg.numerics
        kind = PRECONDITIONERS[self.policy.for_ppe(closed=False)]  # (a closed domain: not deflated, below)
        omega = num.ssor_omega if kind >= SSOR else 1.0
        self._overlapped(tol, VISC_MAX_ITER, omega, int(kind >= DEFLATED))
        self._ppe_kind = self.cg_p.deflate(kind, int(self.cg_p.coarse_k[None]))
        return int(self.cg_u.it_f[None]), float(self.cg_u.residual[None])

    def assemble_pressure(self, dt: float) -> int:
        """Stage 3: u**, its images and the PPE (eq. (30)); returns the free-surface count (0: a
        closed domain, whose right-hand side loses its mean)."""
        rows = self._ppe_kind is None  # not built beside the viscous solve
        nfs = int(self._velocity_ppe(dt, self._image_shift(dt), int(rows)))
        if nfs == 0:
            self._project_mean()
        return nfs

    def pressure_solve(self, nfs: int) -> tuple[int, float]:
        """Stage 3: the PPE's CG, warm-started from p^n."""
        num = self.cfg.numerics
        kind, self._ppe_kind = self._ppe_kind, None
        if kind is None:
            kind = self.cg_p.prepare(0.0, False, self.policy.for_ppe(closed=nfs == 0), num.ssor_omega)
        it, res = self.cg_p.iterate(kind, num.ppe_tol, num.ppe_max_iter)
        if self.cg_p.coarse > 0 and self._broke_down(res, num.ppe_tol):
            # the deflated CG can break down (the 6 mm slump flow of 95 Pa / 34 Pa s squeezing
            # through the cone's gap went to NaN at its 11th step): where the run would stop
            # (_check_cg), the same rows with SSOR from p^n
            self.policy.ppe_fell_back()
            self._ppe_guess()
            it2, res = self.cg_p.iterate(self.cg_p.prepare(0.0, False, "ssor", num.ssor_omega), num.ppe_tol,
                                         num.ppe_max_iter)
            it += it2
        self.policy.ppe_solved(it, self.cg_p.coarse > 0)
        self._check_cg("pressure", it, res, num.ppe_tol, num.ppe_max_iter)
        return it, res

    def project_and_move(self, dt: float):
        """Stages 3-4: p^{n+1}, u^{n+1} = u** - dt grad p / rho (eq. (31)), r^{n+1} (eq. (32))."""
        self._finish(dt)

    def shift_particles(self, dt: float):
        """Stage 5: Fickian shifting (eq. (43)), with numerics.shifting = fickian."""
        num = self.cfg.numerics
        if num.shifting == "fickian":
            self.bnd.images_velocity(0.0)
            self._shift(dt, SHIFT_A, SHIFT_MAX * self.dx, min(1.95, num.free_surface_div_r + 0.3),
                        float(self.max_u[None]))

    def keep_off_walls(self, dt: float):
        """Stage 6: particles that crossed a wall or bar (or came closer than
        numerics.wall_min_distance) are put back (section 5.5); periodic ends wrap."""
        if self.scene.walls or self.scene.circles:
            self.bnd.set_time(self.t + dt)
            self.wall_corrections += self.bnd.keep_out(self.t, self.t + dt,
                                                       self.cfg.numerics.wall_min_distance * self.dx)
        if self.scene.periodic is not None:
            self.bnd.wrap()

    def advance(self, dt: float, bound: str):
        """The step is taken: t^{n+1}, and the next dt (section 8). A non-finite velocity or a
        collapsed dt stops the run."""
        num = self.cfg.numerics
        if self.bad[None]:
            raise SolverError(f"{self.bad[None]} particle(s) have a NaN or infinite velocity at "
                              f"t = {self.t + dt:.4f} s (the step diverged){self._where_bad()}")
        self.t += dt
        self.step_count += 1
        self.dt_bounds[bound] += 1
        max_u = float(self.max_u[None])
        self.dt = self.next_dt(dt, max_u, float(self.max_a[None]), float(self.max_mu[None]))
        if self.dt < num.dt_min:
            raise SolverError(f"time step collapsed to {self.dt:.3e} s (< numerics.dt_min = {num.dt_min:g} s) "
                              f"at t = {self.t:.4f} s; max speed {max_u:.3g} m/s")

    def _image_shift(self, dt: float) -> float:
        """The body-force increment the images share (Boundary.images_velocity): dt for the
        paper's projection, whose u* carries the whole dt g; 0 for the incremental one."""
        return 0.0 if self.incremental else dt

    @staticmethod
    def _broke_down(res: float, tol: float) -> bool:
        """A CG result further than 100x off its tolerance (the f32 floor), or not finite."""
        return not (math.isfinite(res) and res <= 100.0 * tol)

    def _check_cg(self, what: str, it: int, res: float, tol: float, max_iter: int):
        """A CG that stops short of its tolerance but within 100x of it (the f32 floor) is counted
        and the run goes on; one that broke down stops the run."""
        if res <= tol:
            return
        if not self._broke_down(res, tol):
            self.cg_shortfalls[what] += 1
            return
        raise SolverError(f"{what} CG did not converge at t = {self.t:.4f} s: relative residual {res:.2e} "
                          f"after {it} iterations (tolerance {tol:g})")

    # ================================================================== kernels: stages 1-2
    @ti.kernel
    def _predict(self, dt: float, gx: float, gy: float, shift: float, D: float, r0: float, omega: float):
        """Stages 1-2 in one launch, each part a top-level loop. Implicit: mu_eff from u^n (eq.
        (5), lagged: from u* it would see the whole increment dt g as shear against a no-slip
        wall). Incremental: grad p^n / rho (eq. (26)). Then u*, the repulsive walls' force (the
        foil), the images' velocity; explicit (the paper): mu_eff and tau from u*. Implicit: the
        viscous system (eq. (27); axisymmetric (53), whose diagonal is all in the rows' e_i) and its compaction."""
        if ti.static(self.implicit):
            self.bnd.images_velocity_f(0.0)
            self._viscosity_f()
        if ti.static(self.incremental):
            self.bnd.images_pressure_f()
            self._pressure_accel_f(0.0)
        self._body_force_f(dt, gx, gy)
        if ti.static(self.repulsive):
            self.bnd.repulse_f(dt, D, r0)
        self.bnd.images_velocity_f(shift)
        if ti.static(not self.implicit):
            self._viscosity_f()
        self.bnd.images_copy_scalars_f()
        if ti.static(self.implicit):
            self._assemble_viscous_f(dt, shift)
            self.cg_u.op.compact_f(ti.static(0.0 if self.axi else 1.0), True, omega)

    @ti.func
    def _body_force_f(self, dt, gx, gy):
        """u* = u^n + dt g, or u^n + dt (g - grad p^n / rho) (incremental; eq. (26))."""
        for i in range(self.state.n_fluid):
            self.state.x_old[i] = self.state.x[i]
            self.state.u_old[i] = self.state.u[i]
            a = ti.Vector([gx, gy])
            if ti.static(self.incremental):
                a -= self.acc[i]
            self.state.u[i] += dt * a

    @ti.func
    def grad_u(self, i):
        """sum_j V u_ji (x) gW_ij (eq. (21))."""
        L = ti.Matrix.zero(float, 2, 2)
        for k in range(self.nbrs.nn[i]):
            j = self.nbrs.nbr[i, k]
            L -= self.V * (self.state.u[i] - self.state.u[j]).outer_product(self.nbrs.gw[i, k])
        return L

    @ti.kernel
    def compute_viscosity(self):
        """gammadot and mu_eff of the current velocity (eqs. (4)-(5))."""
        self._viscosity_f()

    @ti.func
    def _viscosity_f(self):
        """gammadot (eq. (4); axisymmetric with the hoop rate, eq. (54)) and mu_eff (eq. (5)) from
        the current velocity; tau for the explicit step. Corrected (numerics.velocity_gradient): grad u times L_i^T (eq. (21)), exact for a
        linear field where the kernel is cut."""
        for i in range(self.state.n_fluid):
            L = self.grad_u(i)
            if ti.static(self.u_corrected):
                L = L @ self.nbrs.Lc[i].transpose()
            gd = shear_rate(L)
            if ti.static(self.axi):  # D_thetatheta = u_r / r (eq. (54))
                hoop = self.state.u[i][0] / self._rad(i)
                gd = ti.sqrt(gd * gd + 2.0 * hoop * hoop)
            mu = cross(gd, self.mu_p, self.tau_y, self.mu0, self.n_cross)
            self.state.gammadot[i] = gd
            self.state.mu[i] = mu
            self.state.tau[i] = mu * (L + L.transpose())

    @ti.kernel
    def _explicit_viscous(self, dt: float):
        """u** = u* + dt (1/rho) div tau (eq. (29), the paper's symmetric form)."""
        c = self.mass / (self.rho * self.rho)
        for i in range(self.state.n_fluid):
            a = ti.Vector([0.0, 0.0])
            for k in range(self.nbrs.nn[i]):
                j = self.nbrs.nbr[i, k]
                a += c * (self.state.tau[i] + self.state.tau[j]) @ self.nbrs.gw[i, k]
            self.acc[i] = a
        for i in range(self.state.n_fluid):
            self.state.u[i] += dt * self.acc[i]

    @ti.kernel
    def assemble_viscous(self, dt: float):
        """The viscous system (eq. (27)) from the current mu_eff (for tests and diagnostics)."""
        self._assemble_viscous_f(dt, 0.0)

    @ti.func
    def _assemble_viscous_f(self, dt, shift):
        """w_ik = -2 dt m mu_ik F_ik / rho^2, mu_ik the pair's harmonic mean (eq. (24b)); b_i = u*_i + sum_k w_ik (constant part of u_k)
        (eq. (27)); axisymmetric: the rows of eq. (53). Initial guess x = u^n + dt a^{n-1}: the velocity the last step's acceleration
        predicts. At mu_0 the system is stiff (dt mu_0 / (rho h^2) ~ 1e5) and u** is close to
        u^{n+1}, not to u* (which carries the whole dt (g - grad p / rho) the viscous stress
        cancels); the prediction halves the CG iterations of a creeping flow."""
        c = -dt * self.mass / (self.rho * self.rho)
        nf = self.state.n_fluid
        op = self.cg_u.op
        ti.loop_config(serialize=True)  # a few hundred images: the thread pool's wake-up costs more
        for j in range(nf, nf + self.state.n_img[None]):
            # an image's constant part (a loop of its own: the 2x2 product inside the branch of the
            # neighbour loop below made that loop several times slower)
            gs = shift * self.state.gn[j]
            self.img_c[j - nf] = self.state.beta[j] + gs - self.state.A[j] @ gs
        for i in range(nf):
            b = self.state.u[i]
            phi = 1.0
            ri = 1.0
            if ti.static(self.axi):  # row i times phi_i = V_i r_i / dx^2 (eq. (53))
                ri = self._rad(i)
                phi = self.state.vol[i] * ri
                b *= phi
                op.e[i] = ti.Vector([phi * (1.0 + dt * self.state.mu[i] / (self.rho * ri * ri)), phi])
            for k in range(self.nbrs.nn[i]):
                j = self.nbrs.nbr[i, k]
                w = 0.0
                mu_ij = pair_viscosity(self.state.mu[i], self.state.mu[j])
                if ti.static(self.axi):
                    w = c * self.state.vol[i] * (ri + self._rad(j)) * mu_ij * self.nbrs.F[i, k]
                else:
                    w = c * 2.0 * mu_ij * self.nbrs.F[i, k]
                op.w[i, k] = w
                if j >= nf:
                    b += w * self.img_c[j - nf]
            self.cg_u.b[i] = b
            self.cg_u.x[i] = self._visc_guess_f(i, dt)
            op.fixed[i] = 0

    @ti.func
    def _visc_guess_f(self, i, dt):
        """The viscous solve's initial guess for particle i, u^n + dt a^{n-1}."""
        return self.state.u_old[i] + dt * self.state.a_last[i]

    @ti.kernel
    def _visc_guess(self, dt: float):
        """The viscous solve's initial guess again (a deflated solve that stalled is redone from it)."""
        for i in range(self.state.n_fluid):
            self.cg_u.x[i] = self._visc_guess_f(i, dt)

    # ================================================================== kernels: stage 3
    @ti.kernel
    def _overlapped(self, tol: float, max_iter: ti.i32, omega: float, deflate: ti.i32):
        """Iterations 0 and 512 of a 1024-loop run on the two threads of Taichi's CPU pool (its
        range-for hands out at least 512 iterations per task; with one thread they run in turn):
        the viscous SSOR solve on one, the PPE's rows, their compaction and coarse space on the
        other (method.md section 7.6). The two write disjoint fields."""
        for b in range(1024):
            if b == 0:
                self.cg_u.it_f[None] = self.cg_u._ssor(tol, max_iter)
            elif b == 512:
                nfs = self._ppe_rows_f()
                self.cg_p.op.compact_f(0.0, False, omega)
                K = 0
                if ti.static(self.cg_p.has_coarse):
                    if deflate and nfs > 0:  # (a run-time flag: one instance, it holds the whole SSOR solve)
                        K = self.cg_p.defl.prepare_f(self.cg_p.defl.edge)
                self.cg_p.coarse_k[None] = K

    @ti.kernel
    def _velocity_ppe(self, dt: float, shift: float, rows: ti.template()) -> ti.i32:
        """u** (implicit: the viscous solution), the images' velocity and the PPE (with ``rows``
        its rows too) in one launch; returns the free-surface count."""
        if ti.static(self.implicit):
            for i in range(self.state.n_fluid):
                self.state.u[i] = self.cg_u.x[i]
        self._image_sources_gradient_f()
        self.bnd.images_velocity_div_f(shift, self.grad_f)
        return self._assemble_ppe_f(dt, rows)

    @ti.func
    def _image_sources_gradient_f(self):
        """grad u of each image's source from its fluid neighbours only (eq. (16c)), exact for a
        linear field: B_i = S_i M_i^-1, S_i = sum_j V (u_j - u_i) (x) gW_ij, M_i = sum_j V (r_j - r_i)
        (x) gW_ij (the identity where the support is full, about half of it on a wall); 0 where M_i
        is near singular (det M_i < 0.1 (tr M_i / 2)^2: too few neighbours on too few sides). Only
        the sources are computed (a source with two images is written twice, with the same value)."""
        for k in range(self.state.n_fluid, self.state.n_fluid + self.state.n_img[None]):
            i = self.state.src[k]
            S = ti.Matrix.zero(float, 2, 2)
            M = ti.Matrix.zero(float, 2, 2)
            ui, xi = self.state.u[i], self.state.x[i]
            for m in range(self.nbrs.nn[i]):
                j = self.nbrs.nbr[i, m]
                if j < self.state.n_fluid:
                    g = self.nbrs.gw[i, m]
                    S += self.V * (self.state.u[j] - ui).outer_product(g)
                    M += self.V * (self.state.x[j] - xi).outer_product(g)
            B = ti.Matrix.zero(float, 2, 2)
            tr = 0.5 * (M[0, 0] + M[1, 1])
            if tr > 0.0 and M.determinant() > 0.1 * tr * tr:
                B = S @ M.inverse()
            self.grad_f[i] = B

    @ti.kernel
    def assemble_ppe(self, dt: float) -> ti.i32:
        """The PPE (eq. (30)) from the current velocity; returns the free-surface count (for
        tests and diagnostics)."""
        return self._assemble_ppe_f(dt, True)

    @ti.func
    def _ppe_rows_f(self):
        """The PPE's rows: weights, Dirichlet flags and diagonal shifts (they depend on r^n
        only); returns the free-surface count."""
        c = -2.0 * self.mass / (self.rho * self.rho)
        nfs = 0
        for i in range(self.state.n_fluid):
            nfs += self._ppe_row(i, c)
        return nfs

    @ti.func
    def _ppe_row(self, i, c):
        """Row i of the PPE: w_ik = c F_ik (eq. (25); axisymmetric (52)), its Dirichlet flag and
        diagonal shift (eq. (14)); returns the flag."""
        op = self.cg_p.op
        ws = 0.0
        for k in range(self.nbrs.nn[i]):
            w = self._ppe_w(i, k, c)
            op.w[i, k] = w
            ws += w
        f, sh = self._blend_row(i, ws)
        op.fixed[i] = f
        op.shift[i] = sh
        return f

    @ti.func
    def _ppe_w(self, i, k, c):
        """w_ik of the PPE: c F_ik (eq. (25)); axisymmetric c F_ik V_i (r_i + r_k) / (2 dx^2) (eq. (52)),
        symmetric in i and k (F_ik carries V_k)."""
        w = c * self.nbrs.F[i, k]
        if ti.static(self.axi):
            w *= 0.5 * self.state.vol[i] * (self._rad(i) + self._rad(self.nbrs.nbr[i, k]))
        return w

    @ti.func
    def _rad(self, j):
        """The radius of slot j in the 1/r terms: its source's, at least AXIS_R_MIN dx (images
        take their source's radius: the axis mirror's is the same, and the rows stay symmetric)."""
        return ti.max(self.state.x[self.state.src[j]][0], self.r_min)

    @ti.kernel
    def _plane_volumes(self):
        """Axisymmetric: V_i / dx^2 = r0_i / r_i (eq. (50)), at r^n, before the images copy it."""
        for i in range(self.state.n_fluid):
            self.state.vol[i] = self.r0[self.state.pid[i]] / self._rad(i)

    @ti.func
    def _assemble_ppe_f(self, dt, rows: ti.template()):
        """Shao-Lo Laplacian (eq. (25)): (A p)_i = sum_k w_ik (p_i - p_k), w_ik = -2 m F_ik / rho^2
        >= 0, images p_k = p_src + cp_k. Solves A p^{n+1} = -div u**/dt (+ A p^n, incremental):
        b_i = -div u**_i / dt + sum_k w_ik cp_k (+ (A p^n)_i) (eq. (30)); x = p^n (warm start)."""
        c = -2.0 * self.mass / (self.rho * self.rho)
        nfs = 0
        for i in range(self.state.n_fluid):
            if ti.static(rows):
                self._ppe_row(i, c)
            div = 0.0
            b = 0.0
            for k in range(self.nbrs.nn[i]):
                j = self.nbrs.nbr[i, k]
                w = self._ppe_w(i, k, c)
                if ti.static(self.axi):  # the flux form of (1/r) div (r u), r signed (eq. (51))
                    div -= self.V * (self.state.x[i][0] * self.state.u[i]
                                     - self.state.x[j][0] * self.state.u[j]).dot(self.nbrs.gw[i, k])
                else:
                    div -= self.V * (self.state.u[i] - self.state.u[j]).dot(self.nbrs.gw[i, k])
                if j >= self.state.n_fluid:
                    b += w * self.state.cp[j]
                if ti.static(self.incremental):
                    b += w * (self.state.p[i] - self.state.p[j])
            if ti.static(self.axi):  # the row times V_i r_i / dx^2 (eq. (52))
                div *= self.state.vol[i]
            self.cg_p.b[i] = ti.Vector([-div / dt + b])
            self.cg_p.x[i] = ti.Vector([self.state.p[i]])
            nfs += self.cg_p.op.fixed[i]
        return nfs

    @ti.func
    def _blend_row(self, i, ws):
        """(Dirichlet, diagonal shift) of PPE row i, ws its sum of weights (eq. (14)). The paper:
        Dirichlet (p = 0) on a flagged particle. With numerics.free_surface_blend, the row of a
        particle with surface weight theta is sum_k w_ik (p_i - p_k) + theta / (1 - theta) ws p_i
        = b_i: interior at theta = 0, p_i -> 0 as theta -> 1 (Dirichlet from 0.999), symmetric
        positive definite in between."""
        f = self.state.fs[i]
        sh = 0.0
        if ti.static(self.blend > 0):
            th = self.nbrs.theta[i]
            f = 0
            if th >= 0.999:
                f = 1
            elif th > 0.0:
                sh = th / (1.0 - th) * ws
        return f, sh

    @ti.kernel
    def _ppe_guess(self):
        """The PPE's initial guess again, p^n (a deflated solve that broke down is redone from it)."""
        for i in range(self.state.n_fluid):
            self.cg_p.x[i] = ti.Vector([self.state.p[i]])

    @ti.kernel
    def _project_mean(self):
        """Closed domain (no Dirichlet row): remove the mean of b so that A x = b is consistent."""
        s = 0.0
        ti.loop_config(serialize=True)  # fixed order: runs are reproducible
        for i in range(self.state.n_fluid):
            s += self.cg_p.b[i][0]
        m = s / self.state.n_fluid
        for i in range(self.state.n_fluid):
            self.cg_p.b[i][0] -= m

    # ================================================================== kernels: stages 3-5
    @ti.kernel
    def _finish(self, dt: float):
        """p^{n+1} from the PPE (clamped at 0 with numerics.negative_pressure = clamp), the
        images' pressure, grad p / rho, u^{n+1} = u** - dt grad p / rho (eq. (31); incremental: of
        p^{n+1} - p^n), r^{n+1} (eq. (32)). Each a top-level loop, in that order."""
        for i in range(self.state.n_fluid + self.state.n_img[None]):
            self.p_old[i] = self.state.p[i]
        for i in range(self.state.n_fluid):
            p = self.cg_p.x[i][0]
            if ti.static(self.clamp):
                p = ti.max(p, 0.0)
            self.state.p[i] = p
        self.bnd.images_pressure_f()
        self._pressure_accel_f(ti.static(1.0 if self.incremental else 0.0))
        for i in range(self.state.n_fluid):
            self.state.u[i] -= dt * self.acc[i]
        self._move_f(dt)

    def wall_traction(self) -> np.ndarray:
        """The force [N per m of depth] the walls' images exert on each fluid particle through the
        viscous operator (eq. (27)), m sum_{k image} 2 m mu_ik F_ik (u_i - u_k) / rho^2, with the
        images' velocity from the current u (method.md eq. (46b)): a no-slip floor's shear on the
        layer above it. Plane sections (the axisymmetric rows are weighted by eq. (53))."""
        if self.axi:
            raise NotImplementedError("wall_traction: plane sections only")
        out = np.zeros((self.state.n_fluid, 2), dtype=np_real())
        self._wall_traction(out)
        return out

    @ti.kernel
    def _wall_traction(self, out: ti.types.ndarray()):
        self.bnd.images_velocity_f(0.0)
        c = 2.0 * self.mass * self.mass / (self.rho * self.rho)
        nf = self.state.n_fluid
        for i in range(nf):
            f = ti.Vector([0.0, 0.0])
            for k in range(self.nbrs.nn[i]):
                j = self.nbrs.nbr[i, k]
                if j >= nf:
                    mu_ij = pair_viscosity(self.state.mu[i], self.state.mu[j])
                    f += c * mu_ij * self.nbrs.F[i, k] * (self.state.u[i] - self.state.u[j])
            out[i, 0] = f[0]
            out[i, 1] = f[1]

    @ti.kernel
    def pressure_acceleration(self):
        """acc = grad p / rho of the current pressure, eq. (22) or (22b) (for tests and diagnostics)."""
        self._pressure_accel_f(0.0)

    @ti.func
    def _pressure_accel_f(self, inc):
        """acc_i = (grad q / rho)_i for q = p - inc p_old, either corrected (eq. (22)):
        (1/rho) L_i sum_k V (q_k - q_i) gW_ik, exact for linear q (Bonet & Lok 1999), or
        symmetric (the paper, eq. (22)): sum_k m (q_i + q_k) / rho^2 gW_ik, or stabilised (the
        default, eq. (22b)): the corrected gradient plus (2/rho) (sum_k V gW_ik) (q_i - qbar_i),
        qbar_i the value at x_i of the local linear fit (weights -r_ik . gW_ik), zero for a linear q."""
        c = self.mass / (self.rho * self.rho)
        for i in range(self.state.n_fluid):
            gp = ti.Vector([0.0, 0.0])
            qi = self.state.p[i] - inc * self.p_old[i]
            xi = self.state.x[i]
            sg = ti.Vector([0.0, 0.0])
            so = 0.0
            soq = 0.0
            sor = ti.Vector([0.0, 0.0])
            for k in range(self.nbrs.nn[i]):
                j = self.nbrs.nbr[i, k]
                qj = self.state.p[j] - inc * self.p_old[j]
                g = self.nbrs.gw[i, k]
                if ti.static(self.p_corrected):
                    gp += (self.V / self.rho) * (qj - qi) * g
                else:
                    gp += c * (qi + qj) * g
                if ti.static(self.p_stabilised):
                    rij = xi - self.state.x[j]
                    om = -rij.dot(g)
                    sg += self.V * g
                    so += om
                    soq += om * (qj - qi)
                    sor += om * rij
            if ti.static(self.p_corrected):
                gp = self.nbrs.Lc[i] @ gp
            if ti.static(self.p_stabilised):
                if so > 0.0:
                    d = -(soq + self.rho * sor.dot(gp)) / so  # q_i - qbar_i
                    gp += (2.0 / self.rho) * d * sg
            self.acc[i] = gp

    @ti.func
    def _move_f(self, dt):
        """r^{n+1} = r^n + dt (u^n + u^{n+1}) / 2 (eq. (32)); a^n and the step's extremes."""
        self.max_u[None] = 0.0
        self.max_a[None] = 0.0
        self.max_mu[None] = 0.0
        self.bad[None] = 0
        for i in range(self.state.n_fluid):
            u = self.state.u[i]
            self.state.x[i] = self.state.x_old[i] + dt * (0.5 * (self.state.u_old[i] + u))
            s = u.norm()
            du = (u - self.state.u_old[i]) / dt
            self.state.a_last[i] = du
            a = du.norm()
            if not (s < 1e30 and a < 1e30):  # catches NaN and Inf
                ti.atomic_add(self.bad[None], 1)
            ti.atomic_max(self.max_u[None], s)
            ti.atomic_max(self.max_a[None], a)
            ti.atomic_max(self.max_mu[None], self.state.mu[i])

    @ti.kernel
    def _shift(self, dt: float, A: float, max_shift: float, near_surface: float, u_ref: float):
        """Fickian particle shifting with the close-pair push (eq. (43)): dr_i = -D grad C_i +
        B U dt sum_{r_ik < r_c} (1 - r_ik / r_c) r_ik / r_ik, D = A h U dt, grad C_i = sum_k V gW_ik,
        U the largest speed of the step (shifting also where the flow stagnates), the Fickian part
        tangential only near the free surface (div r below ``near_surface``), at most max_shift;
        u_i is carried to the shifted position, u_i += (dr . grad) u_i. grad W vanishes as r -> 0,
        so the Fickian part leaves a clump of near-coincident particles together; the push, over
        the neighbours (images included) closer than r_c = SHIFT_CLOSE dx, separates it."""
        for i in range(self.state.n_fluid):
            gc = ti.Vector([0.0, 0.0])
            sep = ti.Vector([0.0, 0.0])
            rc = SHIFT_CLOSE * self.dx
            for k in range(self.nbrs.nn[i]):
                gc += self.V * self.nbrs.gw[i, k]
                rij = self.state.x[i] - self.state.x[self.nbrs.nbr[i, k]]
                r = rij.norm()
                if r < rc and r > 0.0:
                    sep += (1.0 - r / rc) / r * rij
            h = self.table.h_tab[self.state.lev[i]]
            dr = -A * h * u_ref * dt * gc
            if self.state.div_r[i] < near_surface:
                n = gc.normalized(1e-12)
                dr -= dr.dot(n) * n
            dr += SHIFT_B * u_ref * dt * sep
            ln = dr.norm()
            if ln > max_shift:
                dr *= max_shift / ln
            self.acc[i] = dr
        for i in range(self.state.n_fluid):
            self.du[i] = self.grad_u(i) @ self.acc[i]
            self.state.x[i] += self.acc[i]
        for i in range(self.state.n_fluid):
            self.state.u[i] += self.du[i]

    # ================================================================== time-step control
    def initial_dt(self) -> float:
        num = self.cfg.numerics
        if num.dt_fixed > 0:
            return num.dt_fixed
        g = float(np.linalg.norm(self.g))
        dt = num.dt_max
        if g > 0:
            dt = min(dt, num.force_factor * math.sqrt(self.h0 / g))
        if not self.implicit:
            dt = min(dt, self.viscous_bound(max(self.mu0 if self.tau_y > 0 else self.mu_p, self.mu_p)))
        return min(dt, self.wave_dt)

    def viscous_bound(self, mu_max: float) -> float:
        """The explicit viscous step's bound dt <= f rho h_0^2 / mu_max (eq. (42))."""
        return self.cfg.numerics.viscous_dt_factor * self.rho * self.h0**2 / mu_max

    def next_dt(self, dt: float, max_u: float, max_a: float, max_mu: float) -> float:
        """The next step's dt: the least of the bounds of section 8; which one it was goes to
        ``dt_bound``."""
        num = self.cfg.numerics
        if num.dt_fixed > 0:
            self.dt_bound = "fixed"
            return num.dt_fixed
        h = self.h0
        # a moving wall limits the step through the CFL condition while it touches the fluid (has
        # images); a wall clear of it (a lifted cone) only may not move more than R/2 in a step
        cand = {"dt_max": num.dt_max, "growth": dt * DT_GROWTH}
        wall_u = 0.0
        for w, touching in zip(self.scene.walls, self.bnd.walls_in_contact()):
            speed = float(np.linalg.norm(w.velocity_at(self.t)))
            if touching:
                wall_u = max(wall_u, speed)
            elif speed > 0:
                cand["wall_clear"] = min(cand.get("wall_clear", math.inf), 0.5 * self.R / speed)
        u = max(max_u, wall_u)
        if u > 0:
            cand["cfl" if max_u >= wall_u else "cfl_wall"] = num.cfl * h / u  # eq. (40)
        a = max_a if num.force_bound == "net" else max(max_a, float(np.linalg.norm(self.g)))
        if a > 0:
            cand["force"] = num.force_factor * math.sqrt(h / a)
        if not self.implicit and max_mu > 0:
            cand["viscous"] = self.viscous_bound(max_mu)
        if self.wave_dt < math.inf:
            cand["surface_wave"] = self.wave_dt
        self.dt_bound = min(cand, key=cand.get)  # the first of equals: dt_max, then growth, ...
        return cand[self.dt_bound]

    # ================================================================== helpers
    def _where_bad(self) -> str:
        """Where the first particle with a non-finite velocity, or outside the domain, started its step."""
        nf = self.state.n_fluid
        x0, u = self.state.x_old.to_numpy(), self.state.u.to_numpy()[:nf]
        x = self.state.x.to_numpy()[:nf]
        b = self.bounds
        bad = ~np.isfinite(u).all(axis=1) | ~np.isfinite(x).all(axis=1)
        bad |= (x[:, 0] < b[0]) | (x[:, 0] > b[1]) | (x[:, 1] < b[2]) | (x[:, 1] > b[3])
        idx = np.flatnonzero(bad)
        if idx.size == 0:
            return ""
        p = x0[idx[0]]
        return f"; the first of them was at x = {p[0]:.4f} m, y = {p[1]:.4f} m"

    def _fmt_bounds(self):
        b = self.bounds
        return f"x in [{b[0]:.3f}, {b[1]:.3f}] m, y in [{b[2]:.3f}, {b[3]:.3f}] m"

    def _sort_fluid(self):
        """Reorder fluid particles by cell and 4x4 sub-cell: neighbours close in memory."""
        x = self.state.x.to_numpy()[: self.state.n_fluid]
        c = self.nbrs.cell / 4.0
        ix = np.floor((x[:, 0] - self.bounds[0]) / c).astype(np.int64)
        iy = np.floor((x[:, 1] - self.bounds[2]) / c).astype(np.int64)
        cx, sx, cy, sy = ix // 4, ix % 4, iy // 4, iy % 4
        key = ((cy * self.nbrs.nx + cx) * 16 + sy * 4 + sx)
        order = np.argsort(key, kind="stable")
        self.state.permute_fluid(order)

    # ================================================================== what the run reads and keeps
    def describe(self) -> dict:
        return {"fluid_particles": self.state.n_fluid, "image_capacity": self.state.image_capacity,
                "neighbour_width": self.nbrs.width, "n_min": self.n_min, "h0": self.h0, "h_max": self.h_max,
                "support_radius": self.R, "cells": [self.nbrs.nx, self.nbrs.ny], "mu0": self.mu0,
                "mass": self.mass, "walls": len(self.scene.walls),
                "explicit_viscous_dt_bound": self.viscous_bound(self.mu0 if self.tau_y > 0 else self.mu_p)}

    def snapshot(self) -> dict:
        s = self.state.export()
        return {k: s[k] for k in ("x", "u", "p", "gammadot", "mu", "tau", "fs", "lev", "pid")}

    def stats(self) -> dict:
        """The run's solver counters, for the summary."""
        n = max(1, self.step_count)
        return {"steps": self.step_count, "particles": self.state.n_fluid,
                "mirror_particles_last_step": self.last.n_images if self.last else 0,
                "us_per_particle_step": 1e6 * sum(self.timings.values()) / (n * self.state.n_fluid),
                "stage_seconds": dict(self.timings), "cg_shortfalls": dict(self.cg_shortfalls),
                "cg_iterations_per_step": {k: v / n for k, v in self.cg_iterations.items()},
                "wall_corrections": self.wall_corrections, "max_neighbours": self.max_neighbours,
                "viscous_deflation_fallbacks": self.policy.fallbacks,
                "ppe_deflation_fallbacks": self.policy.ppe_fallbacks,
                "steps_by_dt_bound": {k: v for k, v in self.dt_bounds.items() if v}}

    def counters(self) -> dict:
        """Everything besides the particle fields that a resumed run needs to repeat an
        uninterrupted one (the checkpoint's solver part)."""
        return {"t": self.t, "step": self.step_count, "dt": self.dt, "dt_bound": self.dt_bound,
                "timings": dict(self.timings), "cg_shortfalls": dict(self.cg_shortfalls),
                "cg_iterations": dict(self.cg_iterations), "wall_corrections": self.wall_corrections,
                "max_neighbours": self.max_neighbours,
                "dt_bounds": dict(self.dt_bounds), "policy": self.policy.state()}

    def restore_counters(self, c: dict):
        """The inverse of :meth:`counters`."""
        self.t, self.step_count, self.dt = float(c["t"]), int(c["step"]), float(c["dt"])
        self.dt_bound = c["dt_bound"]
        self.timings.update(c["timings"])
        self.cg_shortfalls.update(c["cg_shortfalls"])
        self.cg_iterations.update(c["cg_iterations"])
        self.wall_corrections = int(c["wall_corrections"])
        self.max_neighbours = int(c.get("max_neighbours", 0))
        self.dt_bounds.update(c["dt_bounds"])
        self.policy.restore(c["policy"])
        self.bnd.set_time(self.t)
