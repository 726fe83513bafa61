"""The ``detect`` stage: recordings (or plain images) in, per-apple boxes, masks and clouds out.

Outputs under OUT: ``detections.csv`` (frame, stamp_ns, apple, x1, y1, x2, y2, score,
n_points, cloud), ``clouds/<rec>_f<frame:06d>_a<apple:02d>.ply``, ``masks/<rec>_f<frame:06d>.png``
and ``camera.json``.
"""

from __future__ import annotations

import csv
import io
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from apple_cli.camera import register_depth_to_color
from apple_cli.clouds import PLANE_DISTANCE_M, apple_cloud, fit_table_plane, height_map, plane_still_fits
from apple_cli.detect.mask import MIN_HEIGHT_M, box_padding, mask_window, verified_masks
from apple_cli.errors import AppleSuctionError, require_number
from apple_cli.imagecodec import read_photo, unreadable
from apple_cli.inputkind import IMAGE_SUFFIXES, recording_name, stage_file_note, stage_subfolder
from apple_cli.stage_tables import DETECTION_COLUMNS

if TYPE_CHECKING:
    from apple_cli.recordings.frame import Frame

MIN_CLOUD_POINTS = 30
# what detect names its files: masks/<rec>_f<frame>.png and clouds/<rec>_f<frame>_a<apple>.ply
_OUTPUT_NAME = re.compile(r"(?P<recording>.+)_f(?P<frame>\d{6,})(?P<apple>_a\d{2,}\.ply|\.png)")
MAX_NET_SIZE = 4096  # a YOLO input past 4K is a typo, and its tensors would not fit in memory
# a later frame whose depth moved more than this against its group's first is not fused: a still
# scene reads under 0.35 px, and 1 depth pixel is about 2 mm at 0.8 m
FUSE_MAX_SHIFT_PX = 1.0


def net_size_problem(size: int) -> str | None:
    """What is wrong with a YOLO input size: Darknet's strides need a multiple of 32, from 32
    to ``MAX_NET_SIZE``.

    Args:
        size: the input size (pixels).

    Returns:
        One line, or None when nothing is wrong.
    """
    if size % 32:
        return f"the network input size must be a multiple of 32, got {size}"
    if not 32 <= size <= MAX_NET_SIZE:
        return f"the network input size must be 32-{MAX_NET_SIZE}, got {size}"
    return None


class DetectError(AppleSuctionError):
    """An input the detect stage cannot use."""


@dataclass(frozen=True)
class DetectOptions:
    """Settings of a detect run (lengths in metres here; the CLI takes millimetres).

    Attributes:
        detector: ``"yolo"`` (Darknet YOLO) or ``"color"`` (colour and shape, no weights).
        cfg: Darknet cfg; None for the shipped apple model.
        weights: ``.weights`` or ``.safetensors`` matching ``cfg`` (None: the shipped model's,
            or the installed COCO weights for the COCO yolov3-tiny cfg).
        conf: score threshold, 0-1.
        class_id: the class kept (None: ``apple`` from a names file, 47 for 80-class COCO,
            else 0).
        img_size: network input, a multiple of 32 (None: the cfg's; the shipped model then
            scales to each view).
        start: first frame read (from 0).
        stop: frame the reading stops before (None: the last).
        every: every N-th frame.
        fuse: consecutive frames fused into one (per-pixel median depth).
        min_depth: cloud points nearer than this (m, along z) are dropped.
        max_depth: cloud points farther than this (m, along z) are dropped.
    """

    detector: str = "yolo"
    cfg: str | None = None
    weights: str | None = None
    conf: float = 0.25
    class_id: int | None = None
    img_size: int | None = None
    start: int = 0
    stop: int | None = None
    every: int = 1
    fuse: int = 1
    min_depth: float = 0.1
    max_depth: float = 3.0

    def __post_init__(self):
        """Refuse settings no run could use (NaN included: it passes every comparison).

        Raises:
            DetectError: a score threshold outside [0, 1], a depth range that is negative,
                empty or not finite, a network input size :func:`net_size_problem` refuses,
                or ``every`` or ``fuse`` below 1.
        """
        require_number(self.conf, "the score threshold", DetectError, 0.0, maximum=1.0)
        low = require_number(self.min_depth, "the minimum depth (m)", DetectError, 0.0)
        if not require_number(self.max_depth, "the maximum depth (m)", DetectError, 0.0) > low:
            raise DetectError(f"the depth range must not be empty, got {low:g}-{self.max_depth:g} m")
        if self.img_size is not None and (problem := net_size_problem(self.img_size)):
            raise DetectError(problem)
        if self.every < 1 or self.fuse < 1:
            raise DetectError(f"every and fuse must be at least 1, got {self.every} and {self.fuse}")


