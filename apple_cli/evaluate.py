"""Scoring against synth ground truth: suction labels and picks (``evaluate-regions``).

Clouds are cut from the recording with the truth masks (an oracle segmentation), so the score
measures region selection alone, not detection.
"""

from __future__ import annotations

import zipfile
import zlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from apple_cli.camera import backproject
from apple_cli.errors import AppleSuctionError, require_number
from apple_cli.imagecodec import read_image, unreadable
from apple_cli.inputkind import is_truth_folder  # noqa: F401  (its home up to 0.2.9)
from apple_cli.regions import (TOOL_LENGTH_MM, Regions, ToolCorridor, label_cloud, label_from_curvature,
                                margin_request, pick_margin)


class EvaluationError(AppleSuctionError):
    """Missing or inconsistent ground truth."""


@dataclass
class SceneTruth:
    """What ``synth`` wrote for one scene.

    Attributes:
        summary: ``truth.json``: the apples (box, centre, size, pose...), the cameras, the
            table and the synth settings.
        labels: (H, W) colour-frame labels, k + 1 = apple k.
        pixel: (P, 2) the visible apple pixels' (v, u).
        point: (P, 3) their noise-free points (colour frame, m).
        apple: (P,) their apple.
        radius: (P,) their local radius (m, signed: negative concave).
        normal: (P, 3) their outward normals.
        color_depth: (H, W) the noise-free colour-camera depth (m, 0 = no surface).
    """

    summary: dict
    labels: np.ndarray
    pixel: np.ndarray
    point: np.ndarray
    apple: np.ndarray
    radius: np.ndarray
    normal: np.ndarray
    color_depth: np.ndarray


def load_truth(truth_dir: str | Path) -> SceneTruth:
    """Read ``scene_NNNN.truth/``.

    Args:
        truth_dir: the folder ``synth`` wrote beside the recording.

    Returns:
        The :class:`SceneTruth`.

    Raises:
        EvaluationError: a file is missing, unreadable (cut short, corrupt) or inconsistent
            with the others.
    """
    import cv2

    from apple_cli.fileio import read_json

    d = Path(truth_dir)
    summary = read_json(d / "truth.json", EvaluationError)
    try:
        labels, said = read_image(d / "masks.png", cv2.IMREAD_UNCHANGED)
        with np.load(d / "truth.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in ("pixel", "point", "apple", "radius", "normal", "color_depth")}
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise EvaluationError(f"{d}: not a synth truth folder ({exc})") from exc
    if labels is None or labels.ndim != 2:
        raise EvaluationError(unreadable(f"{d}/masks.png: cannot be read as a label image", said))
    problem = _truth_problem(summary, labels, arrays)
    if problem:
        raise EvaluationError(f"{d}: inconsistent synth truth ({problem})")
    return SceneTruth(summary, labels, **arrays)


def _truth_problem(summary: dict, labels: np.ndarray, arrays: dict[str, np.ndarray]) -> str | None:
    """What makes a truth folder's parts disagree (a hand edit, another tool's file), or None."""
    apples = summary.get("apples")
    if not isinstance(apples, list) or not all(isinstance(a, dict) for a in apples):
        return "truth.json has no list of apples"
    for i, a in enumerate(apples):
        box, centre = a.get("box"), a.get("centre")
        if not (box is None or _numbers(box, 4)) or not _numbers(centre, 3) \
                or not _numbers([a.get("visible_pixels")], 1):
            return f"truth.json: apple {i} lacks a box, centre or visible_pixels"
    if not isinstance(summary.get("scene"), str):
        return "truth.json has no scene name"
    n = len(arrays["apple"])
    shapes = {"pixel": (n, 2), "point": (n, 3), "apple": (n,), "radius": (n,), "normal": (n, 3),
              "color_depth": labels.shape}
    for k, shape in shapes.items():
        if arrays[k].shape != shape or not np.issubdtype(arrays[k].dtype, np.number):
            return f"truth.npz: {k} is {arrays[k].dtype}{list(arrays[k].shape)}, expected {list(shape)}"
    if n and not (0 <= arrays["apple"].min() and arrays["apple"].max() < len(apples)):
        return f"truth.npz names apples outside the {len(apples)} of truth.json"
    if int(labels.max(initial=0)) > len(apples):
        return f"masks.png labels more than the {len(apples)} apples of truth.json"
    return None


def _numbers(value, count: int) -> bool:
    """``value`` is a list of ``count`` finite numbers (JSON's, so no bools)."""
    return isinstance(value, list) and len(value) == count and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in value)


