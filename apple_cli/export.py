"""Results as ROS 2 messages in one MCAP file (``apple-suction export-mcap``), for Foxglove
Studio and ROS tools: per frame the colour image, the labelled apple clouds
(sensor_msgs/PointCloud2 with x y z rgb radius label), the pick poses
(geometry_msgs/PoseStamped), markers (visualization_msgs/MarkerArray: approach arrows and cup
discs) and the boxes and picks drawn on the image (foxglove_msgs/ImageAnnotations), in the colour
camera's optical frame and, with a camera-to-base transform, the base frame too. Messages are
CDR with their ``ros2msg`` schemas.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from apple_cli.errors import AppleSuctionError, one_line

CAMERA_FRAME = "camera_color_optical_frame"
BASE_FRAME = "base"
TOPICS = {"image": "/apple_suction/color/image", "annotations": "/apple_suction/color/annotations",
          "cloud": "/apple_suction/apples/cloud",
          "pick": "/apple_suction/picks", "markers": "/apple_suction/markers",
          "base_pick": "/apple_suction/base/picks", "base_markers": "/apple_suction/base/markers",
          "alternatives": "/apple_suction/pick_alternatives",
          "base_alternatives": "/apple_suction/base/pick_alternatives", "tf_static": "/tf_static", "tf": "/tf"}
POINT_FIELDS = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 12, 7), ("radius", 16, 7), ("label", 20, 2)]
POINT_STEP = 24
MAX_STAMP_NS = 2**31 * 10**9  # builtin_interfaces/Time holds the seconds in an int32
MAX_MARKER_ID = 2**31  # visualization_msgs/Marker's id is an int32


# what such an output is, where one is given as something else (its colour image has no depth)
EXPORT_KIND = "an export-mcap output (results, for Foxglove or RViz)"


class ExportError(AppleSuctionError):
    """Stage outputs that cannot be exported."""


def written_by_export(topics) -> bool:
    """Whether a recording is an ``export-mcap`` output: its colour image has no depth beside
    it, so it is described by its topics, not read as a camera recording.

    Args:
        topics: the recording's topic names.

    Returns:
        True when one is a topic of :data:`TOPICS` besides tf's.
    """
    ours = set(TOPICS.values()) - {TOPICS["tf_static"], TOPICS["tf"]}
    return any(t in ours for t in topics)


# Foxglove's image annotations (the foxglove_msgs ROS 2 package, which no ROS distribution's
# type store holds): its Image panel draws them over the image of the same stamp
ANNOTATION_TYPES = {
    "foxglove_msgs/msg/Color": "float64 r\nfloat64 g\nfloat64 b\nfloat64 a\n",
    "foxglove_msgs/msg/Point2": "float64 x\nfloat64 y\n",
    "foxglove_msgs/msg/CircleAnnotation": (
        "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nfloat64 diameter\nfloat64 thickness\n"
        "foxglove_msgs/Color fill_color\nfoxglove_msgs/Color outline_color\n"),
    "foxglove_msgs/msg/PointsAnnotation": (
        "uint8 UNKNOWN=0\nuint8 POINTS=1\nuint8 LINE_LOOP=2\nuint8 LINE_STRIP=3\nuint8 LINE_LIST=4\n"
        "builtin_interfaces/Time timestamp\nuint8 type\nfoxglove_msgs/Point2[] points\n"
        "foxglove_msgs/Color outline_color\nfoxglove_msgs/Color[] outline_colors\nfoxglove_msgs/Color fill_color\n"
        "float64 thickness\n"),
    "foxglove_msgs/msg/TextAnnotation": (
        "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nstring text\nfloat64 font_size\n"
        "foxglove_msgs/Color text_color\nfoxglove_msgs/Color background_color\n"),
    "foxglove_msgs/msg/ImageAnnotations": (
        "foxglove_msgs/CircleAnnotation[] circles\nfoxglove_msgs/PointsAnnotation[] points\n"
        "foxglove_msgs/TextAnnotation[] texts\n"),
}
# the cup markers' colours: amber for a pick with its full clearance and a clear tool path,
# red for one to confirm; grey-blue for an apple without a pick (no cloud or no seat)
PICK_COLOURS = {"ok": (1.0, 0.8, 0.1), "relaxed": (1.0, 0.2, 0.1), "none": (0.55, 0.65, 0.8)}


def _typestore():
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in ANNOTATION_TYPES.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


def pick_colour(doc: dict | None) -> tuple[float, float, float]:
    """The colour a pick is drawn in.

    Args:
        doc: its ``pick.json`` (a pose alone counts as a pick); None for an apple that has none.

    Returns:
        RGB in [0, 1], from :data:`PICK_COLOURS`.
    """
    if doc is None or doc.get("status", "ok") != "ok":
        return PICK_COLOURS["none"]
    relaxed = doc.get("full_clearance") is False or doc.get("corridor_clear") is False
    return PICK_COLOURS["relaxed" if relaxed else "ok"]


def pack_cloud(points: np.ndarray, colors: np.ndarray, radius: np.ndarray, label: np.ndarray) -> bytes:
    """PointCloud2 data: x y z float32, rgb packed into a float32 (RViz/Foxglove convention),
    radius float32, label uint8, 24 bytes a point.

    Args:
        points: (N, 3) metres.
        colors: (N, 3) uint8 RGB.
        radius: (N,) metres.
        label: (N,) 1 suitable, 0 not.

    Returns:
        The message's ``data``.
    """
    n = len(points)
    buf = np.zeros(n, dtype=np.dtype({"names": ["x", "y", "z", "rgb", "radius", "label"],
                                      "formats": ["<f4", "<f4", "<f4", "<u4", "<f4", "u1"],
                                      "offsets": [0, 4, 8, 12, 16, 20], "itemsize": POINT_STEP}))
    buf["x"], buf["y"], buf["z"] = points[:, 0], points[:, 1], points[:, 2]
    c = colors.astype(np.uint32)
    buf["rgb"] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    buf["radius"] = np.nan_to_num(radius, nan=0.0)
    buf["label"] = label
    return buf.tobytes()


def _time(ts, stamp_ns: int):
    return ts.types["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 10**9), nanosec=int(stamp_ns % 10**9))


def _header(ts, stamp_ns: int, frame_id: str):
    return ts.types["std_msgs/msg/Header"](stamp=_time(ts, stamp_ns), frame_id=frame_id)


def require_frame_id(name, what: str, error: type[Exception]) -> str:
    """A tf frame name: not empty, no leading slash (tf2 refuses one), no spaces or control
    characters.

    Args:
        name: the frame name given.
        what: whose frame it is, for the message (``base``, ``camera``).
        error: the exception class to raise.

    Returns:
        The name.

    Raises:
        ``error``: the name and what is wrong with it.
    """
    if not isinstance(name, str):
        raise error(f"the {what} frame name {name!r} is not text")
    if not name:
        raise error(f"the {what} frame name is empty")
    if name.startswith("/"):
        raise error(f"the {what} frame name {name!r} starts with '/', which tf2 refuses: {name.lstrip('/')!r}")
    if not name.isprintable() or any(c.isspace() for c in name):
        raise error(f"the {what} frame name {name!r} holds spaces or control characters")
    return name


def _pose(ts, position, q_xyzw):
    T = ts.types
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=float(position[0]), y=float(position[1]),
                                                                             z=float(position[2])),
                                       orientation=T["geometry_msgs/msg/Quaternion"](
                                           x=float(q_xyzw[0]), y=float(q_xyzw[1]), z=float(q_xyzw[2]),
                                           w=float(q_xyzw[3])))


def _markers(ts, header, picks: list[dict], cup_diameter_m: float, in_base: bool, ids: list | None = None):
    """A frame's approach arrows and cup discs, after a marker that deletes the frame before's
    (RViz and Foxglove keep a marker until it is replaced or deleted: a frame with fewer picks
    would otherwise still show the last frame's). ``ids``: each pick's marker id, its apple's
    track, so that one apple keeps its markers' ids over the frames; None (or any unknown):
    the picks' order."""
    T = ts.types
    if ids is None or any(i is None for i in ids):
        ids = list(range(len(picks)))
    colour = T["std_msgs/msg/ColorRGBA"]
    common = dict(header=header, ns="", action=0, frame_locked=False, text="", mesh_resource="",
                  mesh_use_embedded_materials=False, colors=[], points=[],
                  lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0))
    if "texture" in dict(ts.fielddefs["visualization_msgs/msg/Marker"][1]):  # the newer Marker layout
        common.update(texture_resource="", uv_coordinates=[],
                      texture=T["sensor_msgs/msg/CompressedImage"](header=header, format="",
                                                                   data=np.zeros(0, np.uint8)),
                      mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)))
    out = [T["visualization_msgs/msg/Marker"](  # action 3: DELETEALL
        **{**common, "action": 3}, id=0, type=0, pose=_pose(ts, [0, 0, 0], [0, 0, 0, 1]),
        scale=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0), color=colour(r=0.0, g=0.0, b=0.0, a=0.0))]
    for i, doc in zip(ids, picks):
        side = doc["base"] if in_base else doc
        p, a = np.asarray(side["position"]), np.asarray(side["approach"])
        start = p - 0.06 * a
        ends = [T["geometry_msgs/msg/Point"](x=float(v[0]), y=float(v[1]), z=float(v[2])) for v in (start, p)]
        arrow = T["visualization_msgs/msg/Marker"](
            **{**common, "ns": "approach", "points": ends}, id=i, type=0, pose=_pose(ts, [0, 0, 0], [0, 0, 0, 1]),
            scale=T["geometry_msgs/msg/Vector3"](x=0.004, y=0.008, z=0.01),
            color=colour(r=0.1, g=0.3, b=1.0, a=1.0))
        r, g, b = pick_colour(doc)
        disc = T["visualization_msgs/msg/Marker"](
            **{**common, "ns": "cup"}, id=i, type=3, pose=_pose(ts, p, side["orientation_xyzw"]),
            scale=T["geometry_msgs/msg/Vector3"](x=cup_diameter_m, y=cup_diameter_m, z=0.002),
            color=colour(r=r, g=g, b=b, a=0.6))
        out += [arrow, disc]
    return T["visualization_msgs/msg/MarkerArray"](markers=out)


