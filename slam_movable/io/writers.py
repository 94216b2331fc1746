"""Writers (and their readers) for trajectories, clouds and labels.

* TUM trajectory: ``t tx ty tz qx qy qz qw`` per line, single spaces, seconds and metres, scalar-last
  quaternion -- what ``evo.tools.file_interface.read_tum_trajectory_file`` reads.
* KITTI poses: 12 values per line, the 3x4 row-major ``[R | t]`` of each pose.
* PLY (binary little-endian or ASCII) and PCD (binary or ASCII) clouds of x, y, z and any extra
  per-point fields (``reflectivity``, ``label``, ``time``, ``ring``, ...).
* SemanticKITTI ``.label`` (see :mod:`slam_movable.io.semantickitti`).

A full disk (ENOSPC, a quota) while writing is a :class:`~slam_movable.errors.DiskFullError` naming the
file, and the half-written file is removed.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from slam_movable.errors import DataError
from slam_movable.io.common import load_text_table
from slam_movable.io.semantickitti import read_label, write_label
from slam_movable.outputs import disk_full, is_disk_full
from slam_movable.types import Trajectory

__all__ = [
    "read_kitti_poses",
    "read_label",
    "read_pcd",
    "read_ply",
    "read_tum",
    "write_kitti_poses",
    "write_label",
    "write_pcd",
    "write_ply",
    "write_tum",
]


def _prepare(path: Path | str) -> Path:
    path = Path(path)
    with _writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
    return path


@contextmanager
def _writing(path: Path) -> Iterator[None]:
    """A full disk while writing ``path``: the half-written file removed, a DiskFullError naming it."""
    try:
        yield
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        path.unlink(missing_ok=True)
        raise disk_full(path, exc) from exc


# ---------------------------------------------------------------------------------------------
# trajectories
# ---------------------------------------------------------------------------------------------

def write_tum(path: Path | str, trajectory: Trajectory) -> None:
    """Write ``trajectory`` (stamps s, poses T_world_sensor) as a TUM file readable by evo."""
    rows = trajectory.to_tum()
    path = _prepare(path)
    with _writing(path), path.open("w") as fh:
        for r in rows:
            fh.write(f"{r[0]:.9f} {r[1]:.9f} {r[2]:.9f} {r[3]:.9f} "
                     f"{r[4]:.12f} {r[5]:.12f} {r[6]:.12f} {r[7]:.12f}\n")


def read_tum(path: Path | str) -> Trajectory:
    """Read a TUM trajectory (``#`` comments allowed); a DataError names the file and line at fault."""
    rows = load_text_table(Path(path), 8, "TUM trajectory")
    if len(rows):
        norms = np.linalg.norm(rows[:, 4:8], axis=1)
        bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-3)
        if len(bad):
            raise DataError(f"{path}: pose {int(bad[0])} has a quaternion of norm {norms[bad[0]]:.4f}, "
                            f"not a rotation")
    return Trajectory.from_tum(rows)


def write_kitti_poses(path: Path | str, poses: Trajectory | np.ndarray) -> None:
    """Write (N, 4, 4) poses (or a Trajectory's) as KITTI 3x4 row-major lines."""
    arr = poses.poses if isinstance(poses, Trajectory) else np.asarray(poses, dtype=np.float64)
    arr = arr.reshape(-1, 4, 4)
    path = _prepare(path)
    with _writing(path):
        np.savetxt(path, arr[:, :3, :4].reshape(-1, 12), fmt="%.9e", delimiter=" ")


def read_kitti_poses(path: Path | str) -> np.ndarray:
    """(N, 4, 4) poses of a KITTI pose file."""
    rows = load_text_table(Path(path), 12, "KITTI poses")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    return poses


# ---------------------------------------------------------------------------------------------
# clouds
# ---------------------------------------------------------------------------------------------

_PLY_TYPES = {  # ply name -> numpy dtype
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_PLY_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
              "f4": "float", "f8": "double"}


