"""Why a resting water column blows up: the spectrum of the projection, and the viscosity it takes.

    python -m benchmarks.projection_modes        # writes benchmarks/results/projection_modes.json
    python -m benchmarks.projection_modes sheet  # the thin sheet: benchmarks/results/projection_modes_sheet.json

1. Operators. On the 4 mm water column at rest in its tank (25 x 25 particles, the lattice of
   t = 0), the solver's own neighbour table gives the three operators of the projection as
   matrices (numpy, homogeneous parts: images carry their source's pressure and A u_src):
   D (divergence, the PPE's source), A (the Shao-Lo Laplacian, the PPE's matrix, free-surface
   rows Dirichlet) and G (the pressure gradient: stabilised = the default (method.md eq. (22b)),
   corrected, plain difference, or symmetric = the paper's). With s = dt p, one incremental step at fixed positions is the linear
   map  u* = u - G s,  ds = -A^-1 D u*,  u' = u* - G ds,  s' = s + ds.  It is stable only if the
   eigenvalues lambda of K = -A^-1 D G lie in [0, 2): a mode with lambda < 0 grows by about
   1 + sqrt(|lambda|) per step, whatever dt. (The paper's non-incremental form, u' = (I + G A^-1 D) u,
   grows by 1 - lambda.) Reported per gradient form: the range of lambda, the spectral radius of
   both maps, and where the worst mode lives.
2. Three of the forms in the solver with the particles held in place (positions put back after
   every step, no shifting): growth of the largest speed per step over 240 steps.
3. The column at rest for 10 s (the full solver, default numerics) against the fluid's viscosity:
   water (1 mPa s) to the Table 1 mix. Blow-up time, or the largest speed of the last 5 s.
"""
import math
import sys
import time

import numpy as np

from ._common import machine, table, write

SCENE = {"type": "tank", "width": 0.1, "fluid_height": 0.1, "wall_height": 0.12}
WATER = {"density": 1000.0, "plastic_viscosity": 1e-3, "yield_stress": 0.0}


def _sim(material=None, numerics=None):
    from scc_taichi import config, scenes
    from scc_taichi.solver import ISPH

    cfg = config.from_dict({"scene": SCENE, "material": material or WATER,
                            "numerics": {"dx": 0.004, **(numerics or {})}})
    return ISPH(cfg, scenes.build(cfg))


def operators(sim, gradient: str, window=None, blend: bool = False):
    """D [nw x 2nw], G [2nw x nw], A [nw x nw] and the Dirichlet mask at the current positions, over
    the fluid particles ``window`` (an index array; all of them by default; the pressure and velocity
    of the particles outside it held at 0). blend: the rows of the solver's blended free surface
    (method.md eq. (14): the diagonal shift theta / (1 - theta) sum w, Dirichlet from theta = 0.999)
    instead of the flags' Dirichlet rows."""
    num = sim.cfg.numerics
    sim.bnd.set_time(sim.t)
    sim.bnd.build()
    sim.nbrs.build(num.free_surface_div_r, num.free_surface_blend if blend else 0.0)
    st, nb = sim.state, sim.nbrs
    nf = st.n_fluid
    nn, nbr, gw, F = nb.nn.to_numpy(), nb.nbr.to_numpy(), nb.gw.to_numpy(), nb.F.to_numpy()
    Lc, src, Arule = nb.Lc.to_numpy(), st.src.to_numpy(), st.A.to_numpy()
    fs = st.fs.to_numpy().astype(bool)
    theta = nb.theta.to_numpy()
    xs = st.x.to_numpy()
    V, rho, m = sim.V, sim.rho, sim.mass
    win = np.arange(nf) if window is None else np.asarray(window)
    col = -np.ones(nf, int)
    col[win] = np.arange(len(win))
    nw = len(win)
    D = np.zeros((nw, 2 * nw))
    G = np.zeros((2 * nw, nw))
    A = np.zeros((nw, nw))
    Om = np.zeros((nw, nw))     # omega_ik of (22b), by source
    OR = np.zeros((nw, 2))      # sum omega r_ij
    SG = np.zeros((nw, 2))      # sum V G_ij
    SO = np.zeros(nw)           # sum omega (the particles outside the window included)
    fixed = fs[win].copy()
    for a, i in enumerate(win):
        gp = np.zeros((2, nw))
        ws = 0.0
        for k in range(nn[i]):
            j = nbr[i, k]
            g = gw[i, k]
            b = col[src[j]]
            Aj = np.eye(2) if j < nf else Arule[j]
            D[a, 2 * a:2 * a + 2] -= V * g            # div_i = -V sum (u_i - u_j) . gW_ij
            w = -2.0 * m * F[i, k] / rho**2           # (A p)_i = sum w (p_i - p_j)
            A[a, a] += w
            ws += w
            rij = xs[i] - xs[j]
            om = -rij @ g
            SO[a] += om
            OR[a] += om * rij
            SG[a] += V * g
            if gradient == "symmetric":
                gp[:, a] += (m / rho**2) * g
            else:
                gp[:, a] -= (V / rho) * g
            if b < 0:
                continue
            D[a, 2 * b:2 * b + 2] += V * (g @ Aj)
            A[a, b] -= w
            Om[a, b] += om
            gp[:, b] += (m / rho**2) * g if gradient == "symmetric" else (V / rho) * g
        G[2 * a:2 * a + 2] = Lc[i] @ gp if gradient in ("corrected", "stabilised") else gp
        if blend:
            fixed[a] = theta[i] >= 0.999
            if 0.0 < theta[i] < 0.999:
                A[a, a] += theta[i] / (1.0 - theta[i]) * ws
    if gradient == "stabilised":  # (22b): + (2/rho) SG_i (q_i - qbar_i), qbar from the omega-weighted linear fit
        Pi = Om / SO[:, None] + rho * np.einsum("ia,iaj->ij", OR / SO[:, None], G.reshape(nw, 2, nw))
        G = G + (2.0 / rho) * (np.repeat(np.eye(nw), 2, axis=0) * SG.reshape(-1)[:, None]) @ (np.eye(nw) - Pi)
    return D, G, A, fixed