def _annotations(ts, stamp_ns: int, boxes: list, picks: dict, intrinsics, tracks: dict | None = None):
    """The frame's boxes (outlined in their pick's colour, :func:`pick_colour`, with the apple's
    number in the frame and its track over the recording (``tracks``: by pick.json, where
    known), its score, and the pick's status where it has no seat) and each pick's seat, a circle
    where the colour camera sees it (``intrinsics``: its :class:`~apple_cli.camera.Intrinsics`,
    None for a photo)."""
    T = ts.types
    time = _time(ts, stamp_ns)

    def colour(rgb, a=1.0):
        return T["foxglove_msgs/msg/Color"](r=rgb[0], g=rgb[1], b=rgb[2], a=a)

    def point(x, y):
        return T["foxglove_msgs/msg/Point2"](x=float(x), y=float(y))

    outlines, texts, circles = [], [], []
    for row, pick in boxes:
        doc = picks.get(pick) if pick is not None else None
        rgb = pick_colour(doc)
        x1, y1, x2, y2 = (row[k] for k in ("x1", "y1", "x2", "y2"))
        outlines.append(T["foxglove_msgs/msg/PointsAnnotation"](
            timestamp=time, type=2, points=[point(x1, y1), point(x2, y1), point(x2, y2), point(x1, y2)],
            outline_color=colour(rgb), outline_colors=[], fill_color=colour(rgb, 0.0), thickness=2.0))
        track = (tracks or {}).get(pick)
        said = f"apple {row['apple']}{'' if track is None else f', track {track}'}: {row['score']:.2f}"
        if not row["cloud"]:
            said += ", no cloud"
        elif doc is None:
            said += ", not labelled"  # no regions output given for it
        elif doc.get("status") != "ok":
            said += f", {doc.get('status')}"
        texts.append(T["foxglove_msgs/msg/TextAnnotation"](
            timestamp=time, position=point(x1, max(y1 - 4.0, 12.0)), text=said, font_size=12.0,
            text_color=colour((1.0, 1.0, 1.0)), background_color=colour((0.0, 0.0, 0.0), 0.6)))
        if doc is not None and doc.get("status") == "ok" and intrinsics is not None and doc["position"][2] > 0:
            (u, v), = intrinsics.project(np.asarray([doc["position"]], float))
            circles.append(T["foxglove_msgs/msg/CircleAnnotation"](
                timestamp=time, position=point(u, v), diameter=10.0, thickness=2.0, fill_color=colour(rgb, 0.5),
                outline_color=colour(rgb)))
    return T["foxglove_msgs/msg/ImageAnnotations"](circles=circles, points=outlines, texts=texts)


