"""Suction regions: per-point local sphere fits, labels and the pick pose.

For every point the neighbours within the cup's radius (D_s / 2) are fitted with a sphere and
the point is suitable when the surface there is flatter than the cup's lip (R >= R_vs).

Two fits, both vectorised (neighbour sums of monomials through sparse products, then batched
small solves: 3x3 for ``paper``, 6x6 for ``robust``; no Python loop over points):

* ``paper``: the paper's algebraic fit (Eq. 7-8, the 3x3 covariance system) and Eq. 9
  (R_sf >= R_vs). Exact on noise-free spheres; under depth noise biased towards small radii;
  blind to the sign of curvature, so cavity floors look like large, "suitable" spheres.
* ``robust`` (default): least-squares height fields in each anchor's tangent frame over the
  disc of radius D_s / 2 across the normal (depth noise lies along the normal, the response
  of the linear model, so the curvature is unbiased where the algebraic fits are not), a
  first-order correction for the quartic term a paraboloid misses on a sphere, then the
  signed curvature (convex > 0) and its standard error (from the fit's residuals) averaged
  over the anchors within ``SMOOTH_FRACTION`` of that radius. A point is suitable when the
  curvature clears both limits by ``c`` standard errors, with a floor under each error for
  the noise neighbouring points share (both from the cloud's noise gauge unless asked),
  ``-1/100 mm <= kappa -/+ c * se <= 1/R_vs``: surely convex and flatter than the
  lip, or surely nearly flat of either sign. Under noise a point whose curvature cannot be
  told from the limit is unsuitable: a cup that may not seal is not a pick. The tangent-frame
  sums come from raw moments up to degree 4 (one sparse product over the points), rotated
  into each anchor's frame as a 4th-order tensor, so the only per-pair work is the cut.
  The hyper-accurate algebraic sphere fit (``fit_local_spheres(..., "hyper")``) gives the
  noise-free synth truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from apple_cli.camera import rotation_to_quaternion, usable_points
from apple_cli.cup import lip_problem
from apple_cli.errors import AppleSuctionError, import_open3d, require_number

METHODS = ("robust", "paper")
FLAT_RADIUS_M = 0.100     # |R| >= 100 mm counts as flat, whatever its sign
MIN_NEIGHBOURS = 12       # fewer: the point gets NaN and label 0
PRESELECT = 1.25          # robust: patches are cut from the neighbours this many radii away (3D).
#                           Wide enough that depth noise does not decide which rim points stay: the
#                           rim of a 15 mm patch of a 25 mm sphere lies 5 mm below the tangent plane,
#                           and 1.25 radii leave 11 mm (5 mm plus ~2.7 sigma of 2.3 mm noise); at 1.10
#                           only rim points lifted by the noise were kept, which flattened the fits
SMOOTH_FRACTION = 0.4     # robust: curvature averaged over this fraction of the cup radius
ANCHOR_SPACING = 0.33     # robust: one fit per voxel of this fraction of the cup radius
CONFIDENCE = 2.5          # robust: standard errors the curvature must clear the limits by
NOISE_FLOOR = 0.0         # robust: each fit's standard error is at least this many residual SDs
#                           over (D_s/2)^2 (0: the white-noise error alone; see smoothed_curvature)
# robust, unless margins are given: (noise gauge m, confidence, noise floor), linear in the gauge
# between rows and constant beyond the ends. At the synth default's noise (gauge 1.44 mm)
# CONFIDENCE alone scored best; on quieter clouds (0.83-0.95 mm: the table 0.6 m away, noise
# x0.6) the white-noise errors undercount the scatter more and a floor with a lower confidence
# did; quieter still (0.43-0.61 mm: the table 0.4-0.5 m away) the best floor rose as the gauge
# fell, so that the floor times the gauge stays near 0.77 mm: 3.4 1/m over (D_s/2)^2, 5.1 1/m at
# c = 1.5, about the bias the patch's smoothing leaves near narrow unsuitable bands (3.6-7.7 1/m,
# regions-notes "Why not 0.90"), which does not fall with the noise; on noisier ones (2.1-2.3 mm:
# noise x1.5, the table 1.0 m away) 2.5 errors left too little surface, and a lower confidence
# kept more seats with the whole clearance (all chosen on the training scenes)
QUIET_FLOOR_TIMES_GAUGE_M = 0.77e-3  # at 1.1 mm and under: the floor F with F x gauge this
GAUGE_MARGINS = (*((g, 1.5, round(QUIET_FLOOR_TIMES_GAUGE_M / g, 2)) for g in (0.45e-3, 0.6e-3, 0.8e-3, 1.1e-3)),
                 (1.4e-3, CONFIDENCE, NOISE_FLOOR), (1.8e-3, CONFIDENCE, NOISE_FLOOR), (2.2e-3, 1.5, 0.0))
PICK_CLEARANCE_WEIGHT = 1.0  # clearance up to twice the margin weighs as much as facing the camera
TOOL_LENGTH_MM = 100.0       # how far back from the seat the tool's corridor is kept clear
CORRIDOR_SPARE_M = 0.005     # seats are chosen with this much more room: the refit normal and the
                             # robot's positioning error move the tool by a few mm at its far end


class RegionsError(AppleSuctionError):
    """Clouds that cannot be labelled (wrong shape, NaN-only...)."""


@dataclass
class SphereFits:
    """Local sphere fits at query points.

    Attributes:
        curvature: (N,) signed curvature 1/m (convex > 0 w.r.t. ``normal``); NaN when unfitted.
        radius: (N,) |1/curvature| for ``hyper``, the fitted radius for ``kasa`` (m).
        normal: (N, 3) unit surface normals (oriented by the caller's reference).
        surface: (N, 3) the query points moved onto the fitted sphere.
        neighbours: (N,) neighbour counts.
    """

    curvature: np.ndarray
    radius: np.ndarray
    normal: np.ndarray
    surface: np.ndarray
    neighbours: np.ndarray


def radius_pairs(points: np.ndarray, radius: float, query: np.ndarray | None = None):
    """All (query, point) pairs closer than ``radius``, from Open3D's multi-threaded
    fixed-radius search.

    Args:
        points: (N, 3) the points searched.
        radius: the search radius (same unit).
        query: (Q, 3) the points searched around (None: ``points`` themselves).

    Returns:
        ``(indices, splits, squared_distances)``: the neighbours of query ``i`` are
        ``indices[splits[i]:splits[i + 1]]``; indices and splits are int32 (what scipy's
        sparse matrices take without a copy) unless the pairs could overflow it.
    """
    o3d = import_open3d()

    pts = np.ascontiguousarray(points, dtype=np.float64)
    q = pts if query is None else np.ascontiguousarray(query, dtype=np.float64)
    if len(pts) == 0 or len(q) == 0:
        return np.zeros(0, np.int32), np.zeros(len(q) + 1, np.int32), np.zeros(0)
    small = len(pts) * len(q) < 2 ** 31   # at most that many pairs
    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(pts), o3d.core.Dtype.Int32 if small else o3d.core.Dtype.Int64)
    nns.fixed_radius_index(radius)
    idx, dist, splits = nns.fixed_radius_search(o3d.core.Tensor(q), radius, sort=False)
    return idx.numpy(), splits.numpy(), dist.numpy()


def neighbour_matrix(points: np.ndarray, radius: float, query: np.ndarray | None = None) -> sparse.csr_matrix:
    """Sparse 0/1 matrix (queries x points) of pairs closer than ``radius``.

    Args:
        points: (M, 3) points (metres).
        radius: the neighbourhood radius (metres).
        query: (N, 3) points to find neighbours of (default: ``points``).

    Returns:
        (N, M) CSR matrix of ones, a row per query.
    """
    idx, splits, dist2 = radius_pairs(points, radius, query)
    nq = len(splits) - 1
    # the distances' buffer becomes the ones: a fresh array of a million pairs costs more to
    # fault in than the fill
    ones = dist2 if dist2.dtype == np.float64 and dist2.flags.writeable else np.empty(len(idx))
    ones.fill(1.0)
    return sparse.csr_matrix((ones, idx, splits), shape=(nq, len(points)))


def _moments(adj: sparse.csr_matrix, u: np.ndarray) -> dict:
    """Neighbourhood means of the monomials of u up to degree 4 (u already scaled to O(1))."""
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    s = x * x + y * y + z * z
    cols = np.stack([np.ones_like(x), x, y, z, x * x, x * y, x * z, y * y, y * z, z * z,
                     s * x, s * y, s * z, s * s], axis=1)
    sums = adj @ cols
    n = sums[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sums / n[:, None]
    m = mean[:, 1:4]
    uu = np.empty((len(n), 3, 3))
    idx = {(0, 0): 4, (0, 1): 5, (0, 2): 6, (1, 1): 7, (1, 2): 8, (2, 2): 9}
    for (i, j), k in idx.items():
        uu[:, i, j] = uu[:, j, i] = mean[:, k]
    return {"n": n, "m": m, "uu": uu, "su": mean[:, 10:13], "ss": mean[:, 13], "s": mean[:, 4] + mean[:, 7] + mean[:, 9]}


def fit_local_spheres(points: np.ndarray, radius: float, method: str = "hyper", query: np.ndarray | None = None,
                      outward: np.ndarray | None = None, adjacency: sparse.csr_matrix | None = None
                      ) -> SphereFits:
    """Fit a sphere to the neighbours within ``radius`` of every query point.

    Args:
        points: (M, 3) reference points (metres).
        radius: neighbourhood radius (metres).
        method: ``"kasa"`` (the paper's Eq. 7-8) or ``"hyper"`` (hyper-accurate algebraic fit).
        query: (N, 3) points to fit at (default: ``points``).
        outward: (N, 3) directions the normals must agree with (default: towards the origin,
            i.e. the camera).
        adjacency: a precomputed :func:`neighbour_matrix` (queries x points).

    Returns:
        :class:`SphereFits`.

    Raises:
        RegionsError: an unknown ``method``.
    """
    points = np.asarray(points, dtype=np.float64)
    q = points if query is None else np.asarray(query, dtype=np.float64)
    adj = neighbour_matrix(points, radius, query) if adjacency is None else adjacency
    centre = points.mean(axis=0) if len(points) else np.zeros(3)
    u = (points - centre) / radius          # O(1) coordinates keep the sums well conditioned
    qu = (q - centre) / radius
    mo = _moments(adj, u)
    n = mo["n"]
    ok = n >= max(MIN_NEIGHBOURS if method == "hyper" else 4, 4)
    out_dir = -q if outward is None else np.asarray(outward, dtype=np.float64)
    N = len(q)
    curvature = np.full(N, np.nan)
    rad = np.full(N, np.nan)
    normal = np.full((N, 3), np.nan)
    surface = np.full((N, 3), np.nan)
    cov = mo["uu"] - mo["m"][:, :, None] * mo["m"][:, None, :]
    if method == "kasa":
        b = 0.5 * (mo["su"] - mo["m"] * mo["s"][:, None])
        det = np.linalg.det(cov)
        ok &= np.abs(det) > 1e-15
        c = np.full((N, 3), np.nan)
        c[ok] = np.linalg.solve(cov[ok], b[ok][:, :, None])[:, :, 0]
        r2 = mo["s"] - 2 * np.einsum("ij,ij->i", c, mo["m"]) + np.einsum("ij,ij->i", c, c)
        ok &= r2 > 0
        R = np.sqrt(np.where(ok, r2, np.nan))
        d = qu - c
        dn = np.linalg.norm(d, axis=1)
        nrm = d / dn[:, None]
        sign = np.sign(np.einsum("ij,ij->i", nrm, out_dir))
        sign[sign == 0] = 1
        rad = R * radius
        curvature = sign / rad  # the sign is only which side the centre lies: Eq. 9 ignores it
        normal = nrm * sign[:, None]
        surface = centre + radius * (c + R[:, None] * nrm)
    elif method == "hyper":
        M = np.empty((N, 5, 5))
        M[:, 0, 0] = mo["ss"]
        M[:, 0, 1:4] = M[:, 1:4, 0] = mo["su"]
        M[:, 0, 4] = M[:, 4, 0] = mo["s"]
        M[:, 1:4, 1:4] = mo["uu"]
        M[:, 1:4, 4] = M[:, 4, 1:4] = mo["m"]
        M[:, 4, 4] = 1.0
        Nh = np.zeros((N, 5, 5))
        Nh[:, 0, 0] = 8 * mo["s"]
        Nh[:, 0, 1:4] = Nh[:, 1:4, 0] = 4 * mo["m"]
        Nh[:, 0, 4] = Nh[:, 4, 0] = 2.0
        Nh[:, 1:4, 1:4] = np.eye(3)
        ok &= np.isfinite(M).all(axis=(1, 2))
        theta = np.full((N, 5), np.nan)
        if ok.any():
            theta[ok] = _hyper_solve(M[ok], Nh[ok])
        a, B, C = theta[:, 0], theta[:, 1:4], theta[:, 4]
        disc = np.einsum("ij,ij->i", B, B) - 4 * a * C
        ok &= disc > 0
        g = 2 * a[:, None] * qu + B
        sign = np.sign(np.einsum("ij,ij->i", g, out_dir))
        sign[sign == 0] = 1
        root = np.sqrt(np.where(ok, disc, np.nan))
        kappa_u = sign * 2 * a / root
        curvature = kappa_u / radius
        with np.errstate(divide="ignore"):
            rad = np.abs(1.0 / curvature)
        gn = np.linalg.norm(g, axis=1)
        normal = sign[:, None] * g / gn[:, None]
        f = a * np.einsum("ij,ij->i", qu, qu) + np.einsum("ij,ij->i", B, qu) + C
        surface = centre + radius * (qu - (f / gn ** 2)[:, None] * g)
    else:
        raise RegionsError(f"unknown fit {method!r}")
    bad = ~ok
    curvature[bad] = np.nan
    rad = np.where(bad, np.nan, rad)
    normal[bad] = np.nan
    surface[bad] = np.nan
    return SphereFits(curvature, rad, normal, surface, n.astype(np.int64))


def _hyper_solve(M: np.ndarray, Nh: np.ndarray) -> np.ndarray:
    """Batched solution of M t = eta N t for the smallest non-negative eta.

    With M = L L^T (Cholesky; a 1e-12 ridge keeps exact, singular fits factorable) the pencil
    becomes the symmetric S = L^-1 N L^-T with eigenvalues 1/eta. N has exactly one negative
    eigenvalue, so the largest eigenvalue of S belongs to the smallest positive eta.
    """
    ridge = 1e-12 * np.trace(M, axis1=1, axis2=2)[:, None, None] * np.eye(5)
    L = np.linalg.cholesky(M + ridge)
    Linv = np.linalg.inv(L)
    S = Linv @ Nh @ np.swapaxes(Linv, 1, 2)
    _, vec = np.linalg.eigh(S)
    y = vec[:, :, -1]
    return np.einsum("nji,nj->ni", Linv, y)  # t = L^-T y


@dataclass
class Pick:
    """Where and how the cup should go.

    Attributes:
        status: ``ok``, ``no-suitable-region`` or ``too-few-points``.
        index: the chosen point (or -1).
        position: (3,) metres on the fitted surface, or None.
        approach: (3,) unit vector INTO the apple (the cup's motion), or None.
        orientation_xyzw: quaternion whose z axis is ``approach``, or None.
        radius_mm: fitted local radius at the pick (signed: negative is concave).
        margin_mm: distance from the pick to the nearest unsuitable or unknown point.
        facing_deg: angle between the approach and the camera's line of sight.
        full_clearance: whether the pick keeps the whole pick margin (D_s/3 unless asked) from
            every unsuitable point and the silhouette; False where no seat had it and the
            margin was relaxed (such picks fail several times as often), None without a pick.
        corridor_clear: whether the tool's path along the approach is free of the obstacles
            given (:class:`ToolCorridor`: the other apples of the frame); False where every
            seat's path was blocked and the pick had to take one; None when nothing was checked.
    """

    status: str
    index: int = -1
    position: np.ndarray | None = None
    approach: np.ndarray | None = None
    orientation_xyzw: list | None = None
    radius_mm: float | None = None
    margin_mm: float | None = None
    facing_deg: float | None = None
    full_clearance: bool | None = None
    corridor_clear: bool | None = None

    def as_dict(self) -> dict:
        """Plain values, for JSON."""
        return {"status": self.status, "position": self.position, "approach": self.approach,
                "orientation_xyzw": self.orientation_xyzw, "radius_mm": self.radius_mm,
                "margin_mm": self.margin_mm, "facing_deg": self.facing_deg, "full_clearance": self.full_clearance,
                "corridor_clear": self.corridor_clear}


@dataclass(frozen=True)
class ToolCorridor:
    """What the tool must not run into on its way to the seat.

    The tool is taken as a cylinder of ``diameter_mm`` along the approach, from the seat back
    ``length_mm``: the cup and the body it is mounted on. A seat whose cylinder holds an
    obstacle point (another apple of the same frame, a touching neighbour above all) would
    drive the tool into it, so the pick takes such a seat only when no other has a clear path
    (:attr:`Pick.corridor_clear` then says False).

    Attributes:
        obstacles: (M, 3) points, metres, in the cloud's frame (non-finite rows are ignored).
        diameter_mm: the tool's width (the cup's rim at least).
        length_mm: how far back from the seat the path is checked.
    """

    obstacles: np.ndarray
    diameter_mm: float
    length_mm: float = TOOL_LENGTH_MM


def checked_corridor(corridor: ToolCorridor | None) -> ToolCorridor | None:
    """``corridor`` with its obstacles as an (M, 3) float array, or None when there is none
    or its length is 0 (nothing to check).

    Args:
        corridor: what the caller gave (obstacles in any array-like form), or None.

    Returns:
        The checked :class:`ToolCorridor`, or None.

    Raises:
        RegionsError: obstacles that are not an (M, 3) array of real numbers, a tool diameter
            that is not a positive finite number, or a length that is negative or not finite.
    """
    if corridor is None:
        return None
    diameter = require_number(corridor.diameter_mm, "tool diameter (mm)", RegionsError, 0.0, above=True)
    length = require_number(corridor.length_mm, "tool length (mm)", RegionsError, 0.0)
    obstacles = _real_array(corridor.obstacles, "obstacles", "(M, 3)")
    if obstacles.size == 0:
        obstacles = obstacles.reshape(0, 3)
    if obstacles.ndim != 2 or obstacles.shape[1] != 3:
        raise RegionsError(f"obstacles must be an (M, 3) array, got shape {obstacles.shape}")
    return ToolCorridor(obstacles, diameter, length) if length > 0 else None


class CorridorCheck:
    """:class:`ToolCorridor`'s obstacles in a k-d tree, for testing many seats' tool paths.

    A seat's path is the cylinder of the tool's radius about the line from the seat back along
    its outward normal (against the approach) for the tool's length, covered by balls of that
    radius half a radius apart (they leave out at most 3 % of the radius at the wall).
    """

    def __init__(self, corridor: ToolCorridor, seats: np.ndarray):
        """
        Args:
            corridor: the tool and its obstacles.
            seats: (C, 3) every point a pick may take (obstacles out of their reach are dropped).
        """
        self.radius_m, self.length_m = corridor.diameter_mm / 2000.0, corridor.length_mm / 1000.0
        obstacles = corridor.obstacles[usable_points(corridor.obstacles)]
        if len(seats) and len(obstacles):
            reach = self.length_m + self.radius_m + CORRIDOR_SPARE_M
            lo, hi = seats.min(axis=0) - reach, seats.max(axis=0) + reach
            obstacles = obstacles[((obstacles >= lo) & (obstacles <= hi)).all(axis=1)]
        self._tree = cKDTree(obstacles) if len(obstacles) else None

    def blocked(self, seats: np.ndarray, outward: np.ndarray, spare_m: float = 0.0) -> np.ndarray:
        """Which seats' tool paths hold an obstacle point.

        Args:
            seats: (C, 3) metres.
            outward: (C, 3) unit vectors from the apple back towards the tool.
            spare_m: how much wider than the tool the path is taken, all round (m).

        Returns:
            (C,) bool, True where the path is blocked.
        """
        if self._tree is None or not len(seats):
            return np.zeros(len(seats), dtype=bool)
        radius = self.radius_m + spare_m
        steps = np.linspace(0.0, self.length_m, int(np.ceil(self.length_m / (0.5 * radius))) + 1)
        axis = seats[:, None, :] + steps[None, :, None] * outward[:, None, :]
        hit = np.isfinite(self._tree.query(axis.reshape(-1, 3), k=1, distance_upper_bound=radius)[0])
        return hit.reshape(len(seats), len(steps)).any(axis=1)


@dataclass
class Regions:
    """The labelled cloud.

    Attributes:
        radius: (N,) fitted local radius (m), signed for ``robust`` (negative = concave), NaN
            where there were too few neighbours.
        curvature: (N,) signed curvature (1/m), NaN where unfitted.
        label: (N,) True where the cup can seal and hold.
        normal: (N, 3) outward normals (towards the camera side).
        pick: the chosen pose.
        method, cup_curvature_mm, cup_diameter_mm: what produced it.
        n_points: number of input points.
        curvature_se: (N,) standard error of ``curvature`` (1/m) for ``robust``, else None.
        noise_m: ``robust``: the median residual standard deviation of the cloud's surface fits
            (m), what the depth noise leaves about a smooth surface: a gauge of the
            recording's noise (None for ``paper`` or when nothing was fitted).
        alternatives: further ``ok`` picks after ``pick``, best first (``label_cloud``'s
            ``alternatives``; fewer when the region has no more room).
        confidence, noise_floor: ``robust``: the margins the labels used (given, or from the
            noise gauge); None for ``paper`` or a cloud with too few points.
        pick_margin_mm: the clearance from unsuitable points the pick was asked to keep
            (``Pick.full_clearance`` says whether it did).
        warnings: what looked wrong with the cloud while it was labelled
            (:func:`not_one_apple`, :func:`not_one_view`); empty when nothing did.
    """

    radius: np.ndarray
    curvature: np.ndarray
    label: np.ndarray
    normal: np.ndarray
    pick: Pick
    method: str
    cup_curvature_mm: float
    cup_diameter_mm: float
    n_points: int = 0
    curvature_se: np.ndarray | None = None
    noise_m: float | None = None
    alternatives: list[Pick] = field(default_factory=list)
    confidence: float | None = None
    noise_floor: float | None = None
    pick_margin_mm: float | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def suitable_fraction(self) -> float:
        """Share of points labelled suitable."""
        return float(self.label.mean()) if len(self.label) else 0.0


def anchor_subset(points: np.ndarray, spacing: float) -> np.ndarray:
    """One point per voxel: the anchors the surface fits are made at.

    Args:
        points: (N, 3), finite.
        spacing: the voxel's edge (same unit).

    Returns:
        Sorted indices into ``points``, the first point of each voxel in input order.
    """
    keys = np.floor((points - points.min(axis=0)) / spacing).astype(np.int64)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    return np.sort(first)


def _exponents(degree: int) -> list[tuple[int, int, int]]:
    """Exponents (a, b, c) of the monomials x^a y^b z^c of degree <= ``degree``, by degree."""
    return [(a, b, k - a - b) for k in range(degree + 1) for a in range(k, -1, -1) for b in range(k - a, -1, -1)]


_EXP4 = _exponents(4)


def _monomials(u: np.ndarray, degree: int) -> np.ndarray:
    """(N, M) monomials of the rows of ``u`` up to ``degree``, ordered as :func:`_exponents`."""
    powers = [[np.ones(len(u))] for _ in range(3)]  # powers[axis][e] = u[:, axis] ** e
    for axis in range(3):
        for _ in range(degree):
            powers[axis].append(powers[axis][-1] * u[:, axis])
    return np.stack([powers[0][a] * powers[1][b] * powers[2][c] for a, b, c in _exponents(degree)], axis=1)


def _symmetric(six: np.ndarray) -> np.ndarray:
    """(N, 3, 3) from the second-degree columns xx, xy, xz, yy, yz, zz."""
    i = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])
    return six[:, i]


def _tensor_index() -> np.ndarray:
    """For each entry (i, j, k, l) of a homogeneous 4th-order moment tensor (index 0 = the
    constant 1, 1-3 = x, y, z), the column of its monomial in :func:`_monomials`."""
    col = {e: i for i, e in enumerate(_EXP4)}
    out = []
    for flat in range(256):
        ids = [(flat >> (2 * (3 - p))) & 3 for p in range(4)]
        out.append(col[(ids.count(1), ids.count(2), ids.count(3))])
    return np.array(out)


def _local_moment_columns() -> np.ndarray:
    """Flat tensor entries of the tangent-frame moments the height-field fit needs: x^a y^b
    (a + b <= 4, in the order of ``col`` below), h x^a y^b (a + b <= 2) and h^2."""
    def entry(a, b, c):
        ids = [1] * a + [2] * b + [3] * c + [0] * (4 - a - b - c)
        return ((ids[0] * 4 + ids[1]) * 4 + ids[2]) * 4 + ids[3]
    xy = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (3, 0), (2, 1), (1, 2), (0, 3),
          (4, 0), (3, 1), (2, 2), (1, 3), (0, 4)]
    return np.array([entry(a, b, 0) for a, b in xy] + [entry(a, b, 1) for a, b in xy[:6]] + [entry(0, 0, 2)])


_TENSOR4 = _tensor_index()
_LOCAL_MOMENTS = _local_moment_columns()
# one index at a time, each a batched matmul (numpy's "optimal" path; a fixed path skips the search)
_ROTATE_PATH = ["einsum_path", (0, 4), (0, 3), (0, 2), (0, 1)]
SMALL_BATCH = 32  # fewer matrices than this go to LAPACK: the vector steps' overhead would not pay


def smallest_eigenvectors(cov: np.ndarray) -> np.ndarray:
    """Unit eigenvectors of the smallest eigenvalue of symmetric 3x3 matrices, in closed form.

    The eigenvalue from the trigonometric solution of the characteristic cubic, the vector as
    the longest cross product of two rows of ``cov - lambda I``; matrices whose two smallest
    eigenvalues (nearly) coincide go to LAPACK. A batch of LAPACK calls costs a microsecond or
    two per matrix, this a fraction of that.

    Args:
        cov: (N, 3, 3) symmetric.

    Returns:
        (N, 3), sign arbitrary.
    """
    if len(cov) < SMALL_BATCH:
        return np.linalg.eigh(cov)[1][:, :, 0]
    a, b, c = cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2]
    d, e, f = cov[:, 0, 1], cov[:, 1, 2], cov[:, 0, 2]
    q = (a + b + c) / 3
    off = d * d + e * e + f * f
    p = np.sqrt(((a - q) ** 2 + (b - q) ** 2 + (c - q) ** 2 + 2 * off) / 6)
    with np.errstate(invalid="ignore", divide="ignore"):
        det = (a - q) * ((b - q) * (c - q) - e * e) - d * (d * (c - q) - e * f) + f * (d * e - (b - q) * f)
        cos3 = np.clip(det / (2 * p ** 3), -1.0, 1.0)
    lam = q + 2 * p * np.cos(np.arccos(cos3) / 3 + 2 * np.pi / 3)
    fro2 = a * a + b * b + c * c + 2 * off
    a, b, c = a - lam, b - lam, c - lam   # rows (a d f), (d b e), (f e c)
    cands = np.stack([d * e - f * b, f * d - a * e, a * b - d * d,     # row 0 x row 1
                      d * c - f * e, f * f - a * c, a * e - d * f,     # row 0 x row 2
                      b * c - e * e, e * f - d * c, d * e - b * f],    # row 1 x row 2
                     axis=1).reshape(-1, 3, 3)
    length2 = np.einsum("nki,nki->nk", cands, cands)
    pick = np.argmax(length2, axis=1)
    vec = cands[np.arange(len(cov)), pick]
    longest = length2[np.arange(len(cov)), pick]
    scale = fro2 * fro2
    with np.errstate(invalid="ignore", divide="ignore"):
        vec = vec / np.sqrt(longest)[:, None]
        weak = ~(longest > 1e-16 * scale)   # NaN too
    if weak.any():
        vec[weak] = np.linalg.eigh(cov[weak])[1][:, :, 0]
    return vec


def cholesky_rows(G: np.ndarray) -> np.ndarray:
    """Cholesky factors of a batch of small symmetric positive-definite matrices, computed
    across the batch (each step one vector operation over all matrices).

    Args:
        G: (N, m, m).

    Returns:
        (m, m, N) lower factors L (G = L L^T), batch last; NaN rows where G is not positive
        definite.
    """
    if len(G) < SMALL_BATCH:
        try:
            return np.ascontiguousarray(np.moveaxis(np.linalg.cholesky(G), 0, -1))
        except np.linalg.LinAlgError:
            pass
    g = np.ascontiguousarray(np.moveaxis(G, 0, -1))
    m = g.shape[0]
    L = np.zeros_like(g)
    with np.errstate(invalid="ignore", divide="ignore"):
        for j in range(m):
            L[j, j] = np.sqrt(g[j, j] - (L[j, :j] ** 2).sum(axis=0))
            for i in range(j + 1, m):
                L[i, j] = (g[i, j] - (L[i, :j] * L[j, :j]).sum(axis=0)) / L[j, j]
    return L


def cholesky_forward(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Forward substitution through a batch of factors.

    Args:
        L: (m, m, N) factors from :func:`cholesky_rows`.
        b: (N, m) right-hand sides.

    Returns:
        (N, m) y with L y = b; ``(y ** 2).sum(axis=1)`` is b' G^-1 b.
    """
    m = L.shape[0]
    y = np.empty((m, b.shape[0]))
    for i in range(m):
        y[i] = (b[:, i] - (L[i, :i] * y[:i]).sum(axis=0)) / L[i, i]
    return y.T


def cholesky_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve G x = b for a batch of factors G = L L^T.

    Args:
        L: (m, m, N) factors from :func:`cholesky_rows`.
        b: (N, m) right-hand sides.

    Returns:
        (N, m) solutions.
    """
    y = cholesky_forward(L, b).T
    m = L.shape[0]
    x = np.empty_like(y)
    for i in range(m - 1, -1, -1):
        x[i] = (y[i] - (L[i + 1:, i] * x[i + 1:]).sum(axis=0)) / L[i, i]
    return x.T


def height_field_curvature(c: np.ndarray):
    """Signed mean curvature of fitted height fields ``h = c0 + c1 x + c2 y + c3 x^2 + c4 xy +
    c5 y^2`` at x = y = 0, in units of the patch radius.

    Args:
        c: (..., 6) coefficients (x, y and h in patch radii, h towards the camera).

    Returns:
        ``(curvature (...) convex > 0, corrected for the quartic term a paraboloid misses on a
        sphere, gradient (..., 6) of the uncorrected curvature with respect to c)``, the
        gradient for the curvature's standard error.
    """
    fx, fy = c[..., 1], c[..., 2]
    fxx, fxy, fyy = 2 * c[..., 3], c[..., 4], 2 * c[..., 5]
    w = 1 + fx * fx + fy * fy
    # h grows towards the camera, so a convex cap has h'' < 0
    H = -((1 + fy * fy) * fxx - 2 * fx * fy * fxy + (1 + fx * fx) * fyy) / (2 * w ** 1.5)
    grad = np.zeros(c.shape)
    grad[..., 3:6] = np.stack([-(1 + fy * fy), fx * fy, -(1 + fx * fx)], axis=-1) / w[..., None] ** 1.5
    # a paraboloid fitted to a sphere cap over a disc of radius rho (= 1 here) over-reads
    # its curvature by (1 + rho^2 k^2 / 4)
    return H / (1 + 0.25 * H * H), grad


def tangent_frame(n: np.ndarray):
    """Unit tangents of unit normals: ``t1 = n x (0, 1, 0)`` normalised, ``t2 = n x t1``.

    Args:
        n: (..., 3) unit normals.

    Returns:
        ``(t1, t2)``, each shaped as ``n``; NaN for a normal along y (its fit then fails).
    """
    t1 = np.stack([-n[..., 2], np.zeros(n.shape[:-1]), n[..., 0]], axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        t1 = t1 / np.linalg.norm(t1, axis=-1, keepdims=True)
    return t1, np.cross(n, t1)


def local_quadric_fits(points: np.ndarray, anchors: np.ndarray, radius: float, pairs=None):
    """Height-field fits in each anchor's tangent frame.

    For each anchor: the neighbours within ``PRESELECT * radius`` (3D), the normal from their
    covariance (towards the camera), then only those within ``radius`` across the normal are
    kept and ``h = c0 + c1 x + c2 y + c3 x^2 + c4 xy + c5 y^2`` is fitted by least squares.
    Depth noise lies mostly along the normal, the response of this linear model, so the
    curvature is unbiased where algebraic sphere fits are not (they over-read it by a third
    at D435 noise); cutting the patch across the normal keeps noisy points from being
    selected by their depth.

    Args:
        points: (N, 3) metres.
        anchors: (A,) indices of the points fitted at (:func:`anchor_subset`).
        radius: the neighbourhood's radius across the normal (m).
        pairs: the :func:`radius_pairs` of ``anchors`` within ``PRESELECT * radius``, if the
            caller has them.

    Returns:
        ``(curvature (A,) 1/m convex > 0, normal (A, 3), surface point (A, 3), standard error
        of the curvature (A,) 1/m, residual standard deviation (A,) m)``; the error comes from
        the fit's own residuals and design (``sigma^2 (G^-1)`` of the least-squares problem),
        so it grows with the depth noise and shrinks with the number of points.
    """
    idx, splits, dist2 = radius_pairs(points, PRESELECT * radius, anchors) if pairs is None else pairs
    counts = np.diff(splits)
    nA = len(anchors)
    kappa = np.full(nA, np.nan)
    normal = np.full((nA, 3), np.nan)
    surface = np.full((nA, 3), np.nan)
    kappa_se = np.full(nA, np.nan)
    residual_sd = np.full(nA, np.nan)
    has = counts >= MIN_NEIGHBOURS
    if not has.any() or not len(idx):
        return kappa, normal, surface, kappa_se, residual_sd
    origin = anchors.mean(axis=0)
    u = (points - origin) / radius          # O(1) coordinates keep the sums well conditioned
    ua = (anchors - origin) / radius
    # normal: smallest principal axis of the neighbourhood (covariance from one sparse product)
    # int32 indices (int64 only past 2^31 pairs) and one array of ones serve both sparse
    # matrices (scipy would copy others)
    index = np.int32 if len(idx) < 2 ** 31 else np.int64
    cols, ones = idx.astype(index, copy=False), np.ones(len(idx))
    W = sparse.csr_matrix((ones, cols, splits.astype(index, copy=False)), shape=(nA, len(points)))
    sums = W @ _monomials(u, 2)
    cnt = np.maximum(counts, 1)[:, None]
    m1 = sums[:, 1:4] / cnt
    cov = _symmetric(sums[:, 4:10] / cnt) - m1[:, :, None] * m1[:, None, :]
    cov[~has] = np.eye(3)
    n = smallest_eigenvectors(cov)
    n *= np.where(np.einsum("ij,ij->i", n, anchors) > 0, -1.0, 1.0)[:, None]  # towards the camera
    t1, t2 = tangent_frame(n)
    # the patch: pairs within one radius across the normal (the only per-pair work; 1-D
    # gathers and repeats are much faster than gathering rows, float32 is plenty for a cut)
    h = -np.repeat(np.einsum("ij,ij->i", ua, n).astype(np.float32), counts)
    u32, n32 = np.ascontiguousarray(u.T, dtype=np.float32), n.astype(np.float32)
    for c in range(3):
        term = u32[c].take(cols)
        term *= np.repeat(n32[:, c], counts)
        h += term
    h *= h
    keep = np.flatnonzero(dist2 - radius ** 2 * h <= radius ** 2)
    Wk = sparse.csr_matrix((ones[:len(keep)], cols.take(keep), np.searchsorted(keep, splits).astype(index)),
                           shape=(nA, len(points)))
    # moments up to degree 4 about the origin, then moved into each anchor's tangent frame
    # (x = t1, y = t2, h = n; homogeneous coordinates fold the shift into the rotation)
    raw = Wk @ _monomials(u, 4)
    rot = np.zeros((nA, 4, 4))
    rot[:, 0, 0] = 1.0
    frame = np.stack([t1, t2, n], axis=1)
    rot[:, 1:, 1:] = frame
    rot[:, 1:, 0] = -np.einsum("nij,nj->ni", frame, ua)
    T = raw[:, _TENSOR4].reshape(nA, 4, 4, 4, 4)
    T = np.einsum("nia,njb,nkc,nld,nabcd->nijkl", rot, rot, rot, rot, T, optimize=_ROTATE_PATH)
    S = T.reshape(nA, 256)[:, _LOCAL_MOMENTS]
    col = {(0, 0): 0, (1, 0): 1, (0, 1): 2, (2, 0): 3, (1, 1): 4, (0, 2): 5, (3, 0): 6, (2, 1): 7, (1, 2): 8,
           (0, 3): 9, (4, 0): 10, (3, 1): 11, (2, 2): 12, (1, 3): 13, (0, 4): 14}
    basis = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)]
    G = np.empty((nA, 6, 6))
    for i, (a1, b1) in enumerate(basis):
        for j, (a2, b2) in enumerate(basis):
            G[:, i, j] = S[:, col[(a1 + a2, b1 + b2)]]
    good = has & (S[:, 0] >= MIN_NEIGHBOURS)
    G[~good] = np.eye(6)
    G += 1e-12 * np.trace(G, axis1=1, axis2=2)[:, None, None] * np.eye(6)
    chol = cholesky_rows(G)
    # a patch that spans no surface (duplicates, a line of points) has a singular design: its
    # smallest pivot is the ridge's (real patches: 6e-5 of the count and up on synth clouds)
    good &= (np.einsum("jjn->jn", chol) ** 2).min(axis=0) > 1e-6 * S[:, 0]
    b = S[:, 15:21]
    c = cholesky_solve(chol, b)
    fx, fy = c[:, 1], c[:, 2]
    H, grad = height_field_curvature(c)
    # its standard error: residual variance times the design's inverse, along the gradient
    n_fit = S[:, 0]
    sigma2 = np.maximum(S[:, 21] - np.einsum("ni,ni->n", b, c), 0.0) / np.maximum(n_fit - 6, 1)
    H_var = sigma2 * (cholesky_forward(chol, grad) ** 2).sum(axis=1)  # grad' G^-1 grad
    kappa[good] = H[good] / radius
    kappa_se[good] = np.sqrt(H_var[good]) / radius
    residual_sd[good] = np.sqrt(sigma2[good]) * radius
    nn = n - fx[:, None] * t1 - fy[:, None] * t2
    normal[good] = (nn / np.linalg.norm(nn, axis=1, keepdims=True))[good]
    surface[good] = (anchors + radius * c[:, 0:1] * n)[good]
    return kappa, normal, surface, kappa_se, residual_sd


def fit_patch(points: np.ndarray, query: np.ndarray, radius: float):
    """The fit of :func:`local_quadric_fits` at one point, by a direct least-squares solve over
    its patch: for the pick's position and normal, and as the per-point reference the batched
    path is checked against.

    Args:
        points: (M, 3) candidates; only those within ``PRESELECT * radius`` of ``query`` are
            used, so a caller may pass the whole cloud or a neighbour search's result.
        query: (3,) the point to fit at.
        radius: the patch radius (D_s / 2), metres.

    Returns:
        ``(curvature 1/m convex > 0, normal (3,), surface point (3,), standard error 1/m,
        residual standard deviation m)``, as :func:`local_quadric_fits`; NaN with fewer than
        ``MIN_NEIGHBOURS`` points in the patch.
    """
    u = (np.asarray(points, dtype=np.float64) - query) / radius
    near = u[np.einsum("ij,ij->i", u, u) <= PRESELECT ** 2]
    failed = (np.nan, np.full(3, np.nan), np.full(3, np.nan), np.nan, np.nan)
    if len(near) < MIN_NEIGHBOURS:
        return failed
    d = near - near.mean(axis=0)
    n = np.linalg.eigh(d.T @ d)[1][:, 0]
    n = -n if n @ query > 0 else n                               # towards the camera
    t1, t2 = tangent_frame(n)
    x, y, h = near @ t1, near @ t2, near @ n
    keep = x * x + y * y <= 1.0   # all False for a normal along y (NaN tangents)
    if keep.sum() < MIN_NEIGHBOURS:
        return failed
    x, y, h = x[keep], y[keep], h[keep]
    A = np.column_stack([np.ones_like(x), x, y, x * x, x * y, y * y])
    c, _, rank, _ = np.linalg.lstsq(A, h, rcond=None)
    if rank < 6:   # duplicates or a line: no quadric
        return failed
    H, grad = height_field_curvature(c)
    residual = h - A @ c
    sigma2 = residual @ residual / max(len(h) - 6, 1)
    H_var = sigma2 * grad @ np.linalg.solve(A.T @ A, grad)
    normal = n - c[1] * t1 - c[2] * t2
    return (H / radius, normal / np.linalg.norm(normal), query + radius * c[0] * n, np.sqrt(H_var) / radius,
            np.sqrt(sigma2) * radius)


def smoothed_curvature(points: np.ndarray, radius: float, noise_floor: float | None = NOISE_FLOOR):
    """Signed curvature, its standard error and normals at every point:
    :func:`local_quadric_fits` at anchor points (one per ``ANCHOR_SPACING * radius`` voxel),
    averaged over the anchors within ``SMOOTH_FRACTION * radius``.

    Averaging overlapping patches cuts the noise of single fits; fitting only at anchors costs
    a fraction of the work and loses nothing at that averaging scale. The standard error is
    the anchors' mean (not divided by their number: overlapping patches share their points).

    ``noise_floor`` puts a floor of ``noise_floor * residual SD / radius^2`` under each fit's
    error, combined in quadrature. A fit's own error counts its points as independent, but
    neighbouring points of one frame share their noise (repeated depth pixels, correlated
    bumps), so it shrinks with the point density while the scatter does not. The floor does
    not shrink with the density, and it nearly vanishes on noise-free surfaces (a quadric's
    misfit to a sphere leaves about 0.05 mm over a 15 mm patch). None takes it from the
    cloud's noise gauge (:func:`margins_for_noise`).

    Args:
        points: (N, 3) metres.
        radius: the neighbourhood's radius, D_s/2 (m).
        noise_floor: the floor, in residual SDs over ``radius^2``; None: from the noise gauge.

    Returns:
        ``(curvature (N,) 1/m, standard error (N,) 1/m, normal (N, 3), noise m)``, NaN where no
        anchor fit lies close enough; ``noise`` is the median residual standard deviation of
        the anchors' fits (NaN when none fitted).
    """
    anchors = points[anchor_subset(points, radius * ANCHOR_SPACING)]
    pairs = radius_pairs(points, PRESELECT * radius, anchors)
    kappa, normal, _, kappa_se, residual_sd = local_quadric_fits(points, anchors, radius, pairs)
    good = np.isfinite(kappa) & np.isfinite(kappa_se)
    noise = float(np.median(residual_sd[good])) if good.any() else np.nan
    if noise_floor is None:
        noise_floor = margins_for_noise(noise)[1]
    if noise_floor:
        kappa_se = np.hypot(kappa_se, noise_floor * residual_sd / radius ** 2)
    # the anchors near each point are among the pairs already found (grouped by anchor, so
    # they make an anchors x points matrix as they are; its transpose sums over anchors)
    idx, splits, dist2 = pairs
    close = np.flatnonzero(dist2 <= (SMOOTH_FRACTION * radius) ** 2)
    starts = np.searchsorted(close, splits).astype(idx.dtype)  # one index width: scipy copies mixed ones
    near = sparse.csr_matrix((np.ones(len(close)), idx.take(close), starts), shape=(len(anchors), len(points)))
    values = np.zeros((len(anchors), 6))  # failed fits add nothing, not even to the count
    values[good] = np.column_stack([np.ones(int(good.sum())), kappa[good], kappa_se[good], normal[good]])
    sums = near.T @ values
    count = sums[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        k = sums[:, 1] / count
        se = sums[:, 2] / count
        n = sums[:, 3:] / np.linalg.norm(sums[:, 3:], axis=1, keepdims=True)
    k[count < 1] = np.nan
    se[count < 1] = np.nan
    n[count < 1] = np.nan
    return k, se, n, noise


def margins_for_noise(noise_m: float | None) -> tuple[float, float]:
    """The default margins for a cloud, interpolated in ``GAUGE_MARGINS`` (constant beyond its
    ends).

    Args:
        noise_m: the cloud's noise gauge (m); None or NaN when nothing was fitted.

    Returns:
        ``(confidence, noise_floor)``; ``(CONFIDENCE, NOISE_FLOOR)`` when nothing was fitted.
    """
    if noise_m is None or not np.isfinite(noise_m):
        return CONFIDENCE, NOISE_FLOOR
    gauge, confidence, floor = (np.array(column) for column in zip(*GAUGE_MARGINS))
    return float(np.interp(noise_m, gauge, confidence)), float(np.interp(noise_m, gauge, floor))


def margin_request(method: str, confidence: float | None, noise_floor: float | None) -> dict:
    """What outputs record of the margins asked for.

    Args:
        method: ``robust`` or ``paper``.
        confidence, noise_floor: as given (None: not given).

    Returns:
        ``{"margins", "confidence", "noise_floor"}``, with ``margins`` ``"auto"`` (neither
        given: both follow the noise gauge, the other two None), ``"fixed"`` (the one not given
        at ``CONFIDENCE`` or ``NOISE_FLOOR``), or None with the other two for ``paper`` (its
        rule R_sf >= R_vs has no margin).
    """
    if method != "robust":
        return {"margins": None, "confidence": None, "noise_floor": None}
    if confidence is None and noise_floor is None:
        return {"margins": "auto", "confidence": None, "noise_floor": None}
    return {"margins": "fixed", "confidence": CONFIDENCE if confidence is None else confidence,
            "noise_floor": NOISE_FLOOR if noise_floor is None else noise_floor}


def label_from_curvature(curvature: np.ndarray, cup_curvature_mm: float, standard_error=None,
                         confidence: float = 0.0) -> np.ndarray:
    """The suitability rule on signed curvature (1/m): convex with R >= R_vs, or flatter than
    100 mm of either sign. NaN is unsuitable.

    Args:
        curvature: (N,) signed curvature, convex > 0.
        cup_curvature_mm: R_vs.
        standard_error: (N,) standard error of ``curvature`` (optional).
        confidence: how many standard errors the curvature must clear both limits by (0: the
            plain rule, as for noise-free truth).

    Returns:
        (N,) bool, True where suitable.
    """
    k = np.asarray(curvature, dtype=float)
    margin = 0.0 if standard_error is None else confidence * np.asarray(standard_error, dtype=float)
    with np.errstate(invalid="ignore"):
        return (np.isfinite(k) & np.isfinite(margin) & (k + margin <= 1000.0 / cup_curvature_mm)
                & (k - margin >= -1.0 / FLAT_RADIUS_M))


MAX_MEDIAN_RANGE_M = 20.0  # a D435 sees to about 10 m: a cloud mostly farther is not in metres
# a D435's depth field of view (87 x 58 deg) reaches 48 deg off its optical axis in the corners,
# a wide-angle depth camera's (120 x 120 deg) about 68: a cloud mostly farther off is in another
# frame, whose z is not the camera's line of sight (a robot base's, z up, say)
MAX_OFF_AXIS_DEG = 70.0
# a cloud a ROS user moved into the driver's body frame by tf, as REP 103 frames are (x forward,
# y left, z up), fails both checks: say which frame is the optical one
ROS_FRAME_HINT = "realsense-ros's camera_*_optical_frame is that frame, its camera_link (x forward, z up) is not"
MAX_APPLE_SPAN_M = 0.2  # the largest apples are about 110 mm across: a wider cloud holds more


def cloud_span_m(points: np.ndarray) -> float:
    """The cloud's largest extent along the camera's x, y or z axis, from the 2nd to the 98th
    percentile so that a few stray points do not count.

    Args:
        points: (N, 3) metres, finite.

    Returns:
        The extent (m); NaN for an empty cloud.
    """
    if not len(points):
        return float("nan")
    lo, hi = np.percentile(points, [2, 98], axis=0)
    return float(np.max(hi - lo))


def not_one_apple(points: np.ndarray) -> str | None:
    """Why a cloud cannot be one apple's: a cloud wider than ``MAX_APPLE_SPAN_M`` (a whole
    scene exported from the RealSense Viewer, say) is labelled like any surface, and its pick
    goes wherever the best seat is, on a table too.

    Args:
        points: (N, 3) metres, finite.

    Returns:
        One line for a warning, or None.
    """
    span = cloud_span_m(points)
    if not span > MAX_APPLE_SPAN_M:
        return None
    return (f"the cloud spans {span * 1000:.0f} mm, wider than any apple ({MAX_APPLE_SPAN_M * 1000:.0f} mm at "
            f"most): its labels and pick cover whatever else it holds (a table, other apples); give one cloud "
            f"per apple (detect cuts them)")


# one view of a depth camera holds one point per line of sight: a point this far behind the
# nearest of its line of sight (a cell of HIDDEN_CELL_M at the cloud's depth) lies on a surface
# the camera cannot see. Within one view the depth changes that fast only at the silhouette,
# where a cell of 1.5 mm spans about sqrt(2 R 1.5 mm), 12 mm on an R = 50 mm apple.
HIDDEN_GAP_M = 0.03
HIDDEN_CELL_M = 0.0015
MAX_HIDDEN_SHARE = 0.05  # more than this hidden: the cloud is no single view (a few are noise)


def not_one_view(points: np.ndarray) -> str | None:
    """Why ``points`` (metres, finite, in front of the camera) cannot be one view from the
    origin, or None: a model fused from several views or a mesh (an apple all round) holds
    surfaces hidden from the camera, which the labels read as the camera sees them, facing it:
    the far side of a convex apple reads concave, so unsuitable.

    Args:
        points: (N, 3) metres, finite, in front of the camera.

    Returns:
        One line for a warning, or None.
    """
    # column by column: numpy's reductions along a row of two are slow
    near = np.maximum(np.abs(points[:, 0]), np.abs(points[:, 1])) < 10.0 * points[:, 2]  # in front, < 84 deg off
    if near.sum() < 2:
        return None
    z = points[near, 2]
    per_cell = float(np.median(z)) / HIDDEN_CELL_M / z
    u, v = (np.floor(points[near, k] * per_cell).astype(np.int64) for k in (0, 1))
    u, v = u - u.min(), v - v.min()
    key = u * (int(v.max()) + 1) + v  # one number per line of sight
    order = np.argsort(key)
    first = np.r_[True, np.diff(key[order]) != 0]  # each line of sight's first point, in key order
    z = z[order]
    nearest = np.minimum.reduceat(z, np.flatnonzero(first))
    hidden = float(np.mean(z - nearest[np.cumsum(first) - 1] > HIDDEN_GAP_M))
    if hidden <= MAX_HIDDEN_SHARE:
        return None
    return (f"{hidden:.0%} of the points lie {HIDDEN_GAP_M * 1000:.0f} mm or more behind others on their line of "
            f"sight: not one view from the camera at the origin (a model fused from several views, or a mesh?); the "
            f"labels read each surface as the camera would see it, so the side facing away reads concave and "
            f"unsuitable")


def _require_camera_frame(points: np.ndarray) -> None:
    """Refuse a cloud whose points lie mostly beyond any depth camera's range (its unit is
    not metres), behind the camera, or outside any depth camera's field of view
    (``MAX_OFF_AXIS_DEG``: it is in another frame, a robot's base say): every point would
    otherwise be dropped, the cloud reported as having too few points, or the pick made to
    face the frame's origin."""
    finite = points[np.isfinite(points).all(axis=1)]
    if len(finite):
        with np.errstate(over="ignore"):  # a corrupt point at 1e300 m is inf here, as good as its value
            median = float(np.median(np.linalg.norm(finite, axis=1)))
        if median > MAX_MEDIAN_RANGE_M:
            raise RegionsError(f"points lie a median {median:.4g} m from the camera, beyond any depth camera's "
                               f"range: coordinates must be metres (is it in millimetres or centimetres?)")
        depth = float(np.median(finite[:, 2]))
        off_axis = float(np.degrees(np.median(np.arctan2(np.hypot(finite[:, 0], finite[:, 1]), finite[:, 2]))))
        if depth <= 0:  # no pick could face a camera they are behind: the cloud is in another frame
            # a view whose points lie around -z is the camera's own view turned about x, what
            # Open3D's tutorials do to every cloud for display
            flipped = (f" (they lie around -z, as in a cloud turned for display, y up and z backward, with "
                       f"Open3D's transform diag(1, -1, -1, 1): turn it back)" if 180 - off_axis <= MAX_OFF_AXIS_DEG
                       else "")
            raise RegionsError(f"points lie a median {depth:.4g} m along the camera's z axis, not in front of it"
                               f"{flipped}: coordinates must be in the camera's optical frame (x right, y down, "
                               f"z forward): {ROS_FRAME_HINT}")
        if off_axis > MAX_OFF_AXIS_DEG:  # a pick facing the origin would face whatever stands there, not the camera
            raise RegionsError(f"points lie a median {off_axis:.0f} deg off the camera's z axis, outside any depth "
                               f"camera's field of view (a D435 sees 48 deg off it at most): coordinates must be in "
                               f"the camera's optical frame with the camera at the origin (is it in a robot's base "
                               f"frame?); {ROS_FRAME_HINT}")


def label_cloud(points, cup_curvature_mm: float = 25.0, cup_diameter_mm: float = 30.0,
                method: str = "robust", pick_margin_mm: float | None = None,
                confidence: float | None = None, alternatives: int = 0, noise_floor: float | None = None,
                corridor: ToolCorridor | None = None) -> Regions:
    """Label every point suitable or not for the cup and choose a pick pose.

    Args:
        points: (N, 3) metres in the camera optical frame (camera at the origin).
        cup_curvature_mm: the lip's curvature radius R_vs.
        cup_diameter_mm: the rim diameter D_s (neighbourhood radius D_s / 2).
        method: ``"robust"`` (default) or ``"paper"``.
        pick_margin_mm: clearance from unsuitable points required at the pick (default:
            a third of the rim diameter, 10 mm for the 30 mm cup).
        confidence: ``robust``: how many standard errors the curvature must clear both limits
            by (higher: fewer, surer seats; 0: the plain rule on the estimate).
            ``confidence`` and ``noise_floor`` both None (the default): both from the cloud's
            noise gauge (:func:`margins_for_noise`); one of them None: ``CONFIDENCE`` or
            ``NOISE_FLOOR`` for it. ``Regions.confidence`` and ``Regions.noise_floor`` give the
            values used.
        alternatives: how many further picks to offer after the best (``Regions.alternatives``),
            each at least a cup radius (D_s / 2) from the picks before it, so that each is
            another seat with another approach (see :func:`choose_picks`).
        noise_floor: ``robust``: the floor under the standard errors, in residual SDs over
            (D_s/2)^2 (see :func:`smoothed_curvature`).
        corridor: what the tool must not run into (:class:`ToolCorridor`, e.g. the other
            apples' clouds of the frame); the picks then say whether their path is clear.

    Returns:
        :class:`Regions`.

    Raises:
        RegionsError: ``points`` is not (N, 3), the method is unknown, a cup size is not a
            positive finite number, a lip that cannot end in the rim
            (:func:`apple_cli.cup.lip_problem`), the pick margin, the confidence, the noise floor or the
            number of alternatives is negative (or not finite), or the points' median distance from
            the camera is beyond ``MAX_MEDIAN_RANGE_M`` (a cloud in millimetres or centimetres,
            not metres); a corridor :func:`checked_corridor` refuses.
    """
    if method not in METHODS:
        raise RegionsError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
    cup_curvature_mm = require_number(cup_curvature_mm, "cup curvature (mm)", RegionsError, 0.0, above=True)
    cup_diameter_mm = require_number(cup_diameter_mm, "cup diameter (mm)", RegionsError, 0.0, above=True)
    problem = lip_problem(cup_curvature_mm, cup_diameter_mm)
    if problem:
        raise RegionsError(problem)
    margin = pick_margin(cup_diameter_mm, pick_margin_mm)
    request = margin_request("robust", confidence, noise_floor)  # given values are checked for either method
    if request["margins"] == "fixed":
        confidence = require_number(request["confidence"], "confidence (standard errors)", RegionsError, 0.0)
        noise_floor = require_number(request["noise_floor"], "noise floor", RegionsError, 0.0)
    if alternatives < 0:
        raise RegionsError(f"alternatives must be >= 0, got {alternatives}")
    pts = _real_array(points, "points", "(N, 3)")
    if pts.size == 0:  # no points, however shaped (np.array([]) from an empty detection): too few
        pts = pts.reshape(0, 3)
    corridor = checked_corridor(corridor)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise RegionsError(f"points must be an (N, 3) array, got shape {pts.shape}")
    _require_camera_frame(pts)
    finite = usable_points(pts)
    N = len(pts)
    radius = np.full(N, np.nan)
    curvature = np.full(N, np.nan)
    normal = np.full((N, 3), np.nan)
    label = np.zeros(N, dtype=bool)
    curvature_se = np.full(N, np.nan) if method == "robust" else None
    empty = Regions(radius, curvature, label, normal, Pick("too-few-points"), method, cup_curvature_mm,
                    cup_diameter_mm, n_points=N, curvature_se=curvature_se, pick_margin_mm=margin)
    good = pts[finite]
    if len(good) < MIN_NEIGHBOURS:
        return empty
    warnings = [said for said in (not_one_apple(good), not_one_view(good)) if said]
    r = cup_diameter_mm / 2000.0
    noise_m = None
    if method == "paper":
        fits = fit_local_spheres(good, r, "kasa")
        k, rad, nrm = fits.curvature, fits.radius, fits.normal
        lab = np.isfinite(rad) & (rad >= cup_curvature_mm / 1000.0)
    else:
        k, se, nrm, noise = smoothed_curvature(good, r, noise_floor)
        noise_m = noise if np.isfinite(noise) else None
        if request["margins"] == "auto":
            confidence, noise_floor = margins_for_noise(noise_m)
        lab = label_from_curvature(k, cup_curvature_mm, se, confidence)
        curvature_se[finite] = se
        with np.errstate(divide="ignore"):
            rad = np.where(np.isfinite(k), 1.0 / np.where(k == 0, 1e-12, k), np.nan)
    radius[finite] = rad
    curvature[finite] = k
    normal[finite] = nrm
    label[finite] = lab
    preferred = None
    if method == "robust":
        # flat spots facing the camera are often the shoulders of a stem cavity: a surely
        # convex cheek is the safer seat
        preferred = np.zeros(N, dtype=bool)
        with np.errstate(invalid="ignore"):
            preferred[finite] = lab & (k - confidence * se > 1.0 / FLAT_RADIUS_M)
    picks = choose_picks(pts, label, normal, radius, margin / 1000.0, refit=(lambda q: _refit(good, r, method, q)),
                         preferred=preferred, count=1 + alternatives, spacing_m=cup_diameter_mm / 2000.0,
                         corridor=corridor)
    used = {"confidence": confidence, "noise_floor": noise_floor} if method == "robust" else {}
    return Regions(radius, curvature, label, normal, picks[0], method, cup_curvature_mm, cup_diameter_mm,
                   n_points=N, curvature_se=curvature_se, noise_m=noise_m, alternatives=picks[1:],
                   pick_margin_mm=margin, warnings=warnings, **used)


def _real_array(values, what: str, shape: str) -> np.ndarray:
    """``values`` as a float64 array (``what`` and ``shape`` name it in the message).

    Raises:
        RegionsError: strings, ragged lists or complex numbers.
    """
    try:
        arr = np.asarray(values)
        if np.iscomplexobj(arr):  # float64 would drop the imaginary part with only a warning
            raise TypeError("complex numbers")
        return arr.astype(np.float64, copy=False)
    except (TypeError, ValueError) as exc:  # strings, ragged lists
        raise RegionsError(f"{what} must be an {shape} array of real numbers ({exc})") from None


def pick_margin(cup_diameter_mm: float, pick_margin_mm: float | None = None) -> float:
    """The clearance (mm) a pick keeps from unsuitable points: ``pick_margin_mm`` when given,
    else a third of the rim diameter (10 mm for the 30 mm cup: a few mm of positioning error
    still leave the rim on suitable surface).

    Args:
        cup_diameter_mm: the rim diameter D_s.
        pick_margin_mm: the margin asked for (None: the default).

    Returns:
        The margin (mm).

    Raises:
        RegionsError: a given margin that is negative or not finite.
    """
    if pick_margin_mm is None:
        return cup_diameter_mm / 3.0
    return require_number(pick_margin_mm, "pick margin (mm)", RegionsError, 0.0)


def _refit(points: np.ndarray, radius: float, method: str, q: np.ndarray):
    """Position and normal of one point from an unsmoothed fit (for the pick)."""
    if method == "paper":
        f = fit_local_spheres(points, radius, "kasa", query=q[None, :])
        return f.surface[0], f.normal[0]
    _, normal, surface, _, _ = fit_patch(points, q, radius)
    return surface, normal


def choose_pick(points, label, normal, radius, margin_m: float, refit=None, preferred=None) -> Pick:
    """The suitable point that faces the camera best, with ``margin_m`` of clearance from every
    unsuitable or unfitted point (when none has it, the margin is halved until some point has it,
    down to the first half at or under 2 mm: 10, 5, 2.5, 1.25 mm for a margin of 10 mm).

    Args:
        points: (N, 3) metres, camera frame.
        label: (N,) bool, the suitable points.
        normal: (N, 3) outward unit normals.
        radius: (N,) the fitted radii (m), recorded with the pick.
        margin_m: the clearance asked for (m).
        refit: optional ``f(point) -> (position, normal)`` of one point, for a precise position and
            normal at the chosen point (the labels may come from smoothed fits).
        preferred: optional (N,) mask of points to choose from first (e.g. surely convex
            cheeks); the others are used only when no preferred point has the clearance.

    Returns:
        :class:`Pick`; status ``no-suitable-region`` when no suitable point qualifies.
    """
    return choose_picks(points, label, normal, radius, margin_m, refit, preferred)[0]


def choose_picks(points, label, normal, radius, margin_m: float, refit=None, preferred=None, count: int = 1,
                 spacing_m: float = 0.015, corridor: ToolCorridor | None = None) -> list[Pick]:
    """:func:`choose_pick`'s pose and up to ``count - 1`` alternatives, for a planner that
    finds the first unreachable.

    The alternatives come from the same pool and clearance as the best pick, each the best of
    what lies at least ``spacing_m`` from the picks before it (so a second try is not the same
    seat), in falling order of the same score.

    With a ``corridor``, seats whose tool path is blocked (:class:`CorridorCheck`) come after
    every seat with a clear one, whatever their clearance or pool.

    Args:
        points, label, normal, radius, margin_m, refit, preferred: as :func:`choose_pick`.
        count: how many picks at most.
        spacing_m: how far apart the picks lie at least (m).
        corridor: what the tool must not run into (None: nothing is checked).

    Returns:
        The picks, best first: one ``ok`` pick or more, or a single pick with the failing status.
    """
    # a pick must lie in front of the camera (the facing angle divides by z)
    finite = usable_points(points) & (points[:, 2] > 1e-6)
    if finite.sum() < MIN_NEIGHBOURS:
        return [Pick("too-few-points")]
    cand = label & finite & np.isfinite(normal).all(axis=1)
    if not cand.any():
        return [Pick("no-suitable-region")]
    idx = np.nonzero(cand)[0]
    view = points[idx] / np.linalg.norm(points[idx], axis=1, keepdims=True)
    facing = np.einsum("ij,ij->i", -normal[idx], view)  # 1: normal straight at the camera
    # the silhouette is unsafe too (a cup there hangs over the edge), so the distance to it
    # caps a candidate's clearance and its score
    edge = _silhouette_distance(points[finite], points[idx])

    def clearance_score(c):
        return PICK_CLEARANCE_WEIGHT * np.minimum(c, 2 * margin_m) / max(margin_m, 1e-9)

    clearance = _LazyClearance(points[idx], points[finite & ~label], edge, facing + clearance_score(edge))
    pools = [np.ones(len(idx), dtype=bool)]
    if preferred is not None and preferred[idx].any():
        pools.insert(0, preferred[idx])
    corridor = checked_corridor(corridor)  # a caller of this function alone gets the checks too
    check = None if corridor is None else CorridorCheck(corridor, points[idx])
    if check is not None:
        outward = normal[idx] / np.linalg.norm(normal[idx], axis=1, keepdims=True)
        blocked = check.blocked(points[idx], outward, CORRIDOR_SPARE_M)
        if blocked.any():  # a clear path first: a relaxed margin costs less than a bumped neighbour
            pools = [p & ~blocked for p in pools] + pools
    needs = [margin_m]
    while needs[-1] > 0.002:
        needs.append(needs[-1] / 2)
    for pool, need in ((p, n) for p in pools for n in needs):
        if clearance.any_clear(pool, need):
            break
    else:
        return [Pick("no-suitable-region")]
    picks: list[Pick] = []
    open_ = pool.copy()  # candidates still far enough from the picks made
    while len(picks) < count and open_.any():
        # facing first; clearance breaks near-ties so the cup sits deep inside the region
        while True:
            c = clearance.values  # NaN where not yet measured: never ok
            score = facing + clearance_score(c)
            score[~(open_ & (c >= need))] = -np.inf
            best = int(np.argmax(score))
            if clearance.complete or score[best] > clearance.best_unmeasured_ceiling:
                break
            clearance.measure_more()
        if not np.isfinite(score[best]):
            break
        i = int(idx[best])
        position, n = points[i].copy(), normal[i]
        if refit is not None:
            fpos, fn = refit(points[i])
            if np.isfinite(fn).all():
                position, n = fpos, fn
        approach = -n / np.linalg.norm(n)
        clear = None if check is None else not check.blocked(position[None], -approach[None])[0]
        picks.append(Pick("ok", i, position, approach, approach_quaternion(approach),
                          float(radius[i] * 1000.0), float(clearance.values[best] * 1000.0),
                          float(np.degrees(np.arccos(np.clip(facing[best], -1, 1)))),
                          full_clearance=bool(clearance.values[best] >= margin_m), corridor_clear=clear))
        open_ &= np.linalg.norm(points[idx] - points[i], axis=1) >= spacing_m
    return picks


class _LazyClearance:
    """Clearance of pick candidates (distance to the nearest unsuitable point, capped by the
    distance to the silhouette), measured best ceiling first and only as far as the choice
    needs: the pick is decided once no unmeasured candidate could still score higher.

    Attributes:
        values: (C,) clearance in metres, NaN where not measured yet.
    """

    FIRST = 256  # candidates measured at first; each further round doubles the measured

    def __init__(self, candidates, unsafe, edge, ceiling):
        """
        Args:
            candidates: (C, 3) points the pick may take.
            unsafe: (U, 3) unsuitable points.
            edge: (C,) each candidate's distance to the silhouette (m).
            ceiling: (C,) the best score each candidate could reach.
        """
        self._candidates = candidates
        self._tree = cKDTree(unsafe) if len(unsafe) else None
        self._edge = edge
        self._ceiling = ceiling
        self._order = np.argsort(-ceiling, kind="stable")
        self.values = np.full(len(candidates), np.nan)
        self._done = 0
        self.measure_more()

    @property
    def complete(self) -> bool:
        """Whether every candidate has been measured."""
        return self._done == len(self._order)

    @property
    def best_unmeasured_ceiling(self) -> float:
        """The highest score a candidate not measured yet could reach (-inf: all measured)."""
        return -np.inf if self.complete else float(self._ceiling[self._order[self._done]])

    def measure_more(self) -> None:
        """Measure the next candidates by ceiling (the first FIRST, then as many as measured)."""
        stop = min(len(self._order), max(self.FIRST, 2 * self._done))
        sel = self._order[self._done:stop]
        gap = (self._tree.query(self._candidates[sel], k=1)[0] if self._tree is not None
               else np.full(len(sel), np.inf))
        self.values[sel] = np.minimum(gap, self._edge[sel])
        self._done = stop

    def any_clear(self, pool: np.ndarray, need: float) -> bool:
        """Whether some candidate in ``pool`` has at least ``need`` of clearance."""
        while not (pool & (self.values >= need)).any():
            rest = self._order[self._done:]
            if not (pool[rest] & (self._edge[rest] >= need)).any():
                return False
            self.measure_more()
        return True


def _silhouette_distance(all_pts: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Distance (m) from each query point to the silhouette of ``all_pts``, seen from the
    camera (inf when the view is too large to rasterise)."""
    import cv2

    ang = all_pts[:, :2] / all_pts[:, 2:3]
    z = float(np.median(all_pts[:, 2]))
    # rasterise the view at about the point spacing, close the gaps, then a distance transform
    sample = ang[:: max(1, len(ang) // 500)]
    # (an unbalanced tree builds in half the time and finds the same neighbours)
    spacing = float(np.median(cKDTree(ang, balanced_tree=False, compact_nodes=False).query(sample, k=2)[0][:, 1]))
    cell = max(spacing * 2.5, 1e-6)
    lo = ang.min(axis=0) - 3 * cell
    ij = np.floor((ang - lo) / cell).astype(np.int64)
    shape = ij.max(axis=0) + 4
    if shape[0] * shape[1] > 4_000_000:
        return np.full(len(query), np.inf)
    img = np.zeros((int(shape[1]), int(shape[0])), np.uint8)
    img[ij[:, 1], ij[:, 0]] = 1
    img = cv2.morphologyEx(img, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    dist = cv2.distanceTransform(img, cv2.DIST_L2, 5)
    qij = np.floor((query[:, :2] / query[:, 2:3] - lo) / cell).astype(np.int64)
    qij = np.clip(qij, 0, shape - 1)
    return dist[qij[:, 1], qij[:, 0]] * cell * z


def approach_quaternion(approach: np.ndarray) -> list[float]:
    """Quaternion (x, y, z, w) of a frame whose z axis is ``approach`` and whose x axis is the
    camera's x projected onto the plane (deterministic).

    Args:
        approach: (3,) direction, any length but zero (normalised here).

    Returns:
        ``[x, y, z, w]`` with w >= 0; the camera's y takes the place of its x for an approach
        within 26 degrees of the x axis.
    """
    z = np.asarray(approach, dtype=float)
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - z * (ref @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return rotation_to_quaternion(np.stack([x, y, z], axis=1))
