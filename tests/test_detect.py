"""detect: boxes, masks and clouds against synth truth, both containers, fusion, bad models,
plain images and the real fixture."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from apple_cli.cli import cli
from apple_cli.clouds import fit_table_plane
from apple_cli.detect.mask import masks_in_boxes
from apple_cli.detect.stage import DetectOptions, detect_batch, fuse_depths
from apple_cli.evaluate import evaluate_detections
from apple_cli.ply import read_ply
from conftest import FIXTURE, fixture_depth_frames, real


def run_detect(args):
    r = CliRunner().invoke(cli, ["detect", *map(str, args)])
    assert r.exit_code == 0, r.output
    return r


def rows(out):
    with open(out / "detections.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("container", ["bag", "mcap"])
def test_color_detector_finds_every_synth_apple(synth_noisy, tmp_path, container):
    src, summary = synth_noisy
    rec = src / "scene_0000.bag" if container == "bag" else src / "scene_0000"
    run_detect([rec, "-o", tmp_path, "--detector", "color"])
    score = evaluate_detections(tmp_path)
    assert score["recall"] == 1.0 and score["precision"] == 1.0
    assert score["mask_iou_median"] > 0.9
    assert score["centroid_xy_error_mm_median"] < 10.0
    assert score["clouds_over_5pct_table"] == 0
    got = rows(tmp_path)
    assert [r["frame"] for r in got] == ["0"] * (len(got) // 2) + ["1"] * (len(got) // 2)
    cloud = read_ply(tmp_path / got[0]["cloud"])
    assert len(cloud) == int(got[0]["n_points"]) and cloud.colors is not None
    assert cloud.points.dtype == np.float64 and 0.5 < cloud.points[:, 2].mean() < 0.9
    mask = __import__("cv2").imread(str(tmp_path / "masks" / "scene_0000_f000000.png"), -1)
    assert mask.dtype == np.uint8 and set(np.unique(mask)) == set(range(len(got) // 2 + 1))
    cam = json.loads((tmp_path / "camera.json").read_text())
    assert cam["color_intrinsics"]["fx"] == pytest.approx(613.2037) and cam["depth_units"] == pytest.approx(0.001)


def test_synth_truth_folders_among_the_inputs_are_skipped(synth_noisy, tmp_path):
    # `synth OUT` then `detect OUT/*`: the truth folder's masks.png was read as a photo, and
    # evaluate-detect then refused the output
    src, summary = synth_noisy
    r = run_detect([src / "scene_0000", src / "scene_0000.truth", "-o", tmp_path, "--detector", "color",
                    "--frames", "0:1"])
    assert f"Warning: skipped 1 synth ground-truth folder(s) ({src / 'scene_0000.truth'})" in r.stderr
    assert list(json.loads((tmp_path / "camera.json").read_text())["recordings"]) == ["scene_0000"]
    assert evaluate_detections(tmp_path)["recall"] == 1.0
    for command in ("detect", "evaluate-regions"):
        alone = CliRunner().invoke(cli, [command, str(src / "scene_0000.truth"), "-o", str(tmp_path / "x")]
                                   if command == "detect" else [command, str(src / "scene_0000.truth")])
        assert alone.exit_code == 2 and "is synth's ground truth, not a recording" in alone.output, alone.output
    assert not (tmp_path / "x").exists()
    # from Python, detect_batch does not take it for a folder of photos either: the reader refuses it
    results, failures = detect_batch([src / "scene_0000.truth"], tmp_path / "lib", DetectOptions(detector="color"))
    assert len(failures) == 1 and "synth's ground truth, not a recording" in failures[0].message, failures


def test_a_rerun_leaves_no_files_of_the_last_one(tmp_path):
    # regions labels every cloud in clouds/, and report and evaluate-detect count a recording's
    # frames by its masks: what an earlier run into the same folder wrote and this one does not
    # list must go (a narrower --frames, a recording no longer given), and a cached part whose
    # clouds are gone is made again
    sample = Path(__file__).resolve().parents[1] / "sample_data"
    bags, out = [str(sample / "scene_0000.bag"), str(sample / "scene_0001.bag")], tmp_path / "det"
    run_detect([*bags, "-o", out, "--detector", "color"])
    both = sorted(p.name for p in (out / "clouds").iterdir())
    assert {n[:10] for n in both} == {"scene_0000", "scene_0001"}
    assert len(list((out / "masks").iterdir())) == 4
    (out / "clouds" / "mine.ply").write_text("not detect's")  # not named as detect names its files: kept
    run_detect([bags[0], "-o", out, "--detector", "color", "--frames", "0:1"])
    listed = sorted(Path(r["cloud"]).name for r in rows(out))
    assert sorted(p.name for p in (out / "clouds").iterdir()) == sorted(listed + ["mine.ply"])
    assert listed and all(n.startswith("scene_0000_f000000_a") for n in listed)
    assert [p.name for p in (out / "masks").iterdir()] == ["scene_0000_f000000.png"]
    r = CliRunner().invoke(cli, ["report", str(out), "-o", str(tmp_path / "rep"), "--no-figures"])
    assert r.exit_code == 0 and "scene_0000,1," in (tmp_path / "rep" / "summary.csv").read_text(), r.output
    # scene_0001's part is still there, but not its clouds: it is detected again
    said = run_detect([*bags, "-o", out, "--detector", "color"]).output
    assert "(0 up to date)" in said and sorted(p.name for p in (out / "clouds").iterdir()) == sorted(both + ["mine.ply"])
    (out / "clouds" / both[-1]).unlink()
    said = run_detect([*bags, "-o", out, "--detector", "color"]).output
    assert "(1 up to date)" in said and (out / "clouds" / both[-1]).is_file()


def test_new_librealsense_layout_and_touching_apples(tmp_path):
    from apple_cli.synth import write_scene

    # seed 7 scene 1 (as sample_data) has two touching apples
    summary = write_scene(tmp_path, 1, 7, 3, 5, 1, "bag", new_realsense_format=True)
    pair = [a["apple"] for a in summary["apples"] if a["touching"]]
    assert len(pair) == 2
    out = tmp_path / "out"
    run_detect([tmp_path / "scene_0001.bag", "-o", out, "--detector", "color"])
    score = evaluate_detections(out)
    assert score["recall"] == 1.0 and score["precision"] == 1.0
    assert score["clouds"] == len(summary["apples"])  # the touching pair gives two clouds


def test_frame_without_apples_gives_no_rows(tmp_path):
    from apple_cli.synth import write_scene

    write_scene(tmp_path, 0, 3, 0, 0, 1, "bag")
    out = tmp_path / "out"
    run_detect([tmp_path / "scene_0000.bag", "-o", out, "--detector", "color"])
    assert rows(out) == []
    assert not __import__("cv2").imread(str(out / "masks" / "scene_0000_f000000.png"), -1).any()
    # nothing to find and nothing found: recall and precision are undefined, not 0
    score = evaluate_detections(out)
    assert (score["recall"], score["precision"], score["truth_apples"], score["false_positives"]) == (None, None, 0, 0)
    # nor are labels scored on no apple points: a balanced accuracy of 0 would read as all wrong
    from apple_cli.evaluate import evaluate_regions

    empty = evaluate_regions([tmp_path / "scene_0000.bag"])
    assert (empty["tpr"], empty["tnr"], empty["balanced_accuracy"], empty["apples"]) == (None, None, None, 0)


def test_real_cloud_is_stamped_with_its_colour_frame_bag_time(tmp_path, monkeypatch):
    # a box on the real D435 frame (the office scene has no apple, so a stub detector gives one):
    # the cloud, its pick.json and its regions.csv row carry the bag time librealsense stored
    # for the colour image, read here with rosbags alone
    from rosbags.highlevel import AnyReader

    import apple_cli.detect.stage as stage

    o = DetectOptions(detector="color")
    monkeypatch.setitem(stage._DETECTORS, (o.detector, o.cfg, o.weights, o.conf, o.class_id, o.img_size),
                        lambda img: np.array([[250.0, 150.0, 390.0, 300.0, 0.9]]))
    run_detect([FIXTURE, "-o", tmp_path / "det", "--detector", "color"])
    with AnyReader([FIXTURE]) as reader:
        stamps = [t for _, t, _ in reader.messages([c for c in reader.connections
                                                    if c.topic == "/device_0/sensor_1/Color_0/image/data"])]
    assert len(stamps) == 1
    (det,) = rows(tmp_path / "det")
    want = {"recording": FIXTURE.stem, "frame": 0, "apple": 0, "stamp_ns": stamps[0]}
    assert int(det["stamp_ns"]) == stamps[0] and int(det["n_points"]) > 5000
    assert read_ply(tmp_path / "det" / det["cloud"]).source == want
    r = CliRunner().invoke(cli, ["regions", str(tmp_path / "det"), "-o", str(tmp_path / "reg")])
    assert r.exit_code == 0, r.output
    (row,) = list(csv.DictReader(open(tmp_path / "reg" / "regions.csv")))
    assert {k: row[k] for k in want} == {k: str(v) for k, v in want.items()}
    stem = Path(det["cloud"]).stem
    assert json.loads((tmp_path / "reg" / f"{stem}.pick.json").read_text())["source"] == want


def test_depth_limits_in_metres_are_a_usage_error(tmp_path):
    # --max-depth-mm 1.5 meant 1.5 m: every point would be cut away and nothing said
    r = CliRunner().invoke(cli, ["detect", str(FIXTURE), "-o", str(tmp_path / "o"), "--detector", "color",
                                 "--min-depth-mm", "0.3", "--max-depth-mm", "1.5"])
    assert r.exit_code == 2 and "1.5 mm is closer than any RealSense camera sees" in r.output
    assert not (tmp_path / "o").exists()


def test_a_depth_range_that_keeps_no_apple_says_so(tmp_path):
    # the sample table lies at 800 mm: a range set for another camera height listed every apple
    # without a cloud, and said nothing
    from apple_cli.detect.stage import depth_range_note

    bag = Path(__file__).resolve().parents[1] / "sample_data" / "scene_0000.bag"
    for flags, kept in ((["--min-depth-mm", "2000"], "2000-3000 mm"), (["--max-depth-mm", "600"], "100-600 mm")):
        out = tmp_path / flags[0]
        r = run_detect([bag, "-o", out, "--detector", "color", *flags])
        said = (f"8 of 8 apple(s) got no cloud: 0% of the depth lies within the {kept} that --min-depth-mm and "
                "--max-depth-mm keep (its median is 800 mm)")
        assert f"Warning: {bag}: {said}" in r.stderr
        assert json.loads((out / "camera.json").read_text())["recordings"]["scene_0000"]["note"] == said
        assert len(rows(out)) == 8 and all(row["cloud"] == "" for row in rows(out))
    depth = np.full((4, 4), 0.8, np.float32)
    assert depth_range_note(depth, 0, 3, DetectOptions("color")) is None  # every apple got its cloud
    assert depth_range_note(depth, 1, 3, DetectOptions("color")) is None  # the depth lies in range: not why
    assert depth_range_note(np.zeros((4, 4), np.float32), 1, 3, DetectOptions("color", max_depth=0.5)) is None
    assert depth_range_note(depth, 1, 3, DetectOptions("color", max_depth=0.5)).startswith("1 of 3 apple(s) got no")
    # the default range, on the same bag: no note
    out = tmp_path / "default"
    run_detect([bag, "-o", out, "--detector", "color"])
    assert "note" not in json.loads((out / "camera.json").read_text())["recordings"]["scene_0000"]


def test_real_fixture_has_no_apples(tmp_path):
    for det in ("color", "coco"):
        out = tmp_path / det
        args = ["--detector", "color"] if det == "color" else ["--cfg", "weights/yolov3-tiny.cfg", "--weights",
                                                              __import__("apple_cli.detect.yolo", fromlist=["x"])
                                                              .coco_tiny_files()[1]]
        run_detect([FIXTURE, "-o", out, *args])
        assert rows(out) == []
    # no apple is a result, not bad data: the next stages carry it on (a header-only table), and
    # regions says why it labelled nothing
    r = CliRunner().invoke(cli, ["regions", str(tmp_path / "color"), "-o", str(tmp_path / "reg")])
    assert r.exit_code == 0 and r.stderr == (f"Warning: {tmp_path / 'color'}: no cloud to label: detect found no "
                                             "apple in 1 recording(s)\n"), r.output
    assert (tmp_path / "reg" / "regions.csv").read_text().splitlines() == [
        "cloud,status,n_points,suitable_fraction,x,y,z,ux,uy,uz,radius_mm,margin_mm,method,noise_mm,full_clearance,"
        "qx,qy,qz,qw,base_x,base_y,base_z,base_ux,base_uy,base_uz,base_qx,base_qy,base_qz,base_qw,"
        "recording,frame,apple,stamp_ns,base_frame,corridor_clear,track"]
    assert (tmp_path / "reg" / "apples.csv").read_text().splitlines() == [
        "recording,track,frames_seen,first_frame,last_frame,pick_spread_mm,cloud,status,n_points,suitable_fraction,"
        "x,y,z,ux,uy,uz,radius_mm,margin_mm,method,noise_mm,full_clearance,qx,qy,qz,qw,base_x,base_y,base_z,base_ux,"
        "base_uy,base_uz,base_qx,base_qy,base_qz,base_qw,frame,apple,stamp_ns,base_frame,corridor_clear,"
        "vx,vy,vz,base_vx,base_vy,base_vz"]
    r = CliRunner().invoke(cli, ["export-mcap", str(tmp_path / "color"), str(tmp_path / "reg"), "-o",
                                 str(tmp_path / "x.mcap")])
    assert r.exit_code == 0 and "no messages" in r.output, r.output
    # a recording without messages lasts 0 s (rosbags' sentinel times read -9223372036.855 s)
    from apple_cli.recordings import list_topics

    assert list_topics(tmp_path / "x.mcap").duration_s == 0.0
    r = CliRunner().invoke(cli, ["info", str(tmp_path / "x.mcap")])
    assert r.exit_code == 0 and r.output.startswith(f"{tmp_path / 'x.mcap'}  (mcap, 0.000 s): no camera images"), \
        r.output
    # design-cup has nothing to size from: it says what detect found and what still works
    def cup_refusal(found):
        r = CliRunner().invoke(cli, ["design-cup", str(tmp_path / "color"), "-o", str(tmp_path / "cup")])
        assert r.exit_code == 1 and r.output == (
            f"Error: {tmp_path / 'color'}: no apple cloud to measure: detect found {found}; give design-cup a CSV "
            f"of sizes, --max-weight-g and --min-radius-mm, or no MEASUREMENTS for the paper's Table 1 apples "
            f"(apple-suction report {tmp_path / 'color'} -o DIR shows the frames)\n"), r.output
        assert not (tmp_path / "cup").exists()

    cup_refusal("no apple in 1 recording(s)")
    # the weight and the radius given, it sizes for them alone (make run on recordings without apples)
    r = CliRunner().invoke(cli, ["design-cup", str(tmp_path / "color"), "-o", str(tmp_path / "cup1"),
                                 "--max-weight-g", "320", "--min-radius-mm", "30"])
    assert r.exit_code == 0 and r.stderr == (f"Warning: {tmp_path / 'color'}: no apple cloud to measure: detect found "
                                             "no apple in 1 recording(s): sized for --max-weight-g and "
                                             "--min-radius-mm alone\n"), r.output
    doc = json.loads((tmp_path / "cup1" / "cup_design.json").read_text())
    assert (doc["apples"]["count"], doc["apples"]["sizing_weight_g"], doc["apples"]["sizing_radius_mm"],
            doc["recommended"]["curvature_radius_mm"], doc["holds"]) == (0, 320.0, 30.0, 25.0, [])
    assert doc["ports"][0]["diameter_mm"] == pytest.approx(9.99, abs=0.01)  # 320 g at 0.04 MPa
    # nor is an apple seen with too little depth for a cloud (a row without one)
    with open(tmp_path / "color" / "detections.csv", "a") as fh:
        fh.write("0,1,0,1,1,9,9,0.9,0,,rec\n")
    r = CliRunner().invoke(cli, ["regions", str(tmp_path / "color"), "-o", str(tmp_path / "reg1")])
    assert r.exit_code == 0 and "0 cloud(s)" in r.output, r.output
    cup_refusal("1 detection(s) in 1 recording(s), none with a cloud")
    from apple_cli.ply import PointCloud, write_ply

    write_ply(tmp_path / "color" / "clouds" / "few.ply", PointCloud(np.full((5, 3), 0.5)))
    with open(tmp_path / "color" / "detections.csv", "a") as fh:
        fh.write("0,1,1,1,1,9,9,0.9,5,clouds/few.ply,rec\n")
    cup_refusal("2 detection(s) in 1 recording(s), 1 with a cloud of too few points to size")
    (tmp_path / "color" / "clouds" / "few.ply").unlink()
    (tmp_path / "color" / "detections.csv").write_text(
        "\n".join((tmp_path / "color" / "detections.csv").read_text().splitlines()[:-1]) + "\n")
    # but a detect output that lists clouds it no longer has, or a folder of nothing, is an error
    with open(tmp_path / "color" / "detections.csv", "a") as fh:
        fh.write("0,1,1,1,1,9,9,0.9,100,clouds/gone.ply,rec\n")
    for folder in (tmp_path / "color", tmp_path / "reg" / "empty"):
        folder.mkdir(exist_ok=True)
        r = CliRunner().invoke(cli, ["regions", str(folder), "-o", str(tmp_path / "reg2")])
        assert r.exit_code == 1 and "no .ply or .pcd clouds" in r.output, r.output
        assert not (tmp_path / "reg2" / "regions.csv").exists()


def test_depth_holes_inside_an_apple_keep_its_mask(synth_noisy):
    from apple_cli.evaluate import load_truth, scene_truth_dir
    from apple_cli.clouds import height_map
    from apple_cli.recordings import open_recording

    src, _ = synth_noisy
    frame = next(iter(open_recording(src / "scene_0000.bag").frames()))
    truth = load_truth(scene_truth_dir(src / "scene_0000.bag"))
    depth = frame.depth_in_color.copy()
    box = truth.summary["apples"][0]["box"]
    cx, cy = (box[0] + box[2]) // 2, (box[1] + box[3]) // 2
    depth[cy - 8:cy + 8, cx - 8:cx + 8] = 0  # a hole in the middle of apple 0
    plane = fit_table_plane(depth, frame.color_intrinsics)
    labels = masks_in_boxes(frame.color, np.array([box]), height_map(depth, frame.color_intrinsics, plane))
    want = truth.labels == 1
    assert (labels == 1)[cy - 8:cy + 8, cx - 8:cx + 8].all()  # colour fills the hole
    assert ((labels == 1) & want).sum() / ((labels == 1) | want).sum() > 0.9


def test_the_table_band_follows_the_tables_noise():
    from apple_cli.camera import Intrinsics
    from apple_cli.clouds import PLANE_DISTANCE_M, TABLE_BAND_MAX_M, TABLE_NOISE_SIGMAS

    intr = Intrinsics(640, 480, 613.2, 613.4, 319.9, 239.2)
    v, u = np.mgrid[:480, :640]
    apples = ((u - 200) ** 2 + (v - 240) ** 2 < 60 ** 2) | ((u - 450) ** 2 + (v - 200) ** 2 < 50 ** 2)
    rng = np.random.default_rng(5)
    for sigma in (0.001, 0.004, 0.008, 0.012):  # along the rays, as a D435's from 0.6 to 1.5 m
        depth = np.where(apples, 1.15, 1.2) + rng.normal(0.0, sigma, (480, 640))
        plane = fit_table_plane(depth, intr)
        # nearly straight down, the table's height noise is the depth's
        assert plane.noise_m == pytest.approx(sigma, rel=0.06 if sigma < 0.012 else 0.1)
        band = plane.table_band(PLANE_DISTANCE_M)
        assert band == pytest.approx(min(max(PLANE_DISTANCE_M, TABLE_NOISE_SIGMAS * plane.noise_m), TABLE_BAND_MAX_M))
    assert band == TABLE_BAND_MAX_M  # a table this rough is more likely one the plane does not fit
    assert fit_table_plane(np.full((480, 640), 1.2), intr).table_band(PLANE_DISTANCE_M) == PLANE_DISTANCE_M


@pytest.mark.parametrize("table_m, scene, network_input, noise_mm", [(1.5, 0, 608, 9.0), (0.4, 2, 192, 0.7)])
def test_a_camera_nearer_or_further_finds_and_sizes_every_apple(tmp_path, table_m, scene, network_input, noise_mm):
    """1.5 m over the table: the depth noise about 3.5 times that at 0.8 m, the apples half as many
    pixels across. 0.2.15 found 2 of this scene's 4 apples and sized them 17 and 25 mm too large,
    14 % of a cloud being table (the fixed 5-6 mm band under a table noise of 9 mm). 0.4 m: the
    apples twice as many pixels across; 0.2.16, at the trained 320, found 3 of these 6 and boxed
    5 false ones."""
    import torch

    from apple_cli.clouds import PLANE_DISTANCE_M, TABLE_NOISE_SIGMAS, apple_size
    from apple_cli.detect.yolo import box_iou
    from apple_cli.evaluate import recording_truth
    from apple_cli.synth import write_scene

    write_scene(tmp_path / "rec", scene, 40, 3, 6, 1, "bag", table_distance_m=table_m)
    out, name = tmp_path / "det", f"scene_{scene:04d}"
    run_detect([tmp_path / "rec" / f"{name}.bag", "-o", out])
    score = evaluate_detections(out)
    assert score["recall"] == 1.0 and score["precision"] == 1.0
    assert score["true_positives"] == len(recording_truth(tmp_path / "rec" / f"{name}.bag").summary["apples"])
    assert score["table_share_max"] < 0.02
    cam = json.loads((out / "camera.json").read_text())["recordings"][name]
    assert cam["yolo_input"] == [network_input]  # 320 at 0.8 m, scaled to the view
    assert cam["table_plane"]["noise_mm"] == pytest.approx(noise_mm, abs=0.1 * noise_mm + 0.1)
    band = max(1e3 * PLANE_DISTANCE_M, TABLE_NOISE_SIGMAS * cam["table_plane"]["noise_mm"])
    assert cam["table_plane"]["band_mm"] == pytest.approx(band, abs=0.01)
    apples = recording_truth(tmp_path / "rec" / f"{name}.bag").summary["apples"]
    truth = torch.tensor([a["box"] or [0, 0, 0, 0] for a in apples], dtype=torch.float64)
    for r in rows(out):
        j = int(box_iou(torch.tensor([[float(r[k]) for k in ("x1", "y1", "x2", "y2")]], dtype=torch.float64),
                        truth)[0].argmax())
        diameter = apple_size(read_ply(out / r["cloud"]).points)[0]
        assert diameter == pytest.approx(apples[j]["diameter_mm"], abs=6.0)


def pale_apple_among_leaves():
    """A 240x320 photo: a pale, hardly saturated apple (radius 40 px at 160, 120) among
    saturated green leaves, as in orchard photos; and the apple's pixels."""
    import cv2

    rng = np.random.default_rng(3)
    hsv = np.stack([rng.integers(35, 55, (240, 320)), rng.integers(120, 230, (240, 320)),
                    rng.integers(60, 200, (240, 320))], -1).astype(np.uint8)
    hsv = cv2.GaussianBlur(hsv, (5, 5), 0)
    yy, xx = np.mgrid[:240, :320]
    apple = (xx - 160) ** 2 + (yy - 120) ** 2 <= 40 ** 2
    n = int(apple.sum())
    hsv[apple] = np.stack([rng.integers(15, 25, n), rng.integers(40, 70, n), rng.integers(200, 240, n)], 1)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), apple


