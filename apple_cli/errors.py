"""The root of the toolkit's exceptions.

Each module raises its own subclass (``RecordingError``, ``PlyError``, ...). The CLI turns any
of them into one ``Error: ...`` line and exit status 1; anything else is a bug and keeps its
traceback.
"""

import math


class AppleSuctionError(Exception):
    """Bad input or an impossible request: reported to the user, not a bug."""


class SetupError(AppleSuctionError):
    """The machine lacks what the toolkit needs (a system library): no input can succeed, so a
    batch stops at the first one instead of failing each in turn."""


def one_line(exc: BaseException) -> str:
    """An exception's text on one line: the libraries' messages may span several (YAML quotes
    the file, torch lists missing keys one a line), and ours are one ``Error:`` line.

    Args:
        exc: the exception.

    Returns:
        Its text, lines joined; empty for an exception without words.
    """
    return " ".join(str(exc).split())


def require_number(value, what: str, error: type[AppleSuctionError], minimum: float | None = None,
                   above: bool = False, maximum: float | None = None) -> float:
    """``value`` as a float, or ``error`` naming ``what`` when it is not a finite number at or
    above ``minimum`` (strictly above it with ``above``) and at or below ``maximum``.

    Settings arrive from Python callers as well as from the CLI, and NaN compares false with
    every limit: checked as ``value <= 0`` it passes, and spoils the results that follow.

    Args:
        value: the setting given.
        what: its name, for the message.
        error: the exception class to raise.
        minimum, maximum: the limits (None: none).
        above: strictly above ``minimum``.

    Returns:
        ``value`` as a float.

    Raises:
        error: ``value`` is not a number, is NaN or infinite, or is outside the limits.
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise error(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise error(f"{what} must be a finite number, got {number}")
    if minimum is not None and (number <= minimum if above else number < minimum):
        raise error(f"{what} must be {'>' if above else '>='} {minimum:g}, got {number:g}")
    if maximum is not None and number > maximum:
        raise error(f"{what} must be <= {maximum:g}, got {number:g}")
    return number


def import_open3d():
    """The ``open3d`` module, imported where it is needed (it takes a second to load).

    Raises:
        SetupError: open3d cannot load, most often because a system library it links is
            missing (libusb-1.0-0, which ``make setup`` installs only when run as root); the
            message names the library and, for libusb, the command that installs it. A bare
            ``OSError`` said only ``libusb-1.0.so.0: cannot open shared object file``.
    """
    try:
        import open3d
    except (ImportError, OSError) as exc:
        said = one_line(exc)
        hint = ": install it with sudo apt-get install -y libusb-1.0-0" if "libusb" in said else ""
        raise SetupError(f"open3d cannot load ({said}){hint}") from exc
    return open3d
