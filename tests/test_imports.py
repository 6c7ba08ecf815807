"""Import hygiene of the two packages (issue 13, "Library first").

* every module of ``epitool`` and ``epimodel`` imports on its own in a fresh interpreter;
* all of them import together in several seeded random orders, each in a fresh interpreter;
* the import graph of ``model/`` (module-level *and* function-level imports) has no cycle;
* no library module of ``epitool`` imports ``argparse`` or ``epitool.commands`` (those belong
  to the CLI layer: ``epitool/commands/`` and ``epitool/cli.py``).

The modules are discovered from the package folders (and from the packages that
``pyproject.toml`` maps onto other folders, such as ``epitool.benchmarks``), so a module added
later is checked without editing this file.
"""

from __future__ import annotations

import ast
import functools
import importlib.util
import os
import random
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# ``epitool.__main__`` is the ``python -m epitool`` entry point: importing it runs the CLI
SKIP = {"epitool.__main__"}


def _package_dir(name: str) -> Path | None:
    try:
        # a top-level name imports nothing; a subpackage imports its parents, and a broken
        # parent is reported by the import tests below, not by the discovery
        spec = importlib.util.find_spec(name)
    except Exception:
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0])


def _mapped_packages() -> list[str]:
    """The packages pyproject.toml lists (some map onto folders outside their parent's)."""
    path = ROOT / "pyproject.toml"
    if not path.exists():
        return []
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    cfg = tomllib.loads(path.read_text()).get("tool", {}).get("setuptools", {})
    return [p for p in cfg.get("packages", []) if isinstance(p, str)
            and p.split(".")[0] in ("epitool", "epimodel")]


def _walk(pkg: str, folder: Path, out: set) -> None:
    out.add(pkg)
    for p in sorted(folder.iterdir()):
        if p.suffix == ".py" and p.stem != "__init__":
            # test modules are not library modules (the wheel may still map tests/ somewhere)
            if not (p.stem.startswith("test_") or p.stem == "conftest"):
                out.add(f"{pkg}.{p.stem}")
        elif p.is_dir() and (p / "__init__.py").exists():
            _walk(f"{pkg}.{p.name}", p, out)


@functools.lru_cache(maxsize=None)
def all_modules() -> tuple:
    """Every importable module of epitool and epimodel, sorted."""
    out: set = set()
    for pkg in ("epitool", "epimodel"):
        _walk(pkg, _package_dir(pkg), out)
    for pkg in _mapped_packages():
        if pkg not in out:  # mapped elsewhere, e.g. epitool.benchmarks -> benchmarks/
            folder = _package_dir(pkg)
            if folder is not None:
                _walk(pkg, folder, out)
    return tuple(sorted(out - SKIP))


def _python(code: str, timeout: float = 300) -> subprocess.CompletedProcess:
    # the test's own interpreter and environment (an install through PYTHONPATH included),
    # started outside the source tree: ``python -c`` puts its working directory first on
    # sys.path, and from the project root that would import the source folder ``epitool/``
    # (which has no ``benchmarks`` subpackage: the wheel maps it from ``benchmarks/``)
    # instead of the installed package that the test process itself imported
    import tempfile

    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=timeout, cwd=tempfile.gettempdir())


def test_discovery_finds_both_packages():
    # a guard on the discovery itself: an empty or partial list would make the tests vacuous
    for name in ("epitool.cli", "epitool.commands.analyze", "epitool.measure", "epimodel.mesh",
                 "epimodel.scene", "epimodel.kernels"):
        assert name in all_modules()
    assert len(all_modules()) >= 40


# Each module is imported by a child forked from a driver that has imported only heavy
# third-party libraries (no module of this project): the child's project imports start from
# nothing, as in a fresh interpreter, at ~0.1 s per module instead of ~2 s. The random-order
# test below uses truly fresh interpreters, so over its seeds a different module is the very
# first import each time, third-party libraries included.
_PRELOAD = ["numpy", "pandas", "numba", "scipy.ndimage", "scipy.spatial", "scipy.optimize",
            "scipy.special", "scipy.signal", "scipy.stats", "scipy.sparse", "skimage.measure",
            "matplotlib"]