@dataclass(frozen=True)
class Detector:
    """What :func:`make_detector` builds: ``detector(rgb)`` gives (K, 5) boxes (x1 y1 x2 y2
    score), best first.

    ``detector(rgb, view=(colour_intrinsics, table_distance_m))`` lets the shipped YOLO model,
    when no input size was asked for, scale its network input to the view
    (:func:`apple_cli.detect.yolo.shipped_input_size`; a distance of None, no table found, is
    taken as the trained view's); other detectors ignore the view.
    :meth:`input_size` says which input a view gets (None: not a network, or its fixed one).

    Attributes:
        find: ``(rgb, input size or None) -> boxes``.
        scales_to_view: the network input follows the view (the shipped model, no size asked).
        base_size: the network input without a view (None: not a network).
    """

    find: object
    scales_to_view: bool = False
    base_size: int | None = None

    def input_size(self, view=None) -> int | None:
        """The network input a view gets.

        Args:
            view: ``(colour intrinsics, table_distance_m)`` or None.

        Returns:
            The input size (pixels); None for a detector that is not a network.
        """
        if not (self.scales_to_view and view is not None):
            return self.base_size
        from apple_cli.detect.yolo import APPLE_VIEW_TABLE_M, shipped_input_size

        intr, distance = view
        return shipped_input_size(intr.fx, max(intr.width, intr.height),
                                  APPLE_VIEW_TABLE_M if distance is None else distance, self.base_size)

    def __call__(self, rgb: np.ndarray, view=None) -> np.ndarray:
        """(K, 5) boxes of one RGB uint8 image, seen at :meth:`input_size` of ``view``."""
        return self.find(rgb, self.input_size(view))


def make_detector(opts: DetectOptions) -> Detector:
    """The detector of these options.

    Args:
        opts: the run's settings (only ``detector``, ``cfg``, ``weights``, ``class_id``,
            ``img_size`` and ``conf`` matter here).

    Returns:
        A :class:`Detector`: ``detector(rgb)`` gives the (K, 5) boxes of an RGB uint8 image.

    Raises:
        DetectError / DarknetError: unknown detector, bad model files.
    """
    if opts.detector == "color":
        from apple_cli.detect.color import detect_color

        return Detector(lambda img, _size: detect_color(img)[0])
    if opts.detector == "yolo":
        from apple_cli.detect.yolo import YoloDetector

        yolo = YoloDetector(opts.cfg, opts.weights, opts.class_id, opts.img_size, opts.conf)
        shipped = opts.cfg is None and opts.weights is None and opts.img_size is None
        return Detector(lambda img, size: yolo.detect([img], size)[0], shipped, yolo.img_size)
    raise DetectError(f"unknown detector {opts.detector!r} (yolo or color)")


@dataclass(frozen=True)
class FusedGroup:
    """Consecutive frames fused into one (:func:`fused_frames`).

    Attributes:
        frame: the group's first frame; its colour, index and stamp are the group's.
        depth: the per-pixel median depth of the frames kept (the first frame's own depth when
            no other was kept).
        left_out: ``(frame index, shift in depth pixels)`` of each frame that had moved against
            the first by more than the limit, and so was not fused.
        size: the frames the group took, those left out included (fewer than asked in the
            last group of a recording that ends).
    """

    frame: Frame
    depth: np.ndarray
    left_out: tuple[tuple[int, float], ...] = ()
    size: int = 1


def fused_frames(frames, n: int, max_shift_px: float = FUSE_MAX_SHIFT_PX):
    """Consecutive groups of ``n`` frames as one :class:`FusedGroup`: the colour of the first
    and, as depth, the per-pixel median of the valid recorded depths (a pixel needs valid depth
    in half the frames fused). A frame whose depth moved more than ``max_shift_px`` against the
    group's first (:func:`depth_shift_px`: a bumped camera, a belt that carried the apples) is
    left out, so the depth stays that of the colour image and its stamp.

    Args:
        frames: an iterable of :class:`~apple_cli.recordings.Frame`.
        n: frames per group (the last group of a recording may have fewer).
        max_shift_px: the most a frame's depth may move against the group's first (pixels).

    Yields:
        One :class:`FusedGroup` per group, in order.
    """
    group = []
    for f in frames:
        group.append(f)
        if len(group) == n:
            yield _fuse_group(group, max_shift_px)
            group = []
    if group:
        yield _fuse_group(group, max_shift_px)


def _fuse_group(group: list, max_shift_px: float) -> FusedGroup:
    first, kept, left_out = group[0], [group[0].depth], []
    for f in group[1:]:
        shift = depth_shift_px(first.depth, f.depth)
        if shift > max_shift_px:  # NaN (cannot tell) fuses, as before the check
            left_out.append((int(f.index), round(shift, 2)))
        else:
            kept.append(f.depth)
    return FusedGroup(first, fuse_depths(kept), tuple(left_out), len(group))


