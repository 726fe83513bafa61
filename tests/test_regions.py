"""Suction labels on analytic shapes, edge cases, PLY round trips and the CLI."""

import csv
import json
import re
import struct
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from apple_cli.cli import cli
from apple_cli.ply import PlyError, PointCloud, read_ply, write_ply
from apple_cli.regions import RegionsError, fit_local_spheres, label_cloud


def sphere_view(R, centre=(0.01, -0.02, 0.75), n=6000, sigma=0.0, seed=0, cap=0.3):
    """Points of a sphere facing the camera (at the origin)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n * 4, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] < -cap][:n]
    p = np.asarray(centre) + R * d
    if sigma:
        z = p[:, 2] + rng.normal(0, sigma, len(p))
        p = p / p[:, 2:3] * z[:, None]
    return p


@pytest.mark.parametrize("R", [0.020, 0.025, 0.040])
def test_paper_fit_exact_on_noise_free_spheres(R):
    reg = label_cloud(sphere_view(R), method="paper")
    assert np.nanmax(np.abs(reg.radius / R - 1)) < 1e-6


@pytest.mark.parametrize("method", ["paper", "robust"])
def test_labels_flip_at_cup_curvature(method):
    for R, expect in ((0.020, False), (0.040, True)):
        reg = label_cloud(sphere_view(R), cup_curvature_mm=25.0, method=method)
        assert reg.label.mean() == (1.0 if expect else 0.0)
    pts = sphere_view(0.025)
    assert label_cloud(pts, cup_curvature_mm=24.0, method="paper").label.all()
    assert not label_cloud(pts, cup_curvature_mm=26.0, method="paper").label.any()


def test_a_cup_whose_lip_cannot_reach_its_rim_is_refused(tmp_path):
    # the rim is a circle on the lip's sphere: R_vs >= D_s / 2 (a 30 mm rim needs 15 mm)
    pts = sphere_view(0.04)
    assert label_cloud(pts, cup_curvature_mm=15.0, cup_diameter_mm=30.0).label.all()
    for method in ("robust", "paper"):
        with pytest.raises(RegionsError, match="at least D_s / 2 [(]15 mm[)]"):
            label_cloud(pts, cup_curvature_mm=14.0, cup_diameter_mm=30.0, method=method)
    write_ply(tmp_path / "a.ply", PointCloud(pts))
    r = CliRunner().invoke(cli, ["regions", str(tmp_path / "a.ply"), "-o", str(tmp_path / "out"),
                                 "--cup-diameter-mm", "60"])
    assert r.exit_code == 2 and "a lip of curvature radius 25 mm cannot end in a 60 mm rim" in r.output
    assert not (tmp_path / "out").exists()


def test_robust_is_unbiased_under_d435_noise_where_paper_is_not():
    pts = sphere_view(0.035, sigma=0.0023, n=3000)
    robust = label_cloud(pts)
    paper = label_cloud(pts, method="paper")
    centre = np.linalg.norm(pts[:, :2] - pts[:, :2].mean(axis=0), axis=1) < 0.02
    assert np.nanmedian(robust.radius[centre]) == pytest.approx(0.035, rel=0.12)
    assert np.nanmedian(paper.radius[centre]) < 0.025  # the paper's fit collapses under noise
    assert robust.label[centre].mean() > 0.9 and paper.label[centre].mean() < 0.2


@pytest.mark.parametrize("centre_px, radius_px", [((470, 60), 40), ((600, 60), 30), ((450, 400), 40)])
def test_real_d435_walls_are_flat_for_robust_not_for_paper(centre_px, radius_px):
    """Real D435 depth (the librealsense fixture): discs of a whiteboard and office walls at
    0.58-0.96 m, seen 59-70 degrees off-axis. They are flat, so suitable; the paper's fit reads
    them as spheres of about the neighbourhood's radius, the weakness the paper's notes report."""
    from apple_cli.camera import backproject
    from apple_cli.recordings import open_recording
    from conftest import FIXTURE

    with open_recording(FIXTURE) as rec:
        frame = next(iter(rec.frames()))
    v, u = np.mgrid[0:480, 0:640]
    disc = (u - centre_px[0]) ** 2 + (v - centre_px[1]) ** 2 < radius_px ** 2
    pts, _ = backproject(frame.depth_in_color, frame.color_intrinsics, disc)
    centroid = pts.mean(axis=0)
    normal = np.linalg.svd(pts - centroid, full_matrices=False)[2][2]
    normal *= np.sign(normal @ centroid)  # into the wall
    assert np.std((pts - centroid) @ normal) < 0.0025  # a plane, to the depth noise
    robust, paper = label_cloud(pts), label_cloud(pts, method="paper")
    assert robust.label.mean() > 0.6 and np.nanmedian(np.abs(robust.radius)) > 0.1
    assert paper.label.mean() < 0.02 and np.nanmedian(paper.radius) < 0.02
    assert robust.pick.status == "ok" and robust.pick.approach @ normal > np.cos(np.radians(10))
    # the noise gauge reads the sub-millimetre noise across these oblique walls (0.59-0.78 mm)
    assert 0.45e-3 < robust.noise_m < 0.95e-3 and paper.noise_m is None
    # sub-millimetre noise: the default takes the quiet clouds' margins (a floor of 0.99-1.31 here),
    # and the walls stay flat and mostly suitable (0.63-0.73 of the points; 0.2.2's fixed margins:
    # 0.68-0.75, 0.2.16's floor of 0.7: 0.72-0.77)
    assert robust.confidence == 1.5 and 0.95 < robust.noise_floor < 1.35 and robust.label.mean() > 0.6
    assert label_cloud(pts, confidence=2.5).label.mean() > 0.6


@pytest.mark.parametrize("R", [0.022, 0.025, 0.030, 0.040])
def test_robust_curvature_facing_the_camera_is_unbiased_under_noise(R):
    # 2.3 mm of depth noise (the synth model at 0.75 m): the median curvature where the sphere
    # faces the camera stays within 3 % of 1/R (a tight 3D pre-selection read 5-9 % flat here)
    from apple_cli.regions import smoothed_curvature

    pts = sphere_view(R, sigma=0.0023, n=int(3000 * (R / 0.035) ** 2))
    k = smoothed_curvature(pts, 0.015)[0]
    centre = np.linalg.norm(pts[:, :2] - pts[:, :2].mean(axis=0), axis=1) < 0.6 * R
    assert np.nanmedian(k[centre]) * R == pytest.approx(1.0, abs=0.03)


def test_concave_dimple_is_unsuitable_for_robust_not_for_paper():
    # a flat-ish convex cap (R = 60 mm) with a concave dimple (a sphere of 30 mm seen from inside)
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.05, 0.05, size=(12000, 2))
    r2 = (xy ** 2).sum(axis=1)
    z = 0.7 + r2 / (2 * 0.06)
    rd = 0.022
    dimple = r2 < rd ** 2
    z[dimple] = 0.7 + rd ** 2 / (2 * 0.06) + rd ** 2 / (2 * 0.03) - r2[dimple] / (2 * 0.03)
    pts = np.column_stack([xy, z])
    robust = label_cloud(pts)
    paper = label_cloud(pts, method="paper")
    core = r2 < 0.005 ** 2
    assert not robust.label[core].any()
    assert robust.curvature[core].max() < 0
    assert paper.label[core].all()  # the paper's fit sees a large sphere and calls it suitable
    assert robust.pick.status == "ok"
    assert np.linalg.norm(robust.pick.position[:2]) > rd and robust.pick.margin_mm >= 10


def test_pick_says_when_its_margin_was_relaxed():
    # a flat disc: 25 mm across the centre leaves the whole 10 mm margin from the silhouette; on an
    # 8 mm disc no seat has it, so the margin is relaxed and the pick says so
    rng = np.random.default_rng(0)
    for rd, n, full in ((0.025, 4000, True), (0.008, 600, False)):
        xy = rng.uniform(-rd, rd, size=(2 * n, 2))
        xy = xy[(xy ** 2).sum(axis=1) < rd ** 2][:n]
        reg = label_cloud(np.column_stack([xy, np.full(len(xy), 0.7)]), alternatives=2)
        assert reg.label.all() and reg.pick.status == "ok" and reg.pick.full_clearance is full
        assert (reg.pick.margin_mm >= 10.0) is full and reg.pick.margin_mm <= rd * 1000
        assert all(a.full_clearance is (a.margin_mm >= 10.0) for a in reg.alternatives)
    assert label_cloud(np.zeros((5, 3)) + [0, 0, 0.7]).pick.full_clearance is None


def test_pick_margin_flag_sets_the_clearance_and_redoes_the_pick(tmp_path):
    # a flat disc 25 mm in radius: its centre keeps 20 mm from the silhouette, not 30
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.025, 0.025, size=(8000, 2))
    xy = xy[(xy ** 2).sum(axis=1) < 0.025 ** 2][:4000]
    write_ply(tmp_path / "in" / "disc.ply", PointCloud(np.column_stack([xy, np.full(len(xy), 0.7)])))
    pick_json = tmp_path / "out" / "disc.pick.json"
    args = ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "out")]
    for flag, required, full in (([], 10.0, True), (["--pick-margin-mm", "20"], 20.0, True),
                                 (["--pick-margin-mm", "30"], 30.0, False)):
        before = pick_json.stat().st_mtime_ns if pick_json.exists() else None
        r = CliRunner().invoke(cli, args + flag)
        assert r.exit_code == 0, r.output
        doc = json.loads(pick_json.read_text())
        assert pick_json.stat().st_mtime_ns != before   # another clearance redoes the pick
        assert doc["clearance_required_mm"] == required and doc["full_clearance"] is full
        assert (doc["margin_mm"] >= required) is full and doc["status"] == "ok"
        time.sleep(0.01)
        mtime = pick_json.stat().st_mtime_ns
        assert CliRunner().invoke(cli, args + flag).exit_code == 0
        assert pick_json.stat().st_mtime_ns == mtime    # the same one reuses it
    assert label_cloud(np.column_stack([xy, np.full(len(xy), 0.7)]), pick_margin_mm=20).pick_margin_mm == 20
    with pytest.raises(RegionsError, match="pick margin"):
        label_cloud(np.column_stack([xy, np.full(len(xy), 0.7)]), pick_margin_mm=float("nan"))


def test_relaxed_margin_stops_at_the_first_half_under_2_mm():
    # a suitable strip across a 60 mm plate facing the camera: the margin of 10 mm is halved to
    # 5, 2.5 and at last 1.25 mm, so a strip whose centre line is 1.75 mm from the nearest
    # unsuitable point still gets a pick and one 1.0 mm from it gets none (grid of 0.25 mm)
    from apple_cli.regions import choose_pick

    g = np.arange(-30.0, 30.25, 0.25) * 1e-3
    x, y = np.meshgrid(g, g)
    pts = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 0.7)])
    normal = np.tile([0.0, 0.0, -1.0], (len(pts), 1))
    radius = np.full(len(pts), np.inf)
    for half_width_mm, status in ((1.5, "ok"), (0.75, "no-suitable-region")):
        label = np.abs(pts[:, 0]) < half_width_mm * 1e-3 + 1e-9
        pick = choose_pick(pts, label, normal, radius, 0.010)
        assert pick.status == status
        if status == "ok":
            assert pick.margin_mm == pytest.approx(1.75) and pick.full_clearance is False


def test_pick_keeps_margin_from_unsuitable_points():
    pts = sphere_view(0.04, n=8000)
    reg = label_cloud(pts, pick_margin_mm=10)
    assert reg.pick.status == "ok"
    bad = ~reg.label
    if bad.any():
        assert np.min(np.linalg.norm(pts[bad] - reg.pick.position, axis=1)) >= 0.0099
    # approach points into the sphere, along the normal, and roughly away from the camera
    to_centre = np.array([0.01, -0.02, 0.75]) - reg.pick.position
    assert np.degrees(np.arccos(reg.pick.approach @ to_centre / np.linalg.norm(to_centre))) < 5
    assert reg.pick.facing_deg < 15


def points_in_tool_path(pick, obstacles, diameter_mm=30.0, length_mm=100.0):
    """How many ``obstacles`` lie in the cylinder a tool of that size sweeps back from the
    pick along its approach (a brute-force reference for the k-d tree check)."""
    d = np.asarray(pick.position) - obstacles
    along = d @ pick.approach
    across = np.linalg.norm(d - along[:, None] * pick.approach, axis=1)
    return int(((along >= 0) & (along <= length_mm / 1000) & (across < diameter_mm / 2000)).sum())


def test_the_pick_keeps_the_tool_path_clear_of_other_apples(tmp_path):
    """The best seat faces the camera, but an apple hangs 50 mm above it (a neighbour on a
    higher tray, a branch): the cup would have driven into it. The pick takes a seat whose
    path is clear; with no clear seat at all it keeps the best one and says so."""
    from apple_cli.regions import ToolCorridor

    apple = sphere_view(0.04, centre=(0.0, 0.0, 0.75), n=5000)
    above = sphere_view(0.02, centre=(0.0, 0.0, 0.66), n=1500)
    alone = label_cloud(apple)
    assert alone.pick.corridor_clear is None and alone.pick.facing_deg < 3
    assert points_in_tool_path(alone.pick, above) > 100
    reg = label_cloud(apple, corridor=ToolCorridor(above, 30.0), alternatives=2)
    for pick in [reg.pick] + reg.alternatives:
        assert pick.status == "ok" and pick.corridor_clear is True and pick.full_clearance
        assert points_in_tool_path(pick, above) == 0 and reg.label[pick.index]
    assert 10 < reg.pick.facing_deg < 40  # the nearest clear side, still facing the camera
    assert np.array_equal(reg.label, alone.label)  # the labels do not depend on the obstacles
    # a wider tool needs a seat further round
    wide = label_cloud(apple, corridor=ToolCorridor(above, 60.0))
    assert wide.pick.corridor_clear is True and points_in_tool_path(wide.pick, above, 60.0) == 0
    assert wide.pick.facing_deg > reg.pick.facing_deg
    # nothing in reach, or a length of 0: the same pick as alone (checked, or not at all)
    far = label_cloud(apple, corridor=ToolCorridor(above + [0.5, 0, 0], 30.0))
    assert far.pick.corridor_clear is True and np.array_equal(far.pick.position, alone.pick.position)
    off = label_cloud(apple, corridor=ToolCorridor(above, 30.0, length_mm=0.0))
    assert off.pick.corridor_clear is None and np.array_equal(off.pick.position, alone.pick.position)
    # a plate across the whole view blocks every path: the best seat, flagged
    u, v = np.meshgrid(np.linspace(-0.2, 0.2, 81), np.linspace(-0.2, 0.2, 81))
    plate = np.column_stack([u.ravel(), v.ravel(), np.full(u.size, 0.69)])
    plate[:5] = np.nan  # non-finite obstacle rows are ignored
    shut = label_cloud(apple, corridor=ToolCorridor(plate, 30.0))
    assert shut.pick.status == "ok" and shut.pick.corridor_clear is False
    assert np.array_equal(shut.pick.position, alone.pick.position)
    for bad, match in (((np.zeros((3, 2)), 30.0, 100.0), r"obstacles must be an \(M, 3\) array"),
                       ((["a", "b", "c"], 30.0, 100.0), "obstacles must be an"),
                       ((above, 0.0, 100.0), r"tool diameter \(mm\) must be > 0"),
                       ((above, 30.0, -1.0), r"tool length \(mm\) must be >= 0"),
                       ((above, 30.0, float("nan")), "tool length")):
        with pytest.raises(RegionsError, match=match):
            label_cloud(apple, corridor=ToolCorridor(*bad))


def test_regions_keeps_each_pick_clear_of_the_other_clouds_of_its_frame(tmp_path):
    """``regions`` on detect's clouds: those of one recording and frame are each other's
    obstacles; another frame's, or a cloud without a source, are not."""
    from apple_cli.ply import cloud_source

    apple = sphere_view(0.04, centre=(0.0, 0.0, 0.75), n=5000)
    above = sphere_view(0.02, centre=(0.0, 0.0, 0.66), n=1500)
    clouds = tmp_path / "det" / "clouds"
    write_ply(clouds / "rec_f000000_a00.ply", PointCloud(apple, source=cloud_source("rec", 0, 0, 10)))
    write_ply(clouds / "rec_f000000_a01.ply", PointCloud(above, source=cloud_source("rec", 0, 1, 10)))
    write_ply(clouds / "rec_f000001_a00.ply", PointCloud(apple, source=cloud_source("rec", 1, 0, 20)))
    write_ply(clouds / "loose.ply", PointCloud(apple))  # no source: nothing known around it
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    rows = {r["cloud"]: r for r in csv.DictReader(open(out / "regions.csv"))}
    assert {c: (r["status"], r["corridor_clear"]) for c, r in rows.items()} == {
        "loose.ply": ("ok", ""), "rec_f000000_a00.ply": ("ok", "1"),
        "rec_f000000_a01.ply": ("no-suitable-region", ""),  # R = 20 mm: too curved for the lip
        "rec_f000001_a00.ply": ("ok", "")}
    doc = json.loads((out / "rec_f000000_a00.pick.json").read_text())
    assert doc["corridor"] == {"tool_diameter_mm": 30.0, "tool_length_mm": 100.0,
                               "obstacle_clouds": ["rec_f000000_a01.ply"]}
    moved, alone = (json.loads((out / f"{n}.pick.json").read_text()) for n in ("rec_f000000_a00", "rec_f000001_a00"))
    assert moved["facing_deg"] > 10 > alone["facing_deg"] and moved["corridor_clear"] is True
    assert "corridor" not in alone and alone["corridor_clear"] is None
    # the neighbour moves out of the way: the cached pick is made again, without the detour
    write_ply(clouds / "rec_f000000_a01.ply", PointCloud(above + [0.3, 0, 0], source=cloud_source("rec", 0, 1, 10)))
    assert CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(out)]).exit_code == 0
    again = json.loads((out / "rec_f000000_a00.pick.json").read_text())
    assert again["position"] == alone["position"] and again["corridor_clear"] is True
    # a wider tool (a new setting redoes it), and no check at all
    write_ply(clouds / "rec_f000000_a01.ply", PointCloud(above, source=cloud_source("rec", 0, 1, 10)))
    assert CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(out),
                                    "--tool-diameter-mm", "60"]).exit_code == 0
    wide = json.loads((out / "rec_f000000_a00.pick.json").read_text())
    assert wide["corridor"]["tool_diameter_mm"] == 60.0 and wide["facing_deg"] > moved["facing_deg"]
    assert CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(out),
                                    "--tool-length-mm", "0"]).exit_code == 0
    off = json.loads((out / "rec_f000000_a00.pick.json").read_text())
    assert "corridor" not in off and off["corridor_clear"] is None and off["position"] == alone["position"]
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(out), "--tool-diameter-mm", "0"])
    assert res.exit_code == 2 and "--tool-diameter-mm" in res.output
    # a neighbour that cannot be read fails on its own; the others are labelled around the rest
    (clouds / "rec_f000000_a01.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\n")
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(tmp_path / "out2")])
    assert res.exit_code == 1 and "rec_f000000_a01.ply" in res.output.splitlines()[-1]
    doc = json.loads((tmp_path / "out2" / "rec_f000000_a00.pick.json").read_text())
    assert "corridor" not in doc and doc["corridor_clear"] is None
    # a spoilt record of the check is not taken from the cache
    doc["corridor_clear"] = "yes"
    (tmp_path / "out2" / "rec_f000000_a00.pick.json").write_text(json.dumps(doc))
    assert CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(tmp_path / "out2")]).exit_code == 1
    assert json.loads((tmp_path / "out2" / "rec_f000000_a00.pick.json").read_text())["corridor_clear"] is None
    # a tool too wide for any clear path: the pick stays, flagged, and report counts it
    write_ply(clouds / "rec_f000000_a01.ply", PointCloud(above, source=cloud_source("rec", 0, 1, 10)))
    shut = tmp_path / "shut"
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(shut), "--tool-diameter-mm", "200"])
    assert res.exit_code == 0, res.output
    doc = json.loads((shut / "rec_f000000_a00.pick.json").read_text())
    assert doc["status"] == "ok" and doc["corridor_clear"] is False and doc["position"] == alone["position"]
    res = CliRunner().invoke(cli, ["report", str(shut), "-o", str(tmp_path / "report"), "--no-figures"])
    assert res.exit_code == 0, res.output
    # a regions folder alone: a row for the recording its clouds name, and the folder's for the loose cloud
    rows = {r["recording"]: r for r in csv.DictReader(open(tmp_path / "report" / "summary.csv"))}
    assert {name: (r["picks_ok"], r["picks_corridor_blocked"]) for name, r in rows.items()} == {
        "rec (regions only)": ("2", "1"), f"{shut} (regions only)": ("1", "0")}, rows


