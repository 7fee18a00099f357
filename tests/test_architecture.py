"""Rules of the house that the code's shape must keep, read from the source with `ast`.

- No function in hil/ or ecu_sim/ over 80 lines.
- hil/ never imports ecu_sim (the virtual ECU sits on top of the bench's low modules).
- No function-local import of a project module: a local import hides an import cycle
  or an upward import; only optional heavy third-party libraries (ALLOWED_LOCAL) are
  imported late, to keep start-up light when they are not needed (the standard
  library is not counted).

Where other parts of the code still break a rule, the full rule is a strict xfail (it
fails once they are fixed, so the mark is removed) and a ratchet test next to it fails
on any new offender.
"""

from __future__ import annotations

import ast
import functools
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hil", "ecu_sim")
PROJECT = set(PACKAGES)
MAX_LINES = 80

#: optional heavy third-party modules that may be imported inside a function, and why
ALLOWED_LOCAL: dict[str, str] = {
    "matplotlib": "plotting is optional (the `plot` extra); hil report says how to install it",
}

#: functions over MAX_LINES when this test was written, each another part's to split (path::qualname)
KNOWN_LONG = frozenset({
    "hil/profile.py::_load",                        # the profile as one declared schema
    "hil/profile.py::_faults",
    "hil/bench/suite.py::load_suite",
    "hil/bench/runner.py::BenchRun.run",            # the runner in parts
    "hil/bench/runner.py::BenchRun._run_on_bus",
    "hil/bench/metrics.py::compute_metrics",
    "hil/log/recover.py::scan",
    "hil/log/recover.py::_write",
    "hil/log/writer.py::RunLogWriter.__init__",
    "hil/cli/info.py::run",
    "ecu_sim/replay_check.py::check",
})


@dataclass(frozen=True)
class Function:
    path: str       # relative to the repository, with /
    qualname: str
    line: int
    length: int     # lines from `def` to the last line of the body

    @property
    def key(self) -> str:
        return f"{self.path}::{self.qualname}"


@dataclass(frozen=True)
class Import:
    path: str
    line: int
    importer: str   # the importing module, dotted
    module: str     # the imported module, dotted (absolute)
    function: str   # "" at module level


def _sources() -> Iterator[tuple[str, str, ast.Module]]:
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            parts = rel[:-3].split("/")
            if parts[-1] == "__init__":
                parts.pop()
            yield rel, ".".join(parts), ast.parse(path.read_text(encoding="utf-8"), rel)


SOURCES = list(_sources())
MODULES = {name for _, name, _ in SOURCES}


