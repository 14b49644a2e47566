"""The import graph of `server/lfd_study`: no cycles, and dependencies only point down.

Every import of every module is read with `ast` — function-local imports included, since
an import moved into a function to dodge a cycle is still a cycle — and checked against
the layers DEVELOPERS.md names: api → study → learning → sim; supervisors depend on sim
only; db is never reached from sim or learning; inside study, the kernel sits below
training, which sits below the phase machine, below the features, below the worker.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from functools import cache
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "server" / "lfd_study"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imported(module: str, node: ast.AST, is_package: bool) -> Iterator[str]:
    if isinstance(node, ast.Import):
        yield from (alias.name for alias in node.names)
    elif isinstance(node, ast.ImportFrom):
        if node.level:
            base = module.split(".")
            base = base[: len(base) - node.level + (1 if is_package else 0)]
            prefix = ".".join([*base, node.module] if node.module else base)
        else:
            prefix = node.module or ""
        # `from package import module` depends on the module; `from module import name`
        # on the module. (A parent package's `__init__` runs too, but counting that would
        # make every package that re-exports its modules a cycle.)
        names = [f"{prefix}.{alias.name}" for alias in node.names]
        submodules = [n for n in names if n in modules()]
        yield from submodules
        if len(submodules) < len(names):
            yield prefix


@cache
def graph() -> dict[str, frozenset[str]]:
    """Module → the server modules it imports (anywhere in its body)."""
    known = modules()
    out: dict[str, frozenset[str]] = {}
    for name, path in known.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        deps = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.If) and _is_type_checking(node.test):
                continue
            for target in _imported(name, node, path.name == "__init__.py"):
                if target in known and target != name:
                    deps.add(target)
        out[name] = frozenset(deps)
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _cycles(edges: dict[str, frozenset[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def _package_of(module: str) -> str:
    return module.split(".")[1] if module.count(".") else ""


#: Top-level packages by layer: a package may import only packages of a lower layer (and
#: itself). `None` marks the package's own `__init__`.
LAYERS: dict[str, int] = {
    "sim": 0,
    "supervisors": 1,
    "learning": 2,
    "experiments": 3,
    "db": 3,
    "study": 4,
    "analysis": 5,
    "api": 6,
    "cli": 7,
}
#: What DEVELOPERS.md spells out, checked on top of the layer order.
FORBIDDEN: dict[str, set[str]] = {
    "sim": {"supervisors", "learning", "experiments", "db", "study", "analysis", "api", "cli"},
    "supervisors": {"learning", "experiments", "db", "study", "analysis", "api", "cli"},
    "learning": {"db", "study", "analysis", "api", "cli"},
}

#: Layers inside `lfd_study.study`, bottom to top.
STUDY_LAYERS: tuple[tuple[str, ...], ...] = (
    (
        "errors",
        "protocol",
        "protocol_items",
        "protocol_remote",
        "protocol_settings",
        "counterbalance",
        "repository",
        "sim_setup",
    ),
    ("kernel",),
    ("training",),
    ("progress",),
    (
        "enrolment",
        "sessions",
        "consent",
        "questionnaires",
        "teleop",
        "rollouts",
        "labelling",
        "interventions",
        "tasks",
        "status",
        "interactions",
    ),
    (
        "worker",
        "robots",
        "simulate",
        "simulation_results",
        "recruitment",
        "completion",
        "checks",
    ),
)
FEATURES = set(STUDY_LAYERS[4])


def _study_part(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if len(parts) > 2 and parts[1] == "study" else None


def _study_rank(module: str) -> int:
    part = _study_part(module)
    for rank, names in enumerate(STUDY_LAYERS):
        if part in names:
            return rank
    raise AssertionError(f"{module} is in no layer of study/: add it to STUDY_LAYERS")


def test_every_package_has_a_layer() -> None:
    packages = {_package_of(m) for m in modules()} - {""}
    assert packages <= set(LAYERS), packages - set(LAYERS)


def test_no_import_cycles() -> None:
    assert _cycles(graph()) == []


def test_the_cycle_finder_finds_a_cycle() -> None:
    edges = {"a": frozenset({"b"}), "b": frozenset({"c"}), "c": frozenset({"a"}), "d": frozenset()}
    assert _cycles(edges) == [["a", "b", "c"]]


def _upward_imports() -> list[str]:
    bad = []
    for module, deps in graph().items():
        here = _package_of(module)
        for dep in deps:
            there = _package_of(dep)
            if not here or not there or here == there:
                continue
            if LAYERS[there] > LAYERS[here] or there in FORBIDDEN.get(here, set()):
                bad.append(f"{module} -> {dep}")
    return sorted(bad)


def test_packages_import_only_downwards() -> None:
    assert _upward_imports() == []


def _study_violations() -> list[str]:
    bad = []
    for module, deps in graph().items():
        if _study_part(module) is None:
            continue
        for dep in deps:
            if _study_part(dep) is None:
                continue
            here, there = _study_rank(module), _study_rank(dep)
            if there > here:
                bad.append(f"{module} -> {dep} (upward)")
            elif (
                _study_part(module) in FEATURES
                and _study_part(dep) in FEATURES
                and _study_part(module) != _study_part(dep)
            ):
                bad.append(f"{module} -> {dep} (feature to feature: share it in the kernel)")
    return sorted(bad)


def test_study_layers_point_down() -> None:
    assert _study_violations() == []


@pytest.mark.parametrize("package", ["sim"])
def test_the_sim_imports_neither_torch_fastapi_nor_the_database(package: str) -> None:
    heavy = ("torch", "fastapi", "sqlalchemy", "lfd_study.db")
    found = []
    for name, path in modules().items():
        if _package_of(name) != package:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            for target in _imported(name, node, path.name == "__init__.py"):
                if target.split(".")[0] in heavy or target.startswith(heavy):
                    found.append(f"{name} -> {target}")
    assert found == []


def test_the_walker_sees_function_local_imports() -> None:
    tree = ast.parse("def f():\n    from lfd_study.api import app\n")
    seen = {t for node in ast.walk(tree) for t in _imported("lfd_study.x", node, False)}
    assert "lfd_study.api.app" in seen