def collect_frames(folders, log=None) -> tuple[dict, dict]:
    """Frames to export from detect and regions folders.

    Args:
        folders: detect and regions output folders.
        log: called with a line for each regions folder whose labelled clouds match no cloud of
            the detect folders given (a regions run over another detect output): they are left
            out.

    Returns:
        ``(frames, cameras)``: ``frames[(recording, frame)] = {"stamp_ns", "clouds": [(regions.ply,
        pick.json)], "boxes": [(detections.csv row, its pick.json or None)], "tracks": {pick.json:
        its apple's number over the recording (``regions.csv``'s ``track``)}}`` and the detect
        ``camera.json`` recordings by name. A regions output from before 0.2.13 has no tracks.

    Raises:
        ExportError: no detect folder among the inputs, or a stage file that cannot be read
            (named).
    """
    from apple_cli.report import find_outputs

    outputs = find_outputs(folders, ExportError)
    if not outputs.detect:
        raise ExportError("no detect output (detections.csv) among the inputs")
    frames: dict = defaultdict(lambda: {"stamp_ns": 0, "clouds": [], "boxes": [], "tracks": {}})
    cameras = {}
    used: set[Path] = set()
    tracks = _recorded_tracks(outputs.regions)
    for det in outputs.detect:
        cameras.update(outputs.recordings[det])
        for r in outputs.detections[det]:
            key = (r.get("recording", ""), r["frame"])
            frames[key]["stamp_ns"] = stamp = r.get("stamp_ns", 0)
            if not 0 <= stamp < MAX_STAMP_NS:
                raise ExportError(f"{det / 'detections.csv'}: stamp_ns {stamp} is outside ROS time (0 to 2^31 s)")
            stem = Path(r["cloud"]).name[:-4] if r["cloud"] else None
            reg = next((reg for reg in outputs.regions if stem and (reg / f"{stem}.regions.ply").is_file()), None)
            frames[key]["boxes"].append((r, reg / f"{stem}.pick.json" if reg else None))
            if reg is not None:
                pick = reg / f"{stem}.pick.json"
                frames[key]["clouds"].append((reg / f"{stem}.regions.ply", pick))
                if pick in tracks:
                    frames[key]["tracks"][pick] = tracks[pick]
                used.add(reg / f"{stem}.regions.ply")
    for reg in outputs.regions:
        left = sorted(p for p in reg.glob("*.regions.ply") if p not in used)
        if left and log is not None:
            dets = ", ".join(map(str, outputs.detect))
            log(f"{reg}: {len(left)} labelled cloud(s) match no cloud of the detect output(s) given ({dets}) and are "
                f"left out (e.g. {left[0].name[:-len('.regions.ply')]}): give the detect folder they were cut from")
    return dict(sorted(frames.items())), cameras


