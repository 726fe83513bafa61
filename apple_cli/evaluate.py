"""Scoring against synth ground truth: suction labels and picks (``evaluate-regions``).

Clouds are cut from the recording with the truth masks (an oracle segmentation), so the score
measures region selection alone, not detection.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from apple_cli.camera import backproject
from apple_cli.errors import AppleSuctionError
from apple_cli.regions import Regions, label_cloud, label_from_curvature


class EvaluationError(AppleSuctionError):
    """Missing or inconsistent ground truth."""


@dataclass
class SceneTruth:
    """What ``synth`` wrote for one scene."""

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

    Raises:
        EvaluationError: a file is missing or unreadable.
    """
    import cv2

    d = Path(truth_dir)
    try:
        summary = json.loads((d / "truth.json").read_text())
        labels = cv2.imread(str(d / "masks.png"), cv2.IMREAD_UNCHANGED)
        z = np.load(d / "truth.npz", allow_pickle=False)
        arrays = {k: z[k] for k in ("pixel", "point", "apple", "radius", "normal", "color_depth")}
    except (OSError, KeyError, ValueError) as exc:
        raise EvaluationError(f"{d}: not a synth truth folder ({exc})") from exc
    if labels is None:
        raise EvaluationError(f"{d}/masks.png: cannot be read")
    return SceneTruth(summary, labels, **arrays)


def oracle_clouds(frame, truth: SceneTruth) -> dict[int, tuple[np.ndarray, tuple]]:
    """Per apple, the points of the frame's registered depth inside its truth mask, with their
    ``(v, u)`` colour pixels."""
    depth = frame.depth_in_color
    return {k: backproject(depth, frame.color_intrinsics, truth.labels == k + 1)
            for k in range(len(truth.summary["apples"]))}


def score_apple(points: np.ndarray, regions: Regions, truth: SceneTruth, apple: int, cup_curvature_mm: float) -> dict:
    """Label and pick scores of one apple cloud against truth.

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
    """``OUT/scene_0000.bag``, ``OUT/scene_0000/`` or its ``.mcap`` -> ``OUT/scene_0000.truth``."""
    rec_path = Path(rec_path)
    if rec_path.suffix == ".mcap" and rec_path.parent.name == rec_path.stem:
        rec_path = rec_path.parent
    name = rec_path.name[:-4] if rec_path.suffix == ".bag" else rec_path.name
    return rec_path.parent / f"{name}.truth"


def write_oracle_clouds(rec_path: Path, out: Path, frame_index: int = 0, min_points: int = 200) -> list[Path]:
    """Write ``OUT/<scene>_f<frame>_a<apple>.ply`` clouds cut with the truth masks (for
    ``regions`` when no detector has run)."""
    from apple_cli.ply import PointCloud, write_ply
    from apple_cli.recordings import open_recording

    truth = load_truth(scene_truth_dir(rec_path))
    with open_recording(rec_path) as rec:
        frame = next(iter(rec.frames(start=frame_index, stop=frame_index + 1)), None)
    if frame is None:
        raise EvaluationError(f"{rec_path}: has no frame {frame_index}")
    written = []
    for k, (pts, (v, u)) in oracle_clouds(frame, truth).items():
        if len(pts) < min_points:
            continue
        path = Path(out) / f"{truth.summary['scene']}_f{frame_index:06d}_a{k:02d}.ply"
        write_ply(path, PointCloud(pts, frame.color[v, u]))
        written.append(path)
    return written


def evaluate_regions(scenes: list[Path], method: str = "robust", cup_curvature_mm: float = 25.0,
                     cup_diameter_mm: float = 30.0, frame_index: int = 0, min_points: int = 200) -> dict:
    """Score ``label_cloud`` on synth recordings (first frame of each).

    Args:
        scenes: recordings written by ``synth`` (``.bag`` or rosbag2 folders); the truth folder
            is found beside each (``<name>.truth``).
        method, cup_curvature_mm, cup_diameter_mm: as :func:`label_cloud`.
        frame_index: which frame of each recording.
        min_points: apples with fewer visible points are skipped (occluded).

    Returns:
        ``{"tpr", "tnr", "balanced_accuracy", "radius_error_median", "valid_pick_rate",
        "apples", "points"}``.
    """
    from apple_cli.recordings import open_recording

    tot = {"tp": 0, "tn": 0, "fp": 0, "fn": 0}
    rerr, picks = [], []
    for rec_path in scenes:
        truth = load_truth(scene_truth_dir(rec_path))
        with open_recording(rec_path) as rec:
            frame = next((f for f in rec.frames(start=frame_index, stop=frame_index + 1)), None)
        if frame is None:
            raise EvaluationError(f"{rec_path}: has no frame {frame_index}")
        for k, (pts, _) in oracle_clouds(frame, truth).items():
            if len(pts) < min_points:
                continue
            reg = label_cloud(pts, cup_curvature_mm, cup_diameter_mm, method=method)
            s = score_apple(pts, reg, truth, k, cup_curvature_mm)
            for key in tot:
                tot[key] += s[key]
            rerr += s["radius_err"]
            picks.append(s["pick_valid"])
    tpr = tot["tp"] / max(tot["tp"] + tot["fn"], 1)
    tnr = tot["tn"] / max(tot["tn"] + tot["fp"], 1)
    return {"method": method, "tpr": tpr, "tnr": tnr, "balanced_accuracy": 0.5 * (tpr + tnr),
            "radius_error_median": float(np.median(rerr)) if rerr else None,
            "valid_pick_rate": float(np.mean(picks)) if picks else None,
            "apples": len(picks), "points": sum(tot.values())}
