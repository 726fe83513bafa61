"""``apple-suction evaluate-detector DATA...``: AP50 / recall of a YOLO model on labelled data."""

from __future__ import annotations

import json
from pathlib import Path

import click

from apple_cli.cli.options import model_options
from apple_cli.detect.train import evaluate_detector, evaluate_on_photo, load_dataset
from apple_cli.detect.yolo import YoloDetector
from apple_cli.fileio import to_jsonable


@click.command("evaluate-detector")
@click.argument("data", nargs=-1, required=True, type=click.Path(exists=True))
@model_options
def command(data, cfg, weights, img_size, conf, class_id):
    """Score a detector: on a YOLO-format folder (images/ + labels/) AP50, recall and precision;
    on a photo with a Supervisely IMAGE.json beside it the recall of its hand-boxed apples and
    the distractors (tennis balls) called apples. One JSON line per input."""
    det = YoloDetector(cfg, weights, class_id, img_size, conf)
    for d in map(Path, data):
        res = evaluate_detector(det, load_dataset(d)) if d.is_dir() else evaluate_on_photo(det, d)
        click.echo(json.dumps(to_jsonable({"data": str(d), **res})))
