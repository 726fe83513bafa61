"""Recordings of the realsense-ros driver: ROS1 bags and ROS2 rosbag2/MCAP.

Reader side: :func:`plan_driver_topics` finds ``<ns>/color/image_raw`` (or its ``/compressed``
twin), aligned depth when recorded, else raw depth plus ``<ns>/extrinsics/depth_to_color``, for
the ``/camera/camera/...`` and ``/camera/...`` namespaces. Writer side:
:func:`write_ros2_recording` records frames as realsense2_camera does, to a rosbag2 folder
with MCAP storage (its ``.mcap`` file also opens on its own).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Iterable

import numpy as np

from apple_cli.camera import Extrinsic, Intrinsics
from apple_cli.fileio import write_errors_named
from apple_cli.recordings.base import RecordingError, TopicOverrides, TopicPlan, find_topic
from apple_cli.recordings.images import encode_compressed_depth, png_bytes
from apple_cli.recordings.realsense_bag import _camera_info, _require, header_msg, image_msg

EXTRINSICS_MSG = """float64[9] rotation
float64[3] translation
"""


def _sibling_info(image_topic: str) -> str:
    """``/a/b/image_raw`` and ``/a/b/image_raw/compressed`` -> ``/a/b/camera_info``."""
    parts = image_topic.split("/")
    if parts[-1] in ("compressed", "compressedDepth"):
        parts = parts[:-1]
    return "/".join(parts[:-1] + ["camera_info"])


_COLOR_IMAGE = re.compile(r"^(.*)/color/image\w*(/compressed)?$")
_POINTS = re.compile(r"^(.*)/depth/color/points$")  # realsense-ros's PointCloud2 (pointcloud.enable)
_DEPTH_IMAGE = re.compile(r"^(.*)/(?:depth|aligned_depth_to_color)/image\w*(/compressed|/compressedDepth)?$")


def camera_namespaces(topics) -> list[str]:
    """The realsense-ros cameras of a recording.

    Args:
        topics: its topic names.

    Returns:
        The namespace of each colour image topic (``/cam_left/camera/color/image_raw`` ->
        ``/cam_left/camera``; ``""`` at the root), sorted.
    """
    return sorted({m.group(1) for m in map(_COLOR_IMAGE.match, topics) if m})


def _under(topics: set, camera: str, cameras: list[str]) -> set:
    """The topics of ``camera``'s namespace, without those of other cameras nested in it."""
    others = [c for c in cameras if c != camera and c.startswith(camera + "/")]
    return {t for t in topics if t.startswith(camera + "/") and not any(t.startswith(o + "/") for o in others)}


