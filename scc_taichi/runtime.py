"""Taichi start-up for entry points and test fixtures (never at import)."""
from __future__ import annotations

import taichi as ti


def init(arch: str = "cpu", precision: str = "f32", threads: int = 0, debug: bool = False):
    """ti.init for a run. arch: cpu or gpu (gpu falls back to cpu, with a notice, where none exists)."""
    kw = dict(default_fp=ti.f64 if precision == "f64" else ti.f32, default_ip=ti.i32,
              offline_cache=True, debug=debug, log_level=ti.WARN)
    if threads:
        kw["cpu_max_num_threads"] = int(threads)
    if arch == "gpu":
        ti.init(arch=ti.gpu, **kw)
        if ti.lang.impl.current_cfg().arch not in (ti.cuda, ti.vulkan, ti.metal, ti.opengl, ti.amdgpu):
            print("notice: no GPU backend is available here; running on the CPU")
    else:
        ti.init(arch=ti.cpu, **kw)
    return ti.lang.impl.current_cfg().arch
