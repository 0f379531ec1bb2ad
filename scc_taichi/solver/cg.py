"""Preconditioned conjugate gradient on the particle neighbour table (method.md section 7).

A solve is one kernel (a serial loop of serial sweeps): one launch per solve, no Python in the
loop. Two loops, one per form of the preconditioned system:

- :meth:`CG._ssor`: SSOR with Eisenstat's trick (Eisenstat 1981, eq. (35)): CG on the split
  system S y = c, S = D~^1/2 (D~ + L)^-1 M (D~ + U)^-1 D~^1/2, whose product S v costs one
  backward and one forward sweep, the work of one mat-vec;
- :meth:`CG._pcg`: CG with z = P^-1 r for Jacobi, deflated Jacobi and deflated SSOR (eq. (36));
  the flexible (Polak-Ribiere) beta, since the f32 coarse correction is not exactly the same
  linear map at every iteration.

Both stop on the true residual ||b - M x|| / ||b|| (eq. (39)): the f32 recursion drifts, so once
it meets the tolerance the residual is recomputed (and the deflated / Jacobi CG restarted from it,
up to 4 times). Unknowns are vectors of dimension dim (1: pressure, 2: velocity): one CG over all
dim * N values.
"""

import taichi as ti

from .operator import RowOperator
from .precond import DEFLATED, PRECONDITIONERS, SSOR, SSOR_DEFLATED, Deflation

RESTARTS = 4  # recomputations of the true residual in a Jacobi / deflated solve


