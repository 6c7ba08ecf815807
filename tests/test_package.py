"""The built wheel: no test files, and what ``epitool bench`` needs from an installed epitool.

The wheel is built from a copy of the repository (so that ``build/`` and ``*.egg-info`` are
not written into the working tree, and no stale ``build/lib`` from an earlier build can leak
files into it) with ``pip wheel --no-deps --no-build-isolation``: the build backend is the
one installed with the test extras (pyproject.toml), no download.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", "build", "dist", "*.egg-info", "__pycache__", ".hypothesis", ".pytest_cache", "*.pyc"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                           "--quiet", "-w", str(tmp / "dist"), str(src)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    wheels = list((tmp / "dist").glob("epitool-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


@pytest.fixture(scope="module")
def names(wheel) -> list[str]:
    with zipfile.ZipFile(wheel) as zf:
        return zf.namelist()


def _py(folder: Path) -> set[str]:
    return {p.name for p in folder.glob("*.py")}


def test_wheel_has_no_test_files(names):
    assert names, "empty wheel"
    base = [n.rsplit("/", 1)[-1] for n in names]
    assert not [n for n in base if n.startswith("test_") and n.endswith(".py")]
    assert "conftest.py" not in base
    assert not [n for n in base if n.startswith("naive_")]  # the twins' old home was tests/
    assert not [n for n in names if n.startswith("tests/") or "/tests/" in n]
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    # only the three top-level packages and the metadata
    top = {n.split("/", 1)[0] for n in names}
    meta = top - {"epitool", "epimodel"}
    assert "epitool" in top and "epimodel" in top and len(meta) == 1 and meta.pop().endswith(".dist-info")


def test_wheel_ships_the_reference_twins_benchmarks_and_scenes(names):
    got = set(names)
    twins = {f"epitool/_reference/{n}" for n in _py(ROOT / "epitool" / "_reference")}
    model_twins = {f"epimodel/_reference/{n}" for n in _py(ROOT / "model" / "_reference")}
    assert {"epitool/_reference/__init__.py", "epitool/_reference/measure.py",
            "epitool/_reference/spatial.py", "epitool/_reference/dynamics.py",
            "epitool/_reference/wavelets.py"} <= twins <= got
    assert {"epimodel/_reference/__init__.py", "epimodel/_reference/kernels.py",
            "epimodel/_reference/effects.py"} <= model_twins <= got
    from epitool.bench import MODULES

    benches = {f"epitool/benchmarks/{n}" for n in _py(ROOT / "benchmarks")}
    assert {f"epitool/benchmarks/bench_{m}.py" for m in MODULES} | {"epitool/benchmarks/common.py"} <= benches
    assert benches <= got
    scenes = {f"epitool/benchmarks/scenes/{p.name}" for p in (ROOT / "sample_data" / "scenes").glob("*.toml")}
    assert scenes and scenes <= got
    assert "epitool/bench.py" in got and "epitool/commands/bench.py" in got


def test_benchmarks_import_from_the_wheel_alone(wheel, tmp_path):
    """The benchmark modules that time against the twins import from the unpacked wheel,
    with neither the repository's tests/ nor benchmarks/ reachable."""
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as zf:
        zf.extractall(site)
    code = ("import epitool, epimodel, epitool.bench as b\n"
            "import epitool.benchmarks.bench_dynamics, epitool.benchmarks.bench_effects\n"
            "import epitool.benchmarks.bench_model, epitool.benchmarks.bench_measure\n"
            "import epitool._reference.spatial, epimodel._reference.kernels\n"
            "import sys\n"
            "mods = [m for m in sys.modules.values() if getattr(m, '__file__', None)\n"
            "        and m.__name__.split('.')[0] in ('epitool', 'epimodel')]\n"
            "print('\\n'.join(sorted(m.__file__ for m in mods)))\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                          env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    files = proc.stdout.split()
    assert files and all(Path(f).resolve().is_relative_to(site.resolve()) for f in files), \
        [f for f in files if not Path(f).resolve().is_relative_to(site.resolve())]