_ALONE_DRIVER = textwrap.dedent("""
    import importlib, json, os, sys, traceback
    for name in {preload!r}:
        try:
            importlib.import_module(name)
        except ImportError:
            pass
    assert not any(m.split(".")[0] in ("epitool", "epimodel") for m in sys.modules)
    failures, running = {{}}, {{}}

    def reap():
        pid, status = os.wait()
        name, r = running.pop(pid)
        with os.fdopen(r, "rb") as f:
            err = f.read().decode()
        if status != 0:
            failures[name] = err or f"exit status {{status}}"

    for name in {modules!r}:
        if len(running) >= {jobs}:
            reap()
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(r)
            code = 0
            try:
                importlib.import_module(name)
            except BaseException:
                # the tail only: a child must never block on a full pipe
                os.write(w, traceback.format_exc()[-8000:].encode())
                code = 1
            os.close(w)
            os._exit(code)
        os.close(w)
        running[pid] = (name, r)
    while running:
        reap()
    print(json.dumps(failures))
""")


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the per-module driver forks (POSIX)")
def test_every_module_imports_alone():
    jobs = max(1, min(2, os.cpu_count() or 1))  # one child per core
    res = _python(_ALONE_DRIVER.format(preload=_PRELOAD, modules=all_modules(), jobs=jobs))
    assert res.returncode == 0, res.stderr[-4000:]
    import json

    failures = json.loads(res.stdout.strip().splitlines()[-1])
    assert not failures, "modules that fail to import on their own:\n" + "\n".join(
        f"--- {k}\n{v[-1500:]}" for k, v in failures.items())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_all_modules_import_in_random_order(seed):
    order = list(all_modules())
    random.Random(seed).shuffle(order)
    code = ("import importlib\n"
            f"for name in {order!r}:\n"
            "    importlib.import_module(name)\n")
    res = _python(code)
    assert res.returncode == 0, f"import order (seed {seed}) {order} failed:\n{res.stderr[-4000:]}"


# --- static import graph ------------------------------------------------------------------

def import_graph(folder: Path, package: str) -> dict[str, set]:
    """Intra-package import graph of the package in ``folder`` (module -> modules it imports).

    Nodes are dotted names relative to the package (``"mesh"``, ``"_reference.kernels"``;
    a package is its ``__init__``: ``"__init__"`` for the top one, ``"_reference"`` for a
    subpackage). Every ``import``/``from ... import`` statement counts, wherever it is
    (module level, function bodies, ``try`` blocks), since a function-level import closes a
    cycle at call time just as surely. ``from . import x`` is an edge to ``x`` when ``x`` is
    a submodule, else to the package; the implicit import of a module's parent packages
    (always already under way) is not an edge.
    """
    files = {}
    for path in sorted(folder.rglob("*.py")):
        rel = path.relative_to(folder).with_suffix("").parts
        if "__pycache__" in rel:
            continue
        is_pkg = rel[-1] == "__init__"
        parts = rel[:-1] if is_pkg else rel
        files[parts] = (path, is_pkg)

    def node(parts: tuple) -> str:
        return ".".join(parts) if parts else "__init__"

    def resolve(base: tuple, names) -> set:
        # base: the module or package named in the statement; names: what it imports
        if base not in files:
            return set()
        out = {node(base + (n,)) for n in names if base + (n,) in files}
        if not names or len(out) < len(names):
            out.add(node(base))  # something else is taken from ``base`` itself
        return out

    graph: dict[str, set] = {node(k): set() for k in files}
    for parts, (path, is_pkg) in files.items():
        me = node(parts)
        pkg = parts if is_pkg else parts[:-1]
        tree = ast.parse(path.read_text(), filename=str(path))
        for st in ast.walk(tree):
            if isinstance(st, ast.ImportFrom):
                names = [a.name for a in st.names if a.name != "*"]
                if st.level:
                    if st.level - 1 > len(pkg):
                        continue
                    base = pkg[: len(pkg) - (st.level - 1)]
                    mod = tuple(st.module.split(".")) if st.module else ()
                elif st.module == package or (st.module or "").startswith(package + "."):
                    base, mod = (), tuple(st.module.split(".")[1:])
                else:
                    continue
                graph[me] |= resolve(base + mod, names)
            elif isinstance(st, ast.Import):
                for a in st.names:
                    if a.name.startswith(package + "."):
                        graph[me] |= resolve(tuple(a.name.split(".")[1:]), [])
        graph[me].discard(me)
    return graph


