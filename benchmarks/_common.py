"""Shared bits of the benchmark scripts: machine description, result files, tables."""
import os
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
sys.path.insert(0, str(ROOT))


def machine() -> dict:
    cpu = ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import taichi as ti

    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "taichi": ".".join(map(str, ti.__version__))}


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