def _storage_dtype(name: str, values: np.ndarray) -> np.dtype:
    """Little-endian storage type: float32 for x, y, z and float32 data, float64 kept, integers kept."""
    kind, size = values.dtype.kind, values.dtype.itemsize
    if name in ("x", "y", "z") or (kind == "f" and size <= 4):
        return np.dtype("<f4")
    if kind == "f":
        return np.dtype("<f8")
    if kind == "b":
        return np.dtype("u1")
    if kind in "iu":
        return np.dtype(f"<{kind}{size}")
    raise DataError(f"field '{name}' of type {values.dtype} cannot be stored in a cloud file")


def _fields(xyz: np.ndarray, fields: dict[str, np.ndarray] | None, path: Path) -> np.ndarray:
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] < 3:
        raise DataError(f"{path}: points must be (N, 3+), got shape {xyz.shape}")
    cols: dict[str, np.ndarray] = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
    if xyz.shape[1] >= 4 and (fields is None or "reflectivity" not in fields):
        cols["reflectivity"] = xyz[:, 3]
    for name, values in (fields or {}).items():
        values = np.asarray(values).reshape(-1)
        if len(values) != len(xyz):
            raise DataError(f"{path}: field '{name}' has {len(values)} values for {len(xyz)} points")
        cols[name] = values
    dtype = [(k, _storage_dtype(k, v)) for k, v in cols.items()]
    rec = np.empty(len(xyz), dtype=dtype)
    for k, v in cols.items():
        rec[k] = v
    return rec


def _write_ascii(fh, rec: np.ndarray) -> None:
    """One line per point, exact for every column type (integers as integers, floats round-trip)."""
    cols = []
    for name in rec.dtype.names or ():
        kind, size = rec.dtype[name].kind, rec.dtype[name].itemsize
        fmt = "%d" if kind in "iu" else ("%.9g" if size == 4 else "%.17g")
        cols.append(np.char.mod(fmt, rec[name]))
    lines = cols[0]
    for c in cols[1:]:
        lines = np.char.add(np.char.add(lines, " "), c)
    if len(lines):
        fh.write(("\n".join(lines.tolist()) + "\n").encode("ascii"))


def write_ply(path: Path | str, points: np.ndarray, fields: dict[str, np.ndarray] | None = None,
              binary: bool = True) -> None:
    """Write a PLY cloud: x, y, z (+ reflectivity when ``points`` has a 4th column) + ``fields``."""
    path = _prepare(path)
    rec = _fields(points, fields, path)
    header = ["ply", "format binary_little_endian 1.0" if binary else "format ascii 1.0",
              "comment written by slam-movable", f"element vertex {len(rec)}"]
    for name in rec.dtype.names or ():
        header.append(f"property {_PLY_NAMES[rec.dtype[name].str[1:]]} {name}")
    header.append("end_header")
    _write_cloud(path, header, rec, binary)