def test_alternative_picks_are_other_seats_with_the_same_margin(tmp_path):
    from apple_cli.camera import quaternion_to_rotation

    # a noisy sphere: every seat keeps the clearance the best pick needs
    pts = sphere_view(0.04, n=8000, sigma=0.0008, seed=4)
    reg = label_cloud(pts, alternatives=4)
    alone = label_cloud(pts)
    assert reg.pick.status == "ok" and np.array_equal(reg.pick.position, alone.pick.position)
    picks = [reg.pick] + reg.alternatives
    assert len(reg.alternatives) == 4 and all(a.status == "ok" for a in reg.alternatives)
    bad = ~reg.label
    for k, a in enumerate(picks):
        assert reg.label[a.index] and a.margin_mm >= 10.0 - 1e-9  # the best pick's need: D_s / 3
        if bad.any():
            assert np.min(np.linalg.norm(pts[bad] - pts[a.index], axis=1)) * 1000 >= a.margin_mm - 1e-6
        for b in picks[:k]:  # another seat: a cup radius from every pick before it
            assert np.linalg.norm(pts[a.index] - pts[b.index]) >= 0.015
        to_centre = np.array([0.01, -0.02, 0.75]) - a.position
        assert np.degrees(np.arccos(a.approach @ to_centre / np.linalg.norm(to_centre))) < 5
        assert np.allclose(quaternion_to_rotation(a.orientation_xyzw)[:, 2], a.approach, atol=1e-9)
    # best first: the score (facing, then clearance) does not rise along the list
    facing = [a.facing_deg for a in picks]
    assert facing[0] == min(facing)
    with pytest.raises(RegionsError, match="alternatives must be >= 0"):
        label_cloud(pts, alternatives=-1)
    # the CLI: pick.json lists them (with the base frame when asked); a run without them redoes the file
    write_ply(tmp_path / "in" / "apple.ply", PointCloud(pts))
    base = tmp_path / "base.json"
    base.write_text(json.dumps([[1, 0, 0, 0.5], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]]))
    args = ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "out"), "--camera-to-base", str(base)]
    assert CliRunner().invoke(cli, args + ["--alternatives", "2"]).exit_code == 0
    doc = json.loads((tmp_path / "out" / "apple.pick.json").read_text())
    assert doc["alternatives_asked"] == 2 and len(doc["alternatives"]) == 2
    first = doc["alternatives"][0]
    assert first["position"] == pytest.approx(list(reg.alternatives[0].position), abs=1e-5)
    assert first["base"]["position"][0] == pytest.approx(0.5 + first["position"][0])
    assert first["base"]["approach"][2] == pytest.approx(-first["approach"][2])
    assert CliRunner().invoke(cli, args).exit_code == 0
    doc = json.loads((tmp_path / "out" / "apple.pick.json").read_text())
    assert "alternatives" not in doc and doc["camera_to_base"][0] == [1, 0, 0, 0.5]
    # a corrected hand-eye calibration redoes the base poses, though the cloud is unchanged
    base.write_text(json.dumps([[1, 0, 0, 0.25], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]]))
    assert CliRunner().invoke(cli, args).exit_code == 0
    doc = json.loads((tmp_path / "out" / "apple.pick.json").read_text())
    assert doc["base"]["position"][0] == pytest.approx(0.25 + doc["position"][0])


def test_orientation_z_axis_is_approach():
    from apple_cli.camera import quaternion_to_rotation

    reg = label_cloud(sphere_view(0.04))
    R = quaternion_to_rotation(reg.pick.orientation_xyzw)
    assert np.allclose(R[:, 2], reg.pick.approach, atol=1e-9)


@pytest.mark.parametrize("n", [0, 1, 5, 10])
def test_tiny_clouds_have_a_status(n):
    reg = label_cloud(sphere_view(0.04)[:n])
    assert reg.pick.status == "too-few-points" and len(reg.label) == n and not reg.label.any()



def test_an_empty_array_of_any_shape_is_no_points_and_a_wrong_shape_is_named():
    # np.array([]) is what a node's empty detection often gives: no points, not a shape error
    for empty in (np.array([]), [], np.zeros((0, 3))):
        reg = label_cloud(empty)
        assert reg.pick.status == "too-few-points" and reg.radius.shape == (0,) and reg.label.shape == (0,)
    for bad in (np.zeros((5, 2)), np.array([0.0, 0.0, 1.0])):
        said = f"points must be an (N, 3) array, got shape {bad.shape}"
        with pytest.raises(RegionsError, match=f"^{re.escape(said)}$"):
            label_cloud(bad)
    with pytest.raises(RegionsError, match=r"^unknown method 'fancy' \(choose from robust, paper\)$"):
        label_cloud(sphere_view(0.04), method="fancy")


def test_nan_and_duplicate_points():
    pts = sphere_view(0.04, n=3000)
    pts = np.vstack([pts, pts[:200], np.full((5, 3), np.nan)])
    reg = label_cloud(pts)
    assert len(reg.label) == len(pts)
    assert np.isnan(reg.radius[-5:]).all() and not reg.label[-5:].any()
    assert reg.label[:3000].mean() > 0.95


@pytest.mark.parametrize("points", [np.array([["a", "b", "c"]] * 20), np.ones((20, 3), complex) * 0.7,
                                    [[0.0, 0.0, 0.7], [0.0, 0.7]]], ids=["strings", "complex", "ragged"])
def test_points_that_are_not_real_numbers_are_refused(points):
    # a ROS node hands over whatever it has: numpy's ValueError, or a ComplexWarning while the
    # imaginary parts were dropped, before
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(RegionsError, match=r"points must be an \(N, 3\) array of real numbers"):
            label_cloud(points)


def test_a_cloud_behind_the_camera_is_refused_with_a_hint(tmp_path):
    # a cloud in a robot's base frame (z up, the table below the origin) put every point out of
    # the picks' reach, and regions wrote "too-few-points" with all 3,000 points labelled suitable
    pts = sphere_view(0.04, n=3000) * [1.0, 1.0, -1.0]
    with pytest.raises(RegionsError, match=r"median -0\.\d+ m along the camera's z axis.*optical frame"):
        label_cloud(pts)
    write_ply(tmp_path / "base.ply", PointCloud(pts))
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "base.ply"), "-o", str(tmp_path / "out")])
    assert res.exit_code == 1 and res.output.startswith(f"Error: {tmp_path / 'base.ply'}: points lie a median")
    assert len(res.output.strip().splitlines()) == 1 and not (tmp_path / "out").exists()
    # Open3D's tutorials turn every cloud for display (y up, z backward): said as such
    with pytest.raises(RegionsError, match=r"not in front of it \(they lie around -z, as in a cloud turned for "
                                           r"display, y up and z backward, with Open3D's transform "
                                           r"diag\(1, -1, -1, 1\): turn it back\)"):
        label_cloud(sphere_view(0.04, n=3000) * [1.0, -1.0, -1.0])
    # the apple in realsense-ros's camera_link, 0.2 m below the camera: 75 deg from -z, no such view
    with pytest.raises(RegionsError, match=r"not in front of it: coordinates"):
        pts = sphere_view(0.04, n=3000)
        label_cloud(np.stack([pts[:, 2], -pts[:, 0], -pts[:, 1] - 0.2], axis=1))


def test_a_cloud_outside_any_cameras_view_is_refused(tmp_path):
    # the same apple in a base frame with z up and the camera 0.8 m above the table (x = 0.5 m):
    # it lies in front of the origin, 81 deg off the z axis, and regions picked it facing the
    # base's origin, without a word
    pts = sphere_view(0.04, n=3000)
    base = np.stack([pts[:, 0] + 0.5, -pts[:, 1], 0.8 - pts[:, 2]], axis=1)
    with pytest.raises(RegionsError, match=r"median 8\d deg off the camera's z axis, outside any depth camera's "
                                           r"field of view .* \(is it in a robot's base frame\?\); realsense-ros's "
                                           r"camera_\*_optical_frame is that frame, its camera_link \(x forward, z up\) "
                                           r"is not$"):
        label_cloud(base)
    # the apple moved by tf into realsense-ros's camera_link (x forward, y left, z up), 0.2 m
    # above the camera or below it: both checks name the optical frame
    link = np.stack([pts[:, 2], -pts[:, 0], -pts[:, 1]], axis=1)
    for offset, said in ((0.2, r"median 7\d deg off"), (-0.2, r"median -0\.\d+ m along")):
        with pytest.raises(RegionsError, match=said + r".*its camera_link \(x forward, z up\) is not$"):
            label_cloud(link + [0.0, 0.0, offset])
    # the corner of a D435's depth view (48 deg off the axis) is still a camera's
    corner = sphere_view(0.04, centre=(0.6 * np.tan(np.radians(43.5)), 0.6 * np.tan(np.radians(29.0)), 0.6), n=3000)
    assert 47 < np.degrees(np.arctan2(np.hypot(*corner[:, :2].mean(0)), corner[:, 2].mean())) < 49
    assert label_cloud(corner).pick.status == "ok"


def test_a_cloud_of_more_than_one_view_is_labelled_with_a_warning(tmp_path):
    """A model all round (fused from several views, or a mesh such as Open3D writes) holds the
    side the camera cannot see, which reads concave from the camera: its labels there were 0
    without a word (an R = 40 mm sphere read -40 mm on its far half)."""
    import open3d as o3d

    whole = sphere_view(0.04, n=20000, cap=-1.0)  # every direction: the near and the far half
    reg = label_cloud(whole)
    far = whole[:, 2] > 0.76  # beyond the silhouette's band, 10 mm behind the centre
    assert np.nanmedian(reg.radius[far]) == pytest.approx(-0.04, rel=0.05) and not reg.label[far].any()
    assert len(reg.warnings) == 1 and re.fullmatch(
        r"[2-5]\d% of the points lie 30 mm or more behind others on their line of sight: not one view from the "
        r"camera at the origin \(a model fused from several views, or a mesh\?\); the labels read each surface as "
        r"the camera would see it, so the side facing away reads concave and unsuitable", reg.warnings[0])
    # one view, its silhouette and D435 noise included, is none: one point per line of sight
    for view in (sphere_view(0.05, n=6000, cap=0.0), sphere_view(0.04, n=6000, sigma=0.0013, cap=0.0)):
        assert label_cloud(view).warnings == []
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=0.04, resolution=40).translate([0.0, 0.0, 0.7])
    o3d.io.write_triangle_mesh(str(tmp_path / "mesh.ply"), mesh)  # with its faces, which the reader skips
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "mesh.ply"), "-o", str(tmp_path / "out")])
    assert res.exit_code == 0 and re.fullmatch(r"Warning: mesh\.ply: \d+% of the points lie 30 mm .*unsuitable\n",
                                               res.stderr), res.output


