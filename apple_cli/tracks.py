"""Apples followed over the frames of a recording, and one pick per apple.

``detect`` numbers a frame's apples by score, so ``apple`` 0 of one frame need not be ``apple``
0 of the next. :func:`track_apples` links each cloud to the clouds of the same apple in the
recording's other frames by where the apples lie (:class:`AppleTracker`, frame by frame);
:func:`apple_picks` then gives one row per apple, the pick a robot should take and how fast the
apple moves (:func:`apple_velocity`): ``regions`` writes them as ``apples.csv``.
"""

from __future__ import annotations

import numpy as np

from apple_cli.stage_tables import REGIONS_COLUMNS

# an apple is followed to a cloud within this distance of where it is expected: half the width
# of the smallest apples (60 mm), so that touching neighbours do not swap. Where it is expected:
# moved on at its velocity, and where most apples are not there, by the scene's common shift
TRACK_GATE_M = 0.03
TRACK_MAX_GAP = 2  # frames of its recording an apple may go unseen and still be followed
# a scene that moves as one (a belt, a cart) is looked for this far from where it was expected,
# per frame: 4.5 m/s at 30 frames/s, 0.9 m/s at 6; it takes two apples or more to say so
SCENE_SHIFT_MAX_M = 0.15
# an apple's velocity is measured over its latest sightings that lie this close to one line: the
# centres of the rendered belts' apples (benchmarks/belt_chain.py, 0.3-1.5 m/s) lie within 3.95
# mm of theirs; a belt of 0.3 m/s that stops halfway through 8 frames leaves some off by more
VELOCITY_LINE_TOLERANCE_M = 0.004



def _where(row: dict, key: str = "centroid") -> np.ndarray | None:
    """Where a cloud's apple lies, for following it: its centroid (or ``key``: ``"centre"``,
    the sphere's) in the base frame when the row has a camera-to-base transform (a camera on
    the arm moves), else in the camera's."""
    point = row.get(key)
    if point is None:
        return None
    c = np.asarray(point, float)
    if row.get("camera_to_base") is not None:
        m = np.asarray(row["camera_to_base"], float)
        c = m[:3, :3] @ c + m[:3, 3]
    return c


class AppleTracker:
    """Apples followed frame by frame over one recording (or one camera's live frames, for a ROS
    node): :meth:`update` with each frame's cloud centroids gives their apples' numbers.

    Each cloud is matched to an apple seen in the last ``max_gap + 1`` frames by the least total
    distance between the clouds' centroids and where the apples are expected (their last
    centroid, moved on at the velocity of their last two sightings: an apple on a belt keeps
    moving), within ``gate_m`` (Hungarian assignment, as many pairs as can be, then the least
    distance); a cloud left over starts a new apple. Where most apples are not where they were
    expected (the first frames of a belt faster than ``gate_m`` a frame), the common shift, up
    to ``SCENE_SHIFT_MAX_M`` a frame, that matches the most clouds, at least two and more than
    none does, is applied to every apple first (:func:`_matches_allowing_scene_shift`). Where
    two or more are matched, every apple is looked for again moved on by their median departure
    from where they were expected, kept if that matches more, or as many at less distance (a
    belt that stops or starts departs from the expected by its whole step at once). An apple
    seen once, or new, moves at the median velocity of the apples matched in its frame, and so
    does one missed in a frame where two or more were matched (it stops with the belt).
    Apples are numbered from 0 in the order they are first seen; a frame skipped or without
    clouds still counts (``update(..., step)``, or ``update([])`` for it).

    Args:
        gate_m: the farthest an apple is followed from where it is expected.
        max_gap: frames an apple may be missed in and still be followed.
    """

    def __init__(self, gate_m: float = TRACK_GATE_M, max_gap: int = TRACK_MAX_GAP):
        self.gate_m, self.max_gap = gate_m, max_gap
        self.frames = 0  # frames counted so far: those given, and those stepped over (``step``)
        # per apple: its last centroid, the frame it was seen in, its velocity per frame, and
        # whether that velocity was measured (two sightings) or is its frames' (the median of
        # the apples matched there)
        self._last: list[tuple[np.ndarray, int, np.ndarray, bool]] = []

    def update(self, centroids, step: int = 1) -> list[int]:
        """The apples of one frame's clouds.

        Args:
            centroids: (N, 3) the clouds' centroids, metres, in a frame the apples keep still
                in or move steadily in (the base frame for a camera on the arm); N may be 0.
            step: frames since the last update (more than 1 where frames were skipped or
                dropped: the apples have moved on that many steps). Calling with no centroids
                for each such frame is the same.

        Returns:
            Each cloud's apple number, in the order given (new apples numbered in that order).

        Raises:
            ValueError: ``step`` not a whole number of at least 1.
        """
        if int(step) != step or step < 1:
            raise ValueError(f"step must be a whole number of frames, at least 1, got {step!r}")
        rank, last = self.frames + int(step) - 1, self._last
        self.frames = rank + 1
        at = np.asarray(centroids, float).reshape(-1, 3)
        alive = [a for a, (_, seen, _, _) in enumerate(last) if rank - seen <= self.max_gap + 1]
        matched: dict[int, int] = {}
        if alive and len(at):
            steps = np.array([rank - last[a][1] for a in alive], float)
            expected = np.array([last[a][0] for a in alive]) + steps[:, None] * np.array([last[a][2] for a in alive])
            matched = {r: alive[c] for r, c in _matches_allowing_scene_shift(at, expected, steps, self.gate_m)}
        for i, apple in matched.items():
            before, seen, _, _ = last[apple]
            last[apple] = (at[i], rank, (at[i] - before) / (rank - seen), True)
        taken = set(matched.values())
        common = np.median([last[a][2] for a in taken], axis=0) if taken else None
        # the apples missed here move on as the matched ones do (a belt that stops or starts
        # carries them too); those seen once, here or before, as soon as one apple is matched
        for a in alive:
            if a not in taken and common is not None and (len(taken) >= 2 or not last[a][3]):
                last[a] = (last[a][0], last[a][1], common, False)
        for i in range(len(at)):
            if i not in matched:  # a new apple
                matched[i] = len(last)
                last.append((at[i], rank, np.zeros(3) if common is None else common, False))
        return [matched[i] for i in range(len(at))]


