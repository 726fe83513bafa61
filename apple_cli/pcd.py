"""PCD point clouds (the Point Cloud Library's format, what ``pcl_ros`` tools write): a strict
reader for ``DATA ascii``, ``binary`` and ``binary_compressed``.

Organised clouds (``HEIGHT`` > 1) mark pixels without depth with NaN points; they are kept in
place, so the labels line up with the file's points, and region selection marks them (NaN
radius, label 0). Colours come from a packed ``rgb`` or ``rgba`` field (PCL stores it as a
float32 or uint32 holding 0x00RRGGBB).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from apple_cli.ply import PlyError, PointCloud, read_cloud_bytes

_MAX_HEADER = 64 * 1024
_HEADER_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


class PcdError(PlyError):
    """A PCD file that cannot be read (a :class:`PlyError`, so cloud readers catch one type)."""


def lzf_decompress(data: bytes, size: int) -> bytes:
    """Decompress LZF (liblzf's format, which PCL's ``binary_compressed`` uses).

    Args:
        data: the compressed bytes.
        size: the size the header gives the decompressed data.

    Returns:
        The ``size`` bytes.

    Raises:
        PcdError: a back reference before the start, or output of another size.
    """
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        ctrl = data[i]
        i += 1
        if ctrl < 32:  # a literal run of ctrl + 1 bytes
            run = ctrl + 1
            if i + run > n:
                raise PcdError("LZF literal run past the end of the data")
            out += data[i:i + run]
            i += run
            continue
        length = ctrl >> 5
        if length == 7:
            if i >= n:
                raise PcdError("LZF back reference cut off")
            length += data[i]
            i += 1
        if i >= n:
            raise PcdError("LZF back reference cut off")
        ref = len(out) - ((ctrl & 0x1F) << 8) - data[i] - 1
        i += 1
        if ref < 0:
            raise PcdError("LZF back reference before the start")
        length += 2
        if ref + length <= len(out):
            out += out[ref:ref + length]
        else:  # the reference overlaps what it writes (a repeated pattern): byte by byte
            for k in range(length):
                out.append(out[ref + k])
        if len(out) > size:
            break
    if len(out) != size:
        raise PcdError(f"LZF data gives {len(out)} bytes, the header says {size}")
    return bytes(out)


def _parse_header(raw: bytes, path: Path) -> tuple[dict[str, list[str]], int]:
    header: dict[str, list[str]] = {}
    pos = 0
    while "DATA" not in header:
        nl = raw.find(b"\n", pos)
        if nl < 0:
            raise PcdError(f"{path}: not a PCD file (no DATA line in the header)")
        line = raw[pos:nl].decode("latin-1").strip()  # every byte one character: comments may hold any
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        if not line.isascii():
            raise PcdError(f"{path}: not a PCD file (the header line {line[:60]!r} is not ASCII)")
        key, *values = line.split()
        if key not in _HEADER_KEYS:
            raise PcdError(f"{path}: not a PCD file (unexpected header line {line[:60]!r})")
        header[key] = values
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT", "POINTS"):
        if key not in header:
            raise PcdError(f"{path}: the PCD header lacks {key}")
    return header, pos


def _layout(header: dict[str, list[str]], path: Path) -> tuple[list[str], np.dtype, int]:
    fields = header["FIELDS"]
    counts = header.get("COUNT", ["1"] * len(fields))
    if not len(fields) == len(header["SIZE"]) == len(header["TYPE"]) == len(counts):
        raise PcdError(f"{path}: FIELDS, SIZE, TYPE and COUNT differ in length")
    try:
        width, height, points = int(header["WIDTH"][0]), int(header["HEIGHT"][0]), int(header["POINTS"][0])
        sizes, counts = [int(s) for s in header["SIZE"]], [int(c) for c in counts]
    except (ValueError, IndexError):
        raise PcdError(f"{path}: non-numeric WIDTH, HEIGHT, POINTS, SIZE or COUNT") from None
    if min([width, height, points] + counts) < 0 or width * height != points:
        raise PcdError(f"{path}: WIDTH x HEIGHT ({width} x {height}) is not POINTS ({points})")
    parts = []
    for k, (name, size, kind, count) in enumerate(zip(fields, sizes, header["TYPE"], counts)):
        if kind not in ("F", "I", "U") or size not in (1, 2, 4, 8) or (kind == "F" and size < 4) or count < 1:
            raise PcdError(f"{path}: field {name!r} has type {kind}{size}, not a PCD number type")
        code = {"F": "f", "I": "i", "U": "u"}[kind] + str(size)
        # '_' marks padding in PCL; names may repeat there, so every field gets its own slot
        parts.append((f"{name}#{k}", "<" + code, (count,) if count > 1 else ()))
    return fields, np.dtype(parts), points


def read_pcd(path: str | os.PathLike) -> PointCloud:
    """Read a PCD file's points (ascii, binary or binary_compressed).

    Args:
        path: the file.

    Returns:
        A :class:`~apple_cli.ply.PointCloud`: x, y, z as float64 (NaN where an organised cloud
        has no point), colours from ``rgb``/``rgba`` when present, every other one-value field
        in ``extra``.

    Raises:
        PcdError: missing file, bad header, a body shorter than its POINTS, bad compressed
            data, no x/y/z, or infinite coordinates.
    """
    path = Path(path)
    raw = read_cloud_bytes(path, "PCD", PcdError)
    header, body = _parse_header(raw[:_MAX_HEADER], path)
    fields, dtype, count = _layout(header, path)
    if not {"x", "y", "z"} <= set(fields):
        raise PcdError(f"{path}: the fields {' '.join(fields)} lack x, y, z")
    kind = header["DATA"][0].lower() if header["DATA"] else ""
    data = raw[body:]
    if kind == "ascii":
        rows = [line.split() for line in data.decode("ascii", "replace").splitlines() if line.strip()]
        width = sum(dtype[n].shape[0] if dtype[n].shape else 1 for n in dtype.names)
        if len(rows) < count or any(len(r) != width for r in rows[:count]):
            raise PcdError(f"{path}: {len(rows)} point lines of {width} values expected {count}")
        try:
            values = np.array(rows[:count], dtype=np.float64).reshape(count, width)
        except ValueError:
            raise PcdError(f"{path}: a point line holds something other than numbers") from None
        # text keeps its digits: floats as float64 (a float32 table would round what was written)
        table = np.zeros(count, np.dtype([(n, "<f8" if dtype[n].base.kind == "f" else dtype[n].base, dtype[n].shape)
                                          for n in dtype.names]))
        col = 0
        for name in dtype.names:
            n = dtype[name].shape[0] if dtype[name].shape else 1
            table[name] = values[:, col] if n == 1 else values[:, col:col + n]
            col += n
    elif kind == "binary":
        if len(data) < count * dtype.itemsize:
            raise PcdError(f"{path}: the body holds {len(data)} bytes, {count} points need {count * dtype.itemsize}")
        table = np.frombuffer(data, dtype, count)
    elif kind == "binary_compressed":
        if len(data) < 8:
            raise PcdError(f"{path}: binary_compressed body without its sizes")
        packed, size = struct.unpack_from("<II", data)
        if size != count * dtype.itemsize or len(data) < 8 + packed:
            raise PcdError(f"{path}: binary_compressed sizes ({packed} -> {size} bytes) do not fit {count} points")
        try:
            plain = lzf_decompress(data[8:8 + packed], size) if count else b""
        except PcdError as exc:
            raise PcdError(f"{path}: {exc}") from None
        # the compressed body stores each field's values together, one field after another
        table = np.zeros(count, dtype)
        pos = 0
        for name in dtype.names:
            sub = dtype[name]
            nbytes = count * sub.itemsize
            table[name] = np.frombuffer(plain, sub.base, count * (sub.shape[0] if sub.shape else 1), pos).reshape(
                (count,) + sub.shape)
            pos += nbytes
    else:
        raise PcdError(f"{path}: unknown PCD DATA {kind!r} (ascii, binary or binary_compressed)")
    slot: dict[str, str] = {}
    for k, f in enumerate(fields):
        slot.setdefault(f, f"{f}#{k}")  # the first field of each name
    pts = np.stack([table[slot[a]] for a in "xyz"], axis=1).astype(np.float64)
    if np.isinf(pts).any():
        raise PcdError(f"{path}: {int(np.isinf(pts).any(axis=1).sum())} of {count} points have infinite coordinates")
    colors = None
    packed_name = next((f for f in ("rgb", "rgba") if f in slot and dtype[slot[f]].itemsize == 4), None)
    if packed_name is not None:
        values = table[slot[packed_name]]
        # 0x00RRGGBB in the bits of a float32, or in a uint32
        bits = values.astype("<f4").view("<u4") if dtype[slot[packed_name]].kind == "f" else values.astype("<u4")
        colors = np.stack([(bits >> 16) & 0xFF, (bits >> 8) & 0xFF, bits & 0xFF], axis=1).astype(np.uint8)
    extra = {f: np.asarray(table[slot[f]]) for f in slot
             if f not in ("x", "y", "z", "rgb", "rgba", "_") and not dtype[slot[f]].shape}
    return PointCloud(points=pts, colors=colors, extra=extra)