def test_a_cloud_wider_than_an_apple_is_labelled_with_a_warning(tmp_path):
    """A whole scene (the real D435 fixture's office, as the RealSense Viewer exports one) got a
    full-clearance pick on a wall without a word; it is still labelled, with a warning."""
    from apple_cli.camera import backproject
    from apple_cli.recordings import open_recording
    from conftest import FIXTURE

    assert label_cloud(sphere_view(0.045, n=3000)).warnings == []  # a 90 mm apple
    pair = np.concatenate([sphere_view(0.04, n=2000), sphere_view(0.04, centre=(0.31, -0.02, 0.75), n=2000)])
    said = label_cloud(pair).warnings
    assert len(said) == 1 and re.match(r"the cloud spans 3[5-9]\d mm, wider than any apple [(]200 mm", said[0])
    with open_recording(FIXTURE) as rec:
        frame = next(rec.frames())
    office, _ = backproject(frame.depth, frame.depth_intrinsics)
    write_ply(tmp_path / "office.ply", PointCloud(office[::25]))
    out = tmp_path / "out"
    for _ in range(2):  # the second run reuses the pick and says it again
        res = CliRunner().invoke(cli, ["regions", str(tmp_path / "office.ply"), "-o", str(out)])
        assert res.exit_code == 0 and "1 cloud(s), 1 with a pick" in res.stdout, res.output
        assert re.fullmatch(r"Warning: office\.ply: the cloud spans 1\d{3} mm, wider than any apple .*cuts them[)]\n",
                            res.stderr), res.stderr
    doc = json.loads((out / "office.pick.json").read_text())
    assert doc["status"] == "ok" and len(doc["warnings"]) == 1
    res = CliRunner().invoke(cli, ["report", str(out), "-o", str(tmp_path / "report")])
    assert res.exit_code == 0, res.output
    assert f"Warnings ({out}):\n- office.ply: {doc['warnings'][0]}" in (tmp_path / "report" / "summary.md").read_text()
    assert (out / "regions.csv").read_text().splitlines()[0].endswith(",base_frame,corridor_clear,track")  # no column for the warnings
    doc["warnings"] = "wide"  # a spoilt record of it: the cache is made again
    (out / "office.pick.json").write_text(json.dumps(doc))
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "office.ply"), "-o", str(out)])
    assert res.exit_code == 0 and "Warning: office.ply: the cloud spans" in res.stderr
    assert isinstance(json.loads((out / "office.pick.json").read_text())["warnings"], list)


@pytest.mark.parametrize("scale", [100.0, 1000.0])
def test_a_cloud_not_in_metres_is_refused_with_a_hint(tmp_path, scale):
    # centimetres or millimetres put every point beyond any camera's range; without the check
    # all of them were dropped as corrupt and the cloud reported as having too few points
    pts = sphere_view(0.04, n=3000)
    with pytest.raises(RegionsError, match=r"median \d+(\.\d+)? m from the camera.*millimetres"):
        label_cloud(pts * scale)
    # a few corrupt coordinates among metres are dropped, not taken for a unit
    odd = pts.copy()
    odd[:10] = 1e6
    odd[5:10] = 1e300  # whose squares overflow: dropped as quietly (a RuntimeWarning before)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        reg = label_cloud(odd)
    assert np.isnan(reg.radius[:10]).all() and reg.label[10:].mean() > 0.95
    # and so by the regions stage: its centroid and centre, the PLY it writes (double where float
    # would overflow) and info (a LinAlgError from the centre's sphere fit at 1.2e308 before)
    odd[9] = 1.2e308
    write_ply(tmp_path / "odd" / "odd.ply", PointCloud(odd), point_dtype="f8")
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "odd" / "odd.ply"), "-o", str(tmp_path / "odd_out")])
    assert res.exit_code == 0 and "Warning" not in res.output, res.output
    doc = json.loads((tmp_path / "odd_out" / "odd.pick.json").read_text())
    assert np.allclose(doc["centroid"], np.median(pts[10:], axis=0))
    from apple_cli.clouds import fit_sphere

    assert np.allclose(doc["centre"], fit_sphere(pts[10:])[0])
    assert np.array_equal(read_ply(tmp_path / "odd_out" / "odd.regions.ply").points, odd)
    res = CliRunner().invoke(cli, ["info", str(tmp_path / "odd_out" / "odd.regions.ply")])
    assert f"{len(odd)} with finite coordinates (10 of them 100 m or more away: corrupt, left out)" in res.output
    assert "median range 0.7" in res.output
    # in a batch the other clouds are still written, and the bad one is named
    write_ply(tmp_path / "in" / "apple.ply", PointCloud(pts))
    write_ply(tmp_path / "in" / "apple_mm.ply", PointCloud(pts * scale))
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "out")])
    assert res.exit_code == 1
    last = res.output.splitlines()[-1]
    assert last.startswith("Error: 1 of 2 input(s) failed: ") and "apple_mm.ply: points lie a median" in last
    assert (tmp_path / "out" / "apple.pick.json").is_file()
    assert not list((tmp_path / "out").glob("apple_mm*"))


@pytest.mark.parametrize("shape", ["line", "one point repeated", "a line seen obliquely"])
def test_points_that_span_no_surface_are_not_fitted(shape):
    import warnings

    from apple_cli.regions import fit_patch

    t = np.linspace(-0.02, 0.02, 300)
    pts = {"line": np.column_stack([t, np.zeros_like(t), np.full_like(t, 0.7)]),
           "one point repeated": np.repeat([[0.0, 0.0, 0.7]], 50, axis=0),
           "a line seen obliquely": np.column_stack([t, 0.5 * t, 0.7 + t])}[shape]
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # no RuntimeWarning from the degenerate frames either
        reg = label_cloud(pts)
        direct = fit_patch(pts, pts[len(pts) // 2], 0.015)
    assert np.isnan(reg.radius).all() and not reg.label.any() and reg.pick.status == "no-suitable-region"
    assert np.isnan(direct[0]) and np.isnan(direct[1]).all()


def test_fit_spheres_hyper_exact():
    pts = sphere_view(0.03)
    f = fit_local_spheres(pts, 0.015, "hyper")
    assert np.nanmax(np.abs(f.radius / 0.03 - 1)) < 1e-6


def test_ply_round_trip_custom_properties(tmp_path):
    pts = np.random.default_rng(0).normal(size=(50, 3))
    cols = np.arange(150, dtype=np.uint8).reshape(50, 3)
    extra = {"radius": np.linspace(0, 1, 50).astype(np.float32), "label": (np.arange(50) % 2).astype(np.uint8)}
    write_ply(tmp_path / "a.ply", PointCloud(pts, cols, extra), point_dtype="f8")
    back = read_ply(tmp_path / "a.ply")
    assert np.array_equal(back.points, pts) and np.array_equal(back.colors, cols)
    assert np.array_equal(back.extra["radius"], extra["radius"]) and np.array_equal(back.extra["label"], extra["label"])


def test_ply_source_comment_round_trip_and_damage(tmp_path):
    # the source rides in one ASCII header comment: a name with spaces, a newline or an accent
    # comes back as it went in, other readers skip it, and a damaged one is refused by name
    import open3d as o3d

    source = {"recording": "run 7\nbelt \u00e9", "frame": 12, "apple": 3, "stamp_ns": 1_700_000_000_123_456_789}
    pts = np.random.default_rng(1).normal(size=(20, 3))
    write_ply(tmp_path / "s.ply", PointCloud(pts, source=source))
    raw = (tmp_path / "s.ply").read_bytes()
    header = raw[:raw.index(b"end_header")]
    assert header.isascii() and header.count(b"\n") == 8  # ply, format, 2 comments, element, x y z
    back = read_ply(tmp_path / "s.ply")
    assert back.source == source and np.allclose(back.points, pts, atol=1e-6)
    assert len(o3d.io.read_point_cloud(str(tmp_path / "s.ply")).points) == 20
    write_ply(tmp_path / "plain.ply", PointCloud(pts))
    assert read_ply(tmp_path / "plain.ply").source is None
    for bad, why in (('{"recording": "a", "frame": -1, "apple": 0, "stamp_ns": 5}', "frame must not be negative"),
                     ('{"recording": "a", "frame": 0, "apple": 0}', "must hold exactly"),
                     ('{"recording": 7, "frame": 0, "apple": 0, "stamp_ns": 5}', "recording must be a string"),
                     ('{"recording": "a", "frame": 0.5, "apple": 0, "stamp_ns": 5}', "frame must be an integer"),
                     ('{"recording": "a", "frame', "not a JSON object")):
        (tmp_path / "bad.ply").write_bytes(raw.replace(raw[raw.index(b"{"):raw.index(b"\nelement")], bad.encode()))
        with pytest.raises(PlyError, match=why):
            read_ply(tmp_path / "bad.ply")
    with pytest.raises(PlyError, match="apple must be an integer"):
        write_ply(tmp_path / "w.ply", PointCloud(pts, source={**source, "apple": "3"}))
    assert not (tmp_path / "w.ply").exists()


def test_ply_ascii_and_bad_files(tmp_path):
    (tmp_path / "a.ply").write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                                    "property float z\nend_header\n0 0 1\n1 2 3\n")
    assert read_ply(tmp_path / "a.ply").points.tolist() == [[0, 0, 1], [1, 2, 3]]
    (tmp_path / "big.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\n"
                                       b"property float x\nproperty float y\nproperty float z\nend_header\n" + bytes(24))
    with pytest.raises(PlyError, match="truncated"):
        read_ply(tmp_path / "big.ply")
    (tmp_path / "nan.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                                      "property float z\nend_header\nnan 0 1\n")
    with pytest.raises(PlyError, match="NaN"):
        read_ply(tmp_path / "nan.ply")
    (tmp_path / "junk.ply").write_bytes(b"hello")
    with pytest.raises(PlyError, match="not a PLY"):
        read_ply(tmp_path / "junk.ply")


_PLY_XYZ = "property float x\nproperty float y\nproperty float z\n"


@pytest.mark.parametrize("header,body,said", [
    ("format ascii 1.0\nelement vertex 1\n" + _PLY_XYZ + "end_header", "", "header ends without a newline"),
    ("format ascii 1.0\nelement vertex many\n" + _PLY_XYZ, "0 0 1\n", "bad element count 'many'"),
    ("format ascii 1.0\nelement vertex -3\n" + _PLY_XYZ, "", "negative element count -3"),
    ("format ascii 1.0\nelement face 1\nproperty list uchar quux vertex_indices\nelement vertex 1\n" + _PLY_XYZ,
     "3 0 0 0\n0 0 1\n", "unknown list property type in 'property list uchar quux vertex_indices'"),
    ("format ascii 1.0\nelement vertex 1\n" + _PLY_XYZ + "weird line\n", "0 0 1\n",
     "unexpected header line 'weird line'"),
    ("format binary_middle_endian 1.0\nelement vertex 1\n" + _PLY_XYZ, "", "unknown PLY format 'binary_middle_endian'"),
    ("format ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n", "0 0\n",
     "vertex element lacks x, y, z"),
    ("format binary_little_endian 1.0\nelement vertex 1\n" + _PLY_XYZ + "property list uchar int idx\n", "\0" * 13,
     "list properties in vertices are not supported"),
    ("format ascii 1.0\nelement vertex 2\n" + _PLY_XYZ, "0 0 1\n1 2\n", "vertex lines are not 3 numbers each"),
    ("format ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\n", "3 0 1 2\n", "no vertex element"),
])
def test_a_malformed_ply_header_is_named(tmp_path, header, body, said):
    path = tmp_path / "bad.ply"
    path.write_text("ply\n" + header + ("" if "end_header" in header else "end_header\n") + body)
    with pytest.raises(PlyError, match=f"^{re.escape(str(path))}: {re.escape(said)}$"):
        read_ply(path)


def open3d_apple():
    """An Open3D cloud of a noisy 35 mm cap with colours and normals, as other tools write them."""
    import open3d as o3d

    pts = sphere_view(0.035, n=3000, sigma=0.0013, seed=2)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(np.random.default_rng(1).integers(0, 256, (len(pts), 3)) / 255.0)
    pc.estimate_normals()
    return pc


@pytest.mark.parametrize("kind", ["cloud-ascii", "cloud-binary", "mesh-ascii", "mesh-binary"])
def test_ply_from_open3d_reads_as_open3d_reads_it(tmp_path, kind):
    import open3d as o3d

    what, encoding = kind.split("-")
    ascii_ = encoding == "ascii"
    path = tmp_path / f"apple_{kind}.ply"
    if what == "cloud":   # double x y z, normals, uchar colours
        pc = open3d_apple()
        o3d.io.write_point_cloud(str(path), pc, write_ascii=ascii_)
        theirs = o3d.io.read_point_cloud(str(path))
        verts, colours, extra = theirs.points, theirs.colors, ["nx", "ny", "nz"]
    else:                 # the vertices, then a face element of lists (read no further than the vertices)
        mesh = o3d.geometry.TriangleMesh.create_sphere(0.04, 20).translate([0.0, 0.0, 0.7])
        o3d.io.write_triangle_mesh(str(path), mesh, write_ascii=ascii_, write_vertex_normals=False)
        assert b"element face" in path.read_bytes()[:400]
        verts, colours, extra = o3d.io.read_triangle_mesh(str(path)).vertices, None, []
    back = read_ply(path)
    assert np.array_equal(back.points, np.asarray(verts)) and list(back.extra) == extra
    if colours is None:
        assert back.colors is None
    else:
        assert np.array_equal(back.colors, np.round(np.asarray(colours) * 255).astype(np.uint8))


def test_big_endian_double_ply_reads_exactly(tmp_path):
    pts = sphere_view(0.03, n=500, sigma=0.0013, seed=4)
    header = ("ply\nformat binary_big_endian 1.0\nelement vertex 500\nproperty double x\nproperty double y\n"
              "property double z\nproperty uchar label\nend_header\n")
    body = np.empty(500, dtype=[("p", ">f8", 3), ("label", "u1")])
    body["p"], body["label"] = pts, np.arange(500) % 2
    (tmp_path / "be.ply").write_bytes(header.encode() + body.tobytes())
    back = read_ply(tmp_path / "be.ply")
    assert np.array_equal(back.points, pts) and np.array_equal(back.extra["label"], np.arange(500) % 2)


@pytest.mark.parametrize("encoding", ["ascii", "binary_big_endian"])
def test_ply_with_faces_first_and_an_accented_comment_reads_as_open3d_reads_it(tmp_path, encoding):
    import open3d as o3d

    pts = sphere_view(0.03, n=400, sigma=0.0013, seed=5)
    # a face element of lists before the vertices, and comments in UTF-8, as some tools write
    header = ("ply\nformat {} 1.0\ncomment scanned by J\u00f6rg\nobj_info C:\\D\u00e9p\u00f4t\n"
              "element face 2\nproperty uchar flag\nproperty list uchar int vertex_indices\n"
              "element vertex {}\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
              ).format(encoding, len(pts))
    if encoding == "ascii":
        body = ("1 3 0 1 2\n0 4 0 1 2 3\n" + "".join(" ".join(map(repr, p)) + "\n" for p in pts.tolist())).encode()
    else:
        body = (np.array([1, 3], ">u1").tobytes() + np.array([0, 1, 2], ">i4").tobytes()
                + np.array([0, 4], ">u1").tobytes() + np.array([0, 1, 2, 3], ">i4").tobytes()
                + pts.astype(">f8").tobytes())
    path = tmp_path / "scan.ply"
    path.write_bytes(header.encode("utf-8") + body)
    back = read_ply(path)
    assert np.array_equal(back.points, pts)
    assert np.array_equal(back.points, np.asarray(o3d.io.read_point_cloud(str(path)).points))
    if encoding != "ascii":  # a list that runs past the file's end
        (tmp_path / "cut.ply").write_bytes(path.read_bytes()[:len(header.encode("utf-8")) + 3])
        with pytest.raises(PlyError, match="truncated inside the 'face' elements"):
            read_ply(tmp_path / "cut.ply")
    # outside comments the header stays ASCII
    (tmp_path / "bad.ply").write_bytes(header.replace("element face", "element f\u00e4ce").encode("utf-8") + body)
    with pytest.raises(PlyError, match="header line 5 is not ASCII"):
        read_ply(tmp_path / "bad.ply")


@pytest.mark.parametrize("kind", ["ascii", "binary", "binary_compressed"])
def test_pcd_from_open3d_reads_as_open3d_reads_it(tmp_path, kind):
    import open3d as o3d

    from apple_cli.pcd import PcdError, read_pcd

    pc = open3d_apple()
    pts = np.asarray(pc.points)
    path = tmp_path / f"apple_{kind}.pcd"
    o3d.io.write_point_cloud(str(path), pc, write_ascii=kind == "ascii", compressed=kind == "binary_compressed")
    assert f"DATA {kind}".encode() in path.read_bytes()[:400]
    back, theirs = read_pcd(path), o3d.io.read_point_cloud(str(path))
    assert np.array_equal(back.points, np.asarray(theirs.points))
    assert np.array_equal(back.colors, np.round(np.asarray(theirs.colors) * 255).astype(np.uint8))
    assert list(back.extra) == ["normal_x", "normal_y", "normal_z"]
    assert np.allclose(np.stack([back.extra[f"normal_{a}"] for a in "xyz"], 1), np.asarray(pc.normals), atol=1e-6)
    # the regions stage takes it like a PLY and names its outputs after it
    res = CliRunner().invoke(cli, ["regions", str(path), "-o", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    pick = json.loads((tmp_path / "out" / f"apple_{kind}.pick.json").read_text())
    assert pick["cloud"] == path.name and pick["status"] == "ok" and pick["n_points"] == len(pts)
    assert len(read_ply(tmp_path / "out" / f"apple_{kind}.regions.ply")) == len(pts)
    # a comment may hold any text; the header's other lines stay ASCII
    raw = path.read_bytes()
    commented = tmp_path / "commented.pcd"
    commented.write_bytes("# recorded by J\u00f6rg\n".encode("utf-8") + raw)
    assert np.array_equal(read_pcd(commented).points, back.points)
    commented.write_bytes(raw.replace(b"FIELDS x", "FIELDS \u00e4 x".encode("utf-8"), 1))
    with pytest.raises(PcdError, match="is not ASCII"):
        read_pcd(commented)


def test_info_on_clouds(tmp_path):
    pts = sphere_view(0.04, n=500)
    write_ply(tmp_path / "a.ply", PointCloud(pts, np.zeros((500, 3), np.uint8), {"label": np.ones(500, np.uint8)}))
    res = CliRunner().invoke(cli, ["info", str(tmp_path / "a.ply"), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert (doc["format"], doc["points"], doc["finite_points"], doc["colors"], doc["properties"]) == \
        ("ply", 500, 500, True, ["label"])
    assert doc["min_m"] == pytest.approx(pts.astype(np.float32).min(0)) and doc["max_m"][2] < 0.75
    assert doc["median_range_m"] == pytest.approx(np.median(np.linalg.norm(pts.astype(np.float32), axis=1)))
    res = CliRunner().invoke(cli, ["info", str(tmp_path / "a.ply")])
    assert "500 points, 500 with finite coordinates; colours: yes; properties: label" in res.output
    # reading a cloud's summary does not load the regions stage
    code = ("import sys; from apple_cli.cli import cli; cli.get_command(None, 'info'); "
            "from apple_cli.cloudfile import cloud_summary; print('apple_cli.regions' in sys.modules)")
    import subprocess
    import sys

    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() \
        == "False"


def test_organised_pcd_keeps_its_nan_pixels_in_place(tmp_path):
    from apple_cli.pcd import PcdError, lzf_decompress, read_pcd

    pts = sphere_view(0.04, n=1200).astype(np.float32)
    pts[::7] = np.nan  # pixels without depth
    rgb = np.full(len(pts), (10 << 16) | (200 << 8) | 30, np.uint32).view(np.float32)
    body = np.empty(len(pts), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")])
    body["x"], body["y"], body["z"], body["rgb"] = pts[:, 0], pts[:, 1], pts[:, 2], rgb
    head = ("VERSION .7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 40\nHEIGHT 30\n"
            "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1200\nDATA binary\n")
    (tmp_path / "org.pcd").write_bytes(head.encode() + body.tobytes())
    cloud = read_pcd(tmp_path / "org.pcd")
    assert np.array_equal(np.isnan(cloud.points).any(1), np.isnan(pts).any(1))
    assert (cloud.colors == [10, 200, 30]).all()
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "org.pcd"), "-o", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    lab = read_ply(tmp_path / "out" / "org.regions.ply", allow_nan=True)
    hole = np.isnan(pts).any(1)
    assert len(lab) == 1200 and np.isnan(lab.extra["radius"][hole]).all() and not lab.extra["label"][hole].any()
    assert np.nanmedian(lab.extra["radius"][~hole]) == pytest.approx(0.04, abs=2e-4)
    # binary_compressed stores field after field; a field of COUNT 2 keeps its pairs together
    # (written here with literal runs only, which LZF allows)
    xyz = sphere_view(0.04, n=50).astype("<f4")
    pair = np.arange(100, dtype="<u2").reshape(50, 2)
    plain = b"".join(np.ascontiguousarray(a).tobytes() for a in (xyz[:, 0], xyz[:, 1], pair, xyz[:, 2]))
    lzf = b"".join(bytes([len(plain[i:i + 32]) - 1]) + plain[i:i + 32] for i in range(0, len(plain), 32))
    head2 = ("FIELDS x y pair z\nSIZE 4 4 2 4\nTYPE F F U F\nCOUNT 1 1 2 1\nWIDTH 50\nHEIGHT 1\nPOINTS 50\n"
             "DATA binary_compressed\n")
    (tmp_path / "lzf.pcd").write_bytes(head2.encode() + struct.pack("<II", len(lzf), len(plain)) + lzf)
    packed = read_pcd(tmp_path / "lzf.pcd")
    assert np.array_equal(packed.points, xyz.astype(np.float64)) and "pair" not in packed.extra
    # LZF: a literal run, then a back reference that overlaps what it writes
    assert lzf_decompress(bytes([1, 97, 98, 0x20, 1]), 5) == b"ababa"
    with pytest.raises(PcdError, match="before the start"):
        lzf_decompress(bytes([0, 97, 0x20, 5]), 4)
    bad = [(head.encode() + body.tobytes()[:-10], "the body holds 19190 bytes, 1200 points need 19200"),
           (head.replace("FIELDS x y z", "FIELDS a b c").encode() + body.tobytes(), "lack x, y, z"),
           (head.replace("WIDTH 40", "WIDTH 41").encode() + body.tobytes(), r"WIDTH x HEIGHT \(41 x 30\)"),
           (head.replace("binary", "binary_compressed").encode() + bytes([9, 0, 0, 0, 0, 75, 0, 0]) + bytes(9),
            "LZF"),
           (b"ply\nformat ascii 1.0\n", "not a PCD file")]
    for k, (data, msg) in enumerate(bad):
        (tmp_path / f"bad{k}.pcd").write_bytes(data)
        with pytest.raises(PcdError, match=msg):
            read_pcd(tmp_path / f"bad{k}.pcd")
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "bad0.pcd"), "-o", str(tmp_path / "o2")])
    assert res.exit_code == 1 and res.output.startswith("Error: ") and res.output.count("\n") == 1
    # two inputs whose outputs would collide are refused before anything is written
    write_ply(tmp_path / "org.ply", PointCloud(sphere_view(0.04, n=500)))
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "org.ply"), str(tmp_path / "org.pcd"), "-o",
                                   str(tmp_path / "o3")])
    assert res.exit_code == 1 and "would both write org.regions.ply" in res.output
    assert not (tmp_path / "o3").exists()


