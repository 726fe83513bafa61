"""Decoding sensor_msgs Image and CompressedImage messages into numpy arrays."""

from __future__ import annotations

import struct

import numpy as np

from apple_cli.errors import AppleSuctionError
from apple_cli.imagecodec import decode_image, unreadable


class ImageDecodeError(AppleSuctionError):
    """An image message whose encoding or size is not what it claims."""


_COLOR_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3}
_YUV = {"yuyv": "yuyv", "yuv422_yuy2": "yuyv", "yuy2": "yuyv", "yuv422": "uyvy", "uyvy": "uyvy"}


def message_bytes(data) -> np.ndarray:
    """An Image message's ``data`` as numpy bytes, whoever made the message.

    Args:
        data: rospy's ``bytes``, rclpy's ``array.array('B')``, rosbags' numpy array, or a
            hand-made message's list of ints.

    Returns:
        A flat uint8 array.
    """
    if isinstance(data, (bytes, bytearray, memoryview)) or getattr(data, "typecode", None) == "B":
        return np.frombuffer(data, dtype=np.uint8)  # no copy; np.asarray would read bytes as text
    return np.asarray(data, dtype=np.uint8).ravel()


def _checked_buffer(msg, bytes_per_pixel: int) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = message_bytes(msg.data)
    if h <= 0 or w <= 0:
        raise ImageDecodeError(f"image is {w}x{h}")
    if step < w * bytes_per_pixel or len(data) < step * h:
        raise ImageDecodeError(f"{msg.encoding} image {w}x{h} needs {w * bytes_per_pixel * h} bytes "
                               f"(step {step}), message has {len(data)}")
    rows = data[: step * h].reshape(h, step)
    return rows[:, : w * bytes_per_pixel]


def decode_color(msg) -> np.ndarray:
    """The colour image of a message.

    Args:
        msg: a sensor_msgs Image (rgb8, bgr8, rgba8, bgra8, mono8, 8UC1, 8UC3, or YUYV/UYVY
            4:2:2) or CompressedImage (any format OpenCV decodes).

    Returns:
        (H, W, 3) RGB uint8.

    Raises:
        ImageDecodeError: unsupported encoding or inconsistent size.
    """
    import cv2

    if hasattr(msg, "format"):  # CompressedImage
        img, said = decode_image(bytes(msg.data), cv2.IMREAD_COLOR)
        if img is None:
            raise ImageDecodeError(unreadable(f"compressed image ({msg.format!r}) could not be decoded", said))
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    enc = msg.encoding.lower()
    h, w = int(msg.height), int(msg.width)
    if enc in _YUV:
        rows = _checked_buffer(msg, 2).reshape(h, w, 2)
        code = cv2.COLOR_YUV2RGB_YUYV if _YUV[enc] == "yuyv" else cv2.COLOR_YUV2RGB_UYVY
        return cv2.cvtColor(np.ascontiguousarray(rows), code)
    if enc not in _COLOR_CHANNELS:
        raise ImageDecodeError(f"unsupported colour encoding {msg.encoding!r}")
    ch = _COLOR_CHANNELS[enc]
    img = _checked_buffer(msg, ch).reshape(h, w, ch)
    if ch == 1:
        return np.repeat(img, 3, axis=2)
    if enc.startswith("bgr"):
        img = img[:, :, 2::-1]
    return np.ascontiguousarray(img[:, :, :3])


# compressed_depth_image_transport's ConfigHeader before the PNG: int32 format, then the two
# float32 quantisation parameters of 32FC1 inverse depth (depth = A / (q - B), q = 0 invalid)
_DEPTH_CONFIG = struct.Struct("<iff")
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# the image size compressed_depth_image_transport writes before an RVL stream: uint32 cols, rows
_RVL_SIZE = struct.Struct("<II")
_MAX_VLE_NIBBLES = 10   # 3 bits each: every value below 2^30, more than any image's pixels


