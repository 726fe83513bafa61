"""Suction-cup sizing (paper section 2.2.1 and 3.1): port diameter from F = P A, lip curvature
below the smallest apple, and the seal/contact model of a sphere against the cup.

Units inside this module: millimetres, grams, MPa (1 MPa x 1 mm^2 = 1 N) unless a name says
otherwise.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from apple_cli.errors import AppleSuctionError, require_number
from apple_cli.tables import numeric_columns, read_csv_table

G = 9.80665  # m/s^2, standard gravity
STANDARD_ATMOSPHERE_MPA = 0.101325  # the most vacuum a cup can draw (vacuum_problem)
DEFAULT_DENSITY_G_CM3 = 0.80  # a typical fresh apple (0.75-0.85 g/cm^3)
DENSITY_G_CM3_RANGE = (0.3, 1.5)  # any fruit's; outside it a density is in another unit (density_problem)
# The paper's Table 1 extremes: used when no measurements are given.
PAPER_MAX_WEIGHT_G = 319.90
PAPER_MIN_RADIUS_MM = 26.5


class CupError(AppleSuctionError):
    """Measurements that cannot size a cup."""


@dataclass
class AppleMeasurements:
    """Per-apple sizes; NaN where unknown.

    Attributes:
        weight_g: (N,) weight, g.
        radius_mm: (N,) local (fitted sphere) radius, mm: what the lip must seal on.
        diameter_mm: (N,) diameter, mm.
        weight_estimated: (N,) bool, True where the weight was computed from the diameter.
        source: the file or folder read.
        notes: what reading them found (apples cut off by the image's border, rows left out).
    """

    weight_g: np.ndarray
    radius_mm: np.ndarray
    diameter_mm: np.ndarray
    weight_estimated: np.ndarray
    source: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def count(self) -> int:
        """How many apples were measured."""
        return len(self.weight_g)


class NoAppleMeasured(CupError):
    """A ``detect`` output without an apple cloud to measure: nothing to size from, unless the
    weight and the radius to size for are given (``--max-weight-g``, ``--min-radius-mm``).

    Attributes:
        measurements: the folder's measurements, none, with a note of what detect found: what
            :func:`design_cup` sizes from with both of those given.
    """

    def __init__(self, message: str, measurements: AppleMeasurements):
        super().__init__(message)
        self.measurements = measurements


# sizes no apple has: a column outside these is in another unit (cm, kg) or holds a typo
_PLAUSIBLE = {"weight_g": (5.0, 2000.0), "diameter_mm": (20.0, 200.0), "height_mm": (20.0, 200.0),
              "radius_mm": (10.0, 100.0)}
_COLUMN_NAMES = {"weight_g": "weight|mass", "diameter_mm": "diameter|diam|d", "height_mm": "height|h",
                 "radius_mm": "radius|fitted_radius|r"}
# the units a size column may be named in (weight_kg, "Diameter (in)", "mass [lb]"), as factors
# to the toolkit's g and mm; a name without a unit is in g or mm
_COLUMN_UNITS = {"g": {"g": 1.0, "kg": 1000.0, "lb": 453.59237, "lbs": 453.59237, "oz": 28.349523125},
                 "mm": {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4, "inch": 25.4, "inches": 25.4}}


def size_column(name: str) -> tuple[str, str, float] | None:
    """Which size a CSV column holds, by its name: ``weight``, ``weight_g``, ``Weight (kg)``,
    ``diameter [in]``, ``mass lb``...

    Args:
        name: the column's header.

    Returns:
        ``(key, unit, factor)``: the key of :data:`_PLAUSIBLE` (``weight_g``...), the unit the
        name gives (the key's own when it gives none) and the factor to the key's unit; None
        for a column that is no size.
    """
    text = str(name).strip().lower()
    for key, names in _COLUMN_NAMES.items():
        units = _COLUMN_UNITS[key.rsplit("_", 1)[1]]
        alts = "|".join(sorted(map(re.escape, units), key=len, reverse=True))
        m = re.match(rf"^(?:{names})(?:[\s_]*[(\[]\s*({alts})\s*[)\]]|[\s_]+({alts}))?$", text)
        if m:
            unit = m.group(1) or m.group(2) or key.rsplit("_", 1)[1]
            return key, unit, units[unit]
    return None


def read_measurements(path: str | Path, density_g_cm3: float = DEFAULT_DENSITY_G_CM3) -> AppleMeasurements:
    """Read apple sizes from a CSV.

    Two layouts: the paper's Table 1 columns (any of ``weight_g, diameter_mm, height_mm,
    radius_mm``, one row per apple; names in other units, ``weight_kg`` or ``Diameter (in)``,
    are converted: :func:`size_column`), or a wide caliper table (``ID, plant`` then one diameter
    column per date; each apple's latest value is used). Missing weights are estimated from the
    diameter as a sphere of ``density_g_cm3``; a missing radius is half the diameter.

    Args:
        path: the CSV file.
        density_g_cm3: density used to estimate weights.

    Returns:
        The measurements (rows with nothing usable are dropped, and said in ``notes``).

    Raises:
        CupError: unreadable file, no usable column, text in number columns, zero or negative
            sizes, sizes no apple has (``_PLAUSIBLE``: another unit, or a typo), or no apple left;
            :class:`NoAppleMeasured` for a ``detect`` output without an apple cloud.
    """
    path = Path(path)
    if path.is_dir() and (path / "detections.csv").is_file():
        return measurements_from_detect(path, density_g_cm3)
    df = read_csv_table(path, CupError, "a CSV file or a detect output (with detections.csv)",
                        instead="not apple sizes (design-cup measures them in a detect output folder)")
    if df.empty:
        raise CupError(f"{path}: no rows")
    cols = {}  # key -> (column, unit, factor), the first column of each size
    for c in df.columns:
        if (found := size_column(c)) is not None and found[0] not in cols:
            cols[found[0]] = (c, *found[1:])
    notes: list[str] = [f"{c} read in {unit} ({factor:g} {key.rsplit('_', 1)[1]} each)"
                        for key, (c, unit, factor) in cols.items() if factor != 1.0]
    if not cols:
        dates = [c for c in df.columns if _looks_like_date(str(c))]
        if not dates:
            raise CupError(f"{path}: no weight_g, diameter_mm, height_mm or radius_mm column and no date "
                           f"columns of a caliper table (columns: {', '.join(map(str, df.columns))})")
        ids = df[df.columns[0]].astype(str).str.strip()
        # ECOPOM tables carry tennis-ball references (ID "TB", constant diameter): not apples.
        reference = ids.str.upper().str.startswith("TB").to_numpy()
        if reference.any():
            notes.append(f"{int(reference.sum())} tennis-ball reference row(s) (ID TB) skipped")
            df = df[~reference].reset_index(drop=True)
        values = numeric_columns(df[dates], path, CupError)
        # The latest measured diameter of each apple: the last non-empty date column.
        diam = values.ffill(axis=1).iloc[:, -1].to_numpy(float)
        notes.append(f"caliper table: latest of {len(dates)} dated diameters per apple")
        data = {"diameter_mm": diam}
    else:
        data = {k: numeric_columns(df[[c]], path, CupError).iloc[:, 0].to_numpy(float) * factor
                for k, (c, _, factor) in cols.items()}
    # a column read in another unit is named as the table names it
    said = {k: f"{c} (read in {unit})" for k, (c, unit, factor) in cols.items() if factor != 1.0}
    n = len(df)
    weight = data.get("weight_g", np.full(n, np.nan))
    diameter = data.get("diameter_mm", np.full(n, np.nan))
    radius = data.get("radius_mm", np.full(n, np.nan))
    for name, arr in (("weight_g", weight), ("diameter_mm", diameter), ("radius_mm", radius),
                      ("height_mm", data.get("height_mm", np.full(n, np.nan)))):
        bad = np.flatnonzero(np.isfinite(arr) & (arr <= 0))
        if bad.size:
            raise CupError(f"{path}: {said.get(name, name)} must be positive (row {bad[0] + 2}: {arr[bad[0]]:g})")
        if np.isinf(arr).any():
            raise CupError(f"{path}: {said.get(name, name)} has an infinite value")
        lo, hi = _PLAUSIBLE[name]
        odd = np.flatnonzero(np.isfinite(arr) & ((arr < lo) | (arr > hi)))
        if odd.size:
            raise CupError(f"{path}: {said.get(name, name)} row {odd[0] + 2}: "
                           f"{size_problem(name, float(arr[odd[0]]))}")
    estimated = ~np.isfinite(weight) & np.isfinite(diameter)
    weight = np.where(estimated, weight_from_diameter(diameter, density_g_cm3), weight)
    radius = np.where(np.isfinite(radius), radius, diameter / 2.0)
    keep = np.isfinite(weight) | np.isfinite(radius)
    if not keep.any():
        raise CupError(f"{path}: no apple with a usable weight, diameter or radius")
    if (~keep).any():
        notes.append(f"{int((~keep).sum())} row(s) without any size skipped")
    if estimated[keep].any():
        notes.append(f"{int(estimated[keep].sum())} weight(s) estimated from the diameter "
                     f"(sphere, {density_g_cm3:g} g/cm^3)")
    return AppleMeasurements(weight[keep], radius[keep], diameter[keep], estimated[keep], str(path), notes)


EDGE_PX = 2  # a box this near the image's border holds an apple the image cuts off


def measurements_from_detect(folder: str | Path, density_g_cm3: float = DEFAULT_DENSITY_G_CM3) -> AppleMeasurements:
    """Apple sizes from a ``detect`` output: each apple's cloud in the first frame of its
    recording (later frames see the same apples) measured by :func:`apple_cli.clouds.apple_size`;
    weights estimated from the diameters.

    Apples whose box touches the image's border (within ``EDGE_PX``; ``camera.json`` gives the
    image sizes) are measured too, and a note counts them: the image cuts them off, so they read
    small (a synth apple of R = 29 mm half out of view: 26.8 mm). Leaving them out would lose the
    smallest apple the lip must seal on; a radius read small only chooses a more curved lip.

    Args:
        folder: the ``detect`` output (its ``detections.csv``, ``camera.json`` and clouds).
        density_g_cm3: the flesh density the weights are estimated with.

    Returns:
        :class:`AppleMeasurements`, one entry per apple, with ``weight_estimated`` set.

    Raises:
        CupError: no readable detections.csv (see :func:`~apple_cli.detect.stage.read_detections`)
            or a ``camera.json`` that does not read.
        NoAppleMeasured: no apple with a cloud to measure.
    """
    from apple_cli.clouds import apple_size
    from apple_cli.detect.stage import cloudless_findings, read_camera_recordings, read_detections
    from apple_cli.ply import read_ply

    folder = Path(folder)
    rows = read_detections(folder, CupError)
    cameras = read_camera_recordings(folder, CupError) if (folder / "camera.json").exists() else {}
    first: dict[str, int] = {}
    for r in rows:
        if r["cloud"]:
            rec = r.get("recording", "")
            first[rec] = min(first.get(rec, r["frame"]), r["frame"])
    diam, rad, cut = [], [], 0
    for r in rows:
        if r["cloud"] and r["frame"] == first[r.get("recording", "")]:
            d, radius = apple_size(read_ply(folder / r["cloud"]).points)
            if np.isfinite(d):
                diam.append(d)
                rad.append(radius)
                cut += _at_image_edge(r, cameras.get(r.get("recording", ""), {}))
    if not diam:
        # say what detect found, and what still sizes a cup and shows its frames
        found = cloudless_findings(rows, cameras, unusable=sum(bool(r["cloud"]) for r in rows))
        said = f"no apple cloud to measure: detect found {found}"
        none = np.array([])
        raise NoAppleMeasured(f"{folder}: {said}; give design-cup a CSV of sizes, --max-weight-g and "
                              f"--min-radius-mm, or no MEASUREMENTS for the paper's Table 1 apples (apple-suction "
                              f"report {folder} -o DIR shows the frames)",
                              AppleMeasurements(none, none, none, none.astype(bool), str(folder), [said]))
    diam, rad = np.array(diam), np.array(rad)
    est = np.ones(len(diam), bool)
    notes = [f"{len(diam)} apple(s) measured from their clouds (first frame of {len(first)} recording(s)); "
             f"weights estimated from the diameter (sphere, {density_g_cm3:g} g/cm^3)"]
    if cut:
        notes.append(f"{cut} of them cut off by the image's edge: their sizes may read small (a lip chosen for "
                     f"them is more curved than needed; the heaviest apple may be heavier)")
    return AppleMeasurements(weight_from_diameter(diam, density_g_cm3), rad, diam, est, str(folder), notes)


def _at_image_edge(row: dict, camera: dict) -> bool:
    """Whether a detection's box touches the border of its colour image (``camera``: its
    ``camera.json`` entry; False without the image size)."""
    size = camera.get("color_intrinsics") or {}
    width, height = size.get("width"), size.get("height")
    if not (width and height):
        return False
    return (min(row["x1"], row["y1"]) <= EDGE_PX or row["x2"] >= width - EDGE_PX
            or row["y2"] >= height - EDGE_PX)


# the units a size given in g or mm may really be in, metric first, then US customary (a US
# packhouse weighs in pounds and measures in inches): 2.75 read as mm is 69.85 mm in inches
_OTHER_SIZE_UNITS = {"g": (("kg", 1000.0), ("lb", 453.59237)), "mm": (("cm", 10.0), ("inches", 25.4), ("m", 1000.0))}


def size_problem(name: str, value: float) -> str | None:
    """Why a size cannot be an apple's, or None.

    Args:
        name: ``weight_g``, ``diameter_mm``, ``height_mm`` or ``radius_mm``.
        value: the size, in the unit the name ends in.

    Returns:
        None within ``_PLAUSIBLE``; else a message that names each unit the value looks like
        (0.32 g is 320 g in kg, 145.1 g in lb; 2.75 mm is 27.5 mm in cm, 69.85 mm in inches),
        or asks which it is in.
    """
    lo, hi = _PLAUSIBLE[name]
    if lo <= value <= hi:
        return None
    unit = name.rsplit("_", 1)[1]
    problem = f"{value:g} {unit} is no apple's ({lo:g}-{hi:g} {unit})"
    looks = [(other, value * factor) for other, factor in _OTHER_SIZE_UNITS[unit] if lo <= value * factor <= hi]
    if looks:
        (first, size), *rest = looks
        return (f"{problem}: in {first} it would be {size:.4g} {unit}"
                + "".join(f", in {other} {size:.4g} {unit}" for other, size in rest))
    return f"{problem}; is it in another unit?"


def _looks_like_date(name: str) -> bool:
    return bool(re.match(r"^\d{1,4}[/.-]\d{1,2}[/.-]\d{1,4}$", name.strip()))


def density_problem(density_g_cm3: float) -> str | None:
    """Why a density cannot be an apple's, or None: outside :data:`DENSITY_G_CM3_RANGE` it is
    in another unit (800 is an apple in kg/m^3), and would make every estimated weight a
    thousand times too large or too small.

    Args:
        density_g_cm3: the density given.

    Returns:
        A message for the user that names the unit the value looks like, or None.
    """
    lo, hi = DENSITY_G_CM3_RANGE
    if lo <= density_g_cm3 <= hi:
        return None
    problem = f"a density of {density_g_cm3:g} g/cm^3 is no fruit's ({lo:g} to {hi:g}; an apple's is about 0.8)"
    for unit, factor in (("kg/m^3", 1e-3), ("g/mm^3", 1e3)):
        if lo <= density_g_cm3 * factor <= hi:
            return f"{problem}: in {unit} it would be {density_g_cm3 * factor:.4g} g/cm^3"
    return problem


def weight_from_diameter(diameter_mm, density_g_cm3: float = DEFAULT_DENSITY_G_CM3):
    """Weight (g) of a sphere of the given diameter (mm) and density (g/cm^3).

    Args:
        diameter_mm: one diameter or an array of them.
        density_g_cm3: the fruit's density (apples: about 0.8).

    Returns:
        The weight in grams, shaped as ``diameter_mm``.

    Raises:
        CupError: a density no fruit has (:func:`density_problem`).
    """
    problem = density_problem(require_number(density_g_cm3, "density (g/cm^3)", CupError, 0.0, above=True))
    if problem:
        raise CupError(problem)
    r_cm = np.asarray(diameter_mm, float) / 20.0
    return density_g_cm3 * 4.0 / 3.0 * math.pi * r_cm ** 3


def hold_force_needed(weight_g: float, accel: float = 0.0, safety: float = 1.0) -> float:
    """Force (N) that holds ``weight_g`` against gravity plus ``accel`` (m/s^2), times ``safety``.

    Args:
        weight_g: the apple's weight (g).
        accel: the arm's acceleration on top of gravity (m/s^2).
        safety: the safety factor.

    Returns:
        The force in newtons.

    Raises:
        CupError: a weight or safety factor that is not a positive finite number, or a
            negative acceleration.
    """
    weight_g = require_number(weight_g, "weight (g)", CupError, 0.0, above=True)
    accel = require_number(accel, "acceleration (m/s^2)", CupError, 0.0)
    safety = require_number(safety, "safety factor", CupError, 0.0, above=True)
    return weight_g / 1000.0 * (G + accel) * safety


def port_diameter_mm(weight_g: float, vacuum_mpa: float, accel: float = 0.0, safety: float = 1.0) -> float:
    """Port diameter d_s whose area holds the apple at this vacuum: F = P A (Eq. 1).

    Args:
        weight_g, accel, safety: as :func:`hold_force_needed`.
        vacuum_mpa: the vacuum the pump draws (MPa below the atmosphere, at most 0.101325).

    Returns:
        The port diameter in millimetres.

    Raises:
        CupError: a vacuum, weight or safety factor that is not a positive finite number, a
            vacuum no cup can draw (:func:`vacuum_problem`), or a negative acceleration.
    """
    vacuum_mpa = require_number(vacuum_mpa, "vacuum (MPa)", CupError, 0.0, above=True)
    problem = vacuum_problem(vacuum_mpa)
    if problem:
        raise CupError(problem)
    area = hold_force_needed(weight_g, accel, safety) / vacuum_mpa  # mm^2
    return 2.0 * math.sqrt(area / math.pi)


@dataclass(frozen=True)
class Contact:
    """A sphere of radius R held by a cup: which ring seals and the areas inside it.

    Attributes:
        object_radius_mm: R.
        cup_curvature_mm: the lip's R_vs.
        seal: ``"port"``, ``"rim"`` or ``"none"`` (the ring is wider than the sphere).
        ring_radius_mm: the sealing ring's radius.
        sectional_area_mm2: S, the area inside the ring the vacuum pulls on (Eq. 2).
        cap_area_mm2: S_cap, the spherical cap inside the ring (Eq. 5).
    """

    object_radius_mm: float
    cup_curvature_mm: float
    seal: str
    ring_radius_mm: float
    sectional_area_mm2: float
    cap_area_mm2: float

    def hold_force_n(self, vacuum_mpa: float) -> float:
        """The force this seal holds at a vacuum: P x sectional area (the paper measured force
        following the sectional area).

        Args:
            vacuum_mpa: the vacuum (MPa).

        Returns:
            The force (N); 0 where the cup does not seal.
        """
        return vacuum_mpa * self.sectional_area_mm2 if self.seal != "none" else 0.0


def contact(object_radius_mm: float, cup_curvature_mm: float, port_diameter_mm: float,
            rim_diameter_mm: float, paper_equations: bool = False) -> Contact:
    """Seal ring and contact areas of a sphere on the cup.

    Geometric model (default): R < R_vs seals on the port (ring radius d_s/2), otherwise on the
    rim (D_s/2); cos(theta) = ring radius / R, sectional area S = pi (R cos theta)^2 (Eq. 2),
    spherical cap S_cap = 2 pi R^2 (1 - sin theta) (Eq. 5). ``paper_equations`` gives the
    paper's literal Eq. 3 instead: theta = acos(d_s / R) below R_vs / 2, acos(D_s / R) above
    (diameters used as radii).

    Args:
        object_radius_mm: the sphere's radius R.
        cup_curvature_mm: the lip's curvature radius R_vs.
        port_diameter_mm: d_s.
        rim_diameter_mm: D_s.
        paper_equations: use the literal Eq. 3.

    Returns:
        The contact; seal "none" with NaN areas when the ring is wider than the sphere.
    """
    R = float(object_radius_mm)
    if paper_equations:
        port = R < cup_curvature_mm / 2.0
        ring = port_diameter_mm if port else rim_diameter_mm
    else:
        port = R < cup_curvature_mm
        ring = (port_diameter_mm if port else rim_diameter_mm) / 2.0
    seal = "port" if port else "rim"
    if not R > 0 or ring > R:
        return Contact(R, cup_curvature_mm, "none", ring, math.nan, math.nan)
    cos_t = ring / R
    sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
    return Contact(R, cup_curvature_mm, seal, ring, math.pi * (R * cos_t) ** 2,
                   2.0 * math.pi * R * R * (1.0 - sin_t))


def lip_problem(curvature_mm, rim_diameter_mm: float) -> str | None:
    """Why a lip of curvature radius R_vs cannot end in a rim of diameter D_s, or None.

    The lip is a zone of a sphere of radius R_vs and the rim its outer edge, a circle on that
    sphere; no circle on a sphere is wider than its equator, so D_s / 2 <= R_vs.

    Args:
        curvature_mm: R_vs, or several candidates (the first that cannot is named).
        rim_diameter_mm: D_s.

    Returns:
        A message for the user, or None for cups that can be made.
    """
    for c in np.atleast_1d(curvature_mm).tolist():
        if rim_diameter_mm / 2.0 > c:
            return (f"a lip of curvature radius {c:g} mm cannot end in a {rim_diameter_mm:g} mm rim: no circle "
                    f"on a sphere is wider than its equator, so R_vs must be at least D_s / 2 "
                    f"({rim_diameter_mm / 2.0:g} mm)")
    return None


def vacuum_problem(vacuum_mpa) -> str | None:
    """Why a vacuum level cannot be a cup's, or None.

    A cup's vacuum is the ambient pressure less the absolute pressure under it, so even a
    perfect vacuum draws only the atmosphere's 0.101325 MPa; more is a supply pressure (the
    paper's pump ran at 0.1-0.5 MPa) or another unit.

    Args:
        vacuum_mpa: a vacuum level, or several (the first that cannot is named).

    Returns:
        A message for the user, or None for levels a cup can hold at.
    """
    for v in np.atleast_1d(vacuum_mpa).tolist():
        if v > STANDARD_ATMOSPHERE_MPA:
            return (f"a vacuum of {v:g} MPa is more than the atmosphere's {STANDARD_ATMOSPHERE_MPA:g} MPa, which "
                    "a perfect vacuum would draw: give the vacuum under the cup (0.04-0.06 MPa in the paper), not "
                    "a pump's supply pressure")
    return None


def recommend_curvature(min_radius_mm: float, candidates) -> float:
    """The largest candidate R_vs below the smallest apple radius, so every apple is flatter
    than the lip and seals on the rim; the whole millimetre below it when no candidate fits.

    Args:
        min_radius_mm: the smallest apple's radius.
        candidates: the lip curvature radii on offer (mm).

    Returns:
        The lip curvature radius R_vs in millimetres.
    """
    below = [c for c in candidates if c < min_radius_mm]
    return float(max(below)) if below else float(math.floor(min_radius_mm - 1e-9))


@dataclass
class CupDesign:
    """Everything ``design-cup`` writes: :meth:`as_dict` is ``cup_design.json``.

    Attributes:
        ports: per vacuum, the port diameter that holds the heaviest apple.
        recommended: the chosen port, rim and lip curvature, and why.
        apples: the sizes designed for (count, weight and radius ranges, notes).
        contact: the contact table (each R_vs, object radius and vacuum: seal, areas, force).
        holds: per R_vs and vacuum, how many of the measured apples it holds.
        settings: the safety factor, acceleration and candidates used.
    """

    ports: list[dict]
    recommended: dict
    apples: dict
    contact: list[dict]
    holds: list[dict]
    settings: dict

    def as_dict(self) -> dict:
        """The ``cup_design.json`` document."""
        return {"ports": self.ports, "recommended": self.recommended, "apples": self.apples,
                "contact": self.contact, "holds": self.holds, "settings": self.settings}


def design_cup(measurements: AppleMeasurements | None = None, vacuum_mpa=(0.04, 0.06), safety: float = 1.0,
               accel: float = 0.0, rim_diameter_mm: float = 30.0, curvatures_mm=(25.0, 30.0, 35.0),
               max_weight_g: float | None = None, min_radius_mm: float | None = None,
               paper_equations: bool = False, object_radii_mm=None) -> CupDesign:
    """Size a cup for a set of apples.

    Args:
        measurements: apple sizes; None uses the paper's Table 1 extremes.
        vacuum_mpa: vacuum levels to size the port for.
        safety: safety factor on the holding force.
        accel: extra acceleration (m/s^2) on top of gravity during motion.
        rim_diameter_mm: D_s.
        curvatures_mm: candidate lip radii R_vs (the paper printed 25, 30, 35 mm).
        max_weight_g, min_radius_mm: override the measured extremes.
        paper_equations: contact areas by the paper's literal Eq. 3.
        object_radii_mm: radii for the contact table (default: the paper's 30-100 mm balls in
            10 mm steps plus the smallest and largest apple).

    Returns:
        The design.

    Raises:
        CupError: no weight to size from, settings that are not positive finite numbers (the
            acceleration may be 0), a vacuum above the atmosphere's (:func:`vacuum_problem`), a
            ``max_weight_g`` or ``min_radius_mm`` no apple has (:func:`size_problem`), a
            candidate lip that cannot end in the rim (:func:`lip_problem`), or a smallest apple
            too small for any lip that can.
    """
    if not len(vacuum_mpa) or not len(curvatures_mm):
        raise CupError("vacuum levels and cup curvatures must be given")
    safety = require_number(safety, "safety factor", CupError, 0.0, above=True)
    accel = require_number(accel, "acceleration (m/s^2)", CupError, 0.0)
    rim_diameter_mm = require_number(rim_diameter_mm, "rim diameter (mm)", CupError, 0.0, above=True)
    vacuum_mpa = [require_number(v, "vacuum (MPa)", CupError, 0.0, above=True) for v in vacuum_mpa]
    curvatures_mm = [require_number(c, "cup curvature (mm)", CupError, 0.0, above=True) for c in curvatures_mm]
    problem = lip_problem(curvatures_mm, rim_diameter_mm)
    if problem:
        raise CupError(problem)
    if max_weight_g is not None:
        max_weight_g = require_number(max_weight_g, "--max-weight-g", CupError, 0.0, above=True)
    if min_radius_mm is not None:
        min_radius_mm = require_number(min_radius_mm, "--min-radius-mm", CupError, 0.0, above=True)
    for flag, name, value in (("--max-weight-g", "weight_g", max_weight_g),
                              ("--min-radius-mm", "radius_mm", min_radius_mm)):
        problem = None if value is None else size_problem(name, value)
        if problem:
            raise CupError(f"{flag}: {problem}")
    weights = measurements.weight_g if measurements is not None else np.array([PAPER_MAX_WEIGHT_G])
    radii = measurements.radius_mm if measurements is not None else np.array([PAPER_MIN_RADIUS_MM])
    w_ok, r_ok = weights[np.isfinite(weights)], radii[np.isfinite(radii)]
    heaviest = max_weight_g if max_weight_g is not None else (float(w_ok.max()) if w_ok.size else None)
    smallest = min_radius_mm if min_radius_mm is not None else (float(r_ok.min()) if r_ok.size else None)
    where = f"{measurements.source}: " if measurements is not None and measurements.source else ""
    if heaviest is None:
        raise CupError(f"{where}no apple weight or diameter to size the port from (give --max-weight-g)")
    if smallest is None:
        raise CupError(f"{where}no apple radius or diameter to choose the curvature from (give --min-radius-mm)")
    if not (heaviest > 0 and smallest > 0):
        raise CupError(f"apple weights and radii must be positive, got {heaviest:g} g and {smallest:g} mm")
    ports = []
    for p in vacuum_mpa:
        d = port_diameter_mm(heaviest, p, accel, safety)
        ports.append({"vacuum_mpa": p, "diameter_mm": d, "area_mm2": math.pi * d * d / 4.0,
                      "hold_force_n": hold_force_needed(heaviest, accel, safety)})
    # Chosen port: the one the weakest vacuum needs, rounded up to a whole millimetre (the paper
    # rounded 9.98 mm to 10 mm).
    chosen_port = float(math.ceil(max(x["diameter_mm"] for x in ports) - 1e-9))
    if chosen_port >= rim_diameter_mm:
        raise CupError(f"the port needs {chosen_port:g} mm, not less than the {rim_diameter_mm:g} mm rim: "
                       "raise the vacuum or the rim diameter")
    chosen_curv = recommend_curvature(smallest, curvatures_mm)
    if lip_problem(chosen_curv, rim_diameter_mm):  # no candidate lay under the smallest apple's radius
        raise CupError(f"no lip suits both the smallest apple and the {rim_diameter_mm:g} mm rim: it must be "
                       f"flatter than the apple (R_vs under {smallest:g} mm) and reach the rim (at least "
                       f"{rim_diameter_mm / 2.0:g} mm); give a smaller --rim-diameter-mm (or --min-radius-mm, if "
                       f"that radius was mismeasured)")
    recommended = {"port_diameter_mm": chosen_port, "rim_diameter_mm": rim_diameter_mm,
                   "curvature_radius_mm": chosen_curv,
                   "reason": (f"port holds {heaviest:g} g at {min(vacuum_mpa):g} MPa; lip radius below the "
                              f"smallest apple radius {smallest:g} mm, so every apple seals on the rim")}
    if object_radii_mm is None:
        object_radii_mm = sorted({*np.arange(15.0, 50.1, 5.0).tolist(), *(r_ok.min(), r_ok.max())} if r_ok.size
                                 else np.arange(15.0, 50.1, 5.0).tolist())
    table = []
    for rv in curvatures_mm:
        for R in object_radii_mm:
            c = contact(R, rv, chosen_port, rim_diameter_mm, paper_equations)
            for p in vacuum_mpa:
                table.append({"object_radius_mm": R, "cup_curvature_mm": rv, "vacuum_mpa": p, "seal": c.seal,
                              "sectional_area_mm2": c.sectional_area_mm2, "cap_area_mm2": c.cap_area_mm2,
                              "hold_force_n": c.hold_force_n(p)})
    holds = []
    if measurements is not None and measurements.count:  # none measured: no table of 0 held of 0
        need = np.array([hold_force_needed(w, accel, safety) if np.isfinite(w) else np.nan
                         for w in measurements.weight_g])
        for rv in curvatures_mm:
            for p in vacuum_mpa:
                force = np.array([contact(r, rv, chosen_port, rim_diameter_mm, paper_equations).hold_force_n(p)
                                  if np.isfinite(r) else np.nan for r in measurements.radius_mm])
                known = np.isfinite(need) & np.isfinite(force)
                held = known & (force >= need)
                holds.append({"cup_curvature_mm": rv, "vacuum_mpa": p, "held": int(held.sum()),
                              "of": int(known.sum()), "held_apples": np.flatnonzero(held).tolist()})
    apples = {"count": int(measurements.count) if measurements is not None else 0,
              "source": measurements.source if measurements is not None else "paper Table 1 extremes",
              "weight_g": _range(w_ok) if measurements is not None else {"max": PAPER_MAX_WEIGHT_G},
              "radius_mm": _range(r_ok) if measurements is not None else {"min": PAPER_MIN_RADIUS_MM},
              "weights_estimated": int(measurements.weight_estimated.sum()) if measurements is not None else 0,
              "sizing_weight_g": heaviest, "sizing_radius_mm": smallest,
              "notes": list(measurements.notes) if measurements is not None else []}
    settings = {"safety": safety, "accel_m_s2": accel, "g_m_s2": G, "paper_equations": paper_equations,
                "curvatures_mm": list(curvatures_mm), "vacuum_mpa": list(vacuum_mpa)}
    return CupDesign(ports, recommended, apples, table, holds, settings)


def _range(a: np.ndarray) -> dict:
    if not a.size:
        return {"min": None, "max": None, "mean": None}
    return {"min": float(a.min()), "max": float(a.max()), "mean": float(a.mean())}


def design_report(design: CupDesign) -> str:
    """A readable report with a Table 2-like cup table.

    Args:
        design: what :func:`design_cup` gives.

    Returns:
        The text of ``cup_design.md`` (Markdown).
    """
    d = design
    rec = d.recommended
    lines = ["# Suction cup design", "",
             f"Apples: {d.apples['count'] or 'none measured'} ({d.apples['source']}); sized for "
             f"{d.apples['sizing_weight_g']:.2f} g and a smallest radius of {d.apples['sizing_radius_mm']:.2f} mm.",
             f"Holding force: m (g + {d.settings['accel_m_s2']:g} m/s^2) x safety {d.settings['safety']:g}.", ""]
    for note in d.apples["notes"]:
        lines.append(f"- {note}")
    lines += ["", "## Port diameter (F = P A)", "", "| vacuum (MPa) | force (N) | port diameter (mm) | area (mm^2) |",
              "|---|---|---|---|"]
    for p in d.ports:
        lines.append(f"| {p['vacuum_mpa']:g} | {p['hold_force_n']:.3f} | {p['diameter_mm']:.2f} | {p['area_mm2']:.2f} |")
    lines += ["", "## Recommended cup", "", "| port d_s (mm) | rim D_s (mm) | lip curvature R_vs (mm) |", "|---|---|---|",
              f"| {rec['port_diameter_mm']:g} | {rec['rim_diameter_mm']:g} | {rec['curvature_radius_mm']:g} |", "",
              rec["reason"] + ".", ""]
    if d.holds:
        lines += ["## Apples each cup holds", "", "| cup R_vs (mm) | vacuum (MPa) | held | of |", "|---|---|---|---|"]
        for h in d.holds:
            lines.append(f"| {h['cup_curvature_mm']:g} | {h['vacuum_mpa']:g} | {h['held']} | {h['of']} |")
        lines.append("")
    eq = "the paper's literal Eq. 3" if d.settings["paper_equations"] else "the geometric model"
    lines += [f"## Contact ({eq})", "", "| R (mm) | R_vs (mm) | seal | sectional (mm^2) | cap (mm^2) | "
              + " | ".join(f"hold at {p:g} MPa (N)" for p in d.settings["vacuum_mpa"]) + " |",
              "|---|---|---|---|---|" + "---|" * len(d.settings["vacuum_mpa"])]
    nv = len(d.settings["vacuum_mpa"])
    for i in range(0, len(d.contact), nv):
        c = d.contact[i]
        forces = " | ".join(f"{x['hold_force_n']:.2f}" for x in d.contact[i:i + nv])
        lines.append(f"| {c['object_radius_mm']:.2f} | {c['cup_curvature_mm']:g} | {c['seal']} | "
                     f"{_fmt(c['sectional_area_mm2'])} | {_fmt(c['cap_area_mm2'])} | {forces} |")
    return "\n".join(lines) + "\n"


def _fmt(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.1f}"


def plot_contact_areas(design: CupDesign, path: str | Path) -> None:
    """The paper's Fig. 4: sectional and cap areas against ball diameter (30-100 mm) per R_vs.

    Args:
        design: what :func:`design_cup` gives (its port, rim and curvatures).
        path: the PNG to write (atomically).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from apple_cli.fileio import atomic_output

    rec = design.recommended
    dia = np.linspace(30.0, 100.0, 281)
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for i, rv in enumerate(design.settings["curvatures_mm"]):
        cs = [contact(x / 2, rv, rec["port_diameter_mm"], rec["rim_diameter_mm"],
                      design.settings["paper_equations"]) for x in dia]
        colour = f"C{i}"
        ax.plot(dia, [c.sectional_area_mm2 for c in cs], color=colour, label=f"sectional, R_vs={rv:g} mm")
        ax.plot(dia, [c.cap_area_mm2 for c in cs], color=colour, ls="--", label=f"cap, R_vs={rv:g} mm")
    ax.set_xlabel("ball diameter (mm)")
    ax.set_ylabel("contact area (mm$^2$)")
    ax.set_title(f"Contact area, d_s={rec['port_diameter_mm']:g} mm, D_s={rec['rim_diameter_mm']:g} mm")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with atomic_output(path, "wb") as fh:
        fig.savefig(fh, format="png", metadata={"Software": None})
    plt.close(fig)