def _recorded_tracks(regions_folders) -> dict[Path, int]:
    """Each labelled cloud's apple number over its recording (``regions.csv``'s ``track``), by
    its ``pick.json``; clouds without one (a PLY from elsewhere, a regions output from before
    0.2.13) are left out.

    Raises:
        ExportError: a ``regions.csv`` that does not read, or a track that is not a whole number
            a marker id can hold (the file and line named).
    """
    from apple_cli.fileio import read_csv_rows
    from apple_cli.pipeline import cloud_stem

    out = {}
    for reg in regions_folders:
        rows = read_csv_rows(reg / "regions.csv", ExportError, required=("cloud",))
        for line, row in enumerate(rows, start=2):
            cell = row.get("track") or ""
            if not cell:
                continue
            if not (cell.isascii() and cell.isdigit() and int(cell) < MAX_MARKER_ID):  # a marker's id is an int32
                raise ExportError(f"{reg / 'regions.csv'}: line {line}: track {cell!r} is not a whole number "
                                  f"from 0 to {MAX_MARKER_ID - 1}")
            out[reg / f"{cloud_stem(Path(row['cloud']))}.pick.json"] = int(cell)
    return out


def export_mcap(folders, path: str | Path, camera_to_base: np.ndarray | None = None,
                images: bool = True, camera_frame: str = CAMERA_FRAME, base_frame: str | None = None,
                log=None) -> dict:
    """Write the results of detect (+ regions) folders as one MCAP file (atomically).

    Args:
        folders: detect and regions output folders.
        path: the ``.mcap`` file.
        camera_to_base: optional 4x4; adds the picks and markers in the base frame, carried by
            it (without it, the base poses are those ``regions --camera-to-base`` wrote).
        images: include each frame's colour image (read again from its recording).
        camera_frame: the ``header.frame_id`` of the camera-frame messages (the tf name of the
            colour optical frame: realsense-ros names it after its camera, e.g.
            ``cam_left_color_optical_frame``).
        base_frame: the ``header.frame_id`` of the base-frame messages (MoveIt's planning
            frame: ``base`` on a Sawyer, ``base_link`` or ``world`` elsewhere). None: ``base``
            with ``camera_to_base``; without it, the ``base_frame`` the picks recorded (their
            calibration's), else ``base``.
        log: called with a line for each recording whose colour images cannot be read again
            (moved since ``detect``): its frames go out without them; with
            :func:`calibration_change_note`'s, when it has one; and with
            :func:`collect_frames`' for labelled clouds of no detect folder given; and when
            ``camera_frame`` is, by realsense-ros's names, no colour optical frame
            (:func:`~apple_cli.handeye.camera_frame_problem`).

    Returns:
        Message counts per topic.

    Raises:
        ExportError: see :func:`collect_frames`; a frame name that tf2 cannot take; picks whose
            base poses were recorded in differently named frames (without ``base_frame``); a
            base frame named as the camera frame; a recorded ``camera_to_base`` that is not rigid.
    """
    from mcap.writer import CompressionType, Writer

    from apple_cli.camera import pose_in_frame
    from apple_cli.fileio import atomic_output
    from apple_cli.handeye import camera_frame_problem
    from apple_cli.pipeline import read_pick, read_regions_cloud

    for what, name in (("camera", camera_frame), ("base", base_frame)):
        if name is not None or what == "camera":
            require_frame_id(name, what, ExportError)
    ts = _typestore()
    T = ts.types
    frames, cameras = collect_frames(folders, log)
    picks_read = {pick: read_pick(pick, ExportError) for info in frames.values() for _, pick in info["clouds"]
                  if pick.is_file()}
    names, recorded_matrix = (set(), None) if camera_to_base is not None else _recorded_base(picks_read)
    if camera_to_base is not None and log is not None:
        note = calibration_change_note(picks_read, camera_to_base)
        if note:
            log(note)
    if base_frame is None:
        if len(names) > 1:
            listed = ", ".join(sorted(n or "unnamed" for n in names))
            raise ExportError(f"the picks' base poses are in differently named frames ({listed}): "
                              f"name one with --base-frame, or give --camera-to-base")
        base_frame = next(iter(names), None) or BASE_FRAME
    if base_frame == camera_frame:  # tf2 drops a transform from a frame to itself
        raise ExportError(f"the camera and base frames are both {camera_frame!r}: the base-frame picks would be "
                          f"drawn in the camera's frame; name them apart (--camera-frame, --base-frame)")
    if log is not None and (problem := camera_frame_problem(camera_frame)):
        log(f"the camera frame {camera_frame!r} is, by realsense-ros's names, {problem}, not the colour camera's "
            f"optical frame (x right, y down, z forward) that the clouds and picks are in: where tf holds a frame "
            f"of that name, Foxglove draws them turned or shifted; name the optical one (e.g. {CAMERA_FRAME})")
    tf_matrix = camera_to_base if camera_to_base is not None else recorded_matrix
    counts: dict[str, int] = defaultdict(int)
    colour_frames = _colour_frames(frames, cameras, log) if images else {}
    colour_cameras = _colour_cameras(cameras)
    with atomic_output(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="apple-suction")
        channels = {}

        def channel(key, msgtype):
            if key not in channels:
                text, _ = ts.generate_msgdef(msgtype, ros_version=2)
                sid = w.register_schema(name=msgtype, encoding="ros2msg", data=text.encode())
                channels[key] = (w.register_channel(topic=TOPICS[key], message_encoding="cdr", schema_id=sid), msgtype)
            return channels[key]

        def put(key, msgtype, msg, stamp):
            cid, mt = channel(key, msgtype)
            w.add_message(channel_id=cid, log_time=stamp, publish_time=stamp, data=ts.serialize_cdr(msg, mt),
                          sequence=counts[key])
            counts[key] += 1

        if tf_matrix is not None and frames:  # for Foxglove and RViz, the two frames in one view
            stamp = min(info["stamp_ns"] for info in frames.values())
            put("tf_static", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[
                _transform_stamped(ts, stamp, base_frame, camera_frame, tf_matrix)]), stamp)
        # a camera on the arm: where regions put it at each frame, on /tf
        moving = _moving_camera_poses(frames, picks_read) if tf_matrix is None and camera_to_base is None else {}
        for (rec, index), info in frames.items():
            stamp = info["stamp_ns"]
            header = _header(ts, stamp, camera_frame)
            if (rec, index) in moving:
                put("tf", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[
                    _transform_stamped(ts, stamp, base_frame, camera_frame, moving[(rec, index)])]), stamp)
            img = colour_frames.get((rec, index))
            if img is not None:
                h, wd = img.shape[:2]
                put("image", "sensor_msgs/msg/Image", T["sensor_msgs/msg/Image"](
                    header=header, height=h, width=wd, encoding="rgb8", is_bigendian=0, step=wd * 3,
                    data=np.ascontiguousarray(img).ravel()), stamp)
            if info["boxes"]:
                put("annotations", "foxglove_msgs/msg/ImageAnnotations",
                    _annotations(ts, stamp, info["boxes"], picks_read, colour_cameras.get(rec), info["tracks"]),
                    stamp)
            chunks, picks, ids = [], [], []
            for ply, pick in info["clouds"]:
                c = read_regions_cloud(ply, ExportError)
                chunks.append(pack_cloud(c.points, c.colors, c.extra["radius"], c.extra["label"]))
                doc = picks_read.get(pick, {})
                if doc.get("status") == "ok":
                    if camera_to_base is not None:  # the transform given here, over what regions used
                        for d in [doc] + doc.get("alternatives", []):
                            d["base"] = pose_in_frame(camera_to_base, d["position"], d["approach"],
                                                      d["orientation_xyzw"])
                    picks.append(doc)
                    ids.append(info["tracks"].get(pick))
            data = b"".join(chunks)
            n = len(data) // POINT_STEP
            fields = [T["sensor_msgs/msg/PointField"](name=nm, offset=off, datatype=dt, count=1)
                      for nm, off, dt in POINT_FIELDS]
            put("cloud", "sensor_msgs/msg/PointCloud2", T["sensor_msgs/msg/PointCloud2"](
                header=header, height=1, width=n, fields=fields, is_bigendian=False, point_step=POINT_STEP,
                row_step=POINT_STEP * n, data=np.frombuffer(data, np.uint8), is_dense=True), stamp)
            cup_d = next((p["cup"]["diameter_mm"] / 1000.0 for p in picks), 0.03)
            for doc in picks:
                put("pick", "geometry_msgs/msg/PoseStamped", T["geometry_msgs/msg/PoseStamped"](
                    header=header, pose=_pose(ts, doc["position"], doc["orientation_xyzw"])), stamp)
            others = [a for d in picks for a in d.get("alternatives", [])]
            if others:
                put("alternatives", "geometry_msgs/msg/PoseArray", T["geometry_msgs/msg/PoseArray"](
                    header=header, poses=[_pose(ts, a["position"], a["orientation_xyzw"]) for a in others]), stamp)
            put("markers", "visualization_msgs/msg/MarkerArray", _markers(ts, header, picks, cup_d, False, ids), stamp)
            base_picks = [d for d in picks if "base" in d]
            base_ids = [i for d, i in zip(picks, ids) if "base" in d]
            if camera_to_base is not None or base_picks:
                bh = _header(ts, stamp, base_frame)
                for doc in base_picks:
                    put("base_pick", "geometry_msgs/msg/PoseStamped", T["geometry_msgs/msg/PoseStamped"](
                        header=bh, pose=_pose(ts, doc["base"]["position"], doc["base"]["orientation_xyzw"])), stamp)
                base_others = [a["base"] for d in base_picks for a in d.get("alternatives", []) if "base" in a]
                if base_others:
                    put("base_alternatives", "geometry_msgs/msg/PoseArray", T["geometry_msgs/msg/PoseArray"](
                        header=bh, poses=[_pose(ts, a["position"], a["orientation_xyzw"]) for a in base_others]),
                        stamp)
                put("base_markers", "visualization_msgs/msg/MarkerArray",
                    _markers(ts, bh, base_picks, cup_d, True, base_ids), stamp)
        w.finish()
    return {TOPICS[k]: v for k, v in counts.items()}


