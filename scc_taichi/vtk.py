"""ParaView files: every ``run.vtk_interval`` simulated seconds the particles and the walls as VTK
XML unstructured grids (``vtk/particles_NNNN.vtu``, ``vtk/walls_NNNN.vtu``), and ``run.pvd``, the
collection that gives each file its time, so that ParaView, VisIt or PyVista open the run as a time
series. Written with meshio (binary, zlib; README, "Output files": chosen over pyevtk by measuring
``benchmarks.vtk_io``).

The particles are VTK vertices at z = 0 with the point data of :data:`POINT_DATA`; the walls (the
floor, the cone, the gate where they are at that time) and the bars (polygons of
``render.CIRCLE_SEGMENTS`` sides) are line cells with the cell data ``part``: the wall's index in
the scene's walls, then the bars'. An axisymmetric scene (``scene.info["axisymmetric"]``, the x axis
the radius) also writes the section revolved about the y axis (:func:`revolve`), as
``vtk/revolved_NNNN.vtu``.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from . import io

# point data name: (snapshot key, unit, meaning)
POINT_DATA = {
    "velocity": ("u", "m/s", "velocity (3 components, z = 0)"),
    "pressure": ("p", "Pa", "pressure"),
    "shear_rate": ("gammadot", "1/s", "shear rate"),
    "viscosity": ("mu", "Pa s", "effective (Cross) viscosity"),
    "free_surface": ("fs", "-", "1 on the free surface, else 0"),
    "smoothing_length": ("lev", "m", "smoothing length h (from the particle's level)"),
    "particle_id": ("pid", "-", "the particle's number at the start (it follows a particle through the run)"),
}
REVOLVE_SEGMENTS = 48  # copies of an axisymmetric section around the axis


def _xyz(xy: np.ndarray) -> np.ndarray:
    return np.column_stack([xy, np.zeros(len(xy), dtype=xy.dtype)])


def particle_data(snap: dict, h_levels: np.ndarray) -> dict:
    """The point data of a snapshot (``ISPH.snapshot``): velocity as a 3-vector, the scalars, the
    smoothing length h_levels[lev] [m]."""
    u = np.asarray(snap["u"])
    return {"velocity": _xyz(u), "pressure": np.asarray(snap["p"]), "shear_rate": np.asarray(snap["gammadot"]),
            "viscosity": np.asarray(snap["mu"]), "free_surface": np.asarray(snap["fs"]).astype(np.uint8),
            "smoothing_length": np.asarray(h_levels, dtype=u.dtype)[np.asarray(snap["lev"])],
            "particle_id": np.asarray(snap["pid"]).astype(np.int32)}


def revolve(x: np.ndarray, data: dict, n: int = REVOLVE_SEGMENTS):
    """An axisymmetric section (x = radius >= 0, y = height) revolved about the y axis in ``n``
    equal angles: points (r cos a, y, r sin a), velocity (u_r cos a, u_y, u_r sin a), scalars
    copied. Returns the (N n, 3) points and the point data."""
    a = 2 * np.pi * np.arange(n) / n
    c, s = np.cos(a)[None, :], np.sin(a)[None, :]
    r, y = x[:, :1], np.repeat(x[:, 1:2], n, axis=1)
    pts = np.stack([r * c, y, r * s], axis=-1).reshape(-1, 3).astype(x.dtype)
    out = {}
    for k, v in data.items():
        if k == "velocity":
            ur, uy = v[:, :1], np.repeat(v[:, 1:2], n, axis=1)
            out[k] = np.stack([ur * c, uy, ur * s], axis=-1).reshape(-1, 3).astype(v.dtype)
        else:
            out[k] = np.repeat(v, n, axis=0)
    return pts, out


def outline_lines(segments) -> tuple[np.ndarray, np.ndarray]:
    """Points (2 M, 3) and line cells (M, 2) of M segments ((a, b) pairs)."""
    pts = np.array([p for seg in segments for p in seg], dtype=np.float64).reshape(-1, 2)
    return _xyz(pts), np.arange(len(pts), dtype=np.int64).reshape(-1, 2)


def _write_mesh(path: Path, mesh) -> None:
    """A mesh as a .vtu file, atomically (a temporary name in the same folder, then rename)."""
    import meshio

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".vtu", dir=path.parent)
    os.close(fd)
    try:
        meshio.write(tmp, mesh, file_format="vtu", binary=True, compression="zlib")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_particles(path: Path, x: np.ndarray, data: dict) -> None:
    import meshio

    pts = x if x.shape[1] == 3 else _xyz(x)
    cells = [("vertex", np.arange(len(pts), dtype=np.int64)[:, None])]
    _write_mesh(Path(path), meshio.Mesh(pts, cells, point_data=data))


def write_lines(path: Path, segments, parts) -> None:
    """The walls and bars as line cells, cell data ``part`` (one integer per segment)."""
    import meshio

    pts, lines = outline_lines(segments)
    _write_mesh(Path(path), meshio.Mesh(pts, [("line", lines)], cell_data={"part": [np.asarray(parts, np.int32)]}))


def pvd_text(entries: list[tuple[float, list[str]]]) -> str:
    """The .pvd collection: for each (time, files) one DataSet per file, ``part`` its position."""
    rows = [f'    <DataSet timestep="{t:.9g}" group="" part="{k}" file={quoteattr(f)}/>'
            for t, files in entries for k, f in enumerate(files)]
    return ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            "  <Collection>\n" + "\n".join(rows) + ("\n" if rows else "") + "  </Collection>\n</VTKFile>\n")


class Writer:
    """The VTK frames of one run folder: ``frame`` writes one, and rewrites ``run.pvd`` with it (so
    the collection of an interrupted run opens too). ``entries``: (t, files) of the frames so far
    (kept in the checkpoint, so that a resumed run goes on numbering)."""

    def __init__(self, run_dir: Path, scene, h_levels, entries=None):
        self.run_dir = Path(run_dir)
        self.scene = scene
        self.h_levels = np.asarray(h_levels)
        self.axisymmetric = bool(scene.info.get("axisymmetric", False))
        self.entries = [(float(t), list(f)) for t, f in (entries or [])]
        (self.run_dir / "vtk").mkdir(exist_ok=True)

    def frame(self, snap: dict, t: float) -> list[Path]:
        from . import render

        k = len(self.entries)
        data = particle_data(snap, self.h_levels)
        files = [f"vtk/particles_{k:04d}.vtu", f"vtk/walls_{k:04d}.vtu"]
        write_particles(self.run_dir / files[0], np.asarray(snap["x"]), data)
        segs = render.outline(self.scene, t)
        nw = len(self.scene.walls)
        parts = list(range(nw)) + [nw + (j // render.CIRCLE_SEGMENTS) for j in range(len(segs) - nw)]
        write_lines(self.run_dir / files[1], segs, parts)
        if self.axisymmetric:
            files.append(f"vtk/revolved_{k:04d}.vtu")
            write_particles(self.run_dir / files[2], *revolve(np.asarray(snap["x"]), data))
        self.entries.append((float(t), files))
        io.atomic_write_bytes(self.run_dir / "run.pvd", pvd_text(self.entries).encode())
        return [self.run_dir / f for f in files]
