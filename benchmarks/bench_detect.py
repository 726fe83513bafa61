"""detect throughput on synth recordings (bag decode, registration, masks, clouds and PLY writes
included) for the colour and the YOLO path, and peak memory of a long recording against a short
one (each run in its own process). The streams are 640x480 unless another D435 mode is named.

    .venv/bin/python benchmarks/bench_detect.py [--frames 300] [--color-size 1280x720 --depth-size 848x480]
"""

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CODE = """
import sys, time, resource
from apple_cli.batch import keep_heap_warm
from apple_cli.detect.stage import DetectOptions, detect_batch
keep_heap_warm()  # as the CLI does
t = time.perf_counter()
results, failures = detect_batch([sys.argv[1]], sys.argv[2], DetectOptions(detector=sys.argv[3], stop=int(sys.argv[4])))
assert not failures, failures
dt = time.perf_counter() - t
print(dt, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)  # (YOLO: model loading included)
"""


def detect_in_process(rec, out, detector, frames=10**9):
    res = subprocess.run([sys.executable, "-c", CODE, str(rec), str(out), detector, str(frames)], check=True,
                         capture_output=True, text=True)
    dt, rss = res.stdout.split()
    return float(dt), int(rss)


def main():
    from apple_cli.synth import write_scene
    from apple_cli.synth.scene import COLOR_MODES, DEPTH_MODES

    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--color-size", choices=COLOR_MODES, default=COLOR_MODES[0])
    ap.add_argument("--depth-size", choices=DEPTH_MODES, default=DEPTH_MODES[0])
    args = ap.parse_args()
    modes = {"color_mode": args.color_size, "depth_mode": args.depth_size}

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        write_scene(tmp / "long", 0, 42, 4, 4, args.frames, "bag", **modes)
        write_scene(tmp / "short", 0, 42, 4, 4, 10, "bag", **modes)
        print(f"synth: {args.frames}- and 10-frame recordings in {time.perf_counter() - t:.0f} s "
              f"(colour {args.color_size}, depth {args.depth_size})")
        for det in ("color", "yolo"):
            n = args.frames if det == "color" else min(args.frames, 60)
            dt, rss = detect_in_process(tmp / "long" / "scene_0000.bag", tmp / f"out_{det}", det, n)
            print(f"{det:5s}: {n / dt:6.1f} frames/s ({n} frames, 4 apples each, {dt:.1f} s)")
        _, rss_long = detect_in_process(tmp / "long" / "scene_0000.bag", tmp / "m1", "color")
        _, rss_short = detect_in_process(tmp / "short" / "scene_0000.bag", tmp / "m2", "color")
        print(f"peak memory: {args.frames} frames {rss_long / 1024:.0f} MiB, 10 frames {rss_short / 1024:.0f} MiB, "
              f"ratio {rss_long / rss_short:.2f} (target <= 1.2)")


if __name__ == "__main__":
    main()