def track_apples(rows: list[dict], gate_m: float = TRACK_GATE_M, max_gap: int = TRACK_MAX_GAP) -> list[int | None]:
    """Which apple of its recording each cloud shows: per recording, an :class:`AppleTracker`
    given its frames that hold clouds in frame order, each frame's clouds by detect's apple
    index. Frames are counted in the recording's steps (:func:`frame_steps` of the frames'
    ``stamp_ns``, or of their numbers where a stamp is missing or the stamps do not increase):
    a frame the camera dropped, or one without clouds (nothing detected, a belt between batches),
    still counts, so the apples are expected to have moved on through it.

    Args:
        rows: ``regions`` rows (:func:`~apple_cli.pipeline.regions_row`) with ``centroid`` (the
            cloud's, camera frame, metres; None for an empty cloud) and ``camera_to_base``
            (a 4x4 or None: the centroids are followed in the base frame where it is given).
        gate_m, max_gap: as for :class:`AppleTracker`.

    Returns:
        Per row, its apple's number in its recording; None for a cloud without a source
        recording or frame (a PLY from elsewhere) or without points.
    """
    tracks: list[int | None] = [None] * len(rows)
    where = [_where(row) for row in rows]
    by_recording: dict[str, dict[int, list[int]]] = {}
    for i, row in enumerate(rows):
        if row.get("recording") and row.get("frame") is not None and where[i] is not None:
            by_recording.setdefault(row["recording"], {}).setdefault(int(row["frame"]), []).append(i)
    for frames in by_recording.values():
        tracker = AppleTracker(gate_m, max_gap)
        numbers = sorted(frames)
        stamps = [min((rows[i]["stamp_ns"] for i in frames[f] if rows[i].get("stamp_ns") is not None), default=None)
                  for f in numbers]
        when = stamps if None not in stamps and all(np.diff(stamps) > 0) else numbers
        for frame, step in zip(numbers, frame_steps(when)):
            here = sorted(frames[frame], key=lambda i: (rows[i].get("apple") or 0, i))
            for i, apple in zip(here, tracker.update([where[i] for i in here], step)):
                tracks[i] = apple
    return tracks


