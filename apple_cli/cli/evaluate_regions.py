"""``apple-suction evaluate-regions REC...``: score suction labels and picks on synth truth."""

from __future__ import annotations

import json

import click

from apple_cli.cli.options import cup_options, margin_options, pick_margin_option, tool_options, without_truth_folders
from apple_cli.evaluate import evaluate_regions, write_oracle_clouds
from apple_cli.fileio import to_jsonable


@click.command("evaluate-regions", short_help="Score labels and picks against synth truth.")
@click.argument("recordings", nargs=-1, required=True, type=click.Path(exists=True), callback=without_truth_folders)
@cup_options
@click.option("--method", "methods", multiple=True, default=("paper", "robust"), show_default=True,
              type=click.Choice(["robust", "paper"]), help="Methods to score (repeatable).")
@margin_options
@pick_margin_option
@click.option("--write-clouds", type=click.Path(file_okay=False), default=None,
              help="Also write the truth-cut apple clouds (PLY) of each recording's first frame here, "
                   "named as detect names its clouds.")
@click.option("--fuse", default=1, show_default=True, type=click.IntRange(min=1),
              help="Fuse this many frames (per-pixel median depth, as detect --fuse) before scoring.")
@click.option("--noise-free-points", is_flag=True,
              help="Score on the truth's own noise-free visible points instead of the depth frame: "
                   "the ceiling a perfect depth sensor would give (the camera still sees one side).")
@click.option("--groups", default=1, show_default=True, type=click.IntRange(min=1),
              help="Score this many consecutive groups of --fuse frames and report how far each "
                   "apple's pick moves between them (pick_jitter_mm_*).")
@tool_options
def command(recordings, cup_curvature_mm, cup_diameter_mm, methods, confidence, noise_floor, pick_margin_mm,
            write_clouds, fuse, noise_free_points, groups, tool_diameter_mm, tool_length_mm):
    """Score region selection on synth recordings (clouds cut with the truth masks): TPR, TNR,
    balanced accuracy, radius error and valid-pick rate, as JSON lines."""
    if write_clouds:
        write_oracle_clouds(recordings, write_clouds)
    for m in methods:
        res = evaluate_regions(list(recordings), m, cup_curvature_mm, cup_diameter_mm, fuse=fuse,
                               noise_free_points=noise_free_points, groups=groups,
                               confidence=confidence, noise_floor=noise_floor, pick_margin_mm=pick_margin_mm,
                               tool_diameter_mm=tool_diameter_mm, tool_length_mm=tool_length_mm)
        click.echo(json.dumps(to_jsonable(res)))