@pytest.mark.parametrize("matrix, message", [
    ([[1, 0, 0, 500], [0, 1, 0, 0], [0, 0, 1, 1000], [0, 0, 0, 1]], r"lies 1118 m from the robot base.*millimetres"),
    ([[2, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]], "not a rigid transform"),
    # orthonormal, but y flipped: it passed and gave left-handed base poses
    ([[1, 0, 0, 0.5], [0, -1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]], r"a mirror, not a rotation .*determinant -1"),
    ([[1, 0, 0], [0, 1, 0], [0, 0, 1]], "expected a finite 4x4 matrix, got shape"),
    ("not json", r"cannot read a 4x4 matrix .*\(neither JSON \(Expecting value, line 1\) nor what tf2_echo prints\)"),
])
def test_bad_camera_to_base_is_refused_before_any_output(tmp_path, matrix, message):
    write_ply(tmp_path / "in" / "apple.ply", PointCloud(sphere_view(0.04, n=1000)))
    base = tmp_path / "base.json"
    base.write_text(matrix if isinstance(matrix, str) else json.dumps(matrix))
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "out"),
                                   "--camera-to-base", str(base)])
    assert res.exit_code == 1 and re.search(message, res.output.splitlines()[-1]), res.output
    assert res.output.splitlines()[-1].startswith(f"Error: {base}: ")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("array, message", [
    (np.array([["1", "0", "0", "0"]] * 4), "holds <U1 values, not real numbers"),
    (np.eye(4) * (1 + 1j), "holds complex128 values"),
    (np.array([np.eye(4)], dtype=object), "Object arrays cannot be loaded"),
    (np.full((4, 4), np.nan), "got NaN, infinite or null entries"),
])
def test_bad_camera_to_base_npy_is_refused_in_one_line(tmp_path, array, message):
    from apple_cli.handeye import HandEyeError

    write_ply(tmp_path / "in" / "apple.ply", PointCloud(sphere_view(0.04, n=1000)))
    base = tmp_path / "base.npy"
    np.save(base, array, allow_pickle=True)
    args = ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "out"), "--camera-to-base", str(base)]
    res = CliRunner().invoke(cli, args)
    lines = res.output.splitlines()
    assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith(f"Error: {base}: "), res.output
    assert message in lines[0]
    assert not (tmp_path / "out").exists()
    # --debug lets the same error through with its traceback instead
    res = CliRunner().invoke(cli, ["--debug"] + args)
    assert res.exit_code == 1 and isinstance(res.exception, HandEyeError) and message in str(res.exception)
    assert "Error:" not in res.output


def _calibration_pose():
    """The pose of tests/data's easy_handeye files: a quaternion x, y, z, w, a translation and
    their 4x4."""
    from apple_cli.camera import quaternion_to_rotation

    q = [0.1005596635327556, -0.7039176447292891, 0.2011193270655112, 0.6737497456694624]
    t = [0.42, -0.1, 0.95]
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = quaternion_to_rotation(q), t
    return q, t, matrix


def test_camera_to_base_as_translation_and_quaternion(tmp_path):
    from apple_cli.handeye import HandEyeError, read_hand_eye

    q, t, matrix = _calibration_pose()
    forms = {"matrix.json": matrix.tolist(),
             "ros.json": {"translation": dict(zip("xyz", t)), "rotation": dict(zip("xyzw", q))},
             "stamped.json": {"header": {"frame_id": "base"}, "child_frame_id": "camera_color_optical_frame",
                              "transform": {"translation": dict(zip("xyz", t)), "rotation": dict(zip("xyzw", q))}},
             "lists.json": {"translation": t, "rotation_xyzw": q},
             "flat.json": {**dict(zip("xyz", t)), **dict(zip(("qx", "qy", "qz", "qw"), q))}}
    for name, doc in forms.items():
        (tmp_path / name).write_text(json.dumps(doc))
        assert np.allclose(read_hand_eye(tmp_path / name).matrix, matrix, atol=1e-12), name
    assert read_hand_eye(tmp_path / "stamped.json").base_frame == "base"
    assert read_hand_eye(tmp_path / "matrix.json").base_frame is None
    np.save(tmp_path / "matrix.npy", matrix)
    assert (read_hand_eye(tmp_path / "matrix.npy").matrix == matrix).all()
    (tmp_path / "bad.json").write_text(json.dumps({"translation": t, "rotation_xyzw": [0, 0, 0, 2]}))
    with pytest.raises(HandEyeError, match="unit quaternion"):
        read_hand_eye(tmp_path / "bad.json")


def test_camera_to_base_from_easy_handeye_files(tmp_path):
    from apple_cli.handeye import HandEyeError, read_hand_eye

    from conftest import DATA

    q, t, matrix = _calibration_pose()
    ros1_file, ros2_file = DATA / "easy_handeye_eye_on_base.yaml", DATA / "easy_handeye2_eye_on_base.calib"
    ros1, ros2 = read_hand_eye(ros1_file), read_hand_eye(ros2_file)
    assert np.allclose(ros1.matrix, matrix, atol=1e-12) and np.allclose(ros2.matrix, matrix, atol=1e-12)
    # tf2 refuses ROS 1's leading slash, so the names come without it
    assert (ros1.base_frame, ros1.camera_frame) == ("base_link", "camera_color_optical_frame")
    assert (ros2.base_frame, ros2.camera_frame) == ("panda_link0", "cam_left_color_optical_frame")
    # `rosparam dump` of easy_handeye's namespace: the parameters beside the transformation
    dumped = tmp_path / "dumped.yaml"
    dumped.write_text("eye_on_hand: false\nrobot_base_frame: base\ntracking_base_frame: camera_color_optical_frame\n"
                      "transformation: {" + ", ".join(f"{k}: {v!r}" for k, v in zip(("x", "y", "z"), t))
                      + ", " + ", ".join(f"{k}: {v!r}" for k, v in zip(("qx", "qy", "qz", "qw"), q)) + "}\n")
    flat = read_hand_eye(dumped)
    assert np.allclose(flat.matrix, matrix, atol=1e-12) and (flat.base_frame, flat.form) == ("base", "easy_handeye")
    # the regions of a cloud get the same base pose from the YAML as from the matrix
    write_ply(tmp_path / "in" / "apple.ply", PointCloud(sphere_view(0.04, n=1500)))
    (tmp_path / "m.json").write_text(json.dumps(ros1.matrix.tolist()))  # the same bits, but no frame names
    poses = []
    for k, calibration in enumerate((tmp_path / "m.json", ros1_file, ros2_file)):
        out = tmp_path / f"out{k}"
        res = CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(out),
                                       "--camera-to-base", str(calibration)])
        assert res.exit_code == 0, res.output
        poses.append(json.loads((out / "apple.pick.json").read_text())["base"])
    assert poses[0]["position"] == pytest.approx(poses[1]["position"], abs=1e-12) == poses[2]["position"]
    # a 3x4 [R|t] (what OpenCV's calibrateHandEye gives) is the same transform, its row 0 0 0 1 implied
    (tmp_path / "rt.json").write_text(json.dumps(matrix[:3].tolist()))
    np.save(tmp_path / "rt.npy", matrix[:3])
    for name in ("rt.json", "rt.npy"):
        assert np.array_equal(read_hand_eye(tmp_path / name).matrix, matrix), name
    # the base frame's name is part of the settings: the same transform under no name redoes the pick
    args = ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "out1"), "--camera-to-base"]
    assert json.loads((tmp_path / "out1" / "apple.pick.json").read_text())["base_frame"] == "base_link"
    assert CliRunner().invoke(cli, args + [str(tmp_path / "m.json")]).exit_code == 0
    assert json.loads((tmp_path / "out1" / "apple.pick.json").read_text())["base_frame"] is None
    # what would put the cup somewhere else is refused, each in one line that names the file
    ros1_text, ros2_text = ros1_file.read_text(), ros2_file.read_text()
    bad = {
        "eye_in_hand.yaml": (ros1_text.replace("eye_on_hand: false", "eye_on_hand: true"), "eye-in-hand"),
        "eye_in_hand.calib": (ros2_text.replace("eye_on_base", "eye_in_hand"), "eye-in-hand"),
        # realsense-ros's body frame (x forward, z up) and the depth camera's optical frame
        "link.yaml": (ros1_text.replace("/camera_color_optical_frame", "camera_link"),
                      "'camera_link', a body frame, not the colour camera's optical frame"),
        "depth.calib": (ros2_text.replace("cam_left_color", "cam_left_depth"), "the depth or infrared camera's"),
        "self.yaml": (ros1_text.replace("/base_link", "/camera_color_optical_frame"),
                      "names 'camera_color_optical_frame' as both the base and the camera frame"),
        "millimetres.yaml": (ros1_text.replace("x: 0.42", "x: 420.0"), "is it in millimetres?"),
        "duplicate.yaml": (ros1_text + "  x: 3.0\n", 'not YAML: found duplicate key "x"'),
        # the safe loader builds no objects from tags
        "tag.yaml": ("!!python/object/apply:os.system [echo hello]\n", "not YAML: could not determine a constructor"),
        "spaces.yaml": (ros1_text.replace("/base_link", "base link"), "'base link' holds spaces"),
        "empty.yaml": ("", "cannot read a 4x4 matrix"),
        # easy_handeye's transformation cut short: say what is missing, not a bare key
        "short.yaml": (re.sub(r"  q[wxyz]: .*\n", "", ros1_text),
                       "needs translation and rotation, or x, y, z, qx, qy, qz, qw: it has only x, y, z"),
        "no_z.yaml": (ros1_text.replace("  z:", "  w:"), "(no 'z')"),
        "huge.yaml": ("#" * (1 << 20) + "\n", "1048577 bytes, more than a calibration holds"),
        # written column by column (Eigen, OpenGL): named, not "not a rigid transform"
        "transposed.json": (json.dumps(matrix.T.tolist()), "the transpose of a rigid transform (the translation in "
                            "the last row, 0 0 0 1 in the last column): written column by column"),
        "flat.json": (json.dumps(matrix.ravel().tolist()), "got 16 numbers in one list: write them as 4 rows of 4"),
        # another JSON file of the toolkit's given by mistake
        "camera.json": (json.dumps({"color_intrinsics": {}, "recordings": {}}),
                        "not a calibration: no 4x4 matrix, translation with a quaternion or easy_handeye parameters, "
                        "only color_intrinsics, recordings"),
    }
    for name, (text, message) in bad.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(HandEyeError) as caught:
            read_hand_eye(tmp_path / name)
        assert str(caught.value).startswith(f"{tmp_path / name}: ") and message in str(caught.value), name
        assert "\n" not in str(caught.value), name
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "never"),
                                   "--camera-to-base", str(tmp_path / "link.yaml")])
    assert res.exit_code == 1 and res.output.count("\n") == 1 and not (tmp_path / "never").exists()