def oracle_clouds(frame, truth: SceneTruth) -> dict[int, tuple[np.ndarray, tuple]]:
    """The apples' clouds a perfect detector would cut: the frame's registered depth inside
    each truth mask.

    Args:
        frame: a :class:`~apple_cli.recordings.Frame` of the scene's recording.
        truth: the scene's truth.

    Returns:
        Apple index -> ``(points (N, 3) m, (v, u) colour pixel arrays)``.
    """
    return {k: backproject(frame.depth_in_color, frame.color_intrinsics, truth.labels == k + 1)
            for k in range(len(truth.summary["apples"]))}


def score_apple(points: np.ndarray, regions: Regions, truth: SceneTruth, apple: int, cup_curvature_mm: float) -> dict:
    """Label and pick scores of one apple cloud against truth.

    Args:
        points: (N, 3) the cloud (colour frame, m).
        regions: its labels and pick (:func:`~apple_cli.regions.label_cloud`).
        truth: the scene's truth.
        apple: the apple's index in the truth.
        cup_curvature_mm: R_vs, for the truth's own labels.

    Returns:
        ``tp, tn, fp, fn`` counts, ``radius_err`` (median |R_fit - R_true| / R_true on convex
        truth with 25-100 mm), and ``pick_valid`` (suitable in truth, no truth-unsuitable point
        within 5 mm, approach within 20 degrees of the true inward normal) or None.
    """
    sel = truth.apple == apple
    tpts = truth.point[sel].astype(np.float64)
    if not len(tpts) or not len(points):
        return {"tp": 0, "tn": 0, "fp": 0, "fn": 0, "radius_err": [], "pick_valid": None}
    t_suit = label_from_curvature(1.0 / truth.radius[sel].astype(np.float64), cup_curvature_mm)
    tree = cKDTree(tpts)
    _, nn = tree.query(points, k=1)
    truth_lab = t_suit[nn]
    pred = regions.label
    res = {"tp": int((pred & truth_lab).sum()), "tn": int((~pred & ~truth_lab).sum()),
           "fp": int((pred & ~truth_lab).sum()), "fn": int((~pred & truth_lab).sum())}
    tr = truth.radius[sel][nn].astype(np.float64)
    cheek = (tr > 0.025) & (tr < 0.1) & np.isfinite(regions.radius)
    res["radius_err"] = list(np.abs(np.abs(regions.radius[cheek]) - tr[cheek]) / tr[cheek])
    pick = regions.pick
    if pick.status != "ok":
        res["pick_valid"] = False
    else:
        _, j = tree.query(pick.position, k=1)
        close = tree.query_ball_point(pick.position, 0.005)
        no_bad = bool(np.all(t_suit[close])) if close else bool(t_suit[j])
        inward = -truth.normal[sel][j].astype(np.float64)
        ang = np.degrees(np.arccos(np.clip(inward @ pick.approach / np.linalg.norm(inward), -1, 1)))
        res["pick_valid"] = bool(t_suit[j] and no_bad and ang <= 20.0)
        res["pick_angle_deg"] = float(ang)
    return res


def scene_truth_dir(rec_path: Path) -> Path:
    """Where ``synth`` put a recording's truth.

    Args:
        rec_path: ``OUT/scene_0000.bag``, ``OUT/scene_0000/`` or its ``.mcap``.

    Returns:
        ``OUT/scene_0000.truth`` (whether or not it exists).
    """
    rec_path = Path(rec_path)
    if rec_path.suffix == ".mcap" and rec_path.parent.name == rec_path.stem:
        rec_path = rec_path.parent
    name = rec_path.name[:-4] if rec_path.suffix == ".bag" else rec_path.name
    return rec_path.parent / f"{name}.truth"


def recording_truth(rec_path: str | Path) -> SceneTruth:
    """The truth ``synth`` wrote beside a recording (:func:`scene_truth_dir`).

    Args:
        rec_path: the recording.

    Returns:
        The :class:`SceneTruth`.

    Raises:
        EvaluationError: there is none (a recording ``synth`` did not write), or
            :func:`load_truth` refuses it.
    """
    truth_dir = scene_truth_dir(rec_path)
    if not truth_dir.is_dir():
        raise EvaluationError(f"{rec_path}: no synth truth beside it ({truth_dir} is missing): only recordings "
                              "that apple-suction synth wrote can be scored")
    return load_truth(truth_dir)