def axisymmetric_operators(sim, gradient: str = "stabilised"):
    """D, G, A and the free-surface mask of an axisymmetric scene (method.md section 13): G as in
    the plane (the gradient has no hoop term), D and A the scaled rows of eqs. (51)-(52),
    D u = V_i sum_k V_k (r_k u_k - r_i u_i) . gW_ik (r_k signed: an image across the axis has -r),
    A the weights w_ik = -(m / rho^2) F_ik V_i (r_i + r_k) (r at least AXIS_R_MIN dx)."""
    from scc_taichi.solver.isph import AXIS_R_MIN

    sim.find_neighbours()  # the plane volumes of eq. (50)
    _, G, _, fs = operators(sim, gradient)
    st, nb = sim.state, sim.nbrs
    nf = st.n_fluid
    vol, src, xs, Ar = st.vol.to_numpy(), st.src.to_numpy(), st.x.to_numpy(), st.A.to_numpy()
    nn, nbr, F, gw = nb.nn.to_numpy(), nb.nbr.to_numpy(), nb.F.to_numpy(), nb.gw.to_numpy()
    rad = np.maximum(xs[src, 0], AXIS_R_MIN * sim.dx)
    D = np.zeros((nf, 2 * nf))
    A = np.zeros((nf, nf))
    for i in range(nf):
        for k in range(nn[i]):
            j = nbr[i, k]
            s, g = src[j], gw[i, k]
            Aj = np.eye(2) if j < nf else Ar[j]
            w = -(sim.mass / sim.rho**2) * F[i, k] * vol[i] * (rad[i] + rad[j])
            A[i, i] += w
            A[i, s] -= w
            D[i, 2 * i:2 * i + 2] -= vol[i] * xs[i, 0] * sim.V * g
            D[i, 2 * s:2 * s + 2] += vol[i] * xs[j, 0] * sim.V * (g @ Aj)
    return D, G, A, fs


def spectrum(D, G, A, fs):
    I = ~fs
    nf, ni = len(fs), int(I.sum())
    AiD = np.linalg.solve(A[np.ix_(I, I)], D[I])
    K = -AiD @ G[:, I]
    lam, vec = np.linalg.eig(K)
    Ms = np.hstack([-AiD, np.eye(ni) - K])                                   # s' = (I - K) s - A^-1 D u
    Mu = np.hstack([np.eye(2 * nf), np.zeros((2 * nf, ni))]) - G[:, I] @ Ms  # u' = u - G s'
    rho_inc = float(np.abs(np.linalg.eigvals(np.vstack([Mu, Ms]))).max())
    rho_paper = float(np.abs(np.linalg.eigvals(np.eye(2 * nf) + G[:, I] @ AiD)).max())
    worst = int(np.argmin(lam.real))
    return {"lambda_min": float(lam.real.min()), "lambda_max": float(lam.real.max()),
            "modes_lambda_below_0": int((lam.real < -1e-9).sum()),
            "growth_per_step_incremental": rho_inc, "growth_per_step_paper": rho_paper}, np.abs(vec[:, worst]), I


