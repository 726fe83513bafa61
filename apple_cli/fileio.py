"""Atomic, deterministic output files, and the readers of the stages' own JSON and CSV files.

Every output goes to a temporary file beside its final name and is renamed into place only
when complete, so a run killed at any moment never leaves a half-written file under the
final name. Files are not fsync'ed: that guards against an operating-system crash, not a
killed process, and cost a tenth of a detect frame (one PLY per apple).

A stage that reads another's outputs (``report``, ``export-mcap``, ``design-cup`` on a detect
folder) may meet a file that was edited by hand, cut short by a full disk or written by another
tool; the readers turn what is wrong with it into the caller's error, naming the file.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import json
import os
import tempfile
from pathlib import Path
from typing import IO, Any, Callable, Iterator

from apple_cli.errors import AppleSuctionError


class OutputError(AppleSuctionError):
    """An output that cannot be written where it was asked for."""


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

    Raises:
        OutputError: the folder cannot be made or written to, or ``path`` cannot be replaced.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:  # a file where the folder should be, no permission, a full disk
        there = next((p for p in path.parents if p.exists()), None)
        why = f"{there} is not a folder" if there is not None and not there.is_dir() else exc.strerror or exc
        raise OutputError(f"{path}: cannot write here ({why})") from exc
    os.close(fd)
    os.unlink(tmp)
    try:
        with write_errors_named(path, tmp):
            yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        try:
            os.replace(tmp, path)
        except OSError as exc:  # a folder of that name, say
            raise OutputError(f"{path}: cannot replace it ({exc.strerror or exc})") from exc
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


# what writing the data itself can meet: full disk or quota, a file-size limit, a read-only or
# failing file system
_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO})


@contextlib.contextmanager
def write_errors_named(path: str | os.PathLike, temporary: str | os.PathLike | None = None) -> Iterator[None]:
    """Name ``path`` in a write error raised inside the block: a full disk shows up in a
    writer's ``fh.write()``, whose OSError names no file (or only its temporary name).

    Args:
        path: the output being written.
        temporary: the name it is written under until complete, if any.

    Raises:
        OSError: the same error, with ``filename`` set to ``path``.
    """
    try:
        yield
    except OSError as exc:
        if exc.errno in _WRITE_ERRNOS and exc.filename in (None, str(temporary)):
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write bytes atomically (a temporary file, then a rename).

    Args:
        path: the file.
        data: its bytes.
    """
    with atomic_output(path, "wb") as fh:
        fh.write(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write text atomically (UTF-8, ``\\n`` line ends).

    Args:
        path: the file.
        text: its text.
    """
    write_bytes(path, text.encode("utf-8"))


def to_jsonable(value: Any) -> Any:
    """Turn numpy scalars/arrays and paths into plain JSON values (NaN/inf become null).

    Args:
        value: anything, nested in dicts, lists and tuples.

    Returns:
        The same structure of dicts (keys as str), lists (tuples too) and plain values; any
        other object as it is.
    """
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
    """Write JSON atomically, indented, keys in the order given (same input, same bytes).

    Args:
        path: the file.
        obj: the document (:func:`to_jsonable` applied first).
    """
    write_text(path, json.dumps(to_jsonable(obj), indent=2, sort_keys=False) + "\n")


def read_json(path: str | os.PathLike, error: type[Exception]) -> dict:
    """The JSON object of a file.

    Args:
        path: the file.
        error: the exception class to raise (the calling stage's).

    Returns:
        The parsed object.

    Raises:
        error: unreadable, not UTF-8 JSON, or not an object.
    """
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8-sig"))
    except (OSError, ValueError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise error(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(doc, dict):
        raise error(f"{path}: expected a JSON object, found {json.dumps(doc)[:40]}")
    return doc


def read_csv_rows(path: str | os.PathLike, error: type[Exception], required: tuple[str, ...] = (),
                  parse: dict[str, Callable[[str], Any]] | None = None) -> list[dict]:
    """The rows of a CSV file with a header line, as dicts.

    Args:
        path: the file.
        error: the exception class to raise.
        required: columns the header must have.
        parse: converters (``int``, ``float``, ...) for the columns present, applied to every row.

    Returns:
        One dict per row, keyed by the header, with ``parse``'s columns converted.

    Raises:
        error: unreadable, not UTF-8, a required column missing, a row with more or fewer
            cells than the header (a file cut short or edited by hand), a last line without its
            line end (a file cut short inside its last cell, which would otherwise read as a
            shorter value), or a cell a converter refuses (the line and column named).
    """
    rows = []
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            text = fh.read()
        if text and not text.endswith(("\n", "\r")):
            last = text.count("\n") + 1
            raise error(f"{path}: line {last} has no line end: the file was cut short "
                        "(a hand edit must end with a line break)")
        reader = csv.DictReader(io.StringIO(text, newline=""))
        header = reader.fieldnames or []
        missing = [c for c in required if c not in header]
        if missing:
            raise error(f"{path}: no column {', '.join(missing)} (header: {','.join(header) or 'none'})")
        for row in reader:
            # DictReader fills a short row with None and keeps a long row's extra cells under None
            if None in row or None in row.values():
                raise error(f"{path}: line {reader.line_num} does not have the header's {len(header)} cells")
            for col, convert in (parse or {}).items():
                if col in row:
                    try:
                        row[col] = convert(row[col])
                    except ValueError:
                        raise error(f"{path}: line {reader.line_num}, column {col}: cannot read "
                                    f"{row[col]!r}") from None
            rows.append(row)
    except (OSError, ValueError, csv.Error) as exc:
        raise error(f"{path}: not a readable CSV file ({exc})") from None
    return rows


@contextlib.contextmanager
def content_errors(path: str | os.PathLike, error: type[Exception]) -> Iterator[None]:
    """Turn a lookup or conversion that fails on a file's content (a missing key, a value of the
    wrong type, a cell that is not a number) into ``error`` naming the file.

    Args:
        path: the file whose content the block reads.
        error: the exception class to raise.

    Raises:
        error: the block raised KeyError, IndexError, TypeError, ValueError or AttributeError.
    """
    try:
        yield
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise error(f"{path}: unexpected content ({type(exc).__name__}: {exc})") from exc
