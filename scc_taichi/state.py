"""Particle state in Taichi fields: no physics here.

Layout: one array of ``n_total = n_fluid + image_capacity`` slots. Slots ``[0, n_fluid)`` are the
fluid particles, integrated in time. Slots ``[n_fluid, n_fluid + n_img)`` are image particles
(wall mirrors and periodic ghosts), rebuilt every step from the fluid. Every image k carries

- ``src[k]``: the fluid particle it images (fluid particles have ``src[i] = i``);
- velocity rule ``u_k = A_k u_src + beta_k`` with a 2x2 A_k (0: the paper's rule, -I: no slip,
  I - 2 n n^T: free slip, I: periodic ghost);
- pressure rule ``p_k = p_src + cp_k`` (cp_k = rho g . (r_k - r_src), the hydrostatic correction);
- ``gn_k``: the wall-normal part of gravity, (g.n) n, whose body-force increment the image shares
  within a step (see :mod:`scc_taichi.boundary`).
"""

import numpy as np
import taichi as ti


# what a fluid particle keeps from step to step: sorted with it (permute_fluid), checkpointed
PERSISTENT = ("x", "u", "p", "pid", "a_last", "fs")


def np_real():
    return np.float64 if ti.lang.impl.get_runtime().default_fp == ti.f64 else np.float32


