"""Camera models: intrinsics, the depth-to-colour extrinsic, projection and registration.

Conventions: the optical frame (x right, y down, z forward), metres, pixel centres at
integer coordinates. ``Extrinsic`` maps points of one camera into another:
``p_to = R @ p_from + t``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from apple_cli.errors import AppleSuctionError


class CameraError(AppleSuctionError):
    """Inconsistent camera parameters or images."""


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera with optional Brown-Conrady distortion (k1 k2 p1 p2 k3).

    Attributes:
        width, height: the image's size (pixels).
        fx, fy: focal lengths (pixels).
        cx, cy: the principal point (pixels).
        model: the distortion model's name, as librealsense or ROS gives it.
        coeffs: its coefficients (all 0: none).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "none"
    coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def as_dict(self) -> dict:
        """Plain values, for JSON."""
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy, "distortion_model": self.model,
                "distortion": list(self.coeffs)}

    @classmethod
    def from_dict(cls, d: dict) -> "Intrinsics":
        """Inverse of :meth:`as_dict`.

        Args:
            d: a ``camera.json`` intrinsics entry (distortion optional: none).

        Returns:
            The :class:`Intrinsics`.

        Raises:
            KeyError, TypeError, ValueError: a missing size or focal length, or one that is not
                a number.
        """
        return cls(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]),
                   float(d["cx"]), float(d["cy"]), str(d.get("distortion_model", "none")),
                   tuple(float(c) for c in d.get("distortion", (0.0,) * 5)))

    def _distorts(self) -> bool:
        return any(c != 0 for c in self.coeffs)   # NaN too: it is refused, not read as zero

    def distortion_problem(self) -> str | None:
        """Why these coefficients cannot be applied, or None: a model other than the Brown-Conrady
        family (plumb_bob, Brown Conrady, Modified Brown Conrady, Inverse Brown Conrady) with any
        coefficient set, more than five coefficients set, or one that is not finite."""
        if not self._distorts():
            return None
        if not all(np.isfinite(self.coeffs)):
            return f"distortion coefficients {list(self.coeffs)} are not all finite"
        if _distortion_kind(self.model) is None:
            return (f"distortion model {self.model!r} with coefficients {list(self.coeffs)} is not supported "
                    f"(only the Brown-Conrady family: {', '.join(BROWN_MODELS)})")
        if any(abs(c) > 0 for c in self.coeffs[5:]):
            return f"distortion model {self.model!r} has more than five coefficients set ({list(self.coeffs)})"
        return None

    def project(self, points: np.ndarray) -> np.ndarray:
        """Where camera-frame points land in the image.

        Distortion follows librealsense: Brown Conrady and plumb_bob coefficients distort the
        pinhole coordinates, Modified Brown Conrady applies the tangential part after the
        radial one, and Inverse Brown Conrady coefficients undistort, so projecting solves them
        by iteration.

        Args:
            points: (N, 3) metres, z > 0.

        Returns:
            (N, 2) pixel coordinates u, v.

        Raises:
            CameraError: coefficients :meth:`distortion_problem` refuses.
        """
        x = points[:, 0] / points[:, 2]
        y = points[:, 1] / points[:, 2]
        if self._distorts():
            kind = self._checked_kind()
            x, y = _invert(_polynomial(self.coeffs, "brown"), x, y) if kind == "inverse" else \
                _polynomial(self.coeffs, kind)(x, y)
        return np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=1)

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Camera-frame directions through pixels, the inverse of :meth:`project` (the pinhole
        model when no coefficient is set, as on a D435, whose depth streams are rectified and
        whose colour coefficients are zero).

        Args:
            u, v: pixel coordinates, arrays of one shape.

        Returns:
            (..., 3) directions with z = 1.

        Raises:
            CameraError: coefficients :meth:`distortion_problem` refuses.
        """
        x, y = (u - self.cx) / self.fx, (v - self.cy) / self.fy
        if self._distorts():
            kind = self._checked_kind()
            x, y = _polynomial(self.coeffs, "brown")(x, y) if kind == "inverse" else \
                _invert(_polynomial(self.coeffs, kind), x, y)
        return np.stack([x, y, np.ones_like(x, dtype=float)], axis=-1)

    def _checked_kind(self) -> str:
        problem = self.distortion_problem()
        if problem is not None:
            raise CameraError(problem)
        return _distortion_kind(self.model)


