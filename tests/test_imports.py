"""The package's import graph: layers that import only downwards, no cycles, and the
data-only modules load neither MuJoCo nor numba (checked in a fresh interpreter).

``LAYERS`` is the one place the layer order is written; ``docs/design.md`` shows it and a
test keeps the two the same."""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import networkx as nx
import pytest

from tests.conftest import HANG_S

PACKAGE = Path(__file__).resolve().parents[1] / "iiwa_coop"
# Where an import inside a function is allowed (never to dodge a cycle: the cycle test sees
# these imports too): the command line imports each subcommand's modules when it runs (a
# fast --help and validate), the package its lazy run_scenario, and a sweep's Ray task the
# simulation on the worker only, and the Rerun export the optional rerun-sdk when it writes.
LAZY_IMPORTERS = {
    "iiwa_coop",
    "iiwa_coop.cli",
    "iiwa_coop.results.rerun",
    "iiwa_coop.sweep.command",
    "iiwa_coop.sweep.execute",
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in PACKAGE.rglob("*.py")}

# The layers, bottom first: a module imports from its own layer or from layers below it,
# never from one above. A name is a module or a subpackage (every module under it).
LAYERS: tuple[tuple[str, ...], ...] = (
    ("iiwa_coop.errors", "iiwa_coop.so3", "iiwa_coop.jit"),
    ("iiwa_coop.trajectory",),
    ("iiwa_coop.world",),
    ("iiwa_coop.comms",),
    ("iiwa_coop.control",),
    ("iiwa_coop.arms",),
    ("iiwa_coop.config",),
    ("iiwa_coop.results",),
    ("iiwa_coop.run",),
    ("iiwa_coop.envs", "iiwa_coop.sweep"),
    ("iiwa_coop", "iiwa_coop.arm_interface", "iiwa_coop.cli"),
)


def layer_of(module: str) -> int:
    """The index in ``LAYERS`` of the longest name that is the module or a package above it."""
    best, depth = -1, -1
    for index, names in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and name.count(".") > depth:
                best, depth = index, name.count(".")
    assert best >= 0, f"{module} is in no layer: add it to LAYERS"
    return best


def upward_imports(graph: nx.DiGraph) -> list[tuple[str, str]]:
    """``(importer, imported)`` for every import of a module in a higher layer."""
    return sorted((a, b) for a, b in graph.edges if layer_of(b) > layer_of(a))


