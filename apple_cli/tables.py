"""Reading user CSV tables with one-line errors (shared by design-cup and fit-force)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np


def csv_dialect(header: str) -> tuple[str, str]:
    """The separator and decimal mark of a table, from its header line.

    Commas unless the header has none outside quotes: then semicolons with decimal commas
    (what spreadsheets export in locales whose decimal mark is a comma) when it holds a
    semicolon, else tabs with decimal points when it holds a tab. The rule is fixed, not
    guessed from the data, so the same file always reads the same way.

    Args:
        header: the table's first line.

    Returns:
        ``(separator, decimal)`` for :func:`pandas.read_csv`.
    """
    header = re.sub(r'"[^"]*"', "", header)   # quoted names may hold any separator
    if "," not in header:
        if ";" in header:
            return ";", ","
        if "\t" in header:
            return "\t", "."
    return ",", "."


def read_csv_table(path: str | Path, error: type[Exception], folder_hint: str = "a CSV file"):
    """A CSV as a pandas DataFrame: comma-separated, or semicolon-separated with decimal
    commas, or tab-separated (:func:`csv_dialect`).

    Args:
        path: the file.
        error: the exception class to raise (the caller's module error).
        folder_hint: what was expected, for the message when ``path`` is a folder.

    Raises:
        error: a folder, a missing file, or text pandas cannot parse.
    """
    import pandas as pd

    path = Path(path)
    if path.is_dir():
        raise error(f"{path}: is a folder, expected {folder_hint}")
    try:
        with open(path, "rb") as f:
            sep, decimal = csv_dialect(f.readline().decode("utf-8-sig", errors="replace"))
            f.seek(0)
            # a decimal point in a semicolon table stays text here; numeric_columns reads it
            return pd.read_csv(f, sep=sep, decimal=decimal, skipinitialspace=True)
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise error(f"{path}: not a readable CSV ({str(exc).splitlines()[0]})") from None


def numeric_columns(frame, path: str | Path, error: type[Exception]):
    """The columns of ``frame`` as numbers (empty cells become NaN).

    Raises:
        error: a cell holding text, named by column and CSV row.
    """
    import pandas as pd

    out = frame.apply(pd.to_numeric, errors="coerce")
    bad = (out.isna() & frame.notna()).to_numpy()
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise error(f"{path}: column {frame.columns[c]!r} row {r + 2}: not a number ({frame.iloc[r, c]!r})")
    return out
