"""Rules of the house that the code's shape must keep, read from the source with `ast`.

- No function in hil/ or ecu_sim/ over 80 lines.
- hil/ never imports ecu_sim (the virtual ECU sits on top of the bench's low modules).
- No function-local import of a project module: a local import hides an import cycle
  or an upward import; only optional heavy third-party libraries (ALLOWED_LOCAL) are
  imported late, to keep start-up light when they are not needed, and the modules whose
  start-up is what a user waits for import their machinery late on purpose
  (LATE_IMPORTERS: the CLI's subcommands, the pytest plugin). The standard library is not
  counted.
- A program entry (a package's `__main__`, and ENTRIES) is not a part of the library it
  runs: it sits above its package in the import graph, so it may import what loads the
  package (hil/endpoint_main.py loads the profile, which imports the plant registry).
- The plant's and the virtual ECU's libraries import no profile loader (they get their
  sections; their entries load the profile).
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
    "distributed": "the Dask executor is optional (the `cluster` extra); hil suite says how to install it",
    "fmpy": "only an FMU plant needs it (hil/plant/fmu*.py): `import fmpy` costs 0.33 s (lxml, its own numpy "
            "use), which an IEPB run's plant process and `hil check` of a built-in plant do not pay",
}

#: modules that import project modules (and rich) inside functions on purpose, and why (a prefix ending in
#: "." names a package's modules). Measured (median of 9 runs, 2 shared and loaded cores, Dec 2026):
#: `hil --help` imports every subcommand module to build its parser: 1.45 s, 537 modules; with the
#: subcommands' 27 late imports at the top 1.77 s, 643 modules (`hil info --help` 1.47 -> 2.02 s).
#: `import pytest, hil.pytest_plugin`: 0.51 s; with the plugin's late imports at the top 1.49 s, paid
#: by every pytest session where the package is installed.
LATE_IMPORTERS: dict[str, str] = {
    "hil.cli.": "each subcommand imports its machinery when it runs: `hil --help` and every subcommand "
                "start without the others' (the runner, suite, profile loader, log tools, monitor, UDS)",
    "hil.pytest_plugin": "loaded by every pytest session of whoever installs the package (entry point "
                         "pytest11): it imports the bench only when a test asks for hil_bench or a bus",
    "hil.bench.dask_cases": "`hil suite` builds its parser with this executor's name in it (so `hil --help` "
                            "imports it): the profile loader (0.8 s of imports) waits for the first case",
}

#: program entries that are modules, not `__main__` (run as `python -m NAME`), and who runs them
ENTRIES: dict[str, str] = {
    "ecu_sim.replay_check": "python -m ecu_sim.replay_check, run by `hil replay --against-ecu` "
                            "(hil.log.replay.replay_against_ecu)",
}

#: the modules that load a profile (what the plant's and the ECU's libraries must not import)
PROFILE_LOADERS = ("hil.profile", "hil.overrides", "hil.toml_in")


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


def test_no_function_is_over_80_lines():
    long = _long_functions()
    assert not long, f"{len(long)} functions over {MAX_LINES} lines (split them):\n{_listing(long)}"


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


def _late_on_purpose(importer: str) -> bool:
    return any(importer.startswith(p) if p.endswith(".") else importer == p for p in LATE_IMPORTERS)


def _is_entry(module: str) -> bool:
    return module.endswith(".__main__") or module in ENTRIES


def _unit(module: str, packages: bool) -> str:
    """The node of the import graph: the module, or (packages) its subpackage (hil.plant.iepb -> hil.plant).

    A program entry is a node of its own in both: `python -m hil.plant` runs hil/plant/__main__.py
    after the package is imported and nothing imports it back, so it is above its package, not in it.
    """
    return ".".join(module.split(".")[:2]) if packages and not _is_entry(module) else module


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


def test_no_function_local_import_hides_a_cycle_between_packages():
    hidden = _hidden(packages=True)
    assert not hidden, f"function-local imports that hide a package cycle:\n{_import_listing(hidden)}"


def test_no_function_local_import_of_a_project_module_or_a_library_not_allowed():
    local = [i for i in _local_imports() if not _late_on_purpose(i.importer)]
    assert not local, f"{len(local)} function-local imports (move them to the top):\n{_import_listing(local)}"


def test_the_late_importers_still_import_late():
    """Each LATE_IMPORTERS entry names modules that exist and still import something late (else drop it)."""
    for prefix in LATE_IMPORTERS:
        late = {i.importer for i in _local_imports() if _late_on_purpose(i.importer) and i.importer.startswith(prefix)}
        assert late, f"LATE_IMPORTERS[{prefix!r}]: no module of it imports late any more"


def test_nothing_imports_a_program_entry():
    entries = {m for m in MODULES if _is_entry(m)}
    assert set(ENTRIES) <= entries and "hil.plant.__main__" in entries, "ENTRIES names a module that is gone"
    into = [i for i in imports() if i.module in entries and not _is_entry(i.importer)]
    assert not into, "the library imports a program entry:\n" + "\n".join(
        f"  {i.path}:{i.line} {i.module}" for i in into)


def test_the_plant_and_the_ecu_libraries_reach_no_profile_loader():
    graph = _graph(packages=False)
    library = [m for m in sorted(MODULES) if not _is_entry(m) and (_top(m) == "ecu_sim" or m.startswith("hil.plant"))]
    bad = [f"{m} -> {loader}" for m in library for loader in PROFILE_LOADERS if _reaches(graph, m, loader)]
    assert library and not bad, "imports that load the profile from the plant's or the ECU's library:\n  " + \
        "\n  ".join(bad)


def test_the_import_scan_resolves_relative_and_package_imports():
    by_importer = {(i.importer, i.module) for i in imports()}
    assert ("hil.plant.fixewb", "hil.plant.wedge") in by_importer        # from hil.plant import wedge
    assert ("hil.plant.iepb", "hil.params") in by_importer
    assert ("hil.report.figures", "matplotlib") in {(i.importer, _top(i.module)) for i in imports() if i.function}
    graph = _graph(packages=False)
    assert _reaches(graph, "hil.plant.registry", "hil.params")
    assert not _reaches(graph, "hil.params", "hil.plant.registry")
    assert "hil.sections" in _graph(packages=True)["hil.plant"]         # hil.plant.process imports its section type
