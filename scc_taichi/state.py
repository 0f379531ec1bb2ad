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
        self.tau = ti.Matrix.field(2, 2, float, shape=n)     # viscous stress [Pa] (explicit step)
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

    @ti.kernel
    def _init_fluid(self):
        for i in range(self.n_fluid):
            self.src[i] = i
            self.A[i] = ti.Matrix.identity(float, 2)
            self.beta[i] = ti.Vector([0.0, 0.0])
            self.cp[i] = 0.0
            self.gn[i] = ti.Vector([0.0, 0.0])
            self.vol[i] = 1.0
            self.pid[i] = i

    def load(self, x: np.ndarray, u: np.ndarray | None = None, p: np.ndarray | None = None):
        nf = self.n_fluid
        r = np_real()
        pad = np.zeros((self.n_total, 2), dtype=r)
        pad[:nf] = x
        self.x.from_numpy(pad)
        pad = np.zeros((self.n_total, 2), dtype=r)
        if u is not None:
            pad[:nf] = u
        self.u.from_numpy(pad)
        pp = np.zeros(self.n_total, dtype=r)
        if p is not None:
            pp[:nf] = p
        self.p.from_numpy(pp)
        self.a_last.fill(0.0)
        self.fs.fill(0)
        self._init_fluid()

    # ------------------------------------------------------------------ views for output
    def fluid(self, name: str) -> np.ndarray:
        return getattr(self, name).to_numpy()[: self.n_fluid]

    def images(self, name: str) -> np.ndarray:
        return getattr(self, name).to_numpy()[self.n_fluid: self.n_fluid + self.n_img[None]]

    def permute_fluid(self, order: np.ndarray):
        """Reorder the fluid slots (cell sort for memory locality); persistent fields only."""
        nf = self.n_fluid
        for name in ("x", "u", "p", "pid", "a_last", "fs"):
            f = getattr(self, name)
            a = f.to_numpy()
            a[:nf] = a[:nf][order]
            f.from_numpy(a)
