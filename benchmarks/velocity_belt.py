"""How far apples.csv's velocity is from the speed the robot will find, on a simulated belt that
runs steadily, stops or starts: per belt speed, the error of ``vx`` (mm/s, median and most) over
500 draws of one apple's centres.

Each draw: 8 frames at 30 frames/s; the belt moves the apple along x at the speed throughout
(``steady``), until frame 4 (``stops``: it then stands, and the robot finds it still) or from
frame 4 on (``starts``); the centres 0.5 mm off at random in x and y and 1 mm along z (the
centres of ``synth``'s still 9-frame scenes scatter by 0.3-0.8 mm).

    .venv/bin/python benchmarks/velocity_belt.py [--tracks OLD/tracks.py]

``--tracks`` scores the ``apple_velocity`` of another ``tracks.py`` beside the shipped one.
"""

import argparse

import numpy as np

from apple_cli.synth.scene import BELT_TRAVEL
from apple_cli.tracks import apple_velocity
from other_tracks import shipped_and_other

PERIOD_S = 1 / 30


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tracks", default=None, help="another tracks.py to score beside the shipped one")
    args = parser.parse_args()
    velocities = shipped_and_other("apple_velocity", apple_velocity, args.tracks)
    for name, travel in BELT_TRAVEL.items():
        for speed in (0.1, 0.3, 0.9, 1.5):
            rng = np.random.default_rng(0)
            errors = {k: [] for k in velocities}
            final = 0.0 if name == "stops" else speed
            for _ in range(500):
                rows = [{"centre": [speed * PERIOD_S * travel(f) + rng.normal(0, 0.0005), rng.normal(0, 0.0005),
                                    0.75 + rng.normal(0, 0.001)],
                         "stamp_ns": int(f * PERIOD_S * 1e9), "camera_to_base": None} for f in range(8)]
                for k, velocity in velocities.items():
                    errors[k].append(abs(velocity(rows)["camera"][0] - final) * 1000.0)
            said = ", ".join(f"{k} {np.median(e):.1f} ({np.max(e):.1f} at most)" for k, e in errors.items())
            print(f"belt {name:6s} {speed:.1f} m/s: vx off by, mm/s (median): {said}")


if __name__ == "__main__":
    main()
