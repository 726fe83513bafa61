"""Synth scenes: registration against the colour camera's true depth, info round trips,
determinism."""

import hashlib
import json

import numpy as np
import pytest
from click.testing import CliRunner

from apple_cli.cli import cli
from apple_cli.evaluate import load_truth
from apple_cli.recordings import open_recording

from conftest import fixture_depth_frames


def temporal_noise_sd(a, b, near, far, rng):
    """Frame-to-frame depth noise (sd of one frame, mm) of pixels at near..far metres in both
    frames: the interquartile range of the differences, dithered off the 1 mm lattice."""
    a, b = a.astype(np.float64), b.astype(np.float64)
    z = (a + b) / 2000.0
    m = (a > 0) & (b > 0) & (z >= near) & (z < far)
    d = (a - b)[m] + rng.uniform(-0.5, 0.5, m.sum()) + rng.uniform(-0.5, 0.5, m.sum())
    q1, q3 = np.percentile(d, [25, 75])
    return float(np.sqrt(((q3 - q1) / 1.349) ** 2 - 4 / 12) / np.sqrt(2)), float(np.median(z[m]))


def test_noise_model_matches_the_real_d435():
    # the real librealsense recording's two depth frames (an office, 640x480) against the synth
    # model sigma = z^2 0.08 / (fx_depth 0.05 m): real / model is 0.63, 1.03, 1.32 and 0.99 at
    # 0.6-0.75, 0.75-0.9, 0.9-1.2 and 1.2-1.6 m (the surfaces differ), 0.96 on average
    from apple_cli.synth.scene import depth_noise_sigma, make_scene, noisy_depth, render_scene

    frames = [np.rint(d.astype(np.float64) * 1000) for d in fixture_depth_frames()]
    rng = np.random.default_rng(0)
    ratios = []
    for near, far in ((0.6, 0.75), (0.75, 0.9), (0.9, 1.2), (1.2, 1.6)):
        real_sd, z = temporal_noise_sd(*frames[:2], near, far, rng)
        ratios.append(real_sd / (depth_noise_sigma(z) * 1000))
    assert all(0.55 < r < 1.5 for r in ratios), ratios
    assert np.exp(np.mean(np.log(ratios))) == pytest.approx(1.0, abs=0.15), ratios
    # and the synth frames follow the model (its table lies at 0.8 m)
    rendered = render_scene(make_scene(7, 3, 6, 0), truth=False)
    synth_sd, z = temporal_noise_sd(noisy_depth(rendered, 0), noisy_depth(rendered, 1), 0.75, 0.9, rng)
    assert synth_sd == pytest.approx(depth_noise_sigma(z) * 1000, rel=0.1)


def test_registration_matches_true_colour_depth(synth_noise_free):
    out, _ = synth_noise_free
    truth = load_truth(out / "scene_0000.truth")
    with open_recording(out / "scene_0000.bag") as rec:
        frame = next(rec.frames())
    reg = frame.depth_in_color
    valid = (reg > 0) & (truth.color_depth > 0)
    assert valid.mean() > 0.9
    err = np.abs(reg[valid] - truth.color_depth[valid])
    assert (err <= 0.001).mean() >= 0.95


@pytest.mark.parametrize("which", ["bag", "folder", "bare"])
def test_synth_info_round_trip(synth_noisy, which):
    out, summary = synth_noisy
    path = {"bag": out / "scene_0000.bag", "folder": out / "scene_0000",
            "bare": out / "scene_0000" / "scene_0000.mcap"}[which]
    res = CliRunner().invoke(cli, ["info", "--json", str(path)])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    assert d["format"] == {"bag": "realsense-bag", "folder": "rosbag2", "bare": "mcap"}[which]
    assert [s["frames"] for s in d["streams"]] == [2, 2]
    c, dep = d["streams"]
    assert c["fx"] == pytest.approx(613.2037, abs=1e-3) and dep["fx"] == pytest.approx(390.4315, abs=1e-3)
    assert d["depth_units_m"] == pytest.approx(0.001)
    assert d["depth_to_color"]["translation"] == pytest.approx([0.0143113, 0.0006023, 0.0006108], abs=1e-6)
    with open_recording(path) as rec:
        frames = list(rec.frames())
    assert len(frames) == 2 and frames[0].depth_in_color.shape == (480, 640)