def test_a_pale_apple_among_leaves_is_cut_by_colour_and_a_part_box_dropped():
    import cv2

    from apple_cli.detect.mask import part_boxes, verified_masks

    # a box inside a larger one is a part of its apple; overlapping boxes of touching apples are not
    assert part_boxes(np.array([[0, 0, 10, 10], [8, 0, 18, 10], [2, 2, 6, 6], [1, 0, 10.5, 10]])).tolist() == \
        [False, False, True, True]
    photo, apple = pale_apple_among_leaves()
    whole = [120, 80, 200, 160, 0.9]
    part = [125, 90, 160, 150, 0.8]  # the left half of the same apple, as orchard detections give
    # the box border is more saturated than the apple: before, the threshold kept neither box
    boxes, labels = verified_masks(photo, np.array([whole, part], np.float32))
    assert boxes.tolist() == [pytest.approx(whole)]
    mask = labels == 1
    assert (mask & apple).sum() / (mask | apple).sum() > 0.98
    cv2.setRNGSeed(12345)  # GrabCut's k-means draws from OpenCV's generator: the masks must not
    cv2.randu(np.zeros((50, 50)), 0, 1)  # depend on what drew from it before
    assert np.array_equal(verified_masks(photo, np.array([whole, part], np.float32))[1], labels)


