"""Another version's ``apple_cli/tracks.py`` (e.g. one from ``git show v:apple_cli/tracks.py``), for the
benchmarks that score it beside the shipped one (``--tracks FILE``)."""

import importlib.util


def shipped_and_other(name: str, shipped, path: str | None) -> dict:
    """``{"shipped": shipped}``, and where ``path`` is given, ``{path: that file's function called name}``."""
    functions = {"shipped": shipped}
    if path:
        spec = importlib.util.spec_from_file_location("other_tracks", path)
        other = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(other)
        functions[path] = getattr(other, name)
    return functions