def _tf_yaml(transforms, ros1=False) -> str:
    """One TFMessage as `ros2 topic echo` (or ROS 1's `rostopic echo`, with its seq, secs and
    quoted names) prints it, ``---`` after."""
    lines = ["transforms: "]
    for parent, child, t, q in transforms:
        if ros1:
            head = ["  - ", "    header: ", "      seq: 0", "      stamp: ", "        secs: 0", "        nsecs: 0",
                    f'      frame_id: "{parent}"', f'    child_frame_id: "{child}"', "    transform: "]
        else:
            head = ["- header:", "    stamp:", "      sec: 0", "      nanosec: 0", f"    frame_id: {parent}",
                    f"  child_frame_id: {child}", "  transform:"]
        pad = "      " if ros1 else "    "
        lines += head + [pad + "translation: "] + [f"{pad}  {k}: {v!r}" for k, v in zip("xyz", t)]
        lines += [pad + "rotation: "] + [f"{pad}  {k}: {v!r}" for k, v in zip("xyzw", q)]
    return "\n".join(lines) + "\n---\n"


def test_camera_to_base_from_echoed_tf_static(tmp_path):
    # `ros2 topic echo /tf_static > tf.yaml` prints one message per publisher: the robot's
    # base_link -> camera_link and realsense-ros's camera_link -> ... -> optical frames. The
    # chain up to the colour optical frame is composed (before: "not YAML: but found another
    # document")
    from apple_cli.camera import quaternion_to_rotation
    from apple_cli.handeye import HandEyeError, read_hand_eye

    def matrix(t, q):
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = quaternion_to_rotation(q), t
        return m

    h = float(np.sqrt(0.5))
    robot = [("base_link", "camera_link", [0.45, 0.0, 0.8], [0.0, h, 0.0, h])]  # x forward turned down
    driver = [("camera_link", "camera_color_frame", [-0.00025, 0.0148, 0.00021], [0.0, 0.0, 0.0, 1.0]),
              ("camera_color_frame", "camera_color_optical_frame", [0.0, 0.0, 0.0], [-0.5, 0.5, -0.5, 0.5]),
              ("camera_link", "camera_depth_frame", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
              ("camera_depth_frame", "camera_depth_optical_frame", [0.0, 0.0, 0.0], [-0.5, 0.5, -0.5, 0.5])]
    want = matrix(*robot[0][2:]) @ matrix(*driver[0][2:]) @ matrix(*driver[1][2:])
    assert np.allclose(want[:3, 2], [0, 0, -1]) and np.allclose(want[:3, 3], [0.45021, 0.0148, 0.80025])
    for ros1 in (False, True):
        echoed = tmp_path / f"tf_static_{ros1}.yaml"
        echoed.write_text(_tf_yaml(robot, ros1) + _tf_yaml(driver, ros1))
        calibration = read_hand_eye(echoed)
        assert np.allclose(calibration.matrix, want, atol=1e-12)
        assert (calibration.base_frame, calibration.camera_frame, calibration.form) == \
            ("base_link", "camera_color_optical_frame", "tf")
    # one message with one transform, as `ros2 topic echo --once` gives it
    (tmp_path / "one.yaml").write_text(_tf_yaml([("base", "camera_color_optical_frame", [0.42, -0.1, 0.95],
                                                   [1.0, 0.0, 0.0, 0.0])]))
    assert np.allclose(read_hand_eye(tmp_path / "one.yaml").matrix, matrix([0.42, -0.1, 0.95], [1, 0, 0, 0]))
    # regions gets the same base pose as from the composed matrix
    write_ply(tmp_path / "in" / "apple.ply", PointCloud(sphere_view(0.04, n=1500)))
    (tmp_path / "m.json").write_text(json.dumps(want.tolist()))
    poses = []
    for k, calibration in enumerate((tmp_path / "m.json", tmp_path / "tf_static_False.yaml")):
        res = CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(tmp_path / f"o{k}"),
                                       "--camera-to-base", str(calibration)])
        assert res.exit_code == 0, res.output
        poses.append(json.loads((tmp_path / f"o{k}" / "apple.pick.json").read_text())["base"])
    assert poses[1]["position"] == pytest.approx(poses[0]["position"], abs=1e-12)
    # a mobile base: the tree goes on to odom and map; --base-frame stops the chain at the arm's base
    world = [("map", "odom", [5.0, 2.0, 0.0], [0.0, 0.0, 0.0, 1.0]), ("odom", "base_link", [1.0, 0.0, 0.0],
                                                                       [0.0, 0.0, h, h])]
    (tmp_path / "mobile.yaml").write_text(_tf_yaml(world) + _tf_yaml(robot) + _tf_yaml(driver))
    assert read_hand_eye(tmp_path / "mobile.yaml").base_frame == "map"
    at_arm = read_hand_eye(tmp_path / "mobile.yaml", base_frame="base_link")
    assert at_arm.base_frame == "base_link" and np.allclose(at_arm.matrix, want, atol=1e-12)
    with pytest.raises(HandEyeError, match=r"the base frame 'world' is not on the tf chain from the camera "
                                           r"\(camera_color_optical_frame -> camera_color_frame -> camera_link -> "
                                           r"base_link -> odom -> map\)"):
        read_hand_eye(tmp_path / "mobile.yaml", base_frame="world")
    args = ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "o2"), "--camera-to-base"]
    res = CliRunner().invoke(cli, args + [str(tmp_path / "mobile.yaml"), "--base-frame", "base_link"])
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "o2" / "apple.pick.json").read_text())
    assert doc["base_frame"] == "base_link" and doc["base"]["position"] == pytest.approx(poses[0]["position"], abs=1e-12)
    # a matrix names no frame: --base-frame names it; a file that names another is refused
    assert CliRunner().invoke(cli, args + [str(tmp_path / "m.json"), "--base-frame", "base_link"]).exit_code == 0
    assert json.loads((tmp_path / "o2" / "apple.pick.json").read_text())["base_frame"] == "base_link"
    res = CliRunner().invoke(cli, args + [str(tmp_path / "one.yaml"), "--base-frame", "base_link"])
    assert res.exit_code == 1 and "the base frame 'base_link' is not on the tf chain" in res.output
    from conftest import DATA

    res = CliRunner().invoke(cli, args + [str(DATA / "easy_handeye2_eye_on_base.calib"), "--base-frame", "base_link"])
    assert res.exit_code == 1 and "the calibration is to 'panda_link0', not 'base_link'" in res.output
    res = CliRunner().invoke(cli, args[:-1] + ["--base-frame", "base_link"])
    assert res.exit_code == 2 and "give --camera-to-base" in res.output
    # what cannot say where the colour camera is, is refused in one line
    bad = {"driver_only_body.yaml": (_tf_yaml(robot), "no colour optical frame (child frames: camera_link)"),
           "two_cameras.yaml": (_tf_yaml(driver + [("camera_link", "cam2_color_optical_frame", [0, 0, 0],
                                                    [0, 0, 0, 1])]), "several colour optical frames"),
           "two_parents.yaml": (_tf_yaml(robot + [("world", "camera_link", [0, 0, 0], [0, 0, 0, 1])]) + _tf_yaml(driver),
                                "'camera_link' has two parents, 'base_link' and 'world'"),
           "loop.yaml": (_tf_yaml(driver + [("camera_color_optical_frame", "camera_link", [0, 0, 0], [0, 0, 0, 1])]),
                         "loop through")}
    for name, (text, said) in bad.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(HandEyeError, match=re.escape(said)):
            read_hand_eye(tmp_path / name)


def _tf_echo_text(t, q, ros1=False, lookups=2) -> str:
    """What `tf2_echo` (ROS 2, a recent one: RPY lines and the matrix) or `tf_echo` (ROS 1)
    prints for a transform: 3 decimals, one lookup a second."""
    def v(values):
        return "[" + ", ".join(f"{x:.3f}" for x in values) + "]"

    if ros1:
        block = (f"At time 1766561000.809\n- Translation: {v(t)}\n- Rotation: in Quaternion {v(q)}\n"
                 f"            in RPY (radian) [0.000, -0.000, 0.000]\n"
                 f"            in RPY (degree) [0.000, -0.000, 0.000]\n")
    else:
        block = (f"At time 0.0\n- Translation: {v(t)}\n- Rotation: in Quaternion {v(q)}\n"
                 f"- Rotation: in RPY (radian) [0.000, -0.000, 0.000]\n- Rotation: in RPY (degree) "
                 f"[0.000, -0.000, 0.000]\n- Matrix:\n" + "  0.000  0.000  0.000  0.000\n" * 4)
    return block * lookups


def _assert_calibrations_refused(tmp_path, bad: dict) -> None:
    """Each ``{name: (text, said)}`` written to ``tmp_path / name`` is refused by read_hand_eye,
    and by ``regions --camera-to-base`` (on the clouds in ``tmp_path / "in"``) in one line with
    exit 1, saying ``said``."""
    from apple_cli.handeye import HandEyeError, read_hand_eye

    for name, (text, said) in bad.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(HandEyeError, match=re.escape(said)):
            read_hand_eye(tmp_path / name)
        res = CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "bad"),
                                       "--camera-to-base", str(tmp_path / name)])
        assert res.exit_code == 1 and said in res.output and "Traceback" not in res.output, res.output


def test_camera_to_base_from_what_tf2_echo_prints(tmp_path):
    # `tf2_echo base_link camera_color_optical_frame > cam.txt` is what the README tells a user to
    # run where the calibration is of another frame: its printout is read as it is (before: "not
    # JSON"), the last lookup taken, the frames named where the command line or tf2_echo's
    # "Waiting for transform" line was kept with it
    from apple_cli.camera import quaternion_to_rotation
    from apple_cli.handeye import read_hand_eye

    t = [0.45021, 0.0148, 0.80025]
    q = list(np.array([0.6912, -0.7203, 0.0481, 0.0297]) / np.linalg.norm([0.6912, -0.7203, 0.0481, 0.0297]))
    want = np.eye(4)
    want[:3, :3], want[:3, 3] = quaternion_to_rotation(q), t
    waiting = ("[INFO] [1766561000.108455426] [tf2_echo]: Waiting for transform base_link ->  "
               "camera_color_optical_frame: Invalid frame ID \"base_link\" passed to canTransform argument "
               "target_frame - frame does not exist\n")
    printouts = {"ros2.txt": (waiting + _tf_echo_text(t, q), "base_link"),
                 "ros1.txt": ("$ rosrun tf tf_echo /base /camera_color_optical_frame\n" + _tf_echo_text(t, q, True),
                              "base"),
                 "bare.yaml": (_tf_echo_text(t, q, lookups=1), None)}
    for name, (text, base) in printouts.items():
        (tmp_path / name).write_text(text)
        calibration = read_hand_eye(tmp_path / name)
        # 3 decimals: the camera within half a millimetre and a tenth of a degree of the truth
        assert np.abs(calibration.matrix[:3, 3] - want[:3, 3]).max() <= 0.0005
        cos_turn = (np.trace(calibration.matrix[:3, :3].T @ want[:3, :3]) - 1) / 2
        assert np.degrees(np.arccos(min(cos_turn, 1.0))) < 0.1
        assert (calibration.form, calibration.base_frame) == ("tf_echo", base)
        assert calibration.camera_frame == (base and "camera_color_optical_frame")
    res = CliRunner().invoke(cli, ["info", str(tmp_path / "ros2.txt")])
    assert res.exit_code == 0 and "(tf_echo calibration, base_link <- camera_color_optical_frame)" in res.output
    write_ply(tmp_path / "in" / "apple.ply", PointCloud(sphere_view(0.04, n=1500)))
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "o"), "--camera-to-base",
                                   str(tmp_path / "ros2.txt")])
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "o" / "apple.pick.json").read_text())
    assert doc["base_frame"] == "base_link"
    assert doc["base"]["position"] == pytest.approx((read_hand_eye(tmp_path / "ros2.txt").matrix
                                                     @ [*doc["position"], 1.0])[:3], abs=1e-9)
    # the frames the wrong way round (the base's pose in the camera), a camera that moved while
    # it was echoed, and a printout of failed lookups only are refused in one line
    bad = {"reversed.txt": ("$ ros2 run tf2_ros tf2_echo camera_color_optical_frame base_link\n"
                            + _tf_echo_text(t, q), "the calibration is of the tf frame 'base_link', a body frame"),
           "moved.txt": (_tf_echo_text(t, q, lookups=1) + _tf_echo_text([0.46, 0.0148, 0.80025], q, lookups=1),
                         "its 2 tf echo lookups differ by up to 10.0 mm"),
           "failed.txt": ("Failure at 1766561000.1\nException thrown:Could not find a connection\n" * 2 +
                          "At time 0.0\n- Translation: [0.1, 0.2]\n- Rotation: in Quaternion [0.0, 0.0, 0.0, 1.0]\n",
                          "the translation needs 3 values"),
           "no_tree.txt": ("Failure at 1766561000.1\nException thrown:Could not find a connection between "
                           "'base_link' and 'camera_color_optical_frame'\nThe current list of frames is:\n\n",
                           "a tf echo printout without one complete lookup (a translation and a quaternion); tf "
                           "said: Could not find a connection between 'base_link' and 'camera_color_optical_frame'")}
    _assert_calibrations_refused(tmp_path, bad)


def _rotation_rpy(roll, pitch, yaw):
    """tf2's setRPY by hand: about the fixed x, then y, then z axes."""
    c, s = np.cos, np.sin
    rx = np.array([[1, 0, 0], [0, c(roll), -s(roll)], [0, s(roll), c(roll)]])
    ry = np.array([[c(pitch), 0, s(pitch)], [0, 1, 0], [-s(pitch), 0, c(pitch)]])
    rz = np.array([[c(yaw), -s(yaw), 0], [s(yaw), c(yaw), 0], [0, 0, 1]])
    return rz @ ry @ rx


