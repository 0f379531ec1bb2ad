"""The implicit systems' matrix on the neighbour table, and its compacted (CSR) form.

Both implicit systems of the step (method.md section 7, eq. (33)) have, for fluid row i,

    (M x)_i = (d0 + s_i) x_i + diag(e_i) x_i + sum_k w_ik (x_i - A_k x_src(k))

over the neighbours k of i (fluid or image), ``src(k)`` the fluid particle that k images, A_k its
rule (I for fluid neighbours and ghosts; 0, -I or a reflection for wall mirrors), s_i a
diagonal shift (the blended free surface, eq. (14)) and e_i a per-component diagonal (only where
the operator is built with ``row_diag``: the axisymmetric viscous rows, eq. (53)). Dirichlet rows (``fixed``) are masked out.

The solver writes the weights ``w`` per neighbour slot; :meth:`RowOperator.compact` turns the
table into per-row diagonal blocks D_i (a row's own images land there) and couplings in CSR form:
all rows' lower couplings (to lower-numbered unknowns) first, in row order, then all upper ones;
within a row's part the couplings without a matrix rule come first, those with one (free-slip
mirrors) after, in a loop of their own. M = L + D + U. A coupling whose rule is a multiple a I
(no slip -I, the paper's 0) becomes a plain coupling of weight w a. This layout keeps the sweeps
streaming memory front to back and keeps the 2x2 product out of the common coupling's loop (a
branch on the rule inside it made every coupling several times slower).
"""

import taichi as ti

from ..neighbors import exclusive_scan


