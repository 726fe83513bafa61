"""What a recording yields: typed frames and a summary."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from apple_cli.camera import Extrinsic, Intrinsics, register_depth_to_color


@dataclass
class Frame:
    """One colour image with the depth image nearest to it in time.

    Attributes:
        index: position among the recording's frames, from 0.
        stamp_ns: the colour image's stamp.
        depth_stamp_ns: the paired depth image's stamp.
        color: (H, W, 3) uint8 RGB.
        depth: depth as recorded, metres float32, 0 = invalid (in the depth camera unless
            ``aligned``).
        color_intrinsics, depth_intrinsics: the two cameras.
        depth_to_color: ``p_color = R p_depth + t``.
        aligned: True when ``depth`` is already in the colour camera (aligned topic).
    """

    index: int
    stamp_ns: int
    depth_stamp_ns: int
    color: np.ndarray
    depth: np.ndarray
    color_intrinsics: Intrinsics
    depth_intrinsics: Intrinsics
    depth_to_color: Extrinsic
    aligned: bool = False
    _registered: np.ndarray | None = field(default=None, repr=False)

    @property
    def depth_in_color(self) -> np.ndarray:
        """Depth registered to the colour camera (metres, 0 = hole), computed once."""
        if self._registered is None:
            if self.aligned or (self.depth_to_color.is_identity()
                                and self.depth_intrinsics == self.color_intrinsics):
                self._registered = self.depth
            else:
                self._registered = register_depth_to_color(
                    self.depth, self.depth_intrinsics, self.color_intrinsics, self.depth_to_color)
        return self._registered


@dataclass
class StreamSummary:
    """One image stream of a recording, as ``info`` reports it.

    Attributes:
        name: ``"color"`` or ``"depth"``.
        topic: the image topic.
        encoding: the image encoding (or compressed format).
        frames: its message count.
        intrinsics: from its camera_info (None without one).
        fps: the recorded frame rate (librealsense's StreamInfo; None where none is recorded).
    """

    name: str
    topic: str
    encoding: str
    frames: int
    intrinsics: Intrinsics | None
    fps: float | None = None

    def as_dict(self) -> dict:
        """The ``info --json`` shape."""
        d = {"name": self.name, "topic": self.topic, "encoding": self.encoding,
             "width": None, "height": None, "frames": self.frames}
        intr = self.intrinsics.as_dict() if self.intrinsics else {}
        for key in ("width", "height", "fx", "fy", "cx", "cy", "distortion_model", "distortion"):
            d[key] = intr.get(key)
        d["fps"] = self.fps
        return d


@dataclass
class RecordingSummary:
    """What ``info`` prints about a recording.

    Attributes:
        path: the recording.
        format: ``realsense-bag``, ``ros1-bag``, ``rosbag2`` or ``mcap``.
        duration_s: from its first message to its last.
        depth_units_m: metres per depth unit (None: not recorded).
        streams: the colour and depth streams read.
        depth_to_color: the extrinsic (None for aligned depth or none recorded).
        depth_aligned: the depth is already registered to the colour camera.
        file_version: librealsense's file version (None for other recordings).
        topics: every topic.
        cameras: the realsense-ros namespaces with a colour image.
        camera: the one read, when there are several.
        other_sensors: sensor topics recorded beside the two read (infrared, IMU, other images,
            point clouds), each ``{"topic", "type", "messages"}``.
    """

    path: str
    format: str
    duration_s: float
    depth_units_m: float | None
    streams: list[StreamSummary]
    depth_to_color: Extrinsic | None
    depth_aligned: bool = False
    file_version: int | None = None
    topics: list[str] = field(default_factory=list)
    cameras: list[str] = field(default_factory=list)
    camera: str | None = None
    other_sensors: list[dict] = field(default_factory=list)

    def as_dict(self) -> dict:
        """The ``info --json`` shape (more keys than the contract asks for)."""
        return {
            "path": self.path, "format": self.format, "duration_s": self.duration_s,
            "depth_units_m": self.depth_units_m,
            "streams": [s.as_dict() for s in self.streams],
            "depth_to_color": self.depth_to_color.as_dict() if self.depth_to_color else None,
            "depth_aligned": self.depth_aligned,
            "file_version": self.file_version,
            "topics": self.topics,
            "cameras": self.cameras,
            "camera": self.camera,
            "other_sensors": self.other_sensors,
        }


@dataclass
class TopicListing:
    """What ``info`` prints about a recording without camera images (a pull test, say).

    Attributes:
        path: the recording.
        format: as :class:`RecordingSummary`'s.
        duration_s: from its first message to its last.
        types: topic -> message type.
        messages: topic -> message count.
    """

    path: str
    format: str
    duration_s: float
    types: dict[str, str]
    messages: dict[str, int]

    def as_dict(self) -> dict:
        """The ``info --json`` shape: ``streams`` is empty, ``topics`` as in a camera summary."""
        return {"path": self.path, "format": self.format, "duration_s": self.duration_s, "streams": [],
                "topics": sorted(self.types), "topic_types": dict(sorted(self.types.items())),
                "message_counts": dict(sorted(self.messages.items()))}
