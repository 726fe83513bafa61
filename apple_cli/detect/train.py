"""Fine-tuning a Darknet YOLO on apples: datasets, augmentation, k-means anchors, the YOLOv3
loss, checkpoints (safetensors, never pickle) and AP50 evaluation."""

from __future__ import annotations

import contextlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from apple_cli.detect.darknet import Darknet, DarknetError, parse_cfg_text, read_cfg_text, read_darknet_weights
from apple_cli.detect.mask import verified_masks
from apple_cli.detect.stage import net_size_problem
from apple_cli.detect.yolo import (LETTERBOX_GREY, TRAIN_SCALE_JITTER, box_iou, coco_tiny_files, load_cfg,
                                   load_safetensors, save_safetensors, xywh_to_xyxy)
from apple_cli.errors import one_line, require_number
from apple_cli.imagecodec import read_image, read_photo, unreadable
from apple_cli.inputkind import IMAGE_SUFFIXES, file_kind_note, kind_note

MAX_SEED = 2 ** 64 - 1  # the most torch.manual_seed takes


class TrainError(DarknetError):
    """A dataset or checkpoint that cannot be trained on."""


@dataclass
class Sample:
    """One image and its boxes.

    Attributes:
        image: a file, or an RGB array already decoded.
        boxes: (K, 4) xyxy pixels.
        name: for messages and records.
    """

    image: Path | np.ndarray
    boxes: np.ndarray  # (K, 4) float
    name: str = ""

    def rgb(self) -> np.ndarray:
        """The image as (H, W, 3) uint8 RGB.

        Raises:
            TrainError: an unreadable image file.
        """
        if isinstance(self.image, np.ndarray):
            return self.image
        im, said = read_photo(self.image)
        if im is None:
            raise TrainError(unreadable(f"{self.image}: not a readable image", said))
        return im


def label_box(line: str) -> tuple[float, float, float, float]:
    """The box of one row of a YOLO label file, without its class.

    Args:
        line: the row.

    Returns:
        ``(cx, cy, w, h)`` normalised to the image size.

    Raises:
        ValueError: as :func:`label_row`.
    """
    return label_row(line)[1]


# how far past the image's edge a label's box may reach (a fraction of the image's size): tools
# that do not clip leave rounding there, while corners read as centre and size reach far past
BOX_OVERHANG = 0.02


