"""The run folder: resolved config, frames, time series, summary. Every file is written atomically
(temporary name in the same folder, then rename), so a killed run never leaves half a file."""
import csv
import io as _io
import json
import os
import tempfile
from datetime import datetime, timezone
from pathlib import Path


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_jsonable) + "\n").encode())


def _jsonable(o):
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r.get(k)) for k in columns})
    atomic_write_bytes(path, buf.getvalue().encode())


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.7g}"
    return "" if v is None else v


def save_png(path: Path, image) -> None:
    """image: a PIL image."""
    buf = _io.BytesIO()
    image.save(buf, format="PNG", optimize=False)
    atomic_write_bytes(path, buf.getvalue())


def new_run_dir(root: str | Path, prefix: str) -> Path:
    """A new folder root/prefix_YYYYmmdd-HHMMSS[_k]; never one that exists."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    for k in range(1000):
        name = f"{prefix}_{stamp}" + (f"_{k}" if k else "")
        d = root / name
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
    raise RuntimeError(f"cannot create a new run folder under {root}")
