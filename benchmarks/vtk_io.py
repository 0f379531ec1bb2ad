"""The cost of a VTK frame against a PNG frame, on the 2 mm slump (configs/slump.json).

The run goes to t = 0.3 s (the cone lifting, the concrete moving: the arrays are not the lattice's
zeros), then writes one frame of that snapshot many times, interleaved so that a busy machine
affects every writer alike: the particles and walls with meshio (zlib, the project's writer:
scc_taichi.vtk), with meshio uncompressed, with pyevtk (``pointsToVTK``, raw appended binary), and
the PNG frames of the run's fields. Writes benchmarks/results/vtk_io.json.

    .venv/bin/python -m benchmarks.vtk_io [--repeat 7]
"""
import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _pyevtk(path_stem, x, data):
    from pyevtk.hl import pointsToVTK

    c = np.ascontiguousarray
    d = {}
    for k, v in data.items():
        d[k] = tuple(c(v[:, j]) for j in range(3)) if v.ndim == 2 else c(v)
    z = np.zeros(len(x), dtype=x.dtype)
    return pointsToVTK(str(path_stem), c(x[:, 0]), c(x[:, 1]), z, data=d)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--t", type=float, default=0.3, help="simulated time of the snapshot [s]")
    a = ap.parse_args(argv)

    import meshio

    from scc_taichi import config, render, runtime, scenes, vtk
    from scc_taichi.solver import ISPH

    cfg = config.load(ROOT / "configs" / "slump.json")
    runtime.init("cpu", cfg.numerics.precision)
    scene = scenes.build(cfg)
    sim = ISPH(cfg, scene)
    while sim.t < a.t:
        sim.step()
    snap = sim.snapshot()
    h = sim.table.h_tab.to_numpy()
    data = vtk.particle_data(snap, h)
    x = np.asarray(snap["x"])
    r = cfg.run
    rend = render.Renderer(scene.view, r.resolution, sim.state.n_fluid, cfg.numerics.dx, r.renderer,
                           len(render.outline(scene, 0.0)))
    ranges = render.field_ranges(cfg, scene)
    values = {"velocity": np.linalg.norm(snap["u"], axis=1), "pressure": snap["p"], "shear_rate": snap["gammadot"]}
    out = Path(tempfile.mkdtemp(prefix="vtk_io_"))
    (out / "vtk").mkdir()

    def meshio_zlib():
        w = vtk.Writer(out, scene, h)
        w.frame(snap, sim.t)
        return [out / f for f in w.entries[-1][1]]

    def meshio_raw():
        p = out / "raw.vtu"
        mesh = meshio.Mesh(vtk._xyz(x), [("vertex", np.arange(len(x))[:, None])], point_data=data)
        meshio.write(p, mesh, file_format="vtu", binary=True, compression=None)
        return [p]

    def pyevtk():
        return [Path(_pyevtk(out / "evtk", x, data))]

    def png():
        from scc_taichi import io

        walls = render.outline(scene, sim.t)
        paths = []
        for f in r.fields:
            img = rend.frame(x, values[f], f, ranges[f], sim.t, walls, title="slump")
            p = out / f"{f}.png"
            io.save_png(p, img)
            paths.append(p)
        return paths

    writers = {"meshio_zlib": meshio_zlib, "meshio_raw": meshio_raw, "pyevtk": pyevtk, "png_frames": png}
    times = {k: [] for k in writers}
    sizes = {}
    for f in writers.values():  # warm up (imports, GGUI's first frame)
        f()
    for _ in range(a.repeat):
        for k, f in writers.items():
            t0 = time.perf_counter()
            paths = f()
            times[k].append(time.perf_counter() - t0)
            sizes[k] = sum(p.stat().st_size for p in paths)
    rend.close()
    back = meshio.read(out / "vtk" / "particles_0000.vtu")
    assert np.allclose(back.point_data["pressure"], data["pressure"])
    res = {"config": "configs/slump.json", "particles": int(len(x)), "t": sim.t, "repeat": a.repeat,
           "renderer": rend.backend, "png_fields": list(r.fields),
           "ms_per_frame": {k: 1e3 * float(np.median(v)) for k, v in times.items()},
           "ms_min": {k: 1e3 * float(np.min(v)) for k, v in times.items()},
           "bytes_per_frame": sizes}
    (ROOT / "benchmarks" / "results").mkdir(exist_ok=True)
    (ROOT / "benchmarks" / "results" / "vtk_io.json").write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