def test_fusing_frames_lowers_depth_noise(tmp_path):
    from apple_cli.recordings import open_recording
    from apple_cli.synth import write_scene

    write_scene(tmp_path, 0, 9, 3, 3, 4, "bag")
    frames = list(open_recording(tmp_path / "scene_0000.bag").frames())
    plane = fit_table_plane(frames[0].depth, frames[0].depth_intrinsics)
    from apple_cli.camera import backproject

    def table_noise(depth):
        pts, _ = backproject(depth, frames[0].depth_intrinsics)
        h = plane.height(pts)
        return np.std(h[np.abs(h) < 0.01])

    single = table_noise(frames[0].depth)
    fused = table_noise(fuse_depths([f.depth for f in frames]))
    assert fused < single / 1.4  # the white part falls as sqrt(N); the correlated part does not


def shifted(depth, dx, dy=0.0):
    """A depth image translated by (dx, dy) pixels (holes where nothing comes in)."""
    import cv2

    return cv2.warpAffine(depth, np.float32([[1, 0, dx], [0, 1, dy]]), depth.shape[::-1], flags=cv2.INTER_NEAREST)


def test_depth_shift_reads_the_real_d435_frames_still_and_their_moves():
    from apple_cli.detect.stage import depth_shift_px

    first, second = fixture_depth_frames()
    assert depth_shift_px(first, second) < 0.35  # the same office, a new noise draw: 0.29
    for dx, dy in ((2, 0), (0, 3), (4, -3)):  # read at half resolution: to about a tenth
        assert depth_shift_px(first, shifted(second, dx, dy)) == pytest.approx(np.hypot(dx, dy), rel=0.15, abs=0.1)
    assert np.isnan(depth_shift_px(first, np.zeros_like(first)))  # no depth: cannot tell