def _is_type_checking(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def _imports(tree: ast.Module) -> list[tuple[str, bool]]:
    """``(module, inside_a_function)`` of every iiwa_coop import, outside TYPE_CHECKING."""
    found: list[tuple[str, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child, in_function)
            return
        if isinstance(node, ast.Import):
            found.extend((alias.name, in_function) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:  # `from iiwa_coop import outputs` imports a module
                sub = f"{node.module}.{alias.name}"
                found.append((sub if sub in MODULES else node.module, in_function))
        inner = in_function or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        for child in ast.iter_child_nodes(node):
            visit(child, inner)

    visit(tree, False)
    return [(name, lazy) for name, lazy in found if name.split(".")[0] == "iiwa_coop"]


def _graph() -> nx.DiGraph:
    """Module -> the modules it imports, with the packages each import runs first (not
    the root package, which imports nothing at load time)."""
    graph = nx.DiGraph()
    for name, path in MODULES.items():
        graph.add_node(name)
        for target, _ in _imports(ast.parse(path.read_text())):
            parts = target.split(".")
            for depth in range(2, len(parts) + 1):
                parent = ".".join(parts[:depth])
                if parent != name and not name.startswith(parent + "."):
                    graph.add_edge(name, parent)
    return graph


def test_the_graph_is_read():
    graph = _graph()
    assert graph.has_edge("iiwa_coop.run.sim", "iiwa_coop.run.assemble")
    assert graph.has_edge("iiwa_coop.results.rollout", "iiwa_coop.config")  # config/__init__
    assert graph.has_edge("iiwa_coop.cli", "iiwa_coop.run.runner")  # inside a function


def test_every_module_is_in_a_layer():
    for name in MODULES:
        layer_of(name)


def test_no_import_goes_upward():
    assert upward_imports(_graph()) == []


def test_an_upward_import_is_caught():
    """A deliberate upward import (the world layer reaching up into the loop) fails."""
    graph = _graph()
    graph.add_edge("iiwa_coop.world.scene", "iiwa_coop.run.sim")
    assert upward_imports(graph) == [("iiwa_coop.world.scene", "iiwa_coop.run.sim")]


def test_design_doc_shows_the_layers():
    """docs/design.md's layer table names the same layers, in the same order."""
    text = (PACKAGE.parent / "docs" / "design.md").read_text()
    rows = re.findall(r"^\| (\d+) \| ([^|]+) \|", text, re.M)
    shown = tuple(tuple(re.findall(r"`([\w.]+)`", names)) for _, names in rows)
    assert shown == LAYERS


def test_no_import_cycles():
    cycles = list(nx.simple_cycles(_graph()))
    assert cycles == []


def test_the_cli_is_the_only_top():
    graph = _graph()
    assert list(graph.predecessors("iiwa_coop.cli")) == []
    below_build = nx.descendants(graph, "iiwa_coop.run.assemble")
    assert not below_build & {"iiwa_coop.cli", "iiwa_coop.run.runner", "iiwa_coop.run.sim"}


def test_imports_inside_functions_only_where_allowed():
    lazy = {
        (name, target)
        for name, path in MODULES.items()
        for target, in_function in _imports(ast.parse(path.read_text()))
        if in_function and name not in LAZY_IMPORTERS
    }
    assert lazy == set()


@pytest.mark.e2e
@pytest.mark.parametrize(
    "module",
    ["iiwa_coop.config", "iiwa_coop.results.metrics", "iiwa_coop.results.rollout", "iiwa_coop.cli"],
)
def test_data_modules_load_neither_mujoco_nor_numba(module):
    script = (
        f"import json, sys; import {module}; "
        "print(json.dumps([m for m in ('mujoco', 'numba') if m in sys.modules]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=HANG_S
    )
    assert json.loads(out.stdout) == []


def _declared_distributions(extra: str | None = None) -> set[str]:
    """The main dependencies, or those of an optional extra."""
    project = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["project"]
    specs = project["dependencies"] if extra is None else project["optional-dependencies"][extra]
    names = (re.split(r"[<>=!~\[; ]", spec, maxsplit=1)[0] for spec in specs)
    return {_canonical(name) for name in names}


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


# The subpackage that may import an optional extra: iiwa_coop.envs, the `envs` extra.
EXTRA_OF = {"iiwa_coop.envs": "envs", "iiwa_coop.results.rerun": "rerun"}


def _used_distributions(modules: list[str], declared: set[str]) -> set[str]:
    """The declared distributions the modules' third-party imports come from (each import
    must come from one)."""
    imported = {
        target.split(".")[0]
        for name in modules
        for target in _third_party(ast.parse(MODULES[name].read_text()))
    }
    providers = metadata.packages_distributions()
    used: set[str] = set()
    for module in sorted(imported):
        dists = {_canonical(d) for d in providers.get(module, [])}
        assert dists & declared, f"{module} (from {dists or 'nowhere'}) is not declared"
        used |= dists & declared
    return used


def _in_extra(name: str) -> bool:
    return any(name == sub or name.startswith(sub + ".") for sub in EXTRA_OF)


def test_declared_dependencies_are_the_imported_ones():
    """Every third-party module the package imports at run time comes from a declared
    distribution, and every declared distribution is imported."""
    declared = _declared_distributions()
    used = _used_distributions([m for m in MODULES if not _in_extra(m)], declared)
    assert declared - used == set(LOADED_BY_NUMBA)


@pytest.mark.parametrize(("subpackage", "extra"), EXTRA_OF.items())
def test_an_extra_is_what_its_subpackage_imports(subpackage, extra):
    """The subpackage imports from the main dependencies and its extra, every one of the
    extra's distributions, and the test extra holds the extra (CI installs .[test])."""
    main, optional = _declared_distributions(), _declared_distributions(extra)
    modules = [m for m in MODULES if m == subpackage or m.startswith(subpackage + ".")]
    used = _used_distributions(modules, main | optional)
    assert optional <= used
    assert optional <= _declared_distributions("test")


# Declared but never imported by name: numba compiles np.dot, @ and np.linalg inside njit
# code through scipy's BLAS/LAPACK and raises "scipy 0.16+ is required" without it.
LOADED_BY_NUMBA = {"scipy"}


def _third_party(tree: ast.Module) -> list[str]:
    """Top-level names of the non-stdlib, non-iiwa_coop modules imported (not under
    TYPE_CHECKING)."""
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and _is_type_checking(node):
            node.body = []  # ast.walk reaches the guarded imports only through the body
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return [
        n
        for n in names
        if n.split(".")[0] not in sys.stdlib_module_names and n.split(".")[0] != "iiwa_coop"
    ]


DATA_PACKAGES = {"iiwa_coop.styles", "iiwa_coop.assets", "iiwa_coop.assets.iiwa7"}
"""Folders of data, no code, that the wheel carries as packages (assets/ is mapped in)."""


def test_the_wheel_lists_every_subpackage():
    """pyproject.toml names the packages one by one: a new subpackage left out would be
    missing from the wheel; each folder of data has its files in the package data."""
    setuptools = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["tool"]
    listed = set(setuptools["setuptools"]["packages"])
    found = {_module_name(p) for p in PACKAGE.rglob("__init__.py")}
    assert listed - DATA_PACKAGES == found
    package_data = setuptools["setuptools"]["package-data"]
    for name in DATA_PACKAGES:
        assert name in listed and package_data[name], name
