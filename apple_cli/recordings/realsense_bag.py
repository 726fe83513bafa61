"""librealsense ``.bag`` files (ROS1 bag 2.0, the layout of librealsense's ros_file_format.h).

Reader side: :func:`plan_realsense_topics` picks the topics of the first device's colour and
depth streams. Writer side: :func:`write_realsense_bag` records frames in the same layout
(file version 3), optionally the >= 2.49 layout (Image frame_id "1" and the depth unit appended
after the data).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Iterable

import numpy as np

from apple_cli.camera import Extrinsic, Intrinsics
from apple_cli.recordings.base import RecordingError, TopicOverrides, TopicPlan, find_topic

STREAM_INFO_MSG = """uint32 fps
string encoding
bool is_recommended
"""


def is_realsense_layout(topics) -> bool:
    """Whether a ``.bag`` is librealsense's own recording.

    Args:
        topics: its topic names.

    Returns:
        True when they follow librealsense's ``/device_<d>/sensor_<s>/...`` layout.
    """
    return any(t.startswith("/device_") for t in topics)


def plan_realsense_topics(topics, overrides: TopicOverrides) -> TopicPlan:
    """The topics of the first Color and Depth streams (or those the user named).

    Args:
        topics: the recording's topic names.
        overrides: topics the user named.

    Returns:
        The :class:`~apple_cli.recordings.base.TopicPlan`.

    Raises:
        RecordingError: a stream is missing (the message lists the image topics present), or a
            camera namespace was named.
    """
    if overrides.camera is not None:
        raise RecordingError("--camera picks a realsense-ros namespace; a librealsense .bag holds one camera")
    color = overrides.color or find_topic(topics, [r"^/device_\d+/sensor_\d+/Color_\d+/image/data$"])
    depth = overrides.depth or find_topic(topics, [r"^/device_\d+/sensor_\d+/Depth_\d+/image/data$"])
    _require(topics, color, depth)
    cbase = color.rsplit("/image/data", 1)[0]
    dbase = depth.rsplit("/image/data", 1)[0]
    sensor = dbase.rsplit("/", 1)[0]
    return TopicPlan(
        color=color, depth=depth,
        color_info=overrides.color_info or f"{cbase}/info/camera_info",
        depth_info=overrides.depth_info or f"{dbase}/info/camera_info",
        extrinsic=f"{cbase}/tf/0",
        depth_units=f"{sensor}/option/Depth Units/value",
        stream_info={"color": f"{cbase}/info", "depth": f"{dbase}/info"},
        file_version="/file_version",
        stamp_from_header=False,  # bag time: header stamps mix device clocks
    )


def _require(topics, color, depth) -> None:
    images = sorted(t for t in topics if "image" in t.lower())
    for name, topic in (("colour", color), ("depth", depth)):
        if topic is None or topic not in topics:
            present = ", ".join(images) if images else f"none (the recording has {_topic_list(topics)})"
            what = f"topic {topic!r} not found" if topic else f"no {name} image topic"
            raise RecordingError(f"{what}; image topics present: {present}")


def _topic_list(topics, most: int = 8) -> str:
    """A few of ``topics`` for a message: which recording a user passed by mistake shows in them
    (a force test's wrench and pressure topics, say)."""
    names = sorted(topics)
    if not names:
        return "no topics"
    more = f" and {len(names) - most} more" if len(names) > most else ""
    return "topics " + ", ".join(names[:most]) + more


def _camera_info(ts, intr: Intrinsics, frame_id: str = "", ros2: bool = False):
    CameraInfo = ts.types["sensor_msgs/msg/CameraInfo"]
    ROI = ts.types["sensor_msgs/msg/RegionOfInterest"]
    k = np.array([intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1], dtype=np.float64)
    p = np.array([intr.fx, 0, intr.cx, 0, 0, intr.fy, intr.cy, 0, 0, 0, 1, 0], dtype=np.float64)
    args = dict(height=intr.height, width=intr.width, distortion_model=intr.model,
                binning_x=0, binning_y=0, roi=ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    mats = dict(d=np.asarray(intr.coeffs, dtype=np.float64), k=k, r=np.eye(3).ravel(), p=p)
    if not ros2:
        mats = {key.upper(): v for key, v in mats.items()}
    return CameraInfo(header=header_msg(ts, 0, frame_id, ros2), **args, **mats)


def header_msg(ts, stamp_ns: int, frame_id: str, ros2: bool, seq: int = 0):
    """A std_msgs Header.

    Args:
        ts: the rosbags typestore that builds it.
        stamp_ns: its stamp (ns).
        frame_id: its frame.
        ros2: ROS 2's Header (without ``seq``) instead of ROS 1's.
        seq: ROS 1's sequence number.

    Returns:
        The message.
    """
    Time = ts.types["builtin_interfaces/msg/Time"]
    return ts.types["std_msgs/msg/Header"](**({} if ros2 else {"seq": seq}), frame_id=frame_id,
                                           stamp=Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000))


def image_msg(ts, stamp_ns: int, array: np.ndarray, encoding: str, frame_id: str, ros2: bool, seq: int = 0):
    """A sensor_msgs Image.

    Args:
        ts, stamp_ns, frame_id, ros2, seq: as :func:`header_msg`.
        array: uint8 (H, W, C) or uint16 (H, W), written little-endian.
        encoding: the image's encoding (``rgb8``, ``16UC1``, ``mono16``...).

    Returns:
        The message.
    """
    h, w = array.shape[:2]
    data = np.ascontiguousarray(array).view(np.uint8).ravel()
    return ts.types["sensor_msgs/msg/Image"](header=header_msg(ts, stamp_ns, frame_id, ros2, seq), height=h, width=w,
                                             encoding=encoding, is_bigendian=0, step=data.size // h, data=data)


def write_realsense_bag(path: str | Path, frames: Iterable[tuple[int, np.ndarray, np.ndarray]],
                        color_intrinsics: Intrinsics, depth_intrinsics: Intrinsics,
                        depth_to_color: Extrinsic, depth_units: float = 0.001, fps: int = 30,
                        new_format: bool = False) -> None:
    """Record frames as a librealsense bag (LZ4 chunks).

    Args:
        path: the ``.bag`` to write (atomically: a temporary name, then renamed).
        frames: ``(stamp_ns, color RGB uint8, depth uint16 in depth units)`` in time order;
            stamps are bag times (librealsense starts at 0).
        color_intrinsics, depth_intrinsics, depth_to_color: the cameras.
        depth_units: metres per depth unit.
        fps: nominal rate stored in StreamInfo.
        new_format: the librealsense >= 2.49 Image layout.
    """
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    from apple_cli.fileio import atomic_path

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg(STREAM_INFO_MSG, "realsense_msgs/msg/StreamInfo"))
    with atomic_path(path) as tmp:
        writer = Writer(tmp)
        writer.set_compression(Writer.CompressionFormat.LZ4)
        with writer:
            def conn(topic, msgtype):
                return writer.add_connection(topic, msgtype, typestore=ts)

            def put(c, t, msg):
                writer.write(c, t, ts.serialize_ros1(msg, c.msgtype))

            T = ts.types
            put(conn("/file_version", "std_msgs/msg/UInt32"), 1, T["std_msgs/msg/UInt32"](data=3))
            streams = (("sensor_0/Depth_0", depth_intrinsics, "mono16", Extrinsic()),
                       ("sensor_1/Color_0", color_intrinsics, "rgb8", depth_to_color))
            image_conns = {}
            for base, intr, enc, ext in streams:
                b = f"/device_0/{base}"
                put(conn(f"{b}/info", "realsense_msgs/msg/StreamInfo"), 1,
                    T["realsense_msgs/msg/StreamInfo"](fps=fps, encoding=enc, is_recommended=True))
                put(conn(f"{b}/info/camera_info", "sensor_msgs/msg/CameraInfo"), 1, _camera_info(ts, intr))
                q = ext.quaternion_xyzw()
                tr = np.asarray(ext.translation, dtype=float)
                put(conn(f"{b}/tf/0", "geometry_msgs/msg/Transform"), 1, T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](x=tr[0], y=tr[1], z=tr[2]),
                    rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))
                image_conns[enc] = conn(f"{b}/image/data", "sensor_msgs/msg/Image")
            put(conn("/device_0/sensor_0/option/Depth Units/value", "std_msgs/msg/Float32"), 1,
                T["std_msgs/msg/Float32"](data=depth_units))
            tail = struct.pack("<f", depth_units)
            frame_id = "1" if new_format else "0"
            for seq, (stamp, color, depth) in enumerate(frames):
                t = int(stamp)
                for enc, arr in (("mono16", depth.astype("<u2")), ("rgb8", color)):
                    raw = ts.serialize_ros1(image_msg(ts, t, arr, enc,
                                                      frame_id, ros2=False, seq=seq), "sensor_msgs/msg/Image")
                    if new_format:
                        raw = bytes(raw) + tail
                    writer.write(image_conns[enc], t, raw)