def _write_cloud(path: Path, header: list[str], rec: np.ndarray, binary: bool) -> None:
    """Write a PLY/PCD text header, then the records as binary or ASCII rows."""
    with _writing(path), path.open("wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        if binary:
            fh.write(rec.tobytes())
        else:
            _write_ascii(fh, rec)


def read_ply(path: Path | str) -> dict[str, np.ndarray]:
    """The vertex properties of a PLY file (ascii or binary, little or big endian), by name."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: cannot read PLY file ({exc.strerror or exc})") from None
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise DataError(f"{path}: not a PLY file (no 'ply' magic / 'end_header')")
    body_start = raw.index(b"\n", end) + 1
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for line in lines:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property":
            if not elements:
                raise DataError(f"{path}: PLY property before any element")
            if parts[1] == "list":
                elements[-1][2].append(("list", parts[-1]))
            else:
                if parts[1] not in _PLY_TYPES:
                    raise DataError(f"{path}: unknown PLY type '{parts[1]}'")
                elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
    if not elements or elements[0][0] != "vertex":
        raise DataError(f"{path}: PLY file whose first element is not 'vertex'")
    _, count, props = elements[0]
    if any(t == "list" for t, _ in props):
        raise DataError(f"{path}: PLY vertex element with list properties is not a point cloud")
    if fmt == "ascii":
        text = raw[body_start:].decode("ascii", errors="replace").split("\n")[:count]
        table = np.array([line.split() for line in text], dtype=np.float64).reshape(count, len(props))
        return {name: table[:, i].astype(t) for i, (name, t) in enumerate(props)}
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        raise DataError(f"{path}: unknown PLY format '{fmt}'")
    order = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(name, order + t) for name, t in props])
    need = count * dtype.itemsize
    if len(raw) - body_start < need:
        raise DataError(f"{path}: PLY file truncated ({len(raw) - body_start} of {need} bytes of vertices)")
    rec = np.frombuffer(raw, dtype=dtype, count=count, offset=body_start)
    return {name: rec[name].astype(rec.dtype[name].newbyteorder("=")) for name in rec.dtype.names or ()}


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
              ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def write_pcd(path: Path | str, points: np.ndarray, fields: dict[str, np.ndarray] | None = None,
              binary: bool = True) -> None:
    """Write a PCD v0.7 cloud: x, y, z (+ reflectivity for a 4th column) + ``fields``."""
    path = _prepare(path)
    rec = _fields(points, fields, path)
    names = list(rec.dtype.names or ())
    types = [rec.dtype[n].kind.upper() for n in names]
    sizes = [str(rec.dtype[n].itemsize) for n in names]
    header = ["# .PCD v0.7 - written by slam-movable", "VERSION 0.7", "FIELDS " + " ".join(names),
              "SIZE " + " ".join(sizes), "TYPE " + " ".join(types), "COUNT " + " ".join("1" for _ in names),
              f"WIDTH {len(rec)}", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {len(rec)}",
              "DATA binary" if binary else "DATA ascii"]
    _write_cloud(path, header, rec, binary)


def read_pcd(path: Path | str) -> dict[str, np.ndarray]:
    """The fields of a PCD file by name, in the file's order, each with its own type.

    ``DATA binary`` is read with numpy: a structured view of the bytes gives every field, PCL's ``_``
    padding and multi-value (``COUNT > 1``) fields included. ``ascii`` and ``binary_compressed`` are read
    by Open3D's tensor reader (``open3d.t.io.read_point_cloud``, which keeps every named field with its
    type); an ascii file that reader cannot give back field by field (``COUNT > 1``, a repeated name,
    packed ``rgb``/``rgba``) is parsed with numpy instead. A missing, truncated or unreadable body is a
    DataError naming the file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: cannot read PCD file ({exc.strerror or exc})") from None
    names, dt, n, data, pos = _pcd_header(raw, path)
    if data == "binary":
        dtype = np.dtype(dt)
        need = n * dtype.itemsize
        if len(raw) - pos < need:
            raise DataError(f"{path}: PCD file truncated ({len(raw) - pos} of {need} bytes of points)")
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
        return {name: rec[name].copy() for name in rec.dtype.names or ()}
    if data not in ("ascii", "binary_compressed"):
        raise DataError(f"{path}: unknown PCD DATA '{data}'")
    if data == "ascii":
        width = sum(shape[0] if shape else 1 for _, _, shape in dt)
        tokens = raw[pos:].split()
        if len(tokens) < n * width:
            raise DataError(f"{path}: PCD file truncated ({len(tokens) // max(width, 1)} of {n} points)")
        if not _open3d_reads(names, dt):
            return _pcd_ascii_table(tokens, dt, n, width)
    return _pcd_open3d(path, names, dt, n)


