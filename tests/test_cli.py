"""The command: scc-taichi (pip install .), python -m scc_taichi and python main.py are one CLI."""
import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

from conftest import ROOT

import scc_taichi


def _run(args):
    return subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_version_from_each_entry():
    want = f"scc-taichi {scc_taichi.__version__}"
    for args in ([sys.executable, "main.py", "--version"], [sys.executable, "-m", "scc_taichi", "--version"]):
        r = _run(args)
        assert r.returncode == 0 and r.stdout.strip() == want, (args, r.stdout, r.stderr)


def test_installed_command():
    """setup.sh installs the project (pip install -e .): the console script scc-taichi runs cli.main."""
    try:
        dist = metadata.distribution("scc-taichi")
    except metadata.PackageNotFoundError:
        raise AssertionError("scc-taichi is not installed in this environment: run bash setup.sh") from None
    (ep,) = [e for e in dist.entry_points if e.group == "console_scripts" and e.name == "scc-taichi"]
    assert ep.value == "scc_taichi.cli:main"
    assert dist.version == scc_taichi.__version__
    exe = Path(sys.executable).parent / "scc-taichi"
    r = _run([str(exe), "--version"])
    assert r.returncode == 0 and r.stdout.strip() == f"scc-taichi {scc_taichi.__version__}"
    r = _run([str(exe), "--config", "configs/slump_coarse.json", "--set", "run.vtk_interval=-1"])
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "error: run.vtk_interval: got -1.0; allowed: a number in [0, 10000] s"]


def _name(req: str) -> str:
    return re.split(r"[<>=!~ ;\[]", req.strip(), maxsplit=1)[0].lower()


def test_pyproject_and_requirements_agree():
    """Every dependency of the package is pinned alike in requirements.txt (setup.sh installs that)."""
    proj = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = {_name(r): r.strip() for r in (ROOT / "requirements.txt").read_text().splitlines()
            if r.strip() and not r.startswith("#")}
    for dep in proj["dependencies"] + proj["optional-dependencies"]["test"]:
        assert reqs.get(_name(dep)) == dep, dep
    assert proj["scripts"] == {"scc-taichi": "scc_taichi.cli:main"}
