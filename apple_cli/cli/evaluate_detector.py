"""``apple-suction evaluate-detector DATA...``: AP50 / recall of a YOLO model on labelled data."""

from __future__ import annotations

import json
from pathlib import Path

import click

from apple_cli.detect.train import evaluate_detector, evaluate_on_photo, load_dataset
from apple_cli.detect.yolo import YoloDetector
from apple_cli.fileio import to_jsonable


@click.command("evaluate-detector")
@click.argument("data", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--cfg", type=click.Path(dir_okay=False), default=None, help="Darknet cfg (default: shipped apple model).")
@click.option("--weights", type=click.Path(dir_okay=False), default=None, help=".weights or .safetensors.")
@click.option("--img", "img_size", type=click.IntRange(min=32), default=None, help="Input size (x32).")
@click.option("--conf", default=0.25, show_default=True, type=click.FloatRange(0, 1))
@click.option("--class-id", type=click.IntRange(min=0), default=None)
def command(data, cfg, weights, img_size, conf, class_id):
    """Score a detector: on a YOLO-format folder (images/ + labels/) AP50, recall and precision;
    on a photo with a Supervisely IMAGE.json beside it the recall of its hand-boxed apples and
    the distractors (tennis balls) called apples. One JSON line per input."""
    det = YoloDetector(cfg, weights, class_id, img_size, conf)
    for d in map(Path, data):
        res = evaluate_detector(det, load_dataset(d)) if d.is_dir() else evaluate_on_photo(det, d)
        click.echo(json.dumps(to_jsonable({"data": str(d), **res})))
