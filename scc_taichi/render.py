"""Frames: particles coloured by a field, with a colour bar (units) and the time.

The only module that touches ``ti.ui``. Particles are drawn by Taichi's GGUI, headless
(``show_window=False``); on a CPU machine that needs a Vulkan driver (Debian's
mesa-vulkan-drivers, lavapipe). Where no Vulkan exists, matplotlib (Agg) draws the same frame
and the run says so in one line. Pillow adds the colour bar and labels and writes PNG and GIF.
"""
import math

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from . import io
from .rheology import mu0_of

FIELDS = {
    # name: (label, unit, log scale)
    "velocity": ("velocity magnitude", "m/s", False),
    "pressure": ("pressure", "Pa", False),
    "shear_rate": ("shear rate", "1/s", True),
    "viscosity": ("effective viscosity", "Pa s", True),
}
BAR_W = 120      # px of the colour-bar strip
TOP_H = 34       # px of the title strip
BG = (255, 255, 255)


def _font(size):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _cmap(name="turbo"):
    import matplotlib

    return matplotlib.colormaps[name]


class Layout:
    """Maps the scene's view [m] to pixels, keeping the aspect ratio."""

    def __init__(self, view, width: int, height: int):
        x0, x1, y0, y1 = view
        self.view = view
        self.plot_w = max(64, width - BAR_W)
        aspect = (y1 - y0) / (x1 - x0)
        self.plot_h = int(min(height - TOP_H, max(48, round(self.plot_w * aspect))))
        if self.plot_h < self.plot_w * aspect:  # too tall: shrink the width instead
            self.plot_w = int(round(self.plot_h / aspect))
        self.width = self.plot_w + BAR_W
        self.height = self.plot_h + TOP_H
        self.scale = self.plot_w / (x1 - x0)  # px per metre

    def normalised(self, x: np.ndarray) -> np.ndarray:
        x0, x1, y0, y1 = self.view
        return np.column_stack([(x[:, 0] - x0) / (x1 - x0), (x[:, 1] - y0) / (y1 - y0)])


def _upload(pos, col, x, rgb):
    """Positions and colours into the GGUI fields: one kernel (two from_numpy calls compile a
    kernel each, ~0.17 s with a cold offline cache)."""
    _kernels()[0](pos, col, x, rgb)


def _upload_points(pts_field, pts):
    _kernels()[1](pts_field, pts)


_KERNELS = []


def _kernels():
    """The upload kernels, defined on first use (taichi is imported only where GGUI runs)."""
    if not _KERNELS:
        import taichi as ti

        @ti.kernel
        def upload(pos: ti.template(), col: ti.template(), x: ti.types.ndarray(), rgb: ti.types.ndarray()):
            for i in range(x.shape[0]):
                pos[i] = ti.Vector([x[i, 0], x[i, 1]])
                col[i] = ti.Vector([rgb[i, 0], rgb[i, 1], rgb[i, 2]])

        @ti.kernel
        def upload_points(f: ti.template(), pts: ti.types.ndarray()):
            for i in range(pts.shape[0]):
                f[i] = ti.Vector([pts[i, 0], pts[i, 1]])

        _KERNELS.extend([upload, upload_points])
    return _KERNELS