@ti.data_oriented
class RowOperator:
    def __init__(self, state, nbrs, dim: int, row_diag: bool = False):
        self.st = state
        self.nb = nbrs
        self.n = n = state.n_fluid
        self.dim = dim
        self.width = width = nbrs.width
        self.w = ti.field(float, shape=(n, width))      # assembled by the solver, per neighbour slot
        self.fixed = ti.field(ti.i32, shape=n)          # Dirichlet rows (x = 0)
        self.shift = ti.field(float, shape=n)           # s_i, added to row i's diagonal
        self.row_diag = bool(row_diag)                  # (compile-time)
        self.e = ti.Vector.field(dim, float, shape=n if row_diag else 1)  # e_i, per component
        self.D = ti.Matrix.field(dim, dim, float, shape=n)
        self.dtil = ti.field(float, shape=n)            # D~_i = tr(D_i) / (dim omega) (Jacobi: omega = 1)
        self.sq = ti.field(float, shape=n)              # sqrt(D~_i)
        self.cs = ti.field(ti.i32)      # a coupling's source unknown
        self.cw = ti.field(float)       # ... its weight (the block is -w A)
        if dim > 1:
            self.cr = ti.field(ti.i32)  # ... the image slot whose rule A applies (-1: a multiple of I)
            ti.root.dense(ti.i, n * width).place(self.cs, self.cw, self.cr)
            self.img_a = ti.field(float, shape=max(1, state.image_capacity))  # a of a rule a I; 2: a matrix
        else:
            ti.root.dense(ti.i, n * width).place(self.cs, self.cw)
        self.n_lo = ti.field(ti.i32, shape=n)   # row i's lower couplings ...
        self.n_up = ti.field(ti.i32, shape=n)   # ... upper ones
        self.n_lr = ti.field(ti.i32, shape=n)   # ... of them with a matrix rule
        self.n_ur = ti.field(ti.i32, shape=n)
        # row i's lower couplings: [lo_ptr[i], lo_ptr[i + 1]), those with a matrix rule from
        # lr_ptr[i]; the upper ones likewise (up_ptr, ur_ptr)
        self.lo_ptr = ti.field(ti.i32, shape=n + 1)
        self.lr_ptr = ti.field(ti.i32, shape=n)
        self.up_ptr = ti.field(ti.i32, shape=n + 1)
        self.ur_ptr = ti.field(ti.i32, shape=n)

    # ------------------------------------------------------------------ compaction (parallel)
    @ti.func
    def _row(self, i, d0, use_rule: ti.template(), write: ti.template()):
        """Row i of M from the assembled table: the diagonal block and the coupling counts (lower,
        lower with a rule, upper, upper with a rule); with ``write``, the couplings go to their
        CSR slots (and the diagonal is not computed). The diagonal is scalar but for a row's own
        images with a matrix rule, which a second loop adds for those rows only."""
        I = ti.Matrix.identity(float, self.dim)
        D = I
        lo, lr, up, ur = 0, 0, 0, 0
        if not self.fixed[i]:
            wsum = 0.0      # sum of w_ik: the diagonal's coupling part
            own = 0.0       # the row's own images with a rule a I: w a back off the diagonal
            own_rule = 0    # ... and with a matrix rule
            for k in range(self.nb.nn[i]):
                j = self.nb.nbr[i, k]
                s = self.st.src[j]
                w = self.w[i, k]
                wsum += w
                rule = -1
                wc = w  # the coupling's weight: w, or w a for a rule A = a I
                if ti.static(use_rule and self.dim > 1):
                    if j >= self.n:
                        a = self.img_a[j - self.n]
                        if a > 1.5:
                            rule = j
                        else:
                            wc = w * a
                if s == i:
                    if rule >= 0:
                        own_rule = 1
                    else:
                        own += wc
                elif not self.fixed[s] and wc != 0.0:  # w = 0 beyond the pair's own support
                    slot = 0
                    if s < i:
                        if rule >= 0:
                            if ti.static(write):
                                slot = self.lr_ptr[i] + lr
                            lr += 1
                        else:
                            if ti.static(write):
                                slot = self.lo_ptr[i] + lo
                            lo += 1
                    else:
                        if rule >= 0:
                            if ti.static(write):
                                slot = self.ur_ptr[i] + ur
                            ur += 1
                        else:
                            if ti.static(write):
                                slot = self.up_ptr[i] + up
                            up += 1
                    if ti.static(write):
                        self.cs[slot] = s
                        self.cw[slot] = wc
                        if ti.static(self.dim > 1):
                            self.cr[slot] = rule
            if ti.static(not write):
                D = (d0 + self.shift[i] + wsum - own) * I
                if ti.static(self.row_diag):
                    for a in ti.static(range(self.dim)):
                        D[a, a] += self.e[i][a]
                if ti.static(use_rule and self.dim > 1):
                    if own_rule:
                        for k in range(self.nb.nn[i]):
                            j = self.nb.nbr[i, k]
                            if j >= self.n:
                                if self.st.src[j] == i and self.img_a[j - self.n] > 1.5:
                                    D -= self.w[i, k] * self.rule(j)
        return D, lo, lr, up, ur

    @ti.kernel
    def compact(self, d0: float, use_rule: ti.template(), omega: float):
        """The CSR form of the assembled table (d0: the diagonal's constant; use_rule: apply the
        images' rules; omega: the SSOR relaxation D~ = tr(D) / (dim omega), 1 for Jacobi)."""
        self.compact_f(d0, use_rule, omega)

    @ti.func
    def compact_f(self, d0, use_rule: ti.template(), omega):
        """:meth:`compact` inside another kernel (two parallel passes around a serial prefix sum)."""
        if ti.static(use_rule and self.dim > 1):
            ti.loop_config(serialize=True)  # a few hundred images: the thread pool's wake-up costs more
            for j in range(self.st.n_img[None]):
                A = self.st.A[self.n + j]
                a = 2.0
                if A[0, 1] == 0.0 and A[1, 0] == 0.0 and A[0, 0] == A[1, 1]:
                    a = A[0, 0]
                self.img_a[j] = a
        for i in range(self.n):
            D, lo, lr, up, ur = self._row(i, d0, use_rule, False)
            self.D[i] = D
            d = D.trace() / self.dim
            if d <= 0.0:
                d = 1.0
            self.dtil[i] = d / omega
            self.sq[i] = ti.sqrt(d / omega)
            self.n_lo[i] = lo + lr
            self.n_lr[i] = lr
            self.n_up[i] = up + ur
            self.n_ur[i] = ur
        exclusive_scan(self.n_lo, self.lo_ptr, self.n, 0)
        exclusive_scan(self.n_up, self.up_ptr, self.n, self.lo_ptr[self.n])
        for i in range(self.n):
            self.lr_ptr[i] = self.lo_ptr[i + 1] - self.n_lr[i]
            self.ur_ptr[i] = self.up_ptr[i + 1] - self.n_ur[i]
            self._row(i, d0, use_rule, True)

    # ------------------------------------------------------------------ products on the CSR form
    @ti.func
    def rule(self, j):
        """The rule matrix of image slot j, cut to the unknowns' dimension."""
        A = ti.Matrix.zero(float, self.dim, self.dim)
        for a in ti.static(range(self.dim)):
            for c in ti.static(range(self.dim)):
                A[a, c] = self.st.A[j][a, c]
        return A

    @ti.func
    def block(self, k, I):
        """w_ik A_k as a dim x dim block (minus the off-diagonal block of coupling k)."""
        B = self.cw[k] * I
        if ti.static(self.dim > 1):
            if self.cr[k] >= 0:
                B = self.cw[k] * self.rule(self.cr[k])
        return B

    @ti.func
    def _sum(self, v: ti.template(), k0, kr, k1):
        """Sum of the couplings k0 .. k1 - 1 applied to v (those from kr on with their rule)."""
        acc = ti.zero(v[0])
        for k in range(k0, kr):
            acc += self.cw[k] * v[self.cs[k]]
        if ti.static(self.dim > 1):
            for k in range(kr, k1):
                acc += self.cw[k] * (self.rule(self.cr[k]) @ v[self.cs[k]])
        return acc

    @ti.func
    def lower_sum(self, i, v: ti.template()):
        """-(L v)_i."""
        kr = self.lo_ptr[i + 1]
        if ti.static(self.dim > 1):
            kr = self.lr_ptr[i]
        return self._sum(v, self.lo_ptr[i], kr, self.lo_ptr[i + 1])

    @ti.func
    def upper_sum(self, i, v: ti.template()):
        """-(U v)_i."""
        kr = self.up_ptr[i + 1]
        if ti.static(self.dim > 1):
            kr = self.ur_ptr[i]
        return self._sum(v, self.up_ptr[i], kr, self.up_ptr[i + 1])

    @ti.func
    def apply(self, i, v: ti.template()):
        """(M v)_i; zero on Dirichlet rows (v is zero there)."""
        return self.D[i] @ v[i] - self.lower_sum(i, v) - self.upper_sum(i, v)

    @ti.func
    def forward(self, v: ti.template(), out: ti.template()):
        """out = (D~ + L)^-1 v  (ascending rows, serial)."""
        for i in range(self.n):
            out[i] = (v[i] + self.lower_sum(i, out)) / self.dtil[i]

    @ti.func
    def backward(self, v: ti.template(), out: ti.template()):
        """out = (D~ + U)^-1 v  (descending rows, serial)."""
        for ii in range(self.n):
            i = self.n - 1 - ii
            out[i] = (v[i] + self.upper_sum(i, out)) / self.dtil[i]

    @ti.kernel
    def apply_to(self, v: ti.template(), out: ti.template(), d0: float, use_rule: ti.template()):
        """out = M v on the unfixed rows (fixed rows: out = 0), straight from the neighbour table
        (not the CSR form): the reference the tests hold the compaction to."""
        for i in range(self.n):
            out[i] = ti.zero(out[i])
            if not self.fixed[i]:
                acc = d0 * v[i]
                if ti.static(self.row_diag):
                    acc += self.e[i] * v[i]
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
