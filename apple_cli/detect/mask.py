"""Masks inside detector boxes: the paper's threshold / contour / morphology chain, with depth
to reject what is not above the table and a watershed to share touching apples out."""

from __future__ import annotations

import numpy as np

from apple_cli.detect.color import MIN_SATURATION

MIN_HEIGHT_M = 0.006  # above the table plane: below this is table (noise is ~2 mm)
MAX_HEIGHT_M = 0.20


BOX_PAD_FRACTION = 0.06  # of the box size, on each side
BOX_PAD_PX = 2


def box_padding(box) -> tuple[float, float]:
    """How far (x, y pixels) a box's mask may reach past it: detector boxes are often a few
    pixels tight, and a mask cut at the box edge cuts the apple's cloud."""
    return (max(BOX_PAD_PX, BOX_PAD_FRACTION * (box[2] - box[0])),
            max(BOX_PAD_PX, BOX_PAD_FRACTION * (box[3] - box[1])))


def mask_window(box, width: int, height: int) -> tuple[int, int, int, int]:
    """The pixels ``x1:x2, y1:y2`` a box's mask may take: the box grown by
    :func:`box_padding`, clipped to the image."""
    px, py = box_padding(box)
    return (max(0, int(np.floor(box[0] - px))), max(0, int(np.floor(box[1] - py))),
            min(width, int(np.ceil(box[2] + px))), min(height, int(np.ceil(box[3] + py))))


def masks_in_boxes(color: np.ndarray, boxes: np.ndarray, height: np.ndarray | None = None) -> np.ndarray:
    """One mask per box as a label image.

    Inside each box: with ``height`` (metres above the table per colour pixel, NaN unknown),
    pixels ``MIN_HEIGHT_M``..``MAX_HEIGHT_M`` above the table; where depth is unknown (or for
    plain images) a saturation threshold above the box border's (the paper's threshold
    segmentation). Pixels claimed by several boxes go to the box whose watershed on the colour
    image, from its centre, reaches them (else the nearest centre). Each mask keeps its largest contour, opened (stems, thin
    leaves) and hole-filled.

    Args:
        color: (H, W, 3) uint8 RGB.
        boxes: (K, >= 4) x1 y1 x2 y2 in pixels.
        height: optional (H, W) float height above the table.

    Returns:
        (H, W) uint8 labels, 0 background, k + 1 = box k (at most 254 boxes).
    """
    import cv2

    H, W = color.shape[:2]
    labels = np.zeros((H, W), np.uint8)
    if len(boxes) == 0:
        return labels
    boxes = np.asarray(boxes, float)[:254]
    markers = np.zeros((H, W), np.int32)
    fg_all = np.zeros((H, W), bool)
    claims = np.zeros((H, W), np.int32)  # how many boxes hold a pixel
    boxes_i = []
    for k, b in enumerate(boxes):
        x1, y1, x2, y2 = mask_window(b, W, H)
        boxes_i.append((x1, y1, x2, y2))
        if x2 - x1 < 2 or y2 - y1 < 2:
            continue
        sat = cv2.cvtColor(np.ascontiguousarray(color[y1:y2, x1:x2]), cv2.COLOR_RGB2HSV)[..., 1]
        fg = _foreground(sat, None if height is None else height[y1:y2, x1:x2])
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
    for k, (x1, y1, x2, y2) in enumerate(boxes_i):
        if x2 - x1 < 2 or y2 - y1 < 2:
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


def _foreground(sat: np.ndarray, height: np.ndarray | None) -> np.ndarray:
    """Apple pixels of one box: by height above the table where depth is known, else by
    saturation (above the box border's, which is mostly background, and ``MIN_SATURATION``)."""
    border = np.concatenate([sat[0], sat[-1], sat[:, 0], sat[:, -1]])
    fg = sat >= max(MIN_SATURATION, float(np.percentile(border, 50)) + 25)
    if height is not None:
        known = np.isfinite(height)
        fg = np.where(known, (height >= MIN_HEIGHT_M) & (height <= MAX_HEIGHT_M), fg)
    return fg


def _nearest(boxes: np.ndarray, k: int, x1: int, y1: int, x2: int, y2: int) -> np.ndarray:
    """Pixels of box k's window whose nearest box centre (in box-size units) is box k's."""
    yy, xx = np.mgrid[y1:y2, x1:x2]
    c = (boxes[:, :2] + boxes[:, 2:4]) / 2
    s = np.maximum(boxes[:, 2:4] - boxes[:, :2], 1)
    d = ((xx[..., None] - c[:, 0]) / s[:, 0]) ** 2 + ((yy[..., None] - c[:, 1]) / s[:, 1]) ** 2
    return d.argmin(-1) == k


MIN_FILL = 0.35  # an apple's mask fills about pi/4 of its box; a box straddling two apples much less


def verified_masks(color: np.ndarray, boxes: np.ndarray, height: np.ndarray | None = None):
    """:func:`masks_in_boxes`, then boxes whose mask fills less than ``MIN_FILL`` of them
    (spurious boxes between touching apples, shadows) dropped and the masks redone without them.

    Returns:
        ``(boxes kept, labels)``.
    """
    boxes = np.asarray(boxes, np.float32).reshape(-1, np.asarray(boxes).shape[-1] if len(boxes) else 5)
    labels = masks_in_boxes(color, boxes, height)
    if not len(boxes):
        return boxes, labels
    area = np.maximum((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]), 1.0)
    inside = np.zeros(len(boxes))
    for k, b in enumerate(boxes):  # the mask's share of the box itself (masks may grow past it)
        x1, y1 = max(0, int(np.floor(b[0]))), max(0, int(np.floor(b[1])))
        inside[k] = np.count_nonzero(labels[y1:max(y1, int(np.ceil(b[3]))), x1:max(x1, int(np.ceil(b[2])))] == k + 1)
    keep = inside / area >= MIN_FILL
    if keep.all():
        return boxes, labels
    return boxes[keep], masks_in_boxes(color, boxes[keep], height)
