"""Packing-table scenes seen by a D435-like camera, rendered with Open3D's RaycastingScene.

The world frame is the depth camera's optical frame. The table lies about 800 mm below the
camera (slightly tilted), apples sit on it (some touching), and two cameras look down: the
depth camera (fx 390.4 at 640x480) and the colour camera (fx 613.2) about 15 mm beside it, with
the real fixture's intrinsics and extrinsic. Other D435 stream modes (:func:`d435_intrinsics`)
scale those as the camera does. Depth noise follows the stereo model
``sigma = z^2 * 0.08 / (f_px * 0.050 m)``, 80 % white and 20 % spatially correlated, then 1 mm
quantisation and holes at depth edges and grazing angles.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from apple_cli.camera import Extrinsic, Intrinsics, quaternion_to_rotation
from apple_cli.errors import AppleSuctionError, import_open3d, require_number
from apple_cli.synth.apples import PALETTES, AppleShape, albedo

COLOR_INTRINSICS = Intrinsics(640, 480, 613.2037, 613.4193, 319.9388, 239.1830, "Inverse Brown Conrady")
DEPTH_INTRINSICS = Intrinsics(640, 480, 390.4315, 390.4315, 331.3879, 242.1873, "Brown Conrady")
DEPTH_TO_COLOR = Extrinsic(quaternion_to_rotation([-5.32e-05, 0.0064634, 0.0051549, 0.9999658]),
                           np.array([0.0143113, 0.0006023, 0.0006108]))
# the D435 stream modes synth renders; the first of each is the fixture's own
COLOR_MODES = ("640x480", "848x480", "1280x720", "1920x1080")
DEPTH_MODES = ("640x480", "848x480", "1280x720", "640x360", "480x270", "424x240")
TABLE_DISTANCE_M = 0.800
TABLE_DISTANCE_RANGE_M = (0.4, 1.5)  # nearer, the tallest apples reach the D435's minimum range
TRUTH_PATCH_M = 0.015
STEREO_SUBPIXEL = 0.08
STEREO_BASELINE_M = 0.050
DIAMETER_RANGE_MM = (57.0, 95.0)
ORIENTATIONS = ("up", "sideways", "down", "random")


class SynthError(AppleSuctionError):
    """Impossible scene parameters."""


def d435_intrinsics(stream: str, mode: str) -> Intrinsics:
    """The intrinsics of a D435 ``"color"`` or ``"depth"`` stream mode ``"WxH"``.

    640x480 gives the real fixture's own. The colour camera keeps its vertical field of view in
    every mode (its focal length scales with the height: 918.6 px at 1280x720 on a real unit);
    the depth camera's 16:9 modes see 90 degrees across (focal length W / 2: 424.2 px at 848x480
    on a real unit), its 640x480 mode 79 degrees.

    Args:
        stream: ``"color"`` or ``"depth"``.
        mode: ``"WxH"``.

    Returns:
        The :class:`~apple_cli.camera.Intrinsics`.

    Raises:
        SynthError: a stream other than those two, or a mode the camera does not have.
    """
    if stream not in ("color", "depth"):
        raise SynthError(f"a D435 stream is 'color' or 'depth', not {stream!r}")
    modes, base = (COLOR_MODES, COLOR_INTRINSICS) if stream == "color" else (DEPTH_MODES, DEPTH_INTRINSICS)
    if mode not in modes:
        raise SynthError(f"a D435 {stream} stream has no {mode} mode (it has {', '.join(modes)})")
    w, h = (int(v) for v in mode.split("x"))
    if mode == modes[0]:
        return base
    if stream == "color":
        s = h / base.height
        return Intrinsics(w, h, base.fx * s, base.fy * s, w / 2 + (base.cx - base.width / 2) * s,
                          h / 2 + (base.cy - base.height / 2) * s, base.model)
    return Intrinsics(w, h, w / 2, w / 2, w / 2, h / 2, base.model)


@dataclass
class ApplePlacement:
    """One apple in the scene (world = depth optical frame).

    Attributes:
        shape: its shape, in its own frame.
        rotation: (3, 3) from its frame to the world.
        centre: (3,) its centre in the world (m).
        orientation: how it lies: one of ``ORIENTATIONS`` (stem ``up``, ``sideways``...).
        palette: the name of its colours in ``PALETTES``.
        streak, blush, seed: its skin (:func:`~apple_cli.synth.apples.albedo`).
        touching: the indices of the apples it touches.
    """

    shape: AppleShape
    rotation: np.ndarray
    centre: np.ndarray
    orientation: str
    palette: str
    streak: float
    blush: float
    seed: int
    touching: list[int] = field(default_factory=list)

    def to_world(self, local: np.ndarray) -> np.ndarray:
        """Carry points from the apple's own frame to the world (the depth camera's optical frame).

        Args:
            local: (N, 3) metres.

        Returns:
            (N, 3) metres.
        """
        return local @ self.rotation.T + self.centre


@dataclass
class SceneSpec:
    """Everything that defines a scene.

    Attributes:
        seed: the draw's seed.
        apples: the apples.
        table_normal: (3,) unit, pointing up towards the camera.
        table_point: (3,) a point of the table (m).
    """

    seed: int
    apples: list[ApplePlacement]
    table_normal: np.ndarray
    table_point: np.ndarray


def _axis_rotation(axis: np.ndarray, spin: float) -> np.ndarray:
    """A rotation taking local z to ``axis``, then spun by ``spin`` about it."""
    z = axis / np.linalg.norm(axis)
    ref = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(spin), np.sin(spin)
    return np.stack([x * c + y * s, -x * s + y * c, z], axis=1)


def make_scene(seed: int, n_min: int = 3, n_max: int = 6, index: int = 0,
               table_distance_m: float = TABLE_DISTANCE_M) -> SceneSpec:
    """Draw a scene: apple shapes, colours, poses on the table (deterministic for a seed).

    Args:
        seed: the draw's seed.
        n_min, n_max: the apple count's range.
        index: the scene's number (scenes of one seed differ by it).
        table_distance_m: from the depth camera to the table along its axis; the apples spread
            over a patch of the table that scales with it, so that they stay in view.

    Raises:
        SynthError: a negative seed or index (numpy's generators take none), an apple count
            range that is empty or too large to place, or a table distance outside
            ``TABLE_DISTANCE_RANGE_M``.

    Returns:
        The :class:`SceneSpec`.
    """
    if seed < 0 or index < 0:
        raise SynthError(f"the seed and the scene index must be >= 0, got {seed} and {index}")
    if not (0 <= n_min <= n_max <= 12):
        raise SynthError(f"apples MIN:MAX must satisfy 0 <= MIN <= MAX <= 12, got {n_min}:{n_max}")
    lo, hi = TABLE_DISTANCE_RANGE_M
    if not lo <= table_distance_m <= hi:
        raise SynthError(f"the table distance must be {lo * 1000:.0f}-{hi * 1000:.0f} mm, got "
                         f"{table_distance_m * 1000:g} mm")
    spread = table_distance_m / TABLE_DISTANCE_M  # 1.0 exactly at the default: the same scenes
    rng = np.random.default_rng([seed, index])
    tilt = rng.normal(0, 0.02, 2)
    up = np.array([tilt[0], tilt[1], -1.0])
    up /= np.linalg.norm(up)
    table_point = np.array([0.0, 0.0, table_distance_m])
    count = int(rng.integers(n_min, n_max + 1))
    apples: list[ApplePlacement] = []
    tries = 0
    while len(apples) < count and tries < 500:
        tries += 1
        d = rng.uniform(*DIAMETER_RANGE_MM) / 1000.0
        shape = AppleShape(a=d / 2, c=d / 2 * rng.uniform(0.8, 0.95),
                           stem_depth=d * rng.uniform(0.08, 0.14), stem_width=rng.uniform(0.28, 0.4),
                           calyx_depth=d * rng.uniform(0.05, 0.1), calyx_width=rng.uniform(0.25, 0.38),
                           lobes=rng.uniform(0.1, 0.4))
        orient = ORIENTATIONS[int(rng.integers(0, 4))]
        if orient == "up":
            axis = up + rng.normal(0, 0.15, 3)
        elif orient == "down":
            axis = -up + rng.normal(0, 0.15, 3)
        elif orient == "sideways":
            side = np.cross(up, rng.normal(size=3))
            axis = side / np.linalg.norm(side) + rng.normal(0, 0.1, 3)
        else:
            axis = rng.normal(size=3)
        rot = _axis_rotation(axis, rng.uniform(0, 2 * np.pi))
        verts = shape.samples(2000) @ rot.T
        drop = float(np.max(verts @ -up))  # lowest point (away from the camera) touches the table
        footprint = float(np.max(np.linalg.norm(verts - np.outer(verts @ up, up), axis=1)))
        if apples and rng.uniform() < 0.35:
            other = apples[int(rng.integers(0, len(apples)))]
            ang = rng.uniform(0, 2 * np.pi)
            o_fp = other.shape.a
            xy = other.centre[:2] + (footprint + o_fp + 0.0005) * np.array([np.cos(ang), np.sin(ang)])
        else:
            xy = np.array([rng.uniform(-0.24, 0.24), rng.uniform(-0.17, 0.17)]) * spread
        if abs(xy[0]) > 0.27 * spread or abs(xy[1]) > 0.2 * spread:
            continue
        base = table_point + np.array([xy[0], xy[1], 0.0])
        base[2] = table_distance_m - (up[0] * xy[0] + up[1] * xy[1]) / up[2]
        centre = base + up * drop
        clash = [j for j, o in enumerate(apples)
                 if np.linalg.norm((o.centre - centre)[:2]) < footprint + o.shape.a - 0.001]
        if clash:
            continue
        touching = [j for j, o in enumerate(apples)
                    if np.linalg.norm((o.centre - centre)[:2]) < footprint + o.shape.a + 0.002]
        palette = ("red", "red", "yellow", "green")[int(rng.integers(0, 4))]
        placement = ApplePlacement(shape, rot, centre, orient, palette, float(rng.uniform(0.05, 0.25)),
                                   float(rng.uniform(0.2, 0.9)), int(rng.integers(0, 2 ** 31)), touching)
        for j in touching:
            apples[j].touching.append(len(apples))
        apples.append(placement)
    return SceneSpec(seed, apples, up, table_point)


@dataclass
class RenderedScene:
    """Noise-free renders and truth (:func:`noisy_depth` draws each frame's depth from them).

    Attributes:
        spec: the scene.
        color: (H, W, 3) uint8 RGB.
        labels: (H, W) colour-frame labels, 0 background, k + 1 apple k.
        color_depth: (H, W) noise-free z in the colour camera (m), 0 = no hit.
        depth_clean: noise-free z in the depth camera (m).
        depth_normal_cos: |cos| between the depth rays and the surface normal.
        truth_points: per visible colour pixel of an apple: ``pixel``, ``point``, ``apple``,
            ``radius`` and ``normal`` (what ``truth.npz`` holds).
        color_intrinsics, depth_intrinsics: the two cameras.
    """

    spec: SceneSpec
    color: np.ndarray
    labels: np.ndarray
    color_depth: np.ndarray
    depth_clean: np.ndarray
    depth_normal_cos: np.ndarray
    truth_points: dict
    color_intrinsics: Intrinsics = COLOR_INTRINSICS
    depth_intrinsics: Intrinsics = DEPTH_INTRINSICS


def _camera_rays(intr: Intrinsics, cam_to_world: Extrinsic) -> np.ndarray:
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    d = intr.rays(u.ravel().astype(float), v.ravel().astype(float))
    origin = np.broadcast_to(cam_to_world.translation, d.shape)
    return np.concatenate([origin, d @ np.asarray(cam_to_world.rotation).T], axis=1).astype(np.float32)


def render_scene(spec: SceneSpec, truth: bool = True, depth: bool = True, color_intr: Intrinsics = COLOR_INTRINSICS,
                 depth_intr: Intrinsics = DEPTH_INTRINSICS) -> RenderedScene:
    """Ray-cast both cameras and compute the ground truth.

    Args:
        spec: the scene.
        truth: also compute the per-pixel local sphere truth (the slow part).
        depth: also ray-cast the depth camera (else its arrays are empty).
        color_intr, depth_intr: the two cameras (see :func:`d435_intrinsics`).

    Returns:
        The :class:`RenderedScene`.
    """
    o3d = import_open3d()

    scene = o3d.t.geometry.RaycastingScene()
    ids = {}
    for k, ap in enumerate(spec.apples):
        v, t = ap.shape.mesh()
        gid = scene.add_triangles(o3d.core.Tensor(ap.to_world(v).astype(np.float32)),
                                  o3d.core.Tensor(t.astype(np.uint32)))
        ids[gid] = k
    # the table: a 3 m square in its plane
    n = spec.table_normal
    e1 = np.cross(n, [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    corners = np.array([spec.table_point + 1.5 * (a * e1 + b * e2) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    table_id = scene.add_triangles(o3d.core.Tensor(corners.astype(np.float32)),
                                   o3d.core.Tensor(np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)))
    color_to_world = DEPTH_TO_COLOR.inverse()

    def cast(intr, cam_to_world):
        rays = _camera_rays(intr, cam_to_world)
        ans = scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        nrm = ans["primitive_normals"].numpy().astype(np.float64)
        hit = np.isfinite(t)
        pts = rays[:, :3].astype(np.float64) + rays[:, 3:].astype(np.float64) * np.where(hit, t, 0)[:, None]
        return rays, t, gid, nrm, hit, pts

    # colour camera
    rays, t, gid, nrm, hit, pts = cast(color_intr, color_to_world)
    H, W = color_intr.height, color_intr.width
    labels = np.zeros(H * W, np.uint8)
    for g, k in ids.items():
        labels[gid == g] = k + 1
    zc = np.where(hit, DEPTH_TO_COLOR.apply(pts)[:, 2], 0.0)
    light = np.array([0.3, -0.5, -1.0])
    light /= np.linalg.norm(light)
    view = -rays[:, 3:] / np.linalg.norm(rays[:, 3:], axis=1, keepdims=True)
    nn = nrm * np.sign(np.einsum("ij,ij->i", nrm, view))[:, None]
    lamb = np.clip(nn @ light, 0, 1)
    col = np.zeros((H * W, 3))
    table = gid == table_id
    tex_rng = np.random.default_rng([spec.seed, 7])
    col[table] = np.array([0.42, 0.45, 0.5]) * (0.95 + 0.05 * tex_rng.standard_normal(int(table.sum())))[:, None]
    for g, k in ids.items():
        sel = gid == g
        ap = spec.apples[k]
        local = (pts[sel] - ap.centre) @ ap.rotation
        col[sel] = albedo(local, ap.shape, PALETTES[ap.palette], ap.streak, ap.blush, ap.seed)
    spec_hl = np.clip(np.einsum("ij,ij->i", 2 * (nn @ light)[:, None] * nn - light, view), 0, 1) ** 30
    shaded = col * (0.35 + 0.65 * lamb)[:, None] + 0.25 * spec_hl[:, None] * (labels > 0)[:, None]
    img_rng = np.random.default_rng([spec.seed, 11])
    shaded = shaded + img_rng.normal(0, 0.008, shaded.shape)
    color = (np.clip(shaded, 0, 1) ** (1 / 1.1) * 255 + 0.5).astype(np.uint8).reshape(H, W, 3)
    truth_points = _truth(spec, labels, pts, nn, W) if truth else {}
    if not depth:
        empty = np.zeros((0, 0), np.float32)
        return RenderedScene(spec, color, labels.reshape(H, W), zc.reshape(H, W).astype(np.float32), empty, empty,
                             truth_points, color_intr, depth_intr)
    # depth camera
    drays, dt, dgid, dnrm, dhit, _ = cast(depth_intr, Extrinsic())
    depth_clean = np.where(dhit, dt, 0.0).reshape(depth_intr.height, depth_intr.width)
    dview = drays[:, 3:] / np.linalg.norm(drays[:, 3:], axis=1, keepdims=True)
    cos = np.abs(np.einsum("ij,ij->i", dnrm, dview)).reshape(depth_clean.shape)
    return RenderedScene(spec, color, labels.reshape(H, W), zc.reshape(H, W).astype(np.float32),
                         depth_clean.astype(np.float32), cos, truth_points, color_intr, depth_intr)


def _truth(spec: SceneSpec, labels: np.ndarray, pts: np.ndarray, normals: np.ndarray, W: int) -> dict:
    """Per visible apple pixel of the colour image (``W`` pixels wide): the noise-free point
    (colour frame), the signed local sphere radius over a 15 mm patch (convex > 0) and the
    outward normal."""
    from apple_cli.regions import fit_local_spheres

    out = {k: [] for k in ("pixel", "point", "apple", "radius", "normal")}
    for k, ap in enumerate(spec.apples):
        sel = np.nonzero(labels == k + 1)[0]
        if not len(sel):
            continue
        ref = ap.to_world(ap.shape.samples(12000))
        q = pts[sel]
        fits = fit_local_spheres(ref, TRUTH_PATCH_M, "hyper", query=q, outward=q - ap.centre)
        out["pixel"].append(np.stack([sel // W, sel % W], axis=1))
        out["point"].append(DEPTH_TO_COLOR.apply(q))
        out["apple"].append(np.full(len(sel), k))
        with np.errstate(divide="ignore"):
            out["radius"].append(1.0 / fits.curvature)
        out["normal"].append(fits.normal @ np.asarray(DEPTH_TO_COLOR.rotation).T)
    if not out["pixel"]:
        return {"pixel": np.zeros((0, 2), np.int32), "point": np.zeros((0, 3), np.float32),
                "apple": np.zeros(0, np.int16), "radius": np.zeros(0, np.float32), "normal": np.zeros((0, 3), np.float32)}
    return {"pixel": np.concatenate(out["pixel"]).astype(np.int32),
            "point": np.concatenate(out["point"]).astype(np.float32),
            "apple": np.concatenate(out["apple"]).astype(np.int16),
            "radius": np.concatenate(out["radius"]).astype(np.float32),
            "normal": np.concatenate(out["normal"]).astype(np.float32)}


def depth_noise_sigma(z_m: np.ndarray, fx: float = DEPTH_INTRINSICS.fx) -> np.ndarray:
    """The model's depth noise: the stereo error of a disparity matched to 0.08 px by a depth
    camera of focal length ``fx`` and a 50 mm baseline.

    Args:
        z_m: depths (m).
        fx: the depth camera's focal length (pixels; the fixture's 640x480 by default).

    Returns:
        The standard deviation (m), shaped as ``z_m``.
    """
    return np.asarray(z_m, dtype=np.float64) ** 2 * STEREO_SUBPIXEL / (fx * STEREO_BASELINE_M)


def noisy_depth(rendered: RenderedScene, frame: int, noise_scale: float = 1.0) -> np.ndarray:
    """One frame of D435-like depth in millimetres (uint16, 0 = hole).

    Args:
        rendered: the scene's noise-free render.
        frame: the frame's index (each has its own noise draw, the same for every run).
        noise_scale: the noise's size against the model's (0: the render, quantised).

    Returns:
        (depth H, depth W) uint16 depth image.
    """
    import cv2

    z = rendered.depth_clean.astype(np.float64)
    valid = z > 0
    rng = np.random.default_rng([rendered.spec.seed, 1000 + frame])
    sigma = depth_noise_sigma(z, rendered.depth_intrinsics.fx) * noise_scale
    white = rng.standard_normal(z.shape)
    corr = cv2.GaussianBlur(rng.standard_normal(z.shape), (0, 0), 2.5)
    corr /= corr.std() or 1.0
    noisy = z + sigma * (np.sqrt(0.8) * white + np.sqrt(0.2) * corr)
    if noise_scale > 0:
        zz = np.where(valid, z, 10.0).astype(np.float32)
        k = np.ones((3, 3), np.uint8)
        jump = (cv2.dilate(zz, k) - cv2.erode(zz, k)) > 0.02
        holes = (jump & (rng.uniform(size=z.shape) < 0.6)) | (rendered.depth_normal_cos < 0.15)
        valid &= ~holes
    mm = np.round(noisy * 1000.0)
    mm[~valid] = 0
    return np.clip(mm, 0, 65535).astype(np.uint16)


def scene_name(index: int) -> str:
    """A scene's file name.

    Args:
        index: the scene's number.

    Returns:
        ``scene_0000``, ``scene_0001``, ...
    """
    return f"scene_{index:04d}"


def apple_boxes(labels: np.ndarray, count: int) -> list[list[int] | None]:
    """The colour-image box of each apple.

    Args:
        labels: (H, W) colour-frame labels, k + 1 = apple k.
        count: how many apples.

    Returns:
        Per apple, ``[x1, y1, x2, y2]`` (exclusive ends), None when hidden.
    """
    boxes = []
    for k in range(count):
        ys, xs = np.nonzero(labels == k + 1)
        boxes.append([int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1] if len(xs) else None)
    return boxes


def write_yolo_sample(out: Path, index: int, seed: int, n_min: int, n_max: int, min_pixels: int = 30,
                      color_mode: str = COLOR_MODES[0], table_distance_m: float = TABLE_DISTANCE_M) -> int:
    """Render one scene's colour image as a YOLO training sample.

    Writes ``OUT/images/scene_NNNN.png`` and ``OUT/labels/scene_NNNN.txt`` (class 0, normalised
    cx cy w h per apple with at least ``min_pixels`` visible pixels).

    Args:
        out: the dataset folder.
        index, seed, n_min, n_max, table_distance_m: as :func:`make_scene`.
        min_pixels: the least visible pixels of an apple that gets a box.
        color_mode: the D435 colour mode ``"WxH"`` (see :func:`d435_intrinsics`).

    Returns:
        The number of boxes written.
    """
    import cv2

    from apple_cli.fileio import write_bytes, write_text

    color_intr = d435_intrinsics("color", color_mode)
    spec = make_scene(seed, n_min, n_max, index, table_distance_m)
    rendered = render_scene(spec, truth=False, depth=False, color_intr=color_intr)
    H, W = rendered.labels.shape
    rows = []
    for k, box in enumerate(apple_boxes(rendered.labels, len(spec.apples))):
        if box is None or int((rendered.labels == k + 1).sum()) < min_pixels:
            continue
        x1, y1, x2, y2 = box
        rows.append(f"0 {(x1 + x2) / 2 / W:.6f} {(y1 + y2) / 2 / H:.6f} {(x2 - x1) / W:.6f} {(y2 - y1) / H:.6f}\n")
    name = scene_name(index)
    ok, png = cv2.imencode(".png", cv2.cvtColor(rendered.color, cv2.COLOR_RGB2BGR))
    write_bytes(out / "images" / f"{name}.png", png.tobytes())
    write_text(out / "labels" / f"{name}.txt", "".join(rows))
    return len(rows)


def write_scene(out: Path, index: int, seed: int, n_min: int, n_max: int, frames: int, fmt: str,
                new_realsense_format: bool = False, noise_scale: float = 1.0, compressed_images: bool = False,
                color_mode: str = COLOR_MODES[0], depth_mode: str = DEPTH_MODES[0],
                table_distance_m: float = TABLE_DISTANCE_M, depth_codec: str = "png") -> dict:
    """Render one scene and write its recordings and truth.

    Writes ``OUT/scene_NNNN.bag`` (librealsense layout) and/or ``OUT/scene_NNNN/`` (rosbag2 with
    a realsense2_camera MCAP), and ``OUT/scene_NNNN.truth/`` with ``truth.json``,
    ``masks.png`` (colour-frame labels, k + 1 = apple k) and ``truth.npz`` (per visible apple
    pixel: pixel (v, u), point (colour frame, m), apple, radius (signed, m), normal; and the
    noise-free colour-camera depth ``color_depth``).

    Args:
        out: the output folder.
        index, seed, n_min, n_max, table_distance_m: as :func:`make_scene`.
        frames: frames per recording (each its own noise draw).
        fmt: ``bag``, ``mcap`` or ``both``.
        new_realsense_format: write the librealsense >= 2.49 Image layout.
        noise_scale: the depth noise against the D435 model's (0: noise-free, no holes).
        compressed_images: the MCAP records image_transport's compressed topics (see
            :func:`~apple_cli.recordings.write_ros2_recording`).
        color_mode, depth_mode: the D435 stream modes ``"WxH"`` (see :func:`d435_intrinsics`).
        depth_codec: the compressed depth's codec, ``png`` or ``rvl``.

    Returns:
        The truth summary (what ``truth.json`` holds).

    Raises:
        SynthError: no frames, an impossible apple count, a mode the camera does not have, a
            table out of range, a noise scale that is negative or not finite, or a depth codec
            other than png and rvl.
    """
    import cv2

    from apple_cli.fileio import atomic_output, write_bytes, write_json
    from apple_cli.recordings import write_realsense_bag, write_ros2_recording

    if frames < 1:
        raise SynthError("--frames must be at least 1")
    noise_scale = require_number(noise_scale, "the noise scale", SynthError, 0.0)
    if depth_codec not in ("png", "rvl"):
        raise SynthError(f"the depth codec is png or rvl, not {depth_codec!r}")
    color_intr, depth_intr = d435_intrinsics("color", color_mode), d435_intrinsics("depth", depth_mode)
    spec = make_scene(seed, n_min, n_max, index, table_distance_m)
    rendered = render_scene(spec, color_intr=color_intr, depth_intr=depth_intr)
    name = scene_name(index)
    period = 33_333_333

    def frame_iter(base_ns):
        for f in range(frames):
            yield base_ns + f * period, rendered.color, noisy_depth(rendered, f, noise_scale)

    if fmt in ("bag", "both"):
        write_realsense_bag(out / f"{name}.bag", frame_iter(1000), color_intr, depth_intr, DEPTH_TO_COLOR, 0.001, 30,
                            new_format=new_realsense_format)
    if fmt in ("mcap", "both"):
        write_ros2_recording(out / name, frame_iter(1_700_000_000_000_000_000), color_intr, depth_intr,
                             DEPTH_TO_COLOR, compressed=compressed_images, depth_codec=depth_codec)
    truth_dir = out / f"{name}.truth"
    apples = []
    for k, (ap, box) in enumerate(zip(spec.apples, apple_boxes(rendered.labels, len(spec.apples)))):
        mask = rendered.labels == k + 1
        apples.append({
            "apple": k, "box": box, "visible_pixels": int(mask.sum()),
            "centre": DEPTH_TO_COLOR.apply(ap.centre[None])[0],
            "diameter_mm": ap.shape.a * 2000.0, "height_mm": ap.shape.c * 2000.0,
            "stem_axis": np.asarray(DEPTH_TO_COLOR.rotation) @ ap.rotation[:, 2],
            "orientation": ap.orientation, "colour": ap.palette, "touching": sorted(ap.touching)})
    summary = {"scene": name, "seed": seed, "index": index, "frames": frames, "noise_scale": noise_scale,
               "frame": "colour optical frame, metres", "truth_patch_m": TRUTH_PATCH_M,
               "color_intrinsics": color_intr.as_dict(), "depth_intrinsics": depth_intr.as_dict(),
               "depth_to_color": DEPTH_TO_COLOR.as_dict(),
               "table_normal": np.asarray(DEPTH_TO_COLOR.rotation) @ spec.table_normal, "apples": apples}
    ok, png = cv2.imencode(".png", rendered.labels)
    write_bytes(truth_dir / "masks.png", png.tobytes())
    with atomic_output(truth_dir / "truth.npz", "wb") as fh:
        np.savez_compressed(fh, color_depth=rendered.color_depth, **rendered.truth_points)
    write_json(truth_dir / "truth.json", summary)
    return summary


BELT_CHANGE_FRAME = 4
BELT_TRAVEL = {  # how many of the belt's steps lie behind each frame
    "steady": lambda frame: frame,
    "stops": lambda frame: min(frame, BELT_CHANGE_FRAME),  # stands still from this frame on
    "starts": lambda frame: max(0, frame - BELT_CHANGE_FRAME),  # still until this frame
}


def write_belt_recording(out: Path, seed: int, speed_m_s: float, frames: int = 8,
                         noise_scale: float = 1.0, dropped: tuple[int, ...] = (),
                         belt: str = "steady") -> tuple[np.ndarray, int]:
    """Scene ``seed`` (index 0) riding a belt: every apple moved along the table, across the
    camera's x, by ``speed_m_s`` at 30 frames/s, rendered anew each frame and written as a
    realsense2_camera rosbag2 (``out``), to measure how apples are followed and how fast they
    read (``benchmarks/belt_chain.py``). No truth is written: the scene's truth is of still
    apples. The frames in ``dropped`` are left out, as a camera drops frames: the belt moves on
    through them, and only the stamps show the gap. ``belt`` is ``"steady"``, or ``"stops"``
    (still from frame ``BELT_CHANGE_FRAME`` on) or ``"starts"`` (still until then), as an
    indexing conveyor moves (``BELT_TRAVEL``).

    Args:
        out: the rosbag2 folder to write.
        seed: the scene's seed.
        speed_m_s: the belt's speed.
        frames: how many frames.
        noise_scale: as :func:`write_scene`.
        dropped: frame indices left out.
        belt: ``"steady"``, ``"stops"`` or ``"starts"``.

    Returns:
        ``(velocity, apples)``: the belt's velocity in the colour camera's frame (m/s) while it
        moves, and the number of apples on it.

    Raises:
        ValueError: a ``belt`` not in ``BELT_TRAVEL``.
    """
    if belt not in BELT_TRAVEL:
        raise ValueError(f"belt must be one of {', '.join(BELT_TRAVEL)}, got {belt!r}")
    import dataclasses

    from apple_cli.recordings import write_ros2_recording

    period_ns = 33_333_333
    spec = make_scene(seed, index=0)
    n = spec.table_normal
    along = np.array([1.0, 0.0, 0.0]) - n * n[0]  # the camera's x, laid on the table
    step = along / np.linalg.norm(along) * speed_m_s * period_ns * 1e-9
    images = []
    for f in (f for f in range(frames) if f not in dropped):
        moved = dataclasses.replace(spec, apples=[dataclasses.replace(a, centre=a.centre + BELT_TRAVEL[belt](f) * step)
                                                  for a in spec.apples])
        rendered = render_scene(moved, truth=False)
        images.append((1_700_000_000_000_000_000 + f * period_ns, rendered.color,
                       noisy_depth(rendered, f, noise_scale)))
    write_ros2_recording(out, iter(images), COLOR_INTRINSICS, DEPTH_INTRINSICS, DEPTH_TO_COLOR)
    return np.asarray(DEPTH_TO_COLOR.rotation) @ step / (period_ns * 1e-9), len(spec.apples)
