"""Atomic, deterministic output files.

Every output goes to a temporary file beside its final name and is renamed into place only
when complete, so a run killed at any moment never leaves a half-written file under the
final name. Files are not fsync'ed: that guards against an operating-system crash, not a
killed process, and cost a tenth of a detect frame (one PLY per apple).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import IO, Any, Iterator


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file that replaces ``path`` when the block exits cleanly.

    Args:
        path: final file name; its folder is created when missing.
        mode: ``"wb"`` or ``"w"``.

    Returns:
        A context manager yielding the open temporary file.
    """
    with atomic_path(path) as tmp:
        # "x": the temporary name is created here, and by no one else
        with open(tmp, mode.replace("w", "x"), **({} if "b" in mode else {"encoding": "utf-8", "newline": "\n"})) as fh:
            yield fh


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A free temporary name beside ``path`` for writers that open files themselves (and
    refuse to overwrite, as rosbags' do); it replaces ``path`` when the block exits cleanly
    and is removed otherwise.

    Args:
        path: final file name; its folder is created when missing.

    Returns:
        A context manager yielding the temporary path (not yet created).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.unlink(tmp)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_output(path, "wb") as fh:
        fh.write(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def to_jsonable(value: Any) -> Any:
    """Turn numpy scalars/arrays and paths into plain JSON values (NaN/inf become null)."""
    import math

    import numpy as np

    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented, key-ordered JSON atomically (same input, same bytes)."""
    write_text(path, json.dumps(to_jsonable(obj), indent=2, sort_keys=False) + "\n")