def test_camera_to_base_from_moveits_hand_eye_launch_files(tmp_path):
    # MoveIt's hand-eye calibration ("Save camera pose") writes a launch file with one
    # static_transform_publisher: ROS 1's XML (x y z qx qy qz qw parent child) and MoveIt 2's
    # Python (--x ... --qw, --frame-id, --child-frame-id), each number to 6 significant digits;
    # before, both were "neither JSON nor what tf2_echo prints"
    from apple_cli.handeye import read_hand_eye

    from conftest import DATA

    q, t, matrix = _calibration_pose()
    ros1_file, ros2_file = (DATA / "moveit_calibration_eye_on_base.launch",
                            DATA / "moveit2_calibration_eye_on_base.launch.py")
    ros1, ros2 = read_hand_eye(ros1_file), read_hand_eye(ros2_file)
    for calibration in (ros1, ros2):
        assert np.abs(calibration.matrix - matrix).max() < 2e-6 and calibration.form == "launch"
    assert (ros1.base_frame, ros1.camera_frame) == ("base_link", "camera_color_optical_frame")
    assert (ros2.base_frame, ros2.camera_frame) == ("panda_link0", "cam_left_color_optical_frame")
    res = CliRunner().invoke(cli, ["info", str(ros2_file)])
    assert res.exit_code == 0 and "(launch calibration, panda_link0 <- cam_left_color_optical_frame)" in res.output
    write_ply(tmp_path / "in" / "apple.ply", PointCloud(sphere_view(0.04, n=1500)))
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "o"),
                                   "--camera-to-base", str(ros1_file)])
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "o" / "apple.pick.json").read_text())
    assert doc["base_frame"] == "base_link"
    assert doc["base"]["position"] == pytest.approx((matrix @ [*doc["position"], 1.0])[:3], abs=1e-5)

    # the other forms a launch file may give the publisher: ROS 2's XML, roll/pitch/yaw (as flags,
    # or positionally yaw pitch roll), ROS 1 tf's publisher with its period in ms, and a chain of
    # two publishers, the robot's mount and the camera's optical frame, composed as tf does
    rpy = (0.3, -1.1, 2.5)
    turned = np.eye(4)
    turned[:3, :3], turned[:3, 3] = _rotation_rpy(*rpy), [0.5, -0.2, 0.9]
    optical = np.eye(4)
    optical[:3, :3] = _rotation_rpy(-np.pi / 2, 0.0, -np.pi / 2)
    node = '<node pkg="{}" {}="static_transform_publisher" name="cam" args="{}"/>'
    yaw_pitch_roll = " ".join(map(str, rpy[::-1]))
    forms = {"ros2.launch.xml": (node.format("tf2_ros", "exec", f"0.5 -0.2 0.9 {yaw_pitch_roll} base cam_optical"),
                                 turned),
             "flags.launch.xml": (node.format("tf2_ros", "exec", "--x 0.5 --y -0.2 --z 0.9 --roll 0.3 --pitch -1.1 "
                                                                 "--yaw 2.5 --frame-id base --child-frame-id "
                                                                 "cam_optical --ros-args --log-level warn"), turned),
             "tf.launch": (node.format("tf", "type", f"0.5 -0.2 0.9 {yaw_pitch_roll} /base /cam_optical 100"), turned),
             # an argument's value, or else its default, as launching the file without arguments gives
             "args.launch": ('<arg name="x" default="0.5"/><arg name="y" value="-0.2"/><arg name="cam" default="cam"/>'
                             + node.format("tf2_ros", "type", f"$(arg x) $(arg y) 0.9 {yaw_pitch_roll} base "
                                                              f"$(arg cam)_optical"), turned),
             "vars.launch.xml": ('<arg name="z" default="0.9"/>'
                                 + node.format("tf2_ros", "exec", f"0.5 -0.2 $(var z) {yaw_pitch_roll} base "
                                                                  f"cam_optical"), turned),
             "chain.launch": (node.format("tf2_ros", "type", f"0.5 -0.2 0.9 {yaw_pitch_roll} base camera_link")
                              + node.format("tf2_ros", "type", f"0 0 0 {-np.pi / 2} 0 {-np.pi / 2} camera_link "
                                                               f"cam_optical"), turned @ optical)}
    for name, (nodes, want) in forms.items():
        (tmp_path / name).write_text(f"<launch>\n  {nodes}\n</launch>\n")
        calibration = read_hand_eye(tmp_path / name)
        assert np.allclose(calibration.matrix, want, atol=1e-12), name
        assert (calibration.base_frame, calibration.camera_frame) == ("base", "cam_optical"), name
    # ROS 2's YAML launch files, the node in a group too
    (tmp_path / "cell.launch.yaml").write_text(
        "launch:\n- arg: {name: use_sim_time, default: 'false'}\n- group:\n    scoped: true\n    children:\n"
        "    - node:\n        pkg: tf2_ros\n        exec: static_transform_publisher\n"
        f"        args: $(var cam_x) -0.2 0.9 {yaw_pitch_roll} base cam_optical\n"
        "- arg: {name: cam_x, default: 0.5}\n")
    assert np.allclose(read_hand_eye(tmp_path / "cell.launch.yaml").matrix, turned, atol=1e-12)

    # a launch file is read, never run: one that would write a file when run writes none
    ran = tmp_path / "ran"
    text = ros2_file.read_text()
    (tmp_path / "runs.launch.py").write_text(f"open({str(ran)!r}, 'w').write('ran')\n" + text)
    assert np.allclose(read_hand_eye(tmp_path / "runs.launch.py").matrix, ros2.matrix) and not ran.exists()

    # what it cannot take is refused in one line: the camera on the arm, a body frame, numbers
    # that only launching the file gives, no publisher, a rotation given twice, a flag it lacks
    bad = {"hand.launch.py": (text.replace("EYE-TO-HAND", "EYE-IN-HAND"), "an eye-in-hand calibration"),
           "body.launch": (ros1_file.read_text().replace("camera_color_optical_frame", "camera_link"),
                           "the calibration is of the tf frame 'camera_link', a body frame"),
           "arg.launch": (ros1_file.read_text().replace("0.42 ", "$(arg x) "),
                          "hold launch substitutions ($(arg x) has no default in the file)"),
           "config.launch.py": (text.replace('"0.42"', 'LaunchConfiguration("x")'),
                                "are not plain words but launch substitutions"),
           "empty.launch.py": ("from launch import LaunchDescription\n", "without a static_transform_publisher"),
           "twice.launch.py": (text.replace('"--qw",', '"--yaw", "1.0", "--qw",'),
                               "both a quaternion and roll, pitch or yaw"),
           "typo.launch.py": (text.replace('"--qw"', '"--qW"'), "no argument '--qW'"),
           "broken.launch": ("<launch><node", "not a launch file's XML"),
           "var.launch.yaml": ("launch:\n- node: {pkg: tf2_ros, exec: static_transform_publisher, args: '$(var x) 0 0 "
                               "0 0 0 base cam_optical'}\n", "hold launch substitutions"),
           "mapping.launch.yaml": ("launch:\n- node: {pkg: tf2_ros, exec: static_transform_publisher, args: {x: 1}}\n",
                                   "args are a dict, not words"),
           "word.launch.py": (text.replace('"0.42"', '"0.42m"'), "static_transform_publisher's x '0.42m' is not a "
                                                                 "number"),
           "inf.launch.py": (text.replace('"0.42"', '"inf"'), "static_transform_publisher's x is inf"),
           "unquoted.launch.py": (text.replace('"0.42"', "0.42"), "are not a list of strings"),
           "dangling.launch.py": (text.replace('"0.67375",', ""),
                                  "static_transform_publisher's --qw without its value"),
           "frameless.launch.py": (text.replace('"--frame-id",', "").replace('"panda_link0",', ""),
                                   "without --frame-id and --child-frame-id"),
           "short.launch": (ros1_file.read_text().replace("0.10056 -0.703918 0.201119 0.67375 ", ""),
                            "are none of its forms")}
    _assert_calibrations_refused(tmp_path, bad)
    assert not (tmp_path / "bad").exists()


SAMPLE_MCAP = Path(__file__).resolve().parents[1] / "sample_data" / "scene_0001"
H = float(np.sqrt(0.5))
ROBOT_MOUNT = ("base_link", "camera_link", [0.45, 0.0, 0.8], [0.0, H, 0.0, H])  # x forward turned down
DRIVER_TF = [("camera_link", "camera_color_frame", [-0.00025, 0.0148, 0.00021], [0.0, 0.0, 0.0, 1.0]),
             ("camera_color_frame", "camera_color_optical_frame", [0.0, 0.0, 0.0], [-0.5, 0.5, -0.5, 0.5])]


