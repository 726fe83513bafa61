"""Masks inside detector boxes: the paper's threshold / contour / morphology chain, with depth
to reject what is not above the table and a watershed to share touching apples out."""

from __future__ import annotations

import numpy as np

from apple_cli.detect.color import MIN_SATURATION

MIN_HEIGHT_M = 0.006  # above the table plane: below this is table (at least; see masks_in_boxes)
MAX_HEIGHT_M = 0.20
MIN_FILL = 0.35  # an apple's mask fills about pi/4 of its box; a box straddling two apples much less


BOX_PAD_FRACTION = 0.06  # of the box size, on each side
BOX_PAD_PX = 2


def box_padding(box) -> tuple[float, float]:
    """How far a box's mask may reach past it: detector boxes are often a few pixels tight, and
    a mask cut at the box edge cuts the apple's cloud.

    Args:
        box: x1 y1 x2 y2 (pixels).

    Returns:
        ``(x, y)`` pixels.
    """
    return (max(BOX_PAD_PX, BOX_PAD_FRACTION * (box[2] - box[0])),
            max(BOX_PAD_PX, BOX_PAD_FRACTION * (box[3] - box[1])))


def mask_window(box, width: int, height: int) -> tuple[int, int, int, int]:
    """The pixels a box's mask may take: the box grown by :func:`box_padding`, clipped to the
    image.

    Args:
        box: x1 y1 x2 y2 (pixels).
        width, height: the image's size.

    Returns:
        ``(x1, y1, x2, y2)`` integer pixels, read as ``x1:x2, y1:y2``.
    """
    px, py = box_padding(box)
    return (max(0, int(np.floor(box[0] - px))), max(0, int(np.floor(box[1] - py))),
            min(width, int(np.ceil(box[2] + px))), min(height, int(np.ceil(box[3] + py))))


def masks_in_boxes(color: np.ndarray, boxes: np.ndarray, height: np.ndarray | None = None,
                   min_height: float = MIN_HEIGHT_M) -> np.ndarray:
    """One mask per box as a label image.

    Inside each box: with ``height`` (metres above the table per colour pixel, NaN unknown),
    pixels ``min_height``..``MAX_HEIGHT_M`` above the table; where depth is unknown (or for
    plain images) a saturation threshold above the box border's (the paper's threshold
    segmentation). In a plain image, a box that threshold leaves under ``MIN_FILL`` (pale apples
    among saturated leaves) is cut by :func:`grabcut_foreground` instead. Pixels claimed by
    several boxes go to the box whose watershed on the colour image, from its centre, reaches
    them (else the nearest centre). Each mask keeps its largest contour, opened (stems, thin
    leaves) and hole-filled.

    Args:
        color: (H, W, 3) uint8 RGB.
        boxes: (K, >= 4) x1 y1 x2 y2 in pixels.
        height: optional (H, W) float height above the table.
        min_height: metres; below it is table (``Plane.table_band(MIN_HEIGHT_M)`` follows the
            table's noise, which grows with the distance).

    Returns:
        (H, W) uint8 labels, 0 background, k + 1 = box k (at most 254 boxes).
    """
    return _labels(color, np.asarray(boxes, float)[:254], _box_foregrounds(color, boxes, height, min_height))


def _box_foregrounds(color: np.ndarray, boxes: np.ndarray, height: np.ndarray | None, min_height: float) -> list:
    """Each box's foreground before boxes share pixels out (see :func:`masks_in_boxes`).

    Returns:
        Per box (at most 254), ``((x1, y1, x2, y2), fg)``: its :func:`mask_window` and a bool
        mask of it, or None where the window is under 2 pixels wide or high.
    """
    import cv2

    H, W = color.shape[:2]
    out = []
    boxes = np.asarray(boxes, float)[:254]
    for k, b in enumerate(boxes):
        x1, y1, x2, y2 = window = mask_window(b, W, H)
        fg = None
        if x2 - x1 >= 2 and y2 - y1 >= 2:
            sat = cv2.cvtColor(np.ascontiguousarray(color[y1:y2, x1:x2]), cv2.COLOR_RGB2HSV)[..., 1]
            fg = _foreground(sat, None if height is None else height[y1:y2, x1:x2], min_height)
            if height is None and _box_fill(fg, b, x1, y1) < MIN_FILL:
                fg = grabcut_foreground(color, b, window)
                if _box_fill(fg, b, x1, y1) < MIN_FILL and len(boxes) > 1:
                    fg = grabcut_foreground(color, b, window, np.delete(boxes, k, 0))
        out.append((window, fg))
    return out