class Renderer:
    """Draws frames; ``backend`` is 'ggui' or 'matplotlib'. ``notice`` says why a fallback happened."""

    def __init__(self, view, resolution, n_particles: int, particle_size: float, choice: str = "auto",
                 n_walls: int = 0):
        self.layout = Layout(view, *resolution)
        self.n = n_particles
        self.n_walls = n_walls
        self.radius_m = 0.5 * particle_size
        self.notice = ""
        self.backend = "matplotlib"
        self._window = None
        if choice in ("auto", "ggui"):
            try:
                self._init_ggui()
                self.backend = "ggui"
            except Exception as e:  # no Vulkan: GGUI cannot start
                msg = str(e).strip().splitlines()[-1] if str(e).strip() else e.__class__.__name__
                if choice == "ggui":
                    raise RuntimeError(f"run.renderer = 'ggui' but GGUI cannot start: {msg}") from None
                self.notice = f"notice: GGUI unavailable ({msg}); frames are drawn with matplotlib instead"

    # ------------------------------------------------------------------ GGUI
    def _init_ggui(self):
        import os

        import taichi as ti

        self._imgui_existed = os.path.exists("imgui.ini")
        L = self.layout
        self._window = ti.ui.Window("scc-taichi", (L.plot_w, L.plot_h), show_window=False)
        self._canvas = self._window.get_canvas()
        self._pos = ti.Vector.field(2, ti.f32, shape=self.n)
        self._col = ti.Vector.field(3, ti.f32, shape=self.n)
        self._wall_v = ti.Vector.field(2, ti.f32, shape=2 * self.n_walls) if self.n_walls else None

    def _draw_ggui(self, x, rgb, walls):
        L = self.layout
        if len(x) != self.n:
            raise ValueError(f"renderer: {len(x)} particles for a renderer of {self.n}")
        _upload(self._pos, self._col, np.ascontiguousarray(L.normalised(x), np.float32),
                np.ascontiguousarray(rgb, np.float32))
        self._canvas.set_background_color((1.0, 1.0, 1.0))
        # GGUI circle radii are fractions of the canvas height; 0.8 dx closes the gaps of a lattice
        r = max(1.6 * self.radius_m * L.scale, 1.0) / L.plot_h
        self._canvas.circles(self._pos, radius=r, per_vertex_color=self._col)
        if walls and self._wall_v is not None and len(walls) == self.n_walls:
            pts = L.normalised(np.array([p for seg in walls for p in seg], dtype=np.float64))
            _upload_points(self._wall_v, np.ascontiguousarray(pts, np.float32))
            self._canvas.lines(self._wall_v, width=3.0 / L.plot_h, color=(0.1, 0.1, 0.1))
        img = self._window.get_image_buffer_as_numpy()  # (w, h, 4) floats, origin bottom-left
        img = np.clip(np.flip(np.transpose(img[:, :, :3], (1, 0, 2)), axis=0) * 255, 0, 255).astype(np.uint8)
        return Image.fromarray(img, "RGB")

    def close(self):
        """Destroy the GGUI window, and the imgui.ini that GGUI leaves in the working folder."""
        import os

        if self._window is not None:
            self._window.destroy()
            self._window = None
            if not self._imgui_existed and os.path.exists("imgui.ini"):
                os.remove("imgui.ini")

    # ------------------------------------------------------------------ matplotlib
    def _draw_mpl(self, x, rgb, walls):
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        L = self.layout
        dpi = 100
        fig = Figure(figsize=(L.plot_w / dpi, L.plot_h / dpi), dpi=dpi)
        FigureCanvasAgg(fig)
        ax = fig.add_axes([0, 0, 1, 1])
        x0, x1, y0, y1 = L.view
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.axis("off")
        s = max((2 * self.radius_m * L.scale * 72 / dpi) ** 2, 0.5)
        ax.scatter(x[:, 0], x[:, 1], s=s, c=rgb, marker="o", linewidths=0)
        for a, b in walls:
            ax.plot([a[0], b[0]], [a[1], b[1]], color=(0.1, 0.1, 0.1), lw=1.5)
        fig.canvas.draw()
        buf = np.asarray(fig.canvas.buffer_rgba())[:, :, :3]
        return Image.fromarray(np.ascontiguousarray(buf), "RGB").resize((L.plot_w, L.plot_h))

    # ------------------------------------------------------------------ a frame
    def frame(self, x, values, field: str, vrange, t: float, walls=(), title: str = "") -> Image.Image:
        label, unit, log = FIELDS[field]
        lo, hi = vrange
        v = np.asarray(values, dtype=np.float64)
        if log:
            v = np.log10(np.clip(v, 10.0**lo, None))
        s = np.clip((v - lo) / (hi - lo if hi > lo else 1.0), 0.0, 1.0)
        rgb = _cmap()(s)[:, :3]
        walls = [(np.asarray(a), np.asarray(b)) for a, b in walls]
        plot = self._draw_ggui(x, rgb, walls) if self.backend == "ggui" else self._draw_mpl(x, rgb, walls)
        return compose(plot, label, unit, log, lo, hi, t, title)


