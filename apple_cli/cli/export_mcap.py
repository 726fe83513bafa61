"""``apple-suction export-mcap OUT... -o results.mcap``: results as ROS 2 messages for Foxglove."""

from __future__ import annotations

import click

from apple_cli.export import BASE_FRAME, CAMERA_FRAME, export_mcap, require_frame_id
from apple_cli.pipeline import load_camera_to_base


def _frame_name(ctx, param, value):
    """A tf frame name (:func:`~apple_cli.export.require_frame_id`), else a usage error."""
    return require_frame_id(value, param.name.split("_")[0], click.BadParameter)


@click.command("export-mcap")
@click.argument("outputs", nargs=-1, required=True, type=click.Path())
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="The .mcap file to write.")
@click.option("--camera-to-base", type=click.Path(dir_okay=False), default=None,
              help="4x4 camera-to-robot-base transform (JSON or .npy): picks and markers in the base frame too.")
@click.option("--no-images", is_flag=True, help="Leave the colour images out (smaller file).")
@click.option("--camera-frame", default=CAMERA_FRAME, show_default=True, metavar="FRAME", callback=_frame_name,
              help="frame_id of the camera-frame messages (the colour optical frame's tf name).")
@click.option("--base-frame", default=BASE_FRAME, show_default=True, metavar="FRAME", callback=_frame_name,
              help="frame_id of the base-frame messages (e.g. base_link, world).")
def command(outputs, output, camera_to_base, no_images, camera_frame, base_frame):
    """Write detect and regions output folders as one MCAP of ROS 2 CDR messages: colour image,
    labelled clouds (PointCloud2: x y z rgb radius label), pick poses (PoseStamped) and markers
    (MarkerArray: approach arrows, cup discs) per frame, in the camera's frame (and the base's with
    --camera-to-base)."""
    base = load_camera_to_base(camera_to_base) if camera_to_base else None
    counts = export_mcap(outputs, output, base, images=not no_images, camera_frame=camera_frame,
                         base_frame=base_frame)
    click.echo((", ".join(f"{t}: {n}" for t, n in counts.items()) or "no messages") + f" -> {output}")