def _labels(color: np.ndarray, boxes: np.ndarray, foregrounds: list) -> np.ndarray:
    """The label image of :func:`masks_in_boxes` from the boxes' :func:`_box_foregrounds`."""
    import cv2

    H, W = color.shape[:2]
    labels = np.zeros((H, W), np.uint8)
    if len(boxes) == 0:
        return labels
    markers = np.zeros((H, W), np.int32)
    fg_all = np.zeros((H, W), bool)
    claims = np.zeros((H, W), np.int32)  # how many boxes hold a pixel
    for k, ((x1, y1, x2, y2), fg) in enumerate(foregrounds):
        if fg is None:
            continue
        fg_all[y1:y2, x1:x2] |= fg
        claims[y1:y2, x1:x2] += 1
        # the marker: the middle of the box (a third of its size), where it is foreground
        cx, cy, rx, ry = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) / 6, (y2 - y1) / 6
        yy, xx = np.ogrid[y1:y2, x1:x2]
        core = (((xx - cx) / max(rx, 1)) ** 2 + ((yy - cy) / max(ry, 1)) ** 2 <= 1) & fg
        markers[y1:y2, x1:x2][core & (markers[y1:y2, x1:x2] == 0)] = k + 1
    owner = np.zeros((H, W), np.int32)
    if (claims > 1).any():
        # shared pixels: a watershed on the colour image from the box centres decides
        ws = markers.copy()
        ws[~fg_all] = len(boxes) + 1
        cv2.watershed(np.ascontiguousarray(color[..., ::-1]), ws)
        owner = np.where((ws >= 1) & (ws <= len(boxes)), ws, 0)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    for k, ((x1, y1, x2, y2), fg) in enumerate(foregrounds):
        if fg is None:
            continue
        o, c = owner[y1:y2, x1:x2], claims[y1:y2, x1:x2]
        mine = (c == 1) | (o == k + 1)
        unowned = (o == 0) & (c > 1)
        if unowned.any():  # shared pixels the watershed left: the nearest box centre takes them
            mine |= unowned & _nearest(boxes, k, x1, y1, x2, y2)
        m = (mine & fg_all[y1:y2, x1:x2]).astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, kernel)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not contours:
            continue
        biggest = max(contours, key=cv2.contourArea)
        filled = np.zeros_like(m)
        cv2.drawContours(filled, [biggest], -1, 1, thickness=cv2.FILLED)
        region = labels[y1:y2, x1:x2]
        region[(filled > 0) & (region == 0)] = k + 1
    return labels


def _foreground(sat: np.ndarray, height: np.ndarray | None, min_height: float) -> np.ndarray:
    """Apple pixels of one box: by height above the table where depth is known, else by
    saturation (above the box border's, which is mostly background, and ``MIN_SATURATION``)."""
    border = np.concatenate([sat[0], sat[-1], sat[:, 0], sat[:, -1]])
    fg = sat >= max(MIN_SATURATION, float(np.percentile(border, 50)) + 25)
    if height is not None:
        known = np.isfinite(height)
        fg = np.where(known, (height >= min_height) & (height <= MAX_HEIGHT_M), fg)
    return fg


