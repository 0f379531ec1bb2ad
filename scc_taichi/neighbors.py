"""Cell grid with a counting sort, per-particle smoothing lengths and the neighbour table.

The cell edge is the largest kernel support, kappa * h_max, so the 3x3 cells around a particle
hold every possible neighbour. Fluid rows of the neighbour table (an ELL layout: ``nbr[i, k]``,
``k < nn[i]``) store, per pair, the symmetrised kernel gradient
``gW_ij = 0.5 (grad W(r_ij, h_i) + grad W(r_ij, h_j))`` and ``F_ij = r_ij . gW_ij / (r^2 + eta^2)``,
``eta = 0.1 h_ij``, which every later operator of the step streams. A row that would exceed the
table width is counted in ``overflow`` and the step is refused (no neighbour is dropped silently).
"""

import math

import taichi as ti

from .kernels import N_LEVELS, KernelTable


@ti.func
def exclusive_scan(count: ti.template(), out: ti.template(), n, start):
    """out[k] = start + count[0] + ... + count[k - 1] for k = 0 .. n (serial, in order: a top-level
    loop of the calling kernel)."""
    ti.loop_config(serialize=True)
    for k in range(n + 1):
        if k == 0:
            out[0] = start
        else:
            out[k] = out[k - 1] + count[k - 1]