def write_oracle_clouds(recordings, out: str | Path, frame_index: int = 0, min_points: int = 200) -> list[Path]:
    """Write ``OUT/<rec>_f<frame>_a<apple>.ply``: the clouds of one frame of each synth
    recording, cut with the truth masks (for ``regions`` when no detector has run).

    The clouds are named as ``detect`` names its own, by recording, made unique as it makes
    them (:func:`~apple_cli.detect.stage.unique_names`): two ``scene_0000.bag`` from two synth
    runs keep both sets. Every recording is cut before anything is written, so one that cannot
    be read leaves the folder as it was; clouds named so that this call did not write (an
    earlier call's) are deleted, as ``detect`` deletes its own.

    Args:
        recordings: synth recordings, each with its ``.truth`` folder beside it.
        out: the folder to write to.
        frame_index: which frame to cut.
        min_points: apples with fewer cloud points are left out.

    Returns:
        The clouds written.

    Raises:
        EvaluationError: a recording has no such frame, or its truth cannot be read.
    """
    from apple_cli.detect.stage import remove_stale_outputs, unique_names
    from apple_cli.ply import PointCloud, cloud_source, write_ply
    from apple_cli.recordings import open_recording

    recordings, clouds = list(recordings), {}
    for rec_path, name in zip(recordings, unique_names(recordings)):
        with open_recording(rec_path) as rec:  # first: a folder of recordings is named as such
            frame = next(iter(rec.frames(start=frame_index, stop=frame_index + 1)), None)
        if frame is None:
            raise EvaluationError(f"{rec_path}: has no frame {frame_index}")
        for k, (pts, (v, u)) in oracle_clouds(frame, recording_truth(rec_path)).items():
            if len(pts) >= min_points:
                clouds[Path(out) / f"{name}_f{frame_index:06d}_a{k:02d}.ply"] = PointCloud(
                    pts, frame.color[v, u], source=cloud_source(name, frame_index, k, frame.stamp_ns))
    for path, cloud in clouds.items():
        write_ply(path, cloud)
    remove_stale_outputs(out, lambda f: f.path.suffix == ".ply" and f.path not in clouds, folders=("",))
    return list(clouds)


def _require_truth_cup(truth: SceneTruth, rec_path: Path, cup_diameter_mm: float) -> None:
    """Refuse to score labels for a cup other than the one the truth labels the surface for:
    its radii come from patches of ``truth_patch_m`` (D_s / 2), and a wider or narrower cup
    seals on other surface."""
    patch = truth.summary.get("truth_patch_m")
    if not (_numbers([patch], 1) and patch > 0):
        raise EvaluationError(f"{scene_truth_dir(rec_path)}: inconsistent synth truth (truth.json has no "
                              f"truth_patch_m)")
    if abs(2000.0 * patch - cup_diameter_mm) > 1e-6:
        raise EvaluationError(f"{rec_path}: its truth labels the surface under a {2000.0 * patch:g} mm cup (patches "
                              f"of {1000.0 * patch:g} mm), not under a {cup_diameter_mm:g} mm one: score with "
                              f"--cup-diameter-mm {2000.0 * patch:g}")


