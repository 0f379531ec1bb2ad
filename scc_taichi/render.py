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
        return self._compose(plot, label, unit, log, lo, hi, t, title)

    def _compose(self, plot, label, unit, log, lo, hi, t, title):
        L = self.layout
        img = Image.new("RGB", (L.width, L.height), BG)
        img.paste(plot, (0, TOP_H))
        d = ImageDraw.Draw(img)
        f = _font(15)
        fs = _font(12)
        d.text((8, 8), f"{title}  t = {t:6.3f} s   {label} [{unit}]", fill=(0, 0, 0), font=f)
        # colour bar
        bx0, bx1 = L.plot_w + 14, L.plot_w + 34
        by0, by1 = TOP_H + 6, L.height - 8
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
    mu0 = cfg.material.mu0_ratio * mu_p if cfg.material.yield_stress > 0 else mu_p * 10
    return {"velocity": (0.0, round(vref, 2)), "pressure": (0.0, rho * max(g, 1e-6) * H),
            "shear_rate": (-2.0, 2.0), "viscosity": (math.log10(mu_p), math.log10(mu0))}