def find_cycles(graph: dict[str, set]) -> list[list[str]]:
    """One cycle per back edge met by a depth-first search (empty iff the graph is acyclic)."""
    WHITE, GREY, BLACK = 0, 1, 2
    color = {n: WHITE for n in graph}
    stack: list[str] = []
    cycles = []

    def visit(n):
        color[n] = GREY
        stack.append(n)
        for t in sorted(graph[n]):
            if color[t] == GREY:
                cycles.append(stack[stack.index(t):] + [t])
            elif color[t] == WHITE:
                visit(t)
        stack.pop()
        color[n] = BLACK

    for n in sorted(graph):
        if color[n] == WHITE:
            visit(n)
    return cycles


def test_cycle_finder_finds_a_planted_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert find_cycles(g) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []


def test_model_import_graph_has_no_cycle():
    graph = import_graph(ROOT / "model", "epimodel")
    assert {"mesh", "mechanics", "scene", "kernels", "__init__"} <= set(graph)
    # a guard on the parser: edges it must see (module level, relative and function level)
    assert "kernels" in graph["mechanics"] and "mesh" in graph["mechanics"]
    assert "mechanics" in graph["division"]
    cycles = find_cycles(graph)
    assert not cycles, "import cycles in model/: " + "; ".join(" -> ".join(c) for c in cycles)


def test_epitool_import_graph_has_no_cycle():
    graph = import_graph(ROOT / "epitool", "epitool")
    assert "stages" in graph["pipeline"] and "_version" in graph["output"]
    cycles = find_cycles(graph)
    assert not cycles, "import cycles in epitool/: " + "; ".join(" -> ".join(c) for c in cycles)


# --- the CLI layer stays on top -----------------------------------------------------------

def _cli_imports(path: Path, pkg_parts: list[str]) -> list[str]:
    """The argparse / epitool.commands imports of one module (any depth in the file)."""
    bad = []
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == "argparse" or a.name.startswith("argparse."):
                    bad.append(f"import {a.name}")
                elif a.name == "epitool.commands" or a.name.startswith("epitool.commands."):
                    bad.append(f"import {a.name}")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                # resolve the relative import against the module's package
                base = pkg_parts[: len(pkg_parts) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [a.name for a in node.names]
            if mod == "argparse" or mod.startswith("argparse."):
                bad.append(f"from {mod} import ...")
            elif mod == "epitool.commands" or mod.startswith("epitool.commands."):
                bad.append(f"from {mod} import ...")
            elif mod == "epitool" and "commands" in names:
                bad.append("from epitool import commands")
        elif isinstance(node, ast.Call) and node.args:
            # importlib.import_module("epitool.commands.x") / f"epitool.commands.{stage}"
            fn = node.func
            fname = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            arg = node.args[0]
            head = (arg.value if isinstance(arg, ast.Constant) else
                    arg.values[0].value if isinstance(arg, ast.JoinedStr) and arg.values
                    and isinstance(arg.values[0], ast.Constant) else None)
            if fname in ("import_module", "__import__") and isinstance(head, str) and (
                    head.startswith("epitool.commands") or head.startswith("argparse")):
                bad.append(f"{fname}({head!r}...)")
    return bad


def test_cli_import_detector_sees_every_form(tmp_path):
    src = ("import importlib\n"
           "def f(stage):\n"
           "    import argparse\n"
           "    return importlib.import_module(f'epitool.commands.{stage}')\n"
           "from . import commands\n"
           "from .commands.lisa import run\n"
           "import epitool.commands.track\n")
    (tmp_path / "x.py").write_text(src)
    assert len(_cli_imports(tmp_path / "x.py", ["epitool"])) == 5
    (tmp_path / "y.py").write_text("from ..commands import measure\nfrom .. import io\n")
    assert _cli_imports(tmp_path / "y.py", ["epitool", "_reference"]) == [
        "from epitool.commands import ..."]


def test_library_modules_do_not_import_the_cli_layer():
    folder = ROOT / "epitool"
    offenders = {}
    for path in sorted(folder.rglob("*.py")):
        rel = path.relative_to(folder)
        if rel.parts[0] in ("commands", "__pycache__") or rel.as_posix() in ("cli.py",
                                                                             "__main__.py"):
            continue
        parts = ["epitool", *rel.parts[:-1]]  # the package the module lives in
        bad = _cli_imports(path, parts)
        if bad:
            offenders[f"epitool/{rel.as_posix()}"] = bad
    assert not offenders, f"library modules importing the CLI layer: {offenders}"
