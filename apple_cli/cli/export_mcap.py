"""``apple-suction export-mcap OUT... -o results.mcap``: results as ROS 2 messages for Foxglove."""

from __future__ import annotations

import click

from apple_cli.cli.options import camera_to_base_option, frame_name, warn
from apple_cli.export import BASE_FRAME, CAMERA_FRAME, ExportError, export_mcap
from apple_cli.handeye import read_hand_eye


@click.command("export-mcap", short_help="Write the results as one MCAP for Foxglove.")
@click.argument("outputs", nargs=-1, required=True, type=click.Path())
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="The .mcap file to write.")
@camera_to_base_option
@click.option("--no-images", is_flag=True, help="Leave the colour images out (smaller file).")
@click.option("--camera-frame", default=None, metavar="FRAME", callback=frame_name,
              help=f"frame_id of the camera-frame messages (the colour optical frame's tf name) [default: the "
                   f"calibration's camera frame when it names one, else {CAMERA_FRAME}]")
@click.option("--base-frame", default=None, metavar="FRAME", callback=frame_name,
              help=f"frame_id of the base-frame messages (e.g. base_link, world); with tf as --camera-to-base, "
                   f"the frame its chain is composed up to [default: the calibration's base frame when it names "
                   f"one, else (without --camera-to-base) the one the picks recorded, else {BASE_FRAME}]")
def command(outputs, output, camera_to_base, no_images, camera_frame, base_frame):
    """Write detect and regions output folders as one MCAP of ROS 2 CDR messages: colour image,
    labelled clouds (PointCloud2: x y z rgb radius label), pick poses (PoseStamped) and markers
    (MarkerArray: approach arrows, cup discs) per frame, in the camera's frame, and in the base's
    with --camera-to-base or for picks that regions put in it (with one /tf_static between the
    two frames when the transform is known)."""
    hand_eye = read_hand_eye(camera_to_base, base_frame) if camera_to_base else None
    if hand_eye is not None and hand_eye.moving is not None:
        raise ExportError(f"{camera_to_base}: its tf moves the camera, so no one transform carries every pick: "
                          f"give it to regions, and export the base poses regions writes (without --camera-to-base)")
    if hand_eye is not None:  # its names, unless the flags say otherwise (without: the picks' own)
        camera_frame = camera_frame or hand_eye.camera_frame
        base_frame = base_frame or hand_eye.base_frame
    counts = export_mcap(outputs, output, hand_eye.matrix if hand_eye else None, images=not no_images,
                         camera_frame=camera_frame or CAMERA_FRAME, base_frame=base_frame,
                         log=warn)
    click.echo((", ".join(f"{t}: {n}" for t, n in counts.items()) or "no messages") + f" -> {output}")
