"""The root of the toolkit's exceptions.

Each module raises its own subclass (``RecordingError``, ``PlyError``, ...). The CLI turns any
of them into one ``Error: ...`` line and exit status 1; anything else is a bug and keeps its
traceback.
"""


class AppleSuctionError(Exception):
    """Bad input or an impossible request: reported to the user, not a bug."""