def plan_driver_topics(topics, overrides: TopicOverrides) -> TopicPlan:
    """Pick colour, depth, their camera_info and the extrinsic among realsense-ros topics.

    With several colour cameras recorded, every topic is found under one namespace: the one
    ``overrides.camera`` names, else the first colour image's (so the depth of one camera is
    never paired with the colour of another). With one, depth under its namespace comes before
    depth elsewhere (a second camera recording depth alone).

    Args:
        topics: the recording's topic names.
        overrides: topics (and ``camera``) the user named.

    Returns:
        The :class:`~apple_cli.recordings.base.TopicPlan`.

    Raises:
        RecordingError: colour or depth missing (the message lists the image topics present), or
            ``overrides.camera`` names no camera of the recording.
    """
    topics = all_topics = set(topics)
    cameras = camera_namespaces(topics)
    # every namespace with images (a second camera may record depth alone)
    spaces = sorted(set(cameras) | {m.group(1) for m in map(_DEPTH_IMAGE.match, topics) if m})
    camera = None
    if overrides.camera is not None:
        camera = "/" + overrides.camera.strip("/") if overrides.camera.strip("/") else ""
        if camera not in cameras:
            raise RecordingError(f"no camera {camera or '/'!r}: the recording's colour images are under "
                                 f"{', '.join(repr(c or '/') for c in cameras) or 'no namespace'}")
        topics = _under(topics, camera, spaces)
    color = overrides.color or find_topic(topics, [r"/color/image_raw$", r"/color/image_rect_raw$",
                                                   r"/color/image_raw/compressed$", r"/color/image\w*$"])
    match = _COLOR_IMAGE.match(color) if camera is None and color is not None and len(spaces) > 1 else None
    if match:
        own = _under(topics, match.group(1), spaces)
        if len(cameras) > 1:  # several colour cameras: all from the first one's namespace
            camera, topics = match.group(1), own
        elif any(map(_DEPTH_IMAGE.match, own)):  # one: its own depth before another namespace's
            topics = own
    topics = topics | ({overrides.color, overrides.depth} & all_topics)  # named topics count wherever they are
    # raw images first; image_transport's compressed twins when only they were recorded
    aligned_topic = find_topic(topics, [r"/aligned_depth_to_color/image_raw$",
                                        r"/aligned_depth_to_color/image_raw/compressedDepth$"])
    depth = overrides.depth or aligned_topic or find_topic(
        topics, [r"/depth/image_rect_raw$", r"/depth/image_raw$", r"/depth/image\w*$",
                 r"/depth/image_rect_raw/compressedDepth$", r"/depth/image\w*/compressedDepth$",
                 r"/depth/image\w*/compressed$"])
    try:
        _require(topics, color, depth)
    except RecordingError as exc:
        from apple_cli.export import EXPORT_KIND, written_by_export

        if written_by_export(all_topics):  # its colour image has no depth beside it
            raise RecordingError(f"{EXPORT_KIND}, not a recording: info lists its topics") from None
        points = sorted(t for t in topics if _POINTS.match(t))
        if color is not None and depth is None and points:  # pointcloud.enable:=true recorded instead
            raise RecordingError(f"{exc}; {points[0]} holds the driver's point cloud (PointCloud2), which detect "
                                 f"does not read: record the depth image too, best aligned to the colour camera "
                                 f"(align_depth.enable:=true, {points[0].split('/depth/')[0]}/aligned_depth_to_color/"
                                 f"image_raw)") from None
        if camera is None:
            raise
        raise RecordingError(f"camera {camera or '/'!r}: {exc}") from None
    aligned = "aligned_depth_to_color" in depth
    extr = None
    if not aligned:
        prefix = depth.split("/depth/")[0] if "/depth/" in depth else ""
        extr = find_topic(topics, [rf"^{prefix}/extrinsics/depth_to_color$", r"/extrinsics/depth_to_color$"])
    return TopicPlan(
        color=color, depth=depth,
        color_info=overrides.color_info or _sibling_info(color),
        depth_info=overrides.depth_info or _sibling_info(depth),
        depth_aligned=aligned, extrinsic=extr, stamp_from_header=True,
        cameras=cameras, camera=camera if len(cameras) > 1 else None,
        note=(f"{len(cameras)} cameras recorded ({', '.join(cameras)}); read {camera} (--camera picks another)"
              if len(cameras) > 1 and overrides.camera is None else None),
    )


def compressed_image_msg(ts, stamp_ns: int, fmt: str, data: bytes, frame_id: str):
    """A ROS 2 sensor_msgs CompressedImage.

    Args:
        ts: the rosbags typestore that builds it.
        stamp_ns: its stamp (ns).
        fmt: its ``format`` (``png``, ``16UC1; compressedDepth png``...).
        data: the compressed bytes.
        frame_id: its frame.

    Returns:
        The message.
    """
    return ts.types["sensor_msgs/msg/CompressedImage"](header=header_msg(ts, stamp_ns, frame_id, ros2=True),
                                                       format=fmt, data=np.frombuffer(data, dtype=np.uint8))


