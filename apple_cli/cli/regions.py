"""``apple-suction regions INPUT... -o OUT``: suction labels and a pick pose per cloud."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import click

from apple_cli.batch import run_batch
from apple_cli.cli.options import (batch_options, camera_to_base_option, cup_options, finish_batch, frame_name,
                                   margin_options, output_dir_option, pick_margin_option, progress, tool_options,
                                   warn)
from apple_cli.handeye import name_base_frame, read_hand_eye
from apple_cli.pipeline import (cloud_inputs, cloudless_detect_notes, frame_neighbours, regions_for_file,
                                remove_stale_regions, write_regions_table)
from apple_cli.stage_tables import APPLES_COLUMNS
from apple_cli.tracks import apple_picks, track_apples


@click.command("regions", short_help="Label where the cup seals; choose each apple's pick.")
@click.argument("inputs", nargs=-1, required=True, type=click.Path())
@output_dir_option
@cup_options
@click.option("--method", default="robust", show_default=True, type=click.Choice(["robust", "paper"]),
              help="robust: unbiased signed curvature; paper: the paper's Eq. 7-9.")
@margin_options
@pick_margin_option
@camera_to_base_option
@click.option("--base-frame", default=None, metavar="FRAME", callback=frame_name,
              help="The robot base frame: with tf as --camera-to-base (echoed, or a recording's), the frame to "
                   "compose its chain up to, e.g. base_link where the tree goes on to odom and map [default: the "
                   "tree's root]; else the name of a calibration's base frame that it does not name itself.")
@click.option("--alternatives", default=0, show_default=True, type=click.IntRange(min=0), metavar="N",
              help="Also offer up to N further picks (each a cup radius from the picks before it), "
                   "for a planner that finds the first unreachable.")
@tool_options
@batch_options
def command(inputs, output, cup_curvature_mm, cup_diameter_mm, method, confidence, noise_floor, pick_margin_mm,
            camera_to_base, base_frame, alternatives, tool_diameter_mm, tool_length_mm, jobs, dask, force):
    """Label every point of each PLY or PCD cloud (or detect folder) and choose a pick pose.

    Writes OUT/X.regions.ply, OUT/X.pick.json for each X.ply or X.pcd, OUT/regions.csv and
    OUT/apples.csv (one pick per apple, each followed over its recording's frames).
    Clouds of one frame (detect's) keep each pick's tool path clear of the other apples."""
    files = cloud_inputs(inputs)
    for note in cloudless_detect_notes(inputs):
        warn(note)
    neighbours = frame_neighbours(files)
    if base_frame is not None and not camera_to_base:
        raise click.UsageError("--base-frame names a frame of --camera-to-base's tf: give --camera-to-base")
    hand_eye = read_hand_eye(camera_to_base, base_frame) if camera_to_base else None
    if hand_eye is not None and base_frame is not None and hand_eye.form != "tf":
        hand_eye = name_base_frame(hand_eye, base_frame, camera_to_base)
    work = partial(regions_for_file, out=Path(output), cup_curvature_mm=cup_curvature_mm,
                   cup_diameter_mm=cup_diameter_mm, method=method, force=force,
                   camera_to_base=hand_eye.matrix if hand_eye else None,
                   moving_camera=hand_eye.moving if hand_eye else None,
                   base_frame=hand_eye.base_frame if hand_eye else None,
                   confidence=confidence, alternatives=alternatives, noise_floor=noise_floor,
                   pick_margin_mm=pick_margin_mm, tool_diameter_mm=tool_diameter_mm, tool_length_mm=tool_length_mm)
    results, failures = run_batch(partial(_label_among, neighbours=neighbours, work=work), files, jobs, dask,
                                  progress, "regions")
    rows = [r for r in results if r is not None]
    for r in rows:
        for said in r["warnings"]:
            warn(f"{r['cloud']}: {said}")
    if rows or not failures:  # nothing written when every input failed
        tracks = track_apples(rows)
        for row, track in zip(rows, tracks):
            row["track"] = track
        apples = apple_picks(rows, tracks)
        write_regions_table(Path(output) / "regions.csv", rows)
        write_regions_table(Path(output) / "apples.csv", apples, APPLES_COLUMNS)
        remove_stale_regions(output, [r["cloud"] for r in rows])
        ok = sum(r["status"] == "ok" for r in rows)
        full = sum(r["full_clearance"] == 1 for r in rows)
        click.echo(f"{len(rows)} cloud(s), {ok} with a pick ({full} with full clearance); "
                   f"{len(apples)} apple(s) over the frames (apples.csv) -> {output}")
    finish_batch(failures, len(files))


def _label_among(path, neighbours, work):
    """``work`` on one cloud with the other clouds of its frame (a picklable batch item)."""
    return work(path, neighbours=neighbours[path])
