"""``apple-suction regions INPUT... -o OUT``: suction labels and a pick pose per cloud."""

from __future__ import annotations

from pathlib import Path

import click

from apple_cli.cli.options import cup_options, output_dir_option, progress
from apple_cli.pipeline import cloud_inputs, load_camera_to_base, regions_for_file, write_regions_table


@click.command("regions")
@click.argument("inputs", nargs=-1, required=True, type=click.Path())
@output_dir_option
@cup_options
@click.option("--method", default="robust", show_default=True, type=click.Choice(["robust", "paper"]),
              help="robust: unbiased signed curvature; paper: the paper's Eq. 7-9.")
@click.option("--camera-to-base", type=click.Path(dir_okay=False), default=None,
              help="4x4 camera-to-robot-base transform (JSON or .npy); adds the pose in the base frame.")
def command(inputs, output, cup_curvature_mm, cup_diameter_mm, method, camera_to_base):
    """Label every point of each PLY cloud (or detect folder) and choose a pick pose.

    Writes OUT/X.regions.ply, OUT/X.pick.json for each X.ply and OUT/regions.csv."""
    files = cloud_inputs(inputs)
    base = load_camera_to_base(camera_to_base) if camera_to_base else None
    rows = []
    with progress(files, "regions") as bar:
        for f in bar:
            rows.append(regions_for_file(f, Path(output), cup_curvature_mm, cup_diameter_mm, method, base))
    write_regions_table(Path(output) / "regions.csv", rows)
    ok = sum(r["status"] == "ok" for r in rows)
    click.echo(f"{len(rows)} cloud(s), {ok} with a pick -> {output}")
