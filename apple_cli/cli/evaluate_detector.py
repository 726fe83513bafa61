"""``apple-suction evaluate-detector DATA...``: AP50 / recall of a YOLO model on labelled data."""

from __future__ import annotations

import json
from pathlib import Path

import click

from apple_cli.cli.options import label_class_option, model_options, warn
from apple_cli.detect.train import evaluate_detector, evaluate_on_photo, load_dataset
from apple_cli.detect.yolo import YoloDetector
from apple_cli.fileio import to_jsonable


@click.command("evaluate-detector", short_help="Score a detector on a YOLO folder or a photo.")
@click.argument("data", nargs=-1, required=True, type=click.Path(exists=True))
@model_options
@label_class_option
def command(data, cfg, weights, img_size, conf, class_id, label_class):
    """Score a detector: on a YOLO-format folder (images/ + labels/) AP50, recall and precision;
    on a photo with a Supervisely IMAGE.json beside it (given as the photo or its annotation)
    the recall of its hand-boxed apples and the distractors (tennis balls) called apples. One
    JSON line per input."""
    det = YoloDetector(cfg, weights, class_id, img_size, conf)
    photos = [d for d in data if not Path(d).is_dir()]
    if label_class and photos:
        raise click.UsageError(f"--label-class is for YOLO label folders; {photos[0]} is a photo (its Supervisely "
                               "classes are read by name)")
    for d in map(Path, data):
        if d.is_dir():
            notes: list[str] = []
            res = evaluate_detector(det, load_dataset(d, label_class or None, notes))
            for note in notes:
                warn(note)
        else:
            res = evaluate_on_photo(det, d)
        click.echo(json.dumps(to_jsonable({"data": str(d), **res})))
