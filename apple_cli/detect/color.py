"""A colour/shape apple detector for uniform belts and tables (no weights).

Apples are saturated, belts and tables are not: foreground is saturation above a threshold
(Otsu's, never below ``MIN_SATURATION``), cleaned by morphology; touching apples are split by a
watershed on the distance transform (one marker per round core). Limits: a coloured or
textured background, green leaves, or apples the colour of the belt defeat it.
"""

from __future__ import annotations

import numpy as np

MIN_SATURATION = 70  # of 255; the synth table is about 40, apple skins 100-230
MIN_AREA_PX = 250
ROUND = 0.72  # area over the enclosing circle's: one apple seen from above is rounder
MIN_ROUNDNESS = 0.65  # below this a blob is not an apple (a split piece of two apples is ~0.8)
MAX_SIDE = 0.5  # of the image's smaller side: bigger blobs are background objects


def foreground_mask(color: np.ndarray) -> np.ndarray:
    """The pixels that may be apples: saturated, not too dark, opened and closed.

    Args:
        color: (H, W, 3) RGB uint8.

    Returns:
        (H, W) uint8, 1 = foreground.
    """
    import cv2

    hsv = cv2.cvtColor(color, cv2.COLOR_RGB2HSV)
    s, v = hsv[..., 1], hsv[..., 2]
    otsu, _ = cv2.threshold(s, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    fg = ((s >= max(MIN_SATURATION, otsu)) & (v >= 40)).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel)
    return cv2.morphologyEx(fg, cv2.MORPH_CLOSE, kernel)


def split_touching(fg: np.ndarray, color: np.ndarray, min_area: int = MIN_AREA_PX) -> np.ndarray:
    """Label image (int32, 0 background) with touching round blobs split.

    A component that is not round (area under ``ROUND`` of its enclosing circle's) is cut at
    the lowest distance-transform level that gives it several cores; a watershed on the colour
    image (the edge between two apples, the shaded crevice) from the cores shares it out.

    Args:
        fg: (H, W) foreground (:func:`foreground_mask`).
        color: (H, W, 3) RGB uint8.
        min_area: components smaller than this (pixels) are dropped.

    Returns:
        (H, W) int32 labels, 0 background.
    """
    import cv2

    n, comp, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
    dist = cv2.distanceTransform(fg, cv2.DIST_L2, 5)
    markers = np.zeros(fg.shape, np.int32)
    next_label = 1
    whole = np.zeros(n, np.int32)  # component -> label, for components kept whole
    split = False
    for c in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[c])
        if area < min_area:
            continue
        win = (slice(y, y + h), slice(x, x + w))  # work inside the component's box
        sel, d, mk = comp[win] == c, dist[win], markers[win]
        ys, xs = np.nonzero(sel)
        _, r = cv2.minEnclosingCircle(np.column_stack([xs, ys]).astype(np.float32))
        cores_lab, k = None, 1
        peak = d[sel].max()
        if area < ROUND * np.pi * r * r:
            for level in (0.5, 0.6, 0.7, 0.8, 0.9):
                cores = (sel & (d >= level * peak)).astype(np.uint8)
                k, cores_lab = cv2.connectedComponents(cores, connectivity=8)
                sizes = np.bincount(cores_lab.ravel(), minlength=k)[1:]
                if k > 2 and (sizes >= 0.01 * area).sum() >= 2:
                    break
            else:
                cores_lab, k = None, 1
        if cores_lab is None:
            mk[sel & (d >= 0.5 * peak)] = next_label
            whole[c] = next_label
            next_label += 1
            continue
        split = True
        for j in range(1, k):
            mk[cores_lab == j] = next_label
            next_label += 1
    if next_label == 1:
        return np.zeros(fg.shape, np.int32)
    if not split:  # nothing touching: the components are the apples, no watershed needed
        return whole[comp]
    markers[fg == 0] = next_label  # cv2.watershed needs the background as a marker too
    cv2.watershed(np.ascontiguousarray(color[..., ::-1]), markers)
    labels = np.where((markers > 0) & (markers < next_label) & (fg > 0), markers, 0).astype(np.int32)
    # drop pieces too small to be an apple, renumber in raster order of their first pixel
    sizes = np.bincount(labels.ravel(), minlength=next_label)
    ids, first = np.unique(labels.ravel(), return_index=True)
    remap = np.zeros(next_label + 1, np.int32)
    k = 0
    for lab in ids[np.argsort(first)]:
        if lab and sizes[lab] >= min_area:
            k += 1
            remap[lab] = k
    return remap[labels]


def detect_color(color: np.ndarray, min_area: int = MIN_AREA_PX) -> tuple[np.ndarray, np.ndarray]:
    """Apples in an RGB image by colour and shape.

    Blobs less round than ``MIN_ROUNDNESS`` or wider than ``MAX_SIDE`` of the image are not
    apples.

    Args:
        color: (H, W, 3) RGB uint8.
        min_area: the smallest apple (pixels).

    Returns:
        ``(boxes (K, 5) float32 x1 y1 x2 y2 score, labels (H, W) int32 with k + 1 = box k)``;
        the score is how round the blob is (area over its enclosing circle's).
    """
    import cv2

    from scipy import ndimage

    labels = split_touching(foreground_mask(color), color, min_area)
    boxes = []
    remap = np.zeros(int(labels.max()) + 1, np.int32)
    max_side = MAX_SIDE * min(color.shape[:2])
    for k, win in enumerate(ndimage.find_objects(labels), 1):
        if win is None:
            continue
        ys, xs = np.nonzero(labels[win] == k)
        ys, xs = ys + win[0].start, xs + win[1].start
        _, r = cv2.minEnclosingCircle(np.column_stack([xs, ys]).astype(np.float32))
        score = min(1.0, len(xs) / (np.pi * r * r)) if r > 0 else 0.0
        if score < MIN_ROUNDNESS or max(np.ptp(xs), np.ptp(ys)) + 1 > max_side:
            continue
        boxes.append([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1, score])
        remap[k] = len(boxes)
    return np.array(boxes, np.float32).reshape(-1, 5), remap[labels]
