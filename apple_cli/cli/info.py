"""``apple-suction info REC``: what a recording (or a cloud, or a calibration) holds."""

from __future__ import annotations

import json
from pathlib import Path

import click

from apple_cli.cli.options import topic_options, topic_overrides
from apple_cli.cloudfile import cloud_summary
from apple_cli.export import written_by_export
from apple_cli.fileio import to_jsonable
from apple_cli.handeye import CALIBRATION_SUFFIXES, hand_eye_summary
from apple_cli.inputkind import CLOUD_SUFFIXES
from apple_cli.recordings import (RecordingError, TopicListing, TopicOverrides, has_camera_images, list_topics,
                                  open_recording)


@click.command("info")
@click.argument("recording", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@topic_options
def command(recording, as_json, **kwargs):
    """Summarise a recording: streams, intrinsics, depth units, depth-to-colour extrinsic (one
    without images, such as a pull test: its topics, and those fit-force reads); a PLY/PCD
    cloud: points, usable points, extent, median range, properties; or a --camera-to-base
    calibration (JSON, .npy, easy_handeye YAML): frames, where the camera sits and looks."""
    if Path(recording).suffix.lower() in CALIBRATION_SUFFIXES:
        _echo_calibration(hand_eye_summary(recording), as_json)
        return
    if Path(recording).suffix.lower() in CLOUD_SUFFIXES:
        cloud = cloud_summary(recording)
        if as_json:
            click.echo(json.dumps(to_jsonable(cloud), indent=2))
            return
        box = (" to ".join(_vector(cloud[k]) for k in ("min_m", "max_m"))
               if cloud["min_m"] is not None else "none")
        rng = f"{cloud['median_range_m']:.4f} m" if cloud["median_range_m"] is not None else "none"
        click.echo(f"{cloud['path']}  ({cloud['format']} cloud)\n  {cloud['points']} points, "
                   f"{cloud['finite_points']} with finite coordinates; colours: {'yes' if cloud['colors'] else 'no'}; "
                   f"properties: {', '.join(cloud['properties']) or 'none'}\n  extent (m): {box}; median range {rng}")
        if cloud["source"]:
            src = cloud["source"]
            click.echo(f"  from {src['recording']}, frame {src['frame']}, apple {src['apple']} "
                       f"(stamp {src['stamp_ns']} ns)")
        return
    overrides = topic_overrides(kwargs)
    try:
        with open_recording(recording, overrides) as rec:
            summary = rec.summary().as_dict()
    except RecordingError:
        # a recording without images (a pull test) is described by its topics instead; topics
        # asked for by name must be there, so their absence stays an error
        listing = list_topics(recording) if overrides == TopicOverrides() else None
        if listing is None or (has_camera_images(listing) and not written_by_export(listing.types)):
            raise
        _echo_listing(listing, as_json)
        return
    if as_json:
        click.echo(json.dumps(to_jsonable(summary), indent=2))
        return
    click.echo(f"{summary['path']}  ({summary['format']}, {summary['duration_s']:.3f} s)")
    if len(summary["cameras"]) > 1:
        click.echo(f"  cameras: {', '.join(summary['cameras'])}; this summary is {summary['camera'] or '/'}'s "
                   f"(--camera picks another)")
    click.echo(f"  depth units: {summary['depth_units_m']} m"
               + ("   (depth aligned to colour)" if summary["depth_aligned"] else ""))
    for s in summary["streams"]:
        click.echo(f"  {s['name']:<5} {s['topic']}  {s['encoding']} {s['width']}x{s['height']}  "
                   f"{s['frames']} frames  fx={s['fx']:.2f} fy={s['fy']:.2f} cx={s['cx']:.2f} cy={s['cy']:.2f}  "
                   f"{s['distortion_model']}")
    ext = summary["depth_to_color"]
    if ext:
        click.echo(f"  depth->colour: t = {_vector(ext['translation'], 5)} m, "
                   f"q(xyzw) = {_vector(ext['rotation_xyzw'], 5)}")


def _vector(values, digits: int = 4) -> str:
    """``[a, b, c]`` with ``digits`` decimals."""
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def _echo_calibration(doc: dict, as_json: bool) -> None:
    """A camera-to-base calibration: its frames, where the camera sits in the base frame and
    where it looks, for a check by eye before a robot moves by it."""
    if as_json:
        click.echo(json.dumps(to_jsonable(doc), indent=2))
        return

    named = doc["base_frame"] or doc["camera_frame"]
    frames = f"{doc['base_frame'] or '?'} <- {doc['camera_frame'] or '?'}" if named else "frames not named"
    click.echo(f"{doc['path']}  ({doc['form']} calibration, {frames})\n"
               f"  camera at {_vector(doc['camera_position_m'])} m in the base frame, "
               f"{doc['distance_m']:.4f} m from its origin\n"
               f"  looks along {_vector(doc['optical_axis'])} (the optical z axis), {doc['down_angle_deg']:.1f} deg "
               f"from the base's -z (straight down when the base's z is up)\n"
               f"  rotation q(xyzw) = {_vector(doc['rotation_xyzw'])}")


def _echo_listing(listing: TopicListing, as_json: bool) -> None:
    """A recording without camera images, or an export-mcap output: its topics, and whether
    fit-force can read it."""
    from apple_cli.force import PRESSURE_TYPES, pull_test_topics

    pressure, force = pull_test_topics(listing.types)
    export = written_by_export(listing.types)
    if as_json:
        doc = listing.as_dict()
        doc["pull_test"] = {"pressure_topic": pressure, "force_topic": force}
        doc["export_mcap"] = export
        click.echo(json.dumps(to_jsonable(doc), indent=2))
        return
    what = "an export-mcap output (results, for Foxglove or RViz)" if export else "no camera images"
    click.echo(f"{listing.path}  ({listing.format}, {listing.duration_s:.3f} s): {what}, "
               f"{len(listing.types)} topic(s)")
    width = max((len(t) for t in listing.types), default=0)
    for topic, msgtype in sorted(listing.types.items()):
        click.echo(f"  {topic:<{width}}  {msgtype}  {listing.messages[topic]} messages")
    if pressure and force:
        unit = "" if listing.types[pressure].endswith("FluidPressure") else " (a plain number: give --pressure-unit)"
        click.echo(f"  a pull test: fit-force reads the pressure from {pressure}{unit} and the force from {force}")
    elif pressure or force:
        missing = (f"no pressure topic ({', '.join(sorted(PRESSURE_TYPES))})" if force else
                   "no force topic (geometry_msgs WrenchStamped or Wrench)")
        click.echo(f"  not a whole pull test for fit-force: {missing}")
