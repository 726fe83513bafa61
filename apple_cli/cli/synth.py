"""``apple-suction synth OUT``: synthetic packing-table recordings with ground truth."""

from __future__ import annotations

from pathlib import Path

import click

from apple_cli.cli.options import FiniteFloatRange, progress
from apple_cli.synth import write_scene
from apple_cli.synth.scene import COLOR_MODES, DEPTH_MODES, TABLE_DISTANCE_M, TABLE_DISTANCE_RANGE_M, write_yolo_sample


def _apple_range(ctx, param, value):
    try:
        lo, hi = (int(v) for v in value.split(":"))
    except ValueError:
        raise click.BadParameter("expected MIN:MAX, e.g. 3:6") from None
    if not 0 <= lo <= hi <= 12:
        raise click.BadParameter("need 0 <= MIN <= MAX <= 12")
    return lo, hi


@click.command("synth", short_help="Render packing-table scenes with ground truth.")
@click.argument("out", type=click.Path(file_okay=False))
@click.option("--scenes", default=4, show_default=True, type=click.IntRange(min=1), help="Number of scenes.")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(min=0),
              help="Random seed (same seed, same bytes).")
@click.option("--format", "fmt", default="both", show_default=True, type=click.Choice(["bag", "mcap", "both", "yolo"]),
              help="librealsense .bag, ROS2 realsense2_camera MCAP (rosbag2 folder), both, or a YOLO "
                   "detection dataset (images/ + labels/, colour only).")
@click.option("--apples", default="3:6", show_default=True, callback=_apple_range, help="Apples per scene, MIN:MAX.")
@click.option("--frames", default=2, show_default=True, type=click.IntRange(min=1), help="Frames per recording.")
@click.option("--new-realsense-format", is_flag=True, help="Write the librealsense >= 2.49 Image layout.")
@click.option("--compressed-images", is_flag=True,
              help="MCAP: record the compressed topics (PNG colour, compressedDepth depth) instead of raw images.")
@click.option("--depth-codec", default="png", show_default=True, type=click.Choice(["png", "rvl"]),
              help="With --compressed-images: the compressedDepth codec (rvl: ROS 2 Humble's faster one).")
@click.option("--noise-scale", default=1.0, show_default=True, type=FiniteFloatRange(min=0.0),
              help="Multiplier of the D435 depth-noise model (0: noise-free, no holes).")
@click.option("--color-size", "color_mode", default=COLOR_MODES[0], show_default=True, type=click.Choice(COLOR_MODES),
              help="Colour stream mode, WxH (a D435's).")
@click.option("--depth-size", "depth_mode", default=DEPTH_MODES[0], show_default=True, type=click.Choice(DEPTH_MODES),
              help="Depth stream mode, WxH (a D435's; the depth noise scales with its focal length).")
@click.option("--table-distance-mm", default=TABLE_DISTANCE_M * 1000, show_default=True,
              type=FiniteFloatRange(*(d * 1000 for d in TABLE_DISTANCE_RANGE_M)),
              help="From the camera to the table (the apples spread over a patch that scales with it).")
def command(out, scenes, seed, fmt, apples, frames, new_realsense_format, compressed_images, depth_codec,
            noise_scale, color_mode, depth_mode, table_distance_mm):
    """Render packing-table scenes as RealSense recordings plus per-scene ground truth."""
    if depth_codec != "png" and not compressed_images:
        raise click.UsageError("--depth-codec applies to --compressed-images recordings")
    out = Path(out)
    with progress(range(scenes), "synth") as bar:
        for i in bar:
            if fmt == "yolo":
                write_yolo_sample(out, i, seed, apples[0], apples[1], color_mode=color_mode,
                                  table_distance_m=table_distance_mm / 1000.0)
                continue
            write_scene(out, i, seed, apples[0], apples[1], frames, fmt, new_realsense_format, noise_scale,
                        compressed_images, color_mode, depth_mode, table_distance_mm / 1000.0, depth_codec)
    click.echo(f"wrote {scenes} scene(s) to {out}")