def _pcd_header(raw: bytes, path: Path) -> tuple[list[str], list[tuple[str, str, tuple[int, ...]]], int, str,
                                                 int]:
    """(field names, numpy (name, type, shape) per field, points, DATA kind, offset of the body)."""
    header: dict[str, list[str]] = {}
    pos = 0
    while pos < len(raw):
        nl = raw.find(b"\n", pos)
        nl = len(raw) if nl < 0 else nl
        line = raw[pos:nl].decode("ascii", errors="replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    if "FIELDS" not in header or "DATA" not in header:
        raise DataError(f"{path}: not a PCD file (no FIELDS / DATA header)")
    names = header["FIELDS"]
    sizes = [int(s) for s in header.get("SIZE", ["4"] * len(names))]
    types = header.get("TYPE", ["F"] * len(names))
    counts = [int(c) for c in header.get("COUNT", ["1"] * len(names))]
    n = int(header.get("POINTS", [str(int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0]))])[0])
    dt: list[tuple[str, str, tuple[int, ...]]] = []
    for name, s, t, c in zip(names, sizes, types, counts, strict=True):
        if (t, s) not in _PCD_TYPES:
            raise DataError(f"{path}: unsupported PCD field '{name}' type {t}{s}")
        field_name = name if name != "_" else f"_pad{len(dt)}"
        dt.append((field_name, "<" + _PCD_TYPES[(t, s)], (c,) if c > 1 else ()))
    return names, dt, n, header["DATA"][0].lower(), pos


def _open3d_reads(names: list[str], dt: list[tuple[str, str, tuple[int, ...]]]) -> bool:
    """Whether Open3D's reader gives back every field: one value each, unique names, no packed colour
    (Open3D turns ``rgb``/``rgba`` into colours), and x, y, z (without them it reads nothing)."""
    return (all(not shape for _, _, shape in dt) and len(set(names)) == len(names)
            and not {"rgb", "rgba"} & set(names) and {"x", "y", "z"} <= set(names))


def _pcd_ascii_table(tokens: list[bytes], dt: list[tuple[str, str, tuple[int, ...]]], n: int, width: int
                     ) -> dict[str, np.ndarray]:
    """The fields of an ascii PCD body that Open3D cannot give back field by field."""
    table = np.array(tokens[: n * width], dtype=np.float64).reshape(n, width)
    out, col = {}, 0
    for name, t, shape in dt:
        c = shape[0] if shape else 1
        out[name] = (table[:, col] if c == 1 else table[:, col:col + c]).astype(t)
        col += c
    return out


def _pcd_open3d(path: Path, names: list[str], dt: list[tuple[str, str, tuple[int, ...]]], n: int
                ) -> dict[str, np.ndarray]:
    """An ascii / binary_compressed PCD through ``open3d.t.io.read_point_cloud``, field by field in the
    file's order: x, y, z from its positions, normal_x/y/z from its normals, any other field as read (a
    compressed file's packed colour, which Open3D turns into colours, is not given back)."""
    import open3d as o3d

    if not {"x", "y", "z"} <= set(names):
        missing = next(a for a in ("x", "y", "z") if a not in names)
        raise DataError(f"{path}: no '{missing}' field (fields: {', '.join(names)})")
    cloud = o3d.t.io.read_point_cloud(path)
    if "positions" not in cloud.point or len(cloud.point.positions) != n:
        raise DataError(f"{path}: Open3D could not read the PCD body ({n} points in the header)")
    columns = {"positions": ("x", "y", "z"), "normals": ("normal_x", "normal_y", "normal_z")}
    remapped = {}
    for key, axes in columns.items():
        if key in cloud.point:
            block = cloud.point[key].numpy()
            remapped.update({a: block[:, i].copy() for i, a in enumerate(axes)})
    out = {}
    for (name, t, _), original in zip(dt, names, strict=True):
        if name in remapped:
            out[name] = remapped[name].astype(t, copy=False)
        elif original in cloud.point:
            out[name] = cloud.point[original].numpy().reshape(-1).astype(t, copy=False)
    return out
