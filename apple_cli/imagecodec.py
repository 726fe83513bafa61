"""Image files and compressed images decoded through OpenCV, quietly.

libpng and libjpeg print their complaints about a damaged image straight to the process's
standard error (file descriptor 2), beneath Python, so one bad PNG put ``libpng error: IDAT:
CRC error`` before the toolkit's one ``Error:`` line, and a corrupt JPEG frame of a recording
printed ``Corrupt JPEG data: ...`` while it still decoded. The readers here collect what the
codecs print and return it, for the caller to name in its error (or to drop when the image
decoded after all).
"""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path

import numpy as np

_LOCK = threading.Lock()  # fd 2 is one per process: two captures at once could leave it redirected
_pipe: tuple[int, int] | None = None  # (read end, write end); a forked child makes its own
MAX_SAID = 2000  # characters of the codecs' text kept


def _sink() -> tuple[int, int]:
    """This process's pipe for the codecs' text, both ends non-blocking: a codec that writes more
    than the pipe holds (64 KiB) loses the rest instead of blocking, and an empty pipe reads as
    nothing."""
    global _pipe
    if _pipe is None:
        read_end, write_end = os.pipe()
        os.set_blocking(read_end, False)
        os.set_blocking(write_end, False)
        _pipe = (read_end, write_end)
    return _pipe


def _after_fork_in_child() -> None:
    """A forked child gets a lock of its own (one held by another of the parent's threads at the
    fork would never be released) and a pipe of its own (text from two processes would mix)."""
    global _LOCK, _pipe
    _LOCK, _pipe = threading.Lock(), None


os.register_at_fork(after_in_child=_after_fork_in_child)


def _drain(fd: int) -> bytes:
    """Everything waiting in the non-blocking pipe ``fd``."""
    chunks = []
    while True:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            break
        if not chunk:
            break
        chunks.append(chunk)
    return b"".join(chunks)


def quietly(decode, *args):
    """``decode(*args)`` with what native code writes to fd 2 meanwhile collected.

    Args:
        decode: the call.
        *args: its arguments.

    Returns:
        ``(result, said)``: the call's result and the codecs' text on one line ("" when silent).
    """
    with _LOCK:
        try:
            saved = os.dup(2)
        except OSError:  # no standard error to borrow (a closed fd 2): nothing to keep quiet
            return decode(*args), ""
        read_end, write_end = _sink()
        if sys.stderr is not None:
            sys.stderr.flush()  # Python's own buffered text goes where it was meant to
        os.dup2(write_end, 2)
        try:
            result = decode(*args)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        said = _drain(read_end).decode("utf-8", "replace")
    return result, "; ".join(line.strip() for line in said.splitlines() if line.strip())[:MAX_SAID]


def read_image(path: str | Path, flags: int) -> tuple[np.ndarray | None, str]:
    """``cv2.imread`` without the codecs' stderr.

    Args:
        path: the image file.
        flags: OpenCV's read flags.

    Returns:
        ``(image or None, what the codecs said)``.
    """
    import cv2

    return quietly(cv2.imread, str(path), flags)


def read_photo(path: str | Path) -> tuple[np.ndarray | None, str]:
    """A photo as RGB, without the codecs' stderr (grey and palette images come as three equal
    channels, as OpenCV reads them).

    Args:
        path: the image file.

    Returns:
        ``((H, W, 3) uint8 RGB or None, what the codecs said)``.
    """
    import cv2

    img, said = read_image(path, cv2.IMREAD_COLOR)
    return (None if img is None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)), said


def decode_image(data: bytes, flags: int) -> tuple[np.ndarray | None, str]:
    """``cv2.imdecode`` of encoded bytes without the codecs' stderr.

    Args:
        data: the encoded image.
        flags: OpenCV's read flags.

    Returns:
        ``(image or None, what the codecs said)``; None for no bytes.
    """
    import cv2

    if not data:
        return None, ""
    return quietly(cv2.imdecode, np.frombuffer(data, np.uint8), flags)


def unreadable(what: str, said: str) -> str:
    """An error text for an image that did not decode.

    Args:
        what: what did not decode (the file, the message).
        said: what the codec said (:func:`quietly`), maybe empty.

    Returns:
        ``what``, with the codec's reason when it gave one.
    """
    return f"{what} ({said})" if said else what
