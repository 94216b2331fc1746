"""Every key of every ``configs/*.yaml`` is read by the code: a key that nothing reads misleads (the
GPS-anchor yaw sigma of graph.yaml was written there while the code used 0.1).

How: each YAML is loaded and validated (:func:`slam_movable.config.load_config`), and walked along its
pydantic models down to the leaves (a field whose value is not a section model: a number, a list, or a
mapping read as a whole, such as ``sensor.models`` or ``paper.table1.pairs``). A leaf counts as read
when the project's code (``slam_movable/**.py`` and ``tools/*.py``, the scripts that train the shipped
weights and run the benchmarks; parsed with :mod:`ast`; tests do not count) reads an attribute of that
name (``cfg.graph.prior.gps_anchor_rot_sigmas``) or names it in a string (``getattr``, a dict key of a
``model_dump()``; an f-string such as ``getattr(seg, f"{view}_iterations")`` matches every name it can
form), AND does the same for its parent section's name (``prior``). The field declarations
of the config models are annotations, not attribute reads, so a key only declared does not count.

The check is by name, so it is robust to how a value travels (a section handed to a function, a field
read as ``p.max_range_m``), and it costs no run of the pipeline. It cannot see that a key is read but
then partly ignored (one item of a list); a reviewer still reads those. Two different sections with a
leaf of the same name are told apart by the parent name only. A test that built every component under a
recording proxy of :class:`~slam_movable.config.Config` would be stricter but needs the simulator, the
nets and a data set; this one runs in a second.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import yaml
from pydantic import BaseModel

import slam_movable
from slam_movable.config import CONFIG_DIR, load_config

PACKAGE = Path(slam_movable.__file__).resolve().parent
TOOLS = PACKAGE.parent / "tools"


class Names:
    """Attribute names read, string constants and f-string patterns, anywhere in the package and the
    tools."""

    def __init__(self) -> None:
        self.names: set[str] = set()
        patterns: set[str] = set()
        for path in [*PACKAGE.rglob("*.py"), *TOOLS.glob("*.py")]:
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load):
                    self.names.add(node.attr)
                elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                    self.names.add(node.value)
                elif isinstance(node, ast.JoinedStr):
                    parts = [re.escape(v.value) if isinstance(v, ast.Constant) else r"\w+"
                             for v in node.values]
                    patterns.add("".join(parts))
        # only patterns with a literal word of 3 characters or more: f"{a}_{b}" would match any key
        self.patterns = [re.compile(p) for p in patterns
                         if re.search(r"[A-Za-z0-9]{3}", p.replace(r"\w+", " "))]

    def __contains__(self, name: str) -> bool:
        return name in self.names or any(p.fullmatch(name) for p in self.patterns)


def _names_read() -> Names:
    return Names()


def _leaves(model: BaseModel, data: dict, prefix: str) -> list[tuple[str, str, str]]:
    """(dotted key, parent name, leaf name) of every key of ``data`` (a YAML mapping) under ``model``."""
    out = []
    parent = prefix.rsplit(".", 1)[-1]
    for key, value in data.items():
        field = getattr(model, key)
        if isinstance(field, BaseModel) and isinstance(value, dict):
            out += _leaves(field, value, f"{prefix}.{key}")
        else:
            out.append((f"{prefix}.{key}", parent, key))
    return out


def test_every_config_key_is_read():
    cfg = load_config()
    names = _names_read()
    unread = []
    files = sorted(Path(CONFIG_DIR).glob("*.yaml"))
    assert files
    for path in files:
        section = path.stem
        data = yaml.safe_load(path.read_text()) or {}
        for dotted, parent, leaf in _leaves(getattr(cfg, section), data, section):
            if leaf not in names or parent not in names:
                unread.append(f"{path.name}: {dotted}")
    assert not unread, "config keys that no code reads:\n  " + "\n  ".join(unread)


def test_the_check_sees_a_key_nothing_reads(tmp_path):
    """The scan is not vacuous: a declared but unread name is reported."""
    names = _names_read()
    assert "gps_anchor_rot_sigmas" in names and "keyframe_distance_m" in names
    assert "min_rotation_rad" not in names  # the removed odometry.keyframes section
    assert "a_key_nothing_reads" not in names


def test_the_net_builders_read_the_papers_net_constants():
    """build_net checks the paper's net constants (input channels, downsamplings / levels, partial
    losses) against the net it builds: changing one in paper.yaml is an error, never ignored."""
    import pytest

    from slam_movable.errors import ConfigError
    from slam_movable.segmentation.nets import build_net

    cfg = load_config()
    assert build_net("fv", cfg).arch["in_channels"] == cfg.paper.front_view.channels
    assert len(build_net("bev", cfg).heads) == cfg.paper.birds_eye_view.n_losses
    checked = [("front_view", "downsamplings"), ("front_view", "n_losses"), ("front_view", "channels"),
               ("birds_eye_view", "levels"), ("birds_eye_view", "n_losses"), ("birds_eye_view", "channels")]
    for section, key in checked:
        view = "fv" if section == "front_view" else "bev"
        value = getattr(getattr(cfg.paper, section), key) + 1
        changed = cfg.replace("paper", **{section: {key: value}})
        with pytest.raises(ConfigError, match=f"paper.{section}.{key} = {value}"):
            build_net(view, changed)