def frame_steps(when) -> list[int]:
    """How many of a recording's steps each of its frames with clouds comes after the one before.

    The step is the least difference between consecutive frames (of those at least half the
    median difference, so two frames stamped close together by accident do not shrink it):
    ``detect --every N`` or ``--fuse N`` recordings step by N frames, and a frame the camera
    dropped, or one in which nothing was detected, leaves a difference of two steps.

    Args:
        when: the frames' stamps (or their numbers), increasing.

    Returns:
        Per frame, its step count from the frame before (1 for the first, at least 1 for all).
    """
    gaps = np.diff(np.asarray(when, float))
    if not len(gaps):
        return [1] * len(when)
    unit = gaps[gaps >= 0.5 * np.median(gaps)].min()
    return [1] + [max(1, round(gap / unit)) for gap in gaps]


def _matches(at: np.ndarray, expected: np.ndarray, gate_m: float) -> tuple[list[tuple[int, int]], float]:
    """The clouds ``at`` (N, 3) matched to the apples ``expected`` (M, 3) within ``gate_m``: as
    many pairs as can be, then the least total distance (Hungarian), and that total.

    A pair beyond the gate costs more than any set of pairs within it: left at its distance, it
    entered the sum, and a cloud new to the frame could push a row of still apples along by one
    (the new one at the end of the row pairs with its neighbour, and so on, for about the same
    total as pairing it with an apple gone)."""
    from scipy.optimize import linear_sum_assignment

    cost = np.linalg.norm(at[:, None] - expected[None], axis=2)
    within = cost <= gate_m
    rows, cols = linear_sum_assignment(np.where(within, cost, gate_m * (min(cost.shape) + 1)))
    pairs = [(int(r), int(c)) for r, c in zip(rows, cols) if within[r, c]]
    return pairs, float(sum(cost[r, c] for r, c in pairs))


def _matches_allowing_scene_shift(at: np.ndarray, expected: np.ndarray, steps: np.ndarray,
                                  gate_m: float) -> list[tuple[int, int]]:
    """The matches of clouds to apples (:func:`_matches`) where the scene may have moved as one.

    Each pairing of a cloud with an apple proposes a common velocity (the cloud's offset from
    where the apple was expected, over the frames since it was seen); the proposal that
    matches the most clouds wins, then the least total distance. It is taken only where it
    matches two or more, and more than expecting the apples where they were (so it is looked
    for only where that matched at most half of them); otherwise the apples are looked
    for where they were expected (one apple alone cannot tell a belt from another apple).
    Either way the matches are then refined by the matched apples' median departure
    (:func:`_matches_refined`).

    Args:
        at: the frame's cloud centroids (N, 3).
        expected: where the alive apples are expected (M, 3).
        steps: the frames since each apple was seen (M,).
        gate_m: as for :func:`track_apples`.

    Returns:
        (cloud, apple) index pairs.
    """
    pairs, total = _matches(at, expected, gate_m)
    if 2 * len(pairs) > min(len(at), len(expected)):  # most apples are where they were expected
        return _matches_refined(at, expected, steps, gate_m, pairs, total)[0]
    best = None
    offsets = (at[:, None] - expected[None]) / steps[None, :, None]
    for r, c in zip(*np.nonzero(np.linalg.norm(offsets, axis=2) <= SCENE_SHIFT_MAX_M)):
        moved = expected + steps[:, None] * offsets[r, c]
        shifted, shifted_total = _matches(at, moved, gate_m)
        if best is None or (len(shifted), -shifted_total) > (len(best[1]), -best[2]):
            best = (moved, shifted, shifted_total)
    if best is None or len(best[1]) < 2 or len(best[1]) <= len(pairs):
        return pairs
    moved, shifted, shifted_total = best
    return _matches_refined(at, moved, steps, gate_m, shifted, shifted_total)[0]


def _matches_refined(at: np.ndarray, expected: np.ndarray, steps: np.ndarray, gate_m: float,
                     pairs: list[tuple[int, int]], total: float) -> tuple[list[tuple[int, int]], float]:
    """``pairs`` (with their ``total`` distance), or the matches once every apple is expected
    to have moved as the matched ones did (the median of their departures from where they were
    expected, per frame), where those match more clouds, or as many at less distance. A belt
    that stops or starts departs by its whole step at once, more than the noise of one apple's
    velocity leaves room for within the gate; two matched apples at least say so."""
    if len(pairs) < 2:
        return pairs, total
    shift = np.median([(at[r] - expected[c]) / steps[c] for r, c in pairs], axis=0)
    moved, moved_total = _matches(at, expected + steps[:, None] * shift, gate_m)
    if (len(moved), -moved_total) > (len(pairs), -total):
        return moved, moved_total
    return pairs, total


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
        between frames. ``vx, vy, vz`` and ``base_vx, base_vy, base_vz`` are the apple's
        velocity (:func:`apple_velocity`) in the camera and the base frame.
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
        velocity = apple_velocity(members)
        out.append({**{c: best.get(c) for c in REGIONS_COLUMNS}, "recording": best.get("recording"),
                    "track": key[2] if key[1] == 0 else None, "frames_seen": len(members),
                    "first_frame": min(frames) if frames else None, "last_frame": max(frames) if frames else None,
                    "pick_spread_mm": spread, **dict(zip(("vx", "vy", "vz"), velocity["camera"])),
                    **dict(zip(("base_vx", "base_vy", "base_vz"), velocity["base"]))})
    return out