def _recording_with_tf(out: Path, fixed: list, moving: list = ()) -> Path:
    """The sample MCAP's frames with /tf_static (one message per group of ``fixed`` transforms, as
    one per publisher) and /tf (``moving``: ``(stamp_ns, parent, child, t, q)``), recorded as
    ``ros2 bag record -a`` would."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ros2 = get_typestore(Stores.ROS2_HUMBLE)
    T = ros2.types

    def message(transforms):
        return ros2.serialize_cdr(T["tf2_msgs/msg/TFMessage"](transforms=[T["geometry_msgs/msg/TransformStamped"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
                sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))
            for stamp, parent, child, t, q in transforms]), "tf2_msgs/msg/TFMessage")

    with AnyReader([SAMPLE_MCAP]) as reader, Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=reader.typestore)
                 for c in reader.connections}
        for c, t, raw in reader.messages():
            writer.write(conns[c.id], t, raw)
        static = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ros2)
        for group in fixed:
            writer.write(static, 1, message([(0, *tf) for tf in group]))
        if moving:
            dynamic = writer.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ros2)
            for sample in moving:
                writer.write(dynamic, sample[0], message([sample]))
    return out


def test_camera_to_base_from_a_recordings_tf_static(tmp_path):
    # `ros2 bag record -a` on a cell whose calibration is published as tf keeps /tf_static: the
    # recording itself then says where its camera is
    from apple_cli.handeye import HandEyeError, read_hand_eye

    (tmp_path / "tf.yaml").write_text(_tf_yaml([ROBOT_MOUNT]) + _tf_yaml(DRIVER_TF))
    want = read_hand_eye(tmp_path / "tf.yaml")
    rec = _recording_with_tf(tmp_path / "cell", [[ROBOT_MOUNT], DRIVER_TF])
    got = read_hand_eye(rec)
    assert np.allclose(got.matrix, want.matrix, atol=1e-12) and got.base_frame == "base_link" and got.moving is None
    said = CliRunner().invoke(cli, ["info", str(rec)]).output.splitlines()[-1]
    assert said == ("  tf: camera_color_optical_frame at [0.4502, 0.0148, 0.8003] m in base_link, looking along "
                    "[-0.0000, 0.0000, -1.0000] (what --camera-to-base takes from it)")
    res = CliRunner().invoke(cli, ["detect", str(rec), "-o", str(tmp_path / "det"), "--detector", "color"])
    assert res.exit_code == 0, res.output
    for k, calibration in enumerate((tmp_path / "tf.yaml", rec)):
        res = CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(tmp_path / f"reg{k}"),
                                       "--camera-to-base", str(calibration)])
        assert res.exit_code == 0, res.output
    assert (tmp_path / "reg0" / "regions.csv").read_bytes() == (tmp_path / "reg1" / "regions.csv").read_bytes()
    # a recording without /tf_static says so, in one line
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(tmp_path / "reg2"),
                                   "--camera-to-base", str(SAMPLE_MCAP)])
    assert res.exit_code == 1 and res.output.strip() == (
        f"Error: {SAMPLE_MCAP}: the recording has no /tf_static (tf2_msgs/TFMessage) to take the camera's pose "
        "from: record it with the robot's tf (e.g. ros2 bag record -a)")
    # a transform no recorder should write (a zero quaternion) is one line too
    broken = _recording_with_tf(tmp_path / "broken", [[ROBOT_MOUNT[:3] + ([0.0, 0.0, 0.0, 0.0],)], DRIVER_TF])
    with pytest.raises(HandEyeError, match=r"broken: its tf holds a transform that is not one \(the translation "
                                           r"needs 3 values and the rotation a unit quaternion"):
        read_hand_eye(broken)
    with pytest.raises(HandEyeError, match=r"cell2: cannot open recording"):
        (tmp_path / "cell2").mkdir()
        (tmp_path / "cell2" / "metadata.yaml").write_text("not: rosbag2\n")
        read_hand_eye(tmp_path / "cell2")


def test_a_camera_on_the_arm_gets_its_pose_at_each_clouds_stamp(tmp_path):
    # the camera rides on the arm: /tf moves base_link -> tool0 (the arm), /tf_static holds the
    # mount tool0 -> camera_link and the driver's frames. Each pick goes to the base through the
    # camera's pose when its colour image was taken, interpolated as tf2 does (before: only a
    # fixed transform, and the README said to look it up by hand)
    from scipy.spatial.transform import Rotation, Slerp

    from apple_cli.camera import pose_in_frame
    from apple_cli.handeye import read_hand_eye

    t0 = 1_700_000_000_000_000_000  # the sample's first colour frame; its second is 33.3 ms later
    arm = [(t0 - 10**7, [0.40, 0.0, 0.8], [0.0, 0.0, 0.0, 1.0]), (t0 + 2 * 10**7, [0.43, 0.01, 0.8],
                                                                   Rotation.from_euler("z", 10, degrees=True).as_quat()),
           (t0 + 5 * 10**7, [0.46, 0.0, 0.79], Rotation.from_euler("z", 20, degrees=True).as_quat())]
    mount = ("tool0", "camera_link", [0.0, 0.0, 0.05], [0.0, H, 0.0, H])
    rec = _recording_with_tf(tmp_path / "arm", [[mount], DRIVER_TF],
                             [(s, "base_link", "tool0", t, list(q)) for s, t, q in arm])
    calibration = read_hand_eye(rec)
    assert calibration.matrix is None and (calibration.base_frame, calibration.camera_frame) == \
        ("base_link", "camera_color_optical_frame")
    said = CliRunner().invoke(cli, ["info", str(rec)]).output.splitlines()[-1]
    assert said == (f"  tf: camera_color_optical_frame moves in base_link (on /tf: base_link -> tool0; {arm[0][0]} to "
                    f"{arm[-1][0]} ns): --camera-to-base takes its pose at each cloud's stamp")
    (tmp_path / "fixed.yaml").write_text(_tf_yaml([mount]) + _tf_yaml(DRIVER_TF))
    tool_to_camera = read_hand_eye(tmp_path / "fixed.yaml").matrix  # tool0 is that chain's root

    def expected(stamp):
        stamps = [s - t0 for s, _, _ in arm]  # from t0: a float64 of 1.7e18 ns is 256 ns coarse
        arm_pose = np.eye(4)
        arm_pose[:3, :3] = Slerp(stamps, Rotation.from_quat([q for _, _, q in arm]))(stamp - t0).as_matrix()
        arm_pose[:3, 3] = [np.interp(stamp - t0, stamps, [t[k] for _, t, _ in arm]) for k in range(3)]
        return arm_pose @ tool_to_camera

    for stamp in (t0, t0 + 33_333_333, arm[0][0], arm[-1][0]):
        assert np.allclose(calibration.moving.matrix_at(stamp), expected(stamp), rtol=0, atol=1e-12)
    res = CliRunner().invoke(cli, ["detect", str(rec), "-o", str(tmp_path / "det"), "--detector", "color"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(tmp_path / "reg"),
                                   "--camera-to-base", str(rec)])
    assert res.exit_code == 0, res.output
    docs = [json.loads(p.read_text()) for p in sorted((tmp_path / "reg").glob("*.pick.json"))]
    assert len(docs) == 6 and {d["source"]["stamp_ns"] for d in docs} == {t0, t0 + 33_333_333}
    for doc in docs:
        in_base = pose_in_frame(expected(doc["source"]["stamp_ns"]), doc["position"], doc["approach"],
                                doc["orientation_xyzw"])
        assert doc["base"]["position"] == pytest.approx(list(in_base["position"]), abs=1e-9)
        assert doc["base_frame"] == "base_link"
    # the arm's tf starting after the first frame: that frame's clouds fail, by name, the rest go on
    late = _recording_with_tf(tmp_path / "late", [[mount], DRIVER_TF],
                              [(s, "base_link", "tool0", t, list(q)) for s, t, q in arm[1:]])
    res = CliRunner().invoke(cli, ["detect", str(late), "-o", str(tmp_path / "det_late"), "--detector", "color"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "det_late"), "-o", str(tmp_path / "reg_late"),
                                   "--camera-to-base", str(late)])
    assert res.exit_code == 1 and "no tf from 'base_link' to 'tool0' at 1700000000000000000 ns" in res.output
    assert [r["frame"] for r in csv.DictReader(open(tmp_path / "reg_late" / "regions.csv"))] == ["1", "1", "1"]
    # the clouds of another recording than the tf's are refused, not put where that arm was
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(tmp_path / "reg_other"),
                                   "--camera-to-base", str(late)])
    assert res.exit_code == 1 and "cut from arm, but the camera's tf is late's" in res.output
    # export-mcap cannot carry every pick by one transform: it takes the base poses regions wrote
    res = CliRunner().invoke(cli, ["export-mcap", str(tmp_path / "det"), str(tmp_path / "reg"), "-o",
                                   str(tmp_path / "r.mcap"), "--camera-to-base", str(rec)])
    assert res.exit_code == 1 and "its tf moves the camera" in res.output and not (tmp_path / "r.mcap").exists()
    res = CliRunner().invoke(cli, ["export-mcap", str(tmp_path / "det"), str(tmp_path / "reg"), "-o",
                                   str(tmp_path / "r.mcap")])
    assert res.exit_code == 0 and "/apple_suction/base/picks: 6" in res.output, res.output
    # and the camera's pose at each frame goes on /tf, so a viewer draws the camera's clouds where
    # the arm held it
    from rosbags.highlevel import AnyReader

    from apple_cli.camera import quaternion_to_rotation

    with AnyReader([tmp_path / "r.mcap"]) as reader:
        conns = [c for c in reader.connections if c.topic == "/tf"]
        sent = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=conns)]
    assert [t for t, _ in sent] == [t0, t0 + 33_333_333]
    for stamp, msg in sent:
        (link,) = msg.transforms
        assert (link.header.frame_id, link.child_frame_id) == ("base_link", "camera_color_optical_frame")
        v, q = link.transform.translation, link.transform.rotation
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = quaternion_to_rotation([q.x, q.y, q.z, q.w]), [v.x, v.y, v.z]
        assert np.allclose(pose, expected(stamp), rtol=0, atol=1e-9)


def test_info_checks_a_calibration_by_where_the_camera_looks(tmp_path):
    from conftest import DATA

    q, t, matrix = _calibration_pose()
    res = CliRunner().invoke(cli, ["info", str(DATA / "easy_handeye_eye_on_base.yaml"), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert (doc["form"], doc["base_frame"], doc["camera_frame"]) == ("easy_handeye", "base_link",
                                                                     "camera_color_optical_frame")
    assert doc["camera_position_m"] == pytest.approx(t) and doc["distance_m"] == pytest.approx(np.linalg.norm(t))
    assert doc["rotation_xyzw"] == pytest.approx(q, abs=1e-12)  # this q has w > 0, the sign info gives
    assert doc["optical_axis"] == pytest.approx(matrix[:3, 2], abs=1e-12)
    assert doc["down_angle_deg"] == pytest.approx(np.degrees(np.arccos(-matrix[2, 2])))
    # a camera 1 m over the base looking straight down, its image's x along the base's x
    (tmp_path / "overhead.json").write_text(json.dumps([[1, 0, 0, 0.5], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]]))
    res = CliRunner().invoke(cli, ["info", str(tmp_path / "overhead.json")])
    assert res.exit_code == 0, res.output
    assert res.output.splitlines() == [
        f"{tmp_path / 'overhead.json'}  (matrix calibration, frames not named)",
        "  camera at [0.5000, 0.0000, 1.0000] m in the base frame, 1.1180 m from its origin",
        "  looks along [0.0000, 0.0000, -1.0000] (the optical z axis), 0.0 deg from the base's -z (straight down "
        "when the base's z is up)",
        "  rotation q(xyzw) = [1.0000, 0.0000, 0.0000, 0.0000]"]


def test_regions_cli_outputs(tmp_path):
    write_ply(tmp_path / "in" / "apple.ply", PointCloud(sphere_view(0.04, n=4000)))
    base = tmp_path / "base.json"
    base.write_text(json.dumps([[1, 0, 0, 0.5], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]]))
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "out"),
                                   "--camera-to-base", str(base)])
    assert res.exit_code == 0, res.output
    assert "1 cloud(s), 1 with a pick (1 with full clearance)" in res.output
    pick = json.loads((tmp_path / "out" / "apple.pick.json").read_text())
    assert pick["status"] == "ok" and pick["n_points"] == 4000 and pick["suitable_fraction"] == 1.0
    assert pick["base"]["position"][0] == pytest.approx(0.5 + pick["position"][0])
    lab = read_ply(tmp_path / "out" / "apple.regions.ply")
    assert len(lab) == 4000 and lab.extra["label"].all() and (lab.colors[:, 1] == 200).all()
    assert np.nanmedian(lab.extra["radius"]) == pytest.approx(0.04, rel=1e-3)
    rows = (tmp_path / "out" / "regions.csv").read_text().splitlines()
    assert rows[0].startswith("cloud,status") and len(rows) == 2
    # the gauge in millimetres, the library's reading of the same (float32) points; a noise-free
    # sphere leaves microns about its fits
    expected = label_cloud(read_ply(tmp_path / "in" / "apple.ply").points).noise_m * 1000.0
    assert pick["noise_mm"] == pytest.approx(expected, rel=1e-9) and 0 < pick["noise_mm"] < 0.02
    # the sphere's cap leaves room for the whole pick margin
    row = next(csv.DictReader(rows))
    assert (row["method"], row["noise_mm"], row["full_clearance"]) == ("robust", f"{pick['noise_mm']:.6f}", "1")
    assert pick["full_clearance"] is True
    # the whole pose in both frames, as pick.json has it
    for prefix, side in (("", pick), ("base_", pick["base"])):
        got = [float(row[prefix + k]) for k in ("x", "y", "z", "ux", "uy", "uz", "qx", "qy", "qz", "qw")]
        assert got == pytest.approx([*side["position"], *side["approach"], *side["orientation_xyzw"]], abs=1e-6)
    # same input, same bytes
    first = (tmp_path / "out" / "apple.regions.ply").read_bytes()
    CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "out")])
    assert (tmp_path / "out" / "apple.regions.ply").read_bytes() == first


def test_regions_cli_bad_input_is_one_line(tmp_path):
    (tmp_path / "x.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nend_header\n")
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "x.ply"), "-o", str(tmp_path / "o")])
    assert res.exit_code == 1 and res.output.strip().splitlines()[-1].startswith("Error: ")
    assert not (tmp_path / "o" / "x.regions.ply").exists()


def test_flat_patch_is_suitable_for_robust():
    # a 60 mm square of a plane facing the camera: flat counts as suitable, pick straight in
    g = np.mgrid[-20:21, -20:21].reshape(2, -1).T * 0.0015
    reg = label_cloud(np.column_stack([g, np.full(len(g), 0.7)]))
    assert reg.label.all() and reg.pick.status == "ok"
    assert reg.pick.approach == pytest.approx([0, 0, 1], abs=1e-6)


@pytest.mark.parametrize("step", [97, 19])   # 26 anchors go to LAPACK, 132 to the batched closed forms
def test_tangent_frame_moments_equal_a_direct_fit(step):
    # the sparse-product + rotated-moment path against an explicit least-squares fit per anchor
    from apple_cli.regions import fit_patch, local_quadric_fits

    pts = sphere_view(0.03, sigma=0.001, n=2500, seed=3)
    anchors = pts[::step]
    r = 0.015
    kappa, normal, surface, se, resid = local_quadric_fits(pts, anchors, r)
    for a, k_fast, n_fast, p_fast, s_fast, r_fast in zip(anchors, kappa, normal, surface, se, resid):
        k_direct, n_direct, p_direct, s_direct, r_direct = fit_patch(pts, a, r)
        assert k_fast == pytest.approx(k_direct, rel=1e-8)
        assert s_fast == pytest.approx(s_direct, rel=1e-6) and r_fast == pytest.approx(r_direct, rel=1e-6)
        # the pick takes its position and approach from the direct fit
        assert n_fast == pytest.approx(n_direct, abs=1e-9) and p_fast == pytest.approx(p_direct, abs=1e-9)


@pytest.mark.parametrize("sigma_mm", [0.5, 1.0, 2.0])
def test_noise_gauge_reads_the_depth_noise_of_a_plate(sigma_mm):
    # a plate facing the camera with depth noise along its normal: the fits' residual is that noise
    rng = np.random.default_rng(int(sigma_mm * 10))
    g = np.mgrid[-30:31, -30:31].reshape(2, -1).T * 0.001
    pts = np.column_stack([g, 0.7 + rng.normal(0, sigma_mm / 1000, len(g))])
    reg = label_cloud(pts)
    assert reg.noise_m * 1000 == pytest.approx(sigma_mm, rel=0.05)
    assert label_cloud(pts, method="paper").noise_m is None


def test_noise_gauge_is_near_zero_on_a_noise_free_apple():
    # the height field plus its quartic residue over a 15 mm patch of a 40 mm sphere: microns
    assert label_cloud(sphere_view(0.04)).noise_m < 2e-5


def test_curvature_standard_error_matches_the_scatter_of_the_fits():
    # white depth noise: the fits' own standard errors predict how much they scatter
    from apple_cli.regions import local_quadric_fits

    R, sigma = 0.04, 0.002
    spread, predicted = [], []
    for seed in range(6):
        pts = sphere_view(R, centre=(0.0, 0.0, 0.75), sigma=sigma, n=5000, seed=seed, cap=0.6)
        front = pts[np.argsort(np.linalg.norm(pts[:, :2], axis=1))[:40]]
        kappa, _, _, se, _ = local_quadric_fits(pts, front, 0.015)
        spread.append(kappa)
        predicted.append(se)
    scatter = np.std(np.concatenate(spread) - 1 / R)
    assert np.median(np.concatenate(predicted)) == pytest.approx(scatter, rel=0.35)


def test_confidence_rule_is_conservative_only_near_the_limit():
    # under D435-like noise: a 40 mm cheek stays suitable, a 22 mm sphere (below R_vs) does not
    def centre_share(R, n):
        pts = sphere_view(R, sigma=0.0023, n=n, seed=5)
        reg = label_cloud(pts)
        centre = np.linalg.norm(pts[:, :2] - pts[:, :2].mean(axis=0), axis=1) < 0.015
        return reg.label[centre].mean(), reg.pick

    share, pick = centre_share(0.040, 4000)
    assert share > 0.9 and pick.status == "ok" and pick.radius_mm > 25
    share, _ = centre_share(0.022, 2500)
    assert share < 0.1


def test_confidence_only_removes_seats_and_zero_is_the_plain_rule():
    from apple_cli.regions import label_from_curvature

    # a 27 mm sphere under D435-like noise reads close to the lip's 40 1/m
    pts = sphere_view(0.027, sigma=0.0023, n=3000, seed=3)
    plain, shipped, strict = (label_cloud(pts, confidence=c) for c in (0.0, 2.5, 3.5))
    assert (plain.curvature == strict.curvature).all()   # the margin moves the rule, not the fit
    assert (plain.label == label_from_curvature(plain.curvature, 25.0)).all()
    assert not (shipped.label & ~plain.label).any() and not (strict.label & ~shipped.label).any()
    assert strict.label.sum() < shipped.label.sum() < plain.label.sum()
    k, se = strict.curvature[strict.label], strict.curvature_se[strict.label]
    assert (k + 3.5 * se <= 40.0).all() and (k - 3.5 * se >= -10.0).all()
    with pytest.raises(RegionsError, match="confidence"):
        label_cloud(pts, confidence=-1.0)


def test_regions_cli_records_the_confidence(tmp_path):
    from apple_cli.regions import margins_for_noise

    write_ply(tmp_path / "in" / "apple.ply", PointCloud(sphere_view(0.027, sigma=0.0023, n=3000, seed=3)))
    out = tmp_path / "out"
    shares = {}
    for args, margins in ((["--confidence", "3.5"], "fixed"), (["--confidence", "2.5"], "fixed"), ([], "auto"),
                          (["--method", "paper"], None)):
        res = CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(out), *args])
        assert res.exit_code == 0, res.output
        pick = json.loads((out / "apple.pick.json").read_text())
        assert pick["margins"] == margins   # a new setting is redone, not reused
        if margins == "fixed":
            assert (pick["confidence"], pick["noise_floor"]) == (float(args[1]), 0.0)
        elif margins == "auto":   # what the noise gauge gave, recorded
            assert (pick["confidence"], pick["noise_floor"]) == margins_for_noise(pick["noise_mm"] / 1000.0)
        else:
            assert pick["confidence"] is None and pick["noise_floor"] is None
        shares[pick["confidence"] if margins == "fixed" else margins] = pick["suitable_fraction"]
    assert shares[3.5] < shares[2.5]
    res = CliRunner().invoke(cli, ["regions", str(tmp_path / "in"), "-o", str(out), "--confidence", "-1"])
    assert res.exit_code == 2


def test_default_margins_follow_the_noise_gauge():
    from apple_cli.regions import QUIET_FLOOR_TIMES_GAUGE_M, margins_for_noise

    assert margins_for_noise(1.4e-3) == (2.5, 0.0) == margins_for_noise(1.8e-3)
    assert margins_for_noise(1.1e-3) == pytest.approx((1.5, 0.7)) and margins_for_noise(0.2e-3) == (1.5, 1.71)
    # quieter, the floor times the gauge stays near 0.77 mm (what the floor adds to each error)
    for gauge in (0.45e-3, 0.5e-3, 0.6e-3, 0.7e-3, 0.8e-3, 0.95e-3, 1.1e-3):
        confidence, floor = margins_for_noise(gauge)
        assert confidence == 1.5 and floor * gauge == pytest.approx(QUIET_FLOOR_TIMES_GAUGE_M, rel=0.07)
    assert margins_for_noise(1.25e-3) == pytest.approx((2.0, 0.35))
    assert margins_for_noise(2.0e-3) == pytest.approx((2.0, 0.0)) and margins_for_noise(3e-3) == (1.5, 0.0)
    assert margins_for_noise(None) == (2.5, 0.0) and margins_for_noise(float("nan")) == (2.5, 0.0)
    # a quiet cloud (0.8 mm of depth noise; gauge 0.54 mm), one at the synth default's noise
    # (2.3 mm; 1.63 mm) and a loud one (3.5 mm; 2.46 mm): the default takes the gauge's margins
    # and labels and picks as if they had been given
    for sigma, expected in ((0.0008, (1.5, pytest.approx(1.45, abs=0.02))), (0.0023, (2.5, 0.0)),
                            (0.0035, (1.5, 0.0))):
        pts = sphere_view(0.03, sigma=sigma, n=4000, seed=2)
        auto = label_cloud(pts)
        assert (auto.confidence, auto.noise_floor) == margins_for_noise(auto.noise_m) == expected
        given = label_cloud(pts, confidence=auto.confidence, noise_floor=auto.noise_floor)
        assert (given.label == auto.label).all() and given.pick.index == auto.pick.index
        assert np.array_equal(given.curvature_se, auto.curvature_se, equal_nan=True)
    # the quiet cloud's floor is applied, not only recorded: it more than doubles the errors
    quiet = sphere_view(0.03, sigma=0.0008, n=4000, seed=2)
    no_floor = label_cloud(quiet, confidence=1.5, noise_floor=0.0)
    assert np.nanmedian(label_cloud(quiet).curvature_se) > 2 * np.nanmedian(no_floor.curvature_se)
    # one margin given: the other at its fixed default, not the gauge's
    alone = label_cloud(quiet, confidence=1.5)
    assert (alone.confidence, alone.noise_floor) == (1.5, 0.0)
    assert label_cloud(pts, method="paper").confidence is None


def test_evaluate_regions_on_synth_truth(synth_noisy):
    # the scores behind the README table, on one noisy scene: robust recovers the cheeks, the
    # paper's fit does not; on the truth's own noise-free points the radii are nearly exact
    from apple_cli.evaluate import evaluate_regions

    out, _ = synth_noisy
    bag = [out / "scene_0000.bag"]
    robust = evaluate_regions(bag, "robust")
    paper = evaluate_regions(bag, "paper")
    assert robust["apples"] >= 3 and robust["apples"] == paper["apples"]
    assert robust["balanced_accuracy"] > paper["balanced_accuracy"] + 0.15
    assert robust["radius_error_median"] < 0.2 < 0.4 < paper["radius_error_median"]
    assert robust["valid_pick_rate"] >= 2 / 3
    lo, hi = robust["valid_pick_rate_ci95"]
    assert lo < robust["valid_pick_rate"] <= hi <= 1
    # the rate split by full clearance adds back up to the whole
    share, n = robust["full_clearance_share"], robust["apples"]
    parts = [(share, robust["valid_pick_rate_full_clearance"]), (1 - share, robust["valid_pick_rate_relaxed"])]
    assert sum(w * (r or 0.0) for w, r in parts) == pytest.approx(robust["valid_pick_rate"])
    assert 0 < share and round(share * n) == pytest.approx(share * n)
    ceiling = evaluate_regions(bag, "robust", noise_free_points=True)
    assert ceiling["noise_free_points"] and ceiling["radius_error_median"] < 0.03
    assert ceiling["tpr"] > 0.95
    # the noise gauge: the synth model's 2.3 mm along the rays at 0.75 m (registered, cut to the
    # fits' normals) reads about 1.5 mm; a perfect sensor leaves only the apple's own misfit
    assert 1.2 < robust["noise_mm_median"] < 1.8 and ceiling["noise_mm_median"] < 0.1
    assert paper["noise_mm_median"] is None
    # the tool's path: checked by default against the other apples, and every pick here finds a
    # clear one; a tool wider than the scene finds every path blocked and keeps the unchecked
    # picks, flagged; a length of 0 checks nothing
    assert robust["corridor_blocked_share"] == 0.0
    unchecked = evaluate_regions(bag, "robust", tool_length_mm=0.0)
    shut = evaluate_regions(bag, "robust", tool_diameter_mm=1000.0)
    assert unchecked["corridor_blocked_share"] is None and shut["corridor_blocked_share"] == 1.0
    assert shut["valid_pick_rate"] == unchecked["valid_pick_rate"]
    assert shut["balanced_accuracy"] == unchecked["balanced_accuracy"] == robust["balanced_accuracy"]


def test_evaluate_regions_scores_only_the_cup_its_truth_is_for(synth_noisy, tmp_path):
    # synth's truth labels the surface under the 30 mm cup (15 mm patches); a 40 mm cup seals
    # on other surface, so its labels cannot be scored against that truth
    import shutil

    out, _ = synth_noisy
    r = CliRunner().invoke(cli, ["evaluate-regions", str(out / "scene_0000.bag"), "--cup-diameter-mm", "40"])
    lines = r.output.strip().splitlines()
    assert r.exit_code == 1 and len(lines) == 1
    assert lines[0].endswith("under a 30 mm cup (patches of 15 mm), not under a 40 mm one: score with "
                             "--cup-diameter-mm 30")
    # a truth that does not say its patch cannot be scored at all
    shutil.copy(out / "scene_0000.bag", tmp_path)
    shutil.copytree(out / "scene_0000.truth", tmp_path / "scene_0000.truth")
    summary = json.loads((tmp_path / "scene_0000.truth" / "truth.json").read_text())
    del summary["truth_patch_m"]
    (tmp_path / "scene_0000.truth" / "truth.json").write_text(json.dumps(summary))
    r = CliRunner().invoke(cli, ["evaluate-regions", str(tmp_path / "scene_0000.bag")])
    assert r.exit_code == 1 and r.output.strip().endswith("inconsistent synth truth (truth.json has no truth_patch_m)")


def test_truth_cut_clouds_of_recordings_named_alike_are_all_kept(tmp_path, synth_noisy, synth_noise_free):
    """evaluate-regions --write-clouds: two synth runs' scene_0000.bag wrote one set of names,
    the second over the first (116 of the 203 held-out clouds were left); each set now keeps
    its own names, as detect names them, and a rerun deletes what it did not write."""
    import shutil

    from apple_cli.evaluate import EvaluationError, write_oracle_clouds
    from apple_cli.ply import read_ply_source

    noisy, free = synth_noisy[0] / "scene_0000.bag", synth_noise_free[0] / "scene_0000.bag"
    out = tmp_path / "clouds"
    for recordings, folder in (([free], tmp_path / "alone"), ([noisy, free], out)):
        r = CliRunner().invoke(cli, ["evaluate-regions", *map(str, recordings), "--method", "robust",
                                     "--write-clouds", str(folder)])
        assert r.exit_code == 0, r.output
    alone = {p.name: read_ply(p).points for p in (tmp_path / "alone").iterdir()}
    names = sorted(p.name for p in out.iterdir())
    second = [n for n in names if n.startswith("scene_0000_bag_f000000_a")]
    assert len(second) == len(alone) >= 3 and len(names) - len(second) >= 3
    for name in second:  # the second recording's clouds, under detect's name for it
        np.testing.assert_array_equal(read_ply(out / name).points, alone[name.replace("_bag", "")])
        assert read_ply_source(out / name)["recording"] == "scene_0000_bag"
    # a recording that cannot be cut leaves the folder as it was
    (tmp_path / "lost").mkdir()
    shutil.copy(free, tmp_path / "lost")
    (out / "notes.txt").write_text("mine")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(EvaluationError):
        write_oracle_clouds([free, tmp_path / "lost" / "scene_0000.bag"], out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # a rerun on one recording: the other's clouds go, files not named as clouds stay
    write_oracle_clouds([free], out)
    assert sorted(p.name for p in out.iterdir()) == sorted([*alone, "notes.txt"])


def test_pick_jitter_between_frames(tmp_path, synth_noisy):
    # identical frames give identical picks; noisy frames move them by a measured amount
    from apple_cli.evaluate import evaluate_regions
    from apple_cli.synth import write_scene

    write_scene(tmp_path, 0, 11, 3, 3, 2, "bag", noise_scale=0.0)
    still = evaluate_regions([tmp_path / "scene_0000.bag"], groups=2)
    assert still["groups"] == 2 and still["pick_jitter_mm_median"] == 0.0
    out, _ = synth_noisy
    noisy = evaluate_regions([out / "scene_0000.bag"], groups=2)
    assert noisy["apples"] == 2 * evaluate_regions([out / "scene_0000.bag"])["apples"]
    assert 0.0 < noisy["pick_jitter_mm_median"] < 60.0


def test_closed_form_eigenvectors_and_batched_cholesky_match_lapack():
    from apple_cli.regions import cholesky_forward, cholesky_rows, cholesky_solve, smallest_eigenvectors

    rng = np.random.default_rng(5)
    # surface-like covariances in random orientations, plus degenerate ones (a line, a point)
    spread = rng.normal(size=(300, 40, 3)) * np.array([1.0, 0.4, 0.02])
    spread = spread @ np.linalg.qr(rng.normal(size=(300, 3, 3)))[0]
    cov = np.einsum("nki,nkj->nij", spread, spread) / 40
    cov[:5] = np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    cov[5:10] = 0.0
    vec = smallest_eigenvectors(cov)
    assert np.allclose(np.linalg.norm(vec, axis=1), 1.0)
    lapack = np.linalg.eigh(cov[10:])[1][:, :, 0]
    assert np.abs(np.abs(np.einsum("ij,ij->i", vec[10:], lapack)) - 1).max() < 1e-12
    assert np.allclose(np.einsum("nij,nj->ni", cov[:5], vec[:5]), 0.0, atol=1e-12)  # in the null space

    a = rng.normal(size=(200, 6, 9))
    G = a @ np.swapaxes(a, 1, 2)
    b = rng.normal(size=(200, 6))
    L = cholesky_rows(G)
    assert np.allclose(cholesky_solve(L, b), np.linalg.solve(G, b[:, :, None])[:, :, 0], rtol=1e-9, atol=1e-12)
    quad = np.einsum("ni,ni->n", b, np.linalg.solve(G, b[:, :, None])[:, :, 0])
    assert np.allclose((cholesky_forward(L, b) ** 2).sum(axis=1), quad, rtol=1e-9)
    G[0] = -np.eye(6)  # not positive definite: NaN for that one, the others unharmed
    L = cholesky_rows(G)
    assert np.isnan(L[:, :, 0]).any() and np.isfinite(L[:, :, 1:]).all()


def _exhaustive_pick(points, label, normal, margin_m, preferred):
    """choose_pick's rule with every candidate's clearance measured (no refit)."""
    from scipy.spatial import cKDTree

    from apple_cli.regions import PICK_CLEARANCE_WEIGHT, _silhouette_distance

    idx = np.nonzero(label)[0]
    clearance = cKDTree(points[~label]).query(points[idx])[0]
    clearance = np.minimum(clearance, _silhouette_distance(points, points[idx]))
    view = points[idx] / np.linalg.norm(points[idx], axis=1, keepdims=True)
    facing = np.einsum("ij,ij->i", -normal[idx], view)
    needs = [margin_m]
    while needs[-1] > 0.002:
        needs.append(needs[-1] / 2)
    for pool in (preferred[idx], np.ones(len(idx), bool)):
        for need in needs:
            ok = pool & (clearance >= need)
            if ok.any():
                score = facing + PICK_CLEARANCE_WEIGHT * np.minimum(clearance, 2 * margin_m) / margin_m
                score[~ok] = -np.inf
                return int(idx[np.argmax(score)])
    return -1


@pytest.mark.parametrize("seed, blobs, share", [(0, 1, 0.0), (1, 4, 0.02), (2, 7, 0.3), (3, 10, 1.0),
                                               (4, 13, 0.5), (5, 16, 0.05), (6, 150, 0.5), (7, 400, 0.0)])
def test_pick_measuring_clearance_lazily_chooses_as_measuring_all(seed, blobs, share):
    from apple_cli.regions import choose_pick

    rng = np.random.default_rng(seed)
    pts = sphere_view(0.035, n=5000, sigma=0.001, seed=seed)
    normal = (pts - np.array([0.01, -0.02, 0.75])) / 0.035
    # unsuitable blobs (many small ones leave no 10 mm clearance anywhere), and a preferred
    # subset that may not exist
    centres = pts[rng.choice(len(pts), blobs)]
    dist = np.min(np.linalg.norm(pts[:, None] - centres[None], axis=2), axis=1)
    label = dist > (rng.uniform(0.003, 0.012) if blobs < 100 else 0.001)
    preferred = label & (rng.random(len(pts)) < share)
    pick = choose_pick(pts, label, normal, np.full(len(pts), 0.035), 0.01, preferred=preferred)
    assert pick.index == _exhaustive_pick(pts, label, normal, 0.01, preferred)


def test_radius_pairs_widen_their_indices_when_int32_could_overflow():
    from scipy.spatial import cKDTree

    from apple_cli.regions import radius_pairs

    pts = np.random.default_rng(2).random((50_000, 3))   # 50,000 x 50,000 possible pairs > 2^31
    idx, splits, _ = radius_pairs(pts, 0.01)
    assert idx.dtype == np.int64 and splits.dtype == np.int64
    assert splits[-1] == cKDTree(pts).query_ball_point(pts, 0.01, return_length=True).sum()
    small_idx, small_splits, _ = radius_pairs(pts[:1000], 0.05)
    assert small_idx.dtype == np.int32 and small_splits.dtype == np.int32


def test_regions_reuses_only_outputs_of_this_version(tmp_path):
    # a pick.json newer than its cloud is reused when made with the same settings by this
    # version; one from another version (an upgrade) is redone
    from apple_cli import __version__

    write_ply(tmp_path / "in" / "apple.ply", PointCloud(sphere_view(0.035, n=1500, seed=2)))
    out = tmp_path / "out"
    args = ["regions", str(tmp_path / "in"), "-o", str(out)]
    assert CliRunner().invoke(cli, args).exit_code == 0
    pick_file = out / "apple.pick.json"
    doc = json.loads(pick_file.read_text())
    assert doc["version"] == __version__ and doc["suitable_fraction"] == 1.0
    for version, reused in ((__version__, True), ("0.0.1", False)):
        pick_file.write_text(json.dumps({**doc, "version": version, "suitable_fraction": -1.0}))
        assert CliRunner().invoke(cli, args).exit_code == 0
        row = (out / "regions.csv").read_text().splitlines()[1].split(",")
        assert (float(row[3]) == -1.0) == reused
    assert json.loads(pick_file.read_text())["version"] == __version__


def test_wilson_interval_of_a_pick_rate():
    from apple_cli.evaluate import wilson_interval

    # 195 of 203 (the held-out first frames): 96.1 %, yet 95 % is inside the interval
    assert wilson_interval(195, 203) == pytest.approx([0.9240, 0.9799], abs=2e-4)
    assert wilson_interval(0, 10) == pytest.approx([0.0, 0.2775], abs=2e-4)  # the textbook value
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)


def test_noise_floor_widens_the_margins_by_the_residual(tmp_path):
    from apple_cli.regions import smoothed_curvature

    # noise-free: only the quadric's misfit to a sphere (0.05 mm) leaves a residual, so the floor
    # barely moves the margins: a sphere just flatter than the lip stays wholly suitable, and no
    # point of a sphere just rounder than it becomes suitable
    for R in (0.024, 0.026):
        clean = sphere_view(R)
        plain, floored = label_cloud(clean, noise_floor=0.0).label, label_cloud(clean, noise_floor=0.7).label
        assert not (floored & ~plain).any() and (R < 0.025 or floored.all())
    # noisy: every error grows by at least the floor, 0.7 x the residual SD / (D_s/2)^2
    noisy = sphere_view(0.035, sigma=0.0015, seed=3)
    _, se0, _, noise = smoothed_curvature(noisy, 0.015)
    _, se1, _, _ = smoothed_curvature(noisy, 0.015, noise_floor=0.7)
    ok = np.isfinite(se0)
    assert np.all(se1[ok] >= se0[ok]) and np.median(se1[ok]) > 0.7 * 0.5 * noise / 0.015 ** 2
    # at one confidence a wider margin can only take seats away, never add one
    wider, plain = label_cloud(noisy, noise_floor=0.7).label, label_cloud(noisy, noise_floor=0.0).label
    assert not (wider & ~plain).any() and wider.sum() < plain.sum()
    with pytest.raises(RegionsError, match="noise floor must be >= 0"):
        label_cloud(noisy, noise_floor=-1)
    # the CLI records it, and a run with another floor redoes the file
    from apple_cli.ply import PointCloud, write_ply

    write_ply(tmp_path / "in" / "apple.ply", PointCloud(noisy))
    args = ["regions", str(tmp_path / "in"), "-o", str(tmp_path / "out")]
    for extra, floor in ((["--noise-floor", "0.7", "--confidence", "1.5"], 0.7), (["--confidence", "2.5"], 0.0)):
        assert CliRunner().invoke(cli, args + extra).exit_code == 0
        pick = json.loads((tmp_path / "out" / "apple.pick.json").read_text())
        assert pick["noise_floor"] == floor and pick["margins"] == "fixed"


def test_pose_in_frame_refuses_what_is_not_rigid():
    # a ROS node hands tf2's matrix straight to the library: the same checks as --camera-to-base
    from apple_cli.camera import CameraError, pose_in_frame, quaternion_to_rotation

    turn = np.eye(4)
    turn[:3, :3] = quaternion_to_rotation([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 degrees about z
    turn[:3, 3] = [0.1, 0.2, 0.3]
    pose = pose_in_frame(turn, [1.0, 0, 0], [0, 0, 1.0], [0, 0, 0, 1.0])
    assert np.allclose(pose["position"], [0.1, 1.2, 0.3]) and np.allclose(pose["approach"], [0, 0, 1])
    assert np.allclose(pose["orientation_xyzw"], [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    for bad, message in ((np.diag([1.0, -1.0, 1.0, 1.0]), "a mirror"), (np.eye(3), "shape (3, 3)"),
                         (np.diag([1.0, 1.0, np.nan, 1.0]), "NaN"), (np.diag([2.0, 1.0, 1.0, 1.0]), "not a rigid")):
        with pytest.raises(CameraError, match=re.escape(message)):
            pose_in_frame(bad, [0, 0, 1.0], [0, 0, 1.0], [0, 0, 0, 1.0])


def test_pick_orientation_is_the_approach_with_the_cameras_x_laid_across_it():
    from apple_cli.camera import quaternion_to_rotation
    from apple_cli.regions import approach_quaternion

    rng = np.random.default_rng(7)
    approaches = np.vstack([rng.normal(size=(200, 3)), [[0, 0, 1], [1, 0, 0], [-0.95, 0.1, 0.3]]])
    for a in approaches:
        q = approach_quaternion(3.0 * a)  # any length
        r = quaternion_to_rotation(q)
        z = a / np.linalg.norm(a)
        ref = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
        x = ref - z * (ref @ z)
        assert q[3] >= 0 and np.allclose(r.T @ r, np.eye(3), atol=1e-12) and np.linalg.det(r) > 0
        assert np.allclose(r[:, 2], z, atol=1e-12) and np.allclose(r[:, 0], x / np.linalg.norm(x), atol=1e-12)
    # straight into the image: the tool's axes are the camera's
    assert np.allclose(approach_quaternion(np.array([0.0, 0.0, 1.0])), [0, 0, 0, 1], atol=1e-12)
