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

The whole solve is one kernel (a serial loop of serial sweeps): one launch per solve, no Python
in the loop, and it admits the (sequential) SSOR preconditioner. Unknowns are vectors of
dimension D (1 for pressure, 2 for velocity): one CG over all D*N values.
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
        n = self.n
        self.x = ti.Vector.field(dim, float, shape=n)
        self.b = ti.Vector.field(dim, float, shape=n)
        self.r = ti.Vector.field(dim, float, shape=n)
        self.z = ti.Vector.field(dim, float, shape=n)
        self.q = ti.Vector.field(dim, float, shape=n)
        self.Aq = ti.Vector.field(dim, float, shape=n)
        self.diag = ti.field(float, shape=n)
        self.fixed = ti.field(ti.i32, shape=n)
        self.w = ti.field(float, shape=(n, nbrs.width))
        self.residual = ti.field(float, shape=())
        self.iterations = 0

    # ------------------------------------------------------------------ helpers (serial)
    @ti.func
    def coupling(self, i, k, v: ti.template(), use_rule: ti.template()):
        """(src, A_k v[src]) of neighbour k of row i; zero where the source is fixed (Dirichlet)."""
        j = self.nb.nbr[i, k]
        s = self.st.src[j]
        y = ti.zero(v[i])
        if not self.fixed[s]:
            if ti.static(use_rule):
                y = self.st.A[j] @ v[s]
            else:
                y = v[s]
        return s, y

    @ti.func
    def apply(self, i, v: ti.template(), d0, use_rule: ti.template()):
        acc = d0 * v[i]
        for k in range(self.nb.nn[i]):
            s, y = self.coupling(i, k, v, use_rule)
            acc += self.w[i, k] * (v[i] - y)
        return acc

    @ti.func
    def precondition(self, kind: ti.template(), omega, use_rule: ti.template()):
        if ti.static(kind == 0):
            for i in range(self.n):
                self.z[i] = self.r[i]
        elif ti.static(kind == 1):
            for i in range(self.n):
                self.z[i] = self.r[i] / self.diag[i]
        else:
            # SSOR: (D + wL) y = r ; (D + wU) z = D y ; z *= w (2 - w)
            for i in range(self.n):
                acc = self.r[i]
                for k in range(self.nb.nn[i]):
                    s, y = self.coupling(i, k, self.z, use_rule)
                    if s < i:
                        acc += omega * self.w[i, k] * y
                self.z[i] = acc / self.diag[i]
                if self.fixed[i]:
                    self.z[i] = ti.zero(self.z[i])
            for ii in range(self.n):
                i = self.n - 1 - ii
                acc = self.diag[i] * self.z[i]
                for k in range(self.nb.nn[i]):
                    s, y = self.coupling(i, k, self.z, use_rule)
                    if s > i:
                        acc += omega * self.w[i, k] * y
                self.z[i] = acc / self.diag[i]
                if self.fixed[i]:
                    self.z[i] = ti.zero(self.z[i])
            for i in range(self.n):
                self.z[i] *= omega * (2.0 - omega)

    # ------------------------------------------------------------------ kernels
    @ti.kernel
    def _diag(self, d0: float, use_rule: ti.template()):
        for i in range(self.n):
            d = d0
            for k in range(self.nb.nn[i]):
                j = self.nb.nbr[i, k]
                if self.st.src[j] == i:
                    a = 1.0  # own image: its coupling lands on the diagonal, (I - A) ~ (1 - tr A / 2)
                    if ti.static(use_rule):
                        a = 0.5 * self.st.A[j].trace()
                    d += self.w[i, k] * (1.0 - a)
                else:
                    d += self.w[i, k]
            self.diag[i] = d if d > 0.0 else 1.0

    @ti.kernel
    def _solve(self, d0: float, use_rule: ti.template(), kind: ti.template(), omega: float,
               tol: float, max_iter: ti.i32) -> ti.i32:
        # r = b - A x, masked rows zero
        bb = 0.0
        ti.loop_config(serialize=True)  # fixed order: runs are reproducible
        for i in range(self.n):
            if self.fixed[i]:
                self.x[i] = ti.zero(self.x[i])
                self.r[i] = ti.zero(self.r[i])
                self.b[i] = ti.zero(self.b[i])
            else:
                self.r[i] = self.b[i] - self.apply(i, self.x, d0, use_rule)
            bb += self.b[i].norm_sqr()
        bnorm = ti.sqrt(bb)
        it = 0
        rr = 0.0
        ti.loop_config(serialize=True)  # fixed order: runs are reproducible
        for i in range(self.n):
            rr += self.r[i].norm_sqr()
        res = 0.0
        if bnorm > 0.0:
            res = ti.sqrt(rr) / bnorm
        if res > tol:
            self.precondition(kind, omega, use_rule)
            rz = 0.0
            for i in range(self.n):
                self.q[i] = self.z[i]
                rz += self.r[i].dot(self.z[i])
            while it < max_iter and res > tol:
                qAq = 0.0
                for i in range(self.n):
                    v = ti.zero(self.x[i])
                    if not self.fixed[i]:
                        v = self.apply(i, self.q, d0, use_rule)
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
                    self.precondition(kind, omega, use_rule)
                    rz_new = 0.0
                    for i in range(self.n):
                        rz_new += self.r[i].dot(self.z[i])
                    beta = rz_new / rz
                    rz = rz_new
                    for i in range(self.n):
                        self.q[i] = self.z[i] + beta * self.q[i]
        self.residual[None] = res
        return it

    @ti.kernel
    def apply_to(self, v: ti.template(), out: ti.template(), d0: float, use_rule: ti.template()):
        """out = M v on the unfixed rows (fixed rows: out = 0); for tests and diagnostics."""
        for i in range(self.n):
            out[i] = ti.zero(out[i])
            if not self.fixed[i]:
                out[i] = self.apply(i, v, d0, use_rule)

    def solve(self, d0: float, use_rule: bool, preconditioner: str, omega: float, tol: float,
              max_iter: int) -> tuple[int, float]:
        """Solve A x = b from the current x (warm start). Returns (iterations, relative residual)."""
        self._diag(d0, use_rule)
        it = self._solve(d0, use_rule, PRECONDITIONERS[preconditioner], omega, tol, max_iter)
        self.iterations = it
        return it, float(self.residual[None])
