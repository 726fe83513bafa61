"""detect (the shipped YOLO model) on other views than the one it was trained on: the table
nearer or further away, other D435 colour and depth modes. Renders the same seeded scenes for
each view, runs `detect` and scores it against the synth truth: the apples found and the false
boxes, the largest share of a cloud's points that lie on the table in truth (`evaluate-detect`'s
`table_share_max`), and the error of each cloud's diameter (`clouds.apple_size`, what
`design-cup` sizes the cup from) against the apple's true one.

    .venv/bin/python benchmarks/detect_views.py [--scenes 6] [--seed 41] [--img 320]

`--img N` fixes the network input (as `detect --img N` does) instead of letting the shipped model
scale it to each view. To compare another version of the toolkit on the same scenes, run this
script with its checkout first on the path:
`PYTHONPATH=/path/to/old/checkout .venv/bin/python benchmarks/detect_views.py`.
"""

import argparse
import csv
import json
import tempfile
from pathlib import Path

import numpy as np

VIEWS = (  # (table distance m, colour mode, depth mode)
    (0.4, "640x480", "640x480"),
    (0.5, "640x480", "640x480"),
    (0.6, "640x480", "640x480"),
    (0.8, "640x480", "640x480"),
    (1.0, "640x480", "640x480"),
    (1.2, "640x480", "640x480"),
    (1.5, "640x480", "640x480"),
    (0.8, "848x480", "848x480"),
    (1.2, "848x480", "848x480"),
    (0.8, "1280x720", "848x480"),
    (0.8, "1920x1080", "1280x720"),
    (0.8, "640x480", "424x240"),
    (1.2, "848x480", "424x240"),
)


def diameter_errors(out: Path) -> list[float]:
    """Each cloud's diameter minus its apple's true one (mm), the apple being the truth box the
    detection overlaps most (IoU >= 0.5; others are left out)."""
    import torch

    from apple_cli.clouds import apple_size
    from apple_cli.detect.yolo import box_iou
    from apple_cli.evaluate import recording_truth
    from apple_cli.ply import read_ply

    cameras = json.loads((out / "camera.json").read_text())["recordings"]
    rows = list(csv.DictReader((out / "detections.csv").open()))
    errors = []
    for name, cam in cameras.items():
        apples = recording_truth(cam["path"]).summary["apples"]
        truth = torch.tensor([a["box"] or [0, 0, 0, 0] for a in apples], dtype=torch.float64)
        for r in rows:
            if r["recording"] != name or not r["cloud"]:
                continue
            box = torch.tensor([[float(r[k]) for k in ("x1", "y1", "x2", "y2")]], dtype=torch.float64)
            iou = box_iou(box, truth)[0]
            j = int(iou.argmax())
            if float(iou[j]) >= 0.5:
                errors.append(apple_size(read_ply(out / r["cloud"]).points)[0] - apples[j]["diameter_mm"])
    return errors


def main():
    from apple_cli.detect.stage import DetectOptions, detect_batch
    from apple_cli.evaluate import evaluate_detections
    from apple_cli.synth import write_scene

    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--seed", type=int, default=41)
    ap.add_argument("--img", type=int, default=None)
    args = ap.parse_args()
    print("| table | colour | depth | apples found | false boxes | table share, max | clouds > 5 % table "
          "| diameter error mm, median | 95th pct of abs | max abs | network input |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for i, (distance, colour, depth) in enumerate(VIEWS):
            rec, out = Path(tmp) / f"v{i}", Path(tmp) / f"v{i}.det"
            for k in range(args.scenes):
                write_scene(rec, k, args.seed, 3, 6, 1, "bag", color_mode=colour, depth_mode=depth,
                            table_distance_m=distance)
            _, failures = detect_batch(sorted(map(str, rec.glob("*.bag"))), out, DetectOptions(img_size=args.img))
            assert not failures, failures
            score = evaluate_detections(out)
            err = np.asarray(diameter_errors(out))
            cams = json.loads((out / "camera.json").read_text())["recordings"].values()
            sizes = sorted({s for c in cams for s in c.get("yolo_input", [])}) or "cfg's"
            print(f"| {distance:.1f} m | {colour} | {depth} | {score['true_positives']} of {score['truth_apples']} "
                  f"| {score['false_positives']} "
                  f"| {score['table_share_max']:.3f} | {score['clouds_over_5pct_table']} of {score['clouds']} "
                  f"| {np.median(err):+.1f} | {np.percentile(np.abs(err), 95):.1f} | {np.abs(err).max():.1f} "
                  f"| {sizes} |", flush=True)


if __name__ == "__main__":
    main()