def encode_rvl(image: np.ndarray) -> bytes:
    """RVL (Wilson's run-length, variable-length coding, as compressed_depth_image_transport
    writes it) of a uint16 image, row by row: alternating counts of zero and non-zero pixels,
    each non-zero pixel as the zig-zagged difference from the previous one; every number in
    3-bit groups, lowest first, a nibble each with 8 meaning more to come; eight nibbles to a
    little-endian 32-bit word, the first in its top four bits.

    Args:
        image: (H, W) uint16.

    Returns:
        The stream.
    """
    flat = np.ascontiguousarray(image, dtype=np.uint16).ravel().astype(np.int64)
    nonzero = flat != 0
    # runs: starts of each stretch of zeros and of non-zeros (a stretch may be empty)
    edges = np.flatnonzero(np.diff(np.r_[False, nonzero, False].astype(np.int8)))
    starts, stops = edges[::2], edges[1::2]                 # non-zero stretches
    zeros = starts - np.r_[0, stops[:-1]]
    tail = len(flat) - (stops[-1] if len(stops) else 0)     # zeros after the last stretch
    values_nz = flat[nonzero]
    delta = np.diff(np.r_[0, values_nz])
    zigzag = (delta << 1) ^ (delta >> 63)
    lengths = stops - starts
    # the numbers in stream order: zeros, count, that many values, ...; a last run of zeros alone
    # still gets its (empty) count of non-zeros
    per_run = 2 + lengths
    seq = np.empty(int(per_run.sum()) + (2 if tail else 0), np.int64)
    heads = np.cumsum(per_run) - per_run
    seq[heads] = zeros
    seq[heads + 1] = lengths
    is_value = np.ones(len(seq) - (2 if tail else 0), bool)
    is_value[heads] = is_value[heads + 1] = False
    seq[:len(is_value)][is_value] = zigzag
    if tail:
        seq[-2:] = (tail, 0)
    # nibbles: ceil(bits / 3) of them per number, at least one
    bits = np.frexp(seq.astype(np.float64))[1]    # the bit length, exactly (0 for 0)
    count = np.maximum(1, -(-bits // 3))
    owner = np.repeat(np.arange(len(seq)), count)
    place = np.arange(len(owner)) - np.repeat(np.cumsum(count) - count, count)
    nib = (seq[owner] >> (3 * place)) & 7
    nib |= np.where(place < count[owner] - 1, 8, 0)
    nib = np.r_[nib, np.zeros(-len(nib) % 8, np.int64)].reshape(-1, 8)
    words = (nib << np.arange(28, -4, -4)).sum(axis=1).astype("<u4")
    return words.tobytes()


def _rvl_image(data: bytes, fmt: str) -> np.ndarray:
    """The uint16 image of compressed_depth_image_transport's RVL payload (after the config
    header): its size, then the stream."""
    if len(data) < _RVL_SIZE.size:
        raise ImageDecodeError(f"compressed depth {fmt!r}: no image size after the config header")
    cols, rows = _RVL_SIZE.unpack_from(data)
    # the transport's own check: RVL packs at best about four pixels a byte
    if rows == 0 or cols == 0 or rows * cols > 5 * len(data):
        raise ImageDecodeError(f"compressed depth {fmt!r}: an image of {cols}x{rows} cannot come from "
                               f"{len(data)} bytes")
    try:
        return decode_rvl(data[_RVL_SIZE.size:], rows * cols).reshape(rows, cols)
    except ImageDecodeError as exc:
        raise ImageDecodeError(f"compressed depth {fmt!r}: {exc}") from None


def decode_rvl(data: bytes, count: int) -> np.ndarray:
    """The pixels of an RVL stream (:func:`encode_rvl`).

    Args:
        data: the stream.
        count: how many pixels it holds (columns x rows).

    Returns:
        (count,) uint16.

    Raises:
        ImageDecodeError: a stream that ends early, a run past ``count`` pixels, or a number
            too long for any image (damaged data).
    """
    words = np.frombuffer(data[: len(data) // 4 * 4], dtype="<u4")
    nib = ((words[:, None] >> np.arange(28, -4, -4, dtype=np.uint32)) & 0xF).ravel().astype(np.int32)
    last = np.flatnonzero((nib & 8) == 0)
    if not len(last):
        raise ImageDecodeError("RVL stream holds no complete number")
    nib = nib[: last[-1] + 1]
    first = np.r_[0, last[:-1] + 1]
    lengths = last - first + 1
    if lengths.max() > _MAX_VLE_NIBBLES:
        raise ImageDecodeError(f"RVL stream has a number of {lengths.max()} nibbles (damaged)")
    values = nib[first] & 7
    for k in range(1, int(lengths.max())):   # most numbers are one or two nibbles
        more = np.flatnonzero(lengths > k)
        values[more] |= (nib[first[more] + k] & 7) << (3 * k)
    values = values.astype(np.int64)
    # the run headers (zeros, non-zeros) chain through the stream, each to the one after its
    # values: a walk finds them (the only step per run), numpy does the rest
    step = np.arange(len(values)) + 2 + np.r_[values[1:], 0]
    heads, i = [], 0
    while i + 1 < len(values):
        heads.append(i)
        i = int(step[i])
    heads = np.array(heads, np.int64)
    zeros, nonzeros = values[heads], values[heads + 1]
    ends = np.cumsum(zeros + nonzeros)
    done = int(np.searchsorted(ends, count))      # the run that completes the image
    if done == len(heads):
        raise ImageDecodeError(f"RVL stream ends after {int(ends[-1]) if len(ends) else 0} of {count} pixels")
    if ends[done] != count:
        raise ImageDecodeError(f"RVL stream runs past the image's {count} pixels")
    heads, zeros, nonzeros, ends = heads[:done + 1], zeros[:done + 1], nonzeros[:done + 1], ends[:done + 1]
    if heads[-1] + 2 + nonzeros[-1] > len(values):
        raise ImageDecodeError(f"RVL stream ends within its last run of {count} pixels")
    out = np.zeros(count, np.uint16)
    n = nonzeros
    if n.sum():
        offset = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        zig = values[np.repeat(heads + 2, n) + offset]
        delta = (zig >> 1) ^ -(zig & 1)
        out[np.repeat(ends - n, n) + offset] = (np.cumsum(delta) & 0xFFFF).astype(np.uint16)
    return out


def _decode_compressed_depth(msg, units_m: float) -> np.ndarray:
    import cv2

    fmt = str(msg.format)
    low = fmt.lower()
    data = bytes(msg.data)
    kind = low.split(";")[0].strip()
    q = None
    if "compresseddepth" in low:
        if len(data) < _DEPTH_CONFIG.size:
            raise ImageDecodeError(f"compressed depth {fmt!r}: shorter than its 12-byte config header")
        _, quant_a, quant_b = _DEPTH_CONFIG.unpack_from(data)
        data = data[_DEPTH_CONFIG.size:]
        if low.rstrip().endswith("rvl"):
            q = _rvl_image(data, fmt)
        elif data[:8] != _PNG_MAGIC:
            raise ImageDecodeError(f"compressed depth {fmt!r}: no PNG after the 12-byte config header")
    said = ""
    if q is None:
        q, said = decode_image(data, cv2.IMREAD_UNCHANGED)
    if q is None or q.dtype != np.uint16 or q.ndim != 2:
        raise ImageDecodeError(unreadable(f"compressed depth {fmt!r}: not a one-channel 16-bit image", said))
    if kind == "32fc1":
        if "compresseddepth" not in low:
            raise ImageDecodeError(f"compressed depth {fmt!r}: 32FC1 needs the compressedDepth codec")
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = (np.float32(quant_a) / (q.astype(np.float32) - np.float32(quant_b))).astype(np.float32)
        depth[(q == 0) | ~np.isfinite(depth) | (depth < 0)] = 0.0
        return depth
    if kind not in ("16uc1", "mono16"):
        raise ImageDecodeError(f"unsupported compressed depth format {fmt!r}")
    return q.astype(np.float32) * np.float32(units_m)


def png_bytes(image: np.ndarray) -> bytes:
    """A lossless PNG of an image.

    Args:
        image: as OpenCV stores it (BGR channel order, or one 16-bit channel).

    Returns:
        The PNG file's bytes.

    Raises:
        ImageDecodeError: an image OpenCV cannot encode as PNG.
    """
    import cv2

    ok, png = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise ImageDecodeError(f"a {image.dtype} image of shape {image.shape} could not be PNG-encoded")
    return png.tobytes()


def encode_compressed_depth(depth: np.ndarray, codec: str = "png") -> bytes:
    """The ``data`` of a ``16UC1; compressedDepth png`` (or ``rvl``) CompressedImage: the
    config header (format 0, unused quantisation), then a 16-bit PNG of ``depth`` (uint16 depth
    units) or its size (uint32 cols, rows) and :func:`encode_rvl` stream.

    Args:
        depth: (H, W) uint16 depth units.
        codec: ``png`` or ``rvl``.

    Returns:
        The message's ``data``.

    Raises:
        ImageDecodeError: a codec other than ``png`` and ``rvl``.
    """
    depth = np.asarray(depth).astype(np.uint16, copy=False)
    head = _DEPTH_CONFIG.pack(0, 0.0, 0.0)
    if codec == "png":
        return head + png_bytes(depth)
    if codec == "rvl":
        return head + _RVL_SIZE.pack(depth.shape[1], depth.shape[0]) + encode_rvl(depth)
    raise ImageDecodeError(f"unknown depth codec {codec!r} (png or rvl)")


def decode_depth(msg, units_m: float) -> np.ndarray:
    """Depth in metres (float32, 0 = invalid) from a 16-bit or float image.

    Args:
        msg: sensor_msgs Image with encoding 16UC1/mono16/z16 (units) or 32FC1 (metres); or a
            CompressedImage of compressed_depth_image_transport (``16UC1; compressedDepth png``,
            ``32FC1; compressedDepth``) or a 16-bit PNG (``16UC1; png compressed``).
        units_m: metres per unit of a 16-bit image.

    Returns:
        (H, W) float32 metres, 0 = invalid.

    Raises:
        ImageDecodeError: unsupported encoding or codec, or inconsistent size.
    """
    if hasattr(msg, "format"):  # CompressedImage
        return _decode_compressed_depth(msg, units_m)
    enc = msg.encoding.lower()
    h, w = int(msg.height), int(msg.width)
    big = bool(getattr(msg, "is_bigendian", 0))
    if enc in ("16uc1", "mono16", "z16"):
        raw = _checked_buffer(msg, 2).copy().view(">u2" if big else "<u2").reshape(h, w)
        return (raw.astype(np.float32) * np.float32(units_m))
    if enc == "32fc1":
        raw = _checked_buffer(msg, 4).copy().view(">f4" if big else "<f4").reshape(h, w).astype(np.float32)
        raw[~np.isfinite(raw) | (raw < 0)] = 0.0
        return raw
    raise ImageDecodeError(f"unsupported depth encoding {msg.encoding!r}")
