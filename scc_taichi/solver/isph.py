"""Incompressible SPH with the paper's three-step projection (METHOD.md sections 4-6).

One step n -> n+1, as :meth:`ISPH.step` reads top to bottom:

0. images (mirrors, ghosts) from r^n; cell sort; smoothing-length levels; neighbour table;
   free surface (div r < threshold).
1. body force:      u*  = u^n + dt g                    (paper, non-incremental)
                    u*  = u^n + dt (g - grad p^n / rho)  (incremental, default: Goda 1979)
2. viscous stress:  gammadot and mu_eff (Cross) from u* (explicit) or u^n (implicit, lagged);
   implicit (default): (I - dt (1/rho) div(mu grad)) u** = u*  (Morris Laplacian, CG from the
                       guess u^n + dt a^{n-1})
   explicit (paper):   u** = u* + dt (1/rho) div tau,  tau = mu_eff (grad u + grad u^T)
3. pressure:        div((1/rho) grad p) = div u** / dt  (Shao-Lo Laplacian, PCG, p = 0 on the
   free surface, warm start from p^n);  u^{n+1} = u** - dt (1/rho) grad p
   (incremental: the same for p^{n+1} - p^n, so that p^{n+1} still satisfies p = 0 on the surface)
4. position:        r^{n+1} = r^n + dt (u^n + u^{n+1}) / 2   (or r^n + dt u^{n+1})

The operators of steps 2-3 are evaluated on the configuration r^n, whose neighbour table is
built once per step (Lind et al. 2012 do the same); METHOD.md's r* variant would need a second
neighbour search per step.
"""

import math
import time
from dataclasses import dataclass

import numpy as np
import taichi as ti

from .. import kernels as K
from .. import runtime
from ..boundary import Boundary, image_capacity
from ..neighbors import NeighbourSearch
from ..rheology import cross, shear_rate
from ..state import ParticleState
from .cg import CG, PRECONDITIONERS