def evaluate_regions(scenes: list[Path], method: str = "robust", cup_curvature_mm: float = 25.0,
                     cup_diameter_mm: float = 30.0, frame_index: int = 0, min_points: int = 200,
                     fuse: int = 1, noise_free_points: bool = False, groups: int = 1,
                     confidence: float | None = None, noise_floor: float | None = None,
                     pick_margin_mm: float | None = None, tool_diameter_mm: float | None = None,
                     tool_length_mm: float = TOOL_LENGTH_MM) -> dict:
    """Score ``label_cloud`` on synth recordings.

    Args:
        scenes: recordings written by ``synth`` (``.bag`` or rosbag2 folders); the truth folder
            is found beside each (``<name>.truth``).
        method, cup_curvature_mm, cup_diameter_mm, confidence, noise_floor, pick_margin_mm: as
            :func:`label_cloud`.
        frame_index: the first frame scored.
        min_points: apples with fewer visible points are skipped (occluded).
        fuse: fuse this many frames (per-pixel median depth, as ``detect --fuse``) before
            cutting the clouds.
        noise_free_points: label the truth's noise-free visible points instead (a perfect
            depth sensor: what is left is what one view cannot see).
        groups: score this many consecutive groups of ``fuse`` frames; with more than one, how
            far each apple's pick moves between them is measured too (the scene is still).
        tool_diameter_mm, tool_length_mm: the tool whose path each pick keeps clear of the
            frame's other apples, as ``regions`` does (:class:`~apple_cli.regions.ToolCorridor`;
            the rim's diameter by default; a length of 0 checks nothing).

    Returns:
        ``{"tpr", "tnr", "balanced_accuracy", "radius_error_median", "valid_pick_rate",
        "valid_pick_rate_ci95", "full_clearance_share", "valid_pick_rate_full_clearance",
        "valid_pick_rate_relaxed", "pick_jitter_mm_median", "pick_jitter_mm_p90", "noise_mm_median",
        "apples", "points", "pick_margin_mm", ...}``; a rate with nothing to count is None (``tpr``
        without truth-suitable points, ``tnr`` without unsuitable ones, and then the balanced
        accuracy too); ``valid_pick_rate_ci95`` is the rate's 95 % Wilson interval
        (:func:`wilson_interval`; also for the rates split by :attr:`Pick.full_clearance`); the
        jitter is how far an apple's pick moves from one group to the next (None for one group);
        ``noise_mm_median`` is the median over apples of :attr:`Regions.noise_m` (``robust``;
        None for ``paper``), for comparing recordings' noise with these scenes'.
        ``corridor_blocked_share`` is the share of ``ok`` picks whose tool path still runs into
        another apple (every seat's did; None when nothing was checked). ``margins``,
        ``confidence`` and ``noise_floor`` say what was asked
        (:func:`~apple_cli.regions.margin_request`), ``confidence_median`` and
        ``noise_floor_median`` what the clouds used (``robust``; under ``auto`` each cloud's own).

    Raises:
        EvaluationError: a recording without truth or without enough frames, or whose truth
            was computed for another cup diameter than ``cup_diameter_mm``.
    """
    from apple_cli.detect.stage import fused_frames
    from apple_cli.recordings import open_recording

    clearance = pick_margin(cup_diameter_mm, pick_margin_mm)
    tot = {"tp": 0, "tn": 0, "fp": 0, "fn": 0}
    rerr, picks, jitter, noise, used, full, blocked = [], [], [], [], [], [], []
    tool_diameter_mm = cup_diameter_mm if tool_diameter_mm is None else tool_diameter_mm
    for rec_path in scenes:
        stop = frame_index + fuse * groups
        with open_recording(rec_path) as rec:  # first: a folder of recordings is named as such
            frames = list(rec.frames(start=frame_index, stop=stop))
        if len(frames) < fuse * groups:
            raise EvaluationError(f"{rec_path}: has no frames {frame_index} to {stop - 1}")
        truth = recording_truth(rec_path)
        _require_truth_cup(truth, rec_path, cup_diameter_mm)
        positions: dict[int, list] = {}
        for fused in fused_frames(frames, fuse):
            clouds = _scored_clouds(replace(fused.frame, depth=fused.depth, _registered=None), truth,
                                    noise_free_points)
            for k, pts in clouds.items():
                if len(pts) < min_points:
                    continue
                others = [q for j, q in clouds.items() if j != k]
                corridor = ToolCorridor(np.concatenate(others) if others else np.zeros((0, 3)), tool_diameter_mm,
                                        tool_length_mm)  # label_cloud checks nothing at a length of 0
                reg = label_cloud(pts, cup_curvature_mm, cup_diameter_mm, method=method, confidence=confidence,
                                  noise_floor=noise_floor, pick_margin_mm=clearance, corridor=corridor)
                s = score_apple(pts, reg, truth, k, cup_curvature_mm)
                for key in tot:
                    tot[key] += s[key]
                rerr += s["radius_err"]
                picks.append(s["pick_valid"])
                full.append(bool(reg.pick.full_clearance))
                if reg.noise_m is not None:
                    noise.append(reg.noise_m * 1000.0)
                if reg.confidence is not None:
                    used.append((reg.confidence, reg.noise_floor))
                if reg.pick.status == "ok":
                    positions.setdefault(k, []).append(reg.pick.position)
                    if reg.pick.corridor_clear is not None:
                        blocked.append(not reg.pick.corridor_clear)
        for ps in positions.values():  # each move from one group's pick to the next one's
            jitter += list(np.linalg.norm(np.diff(np.asarray(ps), axis=0), axis=1) * 1000.0)
    tpr, tnr = rate(tot["tp"], tot["tp"] + tot["fn"]), rate(tot["tn"], tot["tn"] + tot["fp"])
    return {"method": method, "tpr": tpr, "tnr": tnr,
            "balanced_accuracy": None if tpr is None or tnr is None else 0.5 * (tpr + tnr),
            "radius_error_median": float(np.median(rerr)) if rerr else None,
            "valid_pick_rate": float(np.mean(picks)) if picks else None,
            "valid_pick_rate_ci95": wilson_interval(int(np.sum(picks)), len(picks)) if picks else None,
            **_by_clearance(picks, full),
            "pick_jitter_mm_median": float(np.median(jitter)) if jitter else None,
            "pick_jitter_mm_p90": float(np.percentile(jitter, 90)) if jitter else None,
            "noise_mm_median": float(np.median(noise)) if noise else None,
            "corridor_blocked_share": float(np.mean(blocked)) if blocked else None,
            "apples": len(picks), "points": sum(tot.values()), "fuse": fuse, "groups": groups,
            "pick_margin_mm": clearance,
            **margin_request(method, confidence, noise_floor),
            "confidence_median": float(np.median([c for c, _ in used])) if used else None,
            "noise_floor_median": float(np.median([f for _, f in used])) if used else None,
            "noise_free_points": noise_free_points}