def _box_fill(fg: np.ndarray, box, x1: int, y1: int, label: int | None = None) -> float:
    """The share of ``box`` (image pixels) that ``fg``, a mask of the pixels from ``x1, y1`` on,
    covers; with ``label``, ``fg`` is a label image and its pixels of that label count."""
    bx1, by1 = max(0, int(np.floor(box[0])) - x1), max(0, int(np.floor(box[1])) - y1)
    inside = fg[by1:max(by1, int(np.ceil(box[3])) - y1), bx1:max(bx1, int(np.ceil(box[2])) - x1)]
    covered = np.count_nonzero(inside if label is None else inside == label)
    return covered / max((box[2] - box[0]) * (box[3] - box[1]), 1.0)


GRABCUT_CONTEXT = 0.5  # of the box size on each side: the background the colour models learn
GRABCUT_SIDE_PX = 96  # the box's longer side is cut at this size (the masks' detail is not needed)
GRABCUT_ITERATIONS = 5


def grabcut_foreground(color: np.ndarray, box, window: tuple[int, int, int, int], others=()) -> np.ndarray:
    """The object in a box by colour alone: OpenCV's GrabCut started from the box (inside
    probably object, around it background), on the box and ``GRABCUT_CONTEXT`` of its size
    around it, cut down to ``GRABCUT_SIDE_PX``.

    For plain images whose apples are no more saturated than what surrounds them (pale fruit
    among leaves). Without ``others``, a box that holds only part of an apple, or sits between
    two apples, finds the same colours inside and around it and comes back (nearly) empty, so
    the mask check drops it; so does a whole apple beside another one, which ``others`` then
    rescues. OpenCV's random generator is seeded on every call: the masks do not depend on what
    ran before.

    Args:
        color: (H, W, 3) uint8 RGB.
        box: x1, y1, x2, y2 in pixels.
        window: the pixels ``x1, y1, x2, y2`` the mask covers (:func:`mask_window`).
        others: boxes (x1, y1, x2, y2, ...) whose pixels around this one start as probably
            object too, not background (a neighbouring apple's colours would otherwise teach
            the background model the apple's).

    Returns:
        (y2 - y1, x2 - x1) bool mask of the window.
    """
    import cv2

    H, W = color.shape[:2]
    wx1, wy1, wx2, wy2 = window
    bw, bh = box[2] - box[0], box[3] - box[1]
    cx1, cy1 = max(0, int(np.floor(box[0] - GRABCUT_CONTEXT * bw))), max(0, int(np.floor(box[1] - GRABCUT_CONTEXT * bh)))
    cx2, cy2 = min(W, int(np.ceil(box[2] + GRABCUT_CONTEXT * bw))), min(H, int(np.ceil(box[3] + GRABCUT_CONTEXT * bh)))
    cx1, cy1, cx2, cy2 = min(cx1, wx1), min(cy1, wy1), max(cx2, wx2), max(cy2, wy2)
    scale = min(1.0, GRABCUT_SIDE_PX / max(bw, bh, 1.0))
    crop = np.ascontiguousarray(color[cy1:cy2, cx1:cx2])  # its colour models care not for channel order
    size = (max(1, round((cx2 - cx1) * scale)), max(1, round((cy2 - cy1) * scale)))
    small = cv2.resize(crop, size, interpolation=cv2.INTER_AREA) if scale < 1 else crop

    def cut(b):  # a box in the small crop's pixels, clipped to it
        return (max(0, int((b[0] - cx1) * scale)), max(0, int((b[1] - cy1) * scale)),
                min(small.shape[1], int(np.ceil((b[2] - cx1) * scale))),
                min(small.shape[0], int(np.ceil((b[3] - cy1) * scale))))

    mask = np.full(small.shape[:2], cv2.GC_BGD, np.uint8)
    for other in others:
        ox1, oy1, ox2, oy2 = cut(other)
        mask[oy1:oy2, ox1:ox2] = cv2.GC_PR_FGD
    x1, y1, x2, y2 = cut(box)
    mask[y1:y2, x1:x2] = cv2.GC_PR_FGD
    if x2 - x1 < 2 or y2 - y1 < 2 or not (mask == cv2.GC_BGD).any():
        return np.zeros((wy2 - wy1, wx2 - wx1), bool)  # no background around the box to learn from
    cv2.setRNGSeed(0)
    cv2.grabCut(small, mask, None, np.zeros((1, 65)), np.zeros((1, 65)), GRABCUT_ITERATIONS, cv2.GC_INIT_WITH_MASK)
    fg = ((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)).astype(np.uint8)
    if scale < 1:
        fg = cv2.resize(fg, (cx2 - cx1, cy2 - cy1), interpolation=cv2.INTER_NEAREST)
    return fg[wy1 - cy1:wy2 - cy1, wx1 - cx1:wx2 - cx1].astype(bool)


