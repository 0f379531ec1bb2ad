"""Preconditioned conjugate gradient on the particle neighbour table, in Taichi kernels.

Both implicit systems of the step have the same shape. For fluid row i,

    (M x)_i = d0 x_i + sum_k w_ik (x_i - A_k x_{src(k)})

over the neighbours k of i (fluid or image), where ``src(k)`` is the fluid particle that k
images and ``A_k`` its velocity rule (I for fluid neighbours and ghosts; 0, -I or a reflection
for wall mirrors). With ``w_ik >= 0``, symmetric A_k of norm <= 1, M is symmetric (mirror pairs
are reflections, so |r_i - r_m(j)| = |r_j - r_m(i)|; not exactly next to the end of a wall
segment, where one of a pair has an image and the other not) and diagonally dominant.

- PPE: d0 = 0, A = 1, w_ik = -2 m F_ik / rho^2; rows on the free surface are Dirichlet
  (x = 0) and are masked out, which makes M positive definite.
- implicit viscosity: d0 = 1, w_ik = -dt m (mu_i + mu_k) F_ik / rho^2, A_k from the wall rule.

Before a solve the assembled table is compacted (two parallel passes around a serial prefix
sum): per row the exact diagonal block D_i (own images land there), and the couplings in CSR
form, one record (source index, weight and, for dim > 1, the rule slot) per coupling, all rows'
lower couplings (to lower-numbered unknowns) first, in row order, then all rows' upper ones;
within a row's part the couplings without a rule come before those with one, which have a loop
of their own. Couplings to Dirichlet rows are dropped. M = L + D + U. Each sweep streams its part
front to back. (The table's own layout, ELL rows of the table width with the rule chosen by a
branch per coupling, made the viscous SSOR iteration 9.2 ms at 2 mm on an Intel Xeon VM whose
memory beyond L2 answers in ~110 ns; this layout: 1.4 ms. A 2x2 product inside a branch of an
inner loop costs ~14 ns per coupling there whether or not it is taken: LLVM vectorises the loop
with masked gathers.)

The solve is one kernel (a serial loop of serial sweeps): one launch per solve, no Python in the
loop. Preconditioners:

- ``jacobi``: z = r / d, d = tr(D_i) / dim; one mat-vec per iteration. Like every
  preconditioner here it stops on the true residual ||b - M x|| / ||b||: after the recursion
  meets the tolerance, r is recomputed and the CG restarted from it (up to 4 times).
- ``ssor``: symmetric SOR, P = (D~ + L) D~^-1 (D~ + U), D~ = d / omega, applied with
  Eisenstat's trick (Eisenstat 1981): CG runs on the split system
  S y = c, S = D~^1/2 (D~ + L)^-1 M (D~ + U)^-1 D~^1/2, whose product S v costs one backward
  sweep over the upper couplings and one forward sweep over the lower ones, together the
  work of one mat-vec, instead of the three of a plain SSOR-PCG iteration. The stopping test
  is on the true residual ||b - M x|| / ||b|| (recovered from the split residual by a half sweep),
  the same as for Jacobi.

- ``deflated``: Jacobi with a coarse correction, A-DEF2 of Tang, Nabben, Vuik & Erlangga
  (2009) (deflation after Saad, Yeung, Erhel & Guyomarc'h 2000): the unknowns are grouped into
  aggregates (square cells of ``deflation_cells`` dx, doubled until at most ``KMAX`` coarse
  unknowns), Z is their piecewise-constant indicator, E = Z^T M Z, and the search directions are
  corrected by the coarse solve at every iteration. The smooth modes that SSOR-CG
  spends its plateau on (the pile's slowest pressure modes) go in the coarse solve instead: PPE
  iterations in the collapse 54 (SSOR) -> 22 at 2 mm and 75 -> 24 at 1.4 mm, each one mat-vec
  plus the coarse work; a solve also pays the setup (M Z, E and its LU factors). The
  viscous system gains little (SSOR 9.9 / 47 -> 15.5 / 42 iterations in the collapse / the
  creeping phase). M Z is stored by rows (built in parallel) and (M Z)^T stands in for Z^T M,
  which differ next to the end of a mirror wall: inside A-DEF2 that only perturbs the
  preconditioner (projecting the search directions with it, Saad et al.'s form, diverges), and
  the Polak-Ribiere beta keeps the CG going under it. E is factored (LU without pivoting, f64,
  in a serial kernel) once per solve and each coarse solve is two triangular solves. The caller
  keeps a singular system (a closed domain's PPE) on SSOR; an aggregate overflow or a pivot that
  is not positive falls back to SSOR.

- ``ssor_deflated``: the same coarse correction around SSOR instead of Jacobi (A-DEF2 with
  y = P_SSOR^-1 r = (D~ + U)^-1 D~ (D~ + L)^-1 r, one forward and one backward sweep). The
  creeping slump's viscous system (dt mu_0 / (rho h^2) ~ 1e4-1e5 over a pile ~18 particles deep)
  leaves SSOR-CG ~50 iterations of smooth error that piecewise-constant aggregates hold: 2 mm,
  60 s: SSOR (Eisenstat) 66 iterations, Jacobi deflated 48, SSOR deflated 23. Without Eisenstat's
  trick M q would cost a third sweep; instead M z comes from the sweeps, M y = (D - D~) y +
  D~ w' - L y with (D~ + U) y = D~ w' (the lower half of a mat-vec), M z = M y - (M Z) mu, and
  M q = M z + beta M q_old: an iteration streams the couplings 1.5 times (Eisenstat's SSOR 1).

Unknowns are vectors of dimension D (1 for pressure, 2 for velocity): one CG over all D*N values.
"""