@ti.data_oriented
class NeighbourSearch:
    def __init__(self, state, table: KernelTable, bounds, width: int, n_min: int, dynamic_h: bool, volume: float):
        """bounds: (xmin, xmax, ymin, ymax) [m] that every particle, images included, stays in."""
        self.st = state
        self.tab = table
        self.cell = table.support * table.h_max
        self.x0, self.y0 = bounds[0], bounds[2]
        self.nx = max(1, int(math.ceil((bounds[1] - bounds[0]) / self.cell)))
        self.ny = max(1, int(math.ceil((bounds[3] - bounds[2]) / self.cell)))
        self.n_cells = self.nx * self.ny
        self.width = int(width)
        self.n_min = int(n_min)
        self.dynamic_h = bool(dynamic_h)
        self.V = volume
        self.scan_radius = 2.0 * table.h0
        n, nf = state.n_total, state.n_fluid
        self.cell_count = ti.field(ti.i32, shape=self.n_cells)
        self.cell_start = ti.field(ti.i32, shape=self.n_cells + 1)
        self.cell_of = ti.field(ti.i32, shape=n)
        self.rank = ti.field(ti.i32, shape=n)
        self.sorted = ti.field(ti.i32, shape=n)
        self.xs = ti.Vector.field(2, float, shape=n)  # positions in the sorted order: the scans stream them
        self.nn = ti.field(ti.i32, shape=nf)
        self.nbr = ti.field(ti.i32, shape=(nf, self.width))
        self.gw = ti.Vector.field(2, float, shape=(nf, self.width))
        self.F = ti.field(float, shape=(nf, self.width))
        self.Lc = ti.Matrix.field(2, 2, float, shape=nf)  # kernel-gradient correction (M^T)^-1
        self.theta = ti.field(float, shape=nf)  # how much a particle is on the surface (blend > 0)
        self.overflow = ti.field(ti.i32, shape=())
        self.outside = ti.field(ti.i32, shape=())
        self.max_nn = ti.field(ti.i32, shape=())
        self.bnd, self.has_walls = None, False  # the walls and bars that hide pairs (see_walls)

    def see_walls(self, bnd):
        """Pairs across a wall or bar of ``bnd`` are left out of the table (method.md eq. (15b)):
        call before the first build."""
        if bnd.n_walls > 31 or bnd.n_circles > 31:
            raise ValueError("at most 31 walls and 31 bars (a bit each in a 32-bit mask)")
        self.bnd, self.has_walls = bnd, True

    # ------------------------------------------------------------------ who sees whom
    @ti.func
    def near_mask(self, xi):
        """(walls, bars) as bit masks: bit w for each wall segment closer to xi than the largest
        support, bit c for each bar within a support of its surface; only these can hide a pair of i's."""
        mw = 0
        mc = 0
        if ti.static(self.has_walls):
            b = self.bnd
            for w in range(b.n_walls):
                if b.active[w]:
                    a, ab = b.wa[w], b.wb[w] - b.wa[w]
                    s = ti.min(ti.max((xi - a).dot(ab) / ab.norm_sqr(), 0.0), 1.0)
                    if (xi - a - s * ab).norm_sqr() < self.cell * self.cell:
                        mw |= 1 << w
            for c in range(b.n_circles):
                if (xi - b.cc[c]).norm() < self.cell + b.ca[c]:
                    mc |= 1 << c
        return mw, mc

    @ti.func
    def visible(self, i, xi, j, xj, mw, mc):
        """Whether slot j is a neighbour of fluid particle i at all (method.md eq. (15b)): an
        image only for the particles on its source's side of the wall(s) it was reflected across
        (not for those beyond the wall, where it lies), a fluid particle only if the segment to
        it crosses no wall of mask mw and passes through no bar of mask mc."""
        ok = True
        if ti.static(self.has_walls):
            b = self.bnd
            if j >= self.st.n_fluid:
                wv = b.img_w[j]
                xs = self.st.x[self.st.src[j]]
                for q in ti.static(range(2)):
                    w = wv[q]
                    if w >= 0:
                        nrm = b.normal(w)
                        if (xi - b.wa[w]).dot(nrm) * (xs - b.wa[w]).dot(nrm) <= 0.0:
                            ok = False
            elif mw != 0 or mc != 0:
                d = xj - xi
                for w in range(b.n_walls):
                    if (mw >> w) & 1:
                        a, ab = b.wa[w], b.wb[w] - b.wa[w]
                        c1 = ab[0] * (xi - a)[1] - ab[1] * (xi - a)[0]
                        c2 = ab[0] * (xj - a)[1] - ab[1] * (xj - a)[0]
                        c3 = d[0] * (a - xi)[1] - d[1] * (a - xi)[0]
                        c4 = d[0] * (b.wb[w] - xi)[1] - d[1] * (b.wb[w] - xi)[0]
                        if c1 * c2 < 0.0 and c3 * c4 < 0.0:
                            ok = False
                for c in range(b.n_circles):
                    if (mc >> c) & 1:
                        s = ti.min(ti.max((b.cc[c] - xi).dot(d) / d.norm_sqr(), 0.0), 1.0)
                        if (xi + s * d - b.cc[c]).norm_sqr() < b.ca[c] * b.ca[c]:
                            ok = False
        return ok

    # ------------------------------------------------------------------ grid
    @ti.func
    def cell_xy(self, x):
        """The cell of x; -1 or nx (ny) for a point off the grid, however far (or NaN): the cast of
        a huge float to i32 would overflow, and a row range built from it read out of bounds."""
        fx = ti.min(ti.max((x[0] - self.x0) / self.cell, -1.0), float(self.nx))
        fy = ti.min(ti.max((x[1] - self.y0) / self.cell, -1.0), float(self.ny))
        return ti.cast(ti.floor(fx), ti.i32), ti.cast(ti.floor(fy), ti.i32)

    @ti.kernel
    def _bin(self, n: ti.i32):
        self.outside[None] = 0
        for c in range(self.n_cells):
            self.cell_count[c] = 0
        ti.loop_config(serialize=True)  # fixed order: runs are reproducible
        for i in range(n):
            cx, cy = self.cell_xy(self.st.x[i])
            if cx < 0 or cy < 0 or cx >= self.nx or cy >= self.ny:
                # a fluid particle off the grid stops the step; an image off it (a lifted cone's
                # side reaching above the domain mirrors a particle beyond the top) goes to the edge
                # cell, where every particle within a support of it still finds it
                if i < self.st.n_fluid:
                    ti.atomic_add(self.outside[None], 1)
                cx = ti.max(0, ti.min(cx, self.nx - 1))
                cy = ti.max(0, ti.min(cy, self.ny - 1))
            c = cy * self.nx + cx
            self.cell_of[i] = c
            self.rank[i] = ti.atomic_add(self.cell_count[c], 1)

    @ti.kernel
    def _scan_scatter(self, n: ti.i32):
        exclusive_scan(self.cell_count, self.cell_start, self.n_cells, 0)
        for i in range(n):
            s = self.cell_start[self.cell_of[i]] + self.rank[i]
            self.sorted[s] = i
            self.xs[s] = self.st.x[i]

    def bin(self):
        n = self.st.n_fluid + self.st.n_img[None]
        self._bin(n)
        self._scan_scatter(n)
        return self.outside[None]

    @ti.func
    def row_range(self, cx, cy):
        """Slots in the sorted order of cells cx - 1 .. cx + 1 of grid row cy: cells of a row are
        numbered consecutively, so the three form one contiguous range (one loop, not three)."""
        c0 = cy * self.nx + ti.max(cx - 1, 0)
        c1 = cy * self.nx + ti.min(cx + 1, self.nx - 1)
        return self.cell_start[c0], self.cell_start[c1 + 1]

    # ------------------------------------------------------------------ smoothing lengths
    @ti.func
    def count_within(self, i, R, mw, mc):
        """Neighbours of i (itself not counted) closer than R that it sees (mw, mc: its near_mask)."""
        xi = self.st.x[i]
        cx, cy = self.cell_xy(xi)
        cnt = 0
        for dj in range(-1, 2):
            ccy = cy + dj
            if 0 <= ccy < self.ny:
                s0, s1 = self.row_range(cx, ccy)
                for s in range(s0, s1):
                    if (xi - self.xs[s]).norm_sqr() < R * R:
                        if self.visible(i, xi, self.sorted[s], self.xs[s], mw, mc):
                            cnt += 1
        return cnt - 1  # i's own slot is in the range

    @ti.kernel
    def _levels(self, dynamic: ti.i32):
        for i in range(self.st.n_fluid):
            lev = 0
            if dynamic:
                mw, mc = self.near_mask(self.st.x[i])  # once for the whole bisection
                if self.count_within(i, self.tab.radius(0), mw, mc) < self.n_min:
                    lo, hi = 1, N_LEVELS - 1  # smallest level with enough neighbours, else the last
                    while lo < hi:
                        mid = (lo + hi) // 2
                        if self.count_within(i, self.tab.radius(mid), mw, mc) >= self.n_min:
                            hi = mid
                        else:
                            lo = mid + 1
                    lev = lo
            self.st.lev[i] = lev
        ti.loop_config(serialize=True)  # a few hundred images: the thread pool's wake-up costs more
        for k in range(self.st.n_fluid, self.st.n_fluid + self.st.n_img[None]):
            self.st.lev[k] = self.st.lev[self.st.src[k]]

    # ------------------------------------------------------------------ neighbour table
    @ti.kernel
    def _table(self):
        self.overflow[None] = 0
        self.max_nn[None] = 0
        R_max2 = self.cell * self.cell * (1.0 + 1e-6)  # the largest support (a hair over: rounding)
        for i in range(self.st.n_fluid):
            xi = self.st.x[i]
            li = self.st.lev[i]
            hi_ = self.tab.h_tab[li]
            cx, cy = self.cell_xy(xi)
            mw, mc = self.near_mask(xi)
            k = 0
            for dj in range(-1, 2):
                ccy = cy + dj
                if 0 <= ccy < self.ny:
                    s0, s1 = self.row_range(cx, ccy)
                    for s in range(s0, s1):
                        rij = xi - self.xs[s]
                        r2 = rij.norm_sqr()
                        if r2 < R_max2 and r2 > 0.0:  # r2 > 0: not i itself
                            j = self.sorted[s]
                            lj = self.st.lev[j]
                            hj = self.tab.h_tab[lj]
                            R = self.tab.support * ti.max(hi_, hj)
                            if r2 < R * R and self.visible(i, xi, j, self.xs[s], mw, mc):
                                if k < self.width:
                                    r = ti.sqrt(r2)
                                    dw = self.tab.dwdr(li, r)
                                    if lj != li:
                                        dw = 0.5 * (dw + self.tab.dwdr(lj, r))
                                    g = self.st.vol[j] * dw / r * rij  # volume-weighted
                                    hm = 0.5 * (hi_ + hj)
                                    self.nbr[i, k] = j
                                    self.gw[i, k] = g
                                    self.F[i, k] = rij.dot(g) / (r2 + 0.01 * hm * hm)
                                k += 1
            if k > self.width:
                ti.atomic_add(self.overflow[None], 1)
                k = self.width
            self.nn[i] = k
            ti.atomic_max(self.max_nn[None], k)

    @ti.kernel
    def _div_r(self, threshold: float, blend: float):
        """div r = trace M with M = sum_j V (r_j - r_i) (x) gW_ij (M = I in a full support,
        method.md eq. (11)), the free-surface flag (div r < threshold and an empty scan cone,
        eq. (12)), and the correction L = (M^T)^-1 that makes gradients exact for linear fields
        (Bonet & Lok 1999, eq. (11)); L = I where M is near singular."""
        for i in range(self.st.n_fluid):
            M = ti.Matrix.zero(float, 2, 2)
            for k in range(self.nn[i]):
                j = self.nbr[i, k]
                M += self.V * (self.st.x[j] - self.st.x[i]).outer_product(self.gw[i, k])
            d = M.trace()
            self.st.div_r[i] = d
            surface = 0
            if d < threshold:
                # scan test (after Marrone et al. 2010): a true surface particle has no neighbour
                # in the 45-degree cone along its outward normal -grad C within 2 h_0; a particle
                # beside an interior void does.
                n = self._outward_normal(i)
                surface = 1
                for k in range(self.nn[i]):
                    rji = self.st.x[self.nbr[i, k]] - self.st.x[i]
                    r = rji.norm()
                    if r < self.scan_radius and rji.dot(n) > 0.7071 * r:
                        surface = 0
            self.st.fs[i] = surface
            if blend > 0.0:
                self.theta[i] = self._surface_weight(i, d, threshold, blend)
            det = M.determinant()
            Lc = ti.Matrix.identity(float, 2)
            if det > 0.1:
                Lc = M.transpose().inverse()
            self.Lc[i] = Lc

    @ti.func
    def _outward_normal(self, i):
        """-grad C / |grad C| at particle i (C the colour function: sum of its kernel gradients)."""
        gc = ti.Vector([0.0, 0.0])
        for k in range(self.nn[i]):
            gc += self.gw[i, k]
        return -gc.normalized(1e-12)

    @ti.func
    def _surface_weight(self, i, d, threshold, blend):
        """theta in [0, 1], how much particle i is a free-surface particle, continuous in the
        positions (numerics.free_surface_blend): the flag's two tests with their edges ramped,
        theta = ramp((threshold - div r) / blend) (1 - occupancy), where a neighbour occupies the
        scan cone by ramp((cos - (cos 45 - 0.1)) / 0.2) ramp((1.1 R - r) / (0.2 R)) (R = 2 h_0; the
        largest over the neighbours). A flag flips as a neighbour crosses the cone's edge by a
        hair; theta moves by as much as the neighbour does."""
        th = ti.min(ti.max((threshold - d) / blend, 0.0), 1.0)
        if th > 0.0:
            n = self._outward_normal(i)
            R = self.scan_radius
            occ = 0.0
            for k in range(self.nn[i]):
                rji = self.st.x[self.nbr[i, k]] - self.st.x[i]
                r = rji.norm()
                if r > 0.0:
                    oc = ti.min(ti.max((rji.dot(n) / r - (0.7071 - 0.1)) / 0.2, 0.0), 1.0) \
                        * ti.min(ti.max((1.1 * R - r) / (0.2 * R), 0.0), 1.0)
                    occ = ti.max(occ, oc)
            th *= 1.0 - occ
        return th

    def build(self, fs_threshold: float, blend: float = 0.0):
        """Bin, set levels, fill the table and mark the free surface. Returns (outside, overflow)."""
        outside = self.bin()
        self._levels(1 if self.dynamic_h else 0)
        self._table()
        self._div_r(fs_threshold, blend)
        return outside, self.overflow[None]
