"""PLY point clouds: write binary little-endian xyz float32 + rgb uint8; read vertex xyz (+ rgb).

Written files have one element ``vertex`` with properties ``float x, y, z`` and, when colours are
given, ``uchar red, green, blue`` — the layout RViz, CloudCompare, MeshLab and Open3D read.
The reader accepts any PLY whose first element is ``vertex`` with scalar properties
(binary little/big endian or ascii), e.g. clouds from other tools with normals or doubles.
"""
from __future__ import annotations

import pathlib

import numpy as np

from g3t_ros.io.atomic import write_atomic
from g3t_ros.io.errors import InputError

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_FORMATS = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": None}


class PlyError(InputError, ValueError):
    """A file that is not a readable PLY point cloud (or arrays that cannot be written as one)."""


def write_ply(path: str | pathlib.Path, xyz: np.ndarray, rgb: np.ndarray | None = None) -> None:
    """Write points (M, 3) (and colours (M, 3) uint8) atomically (``g3t_ros.io.atomic``)."""
    path = pathlib.Path(path)
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise PlyError(f"xyz must be (M, 3), got {xyz.shape}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != xyz.shape:
            raise PlyError(f"rgb must be (M, 3) like xyz {xyz.shape}, got {rgb.shape}")
        if rgb.dtype != np.uint8:
            raise PlyError(f"rgb must be uint8, got {rgb.dtype}")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    data = np.empty(xyz.shape[0], dtype=fields)
    for i, axis in enumerate("xyz"):
        data[axis] = xyz[:, i]
    if rgb is not None:
        for i, name in enumerate(("red", "green", "blue")):
            data[name] = rgb[:, i]
    header = ["ply", "format binary_little_endian 1.0", "comment written by g3t_ros",
              f"element vertex {xyz.shape[0]}", "property float x", "property float y", "property float z"]
    if rgb is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header.append("end_header")
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(f) -> None:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(data.tobytes())

    write_atomic(path, write)


def _parse_header(f, path) -> tuple[str, int, list[tuple[str, str]]]:
    if f.readline().strip() != b"ply":
        raise PlyError(f"{path}: not a PLY file (missing 'ply' magic)")
    fmt, elements = None, []  # elements: [name, count, [(prop, type)]]
    while True:
        raw = f.readline()
        if not raw:
            raise PlyError(f"{path}: truncated PLY header (no end_header)")
        words = raw.decode("ascii", errors="replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "end_header":
            break
        if words[0] == "format":
            if len(words) < 2 or words[1] not in _FORMATS:
                raise PlyError(f"{path}: unsupported PLY format line {raw.strip()!r}")
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append([words[1], int(words[2]), []])
        elif words[0] == "property" and elements:
            if words[1] == "list":
                elements[-1][2].append((words[-1], "list"))
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise PlyError(f"{path}: unsupported PLY property {raw.strip()!r}")
        else:
            raise PlyError(f"{path}: malformed PLY header line {raw.strip()!r}")
    if fmt is None:
        raise PlyError(f"{path}: PLY header has no format line")
    if not elements or elements[0][0] != "vertex":
        raise PlyError(f"{path}: first PLY element must be 'vertex'")
    _, count, props = elements[0]
    if any(t == "list" for _, t in props):
        raise PlyError(f"{path}: list properties in the vertex element are not supported")
    names = {p for p, _ in props}
    if not {"x", "y", "z"} <= names:
        raise PlyError(f"{path}: vertex element lacks x, y, z (has {sorted(names)})")
    return fmt, count, props


def read_ply(path: str | pathlib.Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a PLY point cloud -> (xyz (M, 3) float32, rgb (M, 3) uint8 or None if it has no colour)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"PLY file not found: {path}")
    with open(path, "rb") as f:
        fmt, count, props = _parse_header(f, path)
        endian = _FORMATS[fmt]
        if endian is None:
            try:
                table = np.loadtxt(f, dtype=np.float64, max_rows=count, ndmin=2)
            except ValueError as err:
                raise PlyError(f"{path}: malformed ascii PLY body ({err})") from err
            if table.shape != (count, len(props)) and count > 0:
                raise PlyError(f"{path}: expected {count} vertices of {len(props)} values, got {table.shape}")
            columns = {name: table[:, i] for i, (name, _) in enumerate(props)} if count else {}
        else:
            dtype = np.dtype([(name, endian + t) for name, t in props])
            body = f.read(count * dtype.itemsize)
            if len(body) < count * dtype.itemsize:
                raise PlyError(f"{path}: truncated PLY body: {len(body)} of {count * dtype.itemsize} bytes")
            data = np.frombuffer(body, dtype=dtype)
            columns = {name: data[name] for name, _ in props}
    if count == 0:
        has_rgb = {"red", "green", "blue"} <= {p for p, _ in props}
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8) if has_rgb else None
    xyz = np.stack([columns[a] for a in "xyz"], axis=1).astype(np.float32)
    if all(c in columns for c in ("red", "green", "blue")):
        rgb = np.stack([columns[c] for c in ("red", "green", "blue")], axis=1)
        return xyz, np.clip(rgb, 0, 255).astype(np.uint8)
    return xyz, None
