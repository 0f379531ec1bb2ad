"""Preconditioned conjugate gradient on the particle neighbour table, in Taichi kernels.

Both implicit systems of the step have the same shape. For fluid row i,

    (M x)_i = d0 x_i + sum_k w_ik (x_i - A_k x_{src(k)})

over the neighbours k of i (fluid or image), where ``src(k)`` is the fluid particle that k
images and ``A_k`` its velocity rule (I for fluid neighbours and ghosts; 0, -I or a reflection
for wall mirrors). With ``w_ik >= 0``, symmetric A_k of norm <= 1, M is symmetric (mirror pairs
are reflections, so |r_i - r_m(j)| = |r_j - r_m(i)|) and diagonally dominant.

- PPE: d0 = 0, A = 1, w_ik = -2 m F_ik / rho^2; rows on the free surface are Dirichlet
  (x = 0) and are masked out, which makes M positive definite.
- implicit viscosity: d0 = 1, w_ik = -dt m (mu_i + mu_k) F_ik / rho^2, A_k from the wall rule.

Before a solve the assembled table is compacted once (a parallel pass): per row the exact
diagonal block D_i (own images land there), then the couplings to lower-numbered unknowns, then
those to higher-numbered ones (each as source index, weight and, for an image, its rule slot);
couplings to Dirichlet rows are dropped. M = L + D + U.

The solve is one kernel (a serial loop of serial sweeps): one launch per solve, no Python in the
loop. Preconditioners:

- ``jacobi``: z = r / d, d = tr(D_i) / dim; one mat-vec per iteration.
- ``ssor`` (default): symmetric SOR, P = (D~ + L) D~^-1 (D~ + U), D~ = d / omega, applied with
  Eisenstat's trick (Eisenstat 1981): CG runs on the split system
  S y = c, S = D~^1/2 (D~ + L)^-1 M (D~ + U)^-1 D~^1/2, whose product S v costs one backward
  sweep over the upper couplings and one forward sweep over the lower ones, together the
  work of one mat-vec, instead of the three of a plain SSOR-PCG iteration. The stopping test
  is on the true residual ||b - M x|| / ||b|| (recovered from the split residual by a half sweep),
  the same as for Jacobi.

Unknowns are vectors of dimension D (1 for pressure, 2 for velocity): one CG over all D*N values.
"""

import taichi as ti

PRECONDITIONERS = {"none": 0, "jacobi": 1, "ssor": 2}


