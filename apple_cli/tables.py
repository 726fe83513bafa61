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


def read_csv_table(path: str | Path, error: type[Exception], folder_hint: str = "a CSV file",
                   text_columns=(), instead: str | None = None):
    """A CSV as a pandas DataFrame: comma-separated, or semicolon-separated with decimal
    commas, or tab-separated (:func:`csv_dialect`).

    Empty values past the header's last name (a separator at the end of each row, as many
    loggers write) are dropped. Without ``index_col=False`` pandas would take the first column
    for row labels there and shift every value one column left.

    Args:
        path: the file.
        error: the exception class to raise (the caller's module error).
        folder_hint: what was expected, for the message when ``path`` is a folder.
        text_columns: columns kept as the text written (empty cells NaN), not read as numbers:
            labels such as a trial number, which one empty cell would turn from ``1`` to ``1.0``.
        instead: what the table wanted is not, for another kind of file given (a recording, or
            a table a stage wrote: ``"not apple sizes"``); ``"not " + folder_hint`` by default.

    Raises:
        error: a folder, a missing file, another kind of input (a recording, or a table a stage
            wrote: :func:`apple_cli.inputkind.stage_file_note`), a spreadsheet
            (:func:`apple_cli.inputkind.spreadsheet_note`), text pandas cannot parse, or a row
            with a value past the header's last name.

    Returns:
        The pandas DataFrame, the header's names as its columns.
    """
    import warnings

    import pandas as pd

    from apple_cli.inputkind import kind_note, spreadsheet_note

    path = Path(path)
    # pandas would read a bag or a workbook as text, and a stage's table as the user's
    if (note := spreadsheet_note(path) or kind_note(path, instead or f"not {folder_hint}", (".csv",))) is not None:
        raise error(f"{path}: {note}")
    if path.is_dir():
        raise error(f"{path}: is a folder, expected {folder_hint}")

    def read(**options):
        with open(path, "rb") as f, warnings.catch_warnings():
            # pandas only warns when it drops values past the header's last name
            warnings.simplefilter("error", pd.errors.ParserWarning)
            # a decimal point in a semicolon table stays text here; numeric_columns reads it
            return pd.read_csv(f, sep=sep, decimal=decimal, skipinitialspace=True, index_col=False,
                               dtype=dict.fromkeys(text_columns, str), **options)

    try:
        with open(path, "rb") as f:
            sep, decimal = csv_dialect(f.readline().decode("utf-8-sig", errors="replace"))
        try:
            return read()
        except pd.errors.ParserWarning:
            width, row = _values_past_header(path, sep)
            if row is not None:
                raise error(f"{path}: row {row} has more values than the header has names") from None
            return read(usecols=range(width))
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise error(f"{path}: not a readable CSV ({str(exc).splitlines()[0]})") from None


def _values_past_header(path: Path, sep: str) -> tuple[int, int | None]:
    """How many names the CSV's header has, and the row number (the header is row 1) of the
    first row with a non-empty value past them (None if there is none)."""
    import csv

    with open(path, encoding="utf-8-sig", errors="replace", newline="") as f:
        rows = csv.reader(f, delimiter=sep, skipinitialspace=True)
        width = len(next(rows))
        return width, next((n for n, row in enumerate(rows, 2) if any(v.strip() for v in row[width:])), None)


def numeric_columns(frame, path: str | Path, error: type[Exception]):
    """The columns of a table as numbers (empty cells become NaN).

    Args:
        frame: the pandas DataFrame (:func:`read_csv_table`).
        path: its file, for messages.
        error: the exception class to raise.

    Returns:
        A DataFrame of floats, the same columns.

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
