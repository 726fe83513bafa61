"""Apples followed over the frames of a recording, and one pick per apple.

``detect`` numbers a frame's apples by score, so ``apple`` 0 of one frame need not be ``apple``
0 of the next. :func:`track_apples` links each cloud to the clouds of the same apple in the
recording's other frames by where the apples lie; :func:`apple_picks` then gives one row per
apple, the pick a robot should take: ``regions`` writes them as ``apples.csv``.
"""

from __future__ import annotations

import numpy as np

from apple_cli.stage_tables import REGIONS_COLUMNS

# an apple is followed to a cloud within this distance of where it is expected: half the width
# of the smallest apples (60 mm), so that touching neighbours do not swap. Its first step is
# expected nowhere but where it was, so a belt may move it at most this far between the first
# two frames read (0.9 m/s at 30 frames/s); later steps keep its velocity
TRACK_GATE_M = 0.03
TRACK_MAX_GAP = 2  # frames of its recording an apple may go unseen and still be followed



def _where(row: dict) -> np.ndarray | None:
    """Where a cloud's apple lies, for following it: its centroid in the base frame when the
    row has a camera-to-base transform (a camera on the arm moves), else in the camera's."""
    centroid = row.get("centroid")
    if centroid is None:
        return None
    c = np.asarray(centroid, float)
    if row.get("camera_to_base") is not None:
        m = np.asarray(row["camera_to_base"], float)
        c = m[:3, :3] @ c + m[:3, 3]
    return c


def track_apples(rows: list[dict], gate_m: float = TRACK_GATE_M, max_gap: int = TRACK_MAX_GAP) -> list[int | None]:
    """Which apple of its recording each cloud shows.

    Per recording, frame by frame (in frame order), each cloud is matched to an apple seen in
    the last ``max_gap + 1`` frames of the recording that held clouds, by the least total
    distance between the clouds' centroids and where the apples are expected (their last
    centroid, moved on at the velocity of their last two sightings: an apple on a belt keeps
    moving), within ``gate_m`` (Hungarian assignment); a cloud left over starts a new apple.
    Apples are numbered from 0 in the order they are first seen (by frame, then by detect's
    apple index).

    Args:
        rows: ``regions`` rows (:func:`~apple_cli.pipeline.regions_row`) with ``centroid`` (the
            cloud's, camera frame, metres; None for an empty cloud) and ``camera_to_base``
            (a 4x4 or None).
        gate_m: the farthest an apple is followed between two of its frames.
        max_gap: frames an apple may be missed in and still be followed.

    Returns:
        Per row, its apple's number in its recording; None for a cloud without a source
        recording or frame (a PLY from elsewhere) or without points.
    """
    from scipy.optimize import linear_sum_assignment

    tracks: list[int | None] = [None] * len(rows)
    where = [_where(row) for row in rows]
    by_recording: dict[str, dict[int, list[int]]] = {}
    for i, row in enumerate(rows):
        if row.get("recording") and row.get("frame") is not None and where[i] is not None:
            by_recording.setdefault(row["recording"], {}).setdefault(int(row["frame"]), []).append(i)
    for frames in by_recording.values():
        # per apple: its last centroid, the rank of that frame, and its velocity per frame (an
        # apple on a belt is looked for where it will have moved to)
        last: list[tuple[np.ndarray, int, np.ndarray]] = []
        for rank, frame in enumerate(sorted(frames)):
            here = sorted(frames[frame], key=lambda i: (rows[i].get("apple") or 0, i))
            alive = [a for a, (_, seen, _) in enumerate(last) if rank - seen <= max_gap + 1]
            matched: dict[int, int] = {}
            if alive:
                expected = np.array([last[a][0] + (rank - last[a][1]) * last[a][2] for a in alive])
                cost = np.linalg.norm(np.array([where[i] for i in here])[:, None] - expected[None], axis=2)
                for r, c in zip(*linear_sum_assignment(cost)):
                    if cost[r, c] <= gate_m:
                        matched[here[r]] = alive[c]
            for i in here:
                at, apple = where[i], matched.get(i)
                if apple is None:  # a new apple
                    apple, velocity = len(last), np.zeros(3)
                    last.append(None)
                else:
                    before, seen, _ = last[apple]
                    velocity = (at - before) / (rank - seen)
                last[apple] = (at, rank, velocity)
                tracks[i] = apple
    return tracks


def _preference(row: dict) -> tuple:
    """The order in which an apple's picks are taken: a pick first, then one with its full
    clearance, then one whose tool path is not blocked, then the latest frame (the scene as the
    robot will find it, on a moving belt too)."""
    return (row.get("status") == "ok", row.get("full_clearance") == 1, row.get("corridor_clear") != 0,
            row.get("frame") or 0)


def apple_picks(rows: list[dict], tracks: list[int | None]) -> list[dict]:
    """One row per apple: the regions row of its pick (:func:`_preference`), with how the apple
    was seen.

    Args:
        rows: ``regions`` rows, as for :func:`track_apples`.
        tracks: :func:`track_apples` of ``rows``.

    Returns:
        ``APPLES_COLUMNS`` dicts, by recording (in the rows' order) and apple number; a cloud
        without an apple number is an apple of its own (``track`` None). ``pick_spread_mm`` is
        the median distance from the chosen pick to the apple's other picks (in the frame the
        apples were followed in; None with fewer than two picks): how far the seat moved
        between frames.
    """
    order = {name: k for k, name in enumerate(dict.fromkeys(row.get("recording") or "" for row in rows))}
    # (the recording's place, 0 and the apple's number) or, for a cloud not followed, (its
    # recording's place, 1 and its row): the order the apples are listed in
    apples: dict[tuple[int, int, int], list[int]] = {}
    for i, (row, track) in enumerate(zip(rows, tracks)):
        place = order[row.get("recording") or ""]
        apples.setdefault((place, 0, track) if track is not None else (place, 1, i), []).append(i)
    out = []
    for key in sorted(apples):
        members = [rows[i] for i in apples[key]]
        best = max(members, key=_preference)
        spread = None
        picks = [m for m in members if m.get("status") == "ok" and m is not best]
        if best.get("status") == "ok" and picks:
            at = _pick_where(best)
            spread = float(np.median([np.linalg.norm(_pick_where(m) - at) for m in picks])) * 1000.0
        frames = [m.get("frame") for m in members if m.get("frame") is not None]
        out.append({**{c: best.get(c) for c in REGIONS_COLUMNS}, "recording": best.get("recording"),
                    "track": key[2] if key[1] == 0 else None, "frames_seen": len(members),
                    "first_frame": min(frames) if frames else None, "last_frame": max(frames) if frames else None,
                    "pick_spread_mm": spread})
    return out


def _pick_where(row: dict) -> np.ndarray:
    """A row's pick position in the frame :func:`_where` follows apples in."""
    if row.get("base_x") is not None and row.get("camera_to_base") is not None:
        return np.array([row["base_x"], row["base_y"], row["base_z"]], float)
    return np.array([row["x"], row["y"], row["z"]], float)
