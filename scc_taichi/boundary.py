"""Walls as straight segments, their mirror particles, and periodic ghosts (method.md section 5, eqs. (15)-(20)).

A wall is a segment a-b at any angle, fixed or translating with a velocity from a schedule. It is
two-sided: a fluid particle within the largest support radius R of the segment (its foot point
inside the segment) gets a mirror image across the segment's line,

    r_m = r_f - 2 ((r_f - a) . n) n,

with volume, density, smoothing length and mu_eff copied from r_f, velocity
``u_m = (u_wall . n) n`` (the paper's rule: zero on a fixed wall; a moving wall lends only its
normal motion, so a lifted cone or gate does not drag the concrete with it) or
``u_m = 2 u_wall - u_f`` (no slip), and pressure
``p_m = p_f + rho g . (r_m - r_f)``. Within a step the image also carries the wall-normal
body-force increment dt (g.n) n, which the hydrostatic pressure rule balances. Near a corner (two walls within R) the particle also gets
the image reflected across both walls. Of two walls on the same line (a lifted gate sliding past
the fixed wall above it) only the first in the scene's list mirrors a particle. (At a corner that is not square these double images do
not pair up exactly, so the PPE matrix is there slightly unsymmetric; the CG copes, see
``ISPH._check_cg``.) A circular bar (centre c, radius a) mirrors a particle at distance d < a
outside its surface to the point d inside it on the same ray, with the same rules and n the
radial direction, and the volume (a - d)/(a + d) of the fluid particle's (the reflection
r -> 2a - r squeezes arcs by that factor, so the images fill the bar at the fluid's density). A periodic direction (x or y) in [lo, hi) is closed with
ghosts: copies, shifted by the period, of the fluid and mirror particles within R of either end.
"""

from dataclasses import dataclass

import numpy as np
import taichi as ti


MAX_NEAR_WALLS = 4
RULES = {"free_slip": 0, "paper": 1, "no_slip": 2, "symmetry": 3}  # symmetry: the axis (free slip, exact at corners)


@dataclass
class Wall:
    """A straight wall segment from a to b [m] at t = 0; moves at ``velocity`` [m/s] for t in
    [t_start, t_stop)."""

    a: tuple
    b: tuple
    name: str = "wall"
    velocity: tuple = (0.0, 0.0)
    rule: str = ""  # mirror velocity rule: free_slip, paper or no_slip ("" = numerics.wall_velocity)
    t_start: float = 0.0
    t_stop: float = float("inf")

    def offset(self, t: float) -> np.ndarray:
        moved = min(max(t - self.t_start, 0.0), self.t_stop - self.t_start)
        return np.asarray(self.velocity, dtype=float) * moved

    def velocity_at(self, t: float) -> np.ndarray:
        on = self.t_start <= t < self.t_stop
        return np.asarray(self.velocity, dtype=float) * (1.0 if on else 0.0)

    def endpoints(self, t: float):
        o = self.offset(t)
        return np.asarray(self.a, float) + o, np.asarray(self.b, float) + o

    @property
    def length(self) -> float:
        return float(np.hypot(self.b[0] - self.a[0], self.b[1] - self.a[1]))


def image_capacity(walls, radius: float, dx: float, factor: float, ghost_height: float = 0.0) -> int:
    """Images a scene can need: two-sided strips of width R along each wall (plus their ends and
    corners) and, for a periodic direction, ghosts of two end strips of height ``ghost_height``."""
    R = radius
    strip = sum(2.0 * (w.length + 2 * R) * R for w in walls)
    corners = 4.0 * len(walls) * R**2
    ghosts = 2.0 * 2.0 * R * ghost_height
    return int(factor * (strip + corners + ghosts) / dx**2) + 64


@dataclass
class Circle:
    """A fixed circular obstacle (a bar across the section) of centre c and radius a [m]."""

    centre: tuple
    radius: float
    name: str = "bar"
    rule: str = ""  # free_slip, paper or no_slip ("" = numerics.wall_velocity)

    @property
    def length(self) -> float:  # perimeter, for the image-capacity estimate
        return 2.0 * np.pi * self.radius


