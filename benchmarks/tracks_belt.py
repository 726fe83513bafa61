"""How often apples.csv follows the apples of a simulated belt right: per belt speed, the draws in
which an apple is split over two track numbers or two apples share one.

Each draw: 3-6 apples in a row 75-110 mm apart (up to 20 mm off the row's line), riding the belt
along x for 8 frames, their centroids 2 mm off at random, numbered by detect in a random order
each frame; one apple is picked off after a random frame, and a new one comes into view 90 mm
behind the row. ``--miss`` drops that fraction of the detections, ``--empty-frames K`` every
detection of K of frames 1-6 (chosen at random: a frame in which nothing was detected).
``--belt stops`` stands the belt still after frame 4, ``--belt starts`` holds it still until
frame 4 (an indexing conveyor), instead of a steady belt. ``--renumber`` numbers the frames
that hold detections one after another, so the empty frames show only in ``stamp_ns`` (30
frames/s), as frames the camera dropped do in a recording.

    .venv/bin/python benchmarks/tracks_belt.py [--draws 1000] [--miss 0.05] [--empty-frames 1]
        [--renumber] [--belt steady|stops|starts] [--tracks OLD/tracks.py]

``--tracks`` scores the ``track_apples`` of another ``tracks.py`` (e.g. one from ``git show``)
beside the shipped one.
"""

import argparse

import numpy as np

from apple_cli.synth.scene import BELT_CHANGE_FRAME, BELT_TRAVEL
from apple_cli.tracks import track_apples
from other_tracks import shipped_and_other

SPEEDS_M = (0.0, 0.02, 0.035, 0.05, 0.07, 0.1, 0.14)  # per frame read
FRAME_NS = 33_333_333


def belt_draw(rng, speed_m: float, miss: float, empty_frames: int = 0, belt: str = "steady"):
    """One simulated recording: regions rows as track_apples reads them, and each row's apple."""
    n = int(rng.integers(3, 7))
    xs = np.cumsum(rng.uniform(0.075, 0.11, n))
    xs -= xs.mean()
    ys = rng.uniform(-0.02, 0.02, n)
    picked, picked_after, arrives = rng.integers(n), rng.integers(2, 6), rng.integers(1, 6)
    rows, truth = [], []
    empty = set(rng.choice(np.arange(1, 7), empty_frames, replace=False)) if empty_frames else set()
    for frame in range(8):
        travel = speed_m * BELT_TRAVEL[belt](frame)
        here = [(k, [xs[k] + travel, ys[k], 0.75]) for k in range(n)
                if not (k == picked and frame > picked_after)]
        if frame >= arrives:
            here.append((n, [xs[0] - 0.09 + travel, 0.0, 0.75]))
        here = [h for h in here if rng.random() >= miss and frame not in empty]
        for index, j in enumerate(rng.permutation(len(here))):
            k, centroid = here[j]
            rows.append({"recording": "belt", "frame": frame, "apple": index, "camera_to_base": None,
                         "stamp_ns": 1000 + frame * FRAME_NS,
                         "centroid": list(np.add(centroid, rng.normal(0, 0.002, 3)))})
            truth.append(k)
    return rows, truth


def followed(tracks, truth) -> bool:
    """Whether every apple kept one number and no number went to two apples."""
    pairs = set(zip(truth, tracks))
    return len(pairs) == len(set(truth)) == len({t for _, t in pairs})


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--draws", type=int, default=1000)
    parser.add_argument("--miss", type=float, default=0.0)
    parser.add_argument("--empty-frames", type=int, default=0, choices=range(7),
                        help="frames of 1-6 in which nothing is detected, per draw")
    parser.add_argument("--renumber", action="store_true",
                        help="number the frames with detections one after another (gaps in the stamps alone)")
    parser.add_argument("--belt", choices=sorted(BELT_TRAVEL), default="steady",
                        help=f"a steady belt, or one that stops after (starts at) frame {BELT_CHANGE_FRAME}")
    parser.add_argument("--tracks", default=None, help="another tracks.py to score beside the shipped one")
    args = parser.parse_args()
    trackers = shipped_and_other("track_apples", track_apples, args.tracks)
    for speed in SPEEDS_M:
        rng = np.random.default_rng(7)
        failed = dict.fromkeys(trackers, 0)
        for _ in range(args.draws):
            rows, truth = belt_draw(rng, speed, args.miss, args.empty_frames, args.belt)
            if args.renumber:
                number = {frame: k for k, frame in enumerate(sorted({r["frame"] for r in rows}))}
                rows = [{**r, "frame": number[r["frame"]]} for r in rows]
            for name, track in trackers.items():
                failed[name] += not followed(track(rows), truth)
        said = ", ".join(f"{name} {n}" for name, n in failed.items())
        empty = f", {args.empty_frames} frame(s) empty" if args.empty_frames else ""
        empty += " (renumbered)" if args.renumber else ""
        belt = "" if args.belt == "steady" else f" ({args.belt} at frame {BELT_CHANGE_FRAME})"
        print(f"belt {speed * 1000:5.0f} mm a frame{belt}, {args.miss:.0%} missed{empty}: draws failed of "
              f"{args.draws}: {said}")


if __name__ == "__main__":
    main()