import math
import time

import taichi as ti

from ..neighbors import exclusive_scan

PRECONDITIONERS = {"none": 0, "jacobi": 1, "ssor": 2, "deflated": 3, "ssor_deflated": 4}
KMAX = 400   # coarse unknowns (aggregates x dim) at most: E is factored dense
NS = 9       # aggregates a row of M Z touches at most (aggregate edge >= 2 supports)
PROBE = 50               # the two-thread CG's other mode is timed every PROBE eligible solves
SPIN_LIMIT = 50_000_000  # a two-thread solve's barrier waits at most this many polls (~1-2 s)


@ti.data_oriented
class CG:
    def __init__(self, state, nbrs, dim: int, deflation_cell: float = 0.0):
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
        self.shift = ti.field(float, shape=n)           # added to row i's diagonal (the blended surface)
        self.w = ti.field(float, shape=(n, width))      # assembled by the solver, per neighbour slot
        # compacted rows: lower couplings in [0, n_lo), upper ones in [width - n_up, width)
        self.D = ti.Matrix.field(dim, dim, float, shape=n)
        self.dt = ti.field(float, shape=n)               # D~_i = tr(D_i) / (dim omega)
        self.sq = ti.field(float, shape=n)               # sqrt(D~_i)
        # couplings in CSR, one record (source, weight[, rule]) per coupling: all rows' lower parts
        # in row order, then all upper parts; each sweep streams its part front to back
        self.cs = ti.field(ti.i32)      # source unknown
        self.cw = ti.field(float)       # weight w_ik (the block is -w_ik A_k)
        if dim > 1:
            self.cr = ti.field(ti.i32)  # image slot whose rule A applies, -1: identity
            ti.root.dense(ti.i, n * width).place(self.cs, self.cw, self.cr)
        else:
            ti.root.dense(ti.i, n * width).place(self.cs, self.cw)
        self.n_lo = ti.field(ti.i32, shape=n)
        self.n_up = ti.field(ti.i32, shape=n)
        self.n_lr = ti.field(ti.i32, shape=n)         # ... of them with a rule (dim > 1)
        self.n_ur = ti.field(ti.i32, shape=n)
        # row i's lower couplings: [lo_ptr[i], lo_ptr[i + 1]), those with a matrix rule A_k last,
        # from lr_ptr[i]; the upper ones likewise (up_ptr, ur_ptr). The matrix-rule couplings
        # (free-slip mirrors, a few %) have a loop of their own: a branch on the rule inside the one
        # loop made every coupling ~4x slower (13 vs 3.6 ns in a micro-benchmark on an Intel Xeon)
        self.lo_ptr = ti.field(ti.i32, shape=n + 1)
        self.lr_ptr = ti.field(ti.i32, shape=n)
        self.up_ptr = ti.field(ti.i32, shape=n + 1)
        self.ur_ptr = ti.field(ti.i32, shape=n)
        self.residual = ti.field(float, shape=())
        if dim > 1:  # per image: a where its rule is a I, 2 for a genuine matrix (see _compact)
            self.img_a = ti.field(float, shape=max(1, state.image_capacity))
        self.iterations = 0
        self.it_f = ti.field(ti.i32, shape=())      # iterations and coarse unknowns of a solve or a
        self.coarse_k = ti.field(ti.i32, shape=())  # deflation set up inside another kernel (ISPH)
        self.coarse = 0            # coarse unknowns of the last deflated solve (0: none)
        # deflation: aggregates on a square grid over the search bounds, edge >= 2 supports
        self.agg_edge = max(float(deflation_cell), 2.0 * nbrs.cell) if deflation_cell > 0 else 0.0
        if self.agg_edge > 0:
            wx = nbrs.nx * nbrs.cell
            wy = nbrs.ny * nbrs.cell
            self.n_coarse_cells = (int(math.ceil(wx / self.agg_edge)) + 1) * (int(math.ceil(wy / self.agg_edge)) + 1)
            self.agg = ti.field(ti.i32, shape=n)
            self.cmap = ti.field(ti.i32, shape=self.n_coarse_cells)
            self.mz_id = ti.field(ti.i32, shape=(n, NS))                  # M Z, row i: aggregate b ...
            self.mz = ti.Matrix.field(dim, dim, float, shape=(n, NS))      # ... and block sum_{j in b} M_ij
            self.n_mz = ti.field(ti.i32, shape=n)
            # the coarse space in f64 whatever the fields' precision: E sums ~1,000 couplings per
            # entry, and in f32 the deflated CG stalled at a true residual of 1e-5
            self.E = ti.field(ti.f64, shape=(KMAX, KMAX))   # E, then its LU factors in place
            self.ec = ti.field(ti.f64, shape=KMAX)
            self.mu = ti.field(ti.f64, shape=KMAX)
            self.ec2 = ti.field(ti.f64, shape=(2, KMAX))  # c summed into (a thread's part of) ec
        # the two-thread solve (see _solve_pcg2): a spin barrier's counter, partial sums, the row
        # split, x at the solve's start (a failed solve is redone from it) and the failure flag
        self.two_threads = False
        self.bar = ti.field(ti.i32, shape=())
        self.part = ti.field(float, shape=(2, 2))
        self.split = ti.field(ti.i32, shape=())
        self.x0 = ti.Vector.field(dim, float, shape=n)
        self.par_fail = ti.field(ti.i32, shape=())
        self.spin_limit = ti.field(ti.i32, shape=())
        self.spin_limit[None] = SPIN_LIMIT
        self.par_failures = 0  # two-thread solves that failed and were redone serially
        # the two-thread solve is kept only while it is the faster: each mode's seconds per
        # iteration (moving average), the other mode probed every PROBE eligible solves. A spin
        # barrier on a CPU shared with another busy process waits for a descheduled partner (one
        # busy process beside a 2 mm run: 2.9 ms per PPE iteration on two threads, 0.67 serially)
        self.adaptive = False  # (numerics.two_thread_cg_timed)
        self.t_iter = {False: None, True: None}
        self.solves = {False: 0, True: 0}  # ... and each mode's solves (the first compiles: not timed)
        self.eligible = 0

    # ------------------------------------------------------------------ compaction (parallel)
    @ti.func
    def _row(self, i, d0, use_rule: ti.template(), write: ti.template()):
        """Row i of M from the assembled table: the diagonal block and the coupling counts (lower,
        lower with a rule, upper, upper with a rule); with ``write``, the couplings go to their
        CSR slots (and the diagonal is not computed). The diagonal is scalar but for a row's own
        images with a matrix rule (a free-slip wall's), which a second loop adds, for those rows
        only: a 2x2 product inside a branch of the coupling loop costs every coupling (see above)."""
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
                if ti.static(use_rule and self.dim > 1):
                    if own_rule:
                        for k in range(self.nb.nn[i]):
                            j = self.nb.nbr[i, k]
                            if j >= self.n:
                                if self.st.src[j] == i and self.img_a[j - self.n] > 1.5:
                                    D -= self.w[i, k] * self.rule(j)
        return D, lo, lr, up, ur

    @ti.kernel
    def _compact(self, d0: float, use_rule: ti.template(), omega: float):
        self._compact_rows(d0, use_rule, omega)

    @ti.func
    def _compact_rows(self, d0, use_rule: ti.template(), omega):
        """The compaction (see _row): its loops are parallel at a kernel's top level, serial inside
        another loop (ISPH's overlapped PPE set-up)."""
        if ti.static(use_rule and self.dim > 1):
            # a rule that is a multiple of I (no slip -I, the paper's 0, a ghost's I) makes a plain
            # coupling of weight w a (2: a genuine matrix, a free-slip reflection): in the creeping
            # slump most particles see the no-slip floor's images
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
            self.dt[i] = d / omega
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

    @ti.func
    def rule(self, j):
        """The rule matrix of image slot j, cut to the unknowns' dimension."""
        A = ti.Matrix.zero(float, self.dim, self.dim)
        for a in ti.static(range(self.dim)):
            for c in ti.static(range(self.dim)):
                A[a, c] = self.st.A[j][a, c]
        return A

    @ti.func
    def _plain(self, k, v: ti.template()):
        """w_ik v[src] for a coupling without a rule (A_k = I)."""
        return self.cw[k] * v[self.cs[k]]

    @ti.func
    def _ruled(self, k, v: ti.template()):
        """w_ik A_k v[src] for a coupling with a rule."""
        return self.cw[k] * (self.rule(self.cr[k]) @ v[self.cs[k]])

    @ti.func
    def _sum(self, v: ti.template(), k0, kr, k1):
        """Sum of the couplings k0 .. k1 - 1 applied to v (those from kr on with their rule)."""
        acc = ti.zero(v[0])
        for k in range(k0, kr):
            acc += self._plain(k, v)
        if ti.static(self.dim > 1):
            for k in range(kr, k1):
                acc += self._ruled(k, v)
        return acc

    @ti.func
    def lower_sum(self, i, v: ti.template()):
        kr = self.lo_ptr[i + 1]
        if ti.static(self.dim > 1):
            kr = self.lr_ptr[i]
        return self._sum(v, self.lo_ptr[i], kr, self.lo_ptr[i + 1])

    @ti.func
    def upper_sum(self, i, v: ti.template()):
        kr = self.up_ptr[i + 1]
        if ti.static(self.dim > 1):
            kr = self.ur_ptr[i]
        return self._sum(v, self.up_ptr[i], kr, self.up_ptr[i + 1])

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
        return self._ssor(tol, max_iter)

    @ti.func
    def _ssor(self, tol, max_iter):
        """The SSOR-preconditioned CG (serial); returns the iterations, the relative residual goes
        to ``residual``."""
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

    # ------------------------------------------------------------------ deflation (serial)
    @ti.func
    def _aggregate(self, edge):
        """agg[i]: the aggregate (coarse cell of edge ``edge``) of each unknown row, numbered in
        row order; -1 on Dirichlet rows. Returns the number of aggregates."""
        ncx = ti.cast(ti.ceil(self.nb.nx * self.nb.cell / edge), ti.i32) + 1
        ncy = ti.cast(ti.ceil(self.nb.ny * self.nb.cell / edge), ti.i32) + 1
        ti.loop_config(serialize=True)
        for c in range(ncx * ncy):
            self.cmap[c] = -1
        k = 0
        ti.loop_config(serialize=True)
        for i in range(self.n):
            a = -1
            if not self.fixed[i]:
                x = self.st.x[i]
                cx = ti.max(0, ti.min(ti.cast(ti.floor((x[0] - self.nb.x0) / edge), ti.i32), ncx - 1))
                cy = ti.max(0, ti.min(ti.cast(ti.floor((x[1] - self.nb.y0) / edge), ti.i32), ncy - 1))
                c = cy * ncx + cx
                if self.cmap[c] < 0:
                    self.cmap[c] = k
                    k += 1
                a = self.cmap[c]
            self.agg[i] = a
        return k

    @ti.func
    def _mz_add(self, i, b, B):
        """M Z, row i: add block B to aggregate b's slot; returns 1 if the row is full."""
        full = 0
        slot = -1
        for q in range(self.n_mz[i]):
            if self.mz_id[i, q] == b:
                slot = q
        if slot < 0:
            if self.n_mz[i] < NS:
                slot = self.n_mz[i]
                self.mz_id[i, slot] = b
                self.mz[i, slot] = ti.zero(B)
                self.n_mz[i] = slot + 1
            else:
                full = 1
        if slot >= 0:
            # a plain store: "+=" on a field slot other than the loop's own index compiles to an
            # atomic add (a compare-and-swap loop for floats) in a parallel loop
            self.mz[i, slot] = self.mz[i, slot] + B
        return full

    @ti.func
    def _deflation_setup(self, K):
        """M Z by rows (parallel: each row its own slots), then E = Z^T M Z (K coarse unknowns).
        Returns the rows that touch more than NS aggregates."""
        full = 0
        I = ti.Matrix.identity(float, self.dim)
        for i in range(self.n):
            self.n_mz[i] = 0
            if self.agg[i] >= 0:
                full += self._mz_add(i, self.agg[i], self.D[i])
                for k in range(self.lo_ptr[i], self.lo_ptr[i + 1]):
                    full += self._mz_add(i, self.agg[self.cs[k]], -self.block(k, I))
                for k in range(self.up_ptr[i], self.up_ptr[i + 1]):
                    full += self._mz_add(i, self.agg[self.cs[k]], -self.block(k, I))
        ti.loop_config(serialize=True)
        for r in range(K):
            for c in range(K):
                self.E[r, c] = ti.cast(0.0, ti.f64)
        ti.loop_config(serialize=True)
        for i in range(self.n):
            a = self.agg[i]
            if a >= 0:
                for q in range(self.n_mz[i]):
                    b = self.mz_id[i, q]
                    B = self.mz[i, q]
                    for r in ti.static(range(self.dim)):
                        for c in ti.static(range(self.dim)):
                            self.E[a * self.dim + r, b * self.dim + c] += ti.cast(B[r, c], ti.f64)
        return full

    @ti.func
    def block(self, k, I):
        """w_ik A_k as a dim x dim block (minus the off-diagonal block of coupling k)."""
        B = self.cw[k] * I
        if ti.static(self.dim > 1):
            if self.cr[k] >= 0:
                B = self.cw[k] * self.rule(self.cr[k])
        return B

    @ti.func
    def _coarse_solve(self, v: ti.template(), K, mode: ti.template()):
        """mu = E^-1 c with c = Z^T v (mode 0) or (M Z)^T v - Z^T r (mode 1: the A-DEF2 correction)."""
        self._coarse_rhs(0, v, K, mode, 0, self.n)
        for r in range(K):
            self.ec[r] = self.ec2[0, r]
        self._coarse_tri(K)

    @ti.func
    def _coarse_rhs(self, part, v: ti.template(), K, mode: ti.template(), lo, hi):
        """Rows lo .. hi - 1's share of c (see _coarse_solve) into ec2[part] (f64): all rows for
        the serial solve, one thread's for the two-thread one."""
        for r in range(K):
            self.ec2[part, r] = ti.cast(0.0, ti.f64)
        for j in range(lo, hi):
            if ti.static(mode == 1):
                for q in range(self.n_mz[j]):  # (M Z)^T v
                    y = self.mz[j, q].transpose() @ v[j]
                    b = self.mz_id[j, q]
                    for r in ti.static(range(self.dim)):
                        self.ec2[part, b * self.dim + r] += ti.cast(y[r], ti.f64)
            a = self.agg[j]
            if a >= 0:
                for r in ti.static(range(self.dim)):
                    if ti.static(mode == 1):
                        self.ec2[part, a * self.dim + r] -= ti.cast(self.r[j][r], ti.f64)
                    else:
                        self.ec2[part, a * self.dim + r] += ti.cast(v[j][r], ti.f64)

    @ti.func
    def _coarse_tri(self, K):
        """mu = E^-1 ec from E's LU factors."""
        for r in range(K):  # L y = c (unit lower triangle; y in mu)
            acc = self.ec[r]
            for c in range(r):
                acc -= self.E[r, c] * self.mu[c]
            self.mu[r] = acc
        for rr in range(K):  # U mu = y
            r = K - 1 - rr
            acc = self.mu[r]
            for c in range(r + 1, K):
                acc -= self.E[r, c] * self.mu[c]
            self.mu[r] = acc / self.E[r, r]

    @ti.func
    def _mu_of(self, b):
        """The coarse solution's block of aggregate b, in the fields' precision."""
        y = ti.zero(self.x[0])
        for r in ti.static(range(self.dim)):
            y[r] = ti.cast(self.mu[b * self.dim + r], float)
        return y

    @ti.func
    def _prolong(self, i):
        """(Z mu)_i."""
        y = ti.zero(self.x[i])
        a = self.agg[i]
        if a >= 0:
            y = self._mu_of(a)
        return y

    @ti.func
    def _mz_prolong(self, i):
        """(M Z mu)_i from the stored rows of M Z."""
        y = ti.zero(self.x[i])
        for q in range(self.n_mz[i]):
            y += self.mz[i, q] @ self._mu_of(self.mz_id[i, q])
        return y

    @ti.func
    def _precondition(self, kind: ti.template(), K):
        """z from r: none (kind 0), Jacobi z = D^-1 r (1), or Jacobi with the coarse correction
        (3: A-DEF2, Tang et al. 2009): z = P^T S r + Q r with S = D^-1 (4: S = P_SSOR^-1, M z to dy), Q = Z E^-1 Z^T,
        P^T = I - Q M, i.e. z = y - Z E^-1 ((M Z)^T y - Z^T r), y = S r. Unlike projecting the
        search directions (Saad et al.'s form, which drifts out of Z^T r = 0 in f32 and diverged
        after ~12 iterations), the coarse correction is recomputed from r at every iteration."""
        if ti.static(kind == 4):
            # y = (D~ + U)^-1 D~ (D~ + L)^-1 r in z, D~ (D~ + L)^-1 r kept in t; M y in dy
            self._forward(self.r, self.t)
            for i in range(self.n):
                self.t[i] = self.dt[i] * self.t[i]
            self._backward(self.t, self.z)
            for i in range(self.n):
                self.dy[i] = self.D[i] @ self.z[i] - self.dt[i] * self.z[i] + self.t[i] - self.lower_sum(i, self.z)
        else:
            for i in range(self.n):
                z = self.r[i]
                if ti.static(kind >= 1):
                    z = self.r[i] / self.dt[i]
                self.z[i] = z
        if ti.static(kind >= 3):
            self._coarse_solve(self.z, K, 1)
            for i in range(self.n):
                self.z[i] -= self._prolong(i)
                if ti.static(kind == 4):
                    self.dy[i] -= self._mz_prolong(i)  # M z = M y - (M Z) mu

    @ti.func
    def _recompute_residual(self):
        """r = b - M x (serial, inside a solve); returns ||r||."""
        rr = 0.0
        for i in range(self.n):
            self.r[i] = self.b[i] - self.apply(i, self.x)
            rr += self.r[i].norm_sqr()
        return ti.sqrt(rr)

    # ------------------------------------------------------------------ CG: none / Jacobi / deflated (serial)
    @ti.kernel
    def _solve_pcg(self, kind: ti.template(), tol: float, max_iter: ti.i32, K: ti.i32) -> ti.i32:
        bnorm, rr, res = self._initial_residual(self.r)
        it = 0
        if res > tol:
            if ti.static(kind >= 3):
                # start with Z^T r = 0: x += Z E^-1 Z^T r
                self._coarse_solve(self.r, K, 0)
                for i in range(self.n):
                    self.x[i] += self._prolong(i)
                res = self._recompute_residual() / bnorm
            restarts = 0
            while it < max_iter and res > tol and restarts < 4:
                # r is the true residual here: from x0, or recomputed after the recursion met tol
                self._precondition(kind, K)
                rz = 0.0
                for i in range(self.n):
                    self.q[i] = self.z[i]
                    if ti.static(kind == 4):
                        self.Aq[i] = self.dy[i]
                    rz += self.r[i].dot(self.z[i])
                while it < max_iter and res > tol:
                    qAq = 0.0
                    for i in range(self.n):
                        v = self.Aq[i]  # kind 4: M q by its recursion
                        if ti.static(kind != 4):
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
                        self._precondition(kind, K)
                        rz_new = 0.0
                        zAq = 0.0
                        for i in range(self.n):
                            rz_new += self.r[i].dot(self.z[i])
                            zAq += self.z[i].dot(self.Aq[i])
                        # Polak-Ribiere (flexible) beta = z'(r' - r) / z.r, r' - r = -a M q: the
                        # f32 coarse correction is not exactly the same linear map every iteration,
                        # and the plain beta stalls near 1e-5 then
                        beta = -a * zAq / rz
                        rz = rz_new
                        for i in range(self.n):
                            self.q[i] = self.z[i] + beta * self.q[i]
                            if ti.static(kind == 4):
                                self.Aq[i] = self.dy[i] + beta * self.Aq[i]
                # the stopping test is on the true residual ||b - M x|| (f32 recursion drifts)
                res = self._recompute_residual() / bnorm
                restarts += 1
        self.residual[None] = res
        return it

    # ------------------------------------------------------------------ CG: Jacobi / deflated on two threads
    @ti.func
    def _barrier(self, gen):
        """The two threads of _solve_pcg2 wait here for each other (a spin on an atomic counter);
        gen: the barriers passed so far; returns gen + 1. A wait longer than ``spin_limit`` polls
        (the other thread never came: one thread only) marks the solve failed and stops waiting."""
        g = gen + 1
        ti.atomic_add(self.bar[None], 1)
        spins = 0
        while ti.atomic_add(self.bar[None], 0) < 2 * g and ti.atomic_add(self.par_fail[None], 0) == 0:
            spins += 1
            if spins > self.spin_limit[None]:
                ti.atomic_max(self.par_fail[None], 1)
        return g

    @ti.func
    def _reduce(self, tid, gen, v):
        """The sum of both threads' v (each thread gets the same value, summed in the same order,
        so both take the same branches); returns (gen + 1, the sum). Consecutive reductions use
        alternate slots: a slot is written again only after a barrier both threads have passed
        since reading it."""
        self.part[gen % 2, tid] = v
        g = self._barrier(gen)
        return g, self.part[gen % 2, 0] + self.part[gen % 2, 1]

    @ti.func
    def _coarse_solve2(self, tid, gen, v: ti.template(), K, mode: ti.template(), lo, hi):
        """_coarse_solve on two threads: each sums its rows' part of c into ec2, thread 0 adds
        the parts and solves; returns gen."""
        self._coarse_rhs(tid, v, K, mode, lo, hi)
        g = self._barrier(gen)
        if tid == 0:
            for r in range(K):
                self.ec[r] = self.ec2[0, r] + self.ec2[1, r]
            self._coarse_tri(K)
        return self._barrier(g)

    @ti.func
    def _pcg_thread(self, tid, kind: ti.template(), tol, max_iter, K):
        """Thread tid's part of _solve_pcg2: the rows [lo, hi); the same steps as _solve_pcg."""
        lo, hi = 0, self.split[None]
        if tid == 1:
            lo, hi = self.split[None], self.n
        gen = 0
        for i in range(lo, hi):
            if self.fixed[i]:
                self.x[i] = ti.zero(self.x[i])
                self.b[i] = ti.zero(self.b[i])
            self.x0[i] = self.x[i]
        gen = self._barrier(gen)
        bb = 0.0
        rr = 0.0
        for i in range(lo, hi):
            self.r[i] = self.b[i] - self.apply(i, self.x)
            bb += self.b[i].norm_sqr()
            rr += self.r[i].norm_sqr()
        gen, bb = self._reduce(tid, gen, bb)
        gen, rr = self._reduce(tid, gen, rr)
        bnorm = ti.sqrt(bb)
        res = 0.0
        if bnorm > 0.0:
            res = ti.sqrt(rr) / bnorm
        it = 0
        if res > tol:
            if ti.static(kind >= 3):
                gen = self._coarse_solve2(tid, gen, self.r, K, 0, lo, hi)
                for i in range(lo, hi):
                    self.x[i] += self._prolong(i)
                gen, res = self._true_residual2(tid, gen, lo, hi, bnorm)
            restarts = 0
            while it < max_iter and res > tol and restarts < 4:
                gen = self._precondition2(tid, gen, kind, K, lo, hi)
                rz = 0.0
                for i in range(lo, hi):
                    self.q[i] = self.z[i]
                    rz += self.r[i].dot(self.z[i])
                gen, rz = self._reduce(tid, gen, rz)  # (also: q complete before M q)
                while it < max_iter and res > tol:
                    qAq = 0.0
                    for i in range(lo, hi):
                        v = self.apply(i, self.q)
                        self.Aq[i] = v
                        qAq += self.q[i].dot(v)
                    gen, qAq = self._reduce(tid, gen, qAq)
                    if qAq <= 0.0:
                        break
                    a = rz / qAq
                    rr = 0.0
                    for i in range(lo, hi):
                        self.x[i] += a * self.q[i]
                        self.r[i] -= a * self.Aq[i]
                        rr += self.r[i].norm_sqr()
                    gen, rr = self._reduce(tid, gen, rr)
                    res = ti.sqrt(rr) / bnorm
                    it += 1
                    if res > tol:
                        gen = self._precondition2(tid, gen, kind, K, lo, hi)
                        rz_new = 0.0
                        zAq = 0.0
                        for i in range(lo, hi):
                            rz_new += self.r[i].dot(self.z[i])
                            zAq += self.z[i].dot(self.Aq[i])
                        gen, rz_new = self._reduce(tid, gen, rz_new)
                        gen, zAq = self._reduce(tid, gen, zAq)
                        beta = -a * zAq / rz  # Polak-Ribiere, as in _solve_pcg
                        rz = rz_new
                        for i in range(lo, hi):
                            self.q[i] = self.z[i] + beta * self.q[i]
                        gen = self._barrier(gen)  # q complete before M q
                gen, res = self._true_residual2(tid, gen, lo, hi, bnorm)
                restarts += 1
        if tid == 0:
            self.residual[None] = res
            self.it_f[None] = it

    @ti.func
    def _true_residual2(self, tid, gen, lo, hi, bnorm):
        """r = b - M x on thread tid's rows once x is complete; returns (gen, ||r|| / ||b||)."""
        g = self._barrier(gen)  # x complete before M x
        rr = 0.0
        for i in range(lo, hi):
            self.r[i] = self.b[i] - self.apply(i, self.x)
            rr += self.r[i].norm_sqr()
        g, rr = self._reduce(tid, g, rr)
        return g, ti.sqrt(rr) / bnorm

    @ti.func
    def _precondition2(self, tid, gen, kind: ti.template(), K, lo, hi):
        """_precondition (kinds 1 and 3) on thread tid's rows; returns gen (z complete)."""
        for i in range(lo, hi):
            self.z[i] = self.r[i] / self.dt[i]
        g = gen
        if ti.static(kind >= 3):  # (each thread's part of c reads its own rows only)
            g = self._coarse_solve2(tid, g, self.z, K, 1, lo, hi)
            for i in range(lo, hi):
                self.z[i] -= self._prolong(i)
        return g

    @ti.kernel
    def _solve_pcg2(self, kind: ti.template(), tol: float, max_iter: ti.i32, K: ti.i32):
        """_solve_pcg (Jacobi or deflated) with the rows split between two threads, which meet
        at a spin barrier after each step that reads the other half (a mat-vec) and for each sum.
        Taichi 1.7.4's CPU range-for hands out at least 512 iterations per task, so iterations 0
        and 512 of the 1024-loop run on the two threads of the pool. The split balances the
        couplings. Reductions add the two halves' partial sums: the iterates agree with the
        serial solve's to rounding, not to the bit. The caller checks ``par_fail``."""
        self.bar[None] = 0
        self.par_fail[None] = 0
        tot = (self.lo_ptr[self.n] - self.lo_ptr[0]) + (self.up_ptr[self.n] - self.up_ptr[0])
        a, b = 0, self.n
        while a < b:  # the first row whose couplings before it reach half of all
            m = (a + b) // 2
            if 2 * ((self.lo_ptr[m] - self.lo_ptr[0]) + (self.up_ptr[m] - self.up_ptr[0])) >= tot:
                b = m
            else:
                a = m + 1
        self.split[None] = a
        for t in range(1024):
            if t == 0 or t == 512:
                self._pcg_thread(t // 512, kind, tol, max_iter, K)

    @ti.kernel
    def _restore_x0(self):
        for i in range(self.n):
            self.x[i] = self.x0[i]

    def _prepare_deflation(self) -> int:
        """Aggregates, Z^T M, E and E^-1; returns the coarse unknowns (0: deflation not possible)."""
        if self.agg_edge <= 0:
            return 0
        return int(self._deflation_kernel(self.agg_edge))

    @ti.kernel
    def _deflation_kernel(self, edge: float) -> ti.i32:
        return self._deflation(edge)

    @ti.func
    def _deflation(self, edge0):
        """Aggregates (the edge doubled until there are at most KMAX coarse unknowns), M Z, E and
        its LU factors; returns the coarse unknowns, 0 where deflation is not possible (no
        unknown row, a row of M Z over NS aggregates, a pivot that is not positive)."""
        edge = edge0
        k = self._aggregate(edge)
        while k * self.dim > KMAX:
            edge *= 2.0
            k = self._aggregate(edge)
        K = k * self.dim
        full = self._deflation_setup(K)  # (at the top level: its loops stay parallel in _deflation_kernel)
        res = 0
        if K > 0 and full == 0:
            if self._factor(K):  # serial: nested, nothing is lost; not on a set-up that failed
                res = K
        return res

    @ti.func
    def _factor(self, K):
        """E = L U in place (Doolittle, no pivoting: E = Z^T M Z of a diagonally dominant M is
        diagonally dominant, its pivots positive). Returns 0 for a pivot that is not positive and
        finite (E singular or M not of that kind: the caller falls back to SSOR). In f64, serial;
        ~1 ms for K = 200, where NumPy's inverse took 5-10 ms and two copies of the K x K block."""
        ok = 1
        ti.loop_config(serialize=True)
        for k in range(K):
            piv = self.E[k, k]
            if ok and not (piv > 0.0 and piv < 1e300):
                ok = 0
            if ok:
                for i in range(k + 1, K):
                    l = self.E[i, k] / piv
                    self.E[i, k] = l
                    if l != 0.0:
                        for j in range(k + 1, K):
                            self.E[i, j] -= l * self.E[k, j]
        return ok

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
        return self.iterate(self.prepare(d0, use_rule, preconditioner, omega), tol, max_iter)

    def prepare(self, d0: float, use_rule: bool, preconditioner: str, omega: float) -> int:
        """Compact M (and set up the deflation); returns the preconditioner kind to iterate with."""
        kind = PRECONDITIONERS[preconditioner]
        self._compact(d0, use_rule, omega if kind >= 2 else 1.0)
        self.coarse = 0
        if kind >= 3:
            self.coarse = self._prepare_deflation()
            kind = kind if self.coarse else 2
        return kind

    def pick_two(self) -> bool:
        """Whether this eligible solve runs on two threads: first two threads, then serially, until
        each is timed, then the mode whose seconds per iteration are fewer, the other one every
        PROBE solves."""
        self.eligible += 1
        s, t = self.t_iter[False], self.t_iter[True]
        if t is None:
            return True
        if s is None:
            return False
        faster = t < s
        return (not faster) if self.eligible % PROBE == 0 else faster

    def record(self, two: bool, seconds: float, iterations: int):
        """Add a solve's seconds per iteration to its mode's moving average (not the mode's first
        solve: it compiles the kernel, ~4-8 s cold)."""
        self.solves[two] += 1
        if self.solves[two] == 1:
            return
        v = seconds / max(1, iterations)
        old = self.t_iter[two]
        self.t_iter[two] = v if old is None else 0.7 * old + 0.3 * v

    def iterate(self, kind: int, tol: float, max_iter: int) -> tuple[int, float]:
        """The CG on the compacted M (see prepare) from the current x."""
        if kind == 2:
            it = self._solve_ssor(tol, max_iter)
        elif self.two_threads and kind in (1, 3):
            two = self.pick_two() if self.adaptive else True
            t0 = time.perf_counter()
            if two:
                self._solve_pcg2(kind, tol, max_iter, self.coarse)
                it = int(self.it_f[None])
                if self.par_fail[None]:  # a barrier waited in vain (one thread only): serially, from x0
                    self.par_failures += 1
                    self.two_threads = False
                    self._restore_x0()
                    it = self._solve_pcg(kind, tol, max_iter, self.coarse)
            else:
                it = self._solve_pcg(kind, tol, max_iter, self.coarse)
            self.record(two, time.perf_counter() - t0, it)
        else:
            it = self._solve_pcg(kind, tol, max_iter, self.coarse)
        self.iterations = it
        return it, float(self.residual[None])
