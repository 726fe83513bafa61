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
import tempfile
import threading
from pathlib import Path

import numpy as np

_LOCK = threading.Lock()  # fd 2 is one per process: two captures at once could leave it redirected
_sink: tuple[int, object] | None = None  # (pid, temporary file); a forked worker makes its own
MAX_SAID = 2000  # characters of the codecs' text kept


def _sink_file():
    """This process's scratch file for the codecs' text (a forked child shares its parent's
    file offset, so it opens its own)."""
    global _sink
    if _sink is None or _sink[0] != os.getpid():
        _sink = (os.getpid(), tempfile.TemporaryFile())
    return _sink[1]


def quietly(decode, *args):
    """``decode(*args)`` with what native code writes to fd 2 meanwhile collected.

    Returns:
        ``(result, said)``: the call's result and the codecs' text on one line ("" when silent).
    """
    with _LOCK:
        try:
            saved = os.dup(2)
        except OSError:  # no standard error to borrow (a closed fd 2): nothing to keep quiet
            return decode(*args), ""
        sink = _sink_file()
        sink.seek(0)
        sink.truncate()
        if sys.stderr is not None:
            sys.stderr.flush()  # Python's own buffered text goes where it was meant to
        os.dup2(sink.fileno(), 2)
        try:
            result = decode(*args)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        sink.seek(0)
        said = sink.read(4 * MAX_SAID).decode("utf-8", "replace")
    return result, "; ".join(line.strip() for line in said.splitlines() if line.strip())[:MAX_SAID]


def read_image(path: str | Path, flags: int) -> tuple[np.ndarray | None, str]:
    """``cv2.imread(path, flags)`` without the codecs' stderr: ``(image or None, what they said)``."""
    import cv2

    return quietly(cv2.imread, str(path), flags)


def decode_image(data: bytes, flags: int) -> tuple[np.ndarray | None, str]:
    """``cv2.imdecode`` of encoded bytes without the codecs' stderr: ``(image or None, what
    they said)``; None for no bytes."""
    import cv2

    if not data:
        return None, ""
    return quietly(cv2.imdecode, np.frombuffer(data, np.uint8), flags)


def unreadable(what: str, said: str) -> str:
    """An error text for an image that did not decode, with the codec's reason when it gave one."""
    return f"{what} ({said})" if said else what