def _colour_cameras(cameras: dict) -> dict:
    """Each recording's colour :class:`~apple_cli.camera.Intrinsics` from detect's
    ``camera.json`` (photos have none)."""
    from apple_cli.camera import Intrinsics

    return {name: Intrinsics.from_dict(cam["color_intrinsics"]) for name, cam in cameras.items()
            if "color_intrinsics" in cam}  # read_camera_recordings checked them


def _recorded_base(docs: dict) -> tuple[set, np.ndarray | None]:
    """The names of the base frames that the picks' base poses were recorded in (``pick.json``'s
    ``base_frame``, from the calibration ``regions`` read; None for an unnamed one) and the
    ``camera_to_base`` they were all carried by (None when they disagree or some have none).

    Args:
        docs: the ``pick.json`` documents by path.

    Raises:
        ExportError: a ``camera_to_base`` that is not a rigid 4x4 (the file named).
    """
    named = {doc.get("base_frame") for doc in docs.values() if "base" in doc}  # None: an unnamed frame
    # a pick made without a calibration (None) leaves no transform they all share
    matrices = {None if m is None else tuple(map(tuple, m)) for m in _recorded_matrices(docs).values()}
    shared = next(iter(matrices)) if len(matrices) == 1 else None
    return named, None if shared is None else np.array(shared, dtype=float)