def test_fusing_leaves_out_the_frames_a_belt_moved(tmp_path):
    """A belt that carries the apples 8 mm (4 depth pixels) over a still table between frames 0
    and 1: ``--fuse 3`` fuses frame 0 alone, says so, and gives frame 0's own clouds; the same
    scene kept still fuses all three without a word."""
    from dataclasses import replace

    from apple_cli.recordings.realsense_bag import write_realsense_bag
    from apple_cli.synth.scene import (COLOR_INTRINSICS, DEPTH_INTRINSICS, DEPTH_TO_COLOR, make_scene, noisy_depth,
                                       render_scene)

    spec = make_scene(11, 3, 4)
    still = render_scene(spec, truth=False)
    carried = render_scene(replace(spec, apples=[replace(a, centre=a.centre + [0.008, 0, 0]) for a in spec.apples]),
                           truth=False)
    for name, scenes in (("belt", (still, carried, carried)), ("still", (still, still, still))):
        frames = [(1000 + k * 33_333_333, r.color, noisy_depth(r, k)) for k, r in enumerate(scenes)]
        write_realsense_bag(tmp_path / f"{name}.bag", frames, COLOR_INTRINSICS, DEPTH_INTRINSICS, DEPTH_TO_COLOR)
    belt, still_out, alone = tmp_path / "belt_out", tmp_path / "still_out", tmp_path / "alone"
    said = run_detect([tmp_path / "belt.bag", "-o", belt, "--detector", "color", "--fuse", "3"]).stderr
    assert "Warning" in said and "moved within 1 of 1 fused group(s)" in said and "2 frame(s) were left out" in said
    moved = json.loads((belt / "camera.json").read_text())["recordings"]["belt"]["fuse_moved"]
    assert moved["groups"] == 1 and moved["frames_left_out"] == 2
    assert moved["largest_shift_px"] == pytest.approx(0.008 * DEPTH_INTRINSICS.fx / 0.78, abs=0.5)
    run_detect([tmp_path / "belt.bag", "-o", alone, "--detector", "color", "--frames", "0:1"])
    clouds = sorted(p.name for p in (alone / "clouds").iterdir())
    assert len(clouds) >= 3 and clouds == sorted(p.name for p in (belt / "clouds").iterdir())
    assert all((belt / "clouds" / c).read_bytes() == (alone / "clouds" / c).read_bytes() for c in clouds)
    said = run_detect([tmp_path / "still.bag", "-o", still_out, "--detector", "color", "--fuse", "3"]).stderr
    assert "Warning" not in said
    assert "fuse_moved" not in json.loads((still_out / "camera.json").read_text())["recordings"]["still"]
    fused = (still_out / "clouds" / clouds[0].replace("belt", "still")).read_bytes()
    assert fused != (alone / "clouds" / clouds[0]).read_bytes()  # three frames' median depth
    # more frames asked than the recording holds: fused from what there is, and said
    short = tmp_path / "short_out"
    said = run_detect([tmp_path / "still.bag", "-o", short, "--detector", "color", "--fuse", "5"]).stderr
    assert "only 3 frame(s) in the selected range, fewer than --fuse 5, so the depth is fused from 3" in said
    assert json.loads((short / "camera.json").read_text())["recordings"]["still"]["fuse_short"] == 3
    assert (short / "clouds" / clouds[0].replace("belt", "still")).read_bytes() == fused
    record = json.loads((short / "camera.json").read_text())
    for bad in ("two", 5, 0):  # a hand edit: not a count, or not fewer than --fuse
        record["recordings"]["still"]["fuse_short"] = bad
        (short / "camera.json").write_text(json.dumps(record))
        r = CliRunner().invoke(cli, ["report", str(short), "-o", str(tmp_path / "short_report")])
        assert r.exit_code == 1 and "camera.json" in r.output and f"fuse_short {bad!r}" in r.output, r.output
    # the batch report repeats the warning; a hand-edited record of it is named, and a cached
    # part whose record is spoilt is made again
    from apple_cli.report import write_report

    write_report([belt], tmp_path / "report", figures=False)
    assert "- belt: the scene moved within 1 of 1 fused group(s)" in (tmp_path / "report" / "summary.md").read_text()
    write_report([still_out], tmp_path / "still_report", figures=False)
    assert "Warnings" not in (tmp_path / "still_report" / "summary.md").read_text()
    camera_json = belt / "camera.json"
    good = camera_json.read_text()
    camera_json.write_text(good.replace('"largest_shift_px": ', '"largest_shift_px": "far", "was": '))
    r = CliRunner().invoke(cli, ["report", str(belt), "-o", str(tmp_path / "bad_report")])
    errors = [line for line in r.output.splitlines() if line.startswith("Error: ")]
    assert r.exit_code == 1 and len(errors) == 1 and "camera.json" in errors[0] and "fuse_moved" in errors[0], r.output
    assert not (tmp_path / "bad_report").exists()
    part = belt / "parts" / "belt.json"
    part.write_text(part.read_text().replace('"frames_left_out": 2', '"frames_left_out": "two"'))
    said = run_detect([tmp_path / "belt.bag", "-o", belt, "--detector", "color", "--fuse", "3"]).stderr
    assert "2 frame(s) were left out" in said and camera_json.read_text() == good