def label_row(line: str) -> tuple[int, tuple[float, float, float, float]]:
    """The class and box of one row of a YOLO label file: ``class cx cy w h``, or a
    segmentation polygon ``class x1 y1 x2 y2 x3 y3 ...`` (what segmentation datasets and
    exports hold), taken by its bounding box, as Ultralytics does when it trains a detector on
    one.

    Args:
        line: the row.

    Returns:
        ``(class, (cx, cy, w, h))``, the box normalised to the image size.

    Raises:
        ValueError: a value that is not a number (named), another number of values (a
            polygon's would have been read as a box), a class that is not a whole number >= 0,
            a value outside 0..1, or a box reaching more than :data:`BOX_OVERHANG` past the
            image's edge (corners ``x1 y1 x2 y2`` read as centre and size).
    """
    parts = line.split()
    numbers = []
    for word in parts:
        try:
            numbers.append(float(word))
        except ValueError:
            raise ValueError(f"{word!r} is not a number (expected 'class cx cy w h', or a polygon)") from None
    if not numbers:
        raise ValueError("expected 'class cx cy w h', or a polygon")
    cls, *values = numbers
    if len(values) != 4 and (len(values) < 6 or len(values) % 2):
        raise ValueError(f"expected 'class cx cy w h' or a polygon 'class x1 y1 x2 y2 x3 y3 ...', "
                         f"got {len(parts)} values")
    if not (cls >= 0 and cls.is_integer()):
        raise ValueError(f"the class {parts[0]} is not a whole number >= 0")
    if not all(0 <= v <= 1 for v in values):
        raise ValueError("values must be normalised to 0..1")
    if len(values) == 4:
        cx, cy, w, h = values
        reach = max(w / 2 - cx, cx + w / 2 - 1, h / 2 - cy, cy + h / 2 - 1)
        if reach > BOX_OVERHANG:
            raise ValueError(f"the box reaches {reach:.2f} of the image's size past its edge: YOLO rows are "
                             "'class cx cy w h' (centre and size, normalised), not corners")
        return int(cls), tuple(values)
    xs, ys = values[0::2], values[1::2]
    return int(cls), ((min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2, max(xs) - min(xs), max(ys) - min(ys))


def load_dataset(folder: str | Path, label_classes=None, notes: list[str] | None = None) -> list[Sample]:
    """YOLO-format data: ``images/`` and ``labels/*.txt`` (class cx cy w h, normalised, or a
    segmentation polygon: :func:`label_row`), as ``synth --format yolo`` writes; or a folder of
    ``synth`` recordings with their truth (the first colour frame of each and its truth boxes).

    Args:
        folder: the data.
        label_classes: the label classes that are apples (None: every class is). A dataset of
            several classes (apples and leaves, say) trains and scores a detector that calls
            them all apples.
        notes: where to say that the labels hold several classes, all taken as apples (None:
            not said).

    Returns:
        One :class:`Sample` per image with its apple boxes (xyxy pixels; an image without any
        is kept, as a negative), in name order; for synth recordings, :func:`samples_from_synth`.

    Raises:
        TrainError: no images, a label file that is not text or has bad rows, no ``labels/``
            folder or none of its files an image's (:func:`_require_label_files`),
            ``label_classes`` of which no box has one, or ``label_classes`` for synth recordings
            (whose boxes are all apples).
    """
    import cv2

    folder = Path(folder)
    img_dir, lab_dir = folder / "images", folder / "labels"
    wanted = None if label_classes is None else {int(c) for c in label_classes}
    if not img_dir.is_dir() and any(folder.glob("scene_*.truth")):
        if wanted is not None:
            raise TrainError(f"{folder}: synth recordings have no label classes (their boxes are all apples)")
        return samples_from_synth(folder)
    if not img_dir.is_dir():
        note = kind_note(folder, "not a YOLO dataset")
        raise TrainError(f"{folder}: {note or 'no images/ folder (expected images/ and labels/, or synth recordings)'}")
    images = sorted(p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    _require_label_files(images, lab_dir, notes)
    samples = []
    counts: dict[int, int] = {}
    for img in images:
        lab = lab_dir / f"{img.stem}.txt"
        rows = []
        if lab.is_file():
            try:
                text = lab.read_text(encoding="utf-8-sig")
            except UnicodeDecodeError as exc:
                raise TrainError(f"{lab}: not a text label file ({exc.reason} at byte {exc.start})") from None
            for n, line in enumerate(text.splitlines(), 1):
                if line.strip():
                    try:
                        cls, box = label_row(line)
                    except ValueError as exc:
                        raise TrainError(f"{lab}: line {n}: {exc}") from None
                    counts[cls] = counts.get(cls, 0) + 1
                    if wanted is None or cls in wanted:
                        rows.append(box)
        shape, said = read_image(img, cv2.IMREAD_UNCHANGED)
        if shape is None:
            raise TrainError(unreadable(f"{img}: not a readable image", said))
        H, W = shape.shape[:2]
        b = np.array(rows, float).reshape(-1, 4) * [W, H, W, H]
        samples.append(Sample(img, np.column_stack([b[:, :2] - b[:, 2:] / 2, b[:, :2] + b[:, 2:] / 2]), img.stem))
    if not samples:
        raise TrainError(f"{img_dir}: no images")
    present = ", ".join(f"{c} ({counts[c]} boxes)" for c in sorted(counts)) or "none"
    if wanted is not None and not wanted & set(counts):
        raise TrainError(f"{lab_dir}: no box of label class {', '.join(map(str, sorted(wanted)))} (classes present: "
                         f"{present})")
    if wanted is None and len(counts) > 1 and notes is not None:
        notes.append(f"{lab_dir}: the labels hold {len(counts)} classes, {present}, all taken as apples "
                     "(--label-class K keeps those of class K)")
    return samples


def _require_label_files(images: list[Path], lab_dir: Path, notes: list[str] | None) -> None:
    """Refuse a dataset whose images find no label file (``labels/STEM.txt``): an image without
    one is taken for one without apples, so a missing or misnamed ``labels/`` scored a detector
    against no apples and trained one to find none, without a word. Label files that match no
    image are noted.

    Raises:
        TrainError: no ``labels/`` folder, or label files of which none is an image's.
    """
    if not images:
        return
    if not lab_dir.is_dir():
        raise TrainError(f"{lab_dir.parent}: no labels/ folder beside images/ (an image without labels/STEM.txt "
                         "is taken to hold no apple)")
    stems = {img.stem for img in images}
    texts = sorted(p for p in lab_dir.iterdir() if p.suffix == ".txt")
    orphans = [p for p in texts if p.stem not in stems]
    if texts and len(orphans) == len(texts):
        raise TrainError(f"{lab_dir}: none of its {len(texts)} label file(s) is named for an image ({images[0].name} "
                         f"takes its boxes from {images[0].stem}.txt; the first label file here is {texts[0].name})")
    if orphans and notes is not None:
        notes.append(f"{lab_dir}: {len(orphans)} label file(s) name no image in images/ (e.g. {orphans[0].name}): "
                     "their boxes are not used")


def samples_from_synth(folder: Path, min_pixels: int = 30) -> list[Sample]:
    """The first colour frame of each ``synth`` recording in ``folder`` (``.bag`` preferred, else
    its rosbag2 folder) with the truth boxes of apples showing at least ``min_pixels``.

    Args:
        folder: the ``synth`` output.
        min_pixels: the least visible pixels of an apple that is kept.

    Returns:
        One :class:`Sample` per recording, its colour image decoded.

    Raises:
        TrainError: a recording or truth that cannot be read, or no recording with its truth.
    """
    from apple_cli.evaluate import EvaluationError, load_truth
    from apple_cli.recordings import RecordingError, open_recording

    out = []
    for truth_dir in sorted(folder.glob("scene_*.truth")):
        name = truth_dir.name[:-len(".truth")]
        rec = next((p for p in (folder / f"{name}.bag", folder / name) if p.exists()), None)
        if rec is None:
            continue
        try:
            summary = load_truth(truth_dir).summary  # checked: every apple has its box and visible_pixels
            with open_recording(rec) as r:
                frame = next(iter(r.frames(0, 1)), None)
        except (OSError, ValueError, RecordingError, EvaluationError) as exc:
            raise TrainError(f"{rec}: cannot be used for training ({exc})") from None
        if frame is None:
            continue
        boxes = [a["box"] for a in summary["apples"] if a["box"] and a["visible_pixels"] >= min_pixels]
        out.append(Sample(frame.color, np.array(boxes, float).reshape(-1, 4), name))
    if not out:
        raise TrainError(f"{folder}: no synth recording with its truth")
    return out


def kmeans_anchors(wh: np.ndarray, k: int, seed: int = 0, iters: int = 300) -> np.ndarray:
    """Anchors by k-means on box sizes with the distance 1 - IoU (boxes sharing a corner).

    Args:
        wh: (N, 2) box widths and heights (pixels at the network input).
        k: how many anchors.
        seed: the initial draw's seed.
        iters: the most iterations.

    Returns:
        (k, 2) anchors sorted by area.

    Raises:
        TrainError: fewer boxes than anchors.
    """
    wh = np.asarray(wh, float)
    if len(wh) < k:
        raise TrainError(f"{len(wh)} boxes are too few for {k} anchors")
    rng = np.random.default_rng(seed)
    centres = wh[rng.choice(len(wh), k, replace=False)]
    for _ in range(iters):
        inter = np.minimum(wh[:, None, 0], centres[None, :, 0]) * np.minimum(wh[:, None, 1], centres[None, :, 1])
        iou = inter / (wh[:, None].prod(-1) + centres[None].prod(-1) - inter)
        assign = iou.argmax(1)
        new = np.array([np.median(wh[assign == j], 0) if (assign == j).any() else centres[j] for j in range(k)])
        if np.allclose(new, centres):
            break
        centres = new
    return centres[np.argsort(centres.prod(1))]


def one_class_cfg(cfg_text: str, anchors: np.ndarray | None = None, size: int | None = None) -> str:
    """Turn a cfg of any classes into a one-class one.

    Args:
        cfg_text: the cfg's text.
        anchors: (k, 2) new anchors (None: the cfg's).
        size: a new input width and height (None: the cfg's).

    Returns:
        The text, with ``classes=1`` and each head's filters ``masks * (5 + 1)``.
    """
    lines = cfg_text.splitlines()
    out = []
    # The filters line of the convolution right before each [yolo] becomes num_mask * 6.
    yolo_at = [i for i, line in enumerate(lines) if line.strip() == "[yolo]"]
    head_filters = set()
    for y in yolo_at:
        mask = next(line for line in lines[y:] if line.strip().startswith("mask"))
        n_mask = len(mask.split("=")[1].split(","))
        for j in range(y - 1, -1, -1):
            if lines[j].strip().startswith("filters"):
                head_filters.add((j, n_mask * 6))
                break
    head = dict(head_filters)
    for i, line in enumerate(lines):
        key = line.split("=")[0].strip()
        if i in head:
            line = f"filters={head[i]}"
        elif key == "classes":
            line = "classes=1"
        elif key == "anchors" and anchors is not None:
            line = "anchors = " + ",  ".join(f"{round(w)},{round(h)}" for w, h in anchors)
        elif key in ("width", "height") and size is not None:
            line = f"{key}={size}"
        out.append(line)
    return "\n".join(out) + "\n"


def augment(image: np.ndarray, boxes: np.ndarray, size: int, rng: np.random.Generator,
            train: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Letterbox into ``size`` with random scale/translate, horizontal flip and HSV jitter.

    Args:
        image: (H, W, 3) uint8 RGB.
        boxes: (K, 4) xyxy image pixels.
        size: the network input (pixels).
        rng: the draws' generator.
        train: False: the plain letterbox (evaluation), no jitter drawn.

    Returns:
        (size, size, 3) uint8 RGB and boxes (xyxy, net-input pixels) clipped, tiny ones dropped.
    """
    import cv2

    h, w = image.shape[:2]
    s = min(size / w, size / h)
    if train:
        s *= rng.uniform(*TRAIN_SCALE_JITTER)
        tx = (size - w * s) / 2 + rng.uniform(-0.15, 0.15) * size
        ty = (size - h * s) / 2 + rng.uniform(-0.15, 0.15) * size
    else:
        tx, ty = (size - w * s) // 2, (size - h * s) // 2
    M = np.array([[s, 0, tx], [0, s, ty]])
    grey = round(LETTERBOX_GREY * 255)
    out = cv2.warpAffine(image, M, (size, size), flags=cv2.INTER_LINEAR, borderValue=(grey, grey, grey))
    b = boxes * s + [tx, ty, tx, ty]
    if train:
        if rng.random() < 0.5:
            out = out[:, ::-1].copy()
            b = np.column_stack([size - b[:, 2], b[:, 1], size - b[:, 0], b[:, 3]])
        hsv = cv2.cvtColor(out, cv2.COLOR_RGB2HSV).astype(np.float32)
        hsv[..., 0] = (hsv[..., 0] + rng.uniform(-0.015, 0.015) * 180) % 180
        hsv[..., 1] *= rng.uniform(0.6, 1.4)
        hsv[..., 2] *= rng.uniform(0.6, 1.4)
        out = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB)
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    b = np.clip(b, 0, size)
    keep = ((b[:, 2] - b[:, 0]) > 3) & ((b[:, 3] - b[:, 1]) > 3) & \
        ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) > 0.4 * np.maximum(area, 1e-9))
    return out, b[keep]


class YoloLoss:
    """The YOLOv3 loss: each truth box goes to its best-fitting anchor (by width/height IoU)
    over all heads; BCE on the cell offsets, squared error on log width/height (weighted
    2 - w h / img^2), BCE objectness with predictions that overlap a truth box by more than
    ``ignore_thresh`` left out of the no-object term, BCE on the class.

    Args:
        model: the network trained (its heads' anchors).
        ignore_thresh: the IoU above which a prediction is no negative.
    """

    def __init__(self, model: Darknet, ignore_thresh: float = 0.7):
        self.model = model
        self.ignore = ignore_thresh
        self.anchors = torch.cat([yl.anchors for yl in model.yolo_layers])
        self.head_of = torch.cat([torch.full((len(yl.anchors),), i) for i, yl in enumerate(model.yolo_layers)])
        self.bce = nn.BCEWithLogitsLoss(reduction="sum")

    def __call__(self, heads: list[torch.Tensor], targets: list[torch.Tensor], img: int) -> tuple[torch.Tensor, dict]:
        """Args: raw head outputs, per image (K, 4) xyxy truth boxes in net pixels."""
        B = heads[0].shape[0]
        parts = {"box": torch.zeros(()), "obj": torch.zeros(()), "noobj": torch.zeros(()), "cls": torch.zeros(())}
        first = 0
        for h_i, (raw, yl) in enumerate(zip(heads, self.model.yolo_layers)):
            _, A, H, W, _ = raw.shape
            stride = img / W
            obj_t = torch.zeros(B, A, H, W)
            noobj = torch.ones(B, A, H, W, dtype=torch.bool)
            with torch.no_grad():
                pred = yl.decode(raw.detach(), img).view(B, A, H, W, -1)
                pred_xyxy = xywh_to_xyxy(pred[..., :4])
            for b, t in enumerate(targets):
                if len(t) == 0:
                    continue
                ious = box_iou(pred_xyxy[b].view(-1, 4), t).max(1).values.view(A, H, W)
                noobj[b] &= ious <= self.ignore
                wh = t[:, 2:] - t[:, :2]
                cxy = (t[:, :2] + t[:, 2:]) / 2
                inter = torch.minimum(wh[:, None], self.anchors[None]).prod(-1)
                best = (inter / (wh.prod(-1)[:, None] + self.anchors.prod(-1)[None] - inter)).argmax(1)
                for k in torch.nonzero(self.head_of[best] == h_i).flatten().tolist():
                    a = int(best[k]) - first
                    gx, gy = cxy[k] / stride
                    gi, gj = min(int(gx), W - 1), min(int(gy), H - 1)
                    p = raw[b, a, gj, gi]
                    anchor = yl.anchors[a]
                    weight = 2.0 - float(wh[k].prod()) / (img * img)
                    txy = torch.stack([gx - gi, gy - gj]).clamp(0, 1)
                    twh = torch.log(wh[k] / anchor + 1e-9)
                    parts["box"] = parts["box"] + weight * (
                        nn.functional.binary_cross_entropy_with_logits(p[:2], txy, reduction="sum")
                        + ((p[2:4] - twh) ** 2).sum())
                    parts["cls"] = parts["cls"] + self.bce(p[5:], torch.ones_like(p[5:]))
                    obj_t[b, a, gj, gi] = 1.0
                    noobj[b, a, gj, gi] = False
            obj_logit = raw[..., 4]
            pos = obj_t > 0
            parts["obj"] = parts["obj"] + self.bce(obj_logit[pos], obj_t[pos])
            parts["noobj"] = parts["noobj"] + self.bce(obj_logit[noobj], obj_t[noobj])
            first += A
        total = sum(parts.values()) / B
        return total, {k: float(v.detach()) / B for k, v in parts.items()}


def init_from_coco(model: Darknet) -> int:
    """Copy every COCO yolov3-tiny tensor whose shape fits (all but the class heads).

    Args:
        model: the network to start from COCO; its fitting parameters are replaced.

    Returns:
        The number of tensors copied.
    """
    cfg, weights = coco_tiny_files()
    coco = load_cfg(cfg)
    read_darknet_weights(coco, weights)
    own = model.state_dict()
    copied = {k: v for k, v in coco.state_dict().items() if k in own and own[k].shape == v.shape}
    own.update(copied)
    model.load_state_dict(own)
    return len(copied)


def _batch(samples: list[Sample], idx, size: int, rng, train: bool, cache: dict):
    imgs, targets = [], []
    for i in idx:
        s = samples[i]
        if i not in cache:
            cache[i] = s.rgb()
        im, b = augment(cache[i], s.boxes, size, rng, train)
        imgs.append(torch.from_numpy(im).permute(2, 0, 1).float() / 255.0)
        targets.append(torch.from_numpy(b).float())
    return torch.stack(imgs), targets


def _optimizer_state(opt: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    out = {}
    for i, st in opt.state_dict()["state"].items():
        for k, v in st.items():
            out[f"opt.{i}.{k}"] = torch.as_tensor(v).clone()
    return out


def _load_optimizer_state(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor]) -> None:
    sd = opt.state_dict()
    state: dict[int, dict] = {}
    for key, v in tensors.items():
        _, i, k = key.split(".", 2)
        state.setdefault(int(i), {})[k] = v
    sd["state"] = state
    opt.load_state_dict(sd)


def _resume_from(ckpt: Path, cfg_text: str, model: Darknet, opt: torch.optim.Optimizer) -> tuple[int, list[dict]]:
    """Load a checkpoint of :func:`train_detector` into ``model`` and ``opt``.

    Returns:
        The epochs it had done and their history.

    Raises:
        TrainError: a file that is no checkpoint of this cfg (cut short, or made by another
            run).
    """
    from safetensors import SafetensorError, safe_open

    again = "delete it or drop --resume"
    try:
        with safe_open(str(ckpt), "pt") as fh:
            meta = fh.metadata() or {}
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    except (SafetensorError, OSError, ValueError) as exc:
        raise TrainError(f"{ckpt}: not a readable checkpoint ({exc}); {again}") from None
    if meta.get("cfg") != cfg_text:
        raise TrainError(f"{ckpt}: made for another cfg; {again}")
    try:
        model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
        _load_optimizer_state(opt, {k: v for k, v in tensors.items() if k.startswith("opt.")})
        start, history = int(meta["epoch"]), json.loads(meta.get("history", "[]"))
    except (KeyError, ValueError, RuntimeError) as exc:  # json's errors are ValueErrors
        raise TrainError(f"{ckpt}: not a checkpoint of this training ({type(exc).__name__}: {one_line(exc)}); "
                         f"{again}") from None
    return start, history


def train_detector(data: str | Path, output: str | Path, cfg: str | Path | None = None, init: str = "coco-tiny",
                   epochs: int = 30, img: int = 320, batch: int = 16, anchors: str = "auto", seed: int = 0,
                   lr: float = 1e-3, resume: bool = False, progress=None, max_images: int | None = None,
                   log=None, freeze: int | None = None, label_classes=None) -> dict:
    """Fine-tune a one-class YOLO and write ``OUTPUT`` (.safetensors or .weights) with its cfg
    beside it (``OUTPUT`` with suffix ``.cfg``) and a ``.json`` training record.

    Args:
        data: a YOLO-format folder (see :func:`load_dataset`).
        output: the model file to write; checkpoints go to ``OUTPUT.ckpt.safetensors`` after
            each epoch.
        cfg: the architecture (default: our yolov3-tiny.cfg, made one-class).
        init: ``coco-tiny`` (the official COCO weights), ``none`` (random), or a model file.
        epochs, img, batch, lr: schedule (Adam, cosine decay, one epoch of warm-up).
        anchors: ``auto`` (k-means, 1 - IoU, on the training boxes at ``img``) or ``cfg``.
        seed: makes the run deterministic (shuffling, augmentation, initialisation).
        resume: continue from the checkpoint of an earlier run with the same arguments.
        progress: a callable wrapping an iterable (a progress bar).
        max_images: train on the first this many images only (None: all).
        log: a callable for lines (warnings, each epoch's mean loss).
        freeze: blocks at the start of the cfg left as initialised (weights and BN statistics);
            default 9 (tiny's backbone up to stride 16) when starting from COCO, else 0.
        label_classes: the label classes trained as apples (:func:`load_dataset`; None: every
            class, and ``log`` is told when there are several).

    Returns:
        The training record (also written as JSON; no clock times in it, so a rerun writes the
        same bytes) and, under ``"seconds"``, the time the training took.

    Raises:
        TrainError: bad data (no apple box at all among it), a checkpoint that does not fit, a
            learning rate that is not a positive finite number, an input size
            :func:`net_size_problem` refuses, a seed outside 0-``MAX_SEED``.
    """
    import time

    from apple_cli.detect.darknet import write_darknet_weights
    from apple_cli.detect.yolo import WEIGHTS_DIR
    from apple_cli.fileio import write_json, write_text

    lr = require_number(lr, "the learning rate", TrainError, 0.0, above=True)
    if problem := net_size_problem(img):
        raise TrainError(problem)
    if not 0 <= seed <= MAX_SEED:
        raise TrainError(f"the seed must be 0-{MAX_SEED}, got {seed}")
    output = Path(output)
    if output.suffix not in (".safetensors", ".weights"):
        raise TrainError(f"{output}: the model file must end in .safetensors or .weights")
    base_cfg = Path(cfg) if cfg else WEIGHTS_DIR / "yolov3-tiny.cfg"
    text = read_cfg_text(base_cfg)
    blocks = parse_cfg_text(text, str(base_cfg))
    with torch.device("meta"):  # building it names the cfg's errors; no weights drawn or stored
        base = Darknet(blocks, str(base_cfg))
    n_anchor = len(base.blocks[base.yolo_index[0]].ints("anchors")) // 2
    torch.manual_seed(seed)
    notes: list[str] = []
    samples = load_dataset(data, label_classes, notes)
    for note in notes:
        if log:
            log(f"Warning: {note}")
    if max_images:
        samples = samples[:max_images]
    if not any(len(s.boxes) for s in samples):  # it would learn to find no apple, and say nothing
        raise TrainError(f"{data}: no apple box in the {len(samples)} image(s) trained on: a detector trained so "
                         "finds none")
    new_anchors = None
    if anchors == "auto":
        wh = np.concatenate([(s.boxes[:, 2:] - s.boxes[:, :2]) for s in samples])
        if len(wh) >= n_anchor:
            # boxes scale with the letterbox factor; the images of one dataset share a size
            h, w = samples[0].rgb().shape[:2]
            new_anchors = kmeans_anchors(wh * min(img / w, img / h), n_anchor, seed)
    cfg_text = one_class_cfg(text, new_anchors, img)
    # named after the cfg given (its lines are the one-class text's): OUTPUT.cfg is not written yet
    model = Darknet(parse_cfg_text(cfg_text, str(base_cfg)), str(base_cfg))
    if init == "coco-tiny":
        copied = init_from_coco(model)
    elif init == "none":
        copied = 0
    else:
        src = Path(init)
        if src.suffix == ".safetensors":
            load_safetensors(model, src)
        else:
            read_darknet_weights(model, src)
        copied = len(model.state_dict())
    # objectness starts low (few cells hold an apple): a prior of 0.01
    for yl_i in model.yolo_index:
        conv = model.layers[yl_i - 1].conv
        if conv.bias is None:  # batch_normalize in the head: Darknet's heads are linear, with a bias
            raise TrainError(f"{base_cfg}: the convolution before the [yolo] at line {base.blocks[yl_i].line} has "
                             "batch_normalize=1; a detection head needs its bias")
        if init == "coco-tiny" or init == "none":
            with torch.no_grad():
                nn.init.normal_(conv.weight, 0, 0.01)
                bias = conv.bias.view(-1, 6)
                bias.zero_()
                bias[:, 4] = -4.6
    freeze = (9 if init == "coco-tiny" else 0) if freeze is None else freeze
    frozen = model.layers[:freeze]
    for p in frozen.parameters():
        p.requires_grad_(False)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=lr, weight_decay=5e-4)
    loss_fn = YoloLoss(model)
    ckpt = output.with_name(output.name + ".ckpt.safetensors")
    start = 0
    history: list[dict] = []
    if resume and ckpt.is_file():
        start, history = _resume_from(ckpt, cfg_text, model, opt)
    elif resume and log:
        log(f"no checkpoint {ckpt} to resume from: training from epoch 1")
    steps_per_epoch = math.ceil(len(samples) / batch)
    total_steps = steps_per_epoch * epochs
    cache: dict = {}
    t0 = time.time()
    for epoch in range(start, epochs):
        model.train()
        frozen.eval()  # frozen blocks keep their BN statistics
        rng = np.random.default_rng([seed, epoch])
        order = rng.permutation(len(samples))
        losses = []
        batches = [order[i:i + batch] for i in range(0, len(order), batch)]
        bar = progress(batches, f"epoch {epoch + 1}/{epochs}") if progress else contextlib.nullcontext(batches)
        with bar as it:
            for step, idx in enumerate(it):
                g = epoch * steps_per_epoch + step
                warm = min(1.0, (g + 1) / steps_per_epoch)
                for group in opt.param_groups:
                    group["lr"] = lr * warm * 0.5 * (1 + math.cos(math.pi * g / total_steps))
                x, targets = _batch(samples, idx, img, rng, True, cache)
                loss, parts = loss_fn(model(x), targets, img)
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], 10.0)
                opt.step()
                losses.append(float(loss.detach()))
                if hasattr(it, "label"):
                    it.label = f"epoch {epoch + 1}/{epochs} loss {np.mean(losses[-20:]):.3f}"
        history.append({"epoch": epoch + 1, "loss": float(np.mean(losses))})
        if log:
            log(f"epoch {epoch + 1}: mean loss {history[-1]['loss']:.4f}")
        state = {f"model.{k}": v.contiguous() for k, v in model.state_dict().items()}
        state.update(_optimizer_state(opt))
        from safetensors.torch import save

        from apple_cli.fileio import write_bytes

        write_bytes(ckpt, save(state, metadata={"epoch": str(epoch + 1), "cfg": cfg_text,
                                                "history": json.dumps(history)}))
    model.eval()
    write_text(output.with_suffix(".cfg"), cfg_text)
    write_text(output.with_suffix(".names"), "apple\n")
    record = {"data": str(data), "images": len(samples), "boxes": int(sum(len(s.boxes) for s in samples)),
              "cfg": str(base_cfg), "init": init, "tensors_initialised": copied, "epochs": epochs, "img": img,
              "batch": batch, "lr": lr, "seed": seed, "frozen_blocks": freeze, "anchors": None if new_anchors is None
              else np.round(new_anchors).tolist(), "history": history,
              "label_classes": None if label_classes is None else sorted({int(c) for c in label_classes}),
              "notes": notes}
    if output.suffix == ".safetensors":
        save_safetensors(model, output, {"record": json.dumps(record)}, half=True)
    else:
        write_darknet_weights(model, output)
    write_json(output.with_suffix(".json"), record)
    return {**record, "seconds": round(time.time() - t0, 1)}


def evaluate_detector(detector, samples: list[Sample], iou_threshold: float = 0.5) -> dict:
    """AP50 (all-point interpolation) and recall/precision at the detector's confidence.

    The detector runs once at a low confidence; recall and precision count the detections at
    or above its own ``conf``. Without truth boxes AP50 and recall are None (undefined, not
    0), and without detections at ``conf`` so is precision.

    Args:
        detector: a :class:`~apple_cli.detect.yolo.YoloDetector` (its ``conf`` is restored).
        samples: the images with their truth boxes.
        iou_threshold: the overlap at which a detection finds a truth box.

    Returns:
        ``{"images", "apples", "ap50", "recall", "precision", "conf"}``.
    """
    from apple_cli.evaluate import rate

    conf = detector.conf
    detector.conf = 0.001
    scored, n_truth = [], 0
    tp_at, fp_at = 0, 0
    try:
        for s in samples:
            det = detector.detect([s.rgb()])[0]
            n_truth += len(s.boxes)
            matched = np.zeros(len(s.boxes), bool)
            ious = box_iou(torch.from_numpy(det[:, :4]).double(), torch.from_numpy(s.boxes).double()).numpy() \
                if len(det) and len(s.boxes) else np.zeros((len(det), len(s.boxes)))
            for i in np.argsort(-det[:, 4], kind="stable"):
                j = int(np.argmax(ious[i])) if ious.shape[1] else -1
                hit = j >= 0 and ious[i, j] >= iou_threshold and not matched[j]
                if hit:
                    matched[j] = True
                scored.append((float(det[i, 4]), hit))
                if det[i, 4] >= conf:
                    tp_at += hit
                    fp_at += not hit
    finally:
        detector.conf = conf
    scored.sort(key=lambda x: -x[0])
    hits = np.array([h for _, h in scored], bool)
    tp = np.cumsum(hits)
    fp = np.cumsum(~hits)
    recall = tp / max(n_truth, 1)
    precision = tp / np.maximum(tp + fp, 1)
    mrec = np.concatenate([[0], recall, [1]])
    mpre = np.concatenate([[1], precision, [0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    ap = float(np.sum((mrec[1:] - mrec[:-1]) * mpre[1:]))
    return {"images": len(samples), "apples": n_truth, "ap50": ap if n_truth else None,
            "recall": rate(tp_at, n_truth), "precision": rate(tp_at, tp_at + fp_at), "conf": conf}


def supervisely_boxes(path: str | Path, image_size: tuple[int, int] | None = None) -> list[tuple[str, list[float]]]:
    """The objects of a Supervisely image annotation as ``(classTitle, [x1, y1, x2, y2])``: a
    rectangle's corners, or the bounding box of another geometry's exterior points.

    Args:
        path: the annotation.
        image_size: the photo's ``(width, height)``, checked against the annotation's ``size``
            when it has one: boxes drawn on a photo since resized, or on another photo, would
            be scored where they are not.

    Raises:
        TrainError: unreadable, not a JSON object, no ``objects`` list, an object without a class
            title or with fewer than two finite exterior points, a ``size`` other than
            ``image_size``, or a box wholly outside an ``image_size`` photo.

    Returns:
        The objects, in the annotation's order.
    """
    from apple_cli.fileio import read_json

    doc = read_json(path, TrainError)
    objects = doc.get("objects")
    if not isinstance(objects, list):
        raise TrainError(f"{path}: not a Supervisely annotation (no list of objects)")
    size = doc.get("size") if isinstance(doc.get("size"), dict) else {}
    drawn = (size.get("width"), size.get("height"))
    if image_size is not None and all(isinstance(v, int) for v in drawn) and drawn != tuple(image_size):
        raise TrainError(f"{path}: its boxes are drawn on a {drawn[0]}x{drawn[1]} image, and the photo is "
                         f"{image_size[0]}x{image_size[1]} (resized since, or another photo's annotation?)")
    labelled = []
    for i, o in enumerate(objects):
        o = o if isinstance(o, dict) else {}
        points = o.get("points") if isinstance(o.get("points"), dict) else {}
        try:
            xy = np.array(points.get("exterior"), dtype=float)
        except (TypeError, ValueError):  # ragged or not numbers
            xy = np.zeros((0, 2))
        title = o.get("classTitle")
        if not isinstance(title, str) or xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 2 \
                or not np.isfinite(xy).all():
            raise TrainError(f"{path}: object {i} has no classTitle or no exterior points")
        box = [*xy.min(0).tolist(), *xy.max(0).tolist()]
        # a box off the photo can be neither found nor called false: it would only bias the scores
        if image_size is not None and not (box[0] < image_size[0] and box[1] < image_size[1]
                                           and box[2] > 0 and box[3] > 0):
            raise TrainError(f"{path}: object {i}'s box ({', '.join(f'{v:g}' for v in box)}) lies outside the "
                             f"{image_size[0]}x{image_size[1]} photo")
        labelled.append((title, box))
    return labelled


def supervisely_annotation(image: str | Path) -> Path:
    """The Supervisely annotation of a photo: ``IMAGE.png.json`` beside it (Supervisely's own
    name), ``IMAGE.json`` beside it, or ``../ann/IMAGE.png.json`` (a Supervisely dataset's
    ``img/`` and ``ann/`` folders), the first that exists.

    Args:
        image: the photo.

    Returns:
        The annotation's path.

    Raises:
        TrainError: none of them exists (the message names the three).
    """
    image = Path(image)
    tried = [image.parent / f"{image.name}.json", image.with_suffix(".json"),
             image.parent.parent / "ann" / f"{image.name}.json"]
    found = next((p for p in tried if p.is_file()), None)
    if found is None:
        raise TrainError(f"{image}: no Supervisely annotation for it (none of {', '.join(map(str, tried))} exists)")
    return found


def supervisely_photo(annotation: str | Path) -> Path:
    """The photo a Supervisely annotation is drawn on, where :func:`supervisely_annotation`
    would find that annotation from it: ``IMAGE.png`` beside ``IMAGE.png.json`` or in its
    dataset's ``img/`` (for ``ann/IMAGE.png.json``); ``IMAGE`` with a photo's suffix beside
    ``IMAGE.json``. The first that exists.

    Args:
        annotation: the annotation (``.json``).

    Returns:
        The photo's path.

    Raises:
        TrainError: none of them exists (the message names where it looked).
    """
    annotation = Path(annotation)
    stem = annotation.name[:-len(annotation.suffix)]
    if Path(stem).suffix.lower() in IMAGE_SUFFIXES:
        tried = [annotation.parent / stem, annotation.parent.parent / "img" / stem]
    else:
        tried = [annotation.parent / f"{stem}{suffix}" for suffix in IMAGE_SUFFIXES]
    found = next((p for p in tried if p.is_file()), None)
    if found is None:
        raise TrainError(f"{annotation}: no photo of this annotation found (none of {', '.join(map(str, tried))} "
                         "exists): give the photo")
    return found


def evaluate_on_photo(detector, image: str | Path, truth_class: str = "apple_manual_annot",
                      distractor_prefix: str = "TB_manual") -> dict:
    """Recall of hand-boxed apples in a photo with a Supervisely annotation
    (:func:`supervisely_annotation`), and how many distractor boxes (e.g. tennis balls) a
    detection covers at IoU >= 0.5: of the detector's boxes, and of those ``detect`` keeps
    (whose mask fills them, :func:`~apple_cli.detect.mask.verified_masks`).

    Args:
        detector: a :class:`~apple_cli.detect.yolo.YoloDetector`.
        image: the photo; its annotation lies beside it or in its dataset's ``ann/``. Or that
            annotation (``.json``), for the photo :func:`supervisely_photo` finds.
        truth_class: the class title of the hand-drawn apple boxes.
        distractor_prefix: the start of the distractors' class titles.

    Returns:
        ``{"image", "apples", "apples_found", "apples_kept", "distractors",
        "distractors_called_apple", "distractors_kept", "detections", "detections_kept", "img",
        "conf"}``.

    Raises:
        TrainError: not a photo, unreadable image or annotation, an annotation drawn on an
            image of another size, or an annotation without its photo.
    """
    image = Path(image)
    if (note := file_kind_note(image, "not a photo", IMAGE_SUFFIXES)) is not None:
        raise TrainError(f"{image}: {note}")
    if image.suffix.lower() == ".json":
        ann, image = image, supervisely_photo(image)
    else:
        ann = supervisely_annotation(image)
    im, said = read_photo(image)
    if im is None:
        raise TrainError(unreadable(f"{image}: not a readable image", said))
    labelled = supervisely_boxes(ann, (im.shape[1], im.shape[0]))

    def boxes(pred):
        return torch.tensor([box for title, box in labelled if pred(title)], dtype=torch.float64).reshape(-1, 4)

    apples, distractors = boxes(lambda c: c == truth_class), boxes(lambda c: c.startswith(distractor_prefix))
    det = detector.detect([im])[0]
    kept, _ = verified_masks(im, det)

    def covered(t, boxes):
        if not len(t) or not len(boxes):
            return 0
        return int((box_iou(t, torch.from_numpy(boxes[:, :4]).double()).max(1).values >= 0.5).sum())

    return {"image": str(image), "apples": len(apples), "apples_found": covered(apples, det),
            "apples_kept": covered(apples, kept), "distractors": len(distractors),
            "distractors_called_apple": covered(distractors, det), "distractors_kept": covered(distractors, kept),
            "detections": len(det), "detections_kept": len(kept), "img": detector.img_size, "conf": detector.conf}
