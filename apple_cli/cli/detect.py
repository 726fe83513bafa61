"""``apple-suction detect REC... -o OUT``: boxes, masks and one point cloud per apple."""

from __future__ import annotations

import click

from apple_cli.cli.options import (FiniteFloatRange, batch_options, finish_batch, frame_range, model_options,
                                   output_dir_option, progress, topic_options, topic_overrides, warn,
                                   without_truth_folders)
from apple_cli.detect.stage import DetectOptions, detect_batch, fuse_warning, repeated_recordings

MIN_CAMERA_RANGE_MM = 50.0  # a --max-depth-mm below this is metres given to a millimetre flag
# what only a recording has: frames, depth and topics (an image has one frame and no depth)
RECORDING_PARAMS = ("frames", "every", "fuse", "min_depth_mm", "max_depth_mm", "camera", "color_topic", "depth_topic",
                    "color_info_topic", "depth_info_topic")


def _unused_on_images(inputs) -> str | None:
    """A warning when every input is an image and flags that only a recording has were given:
    they did nothing."""
    from click.core import ParameterSource

    from apple_cli.detect.stage import expand_photo_folders
    from apple_cli.inputkind import IMAGE_SUFFIXES

    ctx = click.get_current_context()
    given = [f"--{p.replace('_', '-')}" for p in RECORDING_PARAMS
             if ctx.get_parameter_source(p) not in (ParameterSource.DEFAULT, None)]
    expanded = expand_photo_folders(inputs)
    if not given or not expanded or not all(x.lower().endswith(IMAGE_SUFFIXES) for x in expanded):
        return None
    return f"{', '.join(given)} did nothing: the inputs are images, which have one frame and no depth"


@click.command("detect", short_help="Find apples; write boxes, masks, one cloud per apple.")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(), callback=without_truth_folders)
@output_dir_option
@click.option("--detector", default="yolo", show_default=True, type=click.Choice(["yolo", "color"]),
              help="yolo: Darknet YOLO (shipped apple weights by default); color: colour/shape, no weights.")
@model_options
@click.option("--frames", "frames", default=None, callback=frame_range, metavar="A:B",
              help="Frames A (inclusive) to B (exclusive), from 0.")
@click.option("--every", default=1, show_default=True, type=click.IntRange(min=1), help="Every N-th frame.")
@click.option("--fuse", default=1, show_default=True, type=click.IntRange(min=1),
              help="Static scenes: fuse N consecutive frames (per-pixel median depth); a frame in which the "
                   "scene moved against the group's first is left out, with a warning.")
@click.option("--min-depth-mm", default=100.0, show_default=True, type=FiniteFloatRange(min=0),
              help="Cloud points with a depth (z) under this are dropped.")
@click.option("--max-depth-mm", default=3000.0, show_default=True, type=FiniteFloatRange(min=0),
              help="Cloud points with a depth (z) over this are dropped.")
@topic_options
@batch_options
def command(inputs, output, detector, cfg, weights, conf, class_id, img_size, frames, every, fuse, min_depth_mm,
            max_depth_mm, jobs, dask, force, **topics):
    """Find apples in recordings (.bag, rosbag2 folder, .mcap) or colour images (PNG/JPG, or a
    folder of them: boxes and masks only) and cut each apple's point cloud.

    Writes OUT/detections.csv, OUT/clouds/*.ply, OUT/masks/*.png and OUT/camera.json."""
    if max_depth_mm < MIN_CAMERA_RANGE_MM:
        raise click.BadParameter(f"{max_depth_mm:g} mm is closer than any RealSense camera sees (the nearest, "
                                 f"the D405, from about 70 mm): the flag is in millimetres", param_hint="--max-depth-mm")
    if min_depth_mm >= max_depth_mm:
        raise click.BadParameter("must be below --max-depth-mm", param_hint="--min-depth-mm")
    opts = DetectOptions(detector, cfg, weights, conf, class_id, img_size, frames[0], frames[1], every, fuse,
                         min_depth_mm / 1000.0, max_depth_mm / 1000.0)
    if said := _unused_on_images(inputs):
        warn(said)
    results, failures = detect_batch(inputs, output, opts, topic_overrides(topics), jobs, dask, force, progress)
    done = [r for r in results if r is not None]
    for r in done:
        for said in (r["camera"].get("note"), fuse_warning(r["camera"])):
            if said:
                warn(f"{r['camera']['path']}: {said}")
    for said in repeated_recordings([row for r in done for row in r["rows"]]):
        warn(said)
    if done:
        skipped = sum(r["skipped"] for r in done)
        click.echo(f"{len(done)} input(s) ({skipped} up to date), {sum(len(r['rows']) for r in done)} apple(s) "
                   f"-> {output}")
    finish_batch(failures, len(results))