def test_plain_image_gives_boxes_and_masks(tmp_path):
    import shutil

    import cv2

    photo = real("ecopom_fuji_orchard_1_0m_P1.png")
    out = tmp_path / "out"
    run_detect([photo, "-o", out, "--detector", "color"])
    got = rows(out)
    assert all(r["cloud"] == "" and r["n_points"] == "0" for r in got)
    assert (out / "masks" / "ecopom_fuji_orchard_1_0m_P1_f000000.png").is_file()
    # report draws the photo's boxes and masks (before: no figure), or says it has moved
    r = CliRunner().invoke(cli, ["report", str(out), "-o", str(tmp_path / "rep")])
    assert r.exit_code == 0 and r.stdout == f"1 recording(s), 1 figure(s) -> {tmp_path / 'rep'}\n", r.output
    figure = cv2.imread(str(tmp_path / "rep" / "figures" / "ecopom_fuji_orchard_1_0m_P1.png"))
    assert figure.shape == (int(100 * (12 * 1080 / 1920 + 0.6)), 1200, 3)
    # export-mcap gives the photo with its boxes drawn over it (before: an empty cloud alone)
    from rosbags.highlevel import AnyReader

    r = CliRunner().invoke(cli, ["export-mcap", str(out), "-o", str(tmp_path / "photo.mcap")])
    assert r.exit_code == 0, r.output
    with AnyReader([tmp_path / "photo.mcap"]) as reader:
        got_msgs = {c.topic: reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()}
    image = got_msgs["/apple_suction/color/image"]
    assert (image.width, image.height, image.encoding) == (1920, 1080, "rgb8")
    assert np.array_equal(image.data.reshape(1080, 1920, 3), cv2.imread(str(photo))[:, :, ::-1])
    drawn = got_msgs["/apple_suction/color/annotations"]
    assert [[(p.x, p.y) for p in box.points][::2] for box in drawn.points] == \
        [[(float(g["x1"]), float(g["y1"])), (float(g["x2"]), float(g["y2"]))] for g in got]
    assert all(t.text.endswith(", no cloud") for t in drawn.texts) and not drawn.circles
    moved = tmp_path / "moved"
    moved.mkdir()
    shutil.copy(photo, moved / photo.name)
    r = CliRunner().invoke(cli, ["detect", str(moved / photo.name), "-o", str(tmp_path / "det2"), "--detector", "color"])
    assert r.exit_code == 0, r.output
    (moved / photo.name).write_bytes(b"not a png")
    r = CliRunner().invoke(cli, ["report", str(tmp_path / "det2"), "-o", str(tmp_path / "rep2")])
    assert r.exit_code == 0 and r.stdout.endswith("0 figure(s) -> " + str(tmp_path / "rep2") + "\n") and \
        r.stderr.startswith(f"Warning: no figure of {photo.stem}: {moved / photo.name}: not a readable image"), r.output
    # regions labels nothing and says why; design-cup says why there is nothing to size (before:
    # regions said nothing, design-cup "none with a cloud" of "1 recording(s)")
    r = CliRunner().invoke(cli, ["regions", str(out), "-o", str(tmp_path / "reg")])
    assert r.exit_code == 0 and r.stderr == (f"Warning: {out}: no cloud to label: detect found {len(got)} detection(s) "
                                             "in 1 image(s), none with a cloud (an image has no depth to cut one "
                                             "from)\n"), r.output
    r = CliRunner().invoke(cli, ["design-cup", str(out), "-o", str(tmp_path / "cup")])
    assert r.exit_code == 1 and r.output.startswith(
        f"Error: {out}: no apple cloud to measure: detect found {len(got)} detection(s) in 1 image(s), none with a "
        "cloud (an image has no depth to cut one from); "), r.output
    # a recording's flags do nothing for an image: said (they looked applied), the same boxes
    r = CliRunner().invoke(cli, ["detect", str(photo), "-o", str(tmp_path / "f"), "--detector", "color", "--fuse",
                                 "3", "--min-depth-mm", "500", "--color-topic", "/c"])
    assert r.exit_code == 0 and r.stderr == ("Warning: --fuse, --min-depth-mm, --color-topic did nothing: the inputs "
                                             "are images, which have one frame and no depth\n"), r.output
    assert rows(tmp_path / "f") == got
    # beside a recording they are its flags: nothing said
    r = CliRunner().invoke(cli, ["detect", str(photo), str(FIXTURE), "-o", str(tmp_path / "g"), "--detector",
                                 "color", "--fuse", "2"])
    assert r.exit_code == 0 and "did nothing" not in r.stderr, r.output