def write_ros2_recording(path: str | Path, frames: Iterable[tuple[int, np.ndarray, np.ndarray]],
                         color_intrinsics: Intrinsics, depth_intrinsics: Intrinsics,
                         depth_to_color: Extrinsic, namespace: str = "/camera/camera",
                         compressed: bool = False, depth_codec: str = "png", aligned: bool = False) -> Path:
    """Record frames as realsense2_camera topics into a rosbag2 folder with MCAP storage.

    Args:
        path: the folder to create (atomically: built under a temporary name, then renamed).
        frames: ``(stamp_ns, color RGB uint8, depth uint16 mm)`` in time order.
        color_intrinsics, depth_intrinsics, depth_to_color: the cameras.
        namespace: topic prefix (``/camera/camera`` for realsense-ros 4.x).
        compressed: record image_transport's compressed topics instead of the raw images, as
            a recording made over a network often has: ``color/image_raw/compressed`` (PNG,
            lossless, where the driver's default is JPEG) and
            ``depth/image_rect_raw/compressedDepth`` (``16UC1; compressedDepth png``).
        depth_codec: with ``compressed``, the compressedDepth codec: ``png`` (the transport's
            default) or ``rvl`` (its faster one, ROS 2 Humble on).
        aligned: the depths are in the colour camera already, recorded as the driver's
            ``aligned_depth_to_color/image_raw`` with the colour camera's info (as
            ``align_depth.enable:=true`` publishes them; ``depth_intrinsics`` is then unused).

    Returns:
        The path of the ``.mcap`` file inside the folder.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(EXTRINSICS_MSG, "realsense2_camera_msgs/msg/Extrinsics"))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    staging = tmpdir / path.name
    try:
        with write_errors_named(path), Writer(staging, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            def conn(topic, msgtype):
                return writer.add_connection(f"{namespace}/{topic}", msgtype, typestore=ts)

            def put(c, t, msg):
                writer.write(c, t, ts.serialize_cdr(msg, c.msgtype))

            kind = ("sensor_msgs/msg/CompressedImage", "/compressed", "/compressedDepth") if compressed else \
                ("sensor_msgs/msg/Image", "", "")
            depth_ns, depth_frame = (("aligned_depth_to_color", "camera_color_optical_frame") if aligned else
                                     ("depth", "camera_depth_optical_frame"))
            depth_camera = color_intrinsics if aligned else depth_intrinsics
            c_img = conn(f"color/image_raw{kind[1]}", kind[0])
            d_img = conn(f"{depth_ns}/image_{'raw' if aligned else 'rect_raw'}{kind[2]}", kind[0])
            c_info = conn("color/camera_info", "sensor_msgs/msg/CameraInfo")
            d_info = conn(f"{depth_ns}/camera_info", "sensor_msgs/msg/CameraInfo")
            c_ext = conn("extrinsics/depth_to_color", "realsense2_camera_msgs/msg/Extrinsics")
            first = True
            for stamp, color, depth in frames:
                t = int(stamp)
                if first:
                    put(c_ext, t, ts.types["realsense2_camera_msgs/msg/Extrinsics"](
                        rotation=np.asarray(depth_to_color.rotation, dtype=np.float64).ravel(order="F"),
                        translation=np.asarray(depth_to_color.translation, dtype=np.float64)))
                    first = False
                put(c_info, t, _camera_info(ts, color_intrinsics, "camera_color_optical_frame", ros2=True))
                put(d_info, t, _camera_info(ts, depth_camera, depth_frame, ros2=True))
                if compressed:
                    put(c_img, t, compressed_image_msg(ts, t, "rgb8; png compressed bgr8", png_bytes(color[:, :, ::-1]),
                                                       "camera_color_optical_frame"))
                    put(d_img, t, compressed_image_msg(ts, t, f"16UC1; compressedDepth {depth_codec}",
                                                       encode_compressed_depth(depth, depth_codec), depth_frame))
                else:
                    put(c_img, t, image_msg(ts, t, color, "rgb8", "camera_color_optical_frame", ros2=True))
                    put(d_img, t, image_msg(ts, t, depth.astype("<u2"), "16UC1", depth_frame, ros2=True))
        if path.exists():
            shutil.rmtree(path)
        os.replace(staging, path)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return path / f"{path.name}.mcap"