# the Brown-Conrady family by the names librealsense and ROS give it, and what its coefficients do
BROWN_MODELS = ("plumb_bob", "Brown Conrady", "Modified Brown Conrady", "Inverse Brown Conrady")
_KINDS = {"plumbbob": "brown", "brownconrady": "brown", "modifiedbrownconrady": "modified",
          "inversebrownconrady": "inverse"}


def _distortion_kind(model: str) -> str | None:
    """``brown``, ``modified``, ``inverse`` or None (another model) for a model's name in any
    spelling (``Inverse Brown Conrady``, ``inverse_brown_conrady``)."""
    return _KINDS.get("".join(c for c in str(model).lower() if c.isalnum()))


def _polynomial(coeffs, kind: str):
    """The Brown-Conrady map of normalised coordinates, k1 k2 p1 p2 k3: ``brown`` adds the
    tangential terms of the undistorted point, ``modified`` those of the radially scaled one."""
    k1, k2, p1, p2, k3 = (list(coeffs) + [0.0] * 5)[:5]

    def apply(x, y):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
        if kind == "modified":
            x, y = x * radial, y * radial
            return x + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
        return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                y * radial + 2 * p2 * x * y + p1 * (r2 + 2 * y * y))
    return apply


def _invert(fn, x, y, iterations: int = 30, tol: float = 1e-12):
    """The (a, b) with fn(a, b) = (x, y), by fixed-point steps from (x, y): the distortion of
    a camera lens moves a point by a few per cent, so each step gains a factor of that (a
    handful of steps reach ``tol``, in normalised coordinates)."""
    a, b = x, y
    for _ in range(iterations):
        fa, fb = fn(a, b)
        da, db = fa - x, fb - y
        a, b = a - da, b - db
        if np.size(da) == 0 or max(np.abs(da).max(), np.abs(db).max()) < tol:
            break
    return a, b