def test_the_colour_detector_on_an_image_without_colour_says_so(tmp_path, synth_noisy):
    """A greyscale photo, or a recording whose colour topic is mono8 (an infrared topic given
    by mistake): the colour detector finds apples by their hue, and found none without a word."""
    import cv2

    from apple_cli.detect.stage import colourless_note
    from apple_cli.recordings import open_recording

    photo = cv2.imread(str(real("ecopom_fuji_orchard_1_0m_P1.png")))
    cv2.imwrite(str(tmp_path / "grey.png"), cv2.cvtColor(photo, cv2.COLOR_BGR2GRAY))
    cv2.imwrite(str(tmp_path / "colour.png"), photo)
    for name, detector, warned in (("grey", "color", True), ("colour", "color", False), ("grey", "yolo", False)):
        out = tmp_path / f"{name}-{detector}"
        r = CliRunner().invoke(cli, ["detect", str(tmp_path / f"{name}.png"), "-o", str(out), "--detector", detector])
        assert r.exit_code == 0, r.output
        note = json.loads((out / "camera.json").read_text())["recordings"][name].get("note")
        assert (note is not None) == warned and ("Warning:" in r.output) == warned, r.output
        if name == "grey" and detector == "color":
            assert rows(out) == [] and note.startswith("its image has no colour")
    assert rows(tmp_path / "colour-color")  # the same photo in colour has apples
    with open_recording(synth_noisy[0] / "scene_0000.bag") as rec:
        colour = next(iter(rec.frames(0, 1))).color
    grey = np.repeat(colour[..., :1], 3, axis=2)
    assert colourless_note(colour, DetectOptions("color")) is None
    assert colourless_note(grey, DetectOptions("color")) and colourless_note(grey, DetectOptions("yolo")) is None


