"""Output-path checks, atomic writes and strict JSON (slam_movable/outputs.py, slam_movable/jsonio.py)."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from slam_movable import jsonio
from slam_movable.errors import OutputError
from slam_movable.outputs import atomic_file, atomic_folder, check_file, check_folder, check_map


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_check_file(tmp_path):
    assert check_file(tmp_path / "new" / "a.json", "--json") == tmp_path / "new" / "a.json"
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="--json exists; pass --overwrite"):
        check_file(tmp_path / "f", "--json")
    check_file(tmp_path / "f", "--json", overwrite=True)
    with pytest.raises(OutputError, match="--json is a folder"):
        check_file(tmp_path, "--json", overwrite=True)
    with pytest.raises(OutputError, match=r"f is a file, not a folder"):
        check_file(tmp_path / "f" / "a.json", "--json")  # a parent that is a file


def test_check_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    check_folder(tmp_path / "empty", "--out")
    check_folder(tmp_path / "new", "--out")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(OutputError, match="not empty; pass --overwrite"):
        check_folder(tmp_path / "full", "--out")
    check_folder(tmp_path / "full", "--out", overwrite=True)
    check_folder(tmp_path / "full", "--out", reuse=True)
    with pytest.raises(OutputError, match="--out is a file, not a folder"):
        check_folder(tmp_path / "full" / "x", "--out", reuse=True)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_read_only_parent(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(OutputError, match="permission denied"):
            check_file(ro / "a.json", "--json")
    finally:
        ro.chmod(0o700)


def test_check_map(tmp_path):
    assert check_map(tmp_path / "m.db", "--map") is False
    (tmp_path / "z.db").write_bytes(b"")
    with pytest.raises(OutputError, match=r"empty or not a map file \(empty \(0 bytes\)\)"):
        check_map(tmp_path / "z.db", "--map")
    assert check_map(tmp_path / "z.db", "--map", overwrite=True) is True
    (tmp_path / "t.db").write_text("some text")
    with pytest.raises(OutputError, match="not SQLite"):
        check_map(tmp_path / "t.db", "--map")
    with pytest.raises(OutputError, match="is a folder"):
        check_map(tmp_path, "--map", overwrite=True)


def test_atomic_file_renames_or_leaves_nothing(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_file(target) as tmp:
        assert tmp.suffix == ".txt" and tmp.parent == tmp_path
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert target.read_text() == "old" and _names(tmp_path) == ["a.txt"]
    with atomic_file(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new" and _names(tmp_path) == ["a.txt"]


def test_atomic_folder_replaces_whole_or_leaves_nothing(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError), atomic_folder(out) as tmp:
        (tmp / "half.txt").write_text("x")
        raise RuntimeError("crash")
    assert _names(tmp_path) == []
    with atomic_folder(out) as tmp:
        (tmp / "a.txt").write_text("1")
    out_old = out / "old.txt"
    out_old.write_text("stale")
    with pytest.raises(RuntimeError), atomic_folder(out) as tmp:
        raise RuntimeError("crash")
    assert _names(out) == ["a.txt", "old.txt"]  # a failed rewrite keeps the old folder
    with atomic_folder(out) as tmp:
        (tmp / "b.txt").write_text("2")
    assert _names(out) == ["b.txt"] and _names(tmp_path) == ["run"]


def test_strict_json_writes_null_for_nan_and_inf(tmp_path):
    obj = {"a": float("nan"), "b": [1.0, float("inf"), -np.inf], "c": np.float32("nan"), "d": np.arange(3),
           "e": np.array([0.5, np.nan]), "f": tmp_path, "g": np.int64(4), "h": np.bool_(True), "i": None,
           "nested": {"x": (math.nan, 2)}}
    path = jsonio.write_json(tmp_path / "m.json", obj)

    def bad(c):
        raise AssertionError(c)

    back = json.loads(path.read_text(), parse_constant=bad)
    assert back == {"a": None, "b": [1.0, None, None], "c": None, "d": [0, 1, 2], "e": [0.5, None],
                    "f": str(tmp_path), "g": 4, "h": True, "i": None, "nested": {"x": [None, 2]}}
    assert _names(tmp_path) == ["m.json"]


def test_a_nan_that_slips_past_clean_fails_loudly(monkeypatch):
    monkeypatch.setattr(jsonio, "clean", lambda obj: obj)
    with pytest.raises(ValueError, match="Out of range float"):
        jsonio.dumps({"fitness": float("nan")})


def test_no_json_writer_bypasses_the_strict_helper():
    """Every JSON file the package writes goes through jsonio (json.dumps only for keys and text)."""
    from pathlib import Path

    root = Path(jsonio.__file__).parent
    offenders = []
    for p in root.rglob("*.py"):
        text = p.read_text()
        for n, line in enumerate(text.splitlines(), 1):
            writes = "json.dump(" in line or ("json.dumps(" in line and "write_text" in line)
            if writes and p.name != "jsonio.py":
                offenders.append(f"{p.relative_to(root)}:{n}")
    assert offenders == []
