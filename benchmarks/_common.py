"""Shared bits of the benchmark scripts: machine description, result files, tables."""
import os
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
sys.path.insert(0, str(ROOT))


def machine() -> dict:
    """The CPU (model, family, whether it has AVX-512: LLVM's code, and so the rounding of a chaotic run,
    differs between AVX2 and AVX-512 machines), cores, Python and Taichi."""
    info = {}
    try:
        for line in open("/proc/cpuinfo"):
            key, _, value = line.partition(":")
            info.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    import taichi as ti

    return {"cpu": info.get("model name", ""), "cpu_family": info.get("cpu family", ""),
            "avx512": "avx512f" in info.get("flags", "").split(), "cores": os.cpu_count(),
            "python": platform.python_version(), "taichi": ".".join(map(str, ti.__version__))}


def write(name: str, payload: dict) -> Path:
    from scc_taichi import io

    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    io.write_json(path, payload)
    return path


def table(rows: list[dict], cols: list[str]) -> str:
    def f(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    w = {c: max(len(c), *(len(f(r.get(c, ""))) for r in rows)) for c in cols}
    lines = [" | ".join(c.ljust(w[c]) for c in cols), "-|-".join("-" * w[c] for c in cols)]
    lines += [" | ".join(f(r.get(c, "")).ljust(w[c]) for c in cols) for r in rows]
    return "\n".join(lines)
