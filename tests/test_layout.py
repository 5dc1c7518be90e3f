"""The layout as the README draws it: no import circles, layers that point down, no function too long to follow.

Oracle: the imports as Python's own parser reads them from the source (every ``import`` and ``from ... import``
statement, at the top of a module or inside a function: a lazy import is a dependency too), resolved to the
project's module files; and, for what happens at run time, a fresh interpreter that imports every module of a
package and lists ``sys.modules``.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from testpaths import REPO

ROOT = REPO
PACKAGES = ("detector", "crowdsim", "benchmarks")
#: a pointer left where a user-facing ``python -m`` command used to be (it only says where the command went)
POINTERS = {"detector.checkpoint"}
MAX_FUNCTION_LINES = 100


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            name = _module_name(path)
            if name not in POINTERS:
                mods[name] = path
    return mods


MODULES = _modules()


def _target(name: str) -> str | None:
    """The project module that an imported dotted name lands in (the longest prefix that is a module)."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        candidate = ".".join(parts[:k])
        if candidate in MODULES:
            return candidate
    return None


def imports_of(module: str) -> set[str]:
    """The project modules ``module`` imports (anywhere in its source), itself excluded."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            # `from pkg import sub` imports the submodule pkg.sub where there is one
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        for n in names:
            t = _target(n)
            if t is not None and t != module:
                out.add(t)
    return out


GRAPH = {m: imports_of(m) for m in MODULES}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one member (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _folder(module: str) -> str:
    """The concept a module belongs to: its folder (``crowdsim.sim`` for ``crowdsim.sim.world``), or the module
    itself at a package's top (``crowdsim.env``, ``crowdsim.errors``: each a concept of its own)."""
    rel = MODULES[module].relative_to(ROOT).parts
    return ".".join(rel[:2]) if len(rel) > 2 else module


def test_the_cycle_finder_finds_a_planted_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(g) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_the_import_reader_sees_lazy_and_relative_imports():
    assert "detector.nets.models" in GRAPH["detector.runtime.modelfile"]      # imported inside build_model
    assert "crowdsim.sensor.scanner" in GRAPH["crowdsim"]                     # the package's face
    assert "detector.runtime.detector" in GRAPH["detector.runtime.protocol"]  # a lazy import in a closure


def test_no_module_import_circles():
    assert _cycles(GRAPH) == []


def test_no_circles_between_concept_folders():
    """The folder tree is the architecture: no two folders (``crowdsim.sim``, ``crowdsim.sensor``, ...) import each
    other, directly or around a loop."""
    folders: dict[str, set[str]] = {}
    for m, deps in GRAPH.items():
        folders.setdefault(_folder(m), set()).update(_folder(d) for d in deps if _folder(d) != _folder(m))
    assert _cycles(folders) == []


@pytest.mark.parametrize("lower, upper", [("detector", "crowdsim"), ("detector", "benchmarks"),
                                          ("crowdsim", "benchmarks")])
def test_layers_point_down(lower, upper):
    up = [(m, d) for m, deps in GRAPH.items() if m.split(".")[0] == lower for d in deps if d.split(".")[0] == upper]
    assert up == []


def _third_party(module: str) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(MODULES[module].read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            found.add(node.module.split(".")[0])
    return found


def test_detector_never_imports_pymunk():
    assert [m for m in MODULES if m.startswith("detector") and "pymunk" in _third_party(m)] == []


def _imported_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys; print(' '.join(sorted(sys.modules)))"],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    return set(out.stdout.split())


def test_crowdsim_never_imports_torch_at_import_time():
    """Every crowdsim module imported in one fresh interpreter: torch stays out (``crowdsim`` uses detector's
    numpy-only modules; the networks are imported where a function runs them)."""
    crowd = sorted(m for m in MODULES if m.split(".")[0] == "crowdsim")
    loaded = _imported_after("\n".join(f"import {m}" for m in crowd))
    assert set(crowd) <= loaded
    assert "torch" not in loaded


def test_import_detector_and_its_numpy_modules_stay_light():
    light = ["detector", "detector.cli", "detector.data.drow", "detector.data.samples", "detector.data.sidecar",
             "detector.data.manifest", "detector.data.jsonio", "detector.nets.cutout", "detector.nets.postprocess",
             "detector.nets.targets", "detector.eval.evaluation", "detector.eval.intervals",
             "detector.runtime.protocol", "detector.runtime.modelfile", "detector.runtime.legs"]
    light = [m for m in light if m in MODULES]
    loaded = _imported_after("\n".join(f"import {m}" for m in light))
    assert "torch" not in loaded
    assert "pymunk" not in loaded and not any(m.split(".")[0] == "crowdsim" for m in loaded)


def _functions(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


def _long_functions() -> list[str]:
    long = []
    for m, path in MODULES.items():
        if m.startswith("benchmarks.perf_"):          # the performance scripts: measured, not a library
            continue
        for fn in _functions(ast.parse(path.read_text())):
            start = min([fn.lineno] + [d.lineno for d in fn.decorator_list])
            n = fn.end_lineno - start + 1
            if n > MAX_FUNCTION_LINES:
                long.append(f"{path.relative_to(ROOT)}:{fn.lineno} {fn.name} ({n} lines)")
    return long


def test_the_length_check_counts_a_long_function(tmp_path):
    src = "def f():\n" + "    x = 1\n" * 120
    (n,) = [fn.end_lineno - fn.lineno + 1 for fn in _functions(ast.parse(src))]
    assert n == 121


def test_no_library_function_over_100_lines():
    assert _long_functions() == []


def test_python_m_pointer_names_the_new_command():
    out = subprocess.run([sys.executable, "-m", "detector.checkpoint", "export", "a.pt", "b.pt"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "python -m detector.runtime.export" in out.stderr


def test_the_test_plugins_are_visible_to_the_tests_only():
    """The tests' plug-in package is found on pytest's pythonpath, never installed into the venv: its static
    dist-info lists exactly the entry points its pyproject.toml declares."""
    import configparser
    import importlib.metadata as md
    import tomllib

    pkg = REPO / "tests" / "plugin_pkg"
    declared = tomllib.loads((pkg / "pyproject.toml").read_text())["project"]["entry-points"]["crowdsim.detectors"]
    cp = configparser.ConfigParser()
    cp.optionxform = str
    cp.read(pkg / "crowdsim_test_plugin-0.1.0.dist-info" / "entry_points.txt")
    assert dict(cp["crowdsim.detectors"]) == declared
    found = {Path(str(d._path)).resolve() for d in md.distributions() if d.metadata["Name"] == "crowdsim-test-plugin"}
    assert found == {(pkg / "crowdsim_test_plugin-0.1.0.dist-info").resolve()}    # here only, not in site-packages
