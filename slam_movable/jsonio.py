"""Strict JSON for every file we write: NaN and +-inf become ``null``, numpy scalars and arrays plain
numbers and lists, paths strings. ``allow_nan=False`` makes any value that slips past :func:`clean`
fail loudly instead of writing the bare ``NaN`` that strict readers reject."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from slam_movable.outputs import atomic_file


def clean(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None and numpy / Path values made JSON types."""
    if isinstance(obj, dict):
        return {k if isinstance(k, str) else str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean(obj.tolist())
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, str):
        return obj
    if hasattr(obj, "__dataclass_fields__"):
        return clean(vars(obj))
    return str(obj)


def dumps(obj: Any, indent: int | None = 2, **kwargs: Any) -> str:
    """Strict JSON text of ``obj`` (see :func:`clean`)."""
    return json.dumps(clean(obj), indent=indent, allow_nan=False, **kwargs)


def write_json(path: Path | str, obj: Any, indent: int | None = 2, **kwargs: Any) -> Path:
    """Write ``obj`` as strict JSON to ``path`` (a temporary name beside it, renamed into place)."""
    text = dumps(obj, indent=indent, **kwargs) + "\n"
    with atomic_file(path) as tmp:
        tmp.write_text(text)
    return Path(path)