@dataclass(frozen=True)
class Extrinsic:
    """A rigid transform ``p_to = rotation @ p_from + translation``.

    Attributes:
        rotation: (3, 3).
        translation: (3,) metres.
    """

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Carry points from the ``from`` frame to the ``to`` frame.

        Args:
            points: (N, 3) metres.

        Returns:
            (N, 3) metres.
        """
        return points @ np.asarray(self.rotation).T + np.asarray(self.translation)

    def inverse(self) -> "Extrinsic":
        """The transform the other way."""
        r = np.asarray(self.rotation)
        return Extrinsic(r.T, -r.T @ np.asarray(self.translation))

    def is_identity(self, tol: float = 1e-9) -> bool:
        """Whether this is (numerically) no motion.

        Args:
            tol: the largest entry difference from the identity still taken as none.

        Returns:
            True for no motion.
        """
        return bool(np.allclose(self.rotation, np.eye(3), atol=tol) and np.allclose(self.translation, 0, atol=tol))

    def quaternion_xyzw(self) -> list[float]:
        """The rotation as a unit quaternion (x, y, z, w), w >= 0."""
        return rotation_to_quaternion(np.asarray(self.rotation))

    def as_dict(self) -> dict:
        """``{"translation": [x, y, z], "rotation_xyzw": [x, y, z, w]}``."""
        return {"translation": [float(v) for v in self.translation], "rotation_xyzw": self.quaternion_xyzw()}

    @classmethod
    def from_dict(cls, d: dict) -> "Extrinsic":
        """Inverse of :meth:`as_dict`.

        Args:
            d: ``{"translation": [x, y, z], "rotation_xyzw": [x, y, z, w]}``.

        Returns:
            The :class:`Extrinsic`.
        """
        return cls(quaternion_to_rotation(d["rotation_xyzw"]), np.asarray(d["translation"], dtype=float))


def quaternion_to_rotation(q) -> np.ndarray:
    """The rotation of a quaternion.

    Args:
        q: (x, y, z, w), normalised first (all zeros gives the identity).

    Returns:
        (3, 3) rotation matrix.
    """
    x, y, z, w = np.asarray(q, dtype=float) / (np.linalg.norm(q) or 1.0)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotation_to_quaternion(r: np.ndarray) -> list[float]:
    """The quaternion of a rotation.

    Args:
        r: (3, 3) rotation matrix.

    Returns:
        ``[x, y, z, w]``, unit length, w >= 0.
    """
    m = np.asarray(r, dtype=float)
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q) / np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return [float(v) for v in q]


def rigid_transform_problem(transform) -> str | None:
    """What keeps ``transform`` from being a 4x4 rigid transform (a rotation and a translation),
    or None when it is one.

    A mirror (a rotation block with determinant -1, e.g. a y-up/y-down mix-up in a calibration)
    is orthonormal too; it is refused, as it turns a right-handed pose into a left-handed one
    whose quaternion means nothing.

    Args:
        transform: anything numpy reads as an array.

    Returns:
        One line saying what is wrong (a transposed matrix and a mirror named as such), or None.
    """
    try:
        m = np.asarray(transform, dtype=float)
    except (TypeError, ValueError) as exc:
        return f"not a matrix of numbers ({exc})"
    if m.shape == (16,):  # which order the numbers are in is not for us to guess
        return "expected a finite 4x4 matrix, got 16 numbers in one list: write them as 4 rows of 4"
    if m.shape != (4, 4):
        return f"expected a finite 4x4 matrix, got shape {m.shape}"
    if not np.isfinite(m).all():
        return "expected a finite 4x4 matrix, got NaN, infinite or null entries"
    r = m[:3, :3]
    orthonormal = np.allclose(r @ r.T, np.eye(3), atol=1e-4)
    if not orthonormal or not np.allclose(m[3], [0, 0, 0, 1]):
        if orthonormal and np.allclose(m[:, 3], [0, 0, 0, 1]):
            return ("the transpose of a rigid transform (the translation in the last row, 0 0 0 1 in the last "
                    "column): written column by column, as Eigen and OpenGL keep it? write it row by row")
        return "not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)"
    if np.linalg.det(r) < 0:
        return "a mirror, not a rotation (its 3x3 block has determinant -1: an axis flipped?)"
    return None


def transform_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """How far apart two rigid transforms are.

    Args:
        a, b: (4, 4) rigid transforms.

    Returns:
        ``(distance between their translations in metres, angle of the rotation from one to
        the other in degrees)``.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def pose_in_frame(transform: np.ndarray, position, approach, orientation_xyzw) -> dict:
    """A pick pose carried by a 4x4 rigid transform (e.g. camera to robot base).

    Args:
        transform: (4, 4) from the pose's frame to the target frame (a hand-eye ``matrix``).
        position: (3,) metres.
        approach: (3,) unit vector (turned, not moved).
        orientation_xyzw: the pose's quaternion.

    Returns:
        ``{"position", "approach", "orientation_xyzw"}`` in the transform's target frame.

    Raises:
        CameraError: ``transform`` is not rigid (:func:`rigid_transform_problem`).
    """
    problem = rigid_transform_problem(transform)
    if problem is not None:
        raise CameraError(f"transform: {problem}")
    r, t = np.asarray(transform, float)[:3, :3], np.asarray(transform, float)[:3, 3]
    return {"position": r @ np.asarray(position, float) + t, "approach": r @ np.asarray(approach, float),
            "orientation_xyzw": rotation_to_quaternion(r @ quaternion_to_rotation(orientation_xyzw))}


MAX_COORD_M = 100.0  # beyond this a coordinate is a corrupt value, not a point near a camera


def usable_points(points: np.ndarray) -> np.ndarray:
    """Which points are finite and within ``MAX_COORD_M`` of the camera on every axis: the rest
    are corrupt values, treated like NaN (their squares would overflow a fit).

    Args:
        points: (N, 3) metres.

    Returns:
        (N,) bool.
    """
    with np.errstate(invalid="ignore"):
        return np.isfinite(points).all(axis=1) & (np.abs(points) < MAX_COORD_M).all(axis=1)


def backproject(depth: np.ndarray, intr: Intrinsics, mask: np.ndarray | None = None):
    """Camera-frame points of the valid pixels of a depth image.

    Args:
        depth: (H, W) metres, 0 = invalid.
        intr: the intrinsics of that image.
        mask: optional (H, W) bool; only these pixels.

    Returns:
        ``(points (N, 3) float64, (v, u) pixel index arrays)``.
    """
    valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        valid &= mask
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(np.float64)
    return intr.rays(u.astype(float), v.astype(float)) * z[:, None], (v, u)