@ti.data_oriented
class CG:
    def __init__(self, state, nbrs, dim: int, deflation_cell: float = 0.0, row_diag: bool = False):
        """dim: 1 (pressure) or 2 (velocity); deflation_cell > 0: the deflated preconditioners'
        aggregate edge [m] (0: none); row_diag: rows with a per-component diagonal (RowOperator)."""
        self.n = n = state.n_fluid
        self.dim = dim
        self.op = RowOperator(state, nbrs, dim, row_diag)
        self.defl = Deflation(self.op, deflation_cell) if deflation_cell > 0 else None
        self.has_coarse = self.defl is not None  # (compile-time in kernels that set the space up)
        self.x = ti.Vector.field(dim, float, shape=n)
        self.b = ti.Vector.field(dim, float, shape=n)
        self.r = ti.Vector.field(dim, float, shape=n)
        self.z = ti.Vector.field(dim, float, shape=n)
        self.q = ti.Vector.field(dim, float, shape=n)
        self.Aq = ti.Vector.field(dim, float, shape=n)
        self.t = ti.Vector.field(dim, float, shape=n)
        self.dy = ti.Vector.field(dim, float, shape=n)
        self.residual = ti.field(float, shape=())
        self.it_f = ti.field(ti.i32, shape=())      # iterations and coarse unknowns of a solve or a
        self.coarse_k = ti.field(ti.i32, shape=())  # coarse space set up inside another kernel
        self.coarse = 0  # coarse unknowns of the last prepared solve (0: not deflated)

    # ------------------------------------------------------------------ the public operations
    def solve(self, d0: float, use_rule: bool, preconditioner: str, omega: float, tol: float,
              max_iter: int) -> tuple[int, float]:
        """Solve M x = b from the current x (warm start). Returns (iterations, relative residual)."""
        return self.iterate(self.prepare(d0, use_rule, preconditioner, omega), tol, max_iter)

    def prepare(self, d0: float, use_rule: bool, preconditioner: str, omega: float) -> int:
        """Compact M (and set up the coarse space); returns the preconditioner kind to iterate
        with: a deflated kind falls back to SSOR where deflation is not possible."""
        kind = PRECONDITIONERS[preconditioner]
        self.op.compact(d0, use_rule, omega if kind >= SSOR else 1.0)
        return self.deflate(kind)

    def deflate(self, kind: int, coarse: int | None = None) -> int:
        """On the compacted M: the coarse space of a deflated kind (``coarse``: its unknowns where
        another kernel set it up); returns the kind to iterate with (SSOR where deflation is not
        possible)."""
        self.coarse = 0
        if kind >= DEFLATED:
            if coarse is None:
                coarse = self.defl.prepare() if self.has_coarse else 0
            self.coarse = coarse
            kind = kind if coarse else SSOR
        return kind

    def iterate(self, kind: int, tol: float, max_iter: int) -> tuple[int, float]:
        """The CG on the compacted M (see prepare) from the current x."""
        if kind == SSOR:
            it = self._solve_ssor(tol, max_iter)
        else:
            it = self._solve_pcg(kind, tol, max_iter, self.coarse)
        return it, float(self.residual[None])

    # ------------------------------------------------------------------ shared pieces
    @ti.func
    def _initial_residual(self, out: ti.template()):
        """x and b zeroed on the Dirichlet rows, out = b - M x; returns (||b||, ||out||^2, ||out|| / ||b||)."""
        bb = 0.0
        rr = 0.0
        ti.loop_config(serialize=True)  # fixed order: runs are reproducible
        for i in range(self.n):
            if self.op.fixed[i]:
                self.x[i] = ti.zero(self.x[i])
                self.b[i] = ti.zero(self.b[i])
        ti.loop_config(serialize=True)
        for i in range(self.n):
            out[i] = self.b[i] - self.op.apply(i, self.x)
            bb += self.b[i].norm_sqr()
            rr += out[i].norm_sqr()
        bnorm = ti.sqrt(bb)
        res = 0.0
        if bnorm > 0.0:
            res = ti.sqrt(rr) / bnorm
        return bnorm, rr, res

    @ti.func
    def _recompute_residual(self):
        """r = b - M x (serial, inside a solve); returns ||r||."""
        rr = 0.0
        for i in range(self.n):
            self.r[i] = self.b[i] - self.op.apply(i, self.x)
            rr += self.r[i].norm_sqr()
        return ti.sqrt(rr)

    # ------------------------------------------------------------------ SSOR, Eisenstat's form
    @ti.kernel
    def _solve_ssor(self, tol: float, max_iter: ti.i32) -> ti.i32:
        return self._ssor(tol, max_iter)

    @ti.func
    def _true_residual_norm(self):
        """||b - M x|| from the split residual r^ (in self.r): r = (D~ + L) D~^-1/2 r^."""
        op = self.op
        rr = 0.0
        for i in range(self.n):
            self.z[i] = self.r[i] / op.sq[i]
        for i in range(self.n):
            ri = op.dtil[i] * self.z[i] - op.lower_sum(i, self.z)
            rr += ri.norm_sqr()
        return ti.sqrt(rr)

    @ti.func
    def _ssor(self, tol, max_iter):
        """The SSOR-preconditioned CG (serial); returns the iterations, the relative residual goes
        to ``residual``."""
        # r0 = b - M x0 (in Aq); split residual r^ = D~^1/2 (D~ + L)^-1 r0 (in r); q: search direction;
        # Aq: S q; dy: the sum of the steps in y; x stays x0 until x += (D~ + U)^-1 D~^1/2 dy at the end
        op = self.op
        bnorm, rr, res = self._initial_residual(self.Aq)
        it = 0
        if res > tol:
            op.forward(self.Aq, self.z)
            hh = 0.0
            for i in range(self.n):
                self.r[i] = op.sq[i] * self.z[i]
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
                    self.t[i] = (op.sq[i] * self.q[i] + op.upper_sum(i, self.t)) / op.dtil[i]
                qSq = 0.0
                for i in range(self.n):
                    ti_ = self.t[i]
                    v = op.sq[i] * self.q[i] + op.D[i] @ ti_ - 2.0 * op.dtil[i] * ti_
                    zi = (v + op.lower_sum(i, self.z)) / op.dtil[i]
                    self.z[i] = zi
                    sq_ = op.sq[i] * (ti_ + zi)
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
                self.z[i] = op.sq[i] * self.dy[i]
            op.backward(self.z, self.t)
            for i in range(self.n):
                self.x[i] += self.t[i]
        self.residual[None] = res
        return it

    # ------------------------------------------------------------------ Jacobi, deflated Jacobi, deflated SSOR
    @ti.func
    def _precondition(self, kind: ti.template(), K):
        """z = P^-1 r (eq. (36)): Jacobi z = D~^-1 r (kind 1); with the coarse correction (3, 4),
        z = y - Z E^-1 ((M Z)^T y - Z^T r), y = D~^-1 r (3) or y = (D~ + U)^-1 D~ (D~ + L)^-1 r
        (4, whose M z goes to dy: M y = (D - D~) y + D~ w' - L y with (D~ + L) w' = r, minus
        (M Z) mu)."""
        op = self.op
        if ti.static(kind == SSOR_DEFLATED):
            op.forward(self.r, self.t)
            for i in range(self.n):
                self.t[i] = op.dtil[i] * self.t[i]
            op.backward(self.t, self.z)
            for i in range(self.n):
                self.dy[i] = op.D[i] @ self.z[i] - op.dtil[i] * self.z[i] + self.t[i] - op.lower_sum(i, self.z)
        else:
            for i in range(self.n):
                self.z[i] = self.r[i] / op.dtil[i]
        if ti.static(kind >= DEFLATED):
            self.defl.solve(self.z, self.r, K, 1)
            for i in range(self.n):
                self.z[i] -= self.defl.prolong(i, self.z[i])
                if ti.static(kind == SSOR_DEFLATED):
                    self.dy[i] -= self.defl.mz_prolong(i, self.z[i])  # M z = M y - (M Z) mu

    @ti.kernel
    def _solve_pcg(self, kind: ti.template(), tol: float, max_iter: ti.i32, K: ti.i32) -> ti.i32:
        return self._pcg(kind, tol, max_iter, K)

    @ti.func
    def _pcg(self, kind: ti.template(), tol, max_iter, K):
        """The CG with z = P^-1 r (kinds 1, 3, 4); returns the iterations."""
        bnorm, rr, res = self._initial_residual(self.r)
        it = 0
        if res > tol:
            if ti.static(kind >= DEFLATED):
                # start with Z^T r = 0: x += Z E^-1 Z^T r
                self.defl.solve(self.r, self.r, K, 0)
                for i in range(self.n):
                    self.x[i] += self.defl.prolong(i, self.x[i])
                res = self._recompute_residual() / bnorm
            restarts = 0
            while it < max_iter and res > tol and restarts < RESTARTS:
                # r is the true residual here: from x0, or recomputed after the recursion met tol
                self._precondition(kind, K)
                rz = 0.0
                for i in range(self.n):
                    self.q[i] = self.z[i]
                    if ti.static(kind == SSOR_DEFLATED):
                        self.Aq[i] = self.dy[i]
                    rz += self.r[i].dot(self.z[i])
                while it < max_iter and res > tol:
                    qAq = 0.0
                    for i in range(self.n):
                        v = self.Aq[i]  # kind 4: M q by its recursion
                        if ti.static(kind != SSOR_DEFLATED):
                            v = self.op.apply(i, self.q)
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
                        self._precondition(kind, K)
                        rz_new = 0.0
                        zAq = 0.0
                        for i in range(self.n):
                            rz_new += self.r[i].dot(self.z[i])
                            zAq += self.z[i].dot(self.Aq[i])
                        beta = -a * zAq / rz  # Polak-Ribiere: z'(r' - r) / z.r, r' - r = -a M q
                        rz = rz_new
                        for i in range(self.n):
                            self.q[i] = self.z[i] + beta * self.q[i]
                            if ti.static(kind == SSOR_DEFLATED):
                                self.Aq[i] = self.dy[i] + beta * self.Aq[i]
                res = self._recompute_residual() / bnorm
                restarts += 1
        self.residual[None] = res
        return it
