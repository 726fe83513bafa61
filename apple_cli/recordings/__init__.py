"""Recordings in, :class:`Frame` s out.

One entry point, :func:`open_recording`, for librealsense ``.bag`` files, ROS1 bags of the
realsense-ros driver, rosbag2 folders (mcap or sqlite3 storage) and bare ``.mcap`` files.
"""

from __future__ import annotations

from pathlib import Path

from apple_cli.inputkind import RECORDING_SUFFIXES, recording_suffix_problem
from apple_cli.recordings.base import (RecordingError, RosRecording, TopicOverrides, TopicPlan, duration_s,
                                       frame_from_messages, open_any_reader)
from apple_cli.recordings.frame import Frame, RecordingSummary, StreamSummary, TopicListing
from apple_cli.recordings.realsense_bag import is_realsense_layout, plan_realsense_topics, write_realsense_bag
from apple_cli.recordings.ros_driver import plan_driver_topics, write_ros2_recording

__all__ = ["Frame", "RecordingError", "RecordingSummary", "StreamSummary", "TopicListing", "TopicOverrides",
           "TopicPlan", "frame_from_messages", "has_camera_images", "list_topics", "open_recording",
           "write_realsense_bag", "write_ros2_recording", "RECORDING_SUFFIXES"]

IMAGE_TYPES = frozenset({"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"})


def recording_format(path: Path, topics) -> str:
    """Which kind of recording a file is.

    Args:
        path: the recording.
        topics: its topic names (a ``.bag`` of librealsense's layout is told by them).

    Returns:
        ``realsense-bag``, ``ros1-bag``, ``rosbag2`` or ``mcap``.
    """
    if path.is_dir() or path.suffix == ".db3":
        return "rosbag2"
    if path.suffix == ".mcap":
        return "mcap"
    return "realsense-bag" if is_realsense_layout(topics) else "ros1-bag"


def _require_recording_suffix(path: Path) -> None:
    if (problem := recording_suffix_problem(path)) is not None:
        raise RecordingError(f"{path}: {problem}")


def list_topics(path: str | Path) -> TopicListing:
    """Every topic of a recording with its message type and count, from its index alone.

    Args:
        path: a ``.bag``, a ``.mcap`` or a rosbag2 folder.

    Returns:
        A :class:`TopicListing`.

    Raises:
        RecordingError: a missing, foreign or unreadable recording.
    """
    path = Path(path)
    _require_recording_suffix(path)
    reader = open_any_reader(path)
    try:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {t: sum(c.msgcount for c in reader.connections if c.topic == t) for t in types}
        return TopicListing(str(path), recording_format(path, set(types)), duration_s(reader), types, counts)
    finally:
        reader.close()


def has_camera_images(listing: TopicListing) -> bool:
    """Whether a recording holds camera images.

    Args:
        listing: its :func:`list_topics`.

    Returns:
        True where any topic carries images (raw or compressed).
    """
    return any(t in IMAGE_TYPES for t in listing.types.values())


def open_recording(path: str | Path, overrides: TopicOverrides | None = None) -> RosRecording:
    """Open a recording and decide which topics carry colour, depth and calibration.

    Args:
        path: a ``.bag``, a ``.mcap`` or a rosbag2 folder.
        overrides: topics named by the user.

    Returns:
        A :class:`RosRecording` (a context manager) with ``summary()`` and ``frames()``.

    Raises:
        RecordingError: missing, truncated, unindexed or foreign files; no image topics; one
            topic for both colour and depth.
    """
    path = Path(path)
    _require_recording_suffix(path)
    reader = open_any_reader(path)
    try:
        topics = {c.topic for c in reader.connections}
        fmt = recording_format(path, topics)
        plan_topics = plan_realsense_topics if fmt == "realsense-bag" else plan_driver_topics
        try:
            plan = plan_topics(topics, overrides or TopicOverrides())
        except RecordingError as exc:
            raise RecordingError(f"{path}: {exc}") from exc
        if plan.color == plan.depth:  # every message would be taken for depth: no frame at all
            raise RecordingError(f"{path}: colour and depth would both be read from {plan.color}: "
                                 f"--color-topic and --depth-topic must name different topics")
        return RosRecording(path, fmt, reader, plan)
    except BaseException:
        reader.close()
        raise