def _by_clearance(valid: list[bool], full: list[bool]) -> dict:
    """The share of picks that kept the whole pick margin, and the valid-pick rate of those
    (``full_clearance``) and of the rest (``relaxed``: the margin relaxed, or no pick)."""
    valid, full = np.asarray(valid, dtype=bool), np.asarray(full, dtype=bool)
    out = {"full_clearance_share": float(full.mean()) if len(full) else None}
    for name, sel in (("full_clearance", full), ("relaxed", ~full)):
        some = bool(sel.any())
        out[f"valid_pick_rate_{name}"] = float(valid[sel].mean()) if some else None
        out[f"valid_pick_rate_{name}_ci95"] = wilson_interval(int(valid[sel].sum()), int(sel.sum())) if some else None
    return out


def rate(hits: int, trials: int) -> float | None:
    """A rate that is None where there was nothing to count: a recall over no apples, or a
    true-negative rate over no unsuitable points, is undefined, not 0.

    Args:
        hits, trials: the counts.

    Returns:
        ``hits / trials``, or None for no trials.
    """
    return hits / trials if trials else None


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> list[float]:
    """The Wilson score interval (95 % by default) of a rate of ``successes`` in ``trials``:
    how far a valid-pick rate on some hundred apples may be from the rate it estimates.

    Args:
        successes, trials: the counts (``trials`` > 0).
        z: the normal quantile of the interval (1.96: 95 %).

    Returns:
        ``[low, high]``, within 0-1.
    """
    p, n = successes / trials, trials
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [float(centre - half), float(centre + half)]


def _scored_clouds(frame, truth: SceneTruth, noise_free_points: bool) -> dict[int, np.ndarray]:
    """Per apple, the truth-cut cloud of the frame, or the truth's own noise-free points."""
    if noise_free_points:
        return {k: truth.point[truth.apple == k].astype(np.float64) for k in range(len(truth.summary["apples"]))}
    return {k: pts for k, (pts, _) in oracle_clouds(frame, truth).items()}


MIN_VISIBLE_PX = 100  # truth apples hidden more than this are neither required nor false


