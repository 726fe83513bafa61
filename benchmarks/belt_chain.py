"""Apples riding a belt through the whole chain: synth scenes rendered frame by frame with every
apple moved along the table, then ``detect --detector color`` and ``regions``; printed per belt
speed: how many rows apples.csv has against the apples rendered, how many frames each was seen
in, and its velocity against the belt's (along the belt, as a ratio; and the error, mm/s), by
each cloud's centre (what apples.csv gives) and by its centroid.

    .venv/bin/python benchmarks/belt_chain.py /tmp/belt [--speeds-mm-s 300,900,1500] [--seeds 11,12,13,14,15,16]
        [--dropped 3] [--belt steady|stops|starts]

Each recording: :func:`apple_cli.synth.scene.write_belt_recording`, 8 frames at 30 frames/s with
the D435 noise of ``synth``, as a realsense2_camera rosbag2 (``OUT/SPEED/belt_SEED``);
``--dropped`` leaves those frames out (comma-separated), as a camera that drops them; ``--belt
stops`` stands the belt still from frame 4 on and ``--belt starts`` holds it still until then
(then each apple's velocity is scored against the belt's over the apple's last step seen: what
the robot finds after its last frame).
"""

import argparse
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np

from apple_cli.pipeline import cloud_stem, read_pick, regions_row
from apple_cli.synth.scene import BELT_TRAVEL, write_belt_recording
from apple_cli.tracks import apple_velocity


def cli(*args):
    subprocess.run([sys.executable, "-m", "apple_cli", *map(str, args)], check=True, capture_output=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--speeds-mm-s", default="300,900,1500")
    parser.add_argument("--seeds", default="11,12,13,14,15,16")
    parser.add_argument("--dropped", default="", help="frames the camera drops, e.g. 3")
    parser.add_argument("--belt", choices=sorted(BELT_TRAVEL), default="steady")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    dropped = tuple(int(f) for f in args.dropped.split(",") if f)
    travel = BELT_TRAVEL[args.belt]
    for speed in (float(s) for s in args.speeds_mm_s.split(",")):
        d = args.out / f"{speed:g}"
        truth = {f"belt_{s}": write_belt_recording(d / f"belt_{s}", s, speed / 1000.0, dropped=dropped, belt=args.belt)
                 for s in seeds}
        cli("detect", *sorted(d.glob("belt_*")), "-o", d / "det", "--detector", "color")
        cli("regions", d / "det", "-o", d / "reg")
        apples = list(csv.DictReader(open(d / "reg" / "apples.csv")))
        # each apple's clouds as regions saw them (pick.json keeps the centroid beside the centre)
        members: dict[tuple[str, str], list[dict]] = {}
        for c in csv.DictReader(open(d / "reg" / "regions.csv")):
            row = regions_row(read_pick(d / "reg" / f"{cloud_stem(Path(c['cloud']))}.pick.json"))
            members.setdefault((c["recording"], c["track"]), []).append({**row, "centre": None})
        scores = {"centre": [], "centroid": []}
        for a in apples:
            v_belt, _ = truth[a["recording"]]
            last = int(a["last_frame"])  # the belt's velocity over the apple's last step seen
            v_true = v_belt * (travel(last) - travel(last - 1) if last > 0 else 1)
            by = {"centre": np.array([float(a[k]) for k in ("vx", "vy", "vz")]),
                  "centroid": np.array(apple_velocity(members[a["recording"], a["track"]])["camera"], float)}
            for name, v in by.items():
                scores[name].append((v @ v_belt / (v_belt @ v_belt), np.linalg.norm(v - v_true) * 1000.0))
        rendered = sum(n for _, n in truth.values())
        seen = sorted(int(a["frames_seen"]) for a in apples)
        print(f"belt {speed:g} mm/s: {len(apples)} apples in apples.csv of {rendered} rendered, seen in "
              f"{seen[0]}-{seen[-1]} frames (median {np.median(seen):g})")
        for name, s in scores.items():
            s = np.array(s)
            ratio = (f"{np.median(s[:, 0]):.3f} of the belt's speed ({s[:, 0].min():.3f} to {s[:, 0].max():.3f}), "
                     if args.belt == "steady" else "")
            print(f"  by the {name}: {ratio}off by {np.median(s[:, 1]):.0f} mm/s (median; {s[:, 1].max():.0f} at most)")


if __name__ == "__main__":
    main()
