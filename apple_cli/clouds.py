"""Apple point clouds from a registered depth image and a mask: table plane (seeded RANSAC),
height above it, flying-pixel and statistical outlier removal."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from apple_cli.camera import Intrinsics, backproject, usable_points
from apple_cli.errors import AppleSuctionError

PLANE_DISTANCE_M = 0.005
TABLE_NOISE_WINDOW_M = 0.03  # the table's heights within this of the plane measure its noise
TABLE_NOISE_SIGMAS = 2.5  # the table band: at least this many of its standard deviations
TABLE_BAND_MAX_M = 0.025  # a surface the plane does not fit (a tray) reads as noise: cut no more
RANSAC_HYPOTHESES = 300
FLYING_RANGE_M = 0.02
OUTLIER_SIGMAS = 4.0
OUTLIER_MIN_M = 0.008  # a 3x3 neighbourhood spanning more depth than this is a depth edge


class CloudError(AppleSuctionError):
    """A frame without enough depth to cut clouds from."""


@dataclass(frozen=True)
class Plane:
    """The table: ``n . p + d = 0``.

    Attributes:
        normal: (3,) unit ``n``, pointing towards the camera (``d > 0``).
        d: the offset (m).
        inlier_fraction: the share of the sampled depth pixels that lie on it.
        noise_m: the robust standard deviation of the table's heights about it (0 where not
            measured).
    """

    normal: np.ndarray
    d: float
    inlier_fraction: float
    noise_m: float = 0.0

    def table_band(self, floor_m: float) -> float:
        """How far above the plane the table still reaches: ``floor_m``, or
        ``TABLE_NOISE_SIGMAS`` of its measured noise where that is more (the depth noise grows
        as z^2: 2.6 mm at 0.8 m on the synth scenes, 9 mm at 1.5 m, where a fixed band let the
        table into the apples' masks and clouds), but no more than ``TABLE_BAND_MAX_M``.

        Args:
            floor_m: the least band (m).

        Returns:
            The band's height above the plane (m).
        """
        return max(float(floor_m), min(TABLE_NOISE_SIGMAS * self.noise_m, TABLE_BAND_MAX_M))

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of points above the plane.

        Args:
            points: (N, 3) metres, in the plane's frame.

        Returns:
            (N,) metres, positive towards the camera.
        """
        return points @ self.normal + self.d

    def transformed(self, extrinsic) -> "Plane":
        """The same plane in another camera's frame.

        Args:
            extrinsic: the :class:`~apple_cli.camera.Extrinsic` to that frame (``p' = R p + t``).

        Returns:
            The :class:`Plane` there (its noise and inlier share as they were).
        """
        n = np.asarray(extrinsic.rotation) @ self.normal
        return Plane(n, float(self.d - n @ np.asarray(extrinsic.translation)), self.inlier_fraction, self.noise_m)


def fit_table_plane(depth: np.ndarray, intr: Intrinsics, step: int = 4, seed: int = 0) -> Plane:
    """The dominant plane of a depth image by RANSAC (every ``step``-th pixel).

    Args:
        depth: (H, W) metres, 0 = invalid (registered to ``intr``'s camera).
        intr: the intrinsics of that image.
        step: use every ``step``-th pixel in each direction.
        seed: the RANSAC generator's seed (the same image and seed give the same plane).

    Returns:
        :class:`Plane`, its normal towards the camera, with the share of the sampled pixels
        within ``PLANE_DISTANCE_M`` of it and the spread (1.4826 median absolute deviations) of
        the heights of those within ``TABLE_NOISE_WINDOW_M``.

    Raises:
        CloudError: too few valid pixels.
    """
    sub = np.zeros_like(depth, bool)
    sub[::step, ::step] = True
    pts, _ = backproject(depth, intr, sub)
    if len(pts) < 100:
        raise CloudError(f"only {len(pts)} valid depth pixels: no table plane")
    # RANSAC with a seeded generator (Open3D's segment_plane runs on threads and does not give
    # the same plane twice, which would make outputs differ between runs): hypotheses scored
    # on a subsample, then least squares on the inliers.
    rng = np.random.default_rng(seed)
    sample = pts[rng.choice(len(pts), min(len(pts), 3000), replace=False)]
    tri = sample[rng.integers(0, len(sample), (RANSAC_HYPOTHESES, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-12
    normals = normals[ok] / length[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, tri[ok, 0])
    votes = (np.abs(sample @ normals.T + offsets) < PLANE_DISTANCE_M).sum(0)
    best = int(np.argmax(votes))
    n, d = normals[best], float(offsets[best])
    for _ in range(3):
        inl = np.abs(pts @ n + d) < PLANE_DISTANCE_M
        centre = pts[inl].mean(0)
        n_new = np.linalg.svd(pts[inl] - centre, full_matrices=False)[2][-1]
        n_new = n_new if n_new @ n >= 0 else -n_new
        n, d = n_new, float(-n_new @ centre)
    if d < 0:
        n, d = -n, -d
    h = pts @ n + d
    h = h[np.abs(h) < TABLE_NOISE_WINDOW_M]  # the table, wider than the inliers where it is noisy
    noise = 1.4826 * float(np.median(np.abs(h - np.median(h))))
    return Plane(n, float(d), float(inl.mean()), noise)


def plane_still_fits(plane: Plane, depth: np.ndarray, intr: Intrinsics, step: int = 8) -> bool:
    """Whether a plane fitted earlier still holds as many pixels (the camera did not move).

    Args:
        plane: a :func:`fit_table_plane` of an earlier frame.
        depth, intr: this frame's depth (metres, 0 = invalid) and its intrinsics.
        step: use every ``step``-th pixel in each direction.

    Returns:
        True when at least 0.6 of the plane's inlier share still lies on it.
    """
    sub = np.zeros_like(depth, bool)
    sub[::step, ::step] = True
    pts, _ = backproject(depth, intr, sub)
    if len(pts) < 50:
        return False
    return float((np.abs(plane.height(pts)) < PLANE_DISTANCE_M).mean()) >= 0.6 * plane.inlier_fraction


def height_map(depth: np.ndarray, intr: Intrinsics, plane: Plane) -> np.ndarray:
    """Height above the plane per pixel (NaN where depth is missing).

    Args:
        depth, intr: a depth image (metres, 0 = invalid) and its intrinsics.
        plane: the table plane in that camera's frame.

    Returns:
        (H, W) float32 metres, positive towards the camera.
    """
    pts, (v, u) = backproject(depth, intr)
    out = np.full(depth.shape, np.nan, np.float32)
    out[v, u] = plane.height(pts)
    return out


def depth_edges(depth: np.ndarray) -> np.ndarray:
    """Where flying pixels live: pixels whose 3x3 neighbourhood spans more than
    ``FLYING_RANGE_M`` of depth, or touches a hole.

    Args:
        depth: (H, W) metres, 0 = invalid.

    Returns:
        (H, W) bool.
    """
    import cv2

    d = depth.astype(np.float32)
    big = np.where(d > 0, d, np.float32(1e3))
    lo = cv2.erode(big, np.ones((3, 3), np.uint8))
    hi = cv2.dilate(np.where(d > 0, d, np.float32(0)), np.ones((3, 3), np.uint8))
    return (hi - lo > FLYING_RANGE_M) | (lo > 1e2)


def apple_cloud(depth: np.ndarray, color: np.ndarray, intr: Intrinsics, mask: np.ndarray,
                plane: Plane | None = None, min_depth: float = 0.0, max_depth: float = np.inf,
                window: tuple[int, int, int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Points and colours of one apple.

    Back-projects the masked pixels of the registered depth with the colour intrinsics, drops
    depth edges (flying pixels, :func:`depth_edges`), statistical outliers
    (:func:`depth_outliers`), points outside ``min_depth..max_depth`` and points within the
    table band (:meth:`Plane.table_band` of ``PLANE_DISTANCE_M`` above the plane, or below it).

    ``window`` (x1, y1, x2, y2 pixels), when given, holds the whole mask: only it is read
    (``mask`` may then be the window's crop or the full image).

    Args:
        depth: (H, W) metres registered to the colour image, 0 = invalid.
        color: (H, W, 3) RGB uint8.
        intr: the colour intrinsics.
        mask: (H, W) bool, or the window's crop of it.
        plane: the table (None: no table band is dropped).
        min_depth, max_depth: the depth range kept (m, along z).
        window: the pixels read, ``(x1, y1, x2, y2)``; None: the whole image.

    Returns:
        ``(points (N, 3) float64 metres, colours (N, 3) uint8)``, in raster order.
    """
    import dataclasses

    if window is not None:
        x1, y1, x2, y2 = window
        # a margin of 1 pixel, so depth edges at the window's border are seen
        x1, y1 = max(0, x1 - 1), max(0, y1 - 1)
        x2, y2 = min(depth.shape[1], x2 + 1), min(depth.shape[0], y2 + 1)
        full = mask.shape == depth.shape
        mask = mask[y1:y2, x1:x2] if full else np.pad(mask, ((window[1] - y1, y2 - window[3]),
                                                             (window[0] - x1, x2 - window[2])))
        depth, color = depth[y1:y2, x1:x2], color[y1:y2, x1:x2]
        intr = dataclasses.replace(intr, width=x2 - x1, height=y2 - y1, cx=intr.cx - x1, cy=intr.cy - y1)
    m = mask & ~depth_edges(depth)
    m &= ~depth_outliers(depth, m)
    pts, (v, u) = backproject(depth, intr, m)
    keep = (pts[:, 2] >= min_depth) & (pts[:, 2] <= max_depth)
    if plane is not None:
        keep &= plane.height(pts) > plane.table_band(PLANE_DISTANCE_M)
    return pts[keep], color[v[keep], u[keep]]


def depth_outliers(depth: np.ndarray, mask: np.ndarray, radius: int = 2) -> np.ndarray:
    """Statistical outliers of an organised cloud: masked pixels whose depth is further than
    ``OUTLIER_SIGMAS`` robust standard deviations (and ``OUTLIER_MIN_M``) from the median of
    the masked pixels in their (2 radius + 1)^2 window. On the image grid this costs a few
    array passes per apple, where a k-d tree outlier filter costs milliseconds.

    Args:
        depth: (H, W) metres, 0 = invalid.
        mask: (H, W) bool, the apple's pixels.
        radius: the window's half width (pixels).

    Returns:
        (H, W) bool, True at the outliers (none where fewer than 10 masked pixels have depth).
    """
    if not mask.any():
        return np.zeros_like(mask)
    d = np.where(mask, depth, np.nan).astype(np.float32)
    padded = np.pad(d, radius, constant_values=np.nan)
    H, W = d.shape
    stack = np.sort(np.stack([padded[dy:dy + H, dx:dx + W] for dy in range(2 * radius + 1)
                              for dx in range(2 * radius + 1)]), axis=0)  # NaNs sort last
    count = np.isfinite(stack).sum(0)
    med = np.take_along_axis(stack, np.maximum(count - 1, 0)[None] // 2, axis=0)[0]
    dev = np.abs(d - med)
    ok = mask & np.isfinite(dev)
    if ok.sum() < 10:
        return np.zeros_like(mask)
    sigma = 1.4826 * float(np.median(dev[ok]))
    return ok & (dev > max(OUTLIER_MIN_M, OUTLIER_SIGMAS * sigma))


MIN_SIZE_POINTS = 20  # fewer points say nothing of an apple's size or centre


def apple_size(points: np.ndarray) -> tuple[float, float]:
    """Size of an apple from its (camera-facing) cloud.

    Args:
        points: (N, 3) metres, camera frame (camera at the origin).

    Returns:
        ``(diameter_mm, radius_mm)``: the diameter of the smallest circle holding the points
        seen along the camera's line of sight through their centroid, and the radius of a
        least-squares sphere through them (the paper's "fitted radius", :func:`fit_sphere`); NaN
        with fewer than ``MIN_SIZE_POINTS`` usable points (:func:`~apple_cli.camera.usable_points`).
    """
    import cv2

    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[usable_points(pts)]
    if len(pts) < MIN_SIZE_POINTS:
        return float("nan"), float("nan")
    c = pts.mean(0)
    view = c / np.linalg.norm(c)
    e1 = np.cross(view, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(view, e1)
    flat = np.column_stack([(pts - c) @ e1, (pts - c) @ e2]) * 1000.0
    _, r_circle = cv2.minEnclosingCircle(flat.astype(np.float32))
    return 2.0 * float(r_circle), fit_sphere(pts)[1] * 1000.0


def fit_sphere(points: np.ndarray) -> tuple[np.ndarray | None, float]:
    """The least-squares (algebraic) sphere through a cloud's usable points
    (:func:`~apple_cli.camera.usable_points`).

    Its centre moves with the apple, where the visible points' centroid lags it: that lies
    between the centre and the camera, and which part of the apple is seen turns as it moves
    across the view (on a simulated belt the centroid read 3.5 % slow, the centre 0.5 %).

    Args:
        points: (N, 3) metres.

    Returns:
        ``(centre (3,), radius)`` in metres; ``(None, nan)`` with fewer than
        ``MIN_SIZE_POINTS`` usable points, or points on one plane, line or spot, through
        which no one sphere passes (lstsq's least-norm answer there is no sphere of theirs).
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[usable_points(pts)]
    if len(pts) < MIN_SIZE_POINTS:
        return None, float("nan")
    A = np.column_stack([2 * pts, np.ones(len(pts))])
    sol, _, rank, _ = np.linalg.lstsq(A, (pts ** 2).sum(1), rcond=None)
    if rank < 4:
        return None, float("nan")
    return sol[:3], float(np.sqrt(max(sol[3] + sol[:3] @ sol[:3], 0.0)))