def compose(plot, label, unit, log, lo, hi, t, title) -> Image.Image:
    """The picture ``plot`` under a title strip (title, time, quantity) with a colour bar of the
    range lo..hi (log10 values where ``log``) in ``unit`` at its right."""
    pw, ph = plot.size
    img = Image.new("RGB", (pw + BAR_W, ph + TOP_H), BG)
    img.paste(plot, (0, TOP_H))
    d = ImageDraw.Draw(img)
    f = _font(15)
    fs = _font(12)
    d.text((8, 8), f"{title}  t = {t:6.3f} s   {label} [{unit}]", fill=(0, 0, 0), font=f)
    # colour bar
    bx0, bx1 = pw + 14, pw + 34
    by0, by1 = TOP_H + 6, img.height - 8
    n = max(2, by1 - by0)
    cols = (_cmap()(np.linspace(1, 0, n))[:, :3] * 255).astype(np.uint8)
    bar = Image.fromarray(np.repeat(cols[:, None, :], bx1 - bx0, axis=1), "RGB")
    img.paste(bar, (bx0, by0))
    d.rectangle([bx0, by0, bx1 - 1, by0 + n - 1], outline=(0, 0, 0))
    for k in range(5):
        frac = k / 4
        val = lo + (hi - lo) * (1 - frac)
        text = f"1e{val:.1f}" if log else _tick(val)
        y = by0 + frac * (n - 1)
        d.line([bx1, y, bx1 + 4, y], fill=(0, 0, 0))
        d.text((bx1 + 6, y - 7), text, fill=(0, 0, 0), font=fs)
    d.text((bx0 - 4, TOP_H - 16), unit, fill=(0, 0, 0), font=fs)
    return img


def _tick(v: float) -> str:
    a = abs(v)
    if a == 0:
        return "0"
    if a >= 1e4 or a < 1e-2:
        return f"{v:.2e}"
    if a >= 100:
        return f"{v:.0f}"
    return f"{v:.3g}"


def save_gif(path, frames, fps: float = 10.0):
    """An animated GIF from PNG frame paths (palette per frame)."""
    imgs = [Image.open(p).convert("RGB") for p in frames]
    if not imgs:
        return
    pal = [im.convert("P", palette=Image.Palette.ADAPTIVE, colors=255) for im in imgs]
    import io as _io

    buf = _io.BytesIO()
    pal[0].save(buf, format="GIF", save_all=True, append_images=pal[1:], duration=int(1000 / fps), loop=0)
    io.atomic_write_bytes(path, buf.getvalue())


CIRCLE_SEGMENTS = 24


def outline(scene, t: float) -> list:
    """The segments drawn over a frame at time t: the walls where they are then, and each bar as
    a polygon of CIRCLE_SEGMENTS sides."""
    segs = [w.endpoints(t) for w in scene.walls]
    for c in scene.circles:
        a = np.linspace(0.0, 2 * np.pi, CIRCLE_SEGMENTS + 1)
        p = np.column_stack([c.centre[0] + c.radius * np.cos(a), c.centre[1] + c.radius * np.sin(a)])
        segs += [(p[k], p[k + 1]) for k in range(CIRCLE_SEGMENTS)]
    return segs


def field_ranges(cfg, scene) -> dict:
    """Fixed colour ranges for a run, from the scene's scales (so that frames compare)."""
    rho = cfg.material.density
    g = math.hypot(*(scene.gravity or cfg.gravity))
    H = float(scene.fluid[:, 1].max() - scene.fluid[:, 1].min()) + cfg.numerics.dx
    # a yield-stress mix moves at a fraction of sqrt(g H); a Newtonian liquid surges at up to 2 sqrt(g H)
    vref = max(0.05, (0.5 if cfg.material.yield_stress > 0 else 2.0) * math.sqrt(max(g, 1e-6) * H))
    mu_p = cfg.material.plastic_viscosity
    mu0 = mu0_of(mu_p, cfg.material.yield_stress, cfg.material.mu0_ratio) if cfg.material.yield_stress > 0 else mu_p * 10
    return {"velocity": (0.0, round(vref, 2)), "pressure": (0.0, rho * max(g, 1e-6) * H),
            "shear_rate": (-2.0, 2.0), "viscosity": (math.log10(mu_p), math.log10(mu0))}


