"""YOLO inference time per 640x480 frame (letterbox, forward, decode, NMS), tiny and full
YOLOv3 with random weights, on this machine's CPU threads.

    .venv/bin/python benchmarks/bench_yolo.py [--img 416]
"""

import argparse
import time

import numpy as np
import torch

from apple_cli.detect.yolo import WEIGHTS_DIR, YoloDetector


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--img", type=int, default=416)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    frame = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, input {args.img}")
    for cfg in ("yolov3-tiny.cfg", "yolov3.cfg"):
        torch.manual_seed(0)
        det = YoloDetector(WEIGHTS_DIR / cfg, None, img_size=args.img, conf=0.25, random_weights=True)
        det.model.eval()
        det.detect([frame])
        times = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            det.detect([frame])
            times.append(time.perf_counter() - t)
        print(f"{cfg:18s} {1000 * min(times):8.1f} ms/frame (best of {args.repeat}), "
              f"{1000 * np.median(times):8.1f} median")


if __name__ == "__main__":
    main()
