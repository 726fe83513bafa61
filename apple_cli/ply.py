"""PLY point clouds: a small, strict reader and a binary writer with custom properties.

Open3D's reader drops unknown vertex properties (``radius``, ``label``) and says little about
broken files, so clouds are read and written here. Only the ``vertex`` element is kept; other
elements (faces) are skipped when their size can be known.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from apple_cli.errors import AppleSuctionError
from apple_cli.fileio import atomic_output

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_NUMPY_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort",
                 "i4": "int", "u4": "uint", "f4": "float", "f8": "double"}
_MAX_HEADER = 64 * 1024
# a header comment that says where a cloud came from: ``comment apple-suction source {json}``
SOURCE_COMMENT = "apple-suction source "
SOURCE_FIELDS = {"recording": str, "frame": int, "apple": int, "stamp_ns": int}


class PlyError(AppleSuctionError):
    """A PLY file that cannot be read or written."""


@dataclass
class PointCloud:
    """Points in metres (camera optical frame) with optional colours and extra properties.

    Attributes:
        points: (N, 3) float64.
        colors: (N, 3) uint8 or None.
        extra: other per-vertex properties by name, each (N,).
        source: where the cloud came from, for a cloud ``detect`` cut: ``{"recording", "frame",
            "apple", "stamp_ns"}`` (the recording's name, the frame and apple numbers of
            ``detections.csv`` and the frame's time stamp in ns); None when unknown. Kept in the
            PLY header as a comment, which other readers skip.
    """

    points: np.ndarray
    colors: np.ndarray | None = None
    extra: dict[str, np.ndarray] | None = None
    source: dict | None = None

    def __len__(self) -> int:
        return len(self.points)


def cloud_source(recording: str, frame: int, apple: int, stamp_ns: int) -> dict:
    """Where a cloud comes from, as its PLY header records it (see :class:`PointCloud`).

    Args:
        recording: the recording's path.
        frame: the frame's index in it (from 0).
        apple: the apple's index in the frame (from 0).
        stamp_ns: the stamp of the frame's colour image (ns).

    Returns:
        ``{"recording", "frame", "apple", "stamp_ns"}``.
    """
    return {"recording": recording, "frame": int(frame), "apple": int(apple), "stamp_ns": int(stamp_ns)}


def source_problem(source) -> str | None:
    """What is wrong with a cloud's ``source`` (see :class:`PointCloud`).

    Args:
        source: None, or what :func:`cloud_source` gives: a dict of exactly a ``recording``
            string, non-negative integer ``frame`` and ``apple`` and an integer ``stamp_ns`` (as
            the recording stamped the frame), each integer within 64 bits (a ROS stamp's range;
            a larger one cannot be timed).

    Returns:
        One line, or None when nothing is wrong.
    """
    if source is None:
        return None
    if not isinstance(source, dict) or set(source) != set(SOURCE_FIELDS):
        return f"source must hold exactly {', '.join(SOURCE_FIELDS)}"
    for key, kind in SOURCE_FIELDS.items():
        value = source[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            return f"source {key} must be {'a string' if kind is str else 'an integer'}, got {value!r}"
        if key in ("frame", "apple") and value < 0:
            return f"source {key} must not be negative, got {value}"
        if kind is int and not -2**63 <= value < 2**63:
            return f"source {key} must fit in 64 bits (signed), got a number of {value.bit_length()} bits"
    return None


def _parse_source(text: str, path: Path) -> dict:
    try:
        source = json.loads(text)
    except ValueError:
        source = text
    problem = source_problem(source) if isinstance(source, dict) else "source is not a JSON object"
    if problem:
        raise PlyError(f"{path}: bad header comment '{SOURCE_COMMENT.strip()}': {problem}")
    return source


def _parse_header(raw: bytes, path: Path):
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise PlyError(f"{path}: not a PLY file (no 'ply' magic or no end_header)")
    nl = raw.find(b"\n", end)
    if nl < 0:
        raise PlyError(f"{path}: header ends without a newline")
    # latin-1 maps every byte to one character: a comment may hold any (a path with an accent,
    # as other tools write one), the lines that describe the data must be ASCII
    lines = raw[:end].decode("latin-1").splitlines()
    fmt = source = None
    elements: list[list] = []  # [name, count, [(prop, dtype) or (prop, list types)]]
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()
        if words and words[0] not in ("comment", "obj_info") and not line.isascii():
            raise PlyError(f"{path}: header line {number} is not ASCII")
        if not words or words[0] in ("comment", "obj_info"):
            text = line.split(None, 1)[1] if len(words) > 1 else ""
            if words and words[0] == "comment" and text.startswith(SOURCE_COMMENT):
                source = _parse_source(text[len(SOURCE_COMMENT):], path)
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            try:
                count = int(words[2])
            except ValueError as exc:
                raise PlyError(f"{path}: bad element count {words[2]!r}") from exc
            if count < 0:
                raise PlyError(f"{path}: negative element count {count}")
            elements.append([words[1], count, []])
        elif words[0] == "property" and elements:
            if len(words) == 5 and words[1] == "list":
                if words[2] not in _PLY_TYPES or words[3] not in _PLY_TYPES:
                    raise PlyError(f"{path}: unknown list property type in {line!r}")
                elements[-1][2].append((words[4], ("list", _PLY_TYPES[words[2]], _PLY_TYPES[words[3]])))
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise PlyError(f"{path}: unsupported property line {line!r}")
        else:
            raise PlyError(f"{path}: unexpected header line {line!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise PlyError(f"{path}: unknown PLY format {fmt!r}")
    return fmt, elements, nl + 1, source


HEADER_LIMIT = 65536  # bytes read for a header alone: detect's headers take a few hundred


def read_ply_source(path: str | os.PathLike) -> dict | None:
    """The ``source`` a PLY's header records (see :func:`cloud_source`), reading the header
    alone.

    Args:
        path: the PLY file.

    Returns:
        The ``source`` dict; None for a cloud without one.

    Raises:
        PlyError: not a PLY file, a header longer than ``HEADER_LIMIT`` bytes, or a malformed
            source comment.
        OSError: the file cannot be read.
    """
    path = Path(path)
    with open(path, "rb") as f:
        raw = f.read(HEADER_LIMIT)
    return _parse_header(raw, path)[3]


def read_cloud_bytes(path: Path, kind: str, error: type[PlyError]) -> bytes:
    """A cloud file's bytes.

    Args:
        path: the file.
        kind: its format, for messages (``"PLY"``, ``"PCD"``).
        error: the reader's exception class.

    Returns:
        The whole file.

    Raises:
        error: ``path`` is a folder, a device or a pipe (reading one could block forever), or
            cannot be read.
    """
    if path.is_dir():
        raise error(f"{path}: is a directory, expected a {kind} file")
    if path.exists() and not path.is_file():
        raise error(f"{path}: not a file or folder")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from None


def read_ply(path: str | os.PathLike, allow_nan: bool = False) -> PointCloud:
    """Read the vertices of a PLY file (ascii or binary, float or double).

    Args:
        path: the file.
        allow_nan: keep NaN points (the holes of an organised cloud, as ``regions`` writes
            them back for an organised PCD) instead of refusing the file.

    Returns:
        A :class:`PointCloud`; colours from ``red green blue`` when present, every other
        scalar vertex property in ``extra``, ``source`` from its header comment.

    Raises:
        PlyError: missing file, bad header (a damaged source comment too), truncated body,
            counts larger than the file, no x/y/z, or non-finite coordinates.
    """
    path = Path(path)
    raw = read_cloud_bytes(path, "PLY", PlyError)
    fmt, elements, body, source = _parse_header(raw[:_MAX_HEADER], path)
    vertex = next((e for e in elements if e[0] == "vertex"), None)
    if vertex is None:
        raise PlyError(f"{path}: no vertex element")
    names = [p[0] for p in vertex[2]]
    if not {"x", "y", "z"} <= set(names):
        raise PlyError(f"{path}: vertex element lacks x, y, z")
    count = vertex[1]
    if fmt == "ascii":
        data = _read_ascii(raw[body:], elements, path)
    else:
        data = _read_binary(raw, body, elements, fmt, path)
    pts = np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64)
    bad = np.isinf(pts) if allow_nan else ~np.isfinite(pts)
    if count and bad.any():
        what = "infinite" if allow_nan else "NaN or infinite"
        raise PlyError(f"{path}: {int(bad.any(axis=1).sum())} of {count} points have {what} coordinates")
    colors = None
    if {"red", "green", "blue"} <= set(names):
        colors = np.stack([data["red"], data["green"], data["blue"]], axis=1)
        colors = np.clip(colors, 0, 255).astype(np.uint8)
    extra = {n: np.asarray(data[n]) for n in names
             if n not in ("x", "y", "z", "red", "green", "blue") and not isinstance(dict(vertex[2])[n], tuple)}
    return PointCloud(points=pts, colors=colors, extra=extra, source=source)


def _read_binary(raw: bytes, offset: int, elements, fmt: str, path: Path) -> dict:
    order = "<" if fmt == "binary_little_endian" else ">"
    for name, count, props in elements:
        if any(isinstance(t, tuple) for _, t in props):
            if name == "vertex":
                raise PlyError(f"{path}: list properties in vertices are not supported")
            offset = _skip_list_element(raw, offset, name, count, props, order, path)
            continue
        dtype = np.dtype([(p, order + t) for p, t in props])
        need = dtype.itemsize * count
        if offset + need > len(raw):
            raise PlyError(f"{path}: truncated: header says {count} {name} elements "
                           f"({need} bytes) but only {len(raw) - offset} bytes follow")
        if name == "vertex":
            arr = np.frombuffer(raw, dtype=dtype, count=count, offset=offset)
            return {p: arr[p].astype(arr[p].dtype.newbyteorder("=")) for p, _ in props}
        offset += need
    raise PlyError(f"{path}: vertex element could not be located")


def _skip_list_element(raw: bytes, offset: int, name: str, count: int, props, order: str, path: Path) -> int:
    """Where the rows of an element with list properties (a mesh's faces, written before its
    vertices) end: each row's lists are as long as their counts say, so they are walked."""
    for _ in range(count):
        for _, kind in props:
            if not isinstance(kind, tuple):
                offset += np.dtype(kind).itemsize
                continue
            length = np.dtype(order + kind[1])
            if offset + length.itemsize > len(raw):
                raise PlyError(f"{path}: truncated inside the {name!r} elements before the vertices")
            n = int(np.frombuffer(raw, dtype=length, count=1, offset=offset)[0])
            if n < 0:
                raise PlyError(f"{path}: a list of {n} items in the {name!r} elements")
            offset += length.itemsize + n * np.dtype(kind[2]).itemsize
    if offset > len(raw):
        raise PlyError(f"{path}: truncated inside the {name!r} elements before the vertices")
    return offset


def _read_ascii(text: bytes, elements, path: Path) -> dict:
    lines = text.split(b"\n")
    pos = 0
    for name, count, props in elements:
        if name != "vertex":  # one line a row, lists or not
            pos += count
            continue
        rows = [ln for ln in lines[pos:pos + count]]
        if len(rows) < count or (count and not rows[-1].strip()):
            raise PlyError(f"{path}: truncated: header says {count} vertices, fewer lines follow")
        try:
            table = np.array([r.split() for r in rows], dtype=np.float64).reshape(count, -1) if count \
                else np.zeros((0, len(props)))
        except ValueError as exc:
            raise PlyError(f"{path}: vertex lines are not {len(props)} numbers each") from exc
        if table.shape[1] != len(props):
            raise PlyError(f"{path}: vertex lines have {table.shape[1]} values, header names {len(props)}")
        return {p: table[:, i].astype(t) if t[0] != "f" else table[:, i] for i, (p, t) in enumerate(props)}
    raise PlyError(f"{path}: vertex element could not be located")


def write_ply(path: str | os.PathLike, cloud: PointCloud, point_dtype: str = "f4") -> None:
    """Write a binary little-endian PLY atomically.

    Properties come in this order: x y z, red green blue (when colours are set), then
    ``extra`` in insertion order with their own dtypes; ``source`` goes into a header comment.

    Args:
        path: output file.
        cloud: the cloud.
        point_dtype: ``"f4"`` (float) or ``"f8"`` (double) for x, y, z; double whatever it
            says when a finite coordinate is beyond float's range (a corrupt value kept in
            place), which float would write as infinite and no reader would take back.

    Raises:
        PlyError: a ``source`` that :func:`source_problem` refuses.
    """
    problem = source_problem(cloud.source)
    if problem:
        raise PlyError(f"{path}: {problem}")
    n = len(cloud.points)
    pts = np.asarray(cloud.points)
    finite = pts[np.isfinite(pts)]  # NaN and infinity read back as they are in float
    if point_dtype == "f4" and float(np.max(np.abs(finite), initial=0.0)) > float(np.finfo(np.float32).max):
        point_dtype = "f8"
    fields = [(c, "<" + point_dtype) for c in "xyz"]
    if cloud.colors is not None:
        fields += [(c, "u1") for c in ("red", "green", "blue")]
    extra = cloud.extra or {}
    for name, values in extra.items():
        fields.append((name, np.asarray(values).dtype.newbyteorder("<").str))
    arr = np.empty(n, dtype=np.dtype(fields))
    for i, c in enumerate("xyz"):
        arr[c] = pts[:, i]
    if cloud.colors is not None:
        for i, c in enumerate(("red", "green", "blue")):
            arr[c] = cloud.colors[:, i]
    for name, values in extra.items():
        arr[name] = values
    header = ["ply", "format binary_little_endian 1.0", "comment apple-suction"]
    if cloud.source is not None:  # ASCII JSON on one line: a name's newline or accent is escaped
        header.append(f"comment {SOURCE_COMMENT}{json.dumps({k: cloud.source[k] for k in SOURCE_FIELDS})}")
    header.append(f"element vertex {n}")
    for name, dt in fields:
        header.append(f"property {_NUMPY_TO_PLY[np.dtype(dt).str[1:]]} {name}")
    header.append("end_header")
    with atomic_output(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(arr.tobytes())