class DepthRegistration:
    """Re-renders depth images from the colour camera (what librealsense's align does).

    Each depth pixel is splatted over the colour pixels its footprint covers; where several
    land on one pixel the nearest surface wins; pixels no depth reaches stay 0. The rotated
    ray of every depth pixel is computed once per camera pair, so a frame costs a few array
    passes.

    Args:
        depth_intr: intrinsics of the depth images.
        color_intr: intrinsics of the colour camera (the output size).
        depth_to_color: extrinsic from depth to colour.
    """

    def __init__(self, depth_intr: Intrinsics, color_intr: Intrinsics, depth_to_color: Extrinsic):
        self.depth_intr, self.color_intr = depth_intr, color_intr
        v, u = np.mgrid[0:depth_intr.height, 0:depth_intr.width]
        rays = depth_intr.rays(u.ravel().astype(float), v.ravel().astype(float))
        self.rotated = (rays @ np.asarray(depth_to_color.rotation).T).astype(np.float32)
        self.t = np.asarray(depth_to_color.translation, np.float32)
        self.color_to_depth = depth_to_color.inverse()
        # half a depth pixel's footprint in colour pixels per unit of z_depth / z_colour
        self.half = (0.5 * color_intr.fx / depth_intr.fx, 0.5 * color_intr.fy / depth_intr.fy)

    def __call__(self, depth: np.ndarray, roi: np.ndarray | None = None) -> np.ndarray:
        """Register one depth image.

        Args:
            depth: (H, W) metres in the depth camera, 0 = invalid.
            roi: optional region of the colour image: a (colour H, colour W) bool image or a
                (K, >= 4) array of boxes x1 y1 x2 y2 (pixels). Only depth pixels whose centre
                lands in it are splatted (the rest stays 0), cheaper when only a few boxes matter.

        Returns:
            (colour H, colour W) float32 depth in metres along the colour camera's z axis.

        Raises:
            CameraError: the depth image does not have the depth camera's size.
        """
        di, ci = self.depth_intr, self.color_intr
        if depth.shape != (di.height, di.width):
            raise CameraError(f"depth image is {depth.shape[1]}x{depth.shape[0]} but its camera_info says "
                              f"{di.width}x{di.height}")
        flat = depth.ravel()
        valid = np.isfinite(flat) & (flat > 0)
        if roi is not None:
            rects = self._rects(roi)
            if rects.ndim == 2 and roi.dtype != bool:
                roi = np.zeros((ci.height, ci.width), bool)
                for x1, y1, x2, y2 in rects:
                    roi[y1:y2, x1:x2] = True
            valid &= self._depth_window(depth, rects).ravel()
        idx = np.flatnonzero(valid)
        z = flat[idx].astype(np.float32)
        p = self.rotated[idx] * z[:, None] + self.t
        zc = p[:, 2]
        front = zc > 0
        idx, z, p, zc = idx[front], z[front], p[front], zc[front]
        if ci._distorts():
            uv = ci.project(p.astype(np.float64))
            uc, vc = uv[:, 0], uv[:, 1]
        else:
            uc, vc = ci.fx * p[:, 0] / zc + ci.cx, ci.fy * p[:, 1] / zc + ci.cy
        hx, hy = self.half[0] * z / zc, self.half[1] * z / zc
        x0 = np.floor(uc - hx + 0.5).astype(np.int64)
        x1 = np.floor(uc + hx + 0.5).astype(np.int64)
        y0 = np.floor(vc - hy + 0.5).astype(np.int64)
        y1 = np.floor(vc + hy + 0.5).astype(np.int64)
        if roi is not None:
            cu, cv = np.floor(uc + 0.5).astype(np.int64), np.floor(vc + 0.5).astype(np.int64)
            inside = (cu >= 0) & (cu < ci.width) & (cv >= 0) & (cv < ci.height)
            inside[inside] = roi[cv[inside], cu[inside]]
            x0, x1, y0, y1, zc = x0[inside], x1[inside], y0[inside], y1[inside], zc[inside]
        out = np.full(ci.height * ci.width, np.inf, np.float32)
        if len(zc):
            # Footprints bigger than 4 pixels are grazing surfaces; clipping them bounds the cost.
            span = int(min(4, max(1, (x1 - x0).max() + 1, (y1 - y0).max() + 1)))
            for dy in range(span):
                for dx in range(span):
                    xx, yy = x0 + dx, y0 + dy
                    ok = (xx <= x1) & (yy <= y1) & (xx >= 0) & (yy >= 0) & (xx < ci.width) & (yy < ci.height)
                    np.minimum.at(out, yy[ok] * ci.width + xx[ok], zc[ok])
        out[~np.isfinite(out)] = 0.0
        return out.reshape(ci.height, ci.width)


    def _rects(self, roi: np.ndarray) -> np.ndarray:
        """Integer colour-image rectangles (x1, y1, x2, y2) covering ``roi``."""
        ci = self.color_intr
        if roi.dtype == bool:
            import cv2

            _, _, stats, _ = cv2.connectedComponentsWithStats(roi.astype(np.uint8), connectivity=8)
            return np.array([[x, y, x + w, y + h] for x, y, w, h, _ in stats[1:]], np.int64).reshape(-1, 4)
        b = np.asarray(roi, float).reshape(-1, np.asarray(roi).shape[-1] if np.size(roi) else 4)[:, :4]
        lo = np.clip(np.floor(b[:, :2]), 0, [ci.width, ci.height])
        hi = np.clip(np.ceil(b[:, 2:4]), 0, [ci.width, ci.height])
        return np.column_stack([lo, hi]).astype(np.int64)

    def _depth_window(self, depth: np.ndarray, rects: np.ndarray) -> np.ndarray:
        """Depth pixels that can land in the colour rectangles: each seen from the depth camera
        at the nearest and farthest depth of the image (a superset, cheap)."""
        di, ci = self.depth_intr, self.color_intr
        out = np.zeros((di.height, di.width), bool)
        z = depth[np.isfinite(depth) & (depth > 0)]
        if not z.size:
            return out
        zs = np.array([z.min() * 0.95, z.max() * 1.05], float)
        for x, y, x2, y2 in rects:
            u = np.array([x - 0.5, x2 - 0.5, x - 0.5, x2 - 0.5], float)
            v = np.array([y - 0.5, y - 0.5, y2 - 0.5, y2 - 0.5], float)
            corners = np.concatenate([ci.rays(u, v) * zz for zz in zs])
            uv = di.project(self.color_to_depth.apply(corners))
            x0, y0 = np.floor(uv.min(0)).astype(int) - 2
            x1, y1 = np.ceil(uv.max(0)).astype(int) + 3
            out[max(0, y0):max(0, y1), max(0, x0):max(0, x1)] = True
        return out