def _moving_camera_poses(frames: dict, docs: dict) -> dict:
    """For picks that ``regions`` carried to the base through a moving camera (a recording's
    tf), the camera's pose at each frame: ``{(recording, frame): 4x4}`` when the picks of every
    frame agree on theirs (one pose a frame), else empty.

    Raises:
        ExportError: a recorded ``camera_to_base`` that is not a rigid 4x4.
    """
    matrices = _recorded_matrices(docs)
    poses = {}
    for key, info in frames.items():
        mine = {None if matrices.get(pick) is None else tuple(map(tuple, matrices[pick]))
                for _, pick in info["clouds"] if pick in matrices}
        if len(mine) > 1 or None in mine:
            return {}
        if mine:
            poses[key] = np.array(next(iter(mine)), dtype=float)
    return poses if len({tuple(m.ravel()) for m in poses.values()}) > 1 else {}


def _recorded_matrices(docs: dict) -> dict:
    """Each ``pick.json``'s recorded ``camera_to_base`` as a 4x4 array, None for a pick made
    without a calibration, by path.

    Raises:
        ExportError: one that is not a rigid 4x4 (the file named).
    """
    from apple_cli.camera import rigid_transform_problem

    out = {}
    for pick, doc in docs.items():
        if "camera_to_base" in doc:
            if problem := rigid_transform_problem(doc["camera_to_base"]):
                raise ExportError(f"{pick}: camera_to_base: {problem}")
        out[pick] = np.asarray(doc["camera_to_base"], float) if "camera_to_base" in doc else None
    return out