@ti.data_oriented
class Boundary:
    def __init__(self, state, walls: list[Wall], radius: float, default_rule: str, density: float,
                 gravity, periodic=None, circles=(), mirror_walls: bool = True):
        self.st = state
        self.walls = list(walls)
        self.mirror_walls = bool(mirror_walls)  # False: the repulsive-wall foil (no images of straight walls)
        self.nw = max(1, len(self.walls))
        self.R = float(radius)
        self.rho = float(density)
        self.g = ti.Vector(list(gravity))
        self.periodic = periodic is not None
        self.pax, self.px0, self.px1 = (periodic if self.periodic else (0, 0.0, 1.0))  # pax: compile-time
        self.wa = ti.Vector.field(2, float, shape=self.nw)
        self.wb = ti.Vector.field(2, float, shape=self.nw)
        self.wv = ti.Vector.field(2, float, shape=self.nw)
        self.active = ti.field(ti.i32, shape=self.nw)
        self.hits = ti.field(ti.i32, shape=self.nw)  # images each wall made in the last build
        self.wrule = ti.field(ti.i32, shape=self.nw)
        # the walls' schedules, in f64: wa, wb, wv, active at time t come from them (set_time)
        self.n_walls = len(self.walls)
        self.w_a0 = ti.Vector.field(2, ti.f64, shape=self.nw)
        self.w_b0 = ti.Vector.field(2, ti.f64, shape=self.nw)
        self.w_v0 = ti.Vector.field(2, ti.f64, shape=self.nw)
        self.w_t0 = ti.field(ti.f64, shape=self.nw)
        self.w_t1 = ti.field(ti.f64, shape=self.nw)
        sched = np.zeros((5, self.nw, 2))
        for k, w in enumerate(self.walls):
            sched[0, k], sched[1, k], sched[2, k] = w.a, w.b, w.velocity
            sched[3, k] = w.t_start, min(w.t_stop, 1e300)
        self.circles = list(circles)
        self.nc = max(1, len(self.circles))
        self.cc = ti.Vector.field(2, float, shape=self.nc)
        self.ca = ti.field(float, shape=self.nc)
        self.crule = ti.field(ti.i32, shape=self.nc)
        wr = np.array([RULES[w.rule or default_rule] for w in self.walls] + [0] * (self.nw - len(self.walls)), np.int32)
        cg = np.zeros((self.nc, 3))  # centre, radius
        cr = np.zeros(self.nc, np.int32)
        for k, c in enumerate(self.circles):
            cg[k, :2], cg[k, 2], cr[k] = c.centre, c.radius, RULES[c.rule or default_rule]
        self._load(sched, wr, cg, cr)
        self.n_circles = len(self.circles)
        self.near = ti.field(ti.i32, shape=(state.n_fluid, MAX_NEAR_WALLS))
        # the walls an image was reflected across (-1: none; a bar's image and a ghost of a fluid
        # particle), by slot: who may see it (NeighbourSearch, method.md eq. (15b))
        self.img_w = ti.Vector.field(2, ti.i32, shape=state.n_total)
        self.n_near_over = ti.field(ti.i32, shape=())
        self.n_clamped = ti.field(ti.i32, shape=())  # particles keep_out moved out to d_min (summed)
        self.set_time(0.0)

    @ti.kernel
    def _load(self, sched: ti.types.ndarray(), wrule: ti.types.ndarray(), circ: ti.types.ndarray(),
              crule: ti.types.ndarray()):
        """The walls' f64 schedules and rules, the bars (one kernel, not a from_numpy per field)."""
        for k in range(self.nw):
            self.w_a0[k] = ti.Vector([sched[0, k, 0], sched[0, k, 1]])
            self.w_b0[k] = ti.Vector([sched[1, k, 0], sched[1, k, 1]])
            self.w_v0[k] = ti.Vector([sched[2, k, 0], sched[2, k, 1]])
            self.w_t0[k] = sched[3, k, 0]
            self.w_t1[k] = sched[3, k, 1]
            self.wrule[k] = wrule[k]
        for k in range(self.nc):
            self.cc[k] = ti.Vector([ti.cast(circ[k, 0], float), ti.cast(circ[k, 1], float)])
            self.ca[k] = ti.cast(circ[k, 2], float)
            self.crule[k] = crule[k]

    def set_time(self, t: float):
        """Wall endpoints, velocities and flags at time t (one kernel: the four from_numpy calls
        it replaces cost more than the kernel)."""
        self._set_time(t)

    @ti.kernel
    def _set_time(self, t: ti.f64):
        ti.loop_config(serialize=True)  # a handful of walls: the thread pool's wake-up costs more
        for k in range(self.nw):
            on = 1 if k < self.n_walls else 0
            t0, t1 = self.w_t0[k], self.w_t1[k]
            moved = ti.min(ti.max(t - t0, 0.0), t1 - t0)
            v = self.w_v0[k]
            self.wa[k] = ti.cast(self.w_a0[k] + v * moved, float)
            self.wb[k] = ti.cast(self.w_b0[k] + v * moved, float)
            self.wv[k] = ti.Vector([0.0, 0.0])
            if t0 <= t < t1:
                self.wv[k] = ti.cast(v, float)
            self.active[k] = on

    @ti.func
    def normal(self, w):
        t = (self.wb[w] - self.wa[w]).normalized()
        return ti.Vector([-t[1], t[0]])

    @ti.func
    def reflect(self, x, w):
        n = self.normal(w)
        return x - 2.0 * (x - self.wa[w]).dot(n) * n

    @ti.func
    def rule_matrix(self, r, n):
        """A of u_m = A u_f + beta for rule r and unit normal n: free slip (0) and symmetry (3)
        I - 2 n n^T, paper (1) 0, no slip (2) -I."""
        I = ti.Matrix.identity(float, 2)
        A = I - 2.0 * n.outer_product(n)
        if r == 1:
            A = ti.Matrix.zero(float, 2, 2)
        elif r == 2:
            A = -I
        return A

    @ti.func
    def rule(self, w):
        """(A, beta) of the mirror velocity u_m = A u_f + beta for wall w:
        free slip (0): reflect u_f, normal part from the wall;  paper (1): (u_w . n) n;
        no slip (2): 2 u_w - u_f."""
        n = self.normal(w)
        un = self.wv[w].dot(n) * n
        A = self.rule_matrix(self.wrule[w], n)
        beta = 2.0 * un
        if self.wrule[w] == 1:
            beta = un
        elif self.wrule[w] == 2:
            beta = 2.0 * self.wv[w]
        return A, beta

    @ti.func
    def g_normal(self, w):
        n = self.normal(w)
        return self.g.dot(n) * n

    @ti.func
    def add_image(self, x_img, src, A, beta, gn, vol, w1, w2):
        k = ti.atomic_add(self.st.n_img[None], 1)
        if k < self.st.image_capacity:
            s = self.st.n_fluid + k
            self.img_w[s] = ti.Vector([w1, w2])
            self.st.x[s] = x_img
            self.st.src[s] = src
            self.st.A[s] = A
            self.st.beta[s] = beta
            self.st.cp[s] = self.rho * self.g.dot(x_img - self.st.x[src])
            self.st.gn[s] = gn
            self.st.vol[s] = vol * self.st.vol[src]
        else:
            ti.atomic_add(self.st.overflow[None], 1)

    @ti.kernel
    def _mirrors(self):
        self.st.n_img[None] = 0
        self.st.overflow[None] = 0
        self.n_near_over[None] = 0
        for w in range(self.nw):
            self.hits[w] = 0
        ti.loop_config(serialize=True)  # fixed order: runs are reproducible
        for i in range(self.st.n_fluid):
            x = self.st.x[i]
            cnt = 0
            for w in range(self.nw):
                if self.active[w] and ti.static(self.mirror_walls):
                    a, b = self.wa[w], self.wb[w]
                    ab = b - a
                    s = (x - a).dot(ab) / ab.norm_sqr()
                    n = ti.Vector([-ab[1], ab[0]]).normalized()
                    d = (x - a).dot(n)
                    dup = 0
                    if 0.0 <= s <= 1.0 and ti.abs(d) < self.R:
                        # a wall on the same line as one already taken (a lifted gate sliding
                        # past the fixed wall above it) adds no image: its mirror would coincide
                        for q in range(ti.min(cnt, MAX_NEAR_WALLS)):
                            wq = self.near[i, q]
                            nq = self.normal(wq)
                            if ti.abs(nq.dot(n)) > 1.0 - 1e-6 and ti.abs((a - self.wa[wq]).dot(nq)) < 1e-6 * self.R:
                                dup = 1
                    if 0.0 <= s <= 1.0 and ti.abs(d) < self.R and not dup:
                        if cnt < MAX_NEAR_WALLS:
                            self.near[i, cnt] = w
                        else:
                            ti.atomic_add(self.n_near_over[None], 1)
                        cnt += 1
            cnt = ti.min(cnt, MAX_NEAR_WALLS)
            for q in range(cnt):
                w = self.near[i, q]
                self.hits[w] += 1
                A, beta = self.rule(w)
                self.add_image(self.reflect(x, w), i, A, beta, self.g_normal(w), 1.0, w, -1)
            for q1 in range(cnt):
                for q2 in range(q1 + 1, cnt):
                    w1, w2 = self.near[i, q1], self.near[i, q2]
                    A1, b1 = self.rule(w1)
                    A2, b2 = self.rule(w2)
                    # corner image: the stricter rule of the two walls (no slip > paper > free slip);
                    # at the axis of an axisymmetric scene the exact composition: the image across
                    # w1, then its image across w2 (the axis reflects whatever the other wall imposes)
                    r = ti.max(self.wrule[w1], self.wrule[w2])
                    A = A1 @ A2
                    beta = b1 + b2
                    if self.wrule[w1] == 3 or self.wrule[w2] == 3:
                        A = A2 @ A1
                        beta = A2 @ b1 + b2
                    elif r == 1:
                        A = ti.Matrix.zero(float, 2, 2)
                        beta = 0.5 * (b1 + b2)
                    elif r == 2:
                        A = -ti.Matrix.identity(float, 2)
                        beta = 0.5 * (b1 + b2)
                    gn = self.g_normal(w1) + self.g_normal(w2)
                    self.add_image(self.reflect(self.reflect(x, w1), w2), i, A, beta, gn, 1.0, w1, w2)
            for c in range(self.n_circles):
                # a bar: the image lies on the same ray, as far inside the surface as x is outside
                rc = x - self.cc[c]
                dist = rc.norm()
                d = dist - self.ca[c]
                if 0.0 < d < ti.min(self.R, self.ca[c]) and dist > 0.0:  # the image stays on its side of the centre
                    n = rc / dist
                    A = self.rule_matrix(self.crule[c], n)
                    # the reflection r -> 2a - r squeezes arcs by (a - d)/(a + d): so is the volume
                    self.add_image(x - 2.0 * d * n, i, A, ti.Vector([0.0, 0.0]), self.g.dot(n) * n,
                                   (self.ca[c] - d) / (self.ca[c] + d), -1, -1)
        self.st.n_mirror[None] = ti.min(self.st.n_img[None], self.st.image_capacity)

    @ti.kernel
    def _ghosts(self):
        L = self.px1 - self.px0
        n_src = self.st.n_fluid + self.st.n_mirror[None]
        ti.loop_config(serialize=True)  # fixed order: runs are reproducible
        for j in range(n_src):
            x = self.st.x[j]
            shift = 0.0
            if x[self.pax] < self.px0 + self.R:
                shift = L
            elif x[self.pax] >= self.px1 - self.R:
                shift = -L
            if shift != 0.0:
                k = ti.atomic_add(self.st.n_img[None], 1)
                if k < self.st.image_capacity:
                    s = self.st.n_fluid + k
                    d = ti.Vector([0.0, 0.0])
                    d[self.pax] = shift
                    self.st.x[s] = x + d
                    self.img_w[s] = ti.Vector([-1, -1])  # (the walls of a periodic scene lie along it)
                    self.st.src[s] = self.st.src[j]
                    self.st.A[s] = self.st.A[j]
                    self.st.beta[s] = self.st.beta[j]
                    self.st.cp[s] = self.st.cp[j]
                    self.st.gn[s] = self.st.gn[j]
                    self.st.vol[s] = self.st.vol[j]
                else:
                    ti.atomic_add(self.st.overflow[None], 1)

    @ti.func
    def _wall_over_step(self, w, dt):
        """Wall w over a step of dt: its start point then and now, its direction, unit normal and velocity."""
        a1 = self.wa[w]
        v = self.wv[w]
        ab = self.wb[w] - a1
        return a1 - v * dt, a1, ab, ti.Vector([-ab[1], ab[0]]).normalized(), v

    @ti.kernel
    def keep_out(self, t_old: float, t_new: float, d_min: float) -> ti.i32:
        """Safety net: a fluid particle whose step took it across a wall (its path from x_old met
        the segment) is reflected back to the side it came from, and its normal velocity set to
        the wall's. Returns how many were put back.
        A particle closer than ``d_min`` to a wall (or a bar's surface) is moved out to ``d_min``
        and loses its normal velocity towards the wall (counted in ``n_clamped``): at distance d
        its mirror image stands 2 d away, and as d -> 0 the two merge into one doubled point that
        neither the PPE nor the shifting pushes apart, while its neighbours are pushed away from it
        (a void opens on the wall, which the free-surface test then takes for surface)."""
        n_fixed = 0
        for i in range(self.st.n_fluid):
            # crossings: the step's path met the segment (where it met the wall's line, not where it
            # ended: a particle that went out through a corner ends beyond both walls' feet); two
            # passes, since a corner particle put back across one wall may still be beyond the other
            for _ in ti.static(range(2)):
                for w in range(self.nw):
                    if self.active[w]:
                        a0, a1, ab, n, v = self._wall_over_step(w, t_new - t_old)
                        d0 = (self.st.x_old[i] - a0).dot(n)
                        d1 = (self.st.x[i] - a1).dot(n)
                        if d0 * d1 < 0.0:
                            lam = d0 / (d0 - d1)
                            xc = self.st.x_old[i] + lam * (self.st.x[i] - self.st.x_old[i])
                            sc = (xc - (a0 + lam * (a1 - a0))).dot(ab) / ab.norm_sqr()
                            if 0.0 <= sc <= 1.0:
                                self.st.x[i] -= 2.0 * d1 * n
                                u = self.st.u[i]
                                self.st.u[i] = u - (u - v).dot(n) * n
                                n_fixed += 1
            for w in range(self.nw):
                if self.active[w]:
                    a0, a1, ab, n, v = self._wall_over_step(w, t_new - t_old)
                    d0 = (self.st.x_old[i] - a0).dot(n)
                    d1 = (self.st.x[i] - a1).dot(n)
                    s = (self.st.x[i] - a1).dot(ab) / ab.norm_sqr()
                    if 0.0 <= s <= 1.0:
                        if ti.abs(d1) < d_min:
                            side = 1.0 if d1 > 0.0 or (d1 == 0.0 and d0 > 0.0) else -1.0
                            self.st.x[i] += (side * d_min - d1) * n
                            u = self.st.u[i]
                            un = (u - v).dot(n) * side
                            if un < 0.0:
                                self.st.u[i] = u - un * side * n
                            ti.atomic_add(self.n_clamped[None], 1)
            for c in range(self.n_circles):
                rc = self.st.x[i] - self.cc[c]
                dist = rc.norm()
                if dist < self.ca[c] + d_min:
                    n = rc / ti.max(dist, 1e-12)
                    if dist < self.ca[c]:
                        n_fixed += 1
                        dist = 2.0 * self.ca[c] - dist
                    else:
                        ti.atomic_add(self.n_clamped[None], 1)
                    self.st.x[i] = self.cc[c] + ti.max(dist, self.ca[c] + d_min) * n
                    u = self.st.u[i]
                    un = u.dot(n)
                    if un < 0.0:
                        self.st.u[i] = u - un * n
        return n_fixed

    @ti.kernel
    def repulse(self, dt: float, D: float, r0: float):
        self.repulse_f(dt, D, r0)

    @ti.func
    def repulse_f(self, dt, D, r0):
        """The foil of the mirror walls: a Lennard-Jones boundary force (Monaghan 1994) per unit
        mass, f = D ((r0/d)^12 - (r0/d)^4) / d along the wall normal, for a particle at distance
        d < r0 of a wall segment; u += dt f. No images: the kernel is cut at the wall."""
        for i in range(self.st.n_fluid):
            x = self.st.x[i]
            f = ti.Vector([0.0, 0.0])
            for w in range(self.nw):
                if self.active[w]:
                    a, b = self.wa[w], self.wb[w]
                    ab = b - a
                    s = (x - a).dot(ab) / ab.norm_sqr()
                    n = self.normal(w)
                    d = (x - a).dot(n)
                    ad = ti.abs(d)
                    if 0.0 <= s <= 1.0 and 1e-9 < ad < r0:
                        q = r0 / ad
                        f += D * (q**12 - q**4) / ad * (n if d > 0 else -n)
            self.st.u[i] += dt * f

    @ti.kernel
    def wrap(self):
        """Bring fluid particles that left the periodic interval back in."""
        L = self.px1 - self.px0
        a = ti.static(self.pax)
        for i in range(self.st.n_fluid):
            if self.st.x[i][a] >= self.px1:
                self.st.x[i][a] -= L
                self.st.x_old[i][a] -= L
            elif self.st.x[i][a] < self.px0:
                self.st.x[i][a] += L
                self.st.x_old[i][a] += L

    def walls_in_contact(self) -> list[bool]:
        """Which walls mirrored at least one fluid particle in the last build (within R of the fluid)."""
        return [bool(self.hits[k]) for k in range(len(self.walls))]

    def build(self) -> int:
        """Rebuild every image from the fluid. Returns how many did not fit (0 when all is well)."""
        self._mirrors()
        if self.periodic:
            self._ghosts()
        over = self.st.overflow[None]
        if over:
            self.st.n_img[None] = self.st.image_capacity
        return over + self.n_near_over[None]

    @ti.kernel
    def images_velocity(self, dt: float):
        self.images_velocity_f(dt)

    @ti.func
    def images_velocity_f(self, dt):
        """u_k = A u_src + beta + (I - A) dt (g.n) n.

        The last term gives the image the wall-normal body-force increment of the current step:
        the hydrostatic pressure rule cp already carries that part of g, so without it the wall
        would be counted twice (once as a velocity jump in div u*, once in cp)."""
        ti.loop_config(serialize=True)  # a few hundred images: the thread pool's wake-up costs more
        for k in range(self.st.n_fluid, self.st.n_fluid + self.st.n_img[None]):
            A = self.st.A[k]
            gs = dt * self.st.gn[k]
            self.st.u[k] = A @ (self.st.u[self.st.src[k]] - gs) + self.st.beta[k] + gs

    @ti.func
    def images_velocity_div_f(self, dt, B: ti.template()):
        """The images' velocity the PPE's divergence sees (eq. (16b)): the source's velocity
        extended linearly to the image, u_src + B_src (r_m - r_src) (B the fluid-only velocity
        gradient), with the normal part mirrored as by the free-slip rule, -(u_src . n) + 2 (u_w . n)
        (plus the sigma g_n term of (16)), across each wall it was reflected across (a bar: n
        radial). A periodic ghost and an image across free-slip walls only or across a symmetry
        axis keep their rule (16): there the reflection is the exact extension (u_t even, u_n odd);
        a linear one from one side is not (across the axis the resting water cylinder blew up at
        0.21 s; at the 6 mm slump's free-slip cone 281 particles were put back in 1 s, against 0).
        A corner image across a free-slip wall and a wall of another rule (the cone's foot on the
        no-slip floor) is the free-slip wall's reflection of the other wall's (16b) image field
        (16d) (with the corner's rule (16) a mode grew 4 % a step at any dt: method.md, (16b))."""
        ti.loop_config(serialize=True)  # a few hundred images: the thread pool's wake-up costs more
        for k in range(self.st.n_fluid, self.st.n_fluid + self.st.n_img[None]):
            s = self.st.src[k]
            us = self.st.u[s]
            gs = dt * self.st.gn[k]
            w1, w2 = self.img_w[k][0], self.img_w[k][1]
            # across a symmetry axis, or free-slip walls only, rule (16) is the exact extension
            exact = 0
            if w1 >= 0 and self.wrule[w1] == 0 and (w2 < 0 or self.wrule[w2] == 0):
                exact = 1
            if (w1 >= 0 and self.wrule[w1] == 3) or (w2 >= 0 and self.wrule[w2] == 3):
                exact = 1
            mixed = 0  # a corner image across a free-slip wall and a wall of another rule
            if w2 >= 0 and not exact and (self.wrule[w1] == 0 or self.wrule[w2] == 0):
                mixed = 1
            u = ti.Vector([0.0, 0.0])
            if mixed:
                # the reflection across the free-slip wall of the other wall's image field (16b), (16d)
                xs = self.st.x[s]
                if self.wrule[w2] == 0:  # across w1 (linear), then reflected across w2
                    u = us + B[s] @ (self.reflect(xs, w1) - xs)
                    u = self._normal_mirrored(u, us, self.wv[w1], gs, self.normal(w1))
                    u = self._reflected(u, self.wv[w2], gs, self.normal(w2))
                else:  # reflected across w1, then that field extended linearly across w2
                    nf = self.normal(w1)
                    R = ti.Matrix.identity(float, 2) - 2.0 * nf.outer_product(nf)
                    xc = self.reflect(xs, w1)
                    uc = self._reflected(us, self.wv[w1], gs, nf)
                    u = uc + R @ B[s] @ R @ (self.st.x[k] - xc)
                    u = self._normal_mirrored(u, uc, self.wv[w2], gs, self.normal(w2))
            elif k < self.st.n_fluid + self.st.n_mirror[None] and not exact:
                u = us + B[s] @ (self.st.x[k] - self.st.x[s])
                n1 = (self.st.x[s] - self.st.x[k]).normalized(1e-30)  # a bar's image: radial
                v1 = ti.Vector([0.0, 0.0])
                if w1 >= 0:
                    n1, v1 = self.normal(w1), self.wv[w1]
                u = self._normal_mirrored(u, us, v1, gs, n1)
                if w2 >= 0:
                    u = self._normal_mirrored(u, us, self.wv[w2], gs, self.normal(w2))
            else:
                u = self.st.A[k] @ (us - gs) + self.st.beta[k] + gs  # rule (16)
            self.st.u[k] = u

    @ti.func
    def _normal_mirrored(self, u, u_src, v_w, gs, n):
        """u with its normal part mirrored from the source's across a wall of velocity v_w (16b):
        u . n <- 2 (v_w + sigma g_n) . n - u_src . n."""
        return u + (2.0 * (v_w + gs).dot(n) - u_src.dot(n) - u.dot(n)) * n

    @ti.func
    def _reflected(self, u, v_w, gs, n):
        """u reflected across a free-slip wall of velocity v_w: u . n <- 2 (v_w + sigma g_n) . n - u . n."""
        return u + 2.0 * ((v_w + gs).dot(n) - u.dot(n)) * n

    @ti.kernel
    def images_copy_scalars(self):
        self.images_copy_scalars_f()

    @ti.func
    def images_copy_scalars_f(self):
        """mu_eff, tau and smoothing level of images from their source."""
        ti.loop_config(serialize=True)  # a few hundred images: the thread pool's wake-up costs more
        for k in range(self.st.n_fluid, self.st.n_fluid + self.st.n_img[None]):
            s = self.st.src[k]
            self.st.mu[k] = self.st.mu[s]
            self.st.tau[k] = self.st.tau[s]

    @ti.func
    def images_pressure_f(self):
        """p_k = p_src + cp_k (a func: the step calls it inside its fused kernels)."""
        ti.loop_config(serialize=True)  # a few hundred images: the thread pool's wake-up costs more
        for k in range(self.st.n_fluid, self.st.n_fluid + self.st.n_img[None]):
            self.st.p[k] = self.st.p[self.st.src[k]] + self.st.cp[k]