# ---------------------------------------------------------------------- the axisymmetric slump
# An axisymmetric scene's particles are (r, z) in the half-plane r >= 0: the section frames draw each
# at (r, z) and (-r, z), so that a frame shows the whole diameter; the top view and the 3D view revolve
# the free surface h(r) (SlumpFlowMetrics.profile) about the axis.

def section_view(scene) -> tuple:
    """The view [m] of the section frames: an axisymmetric scene's half-plane mirrored about the axis."""
    x0, x1, y0, y1 = scene.view
    return (-x1, x1, y0, y1) if scene.axisymmetric else scene.view


def section_points(scene, x: np.ndarray) -> np.ndarray:
    """The positions a section frame draws: (r, z) and (-r, z) in an axisymmetric scene (the first N
    rows are the particles, the next N their mirror images), else x as it is."""
    return np.concatenate([x, x * (-1.0, 1.0)]) if scene.axisymmetric else x


def section_values(scene, v: np.ndarray) -> np.ndarray:
    """A field's values for :func:`section_points`."""
    return np.concatenate([v, v]) if scene.axisymmetric else v


def section_outline(scene, t: float) -> list:
    """The segments a section frame draws (:func:`outline`); in an axisymmetric scene without the
    axis and with each wall mirrored about it."""
    if not scene.axisymmetric:
        return outline(scene, t)
    segs = [w.endpoints(t) for w in scene.walls if w.name != "axis"]
    return segs + [(a * (-1.0, 1.0), b * (-1.0, 1.0)) for a, b in segs]


def height_range_mm(h: np.ndarray) -> tuple:
    """The colour range [mm] of a revolved surface: 0 to its highest point, up to the next 10 mm."""
    return 0.0, max(10.0, 10.0 * math.ceil(1e3 * float(np.max(h, initial=0.0)) / 10.0 - 1e-9))


def revolved_height(rho: np.ndarray, r: np.ndarray, h: np.ndarray, front: float) -> np.ndarray:
    """h [m] at the distances ``rho`` [m] from the axis: linear between the profile's points (r, h),
    h[0] on the axis, falling to 0 at the front radius; NaN outside the disc."""
    rr = np.concatenate([[0.0], r, [max(front, r[-1])]]) if len(r) else np.array([0.0, front])
    hh = np.concatenate([[h[0]], h, [0.0]]) if len(h) else np.array([0.0, 0.0])
    out = np.interp(rho, rr, hh)
    return np.where(rho < front, out, np.nan)


def top_view(r, h, front: float, extent: float, size: int, t: float, diameter: float | None = None,
             title: str = "slump flow, top view") -> Image.Image:
    """The disc seen from above, coloured by its height (the profile h(r) revolved), over the board
    [-extent, extent]^2 [m] in a square of ``size`` px, with the 500 mm circle (grey) and the circle
    of the slump-flow diameter ``diameter`` [m] (black); colour bar in mm."""
    c = (np.arange(size) + 0.5) / size * 2 * extent - extent
    X, Y = np.meshgrid(c, -c)
    z = revolved_height(np.hypot(X, Y), np.asarray(r, float), np.asarray(h, float), front)
    lo, hi = height_range_mm(h)
    rgb = _cmap()(np.clip((1e3 * np.nan_to_num(z) - lo) / (hi - lo), 0.0, 1.0))[:, :, :3]
    rgb[np.isnan(z)] = np.array(BG) / 255.0
    plot = Image.fromarray((rgb * 255).astype(np.uint8), "RGB")
    d = ImageDraw.Draw(plot)
    px = size / (2 * extent)  # px per metre
    circles = [(0.25, (110, 110, 110), "500 mm", 1)]  # (radius [m], colour, label, below: +1 / above: -1)
    if diameter is not None:
        circles.append((diameter / 2, (0, 0, 0), f"SF {1e3 * diameter:.0f} mm", -1))
    for radius, colour, text, side in circles:
        if radius >= extent:
            continue
        q = radius * px
        d.ellipse([size / 2 - q, size / 2 - q, size / 2 + q, size / 2 + q], outline=colour, width=2)
        at = (size / 2 + 0.72 * q + 3, size / 2 + side * 0.72 * q - (0 if side > 0 else 14))
        d.rectangle(d.textbbox(at, text, font=_font(12)), fill=BG)
        d.text(at, text, fill=colour, font=_font(12))
    return compose(plot, "height", "mm", False, lo, hi, t, title)


