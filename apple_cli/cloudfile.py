"""Point-cloud files by their suffix: PLY (:mod:`apple_cli.ply`) or PCD (:mod:`apple_cli.pcd`).

Kept apart from the regions stage so that ``info`` on a cloud loads only the readers.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from apple_cli.camera import usable_points
from apple_cli.inputkind import CLOUD_SUFFIXES, file_kind_note
from apple_cli.ply import PlyError, PointCloud, read_ply


def read_cloud(path: str | os.PathLike) -> PointCloud:
    """A PLY or PCD cloud by its suffix (anything else is read as PLY, which says so, unless
    its suffix names another kind of input: a recording, an image, a table).

    Args:
        path: the file.

    Returns:
        :class:`~apple_cli.ply.PointCloud`: points in metres as written, colours and other
        per-point properties where the file has them.

    Raises:
        PlyError: an unreadable cloud (:class:`~apple_cli.pcd.PcdError` for a PCD), or another
            kind of input.
    """
    if (note := file_kind_note(path, "not a cloud", CLOUD_SUFFIXES)) is not None:
        raise PlyError(f"{path}: {note}")
    if Path(path).suffix.lower() == ".pcd":
        from apple_cli.pcd import read_pcd

        return read_pcd(path)
    return read_ply(path)


def cloud_summary(path: str | os.PathLike) -> dict:
    """What ``info`` says of a PLY or PCD cloud: its points, how many are finite and how many
    of those usable (within ``MAX_COORD_M``: :func:`~apple_cli.camera.usable_points`), the
    usable ones' extent and median range (metres in the camera frame), colours, other per-point
    properties and, for a cloud ``detect`` cut, its ``source`` (recording, frame, apple,
    stamp_ns; else None).

    Args:
        path: the cloud file.

    Returns:
        A dict (what ``info --json`` prints for a cloud).

    Raises:
        PlyError: an unreadable cloud.
    """
    cloud = read_cloud(path)
    pts = cloud.points
    usable = usable_points(pts)
    kept = pts[usable]
    return {"path": str(path), "format": Path(path).suffix.lower().lstrip("."), "points": len(pts),
            "finite_points": int(np.isfinite(pts).all(axis=1).sum()), "usable_points": int(usable.sum()),
            "colors": cloud.colors is not None,
            "properties": sorted(cloud.extra or {}),
            "min_m": kept.min(axis=0) if len(kept) else None, "max_m": kept.max(axis=0) if len(kept) else None,
            "median_range_m": float(np.median(np.linalg.norm(kept, axis=1))) if len(kept) else None,
            "source": cloud.source}