@ti.data_oriented
class ParticleState:
    def __init__(self, n_fluid: int, image_capacity: int):
        self.n_fluid = int(n_fluid)
        self.image_capacity = int(image_capacity)
        n = self.n_total = self.n_fluid + self.image_capacity
        nf = self.n_fluid
        # all slots
        self.x = ti.Vector.field(2, float, shape=n)          # position [m]
        self.u = ti.Vector.field(2, float, shape=n)          # velocity [m/s] (current stage)
        self.p = ti.field(float, shape=n)                    # pressure [Pa]
        self.mu = ti.field(float, shape=n)                   # effective viscosity [Pa s]
        self.tau = ti.Matrix.field(2, 2, float, shape=n)     # viscous stress [Pa] (the explicit step; output)
        self.lev = ti.field(ti.i32, shape=n)                 # smoothing-length level 0..100
        self.src = ti.field(ti.i32, shape=n)                 # imaged fluid particle
        self.A = ti.Matrix.field(2, 2, float, shape=n)       # velocity rule matrix
        self.beta = ti.Vector.field(2, float, shape=n)       # velocity rule offset [m/s]
        self.cp = ti.field(float, shape=n)                   # pressure rule offset [Pa]
        self.gn = ti.Vector.field(2, float, shape=n)         # wall-normal part of g [m/s^2] (see boundary)
        self.vol = ti.field(float, shape=n)                  # volume / dx^2 (1; a bar's images less)
        # fluid only
        self.x_old = ti.Vector.field(2, float, shape=nf)     # r^n
        self.u_old = ti.Vector.field(2, float, shape=nf)     # u^n
        self.gammadot = ti.field(float, shape=nf)            # shear-rate magnitude [1/s]
        self.div_r = ti.field(float, shape=nf)               # position divergence (free surface test)
        self.fs = ti.field(ti.i32, shape=nf)                 # 1 on the free surface (p = 0)
        self.pid = ti.field(ti.i32, shape=nf)                # permanent particle id (survives sorting)
        self.a_last = ti.Vector.field(2, float, shape=nf)    # (u^n - u^{n-1}) / dt of the last step [m/s^2]
        self.n_img = ti.field(ti.i32, shape=())
        self.n_mirror = ti.field(ti.i32, shape=())
        self.overflow = ti.field(ti.i32, shape=())           # images that did not fit
        # the PERSISTENT fields, each with permute_fluid's scratch copy
        self._persistent = [(f, ti.Vector.field(2, f.dtype, shape=nf) if isinstance(f, ti.MatrixField)
                             else ti.field(f.dtype, shape=nf))
                            for f in (getattr(self, name) for name in PERSISTENT)]

    def load(self, x: np.ndarray, u: np.ndarray | None = None, p: np.ndarray | None = None,
             pid: np.ndarray | None = None, a_last: np.ndarray | None = None, fs: np.ndarray | None = None):
        """Fluid positions, and what else is given (velocities, pressures, a^{n-1} and free-surface
        flags zero where not; ids 0..n-1); the image slots cleared. One kernel: a ``from_numpy``
        per field would compile a kernel of its own for each (~0.17 s each, cold offline cache)."""
        nf = self.n_fluid
        r = np_real()

        def arr(v, shape, dtype, default=0):
            out = np.full(shape, default, dtype=dtype)
            if v is not None:
                out[:] = v
            return out

        self._load(arr(x, (nf, 2), r), arr(u, (nf, 2), r), arr(p, nf, r),
                   np.arange(nf, dtype=np.int32) if pid is None else arr(pid, nf, np.int32),
                   arr(a_last, (nf, 2), r), arr(fs, nf, np.int32))

    @ti.kernel
    def _load(self, x: ti.types.ndarray(), u: ti.types.ndarray(), p: ti.types.ndarray(),
              pid: ti.types.ndarray(), a_last: ti.types.ndarray(), fs: ti.types.ndarray()):
        for i in range(self.n_total):
            xi = ti.Vector([0.0, 0.0])
            ui = ti.Vector([0.0, 0.0])
            pi = 0.0
            if i < self.n_fluid:
                xi = ti.Vector([x[i, 0], x[i, 1]])
                ui = ti.Vector([u[i, 0], u[i, 1]])
                pi = p[i]
                self.pid[i] = pid[i]
                self.a_last[i] = ti.Vector([a_last[i, 0], a_last[i, 1]])
                self.fs[i] = fs[i]
                self.src[i] = i
                self.A[i] = ti.Matrix.identity(float, 2)
                self.beta[i] = ti.Vector([0.0, 0.0])
                self.cp[i] = 0.0
                self.gn[i] = ti.Vector([0.0, 0.0])
                self.vol[i] = 1.0
            self.x[i] = xi
            self.u[i] = ui
            self.p[i] = pi

    def export(self) -> dict:
        """The fluid particles' state as NumPy arrays (one kernel, not a to_numpy per field):
        x, u, p, pid, a_last, fs (what a checkpoint keeps) and gammadot, mu, tau (the deviatoric
        stress mu_eff (L + L^T) of the last viscosity update, eq. (5)), lev."""
        nf = self.n_fluid
        r = np_real()
        out = {"x": np.empty((nf, 2), r), "u": np.empty((nf, 2), r), "p": np.empty(nf, r),
               "pid": np.empty(nf, np.int32), "a_last": np.empty((nf, 2), r), "fs": np.empty(nf, np.int32),
               "gammadot": np.empty(nf, r), "mu": np.empty(nf, r), "tau": np.empty((nf, 2, 2), r),
               "lev": np.empty(nf, np.int32)}
        self._export(*out.values())
        return out

    @ti.kernel
    def _export(self, x: ti.types.ndarray(), u: ti.types.ndarray(), p: ti.types.ndarray(),
                pid: ti.types.ndarray(), a_last: ti.types.ndarray(), fs: ti.types.ndarray(),
                gd: ti.types.ndarray(), mu: ti.types.ndarray(), tau: ti.types.ndarray(), lev: ti.types.ndarray()):
        for i in range(self.n_fluid):
            for c in ti.static(range(2)):
                x[i, c] = self.x[i][c]
                u[i, c] = self.u[i][c]
                a_last[i, c] = self.a_last[i][c]
                for e in ti.static(range(2)):
                    tau[i, c, e] = self.tau[i][c, e]
            p[i] = self.p[i]
            pid[i] = self.pid[i]
            fs[i] = self.fs[i]
            gd[i] = self.gammadot[i]
            mu[i] = self.mu[i]
            lev[i] = self.lev[i]

    # ------------------------------------------------------------------ views for output
    def fluid(self, name: str) -> np.ndarray:
        return getattr(self, name).to_numpy()[: self.n_fluid]

    def images(self, name: str) -> np.ndarray:
        return getattr(self, name).to_numpy()[self.n_fluid: self.n_fluid + self.n_img[None]]

    def permute_fluid(self, order: np.ndarray):
        """Reorder the fluid slots (cell sort for memory locality): slot i takes what was in slot
        order[i]; persistent fields only. On the device: one kernel instead of a ``to_numpy`` /
        ``from_numpy`` pair per field."""
        self._permute(np.ascontiguousarray(order, dtype=np.int32))

    @ti.kernel
    def _permute(self, order: ti.types.ndarray()):
        for i in range(self.n_fluid):
            k = order[i]
            for f, tmp in ti.static(self._persistent):
                tmp[i] = f[k]
        for i in range(self.n_fluid):
            for f, tmp in ti.static(self._persistent):
                f[i] = tmp[i]