def test_a_recording_whose_name_starts_another_ones_keeps_its_own_masks(tmp_path):
    # row_f2's mask, row_f2_f000000.png, also matched row's row_f*.png: report counted two
    # frames of row and halved its apples per frame
    import shutil

    from apple_cli.detect.stage import mask_frames

    for name in ("row.png", "row_f2.png"):
        shutil.copy(real("ecopom_fuji_orchard_1_0m_P1.png"), tmp_path / name)
    out = tmp_path / "out"
    run_detect([tmp_path / "row.png", tmp_path / "row_f2.png", "-o", out, "--detector", "color"])
    assert mask_frames(out, "row") == {0: out / "masks" / "row_f000000.png"}
    assert mask_frames(out, "row_f2") == {0: out / "masks" / "row_f2_f000000.png"}
    r = CliRunner().invoke(cli, ["report", str(out), "-o", str(tmp_path / "rep"), "--no-figures"])
    summary = {line.split(",")[0]: line.split(",")[1] for line in (tmp_path / "rep" / "summary.csv").read_text().splitlines()}
    assert r.exit_code == 0 and summary["row"] == summary["row_f2"] == "1", (r.output, summary)


def test_a_folder_of_photos_is_its_images(tmp_path):
    """``detect DIR`` on a folder of photos (no rosbag2 metadata.yaml, no .mcap) reads its
    images in name order, as naming them does; a rosbag2 folder stays one recording."""
    import shutil

    from apple_cli.detect.stage import expand_photo_folders

    photos = tmp_path / "photos"
    photos.mkdir()
    for name in ("b.png", "a.jpg"):
        shutil.copy(real("ecopom_fuji_orchard_1_0m_P1.png"), photos / name)  # a .jpg of PNG bytes reads too
    (photos / "notes.txt").write_text("not an image")
    run_detect([photos, "-o", tmp_path / "dir", "--detector", "color"])
    run_detect([photos / "a.jpg", photos / "b.png", "-o", tmp_path / "files", "--detector", "color"])
    by_dir, by_files = rows(tmp_path / "dir"), rows(tmp_path / "files")
    assert by_dir == by_files and {r["recording"] for r in by_dir} == {"a", "b"} and len(by_dir) >= 2
    assert sorted(p.name for p in (tmp_path / "dir" / "masks").iterdir()) == ["a_f000000.png", "b_f000000.png"]
    rosbag2 = Path(__file__).resolve().parents[1] / "sample_data" / "scene_0001"
    assert expand_photo_folders([rosbag2, photos]) == [str(rosbag2), str(photos / "a.jpg"), str(photos / "b.png")]
    assert (tmp_path / "dir" / "parts").is_dir()  # a folder without images stays whole
    assert expand_photo_folders([tmp_path / "dir" / "parts"]) == [str(tmp_path / "dir" / "parts")]


def test_frames_past_the_end_say_how_long_the_recording_is(synth_noisy, tmp_path):
    src, _ = synth_noisy  # two frames per recording
    r = CliRunner().invoke(cli, ["detect", str(src / "scene_0000.bag"), "-o", str(tmp_path / "o"),
                                 "--detector", "color", "--frames", "5:9"])
    assert r.exit_code == 1 and r.output.strip() == (
        f"Error: {src / 'scene_0000.bag'}: no colour frame paired with depth from frame 5 on (the recording "
        "holds 2 colour and 2 depth image(s))"), r.output
    assert not (tmp_path / "o").exists()


def test_wrong_sized_weights_are_refused(tmp_path):
    w = tmp_path / "short.weights"
    w.write_bytes(np.array([0, 2, 0], "<i4").tobytes() + np.zeros(1, "<u8").tobytes() + b"\0" * 400)
    r = CliRunner().invoke(cli, ["detect", str(FIXTURE), "-o", str(tmp_path / "o"), "--cfg",
                                 "weights/yolov3-tiny.cfg", "--weights", str(w)])
    assert r.exit_code == 1
    assert "holds 100 floats" in r.output and "8,858,734" in r.output and str(w) in r.output
    assert not (tmp_path / "o").exists()


def test_detect_redoes_the_outputs_of_another_version(synth_noisy, tmp_path):
    src, _ = synth_noisy
    opts = DetectOptions(detector="color", stop=1)
    part = tmp_path / "parts" / "scene_0000.json"
    skipped = []
    for older_release in (False, False, True):   # first run, rerun, rerun over an older release's part
        if older_release:
            part.write_text(json.dumps({**json.loads(part.read_text()), "version": "0.0.1"}))
        results, failures = detect_batch([src / "scene_0000.bag"], tmp_path, opts)
        assert not failures
        skipped.append(results[0]["skipped"])
    assert skipped == [False, True, False]


def test_detect_redoes_the_outputs_of_a_retrained_model(synth_noisy, tmp_path):
    # train-detector writing into the same file again must not leave the old model's rows
    import os
    import shutil

    src, _ = synth_noisy
    for name in ("apple-yolov3-tiny.cfg", "apple-yolov3-tiny.safetensors", "apple-yolov3-tiny.names"):
        shutil.copy(Path("weights") / name, tmp_path / name)
    opts = DetectOptions(detector="yolo", cfg=str(tmp_path / "apple-yolov3-tiny.cfg"),
                         weights=str(tmp_path / "apple-yolov3-tiny.safetensors"), stop=1)
    out = tmp_path / "out"
    skipped = []
    for retrained in (False, False, True):
        if retrained:
            later = (out / "parts" / "scene_0000.json").stat().st_mtime + 10
            os.utime(opts.weights, (later, later))
        results, failures = detect_batch([src / "scene_0000.bag"], out, opts)
        assert not failures and results[0]["rows"]
        skipped.append(results[0]["skipped"])
    assert skipped == [False, True, False]


