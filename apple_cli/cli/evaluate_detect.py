"""``apple-suction evaluate-detect OUT...``: score detect outputs against synth ground truth."""

from __future__ import annotations

import json

import click

from apple_cli.cli.options import FiniteFloatRange
from apple_cli.evaluate import evaluate_detections


@click.command("evaluate-detect", short_help="Score a detect output against synth truth.")
@click.argument("outputs", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False))
@click.option("--iou", default=0.5, show_default=True, type=FiniteFloatRange(0, 1, min_open=True),
              help="Box IoU for a match.")
def command(outputs, iou):
    """Recall, precision, mask IoU, centroid error and table share of each detect OUT folder
    (its recordings must be synth scenes with their .truth folders); one JSON line each."""
    for out in outputs:
        click.echo(json.dumps({"output": out, **evaluate_detections(out, iou)}))
