"""The package's functions stay small enough to change safely: none is over MAX_LINES lines, counted
from its ``def`` to its last line (signature, docstring and body; a nested function counts in its
parent too, and on its own)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import slam_movable

MAX_LINES = 120
PACKAGE = Path(slam_movable.__file__).resolve().parent


def long_functions(root: Path, max_lines: int) -> list[str]:
    """``path:line name (N lines)`` of every function or method under ``root`` longer than
    ``max_lines``."""
    found = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > max_lines:
                    found.append(f"{path.relative_to(root.parent)}:{node.lineno} {node.name} ({n} lines)")
    return found


def test_no_function_over_the_limit():
    too_long = long_functions(PACKAGE, MAX_LINES)
    assert not too_long, f"functions over {MAX_LINES} lines:\n" + "\n".join(too_long)


def test_the_count_sees_a_long_function(tmp_path):
    """The check itself: a function one line over the limit is listed, one at the limit is not."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    at_limit = "".join(f"    x{i} = {i}\n" for i in range(MAX_LINES - 1))  # def + 119 lines
    over = "".join(f"        y{i} = {i}\n" for i in range(MAX_LINES))  # def + 120 lines
    (pkg / "mod.py").write_text(f"def at_limit():\n{at_limit}\n\nclass C:\n    def over(self):\n{over}")
    assert long_functions(pkg, MAX_LINES) == [f"pkg/mod.py:{MAX_LINES + 4} over ({MAX_LINES + 1} lines)"]


def upward_imports(package: Path, layer: str, above: tuple[str, ...]) -> list[str]:
    """``path:line module`` of every import (top level or inside a function) in ``package/layer`` of a
    module of a layer ``above`` it. A layer's config schema (``<layer>.config``, the pydantic model of
    its configs/*.yaml section) is not a layer of code and may be named anywhere."""
    found = []
    for path in sorted((package / layer).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else \
                [a.name for a in node.names] if isinstance(node, ast.Import) else []
            for name in names:
                if name.endswith(".config"):
                    continue
                if any(name == f"slam_movable.{a}" or name.startswith(f"slam_movable.{a}.") for a in above):
                    found.append(f"{path.relative_to(package.parent)}:{node.lineno} {name}")
    return found


def test_mapping_and_graph_import_no_later_layer():
    """Layers point one way (io/types -> features/odometry/segmentation/registration -> graph/mapping ->
    localization -> loops -> eval -> cli): the map store and the graph never import the loops, the
    evaluation or the commands."""
    later = ("localization", "loops", "eval", "cli")
    found = upward_imports(PACKAGE, "mapping", later) + upward_imports(PACKAGE, "graph", later)
    assert not found, "imports against the layers:\n" + "\n".join(found)


def test_no_machine_path_in_docs_help_or_committed_results():
    """Docs, help texts, configs, tools and committed results name paths relative to an output folder
    or the repository, never one machine's folders."""
    root = PACKAGE.parent
    files = [root / "README.md", *(root / "docs").rglob("*.md"), *(root / "docs").rglob("*.json"),
             *PACKAGE.rglob("*.py"), *PACKAGE.rglob("*.json"), *(root / "configs").glob("*.yaml"),
             *(root / "tools").glob("*.py")]
    found = [f"{f.relative_to(root)}:{i}" for f in files
             for i, line in enumerate(f.read_text(errors="replace").splitlines(), 1)
             if re.search(r"(?<![\w.])/(work|home|Users|mnt)/\w", line)]
    assert not found, "machine paths:\n" + "\n".join(found[:20])


def test_no_module_over_600_lines_outside_the_simulator():
    """A module a newcomer reads in one sitting; the simulator's world description is the exception."""
    long = [f"{p.relative_to(PACKAGE.parent)}: {n} lines" for p in sorted(PACKAGE.rglob("*.py"))
            if "sim" not in p.relative_to(PACKAGE).parts[:1]
            and (n := len(p.read_text().splitlines())) > 600]
    assert not long, "split these:\n" + "\n".join(long)