def evaluate_detections(out: str | Path, iou_threshold: float = 0.5) -> dict:
    """Score a ``detect`` output folder against the synth truth of its recordings.

    Detections match truth boxes greedily by score at ``iou_threshold``. Truth apples with fewer
    than ``MIN_VISIBLE_PX`` visible pixels are not required, and a detection on one is not
    counted false.

    Args:
        out: the detect output folder.
        iou_threshold: the box IoU of a match, in (0, 1].

    Returns:
        ``recall, precision, mask_iou`` (median over matches), ``centroid_xy_error_mm``
        (median distance in x, y of a cloud's centroid from the apple's centre),
        ``table_share_max`` and ``clouds_over_5pct_table`` (cloud points whose colour pixel
        is background in truth), counts. Recall is None without truth apples to find, and
        precision None without detections.

    Raises:
        EvaluationError: no detections.csv / camera.json, a recording without truth, or an IoU
            threshold outside (0, 1].
    """
    import cv2

    from apple_cli.camera import Intrinsics
    from apple_cli.detect.stage import mask_frames, read_camera_recordings, read_detections
    from apple_cli.detect.yolo import box_iou
    from apple_cli.ply import read_ply

    import torch

    iou_threshold = require_number(iou_threshold, "the IoU threshold", EvaluationError, 0.0, above=True, maximum=1.0)
    out = Path(out)
    recordings = read_camera_recordings(out, EvaluationError)
    rows = read_detections(out, EvaluationError)
    n_truth = tp = fp = 0
    mask_ious, xy_err, table_share = [], [], []
    for name, cam in recordings.items():
        truth = recording_truth(cam["path"])
        labels, apples = truth.labels, truth.summary["apples"]
        required = np.array([a["box"] is not None and a["visible_pixels"] >= MIN_VISIBLE_PX for a in apples])
        tboxes = torch.tensor([a["box"] if a["box"] else [0, 0, 0, 0] for a in apples], dtype=torch.float64)
        intr = Intrinsics.from_dict(cam["color_intrinsics"]) if "color_intrinsics" in cam else None
        mine = [r for r in rows if r.get("recording", name) == name]
        # every processed frame has a mask file, also those without detections
        frames = sorted({r["frame"] for r in mine} | set(mask_frames(out, name)))
        for f in frames:
            dets = sorted((r for r in mine if r["frame"] == f), key=lambda r: -r["score"])
            pred_labels, _ = read_image(out / "masks" / f"{name}_f{f:06d}.png", cv2.IMREAD_UNCHANGED)
            n_truth += int(required.sum())
            taken = np.zeros(len(apples), bool)
            for r in dets:
                box = torch.tensor([[r[k] for k in ("x1", "y1", "x2", "y2")]], dtype=torch.float64)
                ious = box_iou(box, tboxes)[0].numpy() if len(apples) else np.zeros(0)
                ious[taken] = 0
                j = int(np.argmax(ious)) if len(ious) else -1
                if j < 0 or ious[j] < iou_threshold:
                    if j >= 0 and not required[j] and ious[j] >= iou_threshold / 2:
                        continue  # on a nearly hidden apple: neither right nor wrong
                    fp += 1
                    continue
                taken[j] = True
                if not required[j]:
                    continue
                tp += 1
                k = r["apple"]
                if pred_labels is not None:
                    pm, tm = pred_labels == k + 1, labels == j + 1
                    mask_ious.append((pm & tm).sum() / max((pm | tm).sum(), 1))
                if r["cloud"] and intr is not None:
                    pts = read_ply(out / r["cloud"]).points
                    c = np.asarray(apples[j]["centre"])
                    xy_err.append(float(np.linalg.norm(pts.mean(0)[:2] - c[:2])) * 1000.0)
                    uv = np.round(intr.project(pts)).astype(int)
                    inside = (uv[:, 0] >= 0) & (uv[:, 0] < labels.shape[1]) & (uv[:, 1] >= 0) & \
                        (uv[:, 1] < labels.shape[0])
                    bg = np.ones(len(pts), bool)
                    bg[inside] = labels[uv[inside, 1], uv[inside, 0]] == 0
                    table_share.append(float(bg.mean()))
    return {"recall": rate(tp, n_truth), "precision": rate(tp, tp + fp), "truth_apples": n_truth,
            "true_positives": tp, "false_positives": fp,
            "mask_iou_median": float(np.median(mask_ious)) if mask_ious else None,
            "centroid_xy_error_mm_median": float(np.median(xy_err)) if xy_err else None,
            "table_share_max": max(table_share) if table_share else None,
            "clouds_over_5pct_table": int(sum(s > 0.05 for s in table_share)), "clouds": len(table_share)}