def test_detect_outputs_are_deterministic(synth_noisy, tmp_path):
    src, _ = synth_noisy
    outs = []
    for name in ("a", "b"):
        detect_batch([src / "scene_0000.bag"], tmp_path / name, DetectOptions(detector="color", stop=1))
        outs.append(tmp_path / name)
    files = sorted(p.relative_to(outs[0]) for p in outs[0].rglob("*") if p.is_file())
    assert files and all((outs[0] / f).read_bytes() == (outs[1] / f).read_bytes() for f in files)


def test_coco_tiny_and_shipped_weights_on_unseen_synth(tmp_path):
    from apple_cli.detect.yolo import coco_tiny_files
    from apple_cli.synth import write_scene

    for i in range(3):
        write_scene(tmp_path / "rec", i, 400, 3, 6, 1, "bag")
    recs = sorted((tmp_path / "rec").glob("*.bag"))
    run_detect([*recs, "-o", tmp_path / "coco", "--cfg", "weights/yolov3-tiny.cfg", "--weights", coco_tiny_files()[1],
                "--img", "800", "--conf", "0.03"])
    run_detect([*recs, "-o", tmp_path / "ours"])
    coco, ours = evaluate_detections(tmp_path / "coco"), evaluate_detections(tmp_path / "ours")
    assert coco["recall"] >= 0.8 and coco["precision"] >= 0.9
    assert ours["recall"] >= 0.95 and ours["recall"] >= coco["recall"] and ours["precision"] >= 0.95


def test_library_call_per_frame(synth_noisy):
    """What a ROS node would call: one frame in, boxes, masks and clouds out, no files."""
    from apple_cli.detect.stage import apples_in_frame, make_detector
    from apple_cli.recordings import open_recording

    src, summary = synth_noisy
    detector = make_detector(DetectOptions(detector="color"))
    plane = None
    with open_recording(src / "scene_0000") as rec:
        for frame in rec.frames():
            found = apples_in_frame(frame, detector, plane=plane)
            plane = found.plane
            visible = [a for a in summary["apples"] if a["visible_pixels"] >= 100]
            assert len(found.boxes) == len(visible) == len(found.clouds)
            for pts, cols in found.clouds:
                assert len(pts) > 200 and cols.dtype == np.uint8 and len(cols) == len(pts)
            assert found.plane_color.d == pytest.approx(0.8, abs=0.05)  # the table 800 mm away


def test_one_recording_in_two_containers_is_said(tmp_path):
    """The same frames under two names (a bag beside its conversion, both globbed) count their
    apples twice: detect and report say so. Before, without a word, the summary had twice the
    apples."""
    src = Path(__file__).resolve().parents[1] / "sample_data"
    for name, data in (("a.bag", src / "scene_0000.bag"), ("b.bag", src / "scene_0000.bag"), ("c.bag", FIXTURE),
                       ("d.bag", FIXTURE)):
        (tmp_path / name).write_bytes(data.read_bytes())
    said = ("a, b hold the same detections, frame by frame (one recording in 2 containers?): their apples are "
            "counted twice")
    r = CliRunner().invoke(cli, ["detect", *(str(tmp_path / f"{n}.bag") for n in "abcd"), str(src / "scene_0001.bag"),
                                 "-o", str(tmp_path / "det"), "--detector", "color"])
    # the real fixture's copies hold no apple: recordings without a detection are none
    assert r.exit_code == 0 and f"Warning: {said}\n" in r.output and r.output.count("Warning") == 1, r.output
    r = CliRunner().invoke(cli, ["report", str(tmp_path / "det"), "-o", str(tmp_path / "rep"), "--no-figures"])
    assert r.exit_code == 0 and f"- {said}\n" in (tmp_path / "rep" / "summary.md").read_text(), r.output


def test_depth_aligned_to_colour_gives_the_clouds_the_depth_camera_gives(tmp_path):
    # realsense-ros with align_depth.enable:=true records the depth already in the colour camera
    # (aligned_depth_to_color/image_raw); detect had no test on such a recording. Its clouds are
    # those of the depth camera's own image registered by detect, up to the aligned image's
    # rounding to whole millimetres
    from apple_cli.recordings import open_recording, write_ros2_recording

    sample = Path(__file__).resolve().parents[1] / "sample_data" / "scene_0000.bag"
    with open_recording(sample) as rec:
        frames = list(rec.frames())[:2]
    f0 = frames[0]

    def mm(depth):
        return np.round(depth / 0.001).astype(np.uint16)

    for name, depths, aligned in (("plain", [f.depth for f in frames], False),
                                  ("aligned", [f.depth_in_color for f in frames], True)):
        write_ros2_recording(tmp_path / name, [(f.stamp_ns, f.color, mm(d)) for f, d in zip(frames, depths)],
                             f0.color_intrinsics, f0.depth_intrinsics, f0.depth_to_color, aligned=aligned)
        res = CliRunner().invoke(cli, ["detect", str(tmp_path / name), "-o", str(tmp_path / f"out_{name}")])
        assert res.exit_code == 0, res.output
    info = CliRunner().invoke(cli, ["info", "--json", str(tmp_path / "aligned")])
    assert json.loads(info.output)["depth_aligned"] is True
    clouds = {name: sorted((tmp_path / f"out_{name}" / "clouds").glob("*.ply")) for name in ("plain", "aligned")}
    assert len(clouds["plain"]) == len(clouds["aligned"]) == 8  # 4 apples in each of the 2 frames
    for a, b in zip(clouds["plain"], clouds["aligned"]):
        pa, pb = read_ply(a).points, read_ply(b).points
        assert a.name.split("_", 1)[1] == b.name.split("_", 1)[1]  # the same frame and apple
        assert abs(len(pa) - len(pb)) <= 0.02 * len(pa), (a.name, len(pa), len(pb))
        assert np.abs(np.median(pa, axis=0) - np.median(pb, axis=0)).max() < 0.001, a.name
