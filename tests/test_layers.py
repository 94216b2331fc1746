"""The package's layers point one way: a module imports only from its own layer or the layers below
(``LAYERS``, lowest first; docs/index.md "Architecture"). Imports under ``if TYPE_CHECKING:`` are type
annotations, not dependencies, and are not counted. The check reads the source (ast), so it fails on
an upward import even in a function body, where an import would otherwise only fail at run time."""

from __future__ import annotations

import ast
from pathlib import Path

import slam_movable

ROOT = Path(slam_movable.__file__).parent

#: lowest first; a module may import from its own layer and from any layer below it
LAYERS: list[set[str]] = [
    {"errors", "outputs", "jsonio", "geodesy", "labels", "types", "config_rules", "config", "stages",
     "child"},
    {"io"},
    {"features", "segmentation", "registration", "sim"},
    {"odometry"},
    {"mapping"},
    {"graph", "localization"},
    {"viz"},
    {"loops"},
    {"eval"},
    {"cli"},
    {"__init__"},  # the package's facade: the public API of ``loops.api``, imported on first use
]
LAYER_OF = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _part(path: Path) -> str:
    rel = path.relative_to(ROOT)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _runtime_imports(tree: ast.AST) -> list[tuple[str, int]]:
    """(top-level slam_movable part, line) of every import outside ``if TYPE_CHECKING:`` blocks."""
    out: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for n in node.orelse:
                visit(n)
            return
        names = []
        if isinstance(node, ast.ImportFrom) and node.module == "slam_movable" and node.level == 0:
            # ``from slam_movable import labels`` imports the module ``labels``, not the facade
            names = [f"slam_movable.{a.name}" if (ROOT / a.name).with_suffix(".py").is_file()
                     or (ROOT / a.name).is_dir() else "slam_movable" for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "slam_movable":
                out.append((parts[1] if len(parts) > 1 else "__init__", node.lineno))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def test_every_part_of_the_package_has_a_layer():
    parts = {_part(p) for p in ROOT.rglob("*.py")}
    assert parts - set(LAYER_OF) == set(), "give the new module a layer in LAYERS (and docs/index.md)"
    assert set(LAYER_OF) - parts == set(), "a layer names a module that is gone"


def test_imports_point_down():
    upward = []
    for path in sorted(ROOT.rglob("*.py")):
        me = _part(path)
        for target, line in _runtime_imports(ast.parse(path.read_text(), str(path))):
            if LAYER_OF[target] > LAYER_OF[me]:
                upward.append(f"{path.relative_to(ROOT.parent)}:{line}: {me} imports {target}")
    assert not upward, "imports that point up:\n" + "\n".join(upward)


def test_the_check_sees_an_upward_import_in_a_function_body():
    tree = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                     "    from slam_movable.cli import app\n"
                     "def f():\n    from slam_movable.eval.report import x\n")
    assert _runtime_imports(tree) == [("eval", 5)]


#: parts of one layer that must not import each other: (importer, imported)
APART = [("segmentation", "sim"), ("features", "sim"), ("registration", "sim")]


def test_the_nets_and_the_front_end_import_nothing_of_the_simulator():
    """The simulator shares the nets' layer (it writes what they train on) but the filter, the features
    and the registration run on real scans: they take simulated scans (int8 calibration) from above."""
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        me = _part(path)
        for target, line in _runtime_imports(ast.parse(path.read_text(), str(path))):
            if (me, target) in APART:
                found.append(f"{path.relative_to(ROOT.parent)}:{line}: {me} imports {target}")
    assert not found, "\n".join(found)
