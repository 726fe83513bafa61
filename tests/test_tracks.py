"""apples.csv: each apple followed over its recording's frames, and one pick per apple."""

import csv
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from apple_cli.cli import cli
from apple_cli.stage_tables import APPLES_COLUMNS
from apple_cli.tracks import apple_picks, track_apples


FRAME_NS = 33_333_333  # 30 frames/s


def row(recording, frame, apple, centroid, status="ok", full=1, pick=None, camera_to_base=None):
    """A regions row as track_apples reads it; the pick 10 mm in front of the centroid."""
    x, y, z = pick if pick is not None else np.asarray(centroid) - [0, 0, 0.01]
    return {"cloud": f"{recording}_f{frame:06d}_a{apple:02d}.ply", "recording": recording, "frame": frame,
            "apple": apple, "centroid": list(map(float, centroid)), "status": status, "full_clearance": full,
            "corridor_clear": None, "x": x, "y": y, "z": z, "camera_to_base": camera_to_base,
            "stamp_ns": 1000 + frame * FRAME_NS}


def test_apples_on_a_moving_belt_keep_their_numbers():
    # four apples 80 mm apart ride a belt 20 mm a frame in x (0.6 m/s at 30 frames/s), their
    # centroids 2 mm off at random; detect numbers them by score, differently in each frame; the
    # last is picked off after frame 2, and a new one comes into view 80 mm behind it at frame 3
    rng = np.random.default_rng(1)
    rows, truth = [], []
    for frame in range(6):
        here = [(k, [-0.12 + 0.08 * k + 0.02 * frame, 0.0, 0.75]) for k in range(4) if not (k == 0 and frame > 2)]
        if frame >= 3:
            here.append((4, [-0.20 + 0.02 * frame, 0.0, 0.75]))
        for index, (k, c) in enumerate(sorted(here, key=lambda _: rng.random())):
            rows.append(row("belt", frame, index, np.add(c, rng.normal(0, 0.002, 3))))
            truth.append(k)
    tracks = track_apples(rows)
    # the same apple keeps one number, and no number is given to two apples
    pairs = set(zip(truth, tracks))
    assert len(pairs) == 5 == len({t for _, t in pairs})
    apples = apple_picks(rows, tracks)
    assert [a["track"] for a in apples] == [0, 1, 2, 3, 4]
    assert [a["frames_seen"] for a in apples] == [truth.count(k) for k, _ in sorted(pairs, key=lambda p: p[1])]
    # each apple's pick is from the latest frame it was seen in (the belt has moved it since)
    assert all(a["frame"] == a["last_frame"] for a in apples)
    # and each says how fast the belt takes it: 0.6 m/s along x, to within the centroids' noise
    # (2 mm over 3-6 frames 33 ms apart: a standard error of 14-42 mm/s)
    for a in apples:
        assert a["vx"] == pytest.approx(0.6, abs=0.15) and abs(a["vy"]) < 0.15 and abs(a["vz"]) < 0.15, a
        assert a["base_vx"] is None  # no camera-to-base transform
    # without stamps (or one frame) it cannot be said
    (a,) = apple_picks([{**r, "stamp_ns": None} for r in rows[:1]], [0])
    assert (a["vx"], a["vy"], a["vz"]) == (None, None, None)
    # a ROS node follows them live, frame by frame, to the same numbers
    from apple_cli.tracks import AppleTracker

    tracker, live = AppleTracker(), []
    for frame in range(6):
        here = sorted((r for r in rows if r["frame"] == frame), key=lambda r: r["apple"])
        numbers = tracker.update([r["centroid"] for r in here])
        live += [n for _, n in sorted(zip([r["apple"] for r in here], numbers))]
    by_frame = [t for _, t in sorted(zip([(r["frame"], r["apple"]) for r in rows], tracks))]
    assert live == by_frame and tracker.update([]) == []