def _nearest(boxes: np.ndarray, k: int, x1: int, y1: int, x2: int, y2: int) -> np.ndarray:
    """Pixels of box k's window whose nearest box centre (in box-size units) is box k's."""
    yy, xx = np.mgrid[y1:y2, x1:x2]
    c = (boxes[:, :2] + boxes[:, 2:4]) / 2
    s = np.maximum(boxes[:, 2:4] - boxes[:, :2], 1)
    d = ((xx[..., None] - c[:, 0]) / s[:, 0]) ** 2 + ((yy[..., None] - c[:, 1]) / s[:, 1]) ** 2
    return d.argmin(-1) == k


PART_SHARE = 0.9  # of a box inside a larger one: a box on part of an apple another box holds


def part_boxes(boxes: np.ndarray) -> np.ndarray:
    """Which boxes lie (``PART_SHARE`` of their area or more) inside a larger box: detectors box
    part of an apple beside the whole of it, and NMS keeps both when the part is small. Apples
    of a batch are of a size, so a whole apple never fits inside another's box.

    Args:
        boxes: (K, >= 4) x1 y1 x2 y2.

    Returns:
        (K,) bool.
    """
    b = np.asarray(boxes, float)[:, :4]
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    iw = np.clip(np.minimum(b[:, None, 2], b[None, :, 2]) - np.maximum(b[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(b[:, None, 3], b[None, :, 3]) - np.maximum(b[:, None, 1], b[None, :, 1]), 0, None)
    inside = iw * ih >= PART_SHARE * np.maximum(area[:, None], 1e-9)  # [i, j]: box i inside box j
    return (inside & (area[None, :] > area[:, None])).any(1)


def verified_masks(color: np.ndarray, boxes: np.ndarray, height: np.ndarray | None = None,
                   min_height: float = MIN_HEIGHT_M):
    """:func:`masks_in_boxes` of the boxes that are not :func:`part_boxes`, then boxes whose
    mask fills less than ``MIN_FILL`` of them (spurious boxes between touching apples, shadows)
    dropped and the masks redone without them.

    Args:
        color, boxes, height, min_height: as :func:`masks_in_boxes`.

    Returns:
        ``(boxes kept, labels)``: labels as :func:`masks_in_boxes` gives them, numbered by the
        boxes kept.
    """
    boxes = np.asarray(boxes, np.float32).reshape(-1, np.asarray(boxes).shape[-1] if len(boxes) else 5)
    boxes = boxes[~part_boxes(boxes)][:254] if len(boxes) else boxes
    foregrounds = _box_foregrounds(color, boxes, height, min_height)
    labels = _labels(color, boxes.astype(float), foregrounds)
    if not len(boxes):
        return boxes, labels
    # the mask's share of the box itself (masks may grow past it)
    keep = np.array([_box_fill(labels, b, 0, 0, k + 1) >= MIN_FILL for k, b in enumerate(boxes)])
    if keep.all():
        return boxes, labels
    kept = [f for f, k in zip(foregrounds, keep) if k]
    return boxes[keep], _labels(color, boxes[keep].astype(float), kept)
