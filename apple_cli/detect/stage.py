"""The ``detect`` stage: recordings (or plain images) in, per-apple boxes, masks and clouds out.

Outputs under OUT: ``detections.csv`` (frame, stamp_ns, apple, x1, y1, x2, y2, score,
n_points, cloud), ``clouds/<rec>_f<frame:06d>_a<apple:02d>.ply``, ``masks/<rec>_f<frame:06d>.png``
and ``camera.json``.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from apple_cli.camera import register_depth_to_color
from apple_cli.clouds import apple_cloud, depth_edges, fit_table_plane, height_map, plane_still_fits
from apple_cli.detect.mask import masks_in_boxes
from apple_cli.errors import AppleSuctionError

# the contract's columns, then the recording's name (which input a row came from)
DETECTION_COLUMNS = ["frame", "stamp_ns", "apple", "x1", "y1", "x2", "y2", "score", "n_points", "cloud",
                     "recording"]
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
MIN_CLOUD_POINTS = 30


class DetectError(AppleSuctionError):
    """An input the detect stage cannot use."""


@dataclass(frozen=True)
class DetectOptions:
    """Settings of a detect run (lengths in metres here; the CLI takes millimetres)."""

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


def make_detector(opts: DetectOptions):
    """A callable RGB image -> (K, 5) boxes (x1 y1 x2 y2 score), best first.

    Raises:
        DetectError / DarknetError: unknown detector, bad model files.
    """
    if opts.detector == "color":
        from apple_cli.detect.color import detect_color

        return lambda img: detect_color(img)[0]
    if opts.detector == "yolo":
        from apple_cli.detect.yolo import YoloDetector

        yolo = YoloDetector(opts.cfg, opts.weights, opts.class_id, opts.img_size, opts.conf)
        return lambda img: yolo.detect([img])[0]
    raise DetectError(f"unknown detector {opts.detector!r} (yolo or color)")


def recording_name(path: Path) -> str:
    """``scene_0000.bag`` -> ``scene_0000``; a folder keeps its name."""
    return path.name if path.is_dir() else path.stem


def fused_frames(frames, n: int):
    """Consecutive groups of ``n`` frames as one: ``(first frame, depth)`` with the colour of
    the first and, as depth, the per-pixel median of the valid recorded depths (a pixel needs
    valid depth in half the frames)."""
    group = []
    for f in frames:
        group.append(f)
        if len(group) == n:
            yield group[0], fuse_depths([g.depth for g in group])
            group = []
    if group:
        yield group[0], fuse_depths([g.depth for g in group])


def fuse_depths(depths: list[np.ndarray]) -> np.ndarray:
    """Per-pixel median of the valid (> 0) values; 0 where fewer than half are valid."""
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


def boxes_roi(boxes: np.ndarray, shape: tuple[int, int], margin: int = 8) -> np.ndarray:
    """The union of the boxes grown by ``margin`` pixels, as a bool image."""
    roi = np.zeros(shape, bool)
    for b in boxes:
        x1, y1 = max(0, int(b[0]) - margin), max(0, int(b[1]) - margin)
        roi[y1:int(np.ceil(b[3])) + margin, x1:int(np.ceil(b[2])) + margin] = True
    return roi


class DetectRun:
    """Writes one OUT folder; call :meth:`add_recording` / :meth:`add_image` per input, then
    :meth:`finish`."""

    def __init__(self, out: str | Path, opts: DetectOptions, overrides=None, progress=None):
        self.out = Path(out)
        self.opts = opts
        self.overrides = overrides
        self.detector = make_detector(opts)
        self.rows: list[dict] = []
        self.cameras: dict[str, dict] = {}
        self.progress = progress
        self._names: set[str] = set()

    def _unique(self, path: Path) -> str:
        name = recording_name(path)
        if name in self._names:
            name = f"{name}_{path.suffix.lstrip('.') or 'dir'}"
        k = 2
        base = name
        while name in self._names:
            name, k = f"{base}_{k}", k + 1
        self._names.add(name)
        return name

    def add_recording(self, path: str | Path) -> int:
        """Detect in every selected frame of a recording; returns the apples found.

        Raises:
            RecordingError, DetectError: unreadable input.
        """
        from apple_cli.fileio import write_bytes
        from apple_cli.ply import PointCloud, write_ply
        from apple_cli.recordings import open_recording

        path = Path(path)
        name = self._unique(path)
        o = self.opts
        found = 0
        plane = plane_c = None
        with open_recording(path, self.overrides) as rec:
            frames = rec.frames(o.start, o.stop, o.every)
            groups = fused_frames(frames, o.fuse)
            if self.progress:
                groups = self.progress(groups, name)
            camera = None
            for frame, raw in groups:
                if camera is None:
                    camera = {"path": str(path), "color_intrinsics": frame.color_intrinsics.as_dict(),
                              "depth_units": rec.summary().depth_units_m,
                              "depth_to_color": frame.depth_to_color.as_dict(), "aligned": frame.aligned,
                              "fuse": o.fuse}
                intr = frame.color_intrinsics
                raw_intr = intr if frame.aligned else frame.depth_intrinsics
                # the table plane is fitted in the depth camera, once while the camera holds still
                if plane is None or not plane_still_fits(plane, raw, raw_intr):
                    try:
                        plane = fit_table_plane(raw, raw_intr)
                    except AppleSuctionError:
                        plane = None
                plane_c = None if plane is None else (plane if frame.aligned else plane.transformed(frame.depth_to_color))
                boxes = self.detector(frame.color)
                if frame.aligned:
                    depth = raw
                else:  # only the boxes' pixels are registered to the colour camera
                    depth = register_depth_to_color(raw, frame.depth_intrinsics, intr, frame.depth_to_color,
                                                    boxes_roi(boxes, (intr.height, intr.width)))
                height = height_map(depth, intr, plane_c) if plane_c is not None else None
                labels = masks_in_boxes(frame.color, boxes, height)
                edges = depth_edges(depth)
                ok, png = _png(labels)
                write_bytes(self.out / "masks" / f"{name}_f{frame.index:06d}.png", png)
                for k, b in enumerate(boxes):
                    pts, cols = apple_cloud(depth, frame.color, intr, labels == k + 1, plane_c, o.min_depth,
                                            o.max_depth, edges)
                    cloud = ""
                    if len(pts) >= MIN_CLOUD_POINTS:
                        cloud = f"clouds/{name}_f{frame.index:06d}_a{k:02d}.ply"
                        write_ply(self.out / cloud, PointCloud(pts, cols))
                    self.rows.append({"frame": frame.index, "stamp_ns": frame.stamp_ns, "apple": k,
                                      "x1": b[0], "y1": b[1], "x2": b[2], "y2": b[3], "score": b[4],
                                      "n_points": len(pts) if cloud else 0, "cloud": cloud, "_rec": name})
                    found += 1
            if camera is None:
                raise DetectError(f"{path}: no colour frame paired with depth in the selected range")
        if plane_c is not None:
            camera["table_plane"] = {"normal": plane_c.normal, "d": plane_c.d, "frame": "colour optical"}
        self.cameras[name] = camera
        return found

    def add_image(self, path: str | Path) -> int:
        """Boxes and masks of a plain colour image (no depth: no clouds)."""
        import cv2

        from apple_cli.fileio import write_bytes

        path = Path(path)
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise DetectError(f"{path}: not a readable image")
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        name = self._unique(path)
        boxes = self.detector(img)
        labels = masks_in_boxes(img, boxes)
        write_bytes(self.out / "masks" / f"{name}_f000000.png", _png(labels)[1])
        for k, b in enumerate(boxes):
            self.rows.append({"frame": 0, "stamp_ns": 0, "apple": k, "x1": b[0], "y1": b[1], "x2": b[2],
                              "y2": b[3], "score": b[4], "n_points": 0, "cloud": "", "_rec": name})
        self.cameras[name] = {"path": str(path), "image": True, "width": img.shape[1], "height": img.shape[0]}
        return len(boxes)

    def add(self, path: str | Path) -> int:
        """A recording or an image, by suffix."""
        p = Path(path)
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES:
            return self.add_image(p)
        return self.add_recording(p)

    def finish(self) -> None:
        """Write ``detections.csv`` and ``camera.json``."""
        from apple_cli.fileio import write_json, write_text

        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(DETECTION_COLUMNS)
        for r in self.rows:
            w.writerow([r["frame"], r["stamp_ns"], r["apple"], *(f"{float(r[k]):.1f}" for k in ("x1", "y1", "x2", "y2")),
                        f"{float(r['score']):.4f}", r["n_points"], r["cloud"], r["_rec"]])
        write_text(self.out / "detections.csv", buf.getvalue())
        first = next(iter(self.cameras.values()), {})
        doc = {k: first.get(k) for k in ("color_intrinsics", "depth_units", "depth_to_color")}
        doc["detector"] = {"name": self.opts.detector, "cfg": self.opts.cfg, "weights": self.opts.weights,
                           "conf": self.opts.conf}
        doc["recordings"] = self.cameras
        write_json(self.out / "camera.json", doc)


def _png(labels: np.ndarray):
    import cv2

    ok, png = cv2.imencode(".png", labels.astype(np.uint8))
    return ok, png.tobytes()