class SurfaceView:
    """The revolved free surface in 3D: a mesh of z = h(r) over (r cos a, r sin a), true scale,
    coloured by height, on a grey board, seen from a fixed camera, at the frames' size: GGUI's 3D
    scene (with the surface's normals, an ambient and a point light) in the frames' headless window
    (``renderer``'s: Taichi 1.7.4 crashes tearing down a second GGUI window after both have drawn),
    or matplotlib's 3D axes (unlit) where the frames fell back to matplotlib. ``extent`` [m]: the
    board's half-width; ``top`` [m]: the tallest surface the camera frames (the cone)."""

    N_R, N_A = 96, 128  # mesh nodes along r (axis to front) and around the axis

    def __init__(self, extent: float, top: float, renderer: Renderer):
        self.extent, self.top = float(extent), float(top)
        self.size = (renderer.layout.plot_w, renderer.layout.plot_h)
        self.backend = renderer.backend
        if self.backend == "ggui":
            self._init_ggui(renderer)

    def mesh(self, r, h, front: float):
        """Vertices (N_R N_A, 3) [m], normals, colours (turbo of the height in mm over
        :func:`height_range_mm`) and triangle indices of the surface of revolution."""
        rs = np.linspace(0.0, front, self.N_R)
        z = np.nan_to_num(revolved_height(rs, np.asarray(r, float), np.asarray(h, float), front + 1e-12))
        a = np.linspace(0.0, 2 * np.pi, self.N_A, endpoint=False)
        ca, sa = np.cos(a)[None, :], np.sin(a)[None, :]
        R, Z = rs[:, None] * np.ones_like(ca), z[:, None] * np.ones_like(ca)
        verts = np.stack([R * ca, R * sa, Z], -1).reshape(-1, 3)
        dz = np.gradient(z, rs)[:, None] * np.ones_like(ca)  # z = h(r): normal (-h' cos a, -h' sin a, 1)
        nrm = np.stack([-dz * ca, -dz * sa, np.ones_like(dz)], -1).reshape(-1, 3)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        lo, hi = height_range_mm(h)
        col = _cmap()(np.clip((1e3 * verts[:, 2] - lo) / (hi - lo), 0.0, 1.0))[:, :3]
        i, j = np.meshgrid(np.arange(self.N_R - 1), np.arange(self.N_A), indexing="ij")
        v00, v10 = i * self.N_A + j, (i + 1) * self.N_A + j
        v01, v11 = i * self.N_A + (j + 1) % self.N_A, (i + 1) * self.N_A + (j + 1) % self.N_A
        tri = np.stack([v00, v10, v11, v00, v11, v01], -1).reshape(-1, 3)
        return verts, nrm, col, tri

    FOV = 40.0  # degrees, vertical

    def _camera(self):
        """Eye and target [m]: 35 degrees above the board, in front of it, as far as the board
        (seen about 0.6 half-widths tall) needs to fit the window's height and width."""
        e, el = self.extent, math.radians(35.0)
        target = np.array([0.0, 0.0, 0.15 * self.top])
        half = math.tan(math.radians(self.FOV / 2))  # visible half-height per unit distance
        dist = 1.1 * e * max(0.6 / half, self.size[1] / (self.size[0] * half))
        return target + dist * np.array([0.0, -math.cos(el), math.sin(el)]), target

    # ------------------------------------------------------------------ GGUI
    def _init_ggui(self, renderer):
        import taichi as ti

        self._window, self._canvas = renderer._window, renderer._canvas
        self._scene = self._window.get_scene()  # ti.ui.Scene, from its window (taichi >= 1.6)
        self._camera_ti = ti.ui.Camera()
        nv, nt = self.N_R * self.N_A + 4, 2 * (self.N_R - 1) * self.N_A + 2  # the surface and the board
        self._v = ti.Vector.field(3, ti.f32, shape=nv)
        self._n = ti.Vector.field(3, ti.f32, shape=nv)
        self._c = ti.Vector.field(3, ti.f32, shape=nv)
        self._i = ti.field(ti.i32, shape=3 * nt)

    def _with_board(self, verts, nrm, col, tri):
        """The surface's mesh and the board's square (just below z = 0) as one mesh: a second mesh
        after the frames' lines is not drawn by GGUI in Taichi 1.7.4."""
        e, nv = self.extent, len(verts)
        board = np.array([[-e, -e, -1e-4], [e, -e, -1e-4], [e, e, -1e-4], [-e, e, -1e-4]])
        up, grey, two = np.tile([0.0, 0.0, 1.0], (4, 1)), np.full((4, 3), 0.82), nv + np.array([[0, 1, 2], [0, 2, 3]])
        return (np.concatenate([verts, board]), np.concatenate([nrm, up]), np.concatenate([col, grey]),
                np.concatenate([tri, two]))

    def _draw_ggui(self, verts, nrm, col, tri):
        eye, target = self._camera()
        cam = self._camera_ti
        cam.position(*eye)
        cam.lookat(*target)
        cam.up(0.0, 0.0, 1.0)
        cam.fov(self.FOV)
        verts, nrm, col, tri = self._with_board(verts, nrm, col, tri)
        self._v.from_numpy(verts.astype(np.float32))
        self._n.from_numpy(nrm.astype(np.float32))
        self._c.from_numpy(col.astype(np.float32))
        self._i.from_numpy(tri.reshape(-1).astype(np.int32))
        sc = self._scene
        sc.set_camera(cam)
        sc.ambient_light((0.45, 0.45, 0.45))
        sc.point_light(pos=tuple(eye + np.array([self.extent, 0.0, 2.0 * self.extent])), color=(0.75, 0.75, 0.75))
        sc.mesh(self._v, indices=self._i, normals=self._n, per_vertex_color=self._c, two_sided=True)
        self._canvas.set_background_color((1.0, 1.0, 1.0))
        self._canvas.scene(sc)
        img = self._window.get_image_buffer_as_numpy()  # (w, h, 4) floats, origin bottom-left
        img = np.clip(np.flip(np.transpose(img[:, :, :3], (1, 0, 2)), axis=0) * 255, 0, 255).astype(np.uint8)
        return Image.fromarray(img, "RGB")

    # ------------------------------------------------------------------ matplotlib
    def _draw_mpl(self, verts, nrm, col, tri):
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        dpi, (w, h) = 100, self.size
        fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi)
        FigureCanvasAgg(fig)
        ax = fig.add_axes([0, 0, 1, 1], projection="3d")
        ax.computed_zorder = False  # the board under the surface, in the order drawn
        e = self.extent
        ax.plot_surface(np.array([[-e, e], [-e, e]]), np.array([[-e, -e], [e, e]]), np.full((2, 2), -1e-4),
                        color=(0.82, 0.82, 0.82), shade=False, zorder=0)
        shape = (self.N_R, self.N_A)
        X, Y, Z = (np.concatenate([v.reshape(shape), v.reshape(shape)[:, :1]], 1) for v in verts.T)
        C = np.concatenate([col.reshape(shape + (3,)), col.reshape(shape + (3,))[:, :1]], 1)
        ax.plot_surface(X, Y, Z, facecolors=C, shade=False, linewidth=0, antialiased=False, zorder=1)
        ax.set_xlim(-e, e)
        ax.set_ylim(-e, e)
        ax.set_zlim(0.0, self.top)
        ax.set_box_aspect((2 * e, 2 * e, self.top), zoom=1.25)  # true scale
        ax.view_init(elev=35, azim=-90)
        ax.axis("off")
        fig.canvas.draw()
        buf = np.asarray(fig.canvas.buffer_rgba())[:, :, :3]
        return Image.fromarray(np.ascontiguousarray(buf), "RGB").resize(self.size)

    def frame(self, r, h, front: float, t: float, title: str = "slump flow, 3D") -> Image.Image:
        """The 3D view of the profile (r, h) [m] with front radius ``front`` [m] at time t, with a colour
        bar of the height in mm."""
        parts = self.mesh(r, h, front)
        plot = self._draw_ggui(*parts) if self.backend == "ggui" else self._draw_mpl(*parts)
        lo, hi = height_range_mm(h)
        return compose(plot, "height", "mm", False, lo, hi, t, title)