def depth_shift_px(reference: np.ndarray, depth: np.ndarray) -> float:
    """How far the scene in ``depth`` has moved against ``reference`` (two depth images of one
    camera, metres, 0 = no depth), in pixels: the translation their phase correlation finds.

    Measured at half resolution, to about a tenth of the shift. A still scene reads under a
    third of a pixel (the real D435 fixture's two frames: 0.29; still synth frames 0.03-0.32,
    at noise x1.5 and 1.2 m too), and a belt that carries the apples over a still table reads
    its travel. One apple that rolls among still ones hardly moves it.

    Args:
        reference: (H, W) metres, 0 = no depth.
        depth: (H, W) metres, of the same camera.

    Returns:
        The shift's length in pixels; NaN when either image has depth at under 5 % of its
        pixels (too little to tell).
    """
    import cv2

    valid, other = reference > 0, depth > 0
    if valid.mean() < 0.05 or other.mean() < 0.05:
        return float("nan")
    fill = float(np.median(reference[valid]))  # holes read as a flat background in both
    # at half resolution: a third of the time, and a tenth of a pixel's precision is not needed
    a, b = (cv2.resize(np.where(ok, d, fill).astype(np.float32), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
            for d, ok in ((reference, valid), (depth, other)))
    window = cv2.createHanningWindow((a.shape[1], a.shape[0]), cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(a, b, window)
    return 2.0 * float(np.hypot(dx, dy))


def repeated_recordings(rows) -> list[str]:
    """What ``detect`` says of recordings whose detections are the same, frame by frame: one
    recording in two containers (a ROS 1 bag beside its rosbag2 conversion, both globbed), whose
    apples the tables count twice. Time stamps are left out of the test: a conversion between
    a librealsense bag and a driver's topics stamps the frames anew. Boxes to 0.1 px, scores to
    1e-4 and the points of each cloud do not all repeat in two takes of a scene.

    Args:
        rows: ``detections.csv`` rows (dicts with ``recording``).

    Returns:
        One warning per group of two or more such recordings (recordings without a detection
        are none).
    """
    seen: dict[str, list] = {}
    for r in rows:
        seen.setdefault(r["recording"], []).append(tuple(r[k] for k in DETECTION_COLUMNS
                                                         if k not in ("stamp_ns", "cloud", "recording")))
    groups: dict[tuple, list[str]] = {}
    for name, found in seen.items():
        groups.setdefault(tuple(found), []).append(name)
    return [f"{', '.join(names)} hold the same detections, frame by frame (one recording in {len(names)} "
            f"containers?): their apples are counted {'twice' if len(names) == 2 else f'{len(names)} times'}"
            for names in groups.values() if len(names) > 1]


def fuse_warning(camera: dict) -> str | None:
    """What ``detect`` says of a recording whose fused groups left frames out.

    Args:
        camera: the recording's entry in ``camera.json``.

    Returns:
        The warning; None when no frame was left out (no ``fuse_moved``) and the recording had
        frames enough for one whole group (no ``fuse_short``: the most frames a group took).

    Raises:
        ValueError: a ``fuse_moved`` or ``fuse_short`` that is not what ``detect`` writes (a hand
            edit, say).
    """
    said = []
    short = camera.get("fuse_short")
    if short is not None:
        fuse = camera.get("fuse")
        if not (type(short) is int and type(fuse) is int and 0 < short < fuse):
            raise ValueError(f"fuse_short {short!r} is not what detect writes")
        said.append(f"only {short} frame(s) in the selected range, fewer than --fuse {fuse}, so the depth is "
                    f"fused from {short} frame(s) only")
    moved = camera.get("fuse_moved")
    if moved is not None:
        counts = ("groups", "of_groups", "frames_left_out")
        if not (isinstance(moved, dict) and all(type(moved.get(k)) is int and moved[k] > 0 for k in counts)
                and type(moved.get("largest_shift_px")) in (int, float) and np.isfinite(moved["largest_shift_px"])):
            raise ValueError(f"fuse_moved {moved!r} is not what detect writes")
        said.append(f"the scene moved within {moved['groups']} of {moved['of_groups']} fused group(s) (up to "
                    f"{moved['largest_shift_px']:g} depth pixels from a group's first frame); "
                    f"{moved['frames_left_out']} frame(s) were left out of their fusion (--fuse needs a still "
                    "camera and still apples)")
    return "; ".join(said) or None


def fuse_depths(depths: list[np.ndarray]) -> np.ndarray:
    """Fuse depth images of a still scene.

    Args:
        depths: (H, W) metres of one camera, 0 = invalid.

    Returns:
        (H, W) per-pixel median of the valid (> 0) values; 0 where fewer than half are valid.
    """
    if len(depths) == 1:
        return depths[0]
    stack = np.stack(depths).astype(np.float32)
    valid = stack > 0
    stack[~valid] = np.nan
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels
        med = np.nanmedian(stack, axis=0)
    med[(valid.sum(0) < (len(depths) + 1) // 2) | ~np.isfinite(med)] = 0
    return med.astype(np.float32)


def grown_boxes(boxes: np.ndarray, margin: float = 8.0) -> np.ndarray:
    """Boxes grown by their mask padding (:func:`box_padding`) and a margin more on every side.

    Args:
        boxes: (K, >= 4) x1 y1 x2 y2 ... (pixels).
        margin: pixels on every side.

    Returns:
        (K, 4) x1 y1 x2 y2.
    """
    b = np.asarray(boxes, float).reshape(-1, np.asarray(boxes).shape[-1] if len(boxes) else 5)[:, :4].copy()
    pad = np.array([box_padding(x) for x in b]).reshape(-1, 2) + margin
    b[:, :2] -= pad
    b[:, 2:] += pad
    return b


_DETECTORS: dict = {}


def colourless_note(color: np.ndarray, opts: DetectOptions) -> str | None:
    """What to tell a user who gave the colour detector an image without colour (its three
    channels equal: a mono8 or infrared stream, a greyscale photo). That detector finds apples
    by their hue, so it finds none there, and would say nothing.

    Args:
        color: (H, W, 3) RGB uint8.
        opts: the run's settings (only the colour detector gets a note).

    Returns:
        One line, or None.
    """
    if opts.detector != "color" or color.ndim != 3 or color.shape[2] != 3:
        return None
    if (color[..., 0] == color[..., 1]).all() and (color[..., 1] == color[..., 2]).all():
        return "its image has no colour (a greyscale or infrared stream?): the colour detector finds apples " \
               "by their hue, so it finds none there"
    return None


def depth_range_note(depth: np.ndarray, cloudless: int, apples: int, opts: DetectOptions) -> str | None:
    """What to tell a user whose depth range left apples without a cloud; None otherwise.

    Args:
        depth: a frame's depth (metres, 0 where invalid) in which apples got no cloud.
        cloudless, apples: apples without a cloud, and all apples, of the recording.
        opts: the options, for the depth range.

    Returns:
        The note when most of the frame's valid depth lies outside ``min_depth..max_depth``
        (a range in the wrong unit, or one set for another camera height): each of these boxes
        then lists no cloud, and nothing else would say why.
    """
    valid = depth[np.isfinite(depth) & (depth > 0)]
    if not cloudless or not valid.size:
        return None
    inside = float(np.mean((valid >= opts.min_depth) & (valid <= opts.max_depth)))
    if inside >= 0.5:
        return None
    return (f"{cloudless} of {apples} apple(s) got no cloud: {inside:.0%} of the depth lies within the "
            f"{opts.min_depth * 1e3:g}-{opts.max_depth * 1e3:g} mm that --min-depth-mm and --max-depth-mm keep "
            f"(its median is {float(np.median(valid)) * 1e3:.0f} mm)")


def _detector(opts: DetectOptions):
    """The detector of these options, built once per process."""
    key = (opts.detector, opts.cfg, opts.weights, opts.conf, opts.class_id, opts.img_size)
    if key not in _DETECTORS:
        _DETECTORS[key] = make_detector(opts)
    return _DETECTORS[key]


@dataclass(frozen=True)
class DetectJob:
    """One input of a detect batch (picklable: it may run in another process).

    Attributes:
        path: the recording, image or folder.
        name: its output name (:func:`unique_names`).
        out: the detect output folder.
        opts: the run's settings.
        overrides: the topics named (a :class:`~apple_cli.recordings.TopicOverrides`, or None).
        force: redo it even when its outputs are newer than it.
    """

    path: str
    name: str
    out: str
    opts: DetectOptions
    overrides: object = None
    force: bool = False


def input_mtime(path: Path) -> float:
    """When an input last changed.

    Args:
        path: a file or a folder (a rosbag2 recording).

    Returns:
        The newest modification time (s since the epoch) of the file, or of the files in the
        folder.
    """
    if path.is_dir():
        return max((p.stat().st_mtime for p in path.rglob("*") if p.is_file()), default=path.stat().st_mtime)
    return path.stat().st_mtime


def detect_input(job: DetectJob) -> dict:
    """Detect in one recording or image; writes its masks and clouds and ``OUT/parts/<name>.json``
    (its rows and camera), which a later run reuses while it is newer than the input and the
    model files and was made with the same options and topics by the same version of the toolkit.

    Args:
        job: the input, its output name and folder, the options and topics.

    Returns:
        ``{"name", "rows", "camera", "skipped"}``.

    Raises:
        RecordingError, DetectError, DarknetError: unreadable input or model.
    """
    from apple_cli import __version__
    from apple_cli.fileio import read_json, write_json

    path, out = Path(job.path), Path(job.out)
    if not path.exists():
        raise DetectError(f"{path}: no such file or folder")
    part = out / "parts" / f"{job.name}.json"
    options = _options_doc(job.opts, job.overrides)
    # a model retrained into the same file makes other rows too
    models = [Path(f).stat().st_mtime for f in (job.opts.cfg, job.opts.weights) if f and Path(f).is_file()]
    if not job.force and part.is_file() and part.stat().st_mtime > max([input_mtime(path), *models]):
        try:
            doc = read_json(part, DetectError)
        except DetectError:
            doc = {}  # unreadable: redo it
        if (doc.get("options") == options and doc.get("version") == __version__ and doc.get("name") == job.name
                and _rows_and_camera(doc) and all((out / r["cloud"]).is_file() for r in doc["rows"] if r["cloud"])):
            return {**doc, "skipped": True}
    if path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES:
        if (note := stage_file_note(path, "not a photo")) is not None:  # a mask or figure of ours
            raise DetectError(f"{path}: {note}")
        rows, camera = _detect_image(path, job.name, out, job.opts)
    else:
        rows, camera = _detect_recording(path, job.name, out, job.opts, job.overrides)
    doc = {"name": job.name, "rows": rows, "camera": camera, "options": options, "version": __version__}
    write_json(part, doc)
    return {**doc, "skipped": False}


def _rows_and_camera(doc: dict) -> bool:
    """Whether a cached part holds what :func:`write_detect_tables` needs (else it is redone)."""
    def good(r) -> bool:
        return (isinstance(r, dict) and all(k in r for k in DETECTION_COLUMNS)
                and all(isinstance(r[k], str) for k in ("cloud", "recording"))
                and all(isinstance(r[k], (int, float)) and not isinstance(r[k], bool)
                        for k in DETECTION_COLUMNS if k not in ("cloud", "recording")))

    def warns(camera) -> bool:  # its warning can be said again
        try:
            fuse_warning(camera)
        except ValueError:
            return False
        return True

    rows = doc.get("rows")
    return (isinstance(doc.get("camera"), dict) and warns(doc["camera"]) and isinstance(rows, list)
            and all(map(good, rows)))


def _options_doc(opts: DetectOptions, overrides=None) -> dict:
    """What a part was made with: the options and the topics named (another camera or topic
    makes other rows)."""
    from dataclasses import asdict

    from apple_cli.recordings import TopicOverrides

    return {**asdict(opts), "topics": asdict(overrides or TopicOverrides())}


@dataclass
class FrameApples:
    """What :func:`apples_in_frame` finds in one frame.

    Attributes:
        boxes: (K, 5) x1 y1 x2 y2 score, colour pixels.
        labels: (H, W) uint8 masks, k + 1 = apple k.
        clouds: per apple ``(points (N, 3) metres in the colour optical frame, colours (N, 3))``.
        plane: the table plane in the depth camera (pass it to the next frame), or None.
        plane_color: the same in the colour camera.
        input_size: the YOLO network input the frame was seen at (None: another detector).
    """

    boxes: np.ndarray
    labels: np.ndarray
    clouds: list
    plane: object
    plane_color: object
    input_size: int | None = None


def apples_in_frame(frame, detector, depth=None, plane=None, min_depth: float = 0.1,
                    max_depth: float = 3.0) -> FrameApples:
    """Boxes, masks and one cloud per apple in one frame (the library call under ``detect``; a
    ROS node can call it on frames it builds itself).

    Args:
        frame: a :class:`apple_cli.recordings.frame.Frame`.
        detector: a :func:`make_detector` (the shipped model sees the frame at the input its
            view needs, from the colour intrinsics and the table's distance), or any RGB image
            -> (K, 5) boxes callable.
        depth: the depth to use in the frame's depth camera (e.g. fused); default ``frame.depth``.
        plane: the table plane of an earlier frame of a still camera (refitted when it no
            longer holds).
        min_depth, max_depth: metres.

    Returns:
        :class:`FrameApples`.
    """
    raw = frame.depth if depth is None else depth
    intr = frame.color_intrinsics
    raw_intr = intr if frame.aligned else frame.depth_intrinsics
    if plane is None or not plane_still_fits(plane, raw, raw_intr):
        try:
            plane = fit_table_plane(raw, raw_intr)
        except AppleSuctionError:
            plane = None
    plane_c = None if plane is None else (plane if frame.aligned else plane.transformed(frame.depth_to_color))
    size = None
    if isinstance(detector, Detector):
        size = detector.input_size((intr, None if plane_c is None else plane_c.d))
        boxes = detector.find(frame.color, size)
    else:
        boxes = detector(frame.color)
    if frame.aligned:
        registered = raw
    else:  # only the boxes' pixels are registered to the colour camera
        registered = register_depth_to_color(raw, frame.depth_intrinsics, intr, frame.depth_to_color,
                                             grown_boxes(boxes))
    height = height_map(registered, intr, plane_c) if plane_c is not None else None
    boxes, labels = verified_masks(frame.color, boxes, height,
                                   MIN_HEIGHT_M if plane_c is None else plane_c.table_band(MIN_HEIGHT_M))
    clouds = []
    for k, b in enumerate(boxes):
        x1, y1, x2, y2 = mask_window(b, intr.width, intr.height)
        clouds.append(apple_cloud(registered, frame.color, intr, labels[y1:y2, x1:x2] == k + 1, plane_c,
                                  min_depth, max_depth, window=(x1, y1, x2, y2)))
    return FrameApples(boxes, labels, clouds, plane, plane_c, size)


def _detect_recording(path: Path, name: str, out: Path, o: DetectOptions, overrides) -> tuple[list, dict]:
    from apple_cli.fileio import write_bytes
    from apple_cli.ply import PointCloud, cloud_source, write_ply
    from apple_cli.recordings import open_recording

    detector = _detector(o)
    rows: list[dict] = []
    written: set[Path] = set()
    plane = plane_c = None
    camera = None
    with open_recording(path, overrides) as rec:
        groups, moved, largest = 0, [], 0
        cloudless, cloudless_depth = 0, None  # apples without a cloud, and the first frame's depth with one
        input_sizes: set[int] = set()
        for fused in fused_frames(rec.frames(o.start, o.stop, o.every), o.fuse):
            frame, raw = fused.frame, fused.depth
            groups, largest = groups + 1, max(largest, fused.size)
            if fused.left_out:
                moved.append(fused.left_out)
            if camera is None:
                camera = {"path": str(path), "color_intrinsics": frame.color_intrinsics.as_dict(),
                          "depth_units": rec.summary().depth_units_m,
                          "depth_to_color": frame.depth_to_color.as_dict(), "aligned": frame.aligned,
                          "fuse": o.fuse, "topics": {"color": rec.plan.color, "depth": rec.plan.depth}}
                note = "; ".join(filter(None, (rec.plan.note, colourless_note(frame.color, o))))
                if note:
                    camera["note"] = note
            found = apples_in_frame(frame, detector, raw, plane, o.min_depth, o.max_depth)
            plane, plane_c = found.plane, found.plane_color
            if found.input_size is not None:
                input_sizes.add(found.input_size)
            mask = out / "masks" / f"{name}_f{frame.index:06d}.png"
            write_bytes(mask, _png(found.labels))
            written.add(mask)
            for k, (b, (pts, cols)) in enumerate(zip(found.boxes, found.clouds)):
                cloud = ""
                if len(pts) >= MIN_CLOUD_POINTS:
                    cloud = f"clouds/{name}_f{frame.index:06d}_a{k:02d}.ply"
                    write_ply(out / cloud, PointCloud(pts, cols, source=cloud_source(name, frame.index, k,
                                                                                     frame.stamp_ns)))
                    written.add(out / cloud)
                rows.append(_row(frame.index, frame.stamp_ns, k, b, len(pts) if cloud else 0, cloud, name))
                if not cloud:
                    cloudless += 1
                    cloudless_depth = raw if cloudless_depth is None else cloudless_depth
        if camera is None and o.start > 0:  # say how far the recording goes, for a --frames past its end
            counts = {s.name: s.frames for s in rec.summary().streams}
            raise DetectError(f"{path}: no colour frame paired with depth from frame {o.start} on (the "
                              f"recording holds {counts.get('color', 0)} colour and {counts.get('depth', 0)} "
                              f"depth image(s))")
    if camera is None:
        raise DetectError(f"{path}: no colour frame paired with depth in the selected range")
    remove_stale_outputs(out, lambda f: f.name == name and f.path not in written)
    if cloudless:
        note = depth_range_note(cloudless_depth, cloudless, len(rows), o)
        if note:
            camera["note"] = "; ".join(filter(None, (camera.get("note"), note)))
    if largest < o.fuse:
        camera["fuse_short"] = largest
    if moved:
        camera["fuse_moved"] = {"groups": len(moved), "of_groups": groups,
                                "frames_left_out": sum(map(len, moved)),
                                "largest_shift_px": max(shift for group in moved for _, shift in group)}
    if plane_c is not None:
        camera["table_plane"] = {"normal": plane_c.normal, "d": plane_c.d, "frame": "colour optical",
                                 "noise_mm": round(plane_c.noise_m * 1000.0, 2),
                                 "band_mm": round(plane_c.table_band(PLANE_DISTANCE_M) * 1000.0, 2)}
    if input_sizes:
        camera["yolo_input"] = sorted(input_sizes)
    return rows, camera


def _row(frame, stamp, k, b, n_points, cloud, name) -> dict:
    return {"frame": int(frame), "stamp_ns": int(stamp), "apple": k, "x1": round(float(b[0]), 1),
            "y1": round(float(b[1]), 1), "x2": round(float(b[2]), 1), "y2": round(float(b[3]), 1),
            "score": round(float(b[4]), 4), "n_points": int(n_points), "cloud": cloud, "recording": name}


def _detect_image(path: Path, name: str, out: Path, o: DetectOptions) -> tuple[list, dict]:
    """Boxes and masks of a plain colour image (no depth: no clouds)."""
    from apple_cli.fileio import write_bytes

    img, said = read_photo(path)
    if img is None:
        raise DetectError(unreadable(f"{path}: not a readable image", said))
    boxes, labels = verified_masks(img, _detector(o)(img))
    write_bytes(out / "masks" / f"{name}_f000000.png", _png(labels))
    rows = [_row(0, 0, k, b, 0, "", name) for k, b in enumerate(boxes)]
    camera = {"path": str(path), "image": True, "width": img.shape[1], "height": img.shape[0]}
    note = colourless_note(img, o)
    return rows, camera if note is None else {**camera, "note": note}


def unique_names(paths) -> list[str]:
    """Output names of the inputs.

    Args:
        paths: the inputs.

    Returns:
        Each one's recording name, made unique with its suffix or a number, in input order.
    """
    names: list[str] = []
    for p in map(Path, paths):
        name = recording_name(p)
        if name in names:
            name = f"{name}_{p.suffix.lstrip('.') or 'dir'}"
        base, k = name, 2
        while name in names:
            name, k = f"{base}_{k}", k + 1
        names.append(name)
    return names


def expand_photo_folders(inputs) -> list[str]:
    """The inputs, with each folder of photos replaced by its images (PNG, JPG, BMP) in name
    order. A folder with a ``metadata.yaml`` or an ``.mcap`` is a recording and stays whole; so
    do a folder with no images, the truth folder ``synth`` writes beside a recording (its
    masks.png is no photo), a stage's output folder (its figures are no photos) and a folder of
    a stage's images (detect's masks/, report's figures/), for the recording reader to refuse.

    Args:
        inputs: the paths given.

    Returns:
        The paths, as strings.
    """
    from apple_cli.inputkind import is_truth_folder, stage_folder_note

    expanded = []
    for p in map(Path, inputs):
        if (p.is_dir() and not (p / "metadata.yaml").exists() and not any(p.glob("*.mcap"))
                and not is_truth_folder(p) and stage_folder_note(p) is None and stage_subfolder(p) is None):
            images = sorted(str(f) for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
            if images:
                expanded.extend(images)
                continue
        expanded.append(str(p))
    return expanded


def detect_batch(inputs, out: str | Path, opts: DetectOptions, overrides=None, jobs: int = 1,
                 dask: str | None = None, force: bool = False, progress=None):
    """Detect in many inputs and write ``detections.csv`` and ``camera.json`` for those that
    worked (in input order, whichever way the batch ran).

    Args:
        inputs: recordings (``.bag``, ``.mcap``, rosbag2 folders), images, or folders of
            images (see :func:`expand_photo_folders`); one named twice (by a glob and by name)
            is read once, as its first.
        out: the detect output folder.
        opts: the run's settings.
        overrides: the topics named (None: found).
        jobs, dask, progress: as :func:`apple_cli.batch.run_batch`.
        force: redo inputs whose outputs are newer than them.

    Returns:
        ``(results, failures)`` as :func:`apple_cli.batch.run_batch`, one result per recording
        or image.
    """
    from apple_cli.batch import run_batch

    if opts.detector == "yolo":
        _detector(opts)  # a bad model fails once, here, not once per input (and is reused serially)
    firsts: dict[str, str] = {}
    for p in expand_photo_folders(inputs):  # by the path named, not its target: links named apart stay apart
        firsts.setdefault(os.path.abspath(p), p)
    inputs = list(firsts.values())
    names = unique_names(inputs)
    jobs_list = [DetectJob(str(p), n, str(out), opts, overrides, force) for p, n in zip(inputs, names)]
    results, failures = run_batch(detect_input, jobs_list, jobs, dask, progress, "detect")
    if len(failures) < len(jobs_list) or not jobs_list:  # nothing written when every input failed
        done = [r for r in results if r is not None]
        write_detect_tables(out, done, opts)
        kept = {r["name"] for r in done}
        remove_stale_outputs(out, lambda f: f.name not in kept)
    return results, failures


@dataclass(frozen=True)
class OutputFile:
    """A mask or cloud file of a detect output, and the recording (or image) it is of.

    Attributes:
        path: the file.
        name: the recording's output name.
    """

    path: Path
    name: str


def mask_frames(out: str | Path, name: str) -> dict[int, Path]:
    """The masks ``detect`` wrote for the recording (or image) ``name`` in ``OUT/masks``, by
    frame index, in frame order. Every processed frame has one, with or without apples. Names
    are matched whole: the masks of ``row_f2`` are not ``row``'s.

    Args:
        out: the detect output folder.
        name: the recording's output name.

    Returns:
        Frame index -> mask PNG, in frame order.
    """
    found = {}
    folder = Path(out) / "masks"
    for path in folder.iterdir() if folder.is_dir() else ():
        m = _OUTPUT_NAME.fullmatch(path.name)
        if m and m["apple"] == ".png" and m["recording"] == name:
            found[int(m["frame"])] = path
    return dict(sorted(found.items()))


def remove_stale_outputs(out: str | Path, stale, folders: tuple[str, ...] = ("masks", "clouds")) -> list[Path]:
    """Delete the masks and clouds of ``OUT`` for which ``stale(OutputFile)`` holds: what an
    earlier run left that this run's ``detections.csv`` does not list (a recording given then
    and not now, frames outside a narrower ``--frames``, apples no longer found). Later stages
    read those folders whole: ``regions OUT`` labels every cloud in ``clouds/``, and
    ``evaluate-detect`` and ``report`` count a recording's frames by its masks. Only files named
    as detect names them are touched.

    Args:
        out: the detect output folder.
        stale: called with each mask and cloud file (its path, and the recording or image name
            its file name starts with); true for those to delete.
        folders: the folders of ``out`` to look in (``""``: ``out`` itself).

    Returns:
        The files deleted.
    """
    gone = []
    for sub in folders:
        folder = Path(out) / sub
        for path in sorted(folder.iterdir()) if folder.is_dir() else ():
            m = _OUTPUT_NAME.fullmatch(path.name)
            if m and path.is_file() and stale(OutputFile(path, m["recording"])):
                path.unlink()
                gone.append(path)
    return gone


def write_detect_tables(out: str | Path, results: list[dict], opts: DetectOptions) -> None:
    """Write ``detections.csv`` (the contract's columns, then ``recording``) and ``camera.json``.

    Args:
        out: the detect output folder.
        results: what :func:`detect_input` gave for each input, in input order.
        opts: the run's settings (recorded in ``camera.json``).
    """
    from apple_cli.fileio import write_json, write_text

    out = Path(out)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(DETECTION_COLUMNS)
    for res in results:
        for r in res["rows"]:
            w.writerow([r["frame"], r["stamp_ns"], r["apple"], *(f"{float(r[k]):.1f}" for k in ("x1", "y1", "x2", "y2")),
                        f"{float(r['score']):.4f}", r["n_points"], r["cloud"], r["recording"]])
    write_text(out / "detections.csv", buf.getvalue())
    cameras = {res["name"]: {**res["camera"], **_path_from_output(res["camera"]["path"], out)} for res in results}
    first = next(iter(cameras.values()), {})
    doc = {k: first.get(k) for k in ("color_intrinsics", "depth_units", "depth_to_color")}
    doc["detector"] = {"name": opts.detector, "cfg": opts.cfg, "weights": opts.weights, "conf": opts.conf}
    doc["recordings"] = cameras
    write_json(out / "camera.json", doc)


def _path_from_output(path: str, out: Path) -> dict:
    """``camera.json``'s ``path_from_output``: the recording's path from the detect output
    folder, by which a later stage run from another folder, or a copy of the whole tree, still
    finds it (``path`` stays as it was given, relative to the folder detect ran in)."""
    try:
        return {"path_from_output": os.path.relpath(os.path.abspath(path), os.path.abspath(out))}
    except ValueError:  # no relative path between them (other drives on Windows)
        return {}


def read_detections(folder: str | Path, error: type[Exception] = DetectError) -> list[dict]:
    """The rows of a detect output's ``detections.csv``: frame, stamp_ns, apple and n_points as
    int, the box and score as finite float, cloud (``clouds/NAME.ply``, ``""`` without one) and,
    in files that have the column, recording as str. The columns that ``report``'s figures and
    ``evaluate-detect`` read are required: frame, apple, the box, score and cloud.

    Args:
        folder: the detect output folder.
        error: the exception class to raise (the reading stage's).

    Returns:
        One dict per row, in file order.

    Raises:
        error: see :func:`~apple_cli.fileio.read_csv_rows`.
    """
    from apple_cli.fileio import read_csv_rows

    return read_csv_rows(Path(folder) / "detections.csv", error,
                         required=("frame", "apple", "x1", "y1", "x2", "y2", "score", "cloud"),
                         parse={"frame": int, "stamp_ns": int, "apple": int, "n_points": int, "cloud": _cloud_cell,
                                **dict.fromkeys(("x1", "y1", "x2", "y2", "score"), _finite_float)})


def _cloud_cell(cell: str) -> str:
    # detect writes "" or clouds/NAME.ply; anything else (a hand edit) could send the readers
    # outside the folder, or hand the system a NUL byte it refuses with a ValueError
    if cell and not re.fullmatch(r"clouds/[^/\\\x00]+\.ply", cell):
        raise ValueError(f"{cell!r} is not clouds/NAME.ply")
    return cell


def _finite_float(cell: str) -> float:
    value = float(cell)
    if not np.isfinite(value):
        raise ValueError(f"{cell!r} is not finite")
    return value


def cloudless_findings(rows: list[dict], cameras: dict[str, dict], unusable: int = 0) -> str:
    """What a detect output found, for a stage that finds no cloud in it to use: how many
    detections in how many inputs (photos named as such: they have no depth), and why none gave
    a cloud.

    Args:
        rows: its ``detections.csv`` rows (:func:`read_detections`).
        cameras: its ``camera.json`` recordings (:func:`read_camera_recordings`; empty without).
        unusable: clouds there that the caller cannot use (design-cup: too few points to size).

    Returns:
        e.g. ``"no apple in 2 recording(s)"`` or ``"3 detection(s) in 1 image(s), none with a
        cloud (an image has no depth to cut one from)"``.
    """
    recordings = len(cameras) or len({r.get("recording", "") for r in rows})
    images = sum(bool(c.get("image")) for c in cameras.values())  # photos: boxes and masks only
    inputs = (f"{recordings} image(s)" if images and images == recordings else
              f"{recordings} recording(s)" + (f" ({images} of them images)" if images else ""))
    if not rows:
        return f"no apple in {inputs}"
    return f"{len(rows)} detection(s) in {inputs}, " + (
        f"{unusable} with a cloud of too few points to size" if unusable else
        "none with a cloud" + (" (an image has no depth to cut one from)" if images else ""))


def read_camera_recordings(folder: str | Path, error: type[Exception] = DetectError) -> dict[str, dict]:
    """``camera.json``'s recordings of a detect output, by name: each an object with the
    recording's ``path`` (and, for recordings, its ``color_intrinsics``, which must read as
    :class:`~apple_cli.camera.Intrinsics`).

    ``path`` is as ``detect`` was given it, relative to the folder it ran in; where nothing is
    there but the recording lies at ``path_from_output`` from ``folder`` (a stage run from
    another folder, or the outputs and recordings copied elsewhere together), ``path`` is that.

    Args:
        folder: the detect output folder.
        error: the exception class to raise.

    Returns:
        Recording name -> its object.

    Raises:
        error: no detect output, unreadable, not JSON, no such object of recordings, or
            intrinsics that do not read.
    """
    from apple_cli.camera import Intrinsics
    from apple_cli.fileio import content_errors, read_json

    path = Path(folder) / "camera.json"
    if not path.exists() and not (Path(folder) / "detections.csv").exists():  # no detect output at all
        from apple_cli.inputkind import kind_note

        said = kind_note(folder, "not a detect output")
        raise error(f"{folder}: {said}" if said else f"{folder}: not a detect output (no camera.json or detections.csv)")
    recordings = read_json(path, error).get("recordings")
    if not (isinstance(recordings, dict)
            and all(isinstance(c, dict) and isinstance(c.get("path"), str)
                    and isinstance(c.get("path_from_output", ""), str) for c in recordings.values())):
        raise error(f"{path}: recordings is not an object of recordings, each with its path")
    for cam in recordings.values():
        from_output = cam.get("path_from_output")
        if from_output and not os.path.exists(cam["path"]) and (Path(folder) / from_output).exists():
            cam["path"] = str(Path(folder) / from_output)
    with content_errors(path, error):
        for cam in recordings.values():
            if "color_intrinsics" in cam:
                i = Intrinsics.from_dict(cam["color_intrinsics"])
                if not (0 < i.width <= 65535 and 0 < i.height <= 65535 and i.fx > 0 and i.fy > 0
                        and np.isfinite([i.fx, i.fy, i.cx, i.cy]).all()):
                    raise ValueError(f"color_intrinsics {cam['color_intrinsics']} is not a camera")
    return recordings


def _png(labels: np.ndarray) -> bytes:
    """A label image as PNG bytes."""
    import cv2

    ok, png = cv2.imencode(".png", labels.astype(np.uint8))
    if not ok:
        raise DetectError("could not encode a mask as PNG")
    return png.tobytes()