def test_the_velocity_is_the_apple_centres_not_the_seen_sides():
    # the visible points' centroid lies between an apple's centre and the camera, and turns with
    # the line of sight as the apple crosses the view: on a belt it moves slower than the apple.
    # The sphere through the points keeps to the centre (a cap seen from the camera, noise-free)
    from apple_cli.clouds import fit_sphere
    from apple_cli.pipeline import cloud_centre, cloud_centroid

    rng = np.random.default_rng(0)
    rows = []
    for frame in range(5):
        centre = np.array([-0.1 + 0.02 * frame, 0.01, 0.75])  # 0.6 m/s across the view
        d = rng.normal(size=(6000, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        cap = centre + 0.035 * d[np.einsum("ij,ij->i", d, centre + 0.035 * d) < 0]  # what the camera sees
        found, radius = fit_sphere(cap)
        assert np.allclose(found, centre, atol=1e-9) and radius == pytest.approx(0.035, rel=1e-9)
        rows.append({**row("belt", frame, 0, cloud_centroid(cap)), "centre": cloud_centre(cap)})
    tracks = track_apples(rows)
    assert tracks == [0] * 5
    (a,) = apple_picks(rows, tracks)
    assert [a["vx"], a["vy"], a["vz"]] == pytest.approx([0.02 / (FRAME_NS * 1e-9), 0, 0], abs=1e-6)
    # by the centroids alone (a pick.json from before 0.2.14) it reads slow
    (old,) = apple_picks([{**r, "centre": None} for r in rows], tracks)
    assert old["vx"] < 0.98 * a["vx"]
    # too few points say nothing
    assert fit_sphere(cap[:19]) == (None, pytest.approx(float("nan"), nan_ok=True)) and cloud_centre(cap[:19]) is None
    # nor do points that fix no sphere: one spot (a radius of 468 mm before), a line, a plane
    grid = np.stack(np.meshgrid(np.linspace(-0.02, 0.02, 6), np.linspace(-0.02, 0.02, 6)), -1).reshape(-1, 2)
    for flat in (np.tile([0.0, 0.0, 0.7], (50, 1)), np.c_[np.linspace(-0.03, 0.03, 50), np.zeros(50), np.full(50, 0.7)],
                 np.c_[grid, 0.7 + 0.3 * grid[:, 0]]):
        assert fit_sphere(flat)[0] is None and np.isnan(fit_sphere(flat)[1]) and cloud_centre(flat) is None


def test_the_velocity_is_the_belts_latest():
    # an indexing conveyor moves an apple 20 mm a frame (0.6 m/s) for frames 0-4, then stops it:
    # the robot will find it still (the line over all 9 frames read 0.30 m/s before 0.2.15); one
    # that starts at frame 4 moves at 0.6 m/s from then
    from apple_cli.tracks import apple_velocity, steady_since

    rng = np.random.default_rng(3)
    for profile, speed in ((lambda f: min(f, 4), 0.0), (lambda f: max(0, f - 4), 0.6)):
        rows = [{**row("b", f, 0, [0, 0, 0.7]), "centre": [0.02 * profile(f) + rng.normal(0, 0.0005), 0, 0.72]}
                for f in range(9)]
        v = apple_velocity(rows)["camera"]
        assert v == pytest.approx([speed, 0, 0], abs=0.03), v
    # a steady apple keeps every sighting; a stop needs three sightings since to be told; one
    # stray position in the last frame (15 mm off) leaves every sighting to the line
    t = np.arange(6) / 30.0
    steady = np.outer(t, [0.6, 0, 0])
    assert steady_since(t, steady + rng.normal(0, 0.001, (6, 3))) == 0
    assert steady_since(t, np.c_[np.minimum(t, t[2]), 0 * t, 0 * t]) == 2
    assert steady_since(t, np.c_[np.minimum(t, t[4]), 0 * t, 0 * t]) == 0
    assert steady_since(t, steady + np.array([[0, 0, 0]] * 5 + [[0, 0, 0.015]])) == 0
    assert steady_since(t[:2], np.zeros((2, 3))) == 0


def test_a_still_row_keeps_its_numbers_when_one_apple_goes_and_one_comes():
    # five still apples 90 mm apart; after frame 2 the first is picked off and a new one is put
    # down 90 mm behind the last. Before, a pair beyond the gate counted in the assignment at its
    # distance, and pairing each apple with its neighbour cost about as much as pairing the new
    # one with the apple gone: the row's numbers shifted by one
    rng = np.random.default_rng(3)
    rows, truth = [], []
    for frame in range(6):
        here = [(k, [0.09 * k - 0.18, 0.0, 0.75]) for k in range(5) if not (k == 4 and frame > 2)]
        if frame > 2:
            here.append((5, [-0.27, 0.0, 0.75]))
        for index, (k, c) in enumerate(here):
            rows.append(row("row", frame, index, np.add(c, rng.normal(0, 0.002, 3))))
            truth.append(k)
    pairs = set(zip(truth, track_apples(rows)))
    assert len(pairs) == 6 == len({t for _, t in pairs})


def test_a_belt_faster_than_the_gate_is_followed_from_its_first_frames():
    # four apples 80-100 mm apart ride a belt 50 mm a frame (1.5 m/s at 30 frames/s, or 0.3 m/s
    # at 6), beyond the 30 mm an apple alone is followed; one apple is missed in frame 1, before
    # its velocity was measured, and one comes into view at frame 2. The scene moved as one: the
    # common shift matches them (before: every cloud was an apple of its own)
    rng = np.random.default_rng(5)
    start = [-0.14, -0.05, 0.05, 0.13]
    rows, truth = [], []
    for frame in range(6):
        here = [(k, [x + 0.05 * frame, 0.01 * k, 0.75]) for k, x in enumerate(start) if (k, frame) != (2, 1)]
        if frame >= 2:
            here.append((4, [-0.23 + 0.05 * frame, 0.0, 0.75]))
        for index, (k, c) in enumerate(sorted(here, key=lambda _: rng.random())):
            rows.append(row("belt", frame, index, np.add(c, rng.normal(0, 0.002, 3))))
            truth.append(k)
    pairs = set(zip(truth, track_apples(rows)))
    assert len(pairs) == 5 == len({t for _, t in pairs})
    # one apple alone moving as far is another apple: nothing says the scene moved
    alone = [row("one", frame, 0, [0.05 * frame, 0, 0.75]) for frame in range(3)]
    assert track_apples(alone) == [0, 1, 2]


def test_an_apple_is_not_followed_past_the_gate_or_a_long_gap():
    rows = [row("r", 0, 0, [0, 0, 0.7]), row("r", 1, 0, [0.031, 0, 0.7]),  # moved 31 mm: another apple
            row("r", 2, 0, [0.031, 0, 0.7]), row("r", 5, 0, [0.031, 0, 0.7])]  # nothing seen in 3-4
    assert track_apples(rows) == [0, 1, 1, 1]  # unseen in two frames, max_gap: still followed
    # frames without clouds count (before 0.2.15 frame 9 was the next frame after 5, and followed)
    rows += [row("r", 9, 0, [0.031, 0, 0.7])]
    assert track_apples(rows)[4:] == [2]
    rows += [row("r", 10, 0, [0.5, 0, 0.7])] + [row("r", f, 1, [0.2, 0, 0.7]) for f in (11, 12, 13)]
    rows += [row("r", 14, 0, [0.031, 0, 0.7])]  # unseen in frames 10-13, each with clouds: a new apple
    assert track_apples(rows)[5:] == [3, 4, 4, 4, 5]
    # clouds of other recordings, or without a source or points, are not followed
    other = [row("s", 0, 0, [0, 0, 0.7]), {**row("", 0, 0, [0, 0, 0.7]), "recording": None},
             {**row("r", 12, 0, [0, 0, 0.7]), "centroid": None}]
    assert track_apples(other) == [0, None, None]
    # each of those is an apple of its own, in its recording's place (the rows' order)
    apples = apple_picks(other, track_apples(other))
    assert [(a["recording"], a["track"], a["frames_seen"]) for a in apples] == [("s", 0, 1), (None, None, 1),
                                                                                ("r", None, 1)]


def test_frames_are_counted_in_the_recordings_steps():
    # detect --every 3 (or --fuse 3) numbers the frames 3 apart, the recording's step: an apple
    # moving 20 mm a step, unseen in two steps, is looked for 60 mm on (before 0.2.15: 20 mm on)
    every = [row("e", 3 * f, 0, [0.02 * f, 0, 0.7]) for f in (0, 1, 2, 5)]
    assert track_apples(every) == [0] * 4
    # frames the camera dropped leave no gap in detect's numbers, only in the stamps
    dropped = [{**row("d", k, 0, [0.02 * f, 0, 0.7]), "stamp_ns": 1000 + f * FRAME_NS} for k, f in enumerate((0, 1, 2, 5))]
    assert track_apples(dropped) == [0] * 4
    # stamps that say nothing (missing, or not increasing) leave the frame numbers to count by
    assert track_apples([{**r, "stamp_ns": None} for r in dropped]) == [0, 0, 0, 1]
    assert track_apples([{**r, "stamp_ns": 1000} for r in every]) == [0] * 4
    # two frames stamped close together by accident do not make every other gap look long
    from apple_cli.tracks import frame_steps

    assert frame_steps([0, 33, 34, 66, 100, 166]) == [1, 1, 1, 1, 1, 2]
    assert frame_steps([5]) == [1] and frame_steps([]) == []


def test_a_belt_that_stops_or_starts_keeps_its_apples_numbers():
    # an indexing conveyor: four apples 85 mm apart move 25 mm a frame, then stand still from
    # frame 4; apple 1 is missed in frame 4. It moves on as the others do (it stops with them),
    # not at its own last velocity (before 0.2.15 it was looked for 50 mm on in frame 5, and was
    # a new apple)
    xs = [-0.13, -0.045, 0.04, 0.125]
    rows, truth = [], []
    for frame in range(7):
        for k, x in enumerate(xs):
            if (k, frame) != (1, 4):
                rows.append(row("stops", frame, k, [x + 0.025 * min(frame, 3), 0, 0.75]))
                truth.append(k)
    assert track_apples(rows) == truth
    # the same apples stand still until frame 3, then move 25 mm a frame; apple 2 reads 6 mm on
    # at frame 3, 31 mm from where it was: the other three say the scene moved 25 mm, so it is
    # looked for there (before 0.2.15 it was a new apple)
    rows = [row("starts", frame, k, [x + 0.025 * max(0, frame - 2) + 0.006 * ((k, frame) == (2, 3)), 0, 0.75])
            for frame in range(6) for k, x in enumerate(xs)]
    assert track_apples(rows) == [0, 1, 2, 3] * 6


def test_a_live_tracker_counts_the_frames_it_was_not_given():
    from apple_cli.tracks import AppleTracker

    # update(..., step=3) is two frames without clouds and this one
    skipped, empty = AppleTracker(), AppleTracker()
    for tracker in (skipped, empty):
        tracker.update([[0, 0, 0.7], [0.1, 0, 0.7]])
        tracker.update([[0.02, 0, 0.7], [0.12, 0, 0.7]])
    empty.update([]), empty.update([])
    assert skipped.update([[0.08, 0, 0.7], [0.18, 0, 0.7]], step=3) == empty.update([[0.08, 0, 0.7], [0.18, 0, 0.7]])
    assert skipped.update([[0.1, 0, 0.7]]) == [0]
    for bad in (0, -1, 1.5):
        with pytest.raises(ValueError, match="step must be"):
            AppleTracker().update([], step=bad)


def test_a_camera_on_the_arm_follows_apples_in_the_base_frame():
    # the camera moves 200 mm a frame in x over still apples (the arm goes from view to view): in
    # its own frame they move the other way, farther than a belt would take them; in the base
    # frame they stand still
    rows = []
    for frame in range(4):
        pose = np.eye(4)
        pose[0, 3] = 0.2 * frame
        for k in range(3):
            rows.append(row("arm", frame, k, [0.09 * k - 0.2 * frame, 0, 0.7], camera_to_base=pose.tolist()))
    assert track_apples(rows) == [0, 1, 2] * 4
    assert track_apples([{**r, "camera_to_base": None} for r in rows]) != [0, 1, 2] * 4
    # still in the base frame, at 6 m/s the other way in the camera's
    for a in apple_picks(rows, track_apples(rows)):
        assert [a["base_vx"], a["base_vy"], a["base_vz"]] == pytest.approx([0, 0, 0], abs=1e-9)
        assert [a["vx"], a["vy"], a["vz"]] == pytest.approx([-0.2 / (FRAME_NS * 1e-9), 0, 0], rel=1e-9)


def test_each_apple_takes_its_best_pick():
    c = [0, 0, 0.7]
    rows = [row("r", 0, 0, c, full=1), row("r", 1, 0, c, full=0), row("r", 2, 0, c, status="no-suitable-region",
                                                                           full=None)]
    (a,) = apple_picks(rows, track_apples(rows))
    # a pick before none, and one with its full clearance before a later relaxed one
    assert (a["cloud"], a["frames_seen"], a["first_frame"], a["last_frame"]) == ("r_f000000_a00.ply", 3, 0, 2)
    assert a["pick_spread_mm"] == pytest.approx(0.0)
    rows[1]["x"] += 0.02
    (a,) = apple_picks(rows, track_apples(rows))
    assert a["pick_spread_mm"] == pytest.approx(20.0)
    (a,) = apple_picks(rows[2:], track_apples(rows[2:]))
    assert a["status"] == "no-suitable-region" and a["pick_spread_mm"] is None


def test_regions_writes_one_row_per_apple_of_the_sample_recordings(tmp_path):
    src = Path(__file__).resolve().parents[1] / "sample_data"
    det, reg = tmp_path / "det", tmp_path / "reg"
    r = CliRunner().invoke(cli, ["detect", str(src / "scene_0000.bag"), str(src / "scene_0001.bag"), "-o", str(det),
                                 "--detector", "color"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["regions", str(det), "-o", str(reg), "--camera-to-base", str(src / "hand_eye.yaml")])
    assert r.exit_code == 0, r.output
    clouds = list(csv.DictReader(open(reg / "regions.csv")))
    apples = list(csv.DictReader(open(reg / "apples.csv")))
    assert r.output.endswith(f"; {len(apples)} apple(s) over the frames (apples.csv) -> {reg}\n")
    assert list(apples[0]) == APPLES_COLUMNS
    # the sample scenes are still, two frames each: every apple is seen in both, with its number
    # in every frame's row of regions.csv
    assert len(apples) * 2 == len(clouds) and all(a["frames_seen"] == "2" for a in apples)
    for a in apples:
        mine = [c for c in clouds if (c["recording"], c["track"]) == (a["recording"], a["track"])]
        assert sorted(c["frame"] for c in mine) == ["0", "1"]
        chosen = next(c for c in mine if c["cloud"] == a["cloud"])
        assert all(a[k] == chosen[k] for k in APPLES_COLUMNS if k in chosen)
        assert a["base_frame"] == "base_link" and a["base_x"] != ""
        # the scenes are still: their velocity is the noise of the clouds' centres over two frames
        # 33 ms apart (a few mm along the line of sight), tens of mm/s, in either frame
        v = [float(a[k]) for k in ("vx", "vy", "vz")]
        assert 0 < np.linalg.norm(v) < 0.15
        assert np.linalg.norm([float(a[k]) for k in ("base_vx", "base_vy", "base_vz")]) == pytest.approx(
            np.linalg.norm(v), abs=2e-6)
    # report counts them per recording (before: only detections, one per apple and frame)
    r = CliRunner().invoke(cli, ["report", str(det), str(reg), "-o", str(tmp_path / "rep"), "--no-figures"])
    assert r.exit_code == 0, r.output
    summary = list(csv.DictReader(open(tmp_path / "rep" / "summary.csv")))
    assert [(s["recording"], int(s["apples_tracked"]), int(s["apples"])) for s in summary] == [
        (name, sum(a["recording"] == name for a in apples), 2 * sum(a["recording"] == name for a in apples))
        for name in ("scene_0000", "scene_0001")]


def test_apples_on_a_rendered_belt_are_followed_at_its_speed(tmp_path):
    # a synth scene rendered frame by frame on a belt at 1.5 m/s (50 mm a frame, farther than an
    # apple alone is followed), through detect and regions: each apple is one row of apples.csv
    # (before 0.2.14: nearly every cloud its own), at the belt's speed within 2.5 % (by the
    # centroid it read 3.5 % slow)
    from apple_cli.synth.scene import write_belt_recording

    velocity, count = write_belt_recording(tmp_path / "belt", 16, 1.5, frames=6)
    assert np.linalg.norm(velocity) == pytest.approx(1.5)
    for args in (["detect", tmp_path / "belt", "-o", tmp_path / "det", "--detector", "color"],
                 ["regions", tmp_path / "det", "-o", tmp_path / "reg"]):
        r = CliRunner().invoke(cli, list(map(str, args)))
        assert r.exit_code == 0, r.output
    clouds = list(csv.DictReader(open(tmp_path / "reg" / "regions.csv")))
    apples = list(csv.DictReader(open(tmp_path / "reg" / "apples.csv")))
    assert len(clouds) > 3 * count and len(apples) == count == 6
    for a in apples:
        v = np.array([float(a[k]) for k in ("vx", "vy", "vz")])
        assert v @ velocity / (velocity @ velocity) == pytest.approx(1.0, abs=0.025), a
        assert np.linalg.norm(v - velocity) < 0.06


def test_a_frame_the_camera_dropped_does_not_split_the_apples_of_a_rendered_belt(tmp_path):
    # the same belt at 1.5 m/s, seed 14 (three apples, some leaving the view), frame 2 never
    # recorded: detect numbers the frames 0-4, and only the stamps show the gap, over which the
    # apples moved 100 mm (before 0.2.15: six apples of the three)
    from apple_cli.synth.scene import write_belt_recording

    _, count = write_belt_recording(tmp_path / "belt", 14, 1.5, frames=6, dropped=(2,))
    for args in (["detect", tmp_path / "belt", "-o", tmp_path / "det", "--detector", "color"],
                 ["regions", tmp_path / "det", "-o", tmp_path / "reg"]):
        r = CliRunner().invoke(cli, list(map(str, args)))
        assert r.exit_code == 0, r.output
    clouds = list(csv.DictReader(open(tmp_path / "reg" / "regions.csv")))
    assert sorted({int(c["frame"]) for c in clouds}) == [0, 1, 2, 3, 4] and len(clouds) > 2 * count
    apples = list(csv.DictReader(open(tmp_path / "reg" / "apples.csv")))
    assert len(apples) == count == 3