@functools.cache
def functions() -> list[Function]:
    out: list[Function] = []

    def visit(node: ast.AST, path: str, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                qual = prefix + child.name
                out.append(Function(path, qual, child.lineno, child.end_lineno - child.lineno + 1))
                visit(child, path, qual + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, path, prefix + child.name + ".")
            else:
                visit(child, path, prefix)

    for path, _, tree in SOURCES:
        visit(tree, path, "")
    return out


def _absolute(node: ast.ImportFrom, importer: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = importer.split(".")
    base = base if is_package else base[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _targets(node: ast.Import | ast.ImportFrom, importer: str, is_package: bool) -> list[str]:
    """The modules an import statement loads (`from pkg import mod` counts as pkg.mod when that is a module)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = _absolute(node, importer, is_package)
    subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES]
    return subs or [base]


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or \
        (isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


@functools.cache
def imports() -> list[Import]:
    """Every import statement that runs (not under `if TYPE_CHECKING:`), with the function it is in."""
    out: list[Import] = []

    def visit(node: ast.AST, path: str, importer: str, is_package: bool, function: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for other in child.orelse:
                    visit(ast.Module(body=[other], type_ignores=[]), path, importer, is_package, function)
                continue
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                for module in _targets(child, importer, is_package):
                    out.append(Import(path, child.lineno, importer, module, function))
            inner = function
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                inner = f"{function}.{child.name}" if function else child.name
            visit(child, path, importer, is_package, inner)

    for path, name, tree in SOURCES:
        visit(tree, path, name, path.endswith("__init__.py"), "")
    return out


def _top(module: str) -> str:
    return module.split(".")[0]


# -- function length ------------------------------------------------------------------------------------
def _long_functions() -> list[Function]:
    return sorted((f for f in functions() if f.length > MAX_LINES), key=lambda f: -f.length)


def _listing(fns: list[Function]) -> str:
    return "\n".join(f"  {f.path}:{f.line} {f.qualname}: {f.length} lines" for f in fns)


@pytest.mark.xfail(strict=True, reason="the profile, runner, suite, metrics, log recover/writer, info CLI and "
                                       "replay_check still have functions over 80 lines (KNOWN_LONG)")
def test_no_function_is_over_80_lines():
    long = _long_functions()
    assert not long, f"{len(long)} functions over {MAX_LINES} lines:\n{_listing(long)}"


def test_no_new_function_is_over_80_lines():
    new = [f for f in _long_functions() if f.key not in KNOWN_LONG]
    assert not new, f"functions over {MAX_LINES} lines (split them):\n{_listing(new)}"


def test_the_function_scan_sees_methods_and_nested_functions():
    keys = {f.key: f for f in functions()}
    step = keys["ecu_sim/controllers/base.py::Controller.step"]
    assert step.line > 1 and 5 < step.length < MAX_LINES
    assert "hil/params.py::check_params" in keys
    assert any("." in f.qualname and f.qualname[0].islower() for f in keys.values()), "no nested function found"


# -- imports --------------------------------------------------------------------------------------------
def test_hil_never_imports_ecu_sim():
    upward = [i for i in imports() if _top(i.importer) == "hil" and _top(i.module) == "ecu_sim"]
    assert not upward, "hil/ imports the virtual ECU:\n" + "\n".join(
        f"  {i.path}:{i.line} {i.module}" for i in upward)


def _local_imports() -> list[Import]:
    """Function-local imports of project modules and of third-party libraries not in ALLOWED_LOCAL.

    The standard library is left out: a late `import signal` hides no cycle and costs nothing.
    """
    return [i for i in imports() if i.function and _top(i.module) not in ALLOWED_LOCAL
            and (_top(i.module) in PROJECT or _top(i.module) not in sys.stdlib_module_names)]


def _unit(module: str, packages: bool) -> str:
    """The node of the import graph: the module, or (packages) its subpackage (hil.plant.iepb -> hil.plant)."""
    return ".".join(module.split(".")[:2]) if packages else module


def _graph(packages: bool) -> dict[str, set[str]]:
    """Who imports whom at module level (what runs on import), between modules or subpackages."""
    graph: dict[str, set[str]] = {}
    for i in imports():
        if not i.function and i.module in MODULES:
            a, b = _unit(i.importer, packages), _unit(i.module, packages)
            if a != b:
                graph.setdefault(a, set()).add(b)
    return graph


def _reaches(graph: dict[str, set[str]], start: str, goal: str) -> bool:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        if m == goal:
            return True
        if m not in seen:
            seen.add(m)
            todo.extend(graph.get(m, ()))
    return False


@pytest.mark.parametrize("packages", [False, True], ids=["modules", "packages"])
def test_module_level_imports_have_no_cycle(packages):
    graph = _graph(packages)
    cycles = sorted(f"{a} -> {b}" for a in graph for b in graph[a] if _reaches(graph, b, a))
    assert not cycles, "import cycles:\n  " + "\n  ".join(cycles)


def _hidden(packages: bool) -> list[Import]:
    """Local imports that, moved to module level, would close a cycle of `_graph(packages)`."""
    graph = _graph(packages)
    return [i for i in _local_imports() if i.module in MODULES
            and _unit(i.module, packages) != _unit(i.importer, packages)
            and _reaches(graph, _unit(i.module, packages), _unit(i.importer, packages))]


def _import_listing(found: list[Import]) -> str:
    return "\n".join(f"  {i.path}:{i.line} {i.function}: {i.module}" for i in found)


def test_no_function_local_import_hides_a_cycle_between_modules():
    hidden = _hidden(packages=False)
    assert not hidden, f"function-local imports that hide a cycle:\n{_import_listing(hidden)}"


@pytest.mark.xfail(strict=True, reason="hil/profile.py imports hil.plant.registry inside functions while "
                                       "hil.plant.process imports hil.profile (the profile's part)")
def test_no_function_local_import_hides_a_cycle_between_packages():
    hidden = _hidden(packages=True)
    assert not hidden, f"function-local imports that hide a package cycle:\n{_import_listing(hidden)}"


@pytest.mark.xfail(strict=True, reason="the CLI subcommands, endpoint_main, pytest_plugin, profile, runner, suite, "
                                       "log replay and replay_check still import project modules inside functions")
def test_no_function_local_import_of_a_project_module_or_a_library_not_allowed():
    local = _local_imports()
    assert not local, f"{len(local)} function-local imports (move them to the top):\n{_import_listing(local)}"


def test_the_import_scan_resolves_relative_and_package_imports():
    by_importer = {(i.importer, i.module) for i in imports()}
    assert ("hil.plant.fixewb", "hil.plant.wedge") in by_importer        # from hil.plant import wedge
    assert ("hil.plant.iepb", "hil.params") in by_importer
    assert ("hil.report.figures", "matplotlib") in {(i.importer, _top(i.module)) for i in imports() if i.function}
    graph = _graph(packages=False)
    assert _reaches(graph, "hil.plant.registry", "hil.params")
    assert not _reaches(graph, "hil.params", "hil.plant.registry")
    assert "hil.sections" in _graph(packages=True)["hil.plant"]         # hil.plant.process imports its section type