def part1():
    from scc_taichi import runtime

    runtime.init("cpu", "f64")
    sim = _sim()
    x = sim.state.x.to_numpy()[:sim.state.n_fluid]
    rows = []
    # the consistency the symmetric form gives up: max |G p - g| / g for the hydrostatic p, over the
    # particles farther than the support radius from the walls (the matrices leave out the images'
    # hydrostatic offsets), free-surface rows included
    far = (x[:, 0] > sim.R) & (x[:, 0] < 0.1 - sim.R) & (x[:, 1] > sim.R)
    for grad in ("stabilised", "corrected", "plain", "symmetric"):
        D, G, A, fs = operators(sim, grad)
        r, v, I = spectrum(D, G, A, fs)
        xi = x[I]
        top = np.argsort(-v)[:6]
        y_top = float(x[fs, 1].max())
        a = (G @ (1000.0 * 9.81 * (y_top - x[:, 1]))).reshape(-1, 2)
        r.update(gradient=grad, worst_mode_depth_dx=float(np.median((y_top - xi[top, 1]) / sim.dx)),
                 worst_mode_x_mm=[round(float(1e3 * xi[t, 0]), 1) for t in top],
                 hydrostatic_error_over_g=float(np.abs(a[far, 1] + 9.81).max() / 9.81))
        rows.append(r)
    return rows