def calibration_change_note(docs: dict, camera_to_base: np.ndarray) -> str | None:
    """What to say when the picks' base poses were recorded by another ``camera_to_base`` than
    the one given to the export (a calibration redone since ``regions``): the export's base poses
    then disagree with ``regions.csv``'s and the ``pick.json`` files'. None when they agree
    (0.1 mm, 0.01 deg) or recorded none.

    Args:
        docs: the ``pick.json`` documents by path.
        camera_to_base: the 4x4 given to the export.

    Returns:
        The note, or None.

    Raises:
        ExportError: a recorded ``camera_to_base`` that is not a rigid 4x4 (the file named).
    """
    from apple_cli.camera import transform_difference

    moved, turned, changed = 0.0, 0.0, 0
    recorded = [m for m in _recorded_matrices(docs).values() if m is not None]
    for m in recorded:
        shift, angle = transform_difference(m, camera_to_base)
        if shift > 1e-4 or angle > 0.01:
            changed += 1
            moved, turned = max(moved, shift), max(turned, angle)
    if not changed:
        return None
    return (f"{changed} of {len(recorded)} pick(s) got their base poses from another camera_to_base in regions (up "
            f"to {moved * 1e3:.1f} mm and {turned:.2f} deg from this --camera-to-base): the export's base poses follow "
            f"this one, regions.csv's and the pick.json files' do not (rerun regions --camera-to-base to match)")