@ti.data_oriented
class CG:
    def __init__(self, state, nbrs, dim: int):
        self.st = state
        self.nb = nbrs
        self.n = state.n_fluid
        self.dim = dim
        n, width = self.n, nbrs.width
        self.width = width
        self.x = ti.Vector.field(dim, float, shape=n)
        self.b = ti.Vector.field(dim, float, shape=n)
        self.r = ti.Vector.field(dim, float, shape=n)
        self.z = ti.Vector.field(dim, float, shape=n)
        self.q = ti.Vector.field(dim, float, shape=n)
        self.Aq = ti.Vector.field(dim, float, shape=n)
        self.t = ti.Vector.field(dim, float, shape=n)
        self.dy = ti.Vector.field(dim, float, shape=n)
        self.fixed = ti.field(ti.i32, shape=n)
        self.w = ti.field(float, shape=(n, width))      # assembled by the solver, per neighbour slot
        # compacted rows: lower couplings in [0, n_lo), upper ones in [width - n_up, width)
        self.D = ti.Matrix.field(dim, dim, float, shape=n)
        self.dt = ti.field(float, shape=n)               # D~_i = tr(D_i) / (dim omega)
        self.sq = ti.field(float, shape=n)               # sqrt(D~_i)
        self.cs = ti.field(ti.i32, shape=(n, width))     # source unknown
        self.cr = ti.field(ti.i32, shape=(n, width))     # image slot whose rule A applies, -1: identity
        self.cw = ti.field(float, shape=(n, width))      # weight w_ik (the block is -w_ik A_k)
        self.n_lo = ti.field(ti.i32, shape=n)
        self.n_up = ti.field(ti.i32, shape=n)
        self.residual = ti.field(float, shape=())
        self.iterations = 0

    # ------------------------------------------------------------------ compaction (parallel)
    @ti.kernel
    def _compact(self, d0: float, use_rule: ti.template(), omega: float):
        I = ti.Matrix.identity(float, self.dim)
        W = self.width
        for i in range(self.n):
            D = d0 * I
            lo, up = 0, 0
            if self.fixed[i]:
                D = I
            else:
                for k in range(self.nb.nn[i]):
                    j = self.nb.nbr[i, k]
                    s = self.st.src[j]
                    w = self.w[i, k]
                    D += w * I
                    rule = -1
                    if ti.static(use_rule):
                        if j >= self.n:
                            rule = j
                    if s == i:
                        if rule >= 0:
                            D -= w * self.rule(rule)
                        else:
                            D -= w * I
                    elif not self.fixed[s] and w != 0.0:  # w = 0 beyond the pair's own support
                        slot = lo
                        if s < i:
                            lo += 1
                        else:
                            up += 1
                            slot = W - up
                        self.cs[i, slot] = s
                        self.cr[i, slot] = rule
                        self.cw[i, slot] = w
            self.D[i] = D
            d = D.trace() / self.dim
            if d <= 0.0:
                d = 1.0
            self.dt[i] = d / omega
            self.sq[i] = ti.sqrt(d / omega)
            self.n_lo[i] = lo
            self.n_up[i] = up

    @ti.func
    def rule(self, j):
        """The rule matrix of image slot j, cut to the unknowns' dimension."""
        A = ti.Matrix.zero(float, self.dim, self.dim)
        for a in ti.static(range(self.dim)):
            for c in ti.static(range(self.dim)):
                A[a, c] = self.st.A[j][a, c]
        return A

    @ti.func
    def couple(self, i, k, v: ti.template()):
        """w_ik A_k v[src]: minus the off-diagonal block of entry k of row i applied to v."""
        y = v[self.cs[i, k]]
        if ti.static(self.dim > 1):
            if self.cr[i, k] >= 0:
                y = self.rule(self.cr[i, k]) @ y
        return self.cw[i, k] * y

    @ti.func
    def lower_sum(self, i, v: ti.template()):
        acc = ti.zero(v[i])
        for k in range(self.n_lo[i]):
            acc += self.couple(i, k, v)
        return acc

    @ti.func
    def upper_sum(self, i, v: ti.template()):
        acc = ti.zero(v[i])
        for k in range(self.width - self.n_up[i], self.width):
            acc += self.couple(i, k, v)
        return acc

    @ti.func
    def apply(self, i, v: ti.template()):
        """(M v)_i; zero on Dirichlet rows (v is zero there)."""
        return self.D[i] @ v[i] - self.lower_sum(i, v) - self.upper_sum(i, v)

    @ti.func
    def _initial_residual(self, out: ti.template()):
        """x and b zeroed on the Dirichlet rows, out = b - M x; returns (||b||, ||out||^2, ||out|| / ||b||)."""
        bb = 0.0
        rr = 0.0
        ti.loop_config(serialize=True)  # fixed order: runs are reproducible
        for i in range(self.n):
            if self.fixed[i]:
                self.x[i] = ti.zero(self.x[i])
                self.b[i] = ti.zero(self.b[i])
        ti.loop_config(serialize=True)
        for i in range(self.n):
            out[i] = self.b[i] - self.apply(i, self.x)
            bb += self.b[i].norm_sqr()
            rr += out[i].norm_sqr()
        bnorm = ti.sqrt(bb)
        res = 0.0
        if bnorm > 0.0:
            res = ti.sqrt(rr) / bnorm
        return bnorm, rr, res

    # ------------------------------------------------------------------ Jacobi / plain CG (serial)
    @ti.kernel
    def _solve_jacobi(self, kind: ti.template(), tol: float, max_iter: ti.i32) -> ti.i32:
        bnorm, rr, res = self._initial_residual(self.r)
        it = 0
        if res > tol:
            rz = 0.0
            for i in range(self.n):
                z = self.r[i]
                if ti.static(kind == 1):
                    z = self.r[i] / self.dt[i]
                self.z[i] = z
                self.q[i] = z
                rz += self.r[i].dot(z)
            while it < max_iter and res > tol:
                qAq = 0.0
                for i in range(self.n):
                    v = self.apply(i, self.q)
                    self.Aq[i] = v
                    qAq += self.q[i].dot(v)
                if qAq <= 0.0:
                    break
                a = rz / qAq
                rr = 0.0
                for i in range(self.n):
                    self.x[i] += a * self.q[i]
                    self.r[i] -= a * self.Aq[i]
                    rr += self.r[i].norm_sqr()
                res = ti.sqrt(rr) / bnorm
                it += 1
                if res > tol:
                    rz_new = 0.0
                    for i in range(self.n):
                        z = self.r[i]
                        if ti.static(kind == 1):
                            z = self.r[i] / self.dt[i]
                        self.z[i] = z
                        rz_new += self.r[i].dot(z)
                    beta = rz_new / rz
                    rz = rz_new
                    for i in range(self.n):
                        self.q[i] = self.z[i] + beta * self.q[i]
        self.residual[None] = res
        return it

    # ------------------------------------------------------------------ SSOR with Eisenstat's trick (serial)
    @ti.func
    def _forward(self, v: ti.template(), out: ti.template()):
        """out = (D~ + L)^-1 v  (ascending rows)."""
        for i in range(self.n):
            out[i] = (v[i] + self.lower_sum(i, out)) / self.dt[i]

    @ti.func
    def _backward(self, v: ti.template(), out: ti.template()):
        """out = (D~ + U)^-1 v  (descending rows)."""
        for ii in range(self.n):
            i = self.n - 1 - ii
            out[i] = (v[i] + self.upper_sum(i, out)) / self.dt[i]

    @ti.func
    def _true_residual_norm(self):
        """||b - M x|| from the split residual r^ (in self.r): r = (D~ + L) D~^-1/2 r^."""
        rr = 0.0
        for i in range(self.n):
            self.z[i] = self.r[i] / self.sq[i]
        for i in range(self.n):
            ri = self.dt[i] * self.z[i] - self.lower_sum(i, self.z)
            rr += ri.norm_sqr()
        return ti.sqrt(rr)

    @ti.kernel
    def _solve_ssor(self, tol: float, max_iter: ti.i32) -> ti.i32:
        # r0 = b - M x0 (in Aq); split residual r^ = D~^1/2 (D~ + L)^-1 r0 (in r); q: search direction;
        # Aq: S q; dy: the sum of the steps in y; x stays x0 until x += (D~ + U)^-1 D~^1/2 dy at the end
        bnorm, rr, res = self._initial_residual(self.Aq)
        it = 0
        if res > tol:
            self._forward(self.Aq, self.z)
            hh = 0.0
            for i in range(self.n):
                self.r[i] = self.sq[i] * self.z[i]
                self.q[i] = self.r[i]
                self.dy[i] = ti.zero(self.dy[i])
                hh += self.r[i].norm_sqr()
            # ratio true / split residual, refreshed at every true-residual check
            kappa = ti.sqrt(rr) / ti.max(ti.sqrt(hh), 1e-30)
            rh = hh
            while it < max_iter and res > tol:
                # S q: t = (D~+U)^-1 D~^1/2 q ; z = (D~+L)^-1 (D~^1/2 q + (D - 2 D~) t) ; S q = D~^1/2 (t + z)
                for ii in range(self.n):
                    i = self.n - 1 - ii
                    self.t[i] = (self.sq[i] * self.q[i] + self.upper_sum(i, self.t)) / self.dt[i]
                qSq = 0.0
                for i in range(self.n):
                    ti_ = self.t[i]
                    v = self.sq[i] * self.q[i] + self.D[i] @ ti_ - 2.0 * self.dt[i] * ti_
                    zi = (v + self.lower_sum(i, self.z)) / self.dt[i]
                    self.z[i] = zi
                    sq_ = self.sq[i] * (ti_ + zi)
                    self.Aq[i] = sq_
                    qSq += self.q[i].dot(sq_)
                broke = qSq <= 0.0  # breakdown: stop, with the true residual of where it got to
                rh_new = rh
                if not broke:
                    a = rh / qSq
                    rh_new = 0.0
                    for i in range(self.n):
                        self.dy[i] += a * self.q[i]
                        self.r[i] -= a * self.Aq[i]
                        rh_new += self.r[i].norm_sqr()
                    it += 1
                res = kappa * ti.sqrt(rh_new) / bnorm
                if res <= tol or it >= max_iter or broke:  # one call site: the kernel stays small
                    true_r = self._true_residual_norm()
                    kappa = true_r / ti.max(ti.sqrt(rh_new), 1e-30)
                    res = true_r / bnorm
                if broke:
                    break
                beta = rh_new / rh
                rh = rh_new
                for i in range(self.n):
                    self.q[i] = self.r[i] + beta * self.q[i]
            # x = x0 + (D~ + U)^-1 D~^1/2 dy
            for i in range(self.n):
                self.z[i] = self.sq[i] * self.dy[i]
            self._backward(self.z, self.t)
            for i in range(self.n):
                self.x[i] += self.t[i]
        self.residual[None] = res
        return it

    @ti.kernel
    def apply_to(self, v: ti.template(), out: ti.template(), d0: float, use_rule: ti.template()):
        """out = M v on the unfixed rows (fixed rows: out = 0), straight from the neighbour table;
        for tests and diagnostics."""
        for i in range(self.n):
            out[i] = ti.zero(out[i])
            if not self.fixed[i]:
                acc = d0 * v[i]
                for k in range(self.nb.nn[i]):
                    j = self.nb.nbr[i, k]
                    s = self.st.src[j]
                    y = ti.zero(v[i])
                    if not self.fixed[s]:
                        if ti.static(use_rule):
                            y = self.st.A[j] @ v[s]
                        else:
                            y = v[s]
                    acc += self.w[i, k] * (v[i] - y)
                out[i] = acc

    def solve(self, d0: float, use_rule: bool, preconditioner: str, omega: float, tol: float,
              max_iter: int) -> tuple[int, float]:
        """Solve M x = b from the current x (warm start). Returns (iterations, relative residual)."""
        kind = PRECONDITIONERS[preconditioner]
        self._compact(d0, use_rule, omega if kind == 2 else 1.0)
        if kind == 2:
            it = self._solve_ssor(tol, max_iter)
        else:
            it = self._solve_jacobi(kind, tol, max_iter)
        self.iterations = it
        return it, float(self.residual[None])