def part2():
    from scc_taichi import runtime

    runtime.init("cpu", "f32")
    rows = []
    for grad in ("stabilised", "corrected", "symmetric"):
        sim = _sim(numerics={"pressure_gradient": grad, "shifting": "none", "sort_every": 100000})
        x0 = sim.state.x.to_numpy()
        speeds = []
        failure = ""
        try:
            for _ in range(240):
                speeds.append(sim.step().max_speed)
                sim.state.x.from_numpy(x0)   # positions held
        except Exception as e:  # noqa: BLE001 - the run's end is the result
            failure = str(e)[:160]
        sp = np.array(speeds)
        n = len(sp)
        g = float((sp[-1] / sp[n // 2]) ** (1.0 / (n - 1 - n // 2))) if n > 20 and sp[n // 2] > 0 else float("nan")
        rows.append({"gradient": grad, "steps": n, "max_speed_first_step": float(sp[0]) if n else float("nan"),
                     "max_speed_end": float(sp[-1]) if n else float("nan"),
                     "growth_per_step_second_half": g, "failure": failure})
    return rows


def part3():
    from scc_taichi import runtime
    from scc_taichi.solver import SolverError

    runtime.init("cpu", "f32")
    cases = [("water", WATER), ("10 mPa s", {**WATER, "plastic_viscosity": 0.01}),
             ("50 mPa s", {**WATER, "plastic_viscosity": 0.05}), ("0.2 Pa s", {**WATER, "plastic_viscosity": 0.2}),
             ("1 Pa s", {**WATER, "plastic_viscosity": 1.0}), ("5 Pa s", {**WATER, "plastic_viscosity": 5.0}),
             ("Table 1 mix", {"density": 2380.0, "plastic_viscosity": 48.4, "yield_stress": 56.3})]
    rows = []
    for label, mat in cases:
        sim = _sim(material=mat)
        t0 = time.perf_counter()
        late = 0.0
        failure = ""
        try:
            while sim.t < 10.0:
                info = sim.step()
                if sim.t > 5.0:
                    late = max(late, info.max_speed)
        except SolverError as e:
            failure = str(e)[:160]
        rows.append({"fluid": label, "nu_m2_s": mat["plastic_viscosity"] / mat["density"], "t_reached_s": sim.t,
                     "steps": sim.step_count, "blew_up": bool(failure),
                     "max_speed_last_5s": late if not failure else float("nan"),
                     "wall_s": time.perf_counter() - t0, "failure": failure})
    return rows


def growth(lam: float, incremental: bool = True) -> float:
    """Growth per step of a mode of K with eigenvalue lam (method.md eq. (22c)): the paper's map
    multiplies it by 1 - lam; the incremental step (26) is the map (u, s) -> (u', s') whose factor
    is the larger root of mu^2 - 2 (1 - lam) mu + (1 - lam) = 0: sqrt(1 - lam) on [0, 1],
    lam - 1 + sqrt(lam (lam - 1)) above 1 (past 1 at lam = 4/3), about 1 + sqrt(-lam) below 0."""
    if not incremental:
        return abs(1.0 - lam)
    return float(np.abs(np.roots([1.0, -2.0 * (1.0 - lam), 1.0 - lam])).max())


SHEET = {"dx": 0.002, "plastic_viscosity": 4.0, "yield_stress": 0.0, "floor_half_length": 1.0}


def sheet(times=(0.7405, 0.752), half=0.04):
    """The 4 Pa s liquid of the stability map's failing 2 mm cell (configs/slump.json, a 2 m floor),
    spreading as a sheet a few particles thick: the solver's operators over the 8 cm of the sheet
    where the incremental step blew up at t = 0.7553 s (the particles outside held at 0), with the
    blended free-surface rows, at ``times``: the range of lambda and the growth per step of both
    maps."""
    from scc_taichi import config, runtime, scenes
    from scc_taichi.solver import ISPH

    runtime.init("cpu", "f32")
    sets = [f"numerics.dx={SHEET['dx']}", f"material.plastic_viscosity={SHEET['plastic_viscosity']}",
            f"material.yield_stress={SHEET['yield_stress']}", f"scene.floor_half_length={SHEET['floor_half_length']}"]
    cfg = config.load("configs/slump.json", sets)
    sim = ISPH(cfg, scenes.build(cfg))
    rows = []
    t0 = time.perf_counter()
    for t in times:
        while sim.t < t:
            sim.step()
        x = sim.state.x.to_numpy()[: sim.state.n_fluid]
        xc = -0.432 if t > 0.745 else -0.42  # the sheet's crest moves out with the front
        win = np.flatnonzero(np.abs(x[:, 0] - xc) < half)
        D, G, A, fixed = operators(sim, "stabilised", win, blend=True)
        r, v, I = spectrum(D, G, A, fixed)
        xi = x[win][I]
        lam, vec = np.linalg.eig(-np.linalg.solve(A[np.ix_(I, I)], D[I]) @ G[:, I])
        top = np.argsort(-np.abs(vec[:, int(np.argmax(lam.real))]))[:4]
        r.update(t_s=sim.t, window_x_m=[xc - half, xc + half], particles=len(win),
                 modes_lambda_above_4_3=int((lam.real > 4.0 / 3.0).sum()),
                 growth_from_lambda=max(growth(float(lam.real.max())), growth(float(lam.real.min()))),
                 highest_lambda_mode_at_m=[[round(float(xi[k, 0]), 4), round(float(xi[k, 1]), 4)] for k in top],
                 wall_s=time.perf_counter() - t0)
        rows.append(r)
    return rows


def main(argv=None):
    if argv and argv[0] == "sheet":
        t0 = time.perf_counter()
        rows = sheet()
        print("thin sheet of the 4 Pa s liquid (2 mm slump, 2 m floor), the solver's operators over 8 cm of it")
        print(table(rows, ["t_s", "particles", "lambda_min", "lambda_max", "modes_lambda_below_0",
                           "modes_lambda_above_4_3", "growth_per_step_incremental", "growth_from_lambda",
                           "growth_per_step_paper"]))
        for r in rows:
            print(f"  t = {r['t_s']:.4f} s: the highest-lambda mode's largest entries at (x, y) [m]",
                  r["highest_lambda_mode_at_m"])
        path = write("projection_modes_sheet", {"machine": machine(), "case": SHEET, "rows": rows,
                                                "wall_s": time.perf_counter() - t0})
        print(f"written: {path}")
        return
    t0 = time.perf_counter()
    p1 = part1()
    print("1. projection spectrum at fixed positions (4 mm resting water column, 600 interior particles)")
    print(table(p1, ["gradient", "lambda_min", "lambda_max", "modes_lambda_below_0", "growth_per_step_incremental",
                     "growth_per_step_paper", "worst_mode_depth_dx", "hydrostatic_error_over_g"]))
    print("   worst mode (corrected), x of its largest entries [mm]:", p1[1]["worst_mode_x_mm"])
    p2 = part2()
    print("2. the solver with the particles held in place")
    print(table(p2, ["gradient", "steps", "max_speed_first_step", "max_speed_end", "growth_per_step_second_half",
                     "failure"]))
    p3 = part3()
    print("3. resting column, 10 s, default numerics, against viscosity")
    print(table(p3, ["fluid", "nu_m2_s", "t_reached_s", "steps", "blew_up", "max_speed_last_5s", "wall_s"]))
    path = write("projection_modes", {"machine": machine(), "spectrum": p1, "held_in_place": p2, "viscosity": p3,
                                      "wall_s": time.perf_counter() - t0})
    print(f"written: {path}")


if __name__ == "__main__":
    main(sys.argv[1:])
