"""File-level stages used by the CLI (and by batch runners): one input file in, its
outputs written atomically."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from apple_cli import __version__
from apple_cli.camera import usable_points
from apple_cli.errors import AppleSuctionError
from apple_cli.fileio import read_json, to_jsonable, write_json, write_text
from apple_cli.cloudfile import read_cloud
from apple_cli.inputkind import CLOUD_SUFFIXES
from apple_cli.ply import SOURCE_FIELDS, PlyError, PointCloud, read_ply_source, source_problem, write_ply
from apple_cli.regions import TOOL_LENGTH_MM, ToolCorridor, label_cloud, margin_request, pick_margin
from apple_cli.stage_tables import REGIONS_COLUMNS


class PipelineError(AppleSuctionError):
    """Inputs that do not fit a stage."""


def cloud_inputs(inputs) -> list[Path]:
    """PLY and PCD files named directly or found in folders (a detect output's ``clouds/``).

    A detect output that made no cloud (its ``detections.csv`` lists none: no apple was found,
    or none had the depth for one) adds nothing: an empty result, not an error, so a batch
    chain goes on.

    Args:
        inputs: paths given (files or folders).

    Returns:
        The cloud files in the order given, a folder's sorted by name, each file once.

    Raises:
        PipelineError: a path is missing, a folder that is not a detect output holds no PLY, or
            two clouds would write outputs of one name.
    """
    files: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            folder = p / "clouds" if (p / "clouds").is_dir() else p
            found = sorted(x for x in folder.iterdir() if x.suffix.lower() in CLOUD_SUFFIXES and x.is_file()
                           and not x.name.endswith(".regions.ply"))
            if not found and not _lists_no_cloud(p):
                from apple_cli.inputkind import folder_kind_note

                # a detect output is what regions reads: one without its clouds keeps the message below
                said = None if (p / "detections.csv").is_file() else folder_kind_note(p, "no clouds to label")
                raise PipelineError(f"{p}: {said}" if said else
                                    f"{p}: no .ply or .pcd clouds in this folder (nor a detect output that made none)")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise PipelineError(f"{p}: {'not a file or folder' if p.exists() else 'no such file or folder'}")
    seen: dict[str, Path] = {}
    unique = []
    for f in files:
        other = seen.setdefault(cloud_stem(f), f)
        if other.resolve() != f.resolve():
            raise PipelineError(f"{other} and {f} would both write {cloud_stem(f)}.regions.ply and "
                                f"{cloud_stem(f)}.pick.json: give them to separate runs (-o)")
        if other is f:
            unique.append(f)  # a file named twice is labelled once
    return unique


def frame_neighbours(files: list[Path]) -> dict[Path, list[Path]]:
    """For each cloud, the other clouds of the same recording and frame (their PLY headers'
    ``source``, which ``detect`` writes): the apples its tool must not run into.

    Clouds without a source (PCD files, other tools' PLYs) or whose header cannot be read get
    none; an unreadable file fails in its own job.

    Args:
        files: the clouds of a run.

    Returns:
        Each file's neighbours, in the order of ``files``.
    """
    frames: dict[tuple, list[Path]] = {}
    key_of: dict[Path, tuple] = {}
    for f in files:
        try:
            source = read_ply_source(f) if f.suffix.lower() == ".ply" else None
        except (PlyError, OSError):
            source = None
        if source is not None:
            key_of[f] = (source["recording"], source["frame"])
            frames.setdefault(key_of[f], []).append(f)
    return {f: [g for g in frames[key_of[f]] if g != f] if f in key_of else [] for f in files}


def _obstacles(paths: list[Path]) -> tuple[np.ndarray, list[str]]:
    """The points of the neighbour clouds that can be read, and their names (an unreadable
    one fails in its own job)."""
    points, names = [], []
    for g in paths:
        try:
            points.append(read_cloud(g).points)
        except (PlyError, OSError):
            continue
        names.append(g.name)
    return (np.concatenate(points) if points else np.zeros((0, 3))), names


def cloud_stem(path: Path) -> str:
    """The name a cloud's outputs take.

    Args:
        path: the cloud file.

    Returns:
        ``X`` for ``X.ply`` or ``X.pcd``.
    """
    return path.name[:-4] if path.suffix.lower() in CLOUD_SUFFIXES else path.name


def remove_stale_regions(out: str | Path, labelled) -> list[Path]:
    """Delete the ``X.regions.ply`` and ``X.pick.json`` in ``OUT`` of clouds this run did not
    label: an earlier run's, which ``regions.csv`` no longer lists but ``export-mcap`` (it finds
    a detection's labels by file name) would take for this run's.

    Args:
        out: the regions output folder.
        labelled: the clouds this run wrote (their files, or ``regions.csv``'s cloud cells).

    Returns:
        The files deleted.
    """
    keep = {cloud_stem(Path(c)) for c in labelled}
    gone = []
    for suffix in (".regions.ply", ".pick.json"):
        for path in sorted(Path(out).glob(f"*{suffix}")):
            if path.name[:-len(suffix)] not in keep and path.is_file():
                path.unlink()
                gone.append(path)
    return gone


def cloudless_detect_notes(inputs) -> list[str]:
    """A line for each detect output among ``inputs`` that holds no cloud to label, saying what
    detect found there (no apple, or photos, which have no depth): regions writes an empty result
    for it, so that a chain goes on, and warns with these.

    Args:
        inputs: what regions was given (:func:`cloud_inputs`).

    Returns:
        e.g. ``"out/detect: no cloud to label: detect found no apple in 2 recording(s)"``.
    """
    from apple_cli.detect.stage import cloudless_findings, read_camera_recordings, read_detections

    notes = []
    for p in map(Path, inputs):
        if not (p.is_dir() and (p / "detections.csv").is_file()):
            continue
        try:
            rows = read_detections(p, PipelineError)
        except PipelineError:  # cloud_inputs says what is wrong with it
            continue
        if any(r["cloud"] for r in rows):
            continue
        try:
            cameras = read_camera_recordings(p, PipelineError)
        except PipelineError:  # the rows alone still count the detections
            cameras = {}
        notes.append(f"{p}: no cloud to label: detect found {cloudless_findings(rows, cameras)}")
    return notes


def _lists_no_cloud(folder: Path) -> bool:
    """Whether ``folder`` is a detect output whose ``detections.csv`` lists no cloud (no apple,
    or none with enough depth for one)."""
    from apple_cli.detect.stage import read_detections

    try:
        return not any(r["cloud"] for r in read_detections(folder, PipelineError))
    except PipelineError:
        return False  # not a readable detect output: the caller says the folder holds no cloud


def regions_for_file(path: Path, out: Path, cup_curvature_mm: float, cup_diameter_mm: float, method: str,
                     camera_to_base: np.ndarray | None = None, force: bool = True,
                     confidence: float | None = None, alternatives: int = 0, noise_floor: float | None = None,
                     pick_margin_mm: float | None = None, base_frame: str | None = None,
                     neighbours: list[Path] = (), tool_diameter_mm: float | None = None,
                     tool_length_mm: float = TOOL_LENGTH_MM, moving_camera=None) -> dict:
    """Label one PLY or PCD cloud X; write ``OUT/X.regions.ply`` and ``OUT/X.pick.json``.

    Args:
        path: the cloud X.
        out: the output folder.
        cup_curvature_mm, cup_diameter_mm, method: as :func:`~apple_cli.regions.label_cloud`.
        camera_to_base: the 4x4 camera-to-base transform of the base poses (None: none).
        moving_camera: instead, a :class:`~apple_cli.handeye.MovingCamera`: the transform is
            its pose when the camera saw X (:func:`camera_pose_of_cloud`).
        confidence, noise_floor: as :func:`~apple_cli.regions.label_cloud`; ``pick.json``
            records the values used and ``margins`` (``auto`` when both follow the noise gauge,
            ``fixed``; null for ``paper``).
        pick_margin_mm: the clearance the pick keeps (``label_cloud``'s; ``pick.json`` records
            the value used as ``clearance_required_mm``).
        alternatives: further picks to offer (``label_cloud``'s); with any, ``pick.json`` gets
            ``alternatives`` (each pick's pose fields, and ``base`` with ``camera_to_base``)
            and ``alternatives_asked``.
        base_frame: the tf name of the robot base frame (a calibration's, see
            :func:`~apple_cli.handeye.read_hand_eye`), recorded with ``camera_to_base`` as
            ``pick.json``'s ``base_frame``.
        neighbours: the other clouds of X's frame (:func:`frame_neighbours`); with any, the
            picks keep the tool's path clear of them (:class:`~apple_cli.regions.ToolCorridor`)
            and ``pick.json`` records ``corridor`` (the tool and the clouds read).
        tool_diameter_mm: the tool's width for that path (None: the rim's).
        tool_length_mm: how far back from the seat the path is checked (0 checks nothing).
        force: redo even when ``X.pick.json`` is newer than the PLY (and its neighbours) and
            made with the same settings (the camera-to-base transform and its base frame
            included) by the same toolkit version (else its row is reused).

    Returns:
        The row for ``regions.csv`` (:func:`regions_row`).

    Raises:
        PlyError: an unreadable cloud.
        PipelineError, HandEyeError: with ``moving_camera``, as :func:`camera_pose_of_cloud`.
    """
    from apple_cli.camera import pose_in_frame

    path, out = Path(path), Path(out)
    if moving_camera is not None:
        camera_to_base = camera_pose_of_cloud(path, moving_camera)
    stem = cloud_stem(path)
    cup = {"curvature_mm": cup_curvature_mm, "diameter_mm": cup_diameter_mm}
    request = margin_request(method, confidence, noise_floor)
    clearance = pick_margin(cup_diameter_mm, pick_margin_mm)
    pick_file = out / f"{stem}.pick.json"
    base_matrix = None if camera_to_base is None else np.asarray(camera_to_base, dtype=float).tolist()
    base_frame = None if camera_to_base is None else base_frame
    tool = {"tool_diameter_mm": cup_diameter_mm if tool_diameter_mm is None else tool_diameter_mm,
            "tool_length_mm": tool_length_mm}
    neighbours = [Path(g) for g in neighbours] if tool_length_mm > 0 else []
    if not force and pick_file.is_file() and path.is_file() and all(
            pick_file.stat().st_mtime > f.stat().st_mtime for f in [path, *neighbours] if f.is_file()):
        try:
            doc = read_pick(pick_file)
            if (doc.get("method") == method and doc.get("cup") == cup and doc.get("margins") == request["margins"]
                    and (request["margins"] != "fixed" or (doc.get("confidence"), doc.get("noise_floor"))
                         == (request["confidence"], request["noise_floor"]))
                    and doc.get("camera_to_base") == base_matrix and doc.get("base_frame") == base_frame
                    and doc.get("version") == __version__
                    and doc.get("alternatives_asked", 0) == alternatives
                    and doc.get("clearance_required_mm") == clearance
                    and (doc.get("corridor") or {}).get("obstacle_clouds", []) == [g.name for g in neighbours]
                    and (not neighbours or {k: doc["corridor"].get(k) for k in tool} == tool)):
                return regions_row(doc)
        except (PipelineError, KeyError, IndexError, TypeError, ValueError):
            pass  # unreadable, or not the document this version writes: redo it
    cloud = read_cloud(path)
    obstacles, obstacle_names = _obstacles(neighbours)
    corridor = ToolCorridor(obstacles, tool["tool_diameter_mm"], tool_length_mm) if obstacle_names else None
    reg = label_cloud(cloud.points, cup_curvature_mm, cup_diameter_mm, method=method, confidence=confidence,
                      alternatives=alternatives, noise_floor=noise_floor, pick_margin_mm=clearance,
                      corridor=corridor)
    colors = np.where(reg.label[:, None], np.array([0, 200, 0], np.uint8), np.array([220, 0, 0], np.uint8))
    write_ply(out / f"{stem}.regions.ply", PointCloud(cloud.points, colors.astype(np.uint8), {
        "radius": reg.radius.astype(np.float32), "label": reg.label.astype(np.uint8)}, cloud.source))
    pick = reg.pick
    doc = {"cloud": path.name, "source": cloud.source, **pick.as_dict(),
           "suitable_fraction": reg.suitable_fraction, "n_points": reg.n_points, "method": method,
           "clearance_required_mm": clearance,
           "margins": request["margins"], "confidence": reg.confidence, "noise_floor": reg.noise_floor,
           "noise_mm": None if reg.noise_m is None else reg.noise_m * 1000.0, "version": __version__,
           "frame": "camera optical frame (x right, y down, z forward), metres", "cup": cup,
           "centroid": cloud_centroid(cloud.points), "centre": cloud_centre(cloud.points)}
    if corridor is not None:
        doc["corridor"] = {**tool, "obstacle_clouds": obstacle_names}
    if reg.warnings:
        doc["warnings"] = reg.warnings

    def in_base(p):
        return pose_in_frame(camera_to_base, p.position, p.approach, p.orientation_xyzw)

    if camera_to_base is not None:
        doc["camera_to_base"] = base_matrix  # the transform the base poses used (a new one redoes them)
        doc["base_frame"] = base_frame  # its tf name, when the calibration gave one
        if pick.status == "ok":
            doc["base"] = in_base(pick)
    if alternatives:
        doc["alternatives_asked"] = alternatives
        doc["alternatives"] = [{k: v for k, v in {**a.as_dict(), **({"base": in_base(a)} if camera_to_base is not None
                                                                      else {})}.items() if k != "status"}
                               for a in reg.alternatives]
    write_json(pick_file, doc)
    return regions_row(json.loads(json.dumps(to_jsonable(doc))))


def camera_pose_of_cloud(path: str | Path, moving_camera) -> np.ndarray:
    """Where a moving camera (:class:`~apple_cli.handeye.MovingCamera`) was when it saw the
    cloud ``path``: its pose at the stamp of the colour image the cloud was cut from.

    Args:
        path: a cloud ``detect`` cut (its PLY header names the recording and stamp).
        moving_camera: the camera's tf over the recording.

    Returns:
        The 4x4 camera-to-base transform.

    Raises:
        PipelineError: a cloud that does not say which recording and stamp it comes from (one
            ``detect`` did not cut), or one from another recording than the camera's tf.
        HandEyeError: no tf at its stamp (:meth:`~apple_cli.handeye.MovingCamera.matrix_at`).
    """
    path = Path(path)
    try:
        source = read_ply_source(path) if path.suffix.lower() == ".ply" else None
    except (PlyError, OSError) as exc:
        raise PipelineError(f"{path}: {exc}") from None
    if source is None:
        raise PipelineError(f"{path}: no recording and stamp in its header, to look up where the moving camera "
                            f"was: give the clouds detect cut from {moving_camera.recording}")
    if source["recording"] != moving_camera.recording:
        raise PipelineError(f"{path}: cut from {source['recording']}, but the camera's tf is "
                            f"{moving_camera.recording}'s: give each recording's clouds with their own")
    return moving_camera.matrix_at(source["stamp_ns"])


def read_pick(path: str | Path, error: type[Exception] = PipelineError) -> dict:
    """A ``pick.json`` document, checked where its readers rely on it: an ``ok`` pick (and each
    alternative) has a finite ``position`` (in front of the camera) and unit ``approach`` of 3
    numbers and an ``orientation_xyzw`` of 4, in the camera frame and, when present, in
    ``base``; ``cup`` holds a positive ``diameter_mm``; a ``source`` is one
    :func:`~apple_cli.ply.source_problem` accepts; a ``base_frame`` is a tf name; ``warnings``,
    when present, is a list of text; ``corridor_clear`` is true, false or null, a
    ``corridor`` names its ``obstacle_clouds`` in a list, and ``centroid`` and ``centre`` are
    3 finite numbers or null.

    Args:
        path: the file.
        error: the exception class to raise (the reading stage's).

    Returns:
        The document, as parsed.

    Raises:
        error: unreadable, not a JSON object, or one of those fields missing or malformed.
    """
    doc = read_json(path, error)

    def check(pose, where: str) -> None:
        for key, n in (("position", 3), ("approach", 3), ("orientation_xyzw", 4)):
            v = pose.get(key) if isinstance(pose, dict) else None
            if not (isinstance(v, list) and len(v) == n and all(map(is_finite_number, v))):
                raise error(f"{path}: {where}{key} is not {n} finite numbers")
        if abs(math.hypot(*pose["approach"]) - 1.0) > 1e-3:   # hypot: no overflow warning on huge entries
            raise error(f"{path}: {where}approach is not a unit vector")

    if doc.get("status") == "ok":
        others = doc.get("alternatives", [])
        if not isinstance(others, list):
            raise error(f"{path}: alternatives is not a list")
        for pose, where in [(doc, "")] + [(a, f"alternatives[{i}].") for i, a in enumerate(others)]:
            check(pose, where)
            if pose["position"][2] <= 0:
                raise error(f"{path}: {where}position is not in front of the camera (z <= 0)")
            if "base" in pose:
                check(pose["base"], f"{where}base.")
    problem = source_problem(doc.get("source"))
    if problem:
        raise error(f"{path}: {problem}")
    if doc.get("base_frame") is not None:
        from apple_cli.export import require_frame_id

        try:
            require_frame_id(doc["base_frame"], "base", ValueError)
        except ValueError as exc:
            raise error(f"{path}: base_frame: {exc}") from None
    cup = doc.get("cup")
    if not (isinstance(cup, dict) and is_finite_number(cup.get("diameter_mm")) and cup["diameter_mm"] > 0):
        raise error(f"{path}: cup.diameter_mm is not a positive number")
    warnings = doc.get("warnings", [])
    if not (isinstance(warnings, list) and all(isinstance(w, str) for w in warnings)):
        raise error(f"{path}: warnings is not a list of text")
    if doc.get("corridor_clear") not in (None, True, False):
        raise error(f"{path}: corridor_clear is not true, false or null")
    for key in ("centroid", "centre"):  # what apples.csv follows and times the apple by
        v = doc.get(key)
        if v is not None and not (isinstance(v, list) and len(v) == 3 and all(map(is_finite_number, v))):
            raise error(f"{path}: {key} is not 3 finite numbers or null")
    corridor = doc.get("corridor", {})
    names = corridor.get("obstacle_clouds", []) if isinstance(corridor, dict) else None
    if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
        raise error(f"{path}: corridor.obstacle_clouds is not a list of cloud names")
    return doc


def read_regions_cloud(path: str | Path, error: type[Exception] = PipelineError) -> PointCloud:
    """An ``X.regions.ply`` as ``regions`` writes it: points, colours, and the ``radius`` and
    ``label`` properties.

    Args:
        path: the ``X.regions.ply``.
        error: the exception class for a PLY that is not one (``report`` and ``export-mcap``
            raise their own).

    Returns:
        The :class:`~apple_cli.ply.PointCloud`, ``radius`` and ``label`` in its ``extra``.

    Raises:
        PlyError: not a readable PLY.
        error: a PLY without those colours or properties.
    """
    from apple_cli.ply import read_ply

    cloud = read_ply(path)
    if cloud.colors is None or not {"radius", "label"} <= set(cloud.extra):
        raise error(f"{path}: not a regions cloud (needs colours and the radius and label properties)")
    return cloud


def cloud_centroid(points: np.ndarray) -> list[float] | None:
    """Where ``apples.csv`` follows a cloud's apple from: the median of its usable points
    (:func:`~apple_cli.camera.usable_points`).

    Args:
        points: (N, 3) metres, in any frame (the camera's, or the base's for a moving camera).

    Returns:
        ``[x, y, z]`` in that frame; None without a usable point.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[usable_points(pts)]
    return None if not len(pts) else [float(v) for v in np.median(pts, axis=0)]


def cloud_centre(points: np.ndarray) -> list[float] | None:
    """What ``apples.csv`` measures an apple's velocity by: the centre of the least-squares
    sphere through its cloud (:func:`~apple_cli.clouds.fit_sphere`).

    Args:
        points: (N, 3) metres.

    Returns:
        ``[x, y, z]`` in the points' frame; None with too few usable points or points that fix
        no sphere.
    """
    from apple_cli.clouds import fit_sphere

    centre, _ = fit_sphere(points)
    return None if centre is None or not np.isfinite(centre).all() else [float(v) for v in centre]


def is_finite_number(x) -> bool:
    """Whether a JSON value is a finite number (not a boolean, which Python counts as one).

    Args:
        x: the value.

    Returns:
        True for an int or float that is finite.
    """
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def regions_row(doc: dict) -> dict:
    """The ``regions.csv`` row of a ``pick.json`` document.

    Args:
        doc: the document.

    Returns:
        The row's values by column, and under ``warnings`` (not a column) what ``regions``
        warned of for the cloud.
    """
    def pose(side: dict | None, prefix: str) -> dict:
        side = side or {}
        values = [*(side.get("position") or [None] * 3), *(side.get("approach") or [None] * 3),
                  *(side.get("orientation_xyzw") or [None] * 4)]
        return dict(zip((prefix + k for k in ("x", "y", "z", "ux", "uy", "uz", "qx", "qy", "qz", "qw")), values))

    frac = doc["suitable_fraction"]
    return {"cloud": doc["cloud"], "status": doc["status"], "n_points": doc["n_points"],
            "suitable_fraction": None if frac is None else round(frac, 6), **pose(doc, ""),
            "radius_mm": doc["radius_mm"], "margin_mm": doc["margin_mm"],
            "method": doc["method"], "noise_mm": doc.get("noise_mm"),
            "full_clearance": None if doc.get("full_clearance") is None else int(doc["full_clearance"]),
            **pose(doc.get("base"), "base_"), **(doc.get("source") or dict.fromkeys(SOURCE_FIELDS)),
            "base_frame": doc.get("base_frame"),
            "corridor_clear": None if doc.get("corridor_clear") is None else int(doc["corridor_clear"]),
            # not columns: what regions warned of, and what apples.csv follows the apples by
            "warnings": doc.get("warnings", []), "centroid": doc.get("centroid"), "centre": doc.get("centre"),
            "camera_to_base": doc.get("camera_to_base")}


def write_regions_table(path: Path, rows: list[dict], columns: list[str] = REGIONS_COLUMNS) -> None:
    """Write ``regions.csv`` or ``apples.csv`` (atomically), floats to 6 decimals.

    Args:
        path: the table to write.
        rows: one per cloud (:func:`regions_row`; its ``warnings`` are not a column) or, for
            ``apples.csv``, per apple (:func:`~apple_cli.tracks.apple_picks`).
        columns: ``REGIONS_COLUMNS`` or ``APPLES_COLUMNS``.
    """
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: (f"{v:.6f}" if isinstance(v, (float, np.floating)) else ("" if v is None else v))
                    for k, v in ((k, row.get(k)) for k in columns)})
    write_text(path, buf.getvalue())