_REGISTRATIONS: dict = {}


def registration_for(depth_intr: Intrinsics, color_intr: Intrinsics, depth_to_color: Extrinsic) -> DepthRegistration:
    """The :class:`DepthRegistration` of a camera pair, built once and reused (a few pairs).

    Args:
        depth_intr, color_intr: the two cameras' intrinsics.
        depth_to_color: the extrinsic from depth to colour.

    Returns:
        The registration, callable as ``registration(depth, roi)``.
    """
    key = (depth_intr, color_intr, np.asarray(depth_to_color.rotation, float).tobytes(),
           np.asarray(depth_to_color.translation, float).tobytes())
    reg = _REGISTRATIONS.get(key)
    if reg is None:
        if len(_REGISTRATIONS) >= 8:
            _REGISTRATIONS.clear()
        reg = _REGISTRATIONS[key] = DepthRegistration(depth_intr, color_intr, depth_to_color)
    return reg


def register_depth_to_color(depth: np.ndarray, depth_intr: Intrinsics, color_intr: Intrinsics,
                            depth_to_color: Extrinsic, roi: np.ndarray | None = None) -> np.ndarray:
    """Register a depth image to the colour camera, as librealsense's align does (see
    :class:`DepthRegistration`, kept for the camera pair so the next frame reuses its rays).

    Args:
        depth: (H, W) metres in the depth camera, 0 = invalid.
        depth_intr, color_intr: the two cameras' intrinsics (the output has the colour size).
        depth_to_color: the extrinsic from depth to colour (``p_color = R p_depth + t``).
        roi: optional part of the colour image to fill (a bool image or boxes x1 y1 x2 y2).

    Returns:
        (colour H, colour W) float32 depth in metres along the colour camera's z axis, 0 where
        no depth lands.

    Raises:
        CameraError: the depth image does not have the depth camera's size.
    """
    return registration_for(depth_intr, color_intr, depth_to_color)(depth, roi)