def test_truth_boxes_and_masks_agree(synth_noisy):
    out, summary = synth_noisy
    truth = load_truth(out / "scene_0000.truth")
    for a in summary["apples"]:
        ys, xs = np.nonzero(truth.labels == a["apple"] + 1)
        if len(xs):
            assert a["box"] == [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
        assert 57 <= a["diameter_mm"] <= 95


def test_synth_is_deterministic(tmp_path):
    from apple_cli.synth import write_scene

    digests = []
    for run in ("a", "b"):
        write_scene(tmp_path / run, 0, 3, 1, 2, 1, "both")
        files = sorted(p for p in (tmp_path / run).rglob("*") if p.is_file())
        digests.append({p.relative_to(tmp_path / run).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                        for p in files})
    assert digests[0] == digests[1]


def test_synth_cli_rejects_bad_range(tmp_path):
    res = CliRunner().invoke(cli, ["synth", str(tmp_path), "--apples", "5:2"])
    assert res.exit_code == 2


def test_d435_stream_modes_scale_as_the_camera_does():
    from apple_cli.synth import SynthError, d435_intrinsics
    from apple_cli.synth.scene import COLOR_INTRINSICS, DEPTH_INTRINSICS

    assert d435_intrinsics("color", "640x480") == COLOR_INTRINSICS
    assert d435_intrinsics("depth", "640x480") == DEPTH_INTRINSICS
    # a real D435 reports colour fx 918.6 at 1280x720 and depth fx 424.2 at 848x480
    c = d435_intrinsics("color", "1280x720")
    assert (c.width, c.height) == (1280, 720) and c.fx == pytest.approx(918.6, rel=0.005)
    d = d435_intrinsics("depth", "848x480")
    assert (d.width, d.height, d.fx, d.cx) == (848, 480, 424.0, 424.0)
    with pytest.raises(SynthError, match="no 1024x768 mode"):
        d435_intrinsics("depth", "1024x768")
    res = CliRunner().invoke(cli, ["synth", "/nonexistent", "--depth-size", "1920x1080"])
    assert res.exit_code == 2 and "1920x1080" in res.output


def test_colour_and_depth_at_different_modes(tmp_path):
    # the D435's usual pair (colour 1280x720, depth 848x480): registration still gives the colour
    # camera's true depth, and detect finds every apple with its cloud in the colour frame
    from apple_cli.evaluate import evaluate_detections
    from apple_cli.synth import write_scene

    summary = write_scene(tmp_path, 0, 5, 3, 4, 1, "bag", noise_scale=0.0, color_mode="1280x720",
                          depth_mode="848x480")
    assert summary["color_intrinsics"]["width"] == 1280 and summary["depth_intrinsics"]["width"] == 848
    truth = load_truth(tmp_path / "scene_0000.truth")
    with open_recording(tmp_path / "scene_0000.bag") as rec:
        frame = next(rec.frames())
    assert frame.color.shape == (720, 1280, 3) and frame.depth.shape == (480, 848)
    reg = frame.depth_in_color
    valid = (reg > 0) & (truth.color_depth > 0)
    assert valid.mean() > 0.9
    assert (np.abs(reg[valid] - truth.color_depth[valid]) <= 0.001).mean() >= 0.95
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["detect", str(tmp_path / "scene_0000.bag"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    score = evaluate_detections(out)
    assert score["recall"] == 1.0 and score["precision"] == 1.0
    assert score["mask_iou_median"] > 0.95 and score["centroid_xy_error_mm_median"] < 10
    assert score["clouds_over_5pct_table"] == 0


def test_table_distance_moves_the_table_and_keeps_the_apples_in_view():
    from apple_cli.synth import SynthError, make_scene, render_scene

    near = make_scene(4, 4, 4, 0, table_distance_m=0.5)
    assert near.table_point[2] == 0.5
    # every apple stands on the nearer table and is seen whole or nearly so
    rendered = render_scene(near, truth=False, depth=False)
    for k, ap in enumerate(near.apples):
        assert 0.5 - 0.1 < ap.centre[2] < 0.5
        assert (rendered.labels == k + 1).sum() > 2000
    # the default distance draws the very same scene as before the option (the first apple's
    # centre as 0.2.2, which had no option, placed it)
    a, b = make_scene(4, 4, 4, 0), make_scene(4, 4, 4, 0, table_distance_m=0.8)
    assert all(np.array_equal(x.centre, y.centre) for x, y in zip(a.apples, b.apples))
    assert a.apples[0].centre.tolist() == pytest.approx([0.2319012028942963, -0.044425178175232664,
                                                         0.7593649990184085], abs=1e-12)
    with pytest.raises(SynthError, match="400-1500 mm"):
        make_scene(4, table_distance_m=0.3)


def test_compressed_synth_recordings_give_the_raw_ones_clouds(tmp_path):
    # image_transport's compressed topics, the depth in either codec, read back to the same
    # clouds byte for byte (PNG colour and both depth codecs are lossless)
    runner = CliRunner()
    base = ["--scenes", "1", "--seed", "3", "--frames", "1", "--format", "mcap"]
    clouds = {}
    for name, extra in (("raw", []), ("png", ["--compressed-images"]),
                        ("rvl", ["--compressed-images", "--depth-codec", "rvl"])):
        assert runner.invoke(cli, ["synth", str(tmp_path / name), *base, *extra]).exit_code == 0
        r = runner.invoke(cli, ["detect", str(tmp_path / name / "scene_0000"), "-o", str(tmp_path / f"d{name}"),
                                "--detector", "color"])
        assert r.exit_code == 0, r.output
        clouds[name] = {p.name: p.read_bytes() for p in sorted((tmp_path / f"d{name}" / "clouds").glob("*.ply"))}
    assert clouds["raw"] and clouds["png"] == clouds["raw"] and clouds["rvl"] == clouds["raw"]
    with open_recording(tmp_path / "rvl" / "scene_0000") as rec:
        assert rec.summary().streams[1].encoding == "16UC1; compressedDepth rvl"
    r = runner.invoke(cli, ["synth", str(tmp_path / "x"), *base, "--depth-codec", "rvl"])
    assert r.exit_code == 2 and "--depth-codec applies to --compressed-images" in r.output