MAX_REDOS = 3  # a step is taken at most this many times more (each with a shorter dt)
# what set a step's dt (next_dt; 'initial': the first step's, 'redo': a step taken again)
DT_BOUNDS = ("dt_max", "growth", "wall_clear", "cfl", "cfl_wall", "force", "viscous", "fixed", "initial", "redo")
STAGES = ("neighbours", "viscous", "ppe_assembly", "ppe_solve", "rest")  # timed parts of a step, in order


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
        self.mu0 = mat.mu0_ratio * mat.plastic_viscosity
        self.n_cross = mat.cross_exponent
        self.g = np.asarray(cfg.gravity, dtype=float) if scene.gravity is None else np.asarray(scene.gravity, float)
        self.h0 = num.h0_over_dx * self.dx
        self.h_max = self.h0 * (num.h_max_over_h0 if num.dynamic_h else 1.0)
        self.table = K.KernelTable(num.kernel, self.h0, self.h_max)
        self.R = self.table.support * self.h_max
        n_lattice = K.lattice_neighbour_count(num.kernel, num.h0_over_dx)
        self.n_min = max(1, int(round(num.n_min_fraction * n_lattice)))
        n_f = len(scene.fluid)
        if n_f == 0:
            raise SolverError("the scene holds no fluid particle")
        ghost_h = (scene.domain[3] - scene.domain[2]) if scene.periodic_x is not None else 0.0
        cap = image_capacity(list(scene.walls) + list(scene.circles), self.R, self.dx, num.image_capacity_factor,
                             ghost_h)
        self.state = st = ParticleState(n_f, cap)
        width = int(math.ceil(num.neighbour_capacity_factor * math.pi * (self.R / self.dx) ** 2)) + 8
        xmin, xmax, ymin, ymax = scene.domain
        m = self.R * 1.05
        self.bounds = (xmin - m, xmax + m, ymin - m, ymax + m)
        self.nbrs = NeighbourSearch(st, self.table, self.bounds, width, self.n_min, num.dynamic_h, self.V)
        self.bnd = Boundary(st, scene.walls, self.R, num.wall_velocity, self.rho, self.g,
                            scene.periodic_x, scene.circles, mirror_walls=num.wall_model == "mirror")
        # repulsive-wall foil: D = 5 g H (Monaghan 1994; H the fluid's height), r0 = dx / 2 (the
        # fluid's first layer stands dx / 2 off a wall)
        H = float(np.ptp(scene.fluid[:, 1])) + self.dx
        self.repulsion = (5.0 * float(np.linalg.norm(self.g)) * H, 0.5 * self.dx)
        self.blend = float(num.free_surface_blend)  # compile-time: 0 keeps the paper's Dirichlet rows
        agg = num.deflation_cells * self.dx
        coarse = num.preconditioner in ("deflated", "ssor_deflated", "auto")
        self.cg_p = CG(st, self.nbrs, 1, agg if coarse else 0.0)
        self.cg_u = CG(st, self.nbrs, 2, agg if coarse else 0.0) if num.viscous == "implicit" else None
        self.cg_p.two_threads = bool(num.two_thread_cg) and runtime.cpu_threads() >= 2
        self.cg_p.adaptive = bool(num.two_thread_cg_timed)
        # auto: each system's expected SSOR iterations (deflated solves take about half or less: the
        # PPE 54 -> 25 at 2 mm in the collapse, the viscous system 66 -> 23 in the creeping phase);
        # the first step measures them with SSOR (and compiles no deflation kernel before it)
        self.ppe_ssor_estimate = 0
        self.visc_ssor_estimate = 0  # the viscous one: the smaller of the last two steps' counts
        self.visc_ssor_count = 0     # ... the last step's
        self.visc_deflation_fallbacks = 0  # deflated viscous solves that stalled and were redone with SSOR
        self.visc_deflation_blocked_until = 0  # ... after which auto keeps SSOR for a while (step count)
        self.acc = ti.Vector.field(2, float, shape=n_f)   # scratch: accelerations, shifts [m/s^2 | m]
        self.du = ti.Vector.field(2, float, shape=n_f)    # scratch: velocity increments [m/s]
        self.img_c = ti.Vector.field(2, float, shape=max(1, cap))  # scratch: images' constant velocity parts
        self.p_old = ti.field(float, shape=st.n_total)  # p^n of every slot (incremental projection)
        self.p_dir = ti.field(float, shape=n_f)  # the free surface's Dirichlet values (free_surface_release)
        self.a_bak = ti.Vector.field(2, float, shape=n_f)  # a_last at the step's start (a redone step restores it)
        self.max_u = ti.field(float, shape=())
        self.max_a = ti.field(float, shape=())
        self.max_mu = ti.field(float, shape=())
        self.bad = ti.field(ti.i32, shape=())
        st.load(scene.fluid, scene.velocity, scene.pressure)
        self.t = 0.0
        self.step_count = 0
        self.dt = self.initial_dt()
        self.last = None
        self.cg_shortfalls = {"pressure": 0, "viscous": 0}
        self.cg_iterations = {"pressure": 0, "viscous": 0}  # summed over the run's steps
        self.wall_corrections = 0  # particles put back by Boundary.keep_out (should stay 0)
        self.redos = 0  # steps taken again with a shorter dt (see step)
        self.overlapped = 0  # step passes whose PPE set-up ran beside the viscous solve
        self.dt_bounds = dict.fromkeys(DT_BOUNDS, 0)  # steps taken, by the bound that set their dt
        self.dt_bound = "fixed" if num.dt_fixed > 0 else "initial"  # ... of the next step
        self.timings = {k: 0.0 for k in STAGES}

    # ================================================================== derived numbers
    def initial_dt(self) -> float:
        num = self.cfg.numerics
        if num.dt_fixed > 0:
            return num.dt_fixed
        g = float(np.linalg.norm(self.g))
        dt = num.dt_max
        if g > 0:
            dt = min(dt, num.force_factor * math.sqrt(self.h0 / g))
        if num.viscous == "explicit":
            dt = min(dt, self.viscous_bound(max(self.mu0 if self.tau_y > 0 else self.mu_p, self.mu_p)))
        return dt

    def viscous_bound(self, mu_max: float) -> float:
        return self.cfg.numerics.viscous_dt_factor * self.rho * self.h0**2 / mu_max

    def describe(self) -> dict:
        return {"fluid_particles": self.state.n_fluid, "image_capacity": self.state.image_capacity,
                "neighbour_width": self.nbrs.width, "n_min": self.n_min, "h0": self.h0, "h_max": self.h_max,
                "support_radius": self.R, "cells": [self.nbrs.nx, self.nbrs.ny], "mu0": self.mu0,
                "mass": self.mass, "walls": len(self.scene.walls),
                "explicit_viscous_dt_bound": self.viscous_bound(self.mu0 if self.tau_y > 0 else self.mu_p)}

    # ================================================================== kernels of the step
    @ti.func
    def _body_force_f(self, dt, gx, gy, incremental):
        """u* = u^n + dt g  (paper)  or  u* = u^n + dt (g - grad p^n / rho)  (incremental)."""
        for i in range(self.state.n_fluid):
            self.state.x_old[i] = self.state.x[i]
            self.state.u_old[i] = self.state.u[i]
            self.a_bak[i] = self.state.a_last[i]
            a = ti.Vector([gx, gy])
            if incremental:
                a -= self.acc[i]
            self.state.u[i] += dt * a

    @ti.func
    def grad_u(self, i):
        L = ti.Matrix.zero(float, 2, 2)
        for k in range(self.nbrs.nn[i]):
            j = self.nbrs.nbr[i, k]
            L -= self.V * (self.state.u[i] - self.state.u[j]).outer_product(self.nbrs.gw[i, k])
        return L

    @ti.kernel
    def _viscosity(self, corrected: ti.i32):
        self._viscosity_f(corrected)

    @ti.func
    def _viscosity_f(self, corrected):
        """gammadot and mu_eff from the current velocity; tau for the explicit step. corrected:
        grad u = (sum_j V u_ji (x) gW_ij) Lc_i^T, exact for a linear field where the kernel is cut."""
        for i in range(self.state.n_fluid):
            L = self.grad_u(i)
            if corrected:
                L = L @ self.nbrs.Lc[i].transpose()
            gd = shear_rate(L)
            mu = cross(gd, self.mu_p, self.tau_y, self.mu0, self.n_cross)
            self.state.gammadot[i] = gd
            self.state.mu[i] = mu
            self.state.tau[i] = mu * (L + L.transpose())

    @ti.kernel
    def _explicit_viscous(self, dt: float):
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
    def _assemble_viscous(self, dt: float, shift: float, harmonic: ti.template()):
        self._assemble_viscous_f(dt, shift, harmonic)

    @ti.kernel
    def _pre_solve(self, dt: float, gx: float, gy: float, grad_u_corrected: ti.i32, incremental: ti.template(),
                   corrected: ti.template(), shift: float, implicit: ti.template(), repulsive: ti.template(),
                   D: float, r0: float, harmonic: ti.template(), compact: ti.template(), omega: float):
        """Steps 1-2 up to the viscous solve in one launch (a launch costs 0.04-0.1 ms here), each
        part a top-level loop of its own, in this order: (implicit: the images' velocity, gammadot
        and mu_eff from u^n, lagged: from u* they would see the whole increment dt g as shear
        against a no-slip wall;) (incremental: the images' pressure and grad p^n / rho;) u*;
        (repulsive walls: their force;) the images' velocity; (explicit: gammadot, mu_eff and tau
        from u*, the paper;) the images' scalars; (implicit: the viscous system, and with
        ``compact`` its SSOR compaction, which CG.prepare does otherwise)."""
        if ti.static(implicit):
            self.bnd.images_velocity_f(0.0)
            self._viscosity_f(grad_u_corrected)
        if ti.static(incremental):
            self.bnd.images_pressure_f()
            self._pressure_accel_f(0.0, corrected)
        self._body_force_f(dt, gx, gy, incremental)
        if ti.static(repulsive):
            self.bnd.repulse_f(dt, D, r0)
        self.bnd.images_velocity_f(shift)
        if ti.static(not implicit):
            self._viscosity_f(grad_u_corrected)
        self.bnd.images_copy_scalars_f()
        if ti.static(implicit):
            self._assemble_viscous_f(dt, shift, harmonic)
            if ti.static(compact):
                self.cg_u._compact_rows(1.0, True, omega)

    @ti.func
    def _assemble_viscous_f(self, dt, shift, harmonic: ti.template()):
        """w_ik = -dt m (mu_i + mu_k) F_ik / rho^2 ; b_i = u*_i + sum_k w_ik (constant part of u_k).
        Initial guess x = u^n + dt a^{n-1}: the velocity the last step's acceleration predicts. At
        mu_0 the system is stiff (dt mu_0 / (rho h^2) ~ 1e5) and u** is close to u^{n+1}, not to u*
        (which carries the whole dt (g - grad p / rho) the viscous stress cancels); the prediction
        halves the CG iterations of a creeping flow (101 -> 47 per step, 2 mm slump at 23 s) and
        cuts those of the fast collapse by a third (15.8 -> 9.9), at the same tolerance."""
        c = -dt * self.mass / (self.rho * self.rho)
        nf = self.state.n_fluid
        ti.loop_config(serialize=True)  # a few hundred images: the thread pool's wake-up costs more
        for j in range(nf, nf + self.state.n_img[None]):
            # an image's constant part (a loop of its own: the 2x2 product inside the branch of the
            # neighbour loop below made that loop several times slower)
            gs = shift * self.state.gn[j]
            self.img_c[j - nf] = self.state.beta[j] + gs - self.state.A[j] @ gs
        for i in range(nf):
            b = self.state.u[i]
            for k in range(self.nbrs.nn[i]):
                j = self.nbrs.nbr[i, k]
                mi, mj = self.state.mu[i], self.state.mu[j]
                mu_sum = mi + mj
                if ti.static(harmonic):
                    mu_sum = 4.0 * mi * mj / (mi + mj)  # twice the harmonic mean
                w = c * mu_sum * self.nbrs.F[i, k]
                self.cg_u.w[i, k] = w
                if j >= nf:
                    b += w * self.img_c[j - nf]
            self.cg_u.b[i] = b
            self.cg_u.x[i] = self._visc_guess_f(i, dt)
            self.cg_u.fixed[i] = 0

    @ti.func
    def _visc_guess_f(self, i, dt):
        """The viscous solve's initial guess for particle i, u^n + dt a^{n-1} (see _assemble_viscous_f)."""
        return self.state.u_old[i] + dt * self.state.a_last[i]

    @ti.kernel
    def _visc_guess(self, dt: float):
        """The viscous solve's initial guess again (a deflated solve that stalled is redone from it)."""
        for i in range(self.state.n_fluid):
            self.cg_u.x[i] = self._visc_guess_f(i, dt)

    @ti.kernel
    def _velocity_ppe(self, dt: float, shift: float, implicit: ti.template(), incremental: ti.template(),
                      release: ti.template(), matrix: ti.template()) -> ti.i32:
        """u** (implicit: the viscous solution), the images' velocity and the PPE's assembly in one
        launch; returns the free-surface count."""
        if ti.static(implicit):
            for i in range(self.state.n_fluid):
                self.state.u[i] = self.cg_u.x[i]
        self.bnd.images_velocity_f(shift)
        return self._assemble_ppe_f(dt, incremental, release, matrix)

    @ti.kernel
    def _assemble_ppe(self, dt: float, incremental: ti.template(), release: ti.template(),
                      matrix: ti.template()) -> ti.i32:
        return self._assemble_ppe_f(dt, incremental, release, matrix)

    @ti.func
    def _assemble_ppe_f(self, dt, incremental: ti.template(), release: ti.template(), matrix: ti.template()):
        """Shao-Lo Laplacian: (A p)_i = sum_k w_ik (p_i - p_k), w_ik = -2 m F_ik / rho^2 >= 0, images
        p_k = p_src + cp_k. Solves A p^{n+1} = -div u**/dt (+ A p^n, incremental); the known parts
        go to b: b_i = -div u**_i / dt + sum_k w_ik cp_k (+ (A p^n)_i) (+ sum_k w_ik p_D(src k) over
        the free-surface sources, release > 0); x = p^n (warm start). The free surface's Dirichlet
        value p_D = release p^n (0: the paper's p = 0). matrix = 0: w and the Dirichlet rows are
        there already (_ppe_matrix, overlapped with the viscous solve); b and x only."""
        c = -2.0 * self.mass / (self.rho * self.rho)
        nfs = 0
        if ti.static(release > 0):
            for i in range(self.state.n_fluid):
                self.p_dir[i] = release * self.state.p[i] if self.state.fs[i] else 0.0
        for i in range(self.state.n_fluid):
            if ti.static(matrix):
                self._ppe_row(i, c)
            div = 0.0
            b = 0.0
            for k in range(self.nbrs.nn[i]):
                j = self.nbrs.nbr[i, k]
                w = c * self.nbrs.F[i, k]
                div -= self.V * (self.state.u[i] - self.state.u[j]).dot(self.nbrs.gw[i, k])
                if j >= self.state.n_fluid:
                    b += w * self.state.cp[j]
                if ti.static(incremental):
                    b += w * (self.state.p[i] - self.state.p[j])
                if ti.static(release > 0):
                    b += w * self.p_dir[self.state.src[j]]
            self.cg_p.b[i] = ti.Vector([-div / dt + b])
            self.cg_p.x[i] = ti.Vector([self.state.p[i]])
            nfs += self.cg_p.fixed[i]
        return nfs

    @ti.func
    def _ppe_matrix(self):
        """The PPE's weights and Dirichlet rows (as _assemble_ppe writes them); returns the
        free-surface count."""
        c = -2.0 * self.mass / (self.rho * self.rho)
        nfs = 0
        for i in range(self.state.n_fluid):
            nfs += self._ppe_row(i, c)
        return nfs

    @ti.func
    def _ppe_row(self, i, c):
        """Row i of the PPE's matrix: its weights w_ik = c F_ik, Dirichlet flag and diagonal shift
        (_blend_row); returns the flag. One writer for both set-ups (overlapped, sequential)."""
        ws = 0.0
        for k in range(self.nbrs.nn[i]):
            w = c * self.nbrs.F[i, k]
            self.cg_p.w[i, k] = w
            ws += w
        f, sh = self._blend_row(i, ws)
        self.cg_p.fixed[i] = f
        self.cg_p.shift[i] = sh
        return f

    @ti.func
    def _blend_row(self, i, ws):
        """(Dirichlet, diagonal shift) of PPE row i, ws its sum of weights. The paper: Dirichlet
        (p = 0) on a flagged particle. With numerics.free_surface_blend, the row of a particle with
        surface weight theta (NeighbourSearch._surface_weight) is sum_k w_ik (p_i - p_k) +
        theta / (1 - theta) ws p_i = b_i: interior at theta = 0, p_i -> 0 as theta -> 1 (Dirichlet
        from 0.999), symmetric positive definite in between, so a particle's pressure follows its
        surroundings instead of jumping by ~rho g dx when its flag flips."""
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
    def _viscous_solve_ppe_setup(self, tol: float, max_iter: ti.i32, omega: float, deflate: ti.i32,
                                 edge: float):
        """The viscous SSOR solve (serial) on one thread while the other builds the PPE's matrix,
        compacts it and sets up its deflation: that part does not depend on u**. Taichi 1.7.4's
        CPU range-for hands out at least 512 iterations per task, so iterations 0 and 512 of a
        1024-loop run on the two threads (with one thread, one after the other). The two write
        disjoint fields. The arithmetic is that of the two done in turn, but compiled into another
        kernel (fast math) the deflation's coarse matrix rounds differently: the PPE's iterates
        agree with the sequential path's to its tolerance, not to the bit (2 mm collapse: 98.3 /
        99.5 -> 89.8 / 89.3 ms per step, the deflation set-up hidden behind the viscous solve)."""
        for b in range(1024):
            if b == 0:
                self.cg_u.it_f[None] = self.cg_u._ssor(tol, max_iter)
            elif b == 512:
                nfs = self._ppe_matrix()
                self.cg_p._compact_rows(0.0, False, omega)
                K = 0
                if ti.static(self.cg_p.agg_edge > 0):  # (the deflation's fields exist)
                    if deflate and nfs > 0:  # a run-time flag: one instance (it holds the whole SSOR solve)
                        K = self.cg_p._deflation(edge)
                self.cg_p.coarse_k[None] = K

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

    @ti.kernel
    def _take_pressure(self, clamp: ti.i32, release: ti.template()):
        self._take_pressure_f(clamp, release)

    @ti.func
    def _take_pressure_f(self, clamp, release: ti.template()):
        for i in range(self.state.n_fluid + self.state.n_img[None]):
            self.p_old[i] = self.state.p[i]
        for i in range(self.state.n_fluid):
            p = self.cg_p.x[i][0]
            if ti.static(release > 0):
                if self.state.fs[i]:
                    p = self.p_dir[i]
            if clamp:
                p = ti.max(p, 0.0)
            self.state.p[i] = p

    @ti.func
    def _pressure_accel_f(self, inc, corrected: ti.template()):
        """acc_i = (grad q / rho)_i for q = p - inc * p_old, either
        symmetric:  sum_k m (q_i + q_k)/rho^2 gW_ik  (the paper), or
        corrected:  (1/rho) L_i sum_k V (q_k - q_i) gW_ik  (exact for linear q)."""
        c = self.mass / (self.rho * self.rho)
        for i in range(self.state.n_fluid):
            gp = ti.Vector([0.0, 0.0])
            qi = self.state.p[i] - inc * self.p_old[i]
            for k in range(self.nbrs.nn[i]):
                j = self.nbrs.nbr[i, k]
                qj = self.state.p[j] - inc * self.p_old[j]
                if ti.static(corrected):
                    gp += (self.V / self.rho) * (qj - qi) * self.nbrs.gw[i, k]
                else:
                    gp += c * (qi + qj) * self.nbrs.gw[i, k]
            if ti.static(corrected):
                gp = self.nbrs.Lc[i] @ gp
            self.acc[i] = gp

    @ti.kernel
    def _finish(self, dt: float, clamp: ti.i32, release: ti.template(), inc: float, corrected: ti.template(),
                trapezoid: ti.i32):
        """The step's end in one launch (~0.1 ms each here): p^{n+1} from the PPE, the images'
        pressure, the pressure acceleration, u^{n+1} = u** - dt grad p / rho, r^{n+1}. Each is a
        top-level loop of its own, in that order, as the five kernels were."""
        self._take_pressure_f(clamp, release)
        self.bnd.images_pressure_f()
        self._pressure_accel_f(inc, corrected)
        for i in range(self.state.n_fluid):
            self.state.u[i] -= dt * self.acc[i]
        self._move_f(dt, trapezoid)

    @ti.func
    def _move_f(self, dt, trapezoid):
        self.max_u[None] = 0.0
        self.max_a[None] = 0.0
        self.max_mu[None] = 0.0
        self.bad[None] = 0
        for i in range(self.state.n_fluid):
            u = self.state.u[i]
            v = u
            if trapezoid:
                v = 0.5 * (self.state.u_old[i] + u)
            self.state.x[i] = self.state.x_old[i] + dt * v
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
    def _restore(self):
        """Back to the step's start: r^n, u^n, p^n, a^{n-1} (images and tables are rebuilt)."""
        for i in range(self.state.n_fluid):
            self.state.x[i] = self.state.x_old[i]
            self.state.u[i] = self.state.u_old[i]
            self.state.p[i] = self.p_old[i]
            self.state.a_last[i] = self.a_bak[i]

    @ti.kernel
    def _shift(self, dt: float, A: float, max_shift: float, near_surface: float, u_ref: float):
        """Fickian particle shifting: dr_i = -D grad C_i, D = A h U dt, grad C_i = sum_k V gW_ik,
        U the largest speed of the step (Xu et al. 2009: shifting also where the flow stagnates),
        tangential only near the free surface (div r below ``near_surface``), at most max_shift;
        u_i is carried to the shifted position, u_i += (dr . grad) u_i."""
        for i in range(self.state.n_fluid):
            gc = ti.Vector([0.0, 0.0])
            for k in range(self.nbrs.nn[i]):
                gc += self.V * self.nbrs.gw[i, k]
            h = self.table.h_tab[self.state.lev[i]]
            dr = -A * h * u_ref * dt * gc
            if self.state.div_r[i] < near_surface:
                n = gc.normalized(1e-12)
                dr -= dr.dot(n) * n
            ln = dr.norm()
            if ln > max_shift:
                dr *= max_shift / ln
            self.acc[i] = dr
        for i in range(self.state.n_fluid):
            self.du[i] = self.grad_u(i) @ self.acc[i]
            self.state.x[i] += self.acc[i]
        for i in range(self.state.n_fluid):
            self.state.u[i] += self.du[i]

    # ================================================================== the step
    def step(self, _redo: int = 0) -> StepInfo:
        num = self.cfg.numerics
        st = self.state
        dt = self.dt
        bound = self.dt_bound
        t0 = time.perf_counter()
        # the preconditioners' choice state as the step found it: a retaken step starts from it again
        choice = (self.ppe_ssor_estimate, self.visc_ssor_estimate, self.visc_ssor_count,
                  self.visc_deflation_blocked_until, self.visc_deflation_fallbacks)
        # --- 0. images, neighbours, smoothing lengths, free surface at r^n -------------------------
        if self.step_count % num.sort_every == 0:
            self._sort_fluid()
        self.bnd.set_time(self.t)
        over = self.bnd.build()
        if over:
            raise SolverError(f"mirror-particle buffer full ({st.image_capacity} slots, {over} more needed) "
                              f"at t = {self.t:.4f} s; raise numerics.image_capacity_factor")
        outside, overflow = self.nbrs.build(num.free_surface_div_r, num.free_surface_hysteresis, num.free_surface_blend)
        if outside:
            raise SolverError(f"{outside} particle(s) left the domain {self._fmt_bounds()} at t = {self.t:.4f} s"
                              f"{self._where_bad()}")
        if overflow:
            speed = self.last.max_speed if self.last else 0.0
            raise SolverError(f"{overflow} particle(s) have more than {self.nbrs.width} neighbours at "
                              f"t = {self.t:.4f} s (max speed {speed:.3g} m/s); raise "
                              f"numerics.neighbour_capacity_factor, or, if the flow is diverging (particles "
                              f"piling up), shorten the time step")
        t1 = time.perf_counter()
        # --- 1. body force --------------------------------------------------------------------------
        incremental = num.projection == "incremental"
        corrected = 1 if num.pressure_gradient == "corrected" else 0
        grad_u_corrected = 1 if num.velocity_gradient == "corrected" else 0
        shift = 0.0 if incremental else dt  # see Boundary.images_velocity
        implicit = self.cg_u is not None
        pre = num.preconditioner
        if pre == "auto":
            pre = "deflated" if self.ppe_ssor_estimate > num.deflation_threshold else "ssor"
        visc_pre = num.preconditioner
        if visc_pre == "auto":  # SSOR with the coarse correction while SSOR alone would take long
            deflate_u = (self.visc_ssor_estimate > num.visc_deflation_threshold
                         and self.step_count >= self.visc_deflation_blocked_until)
            visc_pre = "ssor_deflated" if deflate_u else "ssor"
        # --- 2. viscous stress (Cross model): its system, set up in the same launch ----------------
        self._pre_solve(dt, float(self.g[0]), float(self.g[1]), grad_u_corrected, int(incremental), corrected, shift,
                        int(implicit), int(num.wall_model == "repulsive"), *self.repulsion,
                        int(num.viscosity_mean == "harmonic"), int(implicit and visc_pre == "ssor"), num.ssor_omega)
        if implicit:
            kind = PRECONDITIONERS["ssor"]
            if visc_pre == "ssor":
                self.cg_u.coarse = 0  # compacted by _pre_solve
            else:
                kind = self.cg_u.prepare(1.0, True, visc_pre, num.ssor_omega)
        visc_it, visc_res = 0, 0.0
        # the PPE's matrix set-up overlaps the viscous solve where that is the serial SSOR one
        overlap = implicit and num.overlap_ppe_setup and visc_pre == "ssor"
        ppe_kind = None
        if implicit:
            if overlap:
                deflate = PRECONDITIONERS[pre] >= PRECONDITIONERS["deflated"]  # Jacobi or SSOR deflated
                p_kind = PRECONDITIONERS[pre]
                self.overlapped += 1
                self._viscous_solve_ppe_setup(num.visc_tol, num.visc_max_iter,
                                              num.ssor_omega if p_kind >= 2 else 1.0, int(deflate),
                                              self.cg_p.agg_edge)
                visc_it, visc_res = int(self.cg_u.it_f[None]), float(self.cg_u.residual[None])
                self.cg_u.iterations = visc_it
                # the kernel leaves 0 where it did not deflate (not asked, no free surface, not possible)
                self.cg_p.coarse = int(self.cg_p.coarse_k[None])
                ppe_kind = p_kind if self.cg_p.coarse else min(p_kind, 2)
            else:
                visc_it, visc_res = self.cg_u.iterate(kind, num.visc_tol, num.visc_max_iter)
                if kind == PRECONDITIONERS["ssor_deflated"] and not visc_res <= 10.0 * num.visc_tol:
                    # the coarse correction can stall (the L-box's first steps: ~3e-3 after 73
                    # iterations): the same system again with SSOR (the same compaction) from the
                    # same initial guess, and auto keeps to SSOR for the next 200 steps. (Short of
                    # the tolerance by less, it is f32's floor of b - M x, ~2e-5 in the creeping
                    # pile, which _check_cg counts as a shortfall, as it does SSOR's.)
                    self.visc_deflation_fallbacks += 1
                    self.visc_deflation_blocked_until = self.step_count + 200
                    self._visc_guess(dt)
                    it2, visc_res = self.cg_u.iterate(PRECONDITIONERS["ssor"], num.visc_tol, num.visc_max_iter)
                    visc_it += it2
                    self.cg_u.coarse = 0
            self._check_cg("viscous", visc_it, visc_res, num.visc_tol, num.visc_max_iter)
            # not the first step's count (from rest and a zero initial guess it is no measure of the
            # flow's: the 2 mm slump's first step takes 94 SSOR iterations, the next ones 11-35), and
            # the smaller of two steps' (a single step of the collapse takes up to ~35; the creeping
            # phase 40-66 step after step): the deflated path's kernels compile only once it pays.
            # A deflated step counts 4x its iterations (SSOR takes 2.3-2.9x as many in the creeping
            # pile): hysteresis, so that ~21 deflated iterations do not flip it back to SSOR
            count = (4 * visc_it if self.cg_u.coarse else visc_it) if self.step_count else 0
            self.visc_ssor_estimate = min(count, self.visc_ssor_count)
            self.visc_ssor_count = count
        else:
            self._explicit_viscous(dt)
        t2 = time.perf_counter()
        # --- 3. pressure Poisson equation and projection --------------------------------------------
        nfs = self._velocity_ppe(dt, shift, int(implicit), int(incremental), num.free_surface_release,
                                 0 if overlap else 1)  # u**, its images, the PPE: one launch
        if nfs == 0:
            self._project_mean()
        t3 = time.perf_counter()
        if nfs == 0 and PRECONDITIONERS[pre] >= PRECONDITIONERS["deflated"]:
            pre = "ssor"  # a closed domain's PPE is singular (constants): so would its coarse matrix be
        if ppe_kind is None:
            ppe_kind = self.cg_p.prepare(0.0, False, pre, num.ssor_omega)
        ppe_it, ppe_res = self.cg_p.iterate(ppe_kind, num.ppe_tol, num.ppe_max_iter)
        self.ppe_ssor_estimate = 2 * ppe_it if self.cg_p.coarse else ppe_it
        self._check_cg("pressure", ppe_it, ppe_res, num.ppe_tol, num.ppe_max_iter)
        t4 = time.perf_counter()
        # p^{n+1}, u^{n+1} and (4.) the positions
        self._finish(dt, 1 if num.negative_pressure == "clamp" else 0, num.free_surface_release,
                     1.0 if incremental else 0.0, corrected, 1 if num.position_update == "trapezoid" else 0)
        # A step whose end velocity breaks the CFL condition by far is taken again with a shorter
        # dt. dt came from the last step's speeds; a particle whose pressure support changes at
        # once (its free-surface flag flips, so p jumps by ~rho g dx) takes a kick of
        # dt dp / (rho dx) in this step: at the creeping phase's 20 ms, 0.1-2 m/s, and with it a
        # jump of several dx (r += dt (u^n + u^{n+1}) / 2) that leaves a void or presses the
        # particle into a wall. The kick scales with dt, so dt sqrt(C / Courant) brings the
        # Courant number of the retaken step down to about C.
        courant = float(self.max_u[None]) * dt / self.h0
        if (num.cfl_redo > 0 and num.dt_fixed == 0 and _redo < MAX_REDOS
                and courant > num.cfl_redo * num.cfl and not self.bad[None]):
            self._restore()
            (self.ppe_ssor_estimate, self.visc_ssor_estimate, self.visc_ssor_count,
             self.visc_deflation_blocked_until, self.visc_deflation_fallbacks) = choice
            self._account((t0, t1, t2, t3, t4, time.perf_counter()), ppe_it, visc_it)  # the work was done
            self.redos += 1
            self.dt = max(dt * math.sqrt(num.cfl / courant), num.dt_min)
            self.dt_bound = "redo"
            return self.step(_redo + 1)
        if num.shifting == "fickian":
            self.bnd.images_velocity(0.0)
            self._shift(dt, num.shifting_coefficient, num.shifting_max * self.dx,
                        min(1.95, num.free_surface_div_r + 0.3), float(self.max_u[None]))
        if self.scene.walls or self.scene.circles:
            self.bnd.set_time(self.t + dt)
            self.wall_corrections += self.bnd.keep_out(self.t, self.t + dt, num.wall_min_distance * self.dx)
        if self.scene.periodic_x is not None:
            self.bnd.wrap()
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
        t5 = time.perf_counter()
        tm = self._account((t0, t1, t2, t3, t4, t5), ppe_it, visc_it)
        self.last = StepInfo(self.t, dt, self.step_count, ppe_it, ppe_res, visc_it, visc_res, max_u,
                             int(st.n_img[None]), int(nfs), tm, bound)
        return self.last

    def _account(self, marks, ppe_it: int, visc_it: int) -> dict:
        """Add one pass of the step (its six time marks, its CG iterations) to the run's totals;
        returns the pass's seconds per stage."""
        tm = {k: b - a for k, a, b in zip(STAGES, marks, marks[1:])}
        for k, v in tm.items():
            self.timings[k] += v
        self.cg_iterations["pressure"] += ppe_it
        self.cg_iterations["viscous"] += visc_it
        return tm

    def _check_cg(self, what: str, it: int, res: float, tol: float, max_iter: int):
        """A CG that stops short of its tolerance but within 100x of it (the f32 floor) is counted
        and the run goes on; one further off, or not finite, stops the run."""
        if res <= tol:
            return
        if math.isfinite(res) and res <= 100.0 * tol:
            self.cg_shortfalls[what] += 1
            return
        raise SolverError(f"{what} CG did not converge at t = {self.t:.4f} s: relative residual {res:.2e} "
                          f"after {it} iterations (tolerance {tol:g})")

    def next_dt(self, dt: float, max_u: float, max_a: float, max_mu: float) -> float:
        """The next step's dt: the least of the bounds below; which one it was goes to ``dt_bound``."""
        num = self.cfg.numerics
        if num.dt_fixed > 0:
            self.dt_bound = "fixed"
            return num.dt_fixed
        h = self.h0
        # a moving wall limits the step through the CFL condition while it touches the fluid (has
        # images); a wall clear of it (a lifted cone) only may not move more than R/2 in a step
        cand = {"dt_max": num.dt_max, "growth": dt * num.dt_growth}
        wall_u = 0.0
        for w, touching in zip(self.scene.walls, self.bnd.walls_in_contact()):
            speed = float(np.linalg.norm(w.velocity_at(self.t)))
            if touching:
                wall_u = max(wall_u, speed)
            elif speed > 0:
                cand["wall_clear"] = min(cand.get("wall_clear", math.inf), 0.5 * self.R / speed)
        u = max(max_u, wall_u)
        if u > 0:
            cand["cfl" if max_u >= wall_u else "cfl_wall"] = num.cfl * h / u
        a = max_a if num.force_bound == "net" else max(max_a, float(np.linalg.norm(self.g)))
        if a > 0:
            cand["force"] = num.force_factor * math.sqrt(h / a)
        if num.viscous == "explicit" and max_mu > 0:
            cand["viscous"] = self.viscous_bound(max_mu)
        self.dt_bound = min(cand, key=cand.get)  # the first of equals: dt_max, then growth, ...
        return cand[self.dt_bound]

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

    # ================================================================== snapshots
    def snapshot(self) -> dict:
        s = self.state.export()
        return {k: s[k] for k in ("x", "u", "p", "gammadot", "mu", "fs", "lev", "pid")}
