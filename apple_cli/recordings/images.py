"""Decoding sensor_msgs Image and CompressedImage messages into numpy arrays."""

from __future__ import annotations

import struct

import numpy as np

from apple_cli.errors import AppleSuctionError


class ImageDecodeError(AppleSuctionError):
    """An image message whose encoding or size is not what it claims."""


_COLOR_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3}
_YUV = {"yuyv": "yuyv", "yuv422_yuy2": "yuyv", "yuy2": "yuyv", "yuv422": "uyvy", "uyvy": "uyvy"}


def message_bytes(data) -> np.ndarray:
    """An Image message's ``data`` as a flat uint8 array, whoever made the message: rospy
    gives ``bytes``, rclpy an ``array.array('B')``, rosbags a numpy array, a hand-made message
    may hold a list of ints."""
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
    """RGB uint8 (H, W, 3) from a sensor_msgs Image or CompressedImage.

    Raises:
        ImageDecodeError: unsupported encoding or inconsistent size.
    """
    import cv2

    if hasattr(msg, "format"):  # CompressedImage
        buf = np.frombuffer(bytes(msg.data), dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if len(buf) else None
        if img is None:
            raise ImageDecodeError(f"compressed image ({msg.format!r}) could not be decoded")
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


def _decode_compressed_depth(msg, units_m: float) -> np.ndarray:
    import cv2

    fmt = str(msg.format)
    low = fmt.lower()
    data = bytes(msg.data)
    kind = low.split(";")[0].strip()
    if "compresseddepth" in low:
        if "rvl" in low:
            raise ImageDecodeError(f"compressed depth {fmt!r}: the RVL codec is not supported (record with png)")
        if len(data) < _DEPTH_CONFIG.size or data[_DEPTH_CONFIG.size:][:8] != _PNG_MAGIC:
            raise ImageDecodeError(f"compressed depth {fmt!r}: no PNG after the 12-byte config header")
        _, quant_a, quant_b = _DEPTH_CONFIG.unpack_from(data)
        data = data[_DEPTH_CONFIG.size:]
    q = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if q is None or q.dtype != np.uint16 or q.ndim != 2:
        raise ImageDecodeError(f"compressed depth {fmt!r}: not a one-channel 16-bit image")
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
    """A lossless PNG of an image as OpenCV stores it (BGR channel order, or one 16-bit channel).

    Raises:
        ImageDecodeError: an image OpenCV cannot encode as PNG.
    """
    import cv2

    ok, png = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise ImageDecodeError(f"a {image.dtype} image of shape {image.shape} could not be PNG-encoded")
    return png.tobytes()


def encode_compressed_depth(depth: np.ndarray) -> bytes:
    """The ``data`` of a ``16UC1; compressedDepth png`` CompressedImage: the config header
    (format 0, unused quantisation) and a 16-bit PNG of ``depth`` (uint16 depth units)."""
    return _DEPTH_CONFIG.pack(0, 0.0, 0.0) + png_bytes(depth.astype(np.uint16, copy=False))


def decode_depth(msg, units_m: float) -> np.ndarray:
    """Depth in metres (float32, 0 = invalid) from a 16-bit or float image.

    Args:
        msg: sensor_msgs Image with encoding 16UC1/mono16/z16 (units) or 32FC1 (metres); or a
            CompressedImage of compressed_depth_image_transport (``16UC1; compressedDepth png``,
            ``32FC1; compressedDepth``) or a 16-bit PNG (``16UC1; png compressed``).
        units_m: metres per unit of a 16-bit image.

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