def apple_velocity(members: list[dict]) -> dict[str, list]:
    """An apple's velocity over its clouds: the least-squares line of its centre (``centre``,
    the sphere through each cloud's points, which moves with the apple; ``centroid`` for a
    ``pick.json`` from before 0.2.14) against the frames' ``stamp_ns``, in metres a second,
    over its latest sightings that lie on one line (:func:`steady_since`: after a belt stopped
    or started, its speed since).

    Args:
        members: the apple's ``regions`` rows, with ``centre`` (or ``centroid``), ``stamp_ns``
            and ``camera_to_base``.

    Returns:
        ``{"camera": [vx, vy, vz], "base": [vx, vy, vz]}``: in the camera frame, and in the
        base frame where every cloud has a camera-to-base transform; ``[None] * 3`` where it
        cannot be said (fewer than two clouds with a centre at distinct stamps).
    """
    unknown = [None] * 3
    key = "centre" if all(m.get("centre") is not None for m in members) else "centroid"
    seen = sorted((m for m in members if m.get(key) is not None and m.get("stamp_ns") is not None),
                  key=lambda m: m["stamp_ns"])
    stamps = np.array([m["stamp_ns"] for m in seen], float) * 1e-9
    if len(seen) < 2 or np.ptp(stamps) <= 0:
        return {"camera": unknown, "base": unknown}
    followed = np.array([_where(m, key) for m in seen])  # in the base frame where a row has one
    first = steady_since(stamps, followed)
    camera = _slope(stamps[first:], np.array([m[key] for m in seen[first:]], float))
    in_base = all(m.get("camera_to_base") is not None for m in seen)
    return {"camera": [float(v) for v in camera],
            "base": [float(v) for v in _slope(stamps[first:], followed[first:])] if in_base else unknown}


def _slope(stamps: np.ndarray, where: np.ndarray) -> np.ndarray:
    """The least-squares velocity (3,) of positions ``where`` (N, 3) against ``stamps`` (N,),
    which are not all equal."""
    t = stamps - stamps.mean()
    return t @ (where - where.mean(axis=0)) / float(t @ t)


def steady_since(stamps: np.ndarray, where: np.ndarray, tolerance_m: float = VELOCITY_LINE_TOLERANCE_M) -> int:
    """Where the latest run of an apple's sightings that moved at one velocity begins: the
    earliest sighting from which a least-squares line through the positions against the stamps
    misses none of them by more than ``tolerance_m`` (a belt that stopped or started in the
    recording moves at its latest speed since then). The run takes three sightings at least
    (two always lie on a line); where none does, every sighting counts, so that one stray
    position in the latest frame (a cloud cut short by a neighbour) is averaged with the rest
    rather than taken for a change of speed.

    Args:
        stamps: the sightings' times (s), increasing.
        where: their positions (N, 3), metres.
        tolerance_m: the farthest a sighting may lie from the line.

    Returns:
        The index of that sighting; 0 where no such run of three or more holds.
    """
    for first in range(len(stamps) - 2):
        t, at = stamps[first:], where[first:]
        line = at.mean(axis=0) + np.outer(t - t.mean(), _slope(t, at))
        if np.linalg.norm(at - line, axis=1).max() <= tolerance_m:
            return first
    return 0


def _pick_where(row: dict) -> np.ndarray:
    """A row's pick position in the frame :func:`_where` follows apples in."""
    if row.get("base_x") is not None and row.get("camera_to_base") is not None:
        return np.array([row["base_x"], row["base_y"], row["base_z"]], float)
    return np.array([row["x"], row["y"], row["z"]], float)
