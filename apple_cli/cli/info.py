"""``apple-suction info REC``: what a recording (or a cloud, or a calibration) holds."""

from __future__ import annotations

import json
from pathlib import Path

import click

from apple_cli.camera import MAX_COORD_M
from apple_cli.cli.options import topic_options, topic_overrides
from apple_cli.cloudfile import cloud_summary
from apple_cli.export import EXPORT_KIND, written_by_export
from apple_cli.fileio import to_jsonable
from apple_cli.handeye import CALIBRATION_SUFFIXES, hand_eye_summary, recorded_camera_pose
from apple_cli.inputkind import CLOUD_SUFFIXES, holds_report, stage_folders_in, stage_of_file, stages_held
from apple_cli.recordings import (RecordingError, TopicListing, TopicOverrides, has_camera_images, list_topics,
                                  open_recording)


@click.command("info", short_help="Describe a recording, cloud, calibration or stage output.")
@click.argument("recording", type=click.Path(), metavar="PATH")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@topic_options
def command(recording, as_json, **kwargs):
    """Summarise a recording: streams, intrinsics, depth units, depth-to-colour extrinsic (one
    without images, such as a pull test: its topics, and those fit-force reads); a PLY/PCD
    cloud: points, usable points, extent, median range, properties; a --camera-to-base
    calibration (JSON, .npy, easy_handeye YAML, MoveIt's launch file, echoed tf, tf2_echo's .txt):
    frames, where the camera sits and looks; or what the stages wrote (a stage's output folder
    or one of its files, a chain's OUT, a report): per recording, apples, sizes and picks, with
    the stages' warnings, as report summarises them; a pick.json: its pick."""
    if _echo_stage_output(Path(recording), as_json):
        return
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
        corrupt = cloud["finite_points"] - cloud["usable_points"]
        beyond = f" ({corrupt} of them {MAX_COORD_M:g} m or more away: corrupt, left out)" if corrupt else ""
        click.echo(f"{cloud['path']}  ({cloud['format']} cloud)\n  {cloud['points']} points, "
                   f"{cloud['finite_points']} with finite coordinates{beyond}; "
                   f"colours: {'yes' if cloud['colors'] else 'no'}; "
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
    summary["camera_to_base"] = recorded_camera_pose(recording)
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
    if others := summary["other_sensors"]:
        shown = ", ".join(f"{o['topic']} ({o['type'].rsplit('/', 1)[-1]}, {o['messages']})" for o in others[:6])
        click.echo(f"  also recorded, not read: {shown}" + (f" and {len(others) - 6} more" if len(others) > 6 else ""))
    _echo_recorded_pose(summary["camera_to_base"])


def _echo_recorded_pose(pose: dict | None) -> None:
    """Where the recording's tf puts the camera (what --camera-to-base takes from it)."""
    if pose is None:
        return
    if "problem" in pose:
        click.echo(f"  tf: no camera pose for --camera-to-base: {pose['problem']}")
    elif pose["moving"]:
        first, last = pose["span_ns"]
        click.echo(f"  tf: {pose['camera_frame']} moves in {pose['base_frame']} (on /tf: "
                   f"{', '.join(pose['moving_transforms'])}; {first} to {last} ns): --camera-to-base takes its "
                   f"pose at each cloud's stamp")
    else:
        click.echo(f"  tf: {pose['camera_frame']} at {_vector(pose['camera_position_m'])} m in {pose['base_frame']}, "
                   f"looking along {_vector(pose['optical_axis'])} (what --camera-to-base takes from it)")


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
    what = EXPORT_KIND if export else "no camera images"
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


def _echo_stage_output(path: Path, as_json: bool) -> bool:
    """Describe what the stages wrote, when ``path`` is some of it: a ``pick.json``, a report
    folder, or the stage folders of a stage's folder or file or of a chain's ``OUT`` (as
    ``report`` reads them, writing nothing). Returns whether it was."""
    # the readers load only for such a path: info on a recording or a calibration stays quick
    if path.is_file() and path.name.endswith(".pick.json"):
        from apple_cli.pipeline import read_pick

        _echo_pick(path, read_pick(path), as_json)
        return True
    stage = stage_of_file(path) if path.is_file() else None
    folder = stage[2] if stage else path
    if folder.is_dir() and holds_report(folder) and not stages_held(folder):
        _echo_report(path, folder, as_json)
        return True
    folders = ([folder] if stages_held(folder) else [p for _, p in stage_folders_in(folder)]) if folder.is_dir() else []
    if not folders:
        return False
    from apple_cli.report import summarise_batch

    batch = summarise_batch(folders)
    if as_json:
        click.echo(json.dumps(to_jsonable({"path": str(path), **batch.as_dict()}), indent=2))
        return True
    kinds = ", ".join(f"{kind} {p}" if p != path else kind for kind, paths in batch.as_dict()["stages"].items()
                      for p in map(Path, paths))
    click.echo(f"{path}  (stage outputs: {kinds})")
    if batch.headline():
        click.echo(f"  {batch.headline()}")
    _echo_rows(batch.rows)
    for line in filter(None, batch.notes):
        click.echo(f"  {line}")
    return True


def _echo_report(path: Path, folder: Path, as_json: bool) -> None:
    """A report output (``folder``, given as ``path`` or a file in it): its summary rows, read
    back from ``summary.csv``, and where the rest of the summary is."""
    from apple_cli.report import read_summary

    rows = read_summary(folder)
    figures = sorted(p.name for p in (folder / "figures").glob("*.png"))
    if as_json:
        click.echo(json.dumps(to_jsonable({"path": str(path), "stages": {"report": [str(folder)]}, "rows": rows,
                                           "figures": figures}), indent=2))
        return
    click.echo(f"{path}  (a report output: summary.md, summary.csv, {len(figures)} figure(s))")
    _echo_rows(rows)
    click.echo(f"  the stages' warnings, the cup and the force fit: {folder / 'summary.md'}")


def _echo_rows(rows: list[dict]) -> None:
    """One line per summary row (``SUMMARY_COLUMNS``): frames, apples and sizes where a detect
    output gave them, the clouds and their picks where a regions output labelled them."""
    for r in rows:
        said = []
        if r["apples"] is not None:
            said.append(f"{r['frames']} frame(s), {r['apples']} detection(s)")
            if r["diameter_mm_mean"] is not None:
                said.append(f"diameter {r['diameter_mm_mean']:.1f} mm ({r['diameter_mm_min']:.1f}-"
                            f"{r['diameter_mm_max']:.1f})")
        labelled = sum(r[k] or 0 for k in ("picks_ok", "picks_no_suitable_region", "picks_too_few_points"))
        clouds = f"{r['clouds']} cloud(s)"
        if labelled:
            clouds += f", {labelled} labelled: {r['picks_ok']} pick(s) ok"
            if r["picks_full_clearance"] is not None:
                clouds += f" ({r['picks_full_clearance']} with full clearance)"
            clouds += "".join(f", {r[k]} {what}" for k, what in (
                ("picks_no_suitable_region", "without a suitable region"), ("picks_too_few_points", "too small"),
                ("picks_corridor_blocked", "with the tool's path blocked")) if r[k])
            if r["suitable_fraction_mean"] is not None:
                clouds += f"; suitable fraction {r['suitable_fraction_mean']:.2f} (mean)"
            if r["apples_tracked"] is not None:
                clouds += f"; {r['apples_tracked']} apple(s) over the frames"
        said.append(clouds)
        click.echo(f"  {r['recording']}: {', '.join(said)}")


def _echo_pick(path: Path, doc: dict, as_json: bool) -> None:
    """A ``pick.json``: its status, the pose in the camera frame (and the base frame), how far
    it may be trusted, where its cloud came from and what regions warned of."""
    from apple_cli.pipeline import is_finite_number

    if as_json:
        click.echo(json.dumps(to_jsonable({"path": str(path), **doc}), indent=2))
        return
    cup = doc["cup"]   # read_pick checked its diameter
    click.echo(f"{path}  (a regions pick, {doc.get('method', '?')}, cup rim {cup['diameter_mm']:g} mm"
               + (f", lip {cup['curvature_mm']:g} mm)" if is_finite_number(cup.get("curvature_mm")) else ")"))
    source = doc.get("source")
    if isinstance(source, dict):
        click.echo(f"  from {source.get('recording')}, frame {source.get('frame')}, apple {source.get('apple')}")
    click.echo(f"  status {doc.get('status')}, {doc.get('n_points')} points, suitable fraction "
               + (f"{doc['suitable_fraction']:.2f}" if is_finite_number(doc.get("suitable_fraction")) else "none"))
    if doc.get("status") == "ok":
        # read_pick checked the poses of the pick and of each alternative
        for k, seat in enumerate([doc] + doc.get("alternatives", [])):
            head = "  " if k == 0 else f"  alternative {k}: "
            click.echo(f"{head}camera optical frame: position {_vector(seat['position'])} m, approach "
                       f"{_vector(seat['approach'])}")
            if isinstance(seat.get("base"), dict):
                click.echo(f"    {doc.get('base_frame') or 'base frame'}: position {_vector(seat['base']['position'])} "
                           f"m, approach {_vector(seat['base']['approach'])}")
            trust = [f"surface radius {seat['radius_mm']:.1f} mm" if is_finite_number(seat.get("radius_mm")) else None,
                     f"margin {seat['margin_mm']:.1f} mm" if is_finite_number(seat.get("margin_mm")) else None,
                     {True: "full clearance", False: "relaxed clearance"}.get(seat.get("full_clearance")),
                     {True: "tool path clear", False: "tool path blocked"}.get(seat.get("corridor_clear"))]
            click.echo(f"    {', '.join(t for t in trust if t)}")
    for text in doc.get("warnings", []):
        click.echo(f"  warning: {text}")