def _transform_stamped(ts, stamp_ns: int, parent: str, child: str, matrix: np.ndarray):
    """A geometry_msgs/TransformStamped of a 4x4: ``child``'s pose in ``parent``."""
    from apple_cli.camera import rotation_to_quaternion

    T = ts.types
    m = np.asarray(matrix, dtype=float)
    q = rotation_to_quaternion(m[:3, :3])
    return T["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, stamp_ns, parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=float(m[0, 3]), y=float(m[1, 3]), z=float(m[2, 3])),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))


def _colour_frames(frames: dict, cameras: dict, log=None) -> dict:
    """The colour image of every exported frame, reading each recording (or photo) once; ``log``
    hears of one that cannot be read."""
    from apple_cli.imagecodec import read_photo, unreadable
    from apple_cli.recordings import RecordingError, open_recording

    wanted: dict[str, set] = defaultdict(set)
    for rec, index in frames:
        wanted[rec].add(index)
    out = {}
    for rec, indices in wanted.items():
        cam = cameras.get(rec, {})
        if not cam:
            continue
        if cam.get("image"):  # a photo: its one frame
            img, said = read_photo(cam["path"])
            if img is not None:
                out[(rec, 0)] = img
            elif log:  # moved or changed since detect
                log(f"{rec}: exported without its image: " + unreadable(f"{cam['path']}: not a readable image", said))
            continue
        try:
            with open_recording(cam["path"]) as r:
                for f in r.frames(min(indices), max(indices) + 1):
                    if f.index in indices:
                        out[(rec, f.index)] = f.color
        except (RecordingError, OSError) as exc:  # the recording moved: export without its images
            if log:  # a recording cut short since gave its first frames
                missing = sum((rec, i) not in out for i in indices)
                log(f"{rec}: {missing} of {len(indices)} frame(s) exported without their colour image: "
                    f"{one_line(exc)}")
    return out
