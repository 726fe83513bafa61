"""Bad input: a seeded mutation suite over every reader, one-line errors from every
subcommand, writes that survive being killed, and byte-identical reruns."""

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from apple_cli.cli import cli
from apple_cli.errors import AppleSuctionError
from conftest import DATA, FIXTURE

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_MCAP = ROOT / "sample_data" / "scene_0001" / "scene_0001.mcap"
SAMPLE_BAG = ROOT / "sample_data" / "scene_0000.bag"


def mutate(data: bytes, rng: random.Random, kind: str) -> bytes:
    b = bytearray(data)
    if kind == "truncate":
        return bytes(b[:rng.randrange(0, len(b))])
    if kind == "flip":  # bit flips anywhere
        for _ in range(rng.randrange(1, 20)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif kind == "header":  # bytes of the first 4 KiB replaced (counts, sizes, magic)
        for _ in range(rng.randrange(1, 6)):
            b[rng.randrange(min(len(b), 4096))] = rng.randrange(256)
    elif kind == "zero-run":
        i = rng.randrange(len(b))
        j = min(len(b), i + rng.randrange(1, 5000))
        b[i:j] = bytes(j - i)
    return bytes(b)


def read_recording(p):
    from apple_cli.recordings import open_recording

    with open_recording(p) as r:
        r.summary()
        for f in r.frames(0, 2):
            f.depth_in_color


def recover_and_read(p):
    from apple_cli.recordings.mcap_recover import recover_mcap
    from apple_cli.recordings.ros1_reindex import reindex_bag

    fixed = p.with_name(p.stem + "_fixed" + p.suffix)
    try:
        (recover_mcap if p.suffix == ".mcap" else reindex_bag)(p, fixed)
        read_recording(fixed)  # what was recovered reads, or fails as any recording does
    finally:
        fixed.unlink(missing_ok=True)


def read_cloud(p):
    from apple_cli.cloudfile import read_cloud as read_ply_or_pcd
    from apple_cli.regions import label_cloud

    label_cloud(read_ply_or_pcd(p).points)


def read_cup_csv(p):
    from apple_cli.cup import design_cup, read_measurements

    design_cup(read_measurements(p))


def read_force_csv(p):
    from apple_cli.force import fit_force, read_force_table

    fit_force(read_force_table(p, group_by=()))


def read_cfg(p):
    from apple_cli.detect.darknet import load_cfg

    load_cfg(p)


def read_weights(p, cfg):
    from apple_cli.detect.darknet import load_cfg, read_darknet_weights

    read_darknet_weights(load_cfg(cfg), p)


def read_safetensors(p, cfg):
    from apple_cli.detect.yolo import load_model

    load_model(cfg, p)


def read_hand_eye(p):
    from apple_cli.handeye import read_hand_eye as read

    read(p)


def detect_image(p):
    from apple_cli.detect.stage import DetectOptions, DetectJob, detect_input

    detect_input(DetectJob(str(p), "img", str(p.parent / "out"), DetectOptions(detector="color"), force=True))


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """One good file per reader."""
    from apple_cli.detect.darknet import load_cfg, write_darknet_weights
    from apple_cli.detect.yolo import save_safetensors
    from apple_cli.ply import PointCloud, write_ply

    d = tmp_path_factory.mktemp("sources")
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(600, 3)) * 0.03 + [0, 0, 0.75]
    write_ply(d / "cloud.ply", PointCloud(pts, rng.integers(0, 255, (600, 3)).astype(np.uint8)))
    (d / "ascii.ply").write_text("ply\nformat ascii 1.0\nelement vertex 30\nproperty double x\nproperty double y\n"
                                 "property double z\nend_header\n" + "".join(f"{a:.4f} {b:.4f} {c:.4f}\n" for a, b, c in pts[:30]))
    (d / "apples.csv").write_text("weight_g,diameter_mm,height_mm,radius_mm\n87.86,57.32,39.65,26.5\n"
                                  "319.90,94.48,93.62,47.5\n200,80,70,40\n")
    small = d / "small.cfg"
    small.write_text("[net]\nwidth=64\nheight=64\nchannels=3\n[convolutional]\nbatch_normalize=1\nfilters=8\nsize=3\n"
                     "stride=2\npad=1\nactivation=leaky\n[maxpool]\nsize=2\nstride=2\n[convolutional]\nsize=1\n"
                     "stride=1\npad=1\nfilters=18\nactivation=linear\n[yolo]\nmask=0,1,2\nanchors=10,10,20,20,30,30\n"
                     "classes=1\nnum=3\n")
    model = load_cfg(small)
    write_darknet_weights(model, d / "small.weights")
    save_safetensors(model, d / "small.safetensors")
    import cv2

    img = np.full((120, 160, 3), 110, np.uint8)
    cv2.circle(img, (80, 60), 25, (30, 40, 200), -1)
    cv2.imwrite(str(d / "apple.png"), img)
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(rng.random((600, 3)))
    o3d.io.write_point_cloud(str(d / "lzf.pcd"), pc, compressed=True)
    o3d.io.write_point_cloud(str(d / "ascii.pcd"), pc, write_ascii=True)
    from apple_cli.recordings import open_recording, write_ros2_recording
    from apple_cli.synth.scene import COLOR_INTRINSICS, DEPTH_INTRINSICS, DEPTH_TO_COLOR

    with open_recording(FIXTURE) as rec:
        f = next(rec.frames())
    mm = np.round(f.depth / 0.001).astype(np.uint16)
    for name, codec in (("compressed", "png"), ("rvl", "rvl")):
        write_ros2_recording(d / name, [(10**9 + k, f.color, mm) for k in range(2)], COLOR_INTRINSICS,
                             DEPTH_INTRINSICS, DEPTH_TO_COLOR, compressed=True, depth_codec=codec)
    return d


def test_seeded_mutation_suite(sources, tmp_path):
    """Every mutated input either reads or fails with a toolkit error; none hangs."""
    s = sources
    readers = [  # (name, source, reader, count)
        ("librealsense bag", FIXTURE, read_recording, 40),
        ("synth bag", SAMPLE_BAG, read_recording, 24),
        ("mcap", SAMPLE_MCAP, read_recording, 40),
        ("reindexed bag", FIXTURE, recover_and_read, 24),
        ("compressed mcap", s / "compressed" / "compressed.mcap", read_recording, 24),
        ("rvl mcap", s / "rvl" / "rvl.mcap", read_recording, 24),
        ("binary ply", s / "cloud.ply", read_cloud, 30),
        ("ascii ply", s / "ascii.ply", read_cloud, 16),
        ("compressed pcd", s / "lzf.pcd", read_cloud, 24),
        ("ascii pcd", s / "ascii.pcd", read_cloud, 12),
        ("apple csv", s / "apples.csv", read_cup_csv, 16),
        ("force csv", ROOT / "sample_data" / "pull_test.csv", read_force_csv, 16),
        ("darknet cfg", s / "small.cfg", read_cfg, 16),
        ("darknet weights", s / "small.weights", lambda p: read_weights(p, s / "small.cfg"), 16),
        ("safetensors", s / "small.safetensors", lambda p: read_safetensors(p, s / "small.cfg"), 16),
        ("png", s / "apple.png", detect_image, 12),
        ("easy_handeye yaml", DATA / "easy_handeye_eye_on_base.yaml", read_hand_eye, 16),
        ("easy_handeye2 calib", DATA / "easy_handeye2_eye_on_base.calib", read_hand_eye, 16),
        ("moveit launch", DATA / "moveit_calibration_eye_on_base.launch", read_hand_eye, 16),
        ("moveit2 launch.py", DATA / "moveit2_calibration_eye_on_base.launch.py", read_hand_eye, 16),
        ("recovered mcap", SAMPLE_MCAP, recover_and_read, 24),
    ]
    rng = random.Random(20261213)
    tried = handled = 0
    escaped = []
    for name, src, reader, count in readers:
        data = Path(src).read_bytes()
        for k in range(count):
            kind = ("truncate", "flip", "header", "zero-run")[k % 4]
            p = tmp_path / f"m{tried}{Path(src).suffix}"
            p.write_bytes(mutate(data, rng, kind))
            t = time.monotonic()
            try:
                reader(p)
            except AppleSuctionError as exc:
                handled += 1
                assert "\n" not in str(exc), (name, kind, str(exc))
            except Exception as exc:  # noqa: BLE001 - that is the failure being looked for
                escaped.append((name, kind, f"{type(exc).__name__}: {exc}"))
            assert time.monotonic() - t < 10, (name, kind, "too slow")
            tried += 1
            p.unlink()
    print(f"mutation suite: {tried} inputs, {handled} refused with one-line toolkit errors, "
          f"{tried - handled - len(escaped)} still readable, {len(escaped)} escaped")
    assert tried >= 406
    assert not escaped, escaped[:5]
    assert handled > 100  # most mutations are caught, the rest still read


BAD_CASES = [
    ("info", ["{missing}"]),
    ("info", ["{empty_bag}"]),
    ("info", ["{dir}"]),
    ("info", [str(SAMPLE_BAG), "--color-topic", "/nope"]),
    ("info", ["{truncated_bag}"]),
    ("detect", ["{missing}", "-o", "{out}", "--detector", "color"]),
    ("detect", ["{empty_bag}", "-o", "{out}", "--detector", "color"]),
    ("detect", ["{truncated_bag}", "-o", "{out}", "--detector", "color"]),
    ("detect", [str(ROOT / "tests/data/velasale_suction_trial_8.bag"), "-o", "{out}", "--detector", "color"]),
    ("detect", ["{text_png}", "-o", "{out}", "--detector", "color"]),
    ("regions", ["{missing}", "-o", "{out}"]),
    ("regions", ["{empty_ply}", "-o", "{out}"]),
    ("regions", ["{huge_ply}", "-o", "{out}"]),
    ("regions", ["{dir}", "-o", "{out}"]),
    ("design-cup", ["{missing}", "-o", "{out}"]),
    ("design-cup", ["{dir}", "-o", "{out}"]),
    ("design-cup", ["{negative_csv}", "-o", "{out}"]),
    ("design-cup", ["{text_csv}", "-o", "{out}"]),
    ("fit-force", ["{missing}", "-o", "{out}"]),
    ("fit-force", ["{text_csv}", "-o", "{out}"]),
    ("fit-force", ["{dir}", "-o", "{out}"]),
    ("fit-force", ["{empty_bag}", "-o", "{out}"]),
    ("train-detector", ["{dir}", "-o", "{out}/m.safetensors"]),
    ("report", ["{dir}", "-o", "{out}"]),
    ("export-mcap", ["{dir}", "-o", "{out}/r.mcap"]),
    ("reindex", ["{missing}", "-o", "{out}/f.bag"]),
    ("reindex", ["{empty_bag}", "-o", "{out}/f.bag"]),
    ("reindex", ["{text_csv}", "-o", "{out}/f.bag"]),
    ("evaluate-detect", ["{dir}"]),
    ("evaluate-regions", ["{empty_bag}"]),
    ("detect", [str(FIXTURE), "-o", "{out}", "--cfg", "{text_csv}", "--weights", "{empty_bag}"]),
]


@pytest.mark.parametrize("command,args", BAD_CASES)
def test_every_subcommand_fails_with_one_line(tmp_path, command, args):
    files = {"missing": tmp_path / "missing.bag", "dir": tmp_path / "adir", "out": tmp_path / "out",
             "empty_bag": tmp_path / "empty.bag", "truncated_bag": tmp_path / "trunc.bag",
             "empty_ply": tmp_path / "empty.ply", "huge_ply": tmp_path / "huge.ply",
             "negative_csv": tmp_path / "neg.csv", "text_csv": tmp_path / "text.csv", "text_png": tmp_path / "t.png"}
    files["dir"].mkdir()
    files["empty_bag"].write_bytes(b"")
    files["truncated_bag"].write_bytes(FIXTURE.read_bytes()[:5000])
    files["empty_ply"].write_bytes(b"")
    files["huge_ply"].write_text("ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\n"
                                 "property float x\nproperty float y\nproperty float z\nend_header\n")
    files["negative_csv"].write_text("diameter_mm,weight_g\n-70,100\n")
    files["text_csv"].write_text("pressure_mpa,force_n,diameter_mm\nabc,1,x\n")
    files["text_png"].write_text("not an image")
    argv = [command] + [a.format(**files) for a in args]
    r = CliRunner().invoke(cli, argv)
    assert r.exit_code == 1, (argv, r.output)
    lines = [line for line in r.output.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("Error: ")]
    assert len(errors) == 1 and "Traceback" not in r.output, r.output
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit)
    if command not in ("evaluate-detect", "evaluate-regions"):
        assert not (tmp_path / "out").exists() or not any(p.is_file() and not p.name.startswith(".")
                                                         for p in (tmp_path / "out").rglob("*")), argv


@pytest.mark.parametrize("parallel", [[], ["--jobs", "2"], ["--jobs", "2", "--dask", "local"]])
def test_batch_goes_on_and_names_each_failure(tmp_path, parallel):
    bad1, bad2 = tmp_path / "a.bag", tmp_path / "b.bag"
    bad1.write_bytes(b"")
    bad2.write_bytes(FIXTURE.read_bytes()[:3000])
    r = CliRunner().invoke(cli, ["detect", str(bad1), str(SAMPLE_BAG), str(bad2), "-o", str(tmp_path / "o"),
                                 "--detector", "color", "--frames", "0:1", *parallel])
    assert r.exit_code == 1
    err = [line for line in r.output.splitlines() if line.startswith("Error: ")][0]
    assert "2 of 3 input(s) failed" in err and str(bad1) in err and str(bad2) in err
    rows = (tmp_path / "o" / "detections.csv").read_text().splitlines()
    assert len(rows) > 1 and all(row.endswith("scene_0000") for row in rows[1:])


WRITER = """
import sys, numpy as np
from apple_cli.ply import PointCloud, write_ply
pts = np.random.default_rng(0).normal(size=(3_000_000, 3))
print("ready", flush=True)
while True:
    write_ply(sys.argv[1], PointCloud(pts))
"""


def _sigint_default():
    # a shell that runs a job in the background makes it ignore SIGINT, and a child would
    # inherit that: the children here must feel the signal as a user's Ctrl-C
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_killed_writes_leave_no_partial_file(tmp_path, sig):
    from apple_cli.ply import read_ply

    target = tmp_path / "big.ply"
    rng = random.Random(sig)
    for attempt in range(4):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(target)], stdout=subprocess.PIPE, cwd=ROOT,
                                preexec_fn=_sigint_default)
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(rng.uniform(0.05, 0.6))
        proc.send_signal(sig)
        try:
            proc.wait(timeout=30)
        finally:
            proc.kill()  # never leave a writer behind, even when the test fails
        if target.exists():
            assert len(read_ply(target)) == 3_000_000  # complete or absent, never partial
    # the next run completes normally (stale temporaries are not in its way)
    from apple_cli.ply import PointCloud, write_ply

    write_ply(target, PointCloud(np.zeros((5, 3))))
    assert len(read_ply(target)) == 5


@pytest.mark.parametrize("parallel", [[], ["--jobs", "2"]])
def test_interrupted_batch_is_one_line(tmp_path, parallel):
    # Ctrl-C in the middle of a batch: one line, exit 130, no traceback from workers or pools
    recs = []
    for i in range(40):  # about 8 s of work: the signal comes well before the end
        recs.append(tmp_path / f"r{i:02d}.bag")
        recs[-1].symlink_to(SAMPLE_BAG)
    cmd = [str(ROOT / ".venv" / "bin" / "apple-suction"), "detect", *map(str, recs), "-o", str(tmp_path / "o"),
           "--detector", "color", *parallel]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                            preexec_fn=_sigint_default)
    time.sleep(2.5)
    proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, out
    assert out.strip().splitlines() == ["Error: interrupted"], out


def test_commands_load_only_their_modules():
    # regions must not pay for torch (only the YOLO commands need it)
    code = ("import sys; from apple_cli.cli import cli; cli.get_command(None, 'regions'); "
            "cli.get_command(None, 'info'); print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.strip() == "False"
    # info on a calibration or a recording loads no stage's reader (regions' scipy and Open3D)
    code = ("import sys; from click.testing import CliRunner; from apple_cli.cli import cli; "
            f"r = CliRunner().invoke(cli, ['info', {str(ROOT / 'sample_data' / 'hand_eye.yaml')!r}]); "
            f"r2 = CliRunner().invoke(cli, ['info', {str(SAMPLE_BAG)!r}]); "
            "print(r.exit_code, r2.exit_code, sorted(m for m in ('apple_cli.regions', 'apple_cli.report', 'open3d') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.strip() == "0 0 []", out


def test_the_command_list_describes_every_command_in_full():
    # `apple-suction --help` is where a new user starts: each command's line says what it does,
    # none cut off by click's 45-character limit
    from apple_cli.cli import COMMANDS

    listing = CliRunner().invoke(cli, ["--help"]).output.split("Commands:\n", 1)[1]
    described = dict(line.split(None, 1) for line in listing.splitlines())
    assert list(described) == list(COMMANDS)
    assert all(not text.endswith("...") and text.endswith(".") for text in described.values()), described
    # and each command's --help says what every option does (before: detect's depth limits and
    # train-detector's --epochs, --batch and --lr showed a default alone)
    import click

    ctx = click.Context(cli)
    bare = [(name, p.opts[0]) for name in COMMANDS for p in cli.get_command(ctx, name).params
            if isinstance(p, click.Option) and not p.help]
    assert bare == []


def test_reruns_are_byte_identical(tmp_path):
    import shutil

    runner = CliRunner()
    out = tmp_path / "run"
    for name in ("a", "b"):  # the same command lines twice (outputs name their inputs' paths)
        for argv in (["detect", str(SAMPLE_BAG), "-o", str(out / "det"), "--detector", "color"],
                     ["regions", str(out / "det"), "-o", str(out / "reg"), "--alternatives", "2"],
                     ["design-cup", str(out / "det"), "-o", str(out / "cup")],
                     ["export-mcap", str(out / "det"), str(out / "reg"), "-o", str(out / "r.mcap")],
                     ["reindex", str(FIXTURE), "-o", str(out / "fixed.bag")]):
            r = runner.invoke(cli, argv)
            assert r.exit_code == 0, r.output
        shutil.move(out, tmp_path / name)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert {".ply", ".json", ".csv", ".mcap", ".png", ".bag"} <= {p.suffix for p in files}
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f


@pytest.mark.parametrize("encoding,width,height,size,msg", [
    ("bayer_rggb8", 4, 4, 16, "unsupported colour encoding"),
    ("rgb8", 4, 4, 20, "needs 48 bytes"),
    ("rgb8", 0, 4, 0, "image is 0x4"),
    ("rgb8", 100000, 100000, 12, "needs"),
])
def test_images_of_unexpected_encoding_or_size(encoding, width, height, size, msg):
    from types import SimpleNamespace

    from apple_cli.recordings.images import ImageDecodeError, decode_color

    img = SimpleNamespace(encoding=encoding, width=width, height=height, step=width * 3, is_bigendian=0,
                          data=np.zeros(size, np.uint8))
    with pytest.raises(ImageDecodeError, match=msg):
        decode_color(img)


@pytest.fixture(scope="module")
def stage_outputs(tmp_path_factory):
    """The demo's chain on the sample bag: detect, regions, design-cup and fit-force folders."""
    out = tmp_path_factory.mktemp("chain")
    runner = CliRunner()
    for argv in (["detect", str(SAMPLE_BAG), "-o", str(out / "detect"), "--detector", "color"],
                 ["regions", str(out / "detect"), "-o", str(out / "regions")],
                 ["design-cup", str(out / "detect"), "-o", str(out / "cup")],
                 ["fit-force", str(ROOT / "sample_data" / "pull_test.csv"), "-o", str(out / "force"),
                  "--group-by", "object"]):
        r = runner.invoke(cli, argv)
        assert r.exit_code == 0, r.output
    return out


def _corruptions(data: bytes, rng: random.Random):
    """Ways a stage file goes wrong: cut short, emptied, binary noise, the wrong JSON value,
    a field of the wrong type, a CSV cell that is not a number."""
    import json

    import cv2

    yield "empty", b""
    yield "cut short", data[:len(data) // 2]
    yield "noise", b"\x00\xff\xfe not text\n"
    if data.startswith(b"\x89PNG"):
        yield "a mask of another size", cv2.imencode(".png", np.zeros((10, 10), np.uint8))[1].tobytes()
        return
    if data.startswith(b"ply"):
        yield "a plain cloud", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n" \
                               b"property float z\nend_header\n0 0 1\n"
        return
    yield "json array", b"[1, 2]"
    if data.startswith(b"{"):
        doc = json.loads(data)

        def leaves(d, path=()):
            items = d.items() if isinstance(d, dict) else enumerate(d[:2]) if isinstance(d, list) else None
            if items is None:
                yield path
            else:
                for k, v in items:
                    yield from leaves(v, path + (k,))

        for path in rng.sample(sorted(leaves(doc), key=str), 4):
            for bad in ("x", None, [1]):
                changed = json.loads(data)
                node = changed
                for k in path[:-1]:
                    node = node[k]
                node[path[-1]] = bad
                yield f"{'/'.join(map(str, path))} = {bad!r}", json.dumps(changed).encode()
    else:
        lines = data.split(b"\n")
        yield "a row cut short", b"\n".join(lines[:2] + [lines[2][:len(lines[2]) // 2]])
        # cut inside the last row's last cell: as many cells as the header, one of them shorter
        yield "the last cell cut short", data.rstrip(b"\n")[:-3]
        for _ in range(4):
            i = rng.randrange(1, len(lines) - 1)
            cells = lines[i].split(b",")
            cells[rng.randrange(len(cells))] = b"x"
            yield f"line {i + 1}, a cell 'x'", b"\n".join(lines[:i] + [b",".join(cells)] + lines[i + 1:])


SPOILT = ("empty", "cut short", "the last cell cut short", "noise", "json array", "a mask of another size",
          "a plain cloud")
CONSUMERS = {  # each stage file, and the commands that read it
    "detect/camera.json": ["report", "export-mcap", "design-cup"],
    "detect/detections.csv": ["report", "export-mcap", "design-cup"],
    "regions/regions.csv": ["report"],
    "regions/scene_0000_f000000_a00.pick.json": ["report", "export-mcap"],
    "cup/cup_design.json": ["report"],
    "force/force_fit.json": ["report"],
    "regions/scene_0000_f000000_a00.regions.ply": ["report", "export-mcap"],
    "detect/masks/scene_0000_f000000.png": ["report"],
}


@pytest.mark.parametrize("target", sorted(CONSUMERS))
def test_corrupt_stage_files_fail_with_one_line(stage_outputs, tmp_path, target):
    """A stage file edited by hand, cut short or replaced: the commands that read it either
    work or name it in one line, and write nothing (regions and detect redo a bad cache)."""
    import shutil

    argv = {"report": ["report", "{w}/detect", "{w}/regions", "{w}/cup", "{w}/force", "-o", "{w}/new/report"],
            "export-mcap": ["export-mcap", "{w}/detect", "{w}/regions", "-o", "{w}/new/r.mcap"],
            "design-cup": ["design-cup", "{w}/detect", "-o", "{w}/new/cup"]}
    rng = random.Random(target)
    refused = 0
    for what, blob in _corruptions((stage_outputs / target).read_bytes(), rng):
        for command in CONSUMERS[target]:
            work = tmp_path / "w"
            shutil.rmtree(work, ignore_errors=True)
            shutil.copytree(stage_outputs, work)
            (work / target).write_bytes(blob)
            r = CliRunner().invoke(cli, [a.format(w=work) for a in argv[command]])
            case = (command, what, r.output)
            assert r.exit_code in (0, 1) and (r.exception is None or isinstance(r.exception, SystemExit)), case
            if what in SPOILT:  # no longer the kind of file it was: always refused, and named
                assert r.exit_code == 1 and str(work / target) in r.output, case
            if r.exit_code == 1:
                refused += 1
                errors = [line for line in r.output.splitlines() if line.startswith("Error: ")]
                assert len(errors) == 1, case
                assert not (work / "new").exists() or not any(p.is_file() for p in (work / "new").rglob("*")), case
    assert refused >= 3 * len(CONSUMERS[target])


def test_two_runs_of_one_recording_are_not_merged(stage_outputs, tmp_path):
    # report and export-mcap key rows, figures and frames by recording and cloud names: a
    # second detect run of the same bag, or a second regions run over one detect output, had
    # its rows listed twice, its figures written over and its apples exported into the other
    # run's frames
    import shutil

    for stage in ("detect", "regions"):
        shutil.copytree(stage_outputs / stage, tmp_path / f"{stage}2")
    for twice, shared in ((["detect", "detect2", "regions"], "both hold a recording named scene_0000"),
                          (["detect", "regions", "regions2"], "both label a cloud named scene_0000_f000000_a00")):
        folders = [str(stage_outputs / f) if not f.endswith("2") else str(tmp_path / f) for f in twice]
        for argv in (["report", *folders, "-o", str(tmp_path / "rep")],
                     ["export-mcap", *folders, "-o", str(tmp_path / "x.mcap")]):
            r = CliRunner().invoke(cli, argv)
            assert r.exit_code == 1 and r.output.startswith("Error: ") and shared in r.output, r.output
            assert len(r.output.strip().splitlines()) == 1, r.output
    assert not (tmp_path / "rep").exists() and not (tmp_path / "x.mcap").exists()
    # one run's folders together are one run
    r = CliRunner().invoke(cli, ["report", str(stage_outputs / "detect"), str(stage_outputs / "regions"), "-o",
                                 str(tmp_path / "rep"), "--no-figures"])
    assert r.exit_code == 0, r.output


def test_a_regions_rerun_leaves_no_labels_of_the_last_one(stage_outputs, tmp_path):
    # regions.csv lists this run's clouds only; export-mcap finds a detection's labels by file
    # name, and exported an earlier run's picks with this run's
    import shutil

    reg = tmp_path / "regions"
    shutil.copytree(stage_outputs / "regions", reg)
    clouds = sorted((stage_outputs / "detect" / "clouds").glob("*.ply"))
    assert len(list(reg.glob("*.pick.json"))) == len(clouds) > 1
    (reg / "notes.json").write_text("{}")  # not a regions output: kept
    r = CliRunner().invoke(cli, ["regions", str(clouds[0]), "-o", str(reg)])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in reg.iterdir()) == sorted(
        [f"{clouds[0].stem}.pick.json", f"{clouds[0].stem}.regions.ply", "apples.csv", "notes.json", "regions.csv"])
    r = CliRunner().invoke(cli, ["export-mcap", str(stage_outputs / "detect"), str(reg), "-o", str(tmp_path / "x.mcap"),
                                 "--no-images"])
    assert r.exit_code == 0 and "/apple_suction/picks: 1," in r.output, r.output


def test_a_recording_moved_since_detect_is_said(tmp_path):
    # report's figure and export-mcap's colour images read the recording again: one that has
    # moved is a warning, and the rest is still written (both said nothing)
    import shutil

    bag = tmp_path / "moved.bag"
    shutil.copy(SAMPLE_BAG, bag)
    for argv in (["detect", str(bag), "-o", str(tmp_path / "det"), "--detector", "color", "--frames", "0:1"],
                 ["regions", str(tmp_path / "det"), "-o", str(tmp_path / "reg")]):
        assert CliRunner().invoke(cli, argv).exit_code == 0
    bag.rename(tmp_path / "elsewhere.bag")
    r = CliRunner().invoke(cli, ["report", str(tmp_path / "det"), str(tmp_path / "reg"), "-o", str(tmp_path / "rep")])
    assert r.exit_code == 0 and "1 recording(s), 0 figure(s)" in r.stdout, r.output
    assert r.stderr == f"Warning: no figure of moved: {bag}: no such file or folder\n", r.stderr
    r = CliRunner().invoke(cli, ["export-mcap", str(tmp_path / "det"), str(tmp_path / "reg"), "-o", str(tmp_path / "x.mcap")])
    assert r.exit_code == 0 and "/apple_suction/picks" in r.stdout and "color/image" not in r.stdout, r.output
    assert r.stderr == (f"Warning: moved: 1 of 1 frame(s) exported without their colour image: {bag}: no such file or "
                        "folder\n"), r.stderr


def test_a_damaged_pick_source_is_named(stage_outputs, tmp_path):
    # pick.json's source (recording, frame, apple, stamp_ns) goes into the report's tables and a
    # planner's lookups: a wrong type is refused in one line that names the file
    import json
    import shutil

    work = tmp_path / "w"
    shutil.copytree(stage_outputs, work)
    pick = work / "regions" / "scene_0000_f000000_a00.pick.json"
    doc = json.loads(pick.read_text())
    assert doc["source"] == {"recording": "scene_0000", "frame": 0, "apple": 0, "stamp_ns": doc["source"]["stamp_ns"]}
    for bad, why in (({**doc["source"], "stamp_ns": "soon"}, "stamp_ns must be an integer"),
                     # an OverflowError in apples.csv's velocity, before 0.2.15
                     ({**doc["source"], "stamp_ns": 10 ** 400}, "stamp_ns must fit in 64 bits (signed), got a number of 1329 bits"),
                     ({**doc["source"], "apple": -2}, "apple must not be negative"), ([1], "must hold exactly")):
        pick.write_text(json.dumps({**doc, "source": bad}))
        r = CliRunner().invoke(cli, ["report", str(work / "detect"), str(work / "regions"), "-o", str(work / "rep")])
        errors = [line for line in r.output.splitlines() if line.startswith("Error: ")]
        assert r.exit_code == 1 and len(errors) == 1 and str(pick) in errors[0] and why in errors[0], r.output
        assert not (work / "rep").exists()
    # so is a base frame name that tf2 cannot take, which export-mcap would put in its headers, and
    # a recorded transform goes into its /tf_static: it must be a rigid 4x4
    for key, bad, why in (("base_frame", 3, "base_frame: the base frame name 3 is not text"),
                          ("base_frame", "base link", "holds spaces"),
                          ("camera_to_base", [[1, 0], [0, 1]], "camera_to_base: expected a finite 4x4 matrix"),
                          ("camera_to_base", "eye", "camera_to_base: not a matrix of numbers")):
        pick.write_text(json.dumps({**doc, key: bad}))
        r = CliRunner().invoke(cli, ["export-mcap", str(work / "detect"), str(work / "regions"), "-o",
                                     str(work / "r.mcap"), "--no-images"])
        errors = [line for line in r.output.splitlines() if line.startswith("Error: ")]
        assert r.exit_code == 1 and len(errors) == 1 and str(pick) in errors[0] and why in errors[0], r.output
        assert not (work / "r.mcap").exists()


@pytest.mark.parametrize("cache", ["detect/parts/scene_0000.json", "regions/scene_0000_f000000_a00.pick.json"])
def test_a_corrupt_cache_is_redone(stage_outputs, tmp_path, cache):
    """A rerun reuses outputs newer than their inputs; one that no longer reads is made again."""
    import json
    import shutil

    work = tmp_path / "w"
    shutil.copytree(stage_outputs, work)
    good = (work / cache).read_bytes()
    table = {"detect": "detect/detections.csv", "regions": "regions/regions.csv"}[cache.split("/")[0]]
    before = (work / table).read_bytes()
    doc = json.loads(good)
    argv = {"detect": ["detect", str(SAMPLE_BAG), "-o", str(work / "detect"), "--detector", "color"],
            "regions": ["regions", str(work / "detect"), "-o", str(work / "regions")]}[cache.split("/")[0]]
    rows_key = "rows" if "rows" in doc else "position"
    blobs = [b"", good[:len(good) // 2], b"[1, 2]", json.dumps({**doc, rows_key: "x"}).encode()]
    if "centroid" in doc:  # what apples.csv follows and times the apple by (a traceback before)
        blobs += [json.dumps({**doc, "centroid": [1, "y", 0]}).encode(), json.dumps({**doc, "centre": "x"}).encode()]
    for blob in blobs:
        (work / cache).write_bytes(blob)
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 0, (blob[:40], r.output)
        assert (work / cache).read_bytes() == good and (work / table).read_bytes() == before


def _float_options():
    """Every option of every subcommand that takes a float, as (command, flag)."""
    import importlib

    import click

    from apple_cli.cli import COMMANDS

    found = []
    for name in COMMANDS:
        command = importlib.import_module(f"apple_cli.cli.{name.replace('-', '_')}").command
        found += [(name, p.opts[0]) for p in command.params
                  if isinstance(p, click.Option) and isinstance(p.type, click.types.FloatParamType)]
    return found


def test_float_options_are_found():
    # the parametrisation below must not go quiet if the options move
    options = _float_options()
    assert ("regions", "--cup-diameter-mm") in options and ("fit-force", "--ambient-kpa") in options
    assert len(options) >= 25


@pytest.mark.parametrize("command,flag", _float_options())
def test_float_flags_refuse_nan_and_infinity(command, flag):
    # NaN passes every range check and inf every range without an upper end: before, such a
    # flag wrote outputs full of NaN (regions, fit-force) or crashed (design-cup --safety)
    for value in ("nan", "inf", "-inf"):
        r = CliRunner().invoke(cli, [command, flag, value])
        assert r.exit_code == 2, (command, flag, value, r.output)
        assert f"Invalid value for '{flag}'" in r.output and "Traceback" not in r.output, r.output


def test_a_nan_flag_writes_nothing(stage_outputs, tmp_path):
    for argv in (["regions", str(stage_outputs / "detect"), "-o", str(tmp_path / "r"), "--cup-curvature-mm", "nan"],
                 ["design-cup", str(stage_outputs / "detect"), "-o", str(tmp_path / "c"), "--safety", "inf"],
                 ["fit-force", str(ROOT / "sample_data" / "pull_test.csv"), "-o", str(tmp_path / "f"),
                  "--mass-g", "nan"]):
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 2 and "is not a finite number" in r.output, r.output
    assert not any(tmp_path.iterdir())


def _library_settings():
    from apple_cli.cup import CupError, design_cup, port_diameter_mm
    from apple_cli.detect.stage import DetectError, DetectOptions
    from apple_cli.evaluate import EvaluationError, evaluate_detections
    from apple_cli.force import ForceData, ForceError, fit_force, to_vacuum_mpa
    from apple_cli.regions import RegionsError, label_cloud

    pts = np.random.default_rng(0).normal(scale=0.01, size=(200, 3)) + [0.0, 0.0, 0.7]
    p = np.linspace(0.01, 0.06, 12)
    data = ForceData(p, 50 * p - 0.5, np.array(["all"] * 12), "test", "MPa", [])
    return [
        (RegionsError, "cup diameter", lambda v: label_cloud(pts, cup_diameter_mm=v)),
        (RegionsError, "cup curvature", lambda v: label_cloud(pts, cup_curvature_mm=v)),
        (RegionsError, "pick margin", lambda v: label_cloud(pts, pick_margin_mm=v)),
        (RegionsError, "confidence", lambda v: label_cloud(pts, confidence=v)),
        (RegionsError, "noise floor", lambda v: label_cloud(pts, noise_floor=v)),
        (CupError, "safety", lambda v: design_cup(safety=v)),
        (CupError, "acceleration", lambda v: design_cup(accel=v)),
        (CupError, "rim diameter", lambda v: design_cup(rim_diameter_mm=v)),
        (CupError, "vacuum", lambda v: design_cup(vacuum_mpa=(0.04, v))),
        (CupError, "cup curvature", lambda v: design_cup(curvatures_mm=(25.0, v))),
        (CupError, "max-weight-g", lambda v: design_cup(max_weight_g=v)),
        (CupError, "min-radius-mm", lambda v: design_cup(min_radius_mm=v)),
        (CupError, "vacuum", lambda v: port_diameter_mm(200.0, v)),
        (CupError, "weight", lambda v: port_diameter_mm(v, 0.04)),
        (CupError, "acceleration", lambda v: port_diameter_mm(200.0, 0.04, accel=v)),
        (CupError, "safety", lambda v: port_diameter_mm(200.0, 0.04, safety=v)),
        (ForceError, "mass", lambda v: fit_force(data, mass_g=v)),
        (ForceError, "acceleration", lambda v: fit_force(data, mass_g=200.0, accel=v)),
        (ForceError, "safety", lambda v: fit_force(data, mass_g=200.0, safety=v)),
        (ForceError, "ambient pressure", lambda v: to_vacuum_mpa([50.0], "kPa", absolute=True, ambient_kpa=v)),
        (DetectError, "score threshold", lambda v: DetectOptions(conf=v)),
        (DetectError, "minimum depth", lambda v: DetectOptions(min_depth=v)),
        (DetectError, "maximum depth", lambda v: DetectOptions(max_depth=v)),
        (EvaluationError, "IoU threshold", lambda v: evaluate_detections("unread", v)),  # checked before reading
    ]


@pytest.mark.parametrize("case", range(len(_library_settings())))
def test_library_settings_refuse_nan_infinity_and_negatives(case):
    # a ROS node calls these directly, past the CLI's checks
    error, what, call = _library_settings()[case]
    for value in (float("nan"), float("inf"), -1.0, "x"):
        with pytest.raises(error, match=what):
            call(value)


@pytest.mark.parametrize("error,line", [
    (MemoryError("Unable to allocate 25.7 GiB for an array"), "Error: out of memory (Unable to allocate 25.7 GiB for an array)"),
    (PermissionError(13, "Permission denied", "a.ply"), "Error: a.ply: Permission denied"),
    (OSError(5, "Input/output error"), "Error: Input/output error"),
    # a library's message over several lines (torch's missing keys, YAML quoting the file)
    (AppleSuctionError("a.ply: cannot read\n\tMissing key(s):\n  x, y"), "Error: a.ply: cannot read Missing key(s): x, y"),
    (MemoryError("DefaultCPUAllocator:\ncan't allocate"), "Error: out of memory (DefaultCPUAllocator: can't allocate)"),
])
def test_system_errors_are_one_line(monkeypatch, tmp_path, error, line):
    # not bugs: an input too large for the machine, a file the system refuses
    import apple_cli.cli.info as info

    def fails(path):
        raise error

    monkeypatch.setattr(info, "cloud_summary", fails)
    cloud = tmp_path / "a.ply"
    r = CliRunner().invoke(cli, ["info", str(cloud)])
    assert r.exit_code == 1 and r.output.strip() == line, r.output
    r = CliRunner().invoke(cli, ["--debug", "info", str(cloud)])
    assert r.exception is error


def test_output_to_a_closed_pipe_ends_quietly():
    """``apple-suction info X | head -1``: once the reader has gone, the command stops with
    141, as a tool killed by SIGPIPE does, and says nothing (before: "Error: Broken pipe", exit 1,
    whenever head closed the pipe before the last line)."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # gone before the first line, so every run meets it
    try:
        r = subprocess.run([str(ROOT / ".venv" / "bin" / "apple-suction"), "info", str(SAMPLE_BAG)], stdout=write_end,
                           stderr=subprocess.PIPE, timeout=120)
    finally:
        os.close(write_end)
    assert (r.returncode, r.stderr) == (141, b""), r.stderr


def test_outputs_where_none_can_be_written(stage_outputs, tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    cloud = next((stage_outputs / "detect" / "clouds").glob("*.ply"))
    for argv, named in ((["regions", str(cloud), "-o", str(a_file / "out")], "a_file is not a folder"),
                        (["export-mcap", str(stage_outputs / "detect"), str(stage_outputs / "regions"), "-o",
                          str(a_file / "r.mcap")], "a_file is not a folder"),
                        (["fit-force", str(ROOT / "sample_data" / "pull_test.csv"), "-o", str(a_file / "f")],
                         "a_file is not a folder")):
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 1 and "cannot write here" in r.output and named in r.output, r.output
        assert len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output
    taken = tmp_path / "taken"
    (taken / f"{cloud.stem}.pick.json").mkdir(parents=True)  # a folder where a file goes
    r = CliRunner().invoke(cli, ["regions", str(cloud), "-o", str(taken)])
    assert r.exit_code == 1 and "cannot replace it" in r.output and "Traceback" not in r.output, r.output
    assert (taken / f"{cloud.stem}.pick.json").is_dir() and not list(taken.glob(".*.tmp"))


def _file_size_limit(limit):
    # a full disk without mounting one: writes past the limit fail with EFBIG, as writes to a
    # full disk fail with ENOSPC, inside the writer's fh.write()
    def apply():
        import resource

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def test_a_full_disk_names_the_output_and_leaves_nothing_half_written(stage_outputs, tmp_path):
    cloud = next((stage_outputs / "detect" / "clouds").glob("*.ply"))
    exe = str(ROOT / ".venv" / "bin" / "apple-suction")
    for argv, output in ((["regions", str(cloud), "-o", str(tmp_path / "r")], f"{cloud.stem}.regions.ply"),
                         # rosbags' MCAP writer fills a folder of its own
                         (["synth", str(tmp_path / "s"), "--scenes", "1", "--seed", "1", "--frames", "1",
                           "--format", "mcap"], "s/scene_0000"),
                         (["detect", str(SAMPLE_BAG), "-o", str(tmp_path / "d"), "--detector", "color"],
                          "_a00.ply")):
        r = subprocess.run([exe, *argv], capture_output=True, text=True, cwd=ROOT, preexec_fn=_file_size_limit(20_000))
        assert r.returncode == 1 and r.stderr.startswith("Error: "), r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
        line = r.stderr.strip()
        named = line[len("Error: "):-len(": File too large")]
        assert line.endswith(": File too large") and named.endswith(output), line
    left = [p for p in tmp_path.rglob("*") if p.name.startswith(".")]
    assert left == [], left   # no temporary file or staging folder stays behind
    assert not list((tmp_path / "r").glob("*.regions.ply"))


def test_a_device_or_a_bad_scheduler_is_one_line(stage_outputs, tmp_path):
    for argv, message in ((["info", "/dev/null"], "Error: /dev/null: not a file or folder"),
                          (["detect", "/dev/null", "-o", str(tmp_path / "d")], "Error: /dev/null: not a file or folder"),
                          (["regions", "/dev/null", "-o", str(tmp_path / "r")], "Error: /dev/null: not a file or folder"),
                          (["fit-force", "/dev/null", "-o", str(tmp_path / "f")], "Error: /dev/null: not a file or folder"),
                          (["regions", str(stage_outputs / "detect"), "-o", str(tmp_path / "r"), "--dask", "foo"],
                           "Error: cannot join the Dask scheduler at foo")):
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 1 and r.output.strip().splitlines()[-1].startswith(message), (argv, r.output)
        assert "Traceback" not in r.output
    assert not any((tmp_path / d).exists() for d in "rdf")
    fifo = tmp_path / "cloud.ply"  # a pipe with a cloud's name: reading it would wait for a writer
    os.mkfifo(fifo)

    def waited(signum, frame):
        raise TimeoutError("info waited on the pipe")

    calibration = tmp_path / "hand_eye.yaml"  # and one with a calibration's name
    os.mkfifo(calibration)
    previous = signal.signal(signal.SIGALRM, waited)  # fail, not hang, if a pipe is read
    signal.alarm(20)
    try:
        runs = [(CliRunner().invoke(cli, ["info", str(fifo)]), fifo),
                (CliRunner().invoke(cli, ["info", str(calibration)]), calibration),
                (CliRunner().invoke(cli, ["regions", str(stage_outputs / "detect"), "-o", str(tmp_path / "r"),
                                          "--camera-to-base", str(calibration)]), calibration)]
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    for r, pipe in runs:
        assert r.exit_code == 1 and r.output.strip() == f"Error: {pipe}: not a file or folder", r.output
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("argv,message", [
    (["detect", "--img", "96000"], "must be 32-4096, got 96000"),   # a 25.7 GiB letterbox before
    (["detect", "--img", "100"], "must be a multiple of 32, got 100"),
    (["evaluate-detector", "--img", "8192"], "must be 32-4096"),
    (["train-detector", "--img", "33"], "must be a multiple of 32, got 33"),
    (["train-detector", "--img", "8192"], "must be 32-4096, got 8192"),
    (["synth", "--seed", "-5"], "-5 is not in the range x>=0"),             # numpy's traceback before
    (["train-detector", "--seed", str(2 ** 64)], "is not in the range"),     # torch's overflow before
])
def test_int_flags_out_of_range_are_usage_errors(argv, message):
    r = CliRunner().invoke(cli, argv)
    assert r.exit_code == 2 and message in r.output and "Traceback" not in r.output, r.output


def test_library_refuses_impossible_sizes_and_seeds(tmp_path):
    from apple_cli.detect.stage import DetectError, DetectOptions
    from apple_cli.detect.train import TrainError, train_detector
    from apple_cli.synth.scene import SynthError, make_scene

    with pytest.raises(DetectError, match="score threshold must be <= 1, got 2"):
        DetectOptions(conf=2)
    with pytest.raises(DetectError, match="must be 32-4096"):
        DetectOptions(img_size=96000)
    with pytest.raises(DetectError, match="multiple of 32"):
        DetectOptions(img_size=100)
    with pytest.raises(SynthError, match="seed"):
        make_scene(-5)
    with pytest.raises(TrainError, match="multiple of 32"):
        train_detector(tmp_path, tmp_path / "m.safetensors", img=33)
    with pytest.raises(TrainError, match="seed"):
        train_detector(tmp_path, tmp_path / "m.safetensors", seed=-1)


def test_damaged_images_add_no_codec_lines(tmp_path, capfd):
    # libpng and libjpeg write to fd 2 beneath Python: a damaged PNG printed "libpng error: ..."
    # above the one Error line, and a corrupt JPEG frame "Corrupt JPEG data: ..." while it decoded
    import cv2

    from apple_cli.recordings.images import ImageDecodeError, decode_color

    img = np.full((120, 160, 3), 110, np.uint8)
    cv2.circle(img, (80, 60), 25, (30, 40, 200), -1)
    png = bytearray(cv2.imencode(".png", img)[1].tobytes())
    png[png.index(b"IDAT") + 20] ^= 0xFF  # inside the compressed pixels
    (tmp_path / "bad.png").write_bytes(bytes(png))
    r = subprocess.run([str(ROOT / ".venv" / "bin" / "apple-suction"), "detect", str(tmp_path / "bad.png"), "-o",
                        str(tmp_path / "o"), "--detector", "color"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 1 and r.stdout == "", r
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"Error: {tmp_path / 'bad.png'}: not a readable image (libpng"), r
    noisy = (np.random.default_rng(0).random((120, 160, 3)) * 255).astype(np.uint8)
    jpeg = bytearray(cv2.imencode(".jpg", noisy)[1].tobytes())
    jpeg[len(jpeg) // 2] ^= 0x55  # libjpeg: "Corrupt JPEG data: 361 extraneous bytes before marker 0xd9"

    class Compressed:  # a sensor_msgs/CompressedImage as the readers see it
        format = "jpeg"
        data = bytes(jpeg)

    capfd.readouterr()
    assert decode_color(Compressed()).shape == (120, 160, 3)  # it still decodes, as before
    Compressed.data = bytes(png)
    with pytest.raises(ImageDecodeError, match=r"could not be decoded \(libpng"):
        decode_color(Compressed())
    assert capfd.readouterr() == ("", "")


def test_damaged_recordings_say_what_is_wrong(tmp_path):
    """Damage that rosbags reports in terms of Python, not of the file: a rosbag2 topic that
    YAML reads as a number (a TypeError traceback before), an MCAP record whose length field is
    garbage (``MemoryError`` as the whole message before)."""
    import shutil
    import struct

    folder = tmp_path / "scene_0001"
    shutil.copytree(SAMPLE_MCAP.parent, folder)
    meta = folder / "metadata.yaml"
    text = meta.read_text()
    meta.write_text(text.replace("name: /camera/camera/color/camera_info", "name: 0", 1))
    assert meta.read_text() != text
    r = CliRunner().invoke(cli, ["detect", str(folder), "-o", str(tmp_path / "d"), "--detector", "color"])
    assert r.exit_code == 1 and (r.exception is None or isinstance(r.exception, SystemExit)), r.output
    assert r.output.strip() == (f"Error: {folder}: cannot open recording: topic 0 of type "
                                "'sensor_msgs/msg/CameraInfo' is not named by strings (damaged metadata)"), r.output
    data = bytearray(SAMPLE_MCAP.read_bytes())
    assert data[8] == 0x01  # the Header record after the magic: opcode, then a uint64 length
    data[9:17] = struct.pack("<Q", 2 ** 40)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    for argv in (["info", str(bad)], ["fit-force", str(bad), "-o", str(tmp_path / "f")]):
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 1 and r.output.strip() == (
            f"Error: {bad}: cannot open recording: damaged file (a record declares a length larger than "
            f"this machine's memory) (apple-suction reindex {bad} -o FIXED.mcap keeps the whole chunks of a damaged "
            "file)"), r.output
    assert not (tmp_path / "d").exists() and not (tmp_path / "f").exists()
    # as it says: past the damaged Header record, both chunks and every message
    r = CliRunner().invoke(cli, ["reindex", str(bad), "-o", str(tmp_path / "fixed.mcap")])
    assert r.exit_code == 0 and "had no usable index: 9 messages on 5 channels from 2 whole chunk(s), 1 damaged " \
                                "stretch(es) of 35 bytes skipped" in r.output, r.output


def test_damaged_synth_truth_is_one_line(tmp_path, synth_noise_free):
    """evaluate-regions and evaluate-detect read a scene's truth folder: a cut-short or corrupt
    truth.npz (zipfile's and zlib's tracebacks before), arrays that disagree with each other or
    with truth.json, a truth.json without its apples: each is named in one line."""
    import json
    import shutil

    src = next(synth_noise_free[0].glob("*.bag"))
    det = tmp_path / "det"
    r = CliRunner().invoke(cli, ["detect", str(src), "-o", str(det), "--detector", "color", "--frames", "0:1"])
    assert r.exit_code == 0, r.output
    truth = src.with_suffix(".truth")
    npz = (truth / "truth.npz").read_bytes()
    with np.load(truth / "truth.npz") as z:
        arrays = {k: z[k] for k in z.files}
    short_normals = dict(arrays, normal=arrays["normal"][:-1])
    summary = json.loads((truth / "truth.json").read_text())
    cases = [
        ("truth.npz", npz[:len(npz) // 2], "not a synth truth folder (File is not a zip file)"),
        ("truth.npz", npz[:40] + bytes(64) + npz[104:], "not a synth truth folder ("),
        ("truth.npz", short_normals, "inconsistent synth truth (truth.npz: normal is float32"),
        ("truth.npz", dict(arrays, apple=arrays["apple"] + 100), "truth.npz names apples outside the"),
        ("truth.json", dict(summary, apples={"0": summary["apples"][0]}), "truth.json has no list of apples"),
        ("truth.json", dict(summary, apples=[dict(summary["apples"][0], centre=None)]),
         "truth.json: apple 0 lacks a box, centre or visible_pixels"),
    ]
    for name, content, message in cases:
        scene = tmp_path / "s"
        shutil.rmtree(scene, ignore_errors=True)
        scene.mkdir()
        bag = scene / src.name
        shutil.copy(src, bag)
        shutil.copytree(truth, scene / truth.name)
        target = scene / truth.name / name
        if isinstance(content, bytes):
            target.write_bytes(content)
        elif name.endswith(".npz"):
            np.savez(target, **content)
        else:
            target.write_text(json.dumps(content))
        camera = json.loads((det / "camera.json").read_text())
        for rec in camera["recordings"].values():
            rec["path"] = str(bag)
        (det / "camera.json").write_text(json.dumps(camera))
        for argv in (["evaluate-regions", str(bag), "--method", "robust"], ["evaluate-detect", str(det)]):
            r = CliRunner().invoke(cli, argv)
            case = (name, message, argv[0], r.output)
            assert r.exit_code == 1 and (r.exception is None or isinstance(r.exception, SystemExit)), case
            lines = r.output.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith(f"Error: {scene / truth.name}") and message in lines[0], case


def test_a_folder_of_recordings_and_a_recording_without_truth_are_named(tmp_path, synth_noise_free):
    """A synth (or capture) folder given whole where one recording is wanted: info, detect and
    evaluate-regions say it holds recordings and how to pass them; a real recording given to
    evaluate-regions says it has no synth truth (before: a missing truth.json)."""
    folder, _ = synth_noise_free
    for argv in (["info", str(folder)], ["detect", str(folder), "-o", str(tmp_path / "d"), "--detector", "color"],
                 ["evaluate-regions", str(folder)]):
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 1 and r.output.strip() == (
            f"Error: {folder}: a folder holding 2 recording(s), not a recording itself: pass them "
            f"(e.g. {folder}/*.bag)"), r.output
    assert not (tmp_path / "d").exists()
    r = CliRunner().invoke(cli, ["evaluate-regions", str(FIXTURE)])
    assert r.exit_code == 1 and r.output.strip() == (
        f"Error: {FIXTURE}: no synth truth beside it ({FIXTURE.with_suffix('.truth')} is missing): only "
        "recordings that apple-suction synth wrote can be scored"), r.output


def test_an_input_of_another_kind_names_the_commands_that_read_it(stage_outputs, tmp_path):
    """A recording, a cloud, an image or a table given to a command that reads another kind
    says what it is and which commands read it. Before: regions on a .bag said "not a PLY
    file", design-cup on one "not a readable CSV (Error tokenizing data ...)", fit-force on a
    .pcd "Unrecognized storage format '.pcd'", regions on a rosbag2 folder "no .ply or .pcd
    clouds in this folder"."""
    from apple_cli.cloudfile import read_cloud
    from apple_cli.force import ForceError, read_force_data
    from apple_cli.ply import PlyError

    sample = ROOT / "sample_data"
    cloud = sorted((stage_outputs / "detect" / "clouds").glob("*.ply"))[0]
    table = sample / "pull_test.csv"
    image, pcd = tmp_path / "photo.png", tmp_path / "apple.pcd"
    for f in (image, pcd):
        f.write_bytes(b"")  # named by its suffix alone, before any reader opens it
    recording = "info, detect and fit-force read {} (regions and design-cup read detect's output)"
    cup = "not apple sizes (design-cup measures them in a detect output folder)"
    workbook = tmp_path / "sizes.xlsx"
    workbook.write_bytes(b"PK\x03\x04" + bytes(60))  # a zip, as every .xlsx is
    sheet = ("a spreadsheet (.xlsx), not CSV text: fit-force and design-cup read its sheet saved as CSV (Save As: "
             "CSV), a spreadsheet's semicolons and decimal commas too")
    cases = [
        (["regions", SAMPLE_BAG], f"{SAMPLE_BAG}: a recording (.bag), not a cloud: {recording.format('it')}"),
        (["regions", table], f"{table}: a table (.csv), not a cloud: fit-force (pull tests) and design-cup "
                             "(apple sizes) read it"),
        (["regions", sample / "scene_0001"],
         f"{sample / 'scene_0001'}: a rosbag2 recording, no clouds to label: {recording.format('it')}"),
        (["regions", sample], f"{sample}: a folder of 4 recording(s) (e.g. {sample / 'scene_0000'}), no clouds to "
                              f"label: {recording.format('them')}"),
        (["regions", sample / "scene_0000.truth"], f"{sample / 'scene_0000.truth'}: synth's ground truth, no clouds "
                                                   "to label: evaluate-detect and evaluate-regions read it beside its "
                                                   "recording"),
        (["detect", cloud], f"{cloud}: a point cloud (.ply), not a recording: regions and info read it"),
        (["info", table], f"{table}: a table (.csv), not a recording: fit-force (pull tests) and design-cup "
                          "(apple sizes) read it"),
        (["fit-force", pcd], f"{pcd}: a point cloud (.pcd), not a pull test: regions and info read it"),
        (["design-cup", SAMPLE_BAG], f"{SAMPLE_BAG}: a recording (.bag), {cup}: {recording.format('it')}"),
        (["design-cup", image], f"{image}: an image (.png), {cup}: detect reads it"),
        (["design-cup", sample / "scene_0001"], f"{sample / 'scene_0001'}: a rosbag2 recording, {cup}: "
                                                f"{recording.format('it')}"),
        (["evaluate-detect", sample / "scene_0001"], f"{sample / 'scene_0001'}: a rosbag2 recording, not a detect "
                                                     f"output: {recording.format('it')}"),
        # the shipped model's files: "not a recording (expected .bag, .mcap or a rosbag2 folder)" before
        (["info", ROOT / "weights" / "apple-yolov3-tiny.safetensors"],
         f"{ROOT / 'weights' / 'apple-yolov3-tiny.safetensors'}: a model's weights (.safetensors), not a recording: "
         "detect and evaluate-detector read it as --weights, train-detector as --init"),
        (["regions", ROOT / "weights" / "apple-yolov3-tiny.cfg"],
         f"{ROOT / 'weights' / 'apple-yolov3-tiny.cfg'}: a Darknet cfg (.cfg), not a cloud: detect, "
         "evaluate-detector and train-detector read it as --cfg"),
        # a workbook, which pandas would read as text (before, design-cup: no rows; fit-force:
        # neither a pull-test table nor a recording)
        (["design-cup", workbook], f"{workbook}: {sheet}"),
        (["fit-force", workbook], f"{workbook}: {sheet}"),
        (["regions", workbook], f"{workbook}: a spreadsheet (.xlsx), not a cloud: {sheet.split(': ', 1)[1]}"),
        # a calibration given as the input (before: not a PLY file, not a recording)
        (["regions", DATA / "moveit_calibration_eye_on_base.launch"],
         f"{DATA / 'moveit_calibration_eye_on_base.launch'}: a calibration (.launch), not a cloud: regions and "
         "export-mcap read it as --camera-to-base, info describes it"),
        (["detect", DATA / "easy_handeye2_eye_on_base.calib"],
         f"{DATA / 'easy_handeye2_eye_on_base.calib'}: a calibration (.calib), not a recording: regions and "
         "export-mcap read it as --camera-to-base, info describes it"),
    ]
    for argv, message in cases:
        out = [] if argv[0] in ("info", "evaluate-detect") else ["-o", str(tmp_path / "out")]
        r = CliRunner().invoke(cli, [argv[0], str(argv[1]), *out])
        assert r.exit_code == 1 and r.output.strip().splitlines()[-1] in (
            f"Error: {message}", f"Error: 1 of 1 input(s) failed: {message}"), (argv, r.output)
    assert not (tmp_path / "out").exists()
    for command in ("report", "export-mcap"):
        r = CliRunner().invoke(cli, [command, str(SAMPLE_BAG), "-o", str(tmp_path / "out.mcap")])
        assert r.exit_code == 1 and r.output.strip() == (
            f"Error: {SAMPLE_BAG}: a recording (.bag), not a folder of stage outputs: {recording.format('it')}"), \
            r.output  # before: not a folder of stage outputs
        r = CliRunner().invoke(cli, [command, str(sample / "scene_0001"), "-o", str(tmp_path / "out.mcap")])
        assert r.exit_code == 1 and r.output.strip() == (
            f"Error: {sample / 'scene_0001'}: a rosbag2 recording, no stage output: {recording.format('it')}"), \
            r.output  # before: holds no detections.csv, regions.csv, cup_design.json or force_fit.json
    # a recording's suffix in capitals is a recording all the same, which rosbags reads only by
    # its lower-case suffix (before, fit-force said: Unrecognized storage format '.BAG')
    shouted = tmp_path / "SCENE.BAG"
    shouted.write_bytes(SAMPLE_BAG.read_bytes())
    for argv in (["info", str(shouted)], ["fit-force", str(shouted), "-o", str(tmp_path / "out")]):
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 1 and r.output.strip() == (
            f"Error: {shouted}: the recording readers know .bag in lower case only: rename it SCENE.bag"), r.output
    # what rosbag record leaves when it is stopped before it closes the bag (before: not a
    # recording (expected .bag, .mcap or a rosbag2 folder)); reindex recovers it
    active = tmp_path / "run.bag.active"
    active.write_bytes(SAMPLE_BAG.read_bytes())
    for argv in (["info", str(active)], ["detect", str(active), "-o", str(tmp_path / "d")],
                 ["fit-force", str(active), "-o", str(tmp_path / "out")]):
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 1 and r.output.strip() == (
            f"Error: {active}: a bag that rosbag record did not close (.bag.active: stopped before it finished, so "
            f"it has no index): recover it with apple-suction reindex {active} -o {tmp_path / 'run.bag'}"), r.output
    r = CliRunner().invoke(cli, ["reindex", str(active), "-o", str(tmp_path / "run.bag")])
    assert r.exit_code == 0 and CliRunner().invoke(cli, ["info", str(tmp_path / "run.bag")]).exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["fit-force", str(tmp_path / "photo.png"), "-o", str(tmp_path / "out")])
    assert r.exit_code == 1 and r.output.strip() == f"Error: {image}: an image (.png), not a pull test: detect reads it"
    # a file that is not there is no recording: the suffix names nothing
    missing = tmp_path / "missing.bag"
    for argv, said in ((["design-cup", str(missing), "-o", str(tmp_path / "out")], "no such file"),
                       (["report", str(missing), "-o", str(tmp_path / "out")], "no such file or folder"),
                       (["regions", str(missing), "-o", str(tmp_path / "out")], "no such file or folder")):
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 1 and r.output.strip() == f"Error: {missing}: {said}", (argv, r.output)
    # the library functions say the same
    with pytest.raises(PlyError, match=r"a recording \(\.bag\), not a cloud"):
        read_cloud(SAMPLE_BAG)
    with pytest.raises(ForceError, match=r"a point cloud \(\.pcd\), not a pull test"):
        read_force_data(pcd)


def test_a_file_a_stage_wrote_names_its_folder(stage_outputs, tmp_path):
    """A stage's table or JSON given where a recording, a cloud, apple sizes, a pull test or a
    calibration is wanted says whose it is and which commands read its folder. Before,
    design-cup --max-weight-g 300 read regions.csv's radius_mm (each pick's fitted surface
    radius, not the apple's) as apple radii and chose a lip from them; a pick.json given as
    --camera-to-base was "not a calibration: no 4x4 matrix ..."; regions on detections.csv
    named it a table that fit-force and design-cup read."""
    from apple_cli.cup import CupError, read_measurements
    from apple_cli.handeye import HandEyeError, read_hand_eye

    det, reg, cup, force = (stage_outputs / name for name in ("detect", "regions", "cup", "force"))
    pick = sorted(reg.glob("*.pick.json"))[0]
    detect_readers = f"regions, design-cup, report and export-mcap read its folder ({det})"
    detections = "detect's table of detections (frame, stamp_ns, apple, x1, ...)"
    sizes = "not apple sizes (design-cup measures them in a detect output folder)"
    cases = [
        (["regions", det / "detections.csv"],
         f"{det / 'detections.csv'}: {detections}, not a cloud: {detect_readers}"),
        (["regions", det / "camera.json"],
         f"{det / 'camera.json'}: detect's camera.json, not a cloud: {detect_readers}"),
        (["design-cup", det / "detections.csv"], f"{det / 'detections.csv'}: {detections}, {sizes}: {detect_readers}"),
        (["design-cup", reg / "regions.csv", "--max-weight-g", "300"],
         f"{reg / 'regions.csv'}: regions' table of picks (cloud, status, n_points, suitable_fraction, ...), {sizes}: "
         f"report and export-mcap read its folder ({reg})"),
        (["fit-force", det / "detections.csv"], f"{det / 'detections.csv'}: {detections}, not a pull test: "
                                                f"{detect_readers}"),
        (["report", cup / "cup_design.json"], f"{cup / 'cup_design.json'}: design-cup's cup_design.json, not a folder "
                                              f"of stage outputs: report reads its folder ({cup})"),
        (["regions", det, "--camera-to-base", force / "force_fit.json"],
         f"{force / 'force_fit.json'}: fit-force's force_fit.json, not a calibration: report reads its folder "
         f"({force})"),
        (["regions", det, "--camera-to-base", pick], f"{pick}: regions' {pick.name}, not a calibration: report and "
                                                     f"export-mcap read its folder ({reg})"),
    ]
    for argv, message in cases:
        r = CliRunner().invoke(cli, [*map(str, argv), "-o", str(tmp_path / "out")])
        assert r.exit_code == 1 and r.output == f"Error: {message}\n", (argv, r.output)
    assert not (tmp_path / "out").exists()
    # a renamed copy is known by its columns, and said to be read as a folder
    copy = tmp_path / "picks.csv"
    copy.write_bytes((reg / "regions.csv").read_bytes())
    with pytest.raises(CupError, match=r"picks\.csv: regions' table of picks .*: report and export-mcap read a "
                                       r"regions output folder$"):
        read_measurements(copy)
    # a user's table named as a stage's is read by its columns (a calibration by its contents)
    mine = tmp_path / "detections.csv"
    mine.write_text("weight_g,diameter_mm\n250,80\n")
    assert read_measurements(mine).count == 1
    named = tmp_path / "camera.json"
    named.write_text('{"matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}')
    assert read_hand_eye(named).matrix[0, 0] == 1.0
    with pytest.raises(HandEyeError, match="regions' .*pick.json, not a calibration"):
        read_hand_eye(pick)


def test_an_output_folder_of_another_stage_is_refused(stage_outputs, tmp_path):
    """-o naming another stage's folder, or a chain's OUT, is a usage error and writes nothing.
    Before, `regions out/detect -o out/detect` wrote its picks into the detect folder, which
    every command after read as a detect and a regions output at once."""
    import shutil

    chain = tmp_path / "chain"
    shutil.copytree(stage_outputs, chain)
    before = sorted(p.relative_to(chain) for p in chain.rglob("*"))
    det = str(chain / "detect")
    cases = [(["regions", det, "-o", det], f"{det} is a detect output folder (detections.csv): regions writes"),
             (["design-cup", det, "-o", det], f"{det} is a detect output folder (detections.csv): design-cup writes"),
             (["detect", str(SAMPLE_BAG), "-o", str(chain / "regions"), "--detector", "color"],
              f"{chain / 'regions'} is a regions output folder (regions.csv): detect writes"),
             (["fit-force", str(ROOT / "sample_data" / "pull_test.csv"), "-o", str(chain / "cup")],
              f"{chain / 'cup'} is a design-cup output folder (cup_design.json): fit-force writes"),
             (["report", det, "-o", str(chain / "force")],
              f"{chain / 'force'} is a fit-force output folder (force_fit.json): report writes"),
             (["regions", det, "-o", str(chain)],
              f"{chain} holds a chain's stage folders (detect/, regions/, cup/, force/): give regions a folder of its "
              f"own")]
    for argv, message in cases:
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 2 and f"Invalid value for '-o' / '--output': {message}" in " ".join(r.output.split()), \
            (argv, r.output)
    assert sorted(p.relative_to(chain) for p in chain.rglob("*")) == before
    # a stage's own folder is rewritten as before
    r = CliRunner().invoke(cli, ["regions", det, "-o", str(chain / "regions")])
    assert r.exit_code == 0, r.output


def test_regions_of_another_detect_output_are_said(stage_outputs, tmp_path):
    """A regions folder given with the detect output of another recording: export-mcap left its
    picks out without a word, and report counted them as labelled PLY files of their own."""
    import json

    other = tmp_path / "detect1"
    r = CliRunner().invoke(cli, ["detect", str(ROOT / "sample_data" / "scene_0001.bag"), "-o", str(other),
                                 "--detector", "color"])
    assert r.exit_code == 0, r.output
    regions = stage_outputs / "regions"
    n = len(list(regions.glob("*.regions.ply")))
    first = sorted(regions.glob("*.regions.ply"))[0].name[:-len(".regions.ply")]
    r = CliRunner().invoke(cli, ["export-mcap", str(other), str(regions), "-o", str(tmp_path / "x.mcap")])
    assert r.exit_code == 0 and r.stderr == (
        f"Warning: {regions}: {n} labelled cloud(s) match no cloud of the detect output(s) given ({other}) and are "
        f"left out (e.g. {first}): give the detect folder they were cut from\n"), r.output
    r = CliRunner().invoke(cli, ["export-mcap", str(stage_outputs / "detect"), str(other), str(regions), "-o",
                                 str(tmp_path / "y.mcap")])
    assert r.exit_code == 0 and r.stderr == "" and f"/apple_suction/picks: {n}" in r.stdout, r.output
    r = CliRunner().invoke(cli, ["report", str(other), str(regions), "-o", str(tmp_path / "rep"), "--no-figures"])
    assert r.exit_code == 0 and "1 regions-only row(s)" in r.stdout, r.output
    recording = json.loads((regions / f"{first}.pick.json").read_text())["source"]["recording"]
    assert (f"- {n} cloud(s) cut by detect from recordings that no detect output given holds, {recording} ({n}): "
            "counted as regions only (give the detect folder they were cut from)") in \
        (tmp_path / "rep" / "summary.md").read_text().splitlines()
    r = CliRunner().invoke(cli, ["report", str(stage_outputs / "detect"), str(regions), "-o", str(tmp_path / "rep2"),
                                 "--no-figures"])
    assert r.exit_code == 0 and "cut by detect from recordings" not in (tmp_path / "rep2" / "summary.md").read_text()


def test_the_stages_images_are_no_photos(stage_outputs, tmp_path):
    """detect's masks (and cache parts), report's figures, the plots of design-cup and fit-force
    and synth's truth masks, given to detect, are named and left alone. Before, detect read report's figures as
    photos and found 12 apples in the demo's two, and a mask was "an image without colour"; a
    user's photos in another subfolder of a stage's folder are still photos."""
    import shutil

    from conftest import real

    det, cup, force = (stage_outputs / name for name in ("detect", "cup", "force"))
    r = CliRunner().invoke(cli, ["report", str(det), str(cup), str(force), "-o", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    masks = sorted((det / "masks").glob("*.png"))
    detect_readers = f"regions, design-cup, report and export-mcap read its folder ({det})"
    report_readers = "the batch summary, which info shows (no other command reads it)"
    figures = tmp_path / "rep" / "figures"
    truth = ROOT / "sample_data" / "scene_0000.truth" / "masks.png"
    for path, message in (
            (det / "masks", f"detect's masks/, not a recording: {detect_readers}"),
            (masks[0], f"detect's masks/{masks[0].name}, not a photo: {detect_readers}"),
            (det / "parts", f"detect's parts/, not a recording: {detect_readers}"),
            (figures, f"report's figures/, not a recording: {report_readers}"),
            (figures / "scene_0000.png", f"report's figures/scene_0000.png, not a photo: {report_readers}"),
            (cup / "contact_area.png", f"design-cup's contact_area.png, not a photo: report reads its folder ({cup})"),
            (force / "force_fit.png", f"fit-force's force_fit.png, not a photo: report reads its folder ({force})"),
            (truth, "synth's ground truth (masks.png), not a photo: evaluate-detect and evaluate-regions read it "
                    "beside its recording")):
        r = CliRunner().invoke(cli, ["detect", str(path), "-o", str(tmp_path / "d"), "--detector", "color"])
        assert r.exit_code == 1 and r.output == f"Error: {path}: {message}\n", (path, r.output)
    assert not (tmp_path / "d" / "detections.csv").exists()
    # the other files a stage writes, given as apple sizes: named (before: read as CSV, "no
    # weight_g ... column (columns: {)" for a cache part, a tokenizing error for cup_design.md)
    sizes = "not apple sizes (design-cup measures them in a detect output folder)"
    for path, message in ((det / "parts" / "scene_0000.json", f"detect's parts/scene_0000.json, {sizes}: "
                                                              f"{detect_readers}"),
                          (cup / "cup_design.md", f"design-cup's cup_design.md, {sizes}: report reads its folder ({cup})"),
                          (force / "force_fit.md", f"fit-force's force_fit.md, {sizes}: report reads its folder ({force})")):
        r = CliRunner().invoke(cli, ["design-cup", str(path), "-o", str(tmp_path / "c")])
        assert r.exit_code == 1 and r.output == f"Error: {path}: {message}\n", (path, r.output)
    # photos of the user's own beside a detect output's masks/ are read
    mine = tmp_path / "det"
    shutil.copytree(det, mine)
    (mine / "photos").mkdir()
    shutil.copy(real("ecopom_fuji_orchard_1_0m_P1.png"), mine / "photos")
    r = CliRunner().invoke(cli, ["detect", str(mine / "photos"), "-o", str(tmp_path / "d"), "--detector", "color"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["detect", str(real("ecopom_fuji_orchard_1_0m_P1.png")), "-o", str(tmp_path / "e"),
                                 "--detector", "color"])  # the same photo where it lies: the same boxes
    assert r.exit_code == 0, r.output
    found = (tmp_path / "d" / "detections.csv").read_text().splitlines()
    assert len(found) > 1 and found == (tmp_path / "e" / "detections.csv").read_text().splitlines()


def test_a_stage_output_given_as_a_recording_is_named(stage_outputs, tmp_path):
    """A stage's output folder given where a recording is wanted says what it is and which
    commands read it (before: a folder without metadata.yaml is not a rosbag2 recording); an
    export-mcap output is described by its topics (before: no depth image topic)."""
    import json

    out = stage_outputs
    said = {"detect": "a detect output folder (detections.csv), not a recording: regions, design-cup, report and "
                      "export-mcap read it",
            "regions": "a regions output folder (regions.csv), not a recording: report and export-mcap read it",
            "cup": "a design-cup output folder (cup_design.json), not a recording: report reads it",
            "force": "a fit-force output folder (force_fit.json), not a recording: report reads it"}
    for stage, message in said.items():
        for argv in (["detect", str(out / stage), "-o", str(tmp_path / "d")],
                     ["fit-force", str(out / stage), "-o", str(tmp_path / "f")]):
            r = CliRunner().invoke(cli, argv)
            assert r.exit_code == 1 and r.output.strip() == f"Error: {out / stage}: {message}", (argv, r.output)
    r = CliRunner().invoke(cli, ["evaluate-detect", str(out / "regions")])  # before: camera.json: no such file
    assert r.exit_code == 1 and r.output.strip() == (
        f"Error: {out / 'regions'}: a regions output folder (regions.csv), not a detect output: report and "
        "export-mcap read it"), r.output
    r = CliRunner().invoke(cli, ["regions", str(out / "regions"), "-o", str(tmp_path / "r")])
    assert r.exit_code == 1 and r.output.strip() == (
        f"Error: {out / 'regions'}: a regions output folder (regions.csv), no clouds to label: report and export-mcap "
        "read it"), r.output  # before: no .ply or .pcd clouds in this folder (nor a detect output that made none)
    clouds = out / "detect" / "clouds"
    first = sorted(clouds.glob("*.ply"))[0]
    r = CliRunner().invoke(cli, ["info", str(clouds)])
    assert r.exit_code == 1 and r.output.strip() == (
        f"Error: {clouds}: a folder of {len(list(clouds.glob('*.ply')))} cloud(s), not a recording: regions reads "
        f"the folder, info each cloud (e.g. {first})"), r.output
    assert not any((tmp_path / name).exists() for name in "dfr")  # detect read no plot as a photo
    # the other folders the toolkit writes or reads, given to info, are named too
    from apple_cli.synth.scene import write_yolo_sample

    write_yolo_sample(tmp_path / "yolo", 0, 3, 2, 4)
    truth = ROOT / "sample_data" / "scene_0000.truth"
    for folder, message in ((tmp_path / "yolo", "a YOLO dataset (images/, labels/), not a recording: train-detector "
                                                "and evaluate-detector read it, detect its images/"),
                            (tmp_path / "yolo" / "images", "a folder of 1 image(s), not a recording: detect reads it"),
                            (truth, "synth's ground truth, not a recording: evaluate-detect and evaluate-regions "
                                    "read it beside its recording")):
        r = CliRunner().invoke(cli, ["info", str(folder)])
        assert r.exit_code == 1 and r.output.strip() == f"Error: {folder}: {message}", r.output
    mcap = tmp_path / "results.mcap"
    r = CliRunner().invoke(cli, ["export-mcap", str(out / "detect"), str(out / "regions"), "-o", str(mcap)])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["info", str(mcap)])
    assert r.exit_code == 0 and r.output.startswith(f"{mcap}  (mcap, ") and \
        "s): an export-mcap output (results, for Foxglove or RViz), " in r.output.splitlines()[0], r.output
    assert any(line.split()[:2] == ["/apple_suction/picks", "geometry_msgs/msg/PoseStamped"]
               for line in r.output.splitlines()[1:]), r.output
    assert json.loads(CliRunner().invoke(cli, ["info", "--json", str(mcap)]).output)["export_mcap"] is True
    r = CliRunner().invoke(cli, ["detect", str(mcap), "-o", str(tmp_path / "d")])  # still no camera recording
    assert r.exit_code == 1 and r.output == (f"Error: {mcap}: an export-mcap output (results, for Foxglove or RViz), "
                                             "not a recording: info lists its topics\n"), r.output
    r = CliRunner().invoke(cli, ["fit-force", str(mcap), "-o", str(tmp_path / "f")])  # before: no pressure topic ...
    assert r.exit_code == 1 and r.output == (f"Error: {mcap}: an export-mcap output (results, for Foxglove or RViz), "
                                             "not a pull test: info lists its topics\n"), r.output
    # a chain's OUT (make demo, make run): its stage folders beside results.mcap; the folder was
    # read as a recording holding one .mcap (detect: "no depth image topic"), and regions and
    # report called it a folder of 1 recording that info, detect and fit-force read
    import shutil

    run = tmp_path / "run"
    for stage in ("detect", "regions"):
        shutil.copytree(out / stage, run / stage)
    shutil.copy(mcap, run / "results.mcap")
    for argv, instead in ((["detect", str(run), "-o", str(tmp_path / "d")], "not a recording"),
                          (["regions", str(run), "-o", str(tmp_path / "r")], "no clouds to label"),
                          (["report", str(run), "-o", str(tmp_path / "rep")], "no stage output")):
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 1 and r.output.strip() == (
            f"Error: {run}: a folder of stage outputs (detect/, regions/), {instead}: regions, design-cup, report "
            f"and export-mcap read them, each given on its own (e.g. {run / 'detect'})"), (argv, r.output)
    assert not any((tmp_path / name).exists() for name in ("d", "r", "rep"))


def test_a_cloud_cell_outside_clouds_is_refused(stage_outputs, tmp_path):
    """detections.csv names each cloud as clouds/NAME.ply; a hand-edited cell that points
    elsewhere (up and out of the folder, an absolute path) or holds a NUL byte (a ValueError
    traceback in report before) is named in one line by every command that reads the file."""
    import shutil

    table = (stage_outputs / "detect" / "detections.csv").read_text()
    first = table.splitlines()[1].split(",")[9]
    assert first.startswith("clouds/") and first.endswith(".ply")
    argv = (["report", "{w}/detect", "{w}/regions", "-o", "{w}/new/report", "--no-figures"],
            ["design-cup", "{w}/detect", "-o", "{w}/new/cup"],
            ["export-mcap", "{w}/detect", "{w}/regions", "-o", "{w}/new/r.mcap"])
    for cell in ("../../regions/x.ply", "/etc/hostname", "clouds/a\x00b.ply", "clouds/sub/x.ply"):
        work = tmp_path / "w"
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(stage_outputs, work)
        (work / "detect" / "detections.csv").write_text(table.replace(first, cell, 1))
        for command in argv:
            r = CliRunner().invoke(cli, [a.format(w=work) for a in command])
            case = (cell, command[0], r.output)
            assert r.exit_code == 1 and (r.exception is None or isinstance(r.exception, SystemExit)), case
            assert r.output.strip() == (f"Error: {work / 'detect' / 'detections.csv'}: line 2, column cloud: "
                                        f"cannot read {cell!r}"), case
            assert not (work / "new").exists(), case


def test_detections_without_a_box_column_are_refused(stage_outputs, tmp_path):
    """A detections.csv whose header lost a column that report's figures and evaluate-detect
    read (y1: a KeyError traceback in evaluate-detect before) is refused by name."""
    import shutil

    work = tmp_path / "w"
    shutil.copytree(stage_outputs, work)
    table = work / "detect" / "detections.csv"
    header, rest = table.read_text().split("\n", 1)
    assert ",y1," in header
    table.write_text(header.replace(",y1,", ",why1,") + "\n" + rest)
    for argv in (["evaluate-detect", str(work / "detect")],
                 ["report", str(work / "detect"), str(work / "regions"), "-o", str(work / "new")]):
        r = CliRunner().invoke(cli, argv)
        assert r.exit_code == 1 and r.output.strip() == f"Error: {table}: no column y1 (header: " \
            f"{header.replace(',y1,', ',why1,')})", (argv, r.output)
    assert not (work / "new").exists()


def test_yolo_labels_that_are_not_text_are_one_line(tmp_path):
    """A label file of binary bytes (a UnicodeDecodeError traceback in train-detector and
    evaluate-detector before), or with a row that is neither 'class cx cy w h' in 0..1 nor a
    polygon (a row of 6 values, or a polygon's first 4 coordinates, was read as a box)."""
    from apple_cli.detect.train import label_box, load_dataset
    from apple_cli.synth.scene import write_yolo_sample

    write_yolo_sample(tmp_path / "data", 0, 3, 2, 4)
    (label,) = (tmp_path / "data" / "labels").glob("*.txt")
    text = label.read_text()
    rows = len(text.splitlines())
    # a segmentation export: each polygon counts by its bounding box
    boxes = load_dataset(tmp_path / "data")[0].boxes
    label.write_text("".join(f"{line.split()[0]} {cx - w / 2} {cy} {cx} {cy - h / 2} {cx + w / 2} {cy + h / 2}\n"
                             for line in text.splitlines() for cx, cy, w, h in [map(float, line.split()[1:])]))
    np.testing.assert_allclose(load_dataset(tmp_path / "data")[0].boxes, boxes, atol=1e-9)
    assert label_box("0 0.1 0.2 0.3 0.25 0.2 0.6 0.15 0.3") == pytest.approx((0.2, 0.4, 0.2, 0.4))
    for content, message in ((b"0 0.5 0.5 0.1 0.1\n\xff\xfe\n", "not a text label file (invalid start byte at byte 18)"),
                             (text.encode() + b"0 0.5 nan 0.1 0.1\n", f"line {rows + 1}: values must be normalised to 0..1"),
                             (b"0 0.5 0.5\n", "line 1: expected 'class cx cy w h' or a polygon 'class x1 y1 x2 y2 x3 y3 ...', "
                                              "got 3 values"),
                             (b"0 0.5 0.5 0.1 0.1 0.9\n", "line 1: expected 'class cx cy w h' or a polygon 'class x1 y1 x2 "
                                                          "y2 x3 y3 ...', got 6 values"),
                             (b"-1 0.5 0.5 0.1 0.1\n", "line 1: the class -1 is not a whole number >= 0"),
                             (b"0 apple 0.5 0.1 0.1\n", "line 1: 'apple' is not a number (expected 'class cx cy w h', or a polygon)")):
        label.write_bytes(content)
        for argv in (["train-detector", str(tmp_path / "data"), "-o", str(tmp_path / "m.safetensors"),
                      "--epochs", "1", "--img", "64", "--init", "none"],
                     ["evaluate-detector", str(tmp_path / "data"), "--img", "64"]):
            r = CliRunner().invoke(cli, argv)
            assert r.exit_code == 1 and r.output == f"Error: {label}: {message}\n", (argv, r.output)
    assert not (tmp_path / "m.safetensors").exists()


def test_yolo_labels_that_match_no_image_or_hold_corners_are_refused(tmp_path):
    """Labels a detector would have been scored or trained against without a word: no labels/
    folder (labels named label/), label files named for no image (IMAGE.png.txt), corners
    'x1 y1 x2 y2' read as centre and size (recall 0.0 on boxes reaching past the image), or no
    box at all (train-detector trained a model that finds no apple). Label files without an
    image are noted."""
    import shutil

    from apple_cli.detect.train import BOX_OVERHANG, TrainError, label_row, load_dataset
    from apple_cli.synth.scene import write_yolo_sample

    data = tmp_path / "data"
    for k in range(2):
        write_yolo_sample(data, k, 3, 2, 4)
    labels = sorted((data / "labels").glob("*.txt"))
    texts = [p.read_text() for p in labels]
    assert label_row(f"0 0.5 0.01 0.4 {0.02 + 2 * BOX_OVERHANG}")[1][3] == pytest.approx(0.02 + 2 * BOX_OVERHANG)
    with pytest.raises(ValueError, match="reaches 0.03 of the image's size past its edge"):
        label_row("0 0.5 0.01 0.4 0.08")

    def refused(message):
        for argv in (["train-detector", str(data), "-o", str(tmp_path / "m.safetensors"), "--epochs", "1",
                      "--img", "64", "--init", "none"], ["evaluate-detector", str(data), "--img", "64"]):
            r = CliRunner().invoke(cli, argv)
            assert r.exit_code == 1 and r.output == f"Error: {message}\n", (argv, r.output)
        assert not (tmp_path / "m.safetensors").exists()

    shutil.move(data / "labels", data / "label")
    refused(f"{data}: no labels/ folder beside images/ (an image without labels/STEM.txt is taken to hold no apple)")
    shutil.move(data / "label", data / "labels")
    for p in labels:
        p.rename(p.with_name(p.stem + ".png.txt"))
    refused(f"{data / 'labels'}: none of its 2 label file(s) is named for an image (scene_0000.png takes its boxes "
            "from scene_0000.txt; the first label file here is scene_0000.png.txt)")
    for p, text in zip(labels, texts):
        p.with_name(p.stem + ".png.txt").unlink()
        corners = [(float(cx) - float(w) / 2, float(cy) - float(h) / 2, float(cx) + float(w) / 2, float(cy) + float(h) / 2)
                   for _, cx, cy, w, h in map(str.split, text.splitlines())]
        p.write_text("".join(f"0 {x1:.6f} {y1:.6f} {x2:.6f} {y2:.6f}\n" for x1, y1, x2, y2 in corners))
    with pytest.raises(TrainError, match="YOLO rows are 'class cx cy w h' \\(centre and size, normalised\\), not "
                                         "corners"):
        load_dataset(data)
    for p in labels:
        p.write_text("")
    r = CliRunner().invoke(cli, ["train-detector", str(data), "-o", str(tmp_path / "m.safetensors"), "--epochs", "1",
                                 "--img", "64", "--init", "none"])
    assert r.exit_code == 1 and r.output == (
        f"Error: {data}: no apple box in the 2 image(s) trained on: a detector trained so finds none\n"), r.output
    for p, text in zip(labels, texts):
        p.write_text(text)
    (data / "labels" / "scene_0009.txt").write_text(texts[0])
    said = []
    assert [len(s.boxes) for s in load_dataset(data, notes=said)] == [len(t.splitlines()) for t in texts]
    assert said == [f"{data / 'labels'}: 1 label file(s) name no image in images/ (e.g. scene_0009.txt): their boxes "
                    "are not used"]


def test_labels_of_several_classes_are_said_and_can_be_chosen(tmp_path):
    """A YOLO dataset of apples and something else (leaves as class 1, say) trained and scored
    every box as an apple without a word; --label-class keeps the apples."""
    import json

    from apple_cli.detect.train import load_dataset
    from apple_cli.synth.scene import write_yolo_sample

    write_yolo_sample(tmp_path / "data", 0, 3, 2, 4)
    (label,) = (tmp_path / "data" / "labels").glob("*.txt")
    apples = len(label.read_text().splitlines())
    with open(label, "a") as fh:
        fh.write("1 0.05 0.05 0.04 0.04\n1 0.95 0.05 0.04 0.04\n")
    said = []
    assert len(load_dataset(tmp_path / "data", notes=said)[0].boxes) == apples + 2
    assert said == [f"{label.parent}: the labels hold 2 classes, 0 ({apples} boxes), 1 (2 boxes), all taken as apples "
                    "(--label-class K keeps those of class K)"]
    assert len(load_dataset(tmp_path / "data", [0], said)[0].boxes) == apples and len(said) == 1
    r = CliRunner().invoke(cli, ["evaluate-detector", str(tmp_path / "data"), "--img", "64"])
    assert r.exit_code == 0 and r.stderr == f"Warning: {said[0]}\n", r.output
    assert json.loads(r.stdout)["apples"] == apples + 2
    r = CliRunner().invoke(cli, ["evaluate-detector", str(tmp_path / "data"), "--img", "64", "--label-class", "0"])
    assert r.exit_code == 0 and not r.stderr and json.loads(r.stdout)["apples"] == apples, r.output
    r = CliRunner().invoke(cli, ["train-detector", str(tmp_path / "data"), "-o", str(tmp_path / "m.safetensors"),
                                 "--epochs", "1", "--img", "64", "--init", "none", "--label-class", "0"])
    assert r.exit_code == 0, r.output
    record = json.loads((tmp_path / "m.json").read_text())
    assert (record["boxes"], record["label_classes"], record["notes"]) == (apples, [0], [])
    r = CliRunner().invoke(cli, ["train-detector", str(tmp_path / "data"), "-o", str(tmp_path / "n.safetensors"),
                                 "--epochs", "1", "--img", "64", "--init", "none", "--label-class", "2"])
    assert r.exit_code == 1 and r.output.strip() == (
        f"Error: {label.parent}: no box of label class 2 (classes present: 0 ({apples} boxes), 1 (2 boxes))")
    assert not (tmp_path / "n.safetensors").exists()


def test_text_files_saved_with_a_byte_order_mark_read_as_without(tmp_path):
    """Windows editors may save UTF-8 with a byte-order mark: a calibration JSON, a Darknet cfg
    or a YOLO label file so saved was refused (`Unexpected UTF-8 BOM`, `got '\\ufeff[net]'`,
    `expected 'class cx cy w h'`), as CSV tables already were not."""
    from apple_cli.detect.darknet import parse_cfg
    from apple_cli.detect.train import load_dataset
    from apple_cli.handeye import read_hand_eye
    from apple_cli.synth.scene import write_yolo_sample

    bom = b"\xef\xbb\xbf"
    calibration = tmp_path / "hand_eye.json"
    calibration.write_bytes(bom + b'{"translation": [0.45, 0.0, 0.8], "rotation": [1.0, 0.0, 0.0, 0.0]}')
    np.testing.assert_array_equal(read_hand_eye(calibration).matrix[:3, 3], [0.45, 0.0, 0.8])
    cfg = ROOT / "weights" / "apple-yolov3-tiny.cfg"
    (tmp_path / "bom.cfg").write_bytes(bom + cfg.read_bytes())
    assert [(b.kind, b.options) for b in parse_cfg(tmp_path / "bom.cfg")] == \
        [(b.kind, b.options) for b in parse_cfg(cfg)]
    write_yolo_sample(tmp_path / "data", 0, 3, 2, 4)
    (label,) = (tmp_path / "data" / "labels").glob("*.txt")
    boxes = load_dataset(tmp_path / "data")[0].boxes
    label.write_bytes(bom + label.read_bytes())
    np.testing.assert_array_equal(load_dataset(tmp_path / "data")[0].boxes, boxes)
    # train-detector read its cfg on its own: a BOM was refused and bytes that are not UTF-8 were a
    # UnicodeDecodeError traceback
    (tmp_path / "binary.cfg").write_bytes(b"\xff\xfe\x00junk")
    for name, code in (("bom.cfg", 0), ("binary.cfg", 1)):
        r = CliRunner().invoke(cli, ["train-detector", str(tmp_path / "data"), "-o", str(tmp_path / "m.safetensors"),
                                     "--cfg", str(tmp_path / name), "--epochs", "1", "--img", "64", "--init", "none"])
        assert r.exit_code == code and (code == 0 or r.output.strip() == (
            f"Error: {tmp_path / name}: cannot read cfg (UnicodeDecodeError: 'utf-8' codec can't decode byte 0xff in "
            "position 0: invalid start byte)")), r.output


def test_supervisely_objects_without_a_class_or_points(tmp_path):
    """evaluate-detector on a photo reads its Supervisely boxes: an object without its
    classTitle (a KeyError traceback before) or its points is named; a polygon counts by its
    bounding box, as a rectangle by its corners."""
    import json
    import shutil

    from apple_cli.detect.train import supervisely_boxes

    src = FIXTURE.parent / "ecopom_fuji_orchard_1_0m_P1.json"
    doc = json.loads(src.read_text())
    boxes = supervisely_boxes(src)
    assert len(boxes) == len(doc["objects"]) and sum(t == "apple_manual_annot" for t, _ in boxes) == 7
    first = doc["objects"][0]
    (x1, y1), (x2, y2) = first["points"]["exterior"]
    assert boxes[0] == (first["classTitle"], [min(x1, x2), min(y1, y2), max(x1, x2), max(y1, y2)])
    polygon = dict(first, geometryType="polygon", points={"exterior": [[10, 40], [30, 5], [50, 60]], "interior": []})
    (tmp_path / "p.json").write_text(json.dumps({"objects": [polygon]}))
    assert supervisely_boxes(tmp_path / "p.json") == [(first["classTitle"], [10.0, 5.0, 50.0, 60.0])]
    photo = tmp_path / "photo.png"
    shutil.copy(FIXTURE.parent / "ecopom_fuji_orchard_1_0m_P1.png", photo)
    for i, broken in ((3, {k: v for k, v in doc["objects"][3].items() if k != "classTitle"}),
                      (5, dict(doc["objects"][5], points={"exterior": [[1, "x"], [2, 3]]})),
                      (0, "not an object")):
        objects = list(doc["objects"])
        objects[i] = broken
        (tmp_path / "photo.json").write_text(json.dumps(dict(doc, objects=objects)))
        r = CliRunner().invoke(cli, ["evaluate-detector", str(photo)])
        assert r.exit_code == 1 and r.output.strip() == (
            f"Error: {tmp_path / 'photo.json'}: object {i} has no classTitle or no exterior points"), r.output


def test_a_photos_supervisely_annotation_is_found_where_supervisely_puts_it(tmp_path):
    """evaluate-detector finds a photo's annotation under Supervisely's own name (IMAGE.png.json,
    beside the photo or in the dataset's ann/ folder) as well as IMAGE.json, and names the three
    when none is there (before: only IMAGE.json, `not a readable JSON file ([Errno 2] ...)`); the
    annotation given instead scores its photo (before: `not a readable image`). An
    annotation drawn on an image of another size (a photo resized since) is refused: its boxes
    were scored where the apples are not, without a word. A recording or a Supervisely dataset
    folder given is named."""
    import shutil

    import cv2

    from apple_cli.detect.train import TrainError, supervisely_annotation, supervisely_boxes, supervisely_photo

    src = FIXTURE.parent / "ecopom_fuji_orchard_1_0m_P1"
    dataset = tmp_path / "orchard"
    for folder in ("img", "ann"):
        (dataset / folder).mkdir(parents=True)
    photo = dataset / "img" / "P1.png"
    shutil.copy(src.with_suffix(".png"), photo)
    shutil.copy(src.with_suffix(".json"), dataset / "ann" / "P1.png.json")
    assert supervisely_annotation(photo) == dataset / "ann" / "P1.png.json"
    shutil.copy(src.with_suffix(".json"), dataset / "img" / "P1.json")
    assert supervisely_annotation(photo) == dataset / "img" / "P1.json"  # beside the photo comes first
    shutil.copy(src.with_suffix(".json"), dataset / "img" / "P1.png.json")
    assert supervisely_annotation(photo) == dataset / "img" / "P1.png.json"
    # the annotation given instead reads its photo (it was `not a readable image`)
    for ann in (dataset / "ann" / "P1.png.json", dataset / "img" / "P1.json", dataset / "img" / "P1.png.json"):
        assert supervisely_photo(ann) == photo, ann
    ann = dataset / "img" / "P1.png.json"
    by_photo, by_annotation = (CliRunner().invoke(cli, ["evaluate-detector", str(p)]) for p in (photo, ann))
    assert json.loads(by_photo.output)["apples"] == 7
    assert json.loads(by_annotation.output) == {**json.loads(by_photo.output), "data": str(ann)}
    lone = tmp_path / "lone.png"
    shutil.copy(src.with_suffix(".png"), lone)
    r = CliRunner().invoke(cli, ["evaluate-detector", str(lone)])
    assert r.exit_code == 1 and r.output.strip() == (
        f"Error: {lone}: no Supervisely annotation for it (none of {tmp_path / 'lone.png.json'}, "
        f"{tmp_path / 'lone.json'}, {tmp_path.parent / 'ann' / 'lone.png.json'} exists)"), r.output
    # the real annotation says it was drawn on the 1920x1080 photo
    assert sum(t == "apple_manual_annot" for t, _ in supervisely_boxes(src.with_suffix(".json"), (1920, 1080))) == 7
    with pytest.raises(TrainError, match="drawn on a 1920x1080 image, and the photo is 960x540"):
        supervisely_boxes(src.with_suffix(".json"), (960, 540))
    # a box moved off the photo (a coordinate mistyped) was scored as an apple never found
    doc = json.loads(src.with_suffix(".json").read_text())
    doc["objects"][2]["points"]["exterior"] = [[1088, 7060], [1213, 8210]]
    (tmp_path / "off.json").write_text(json.dumps(doc))
    with pytest.raises(TrainError, match=r"off.json: object 2's box \(1088, 7060, 1213, 8210\) lies outside "
                                         r"the 1920x1080 photo"):
        supervisely_boxes(tmp_path / "off.json", (1920, 1080))
    assert len(supervisely_boxes(tmp_path / "off.json")) == len(doc["objects"])  # no photo to check it on
    r = CliRunner().invoke(cli, ["evaluate-detector", str(tmp_path / "off.json")])
    tried = ", ".join(str(tmp_path / f"off{suffix}") for suffix in (".png", ".jpg", ".jpeg", ".bmp"))
    assert r.exit_code == 1 and r.output.strip() == (
        f"Error: {tmp_path / 'off.json'}: no photo of this annotation found (none of {tried} exists): give the photo")
    half = tmp_path / "half.png"
    cv2.imwrite(str(half), cv2.resize(cv2.imread(str(src.with_suffix(".png"))), (960, 540)))
    shutil.copy(src.with_suffix(".json"), tmp_path / "half.json")
    r = CliRunner().invoke(cli, ["evaluate-detector", str(half)])
    assert r.exit_code == 1 and r.output.strip() == (
        f"Error: {tmp_path / 'half.json'}: its boxes are drawn on a 1920x1080 image, and the photo is 960x540 "
        "(resized since, or another photo's annotation?)"), r.output
    r = CliRunner().invoke(cli, ["evaluate-detector", str(dataset)])
    assert r.exit_code == 1 and r.output.strip() == (
        f"Error: {dataset}: a Supervisely dataset (img/, ann/), not a YOLO dataset: evaluate-detector reads its "
        f"photos ({dataset / 'img'}/*)"), r.output
    r = CliRunner().invoke(cli, ["evaluate-detector", str(SAMPLE_BAG)])
    assert r.exit_code == 1 and r.output.strip().startswith(
        f"Error: {SAMPLE_BAG}: a recording (.bag), not a photo: info, detect and fit-force read it"), r.output


def test_damage_messages_are_one_short_line():
    from apple_cli.recordings.base import damage_message

    assert damage_message(ValueError("Could not parse:\n  'MSG: x/y'\n")) == "Could not parse: 'MSG: x/y'"
    assert damage_message(AssertionError()) == "damaged file (AssertionError in the reader)"
    assert damage_message(OverflowError("cannot fit 'int' into an index-sized integer")) == \
        "damaged file (a record declares an impossible length)"
    assert "larger than this machine's memory" in damage_message(MemoryError())
    long = damage_message(ValueError("x" * 1000))
    assert len(long) == 160 and long.endswith("...")


def test_fit_hinge_refuses_readings_it_cannot_fit():
    """fit_hinge is public (a node fits its own samples): NaN readings (a LAPACK 'illegal value'
    on stderr and a LinAlgError before), text (a ValueError), unequal lengths (an IndexError)."""
    from apple_cli.force import ForceError, fit_hinge

    p, f = [0.01, 0.02, 0.03, 0.04], [1.0, 2.0, 3.0, 4.0]
    for pressure, force, message in (([0.01, np.nan, 0.03, 0.04], f, "readings must be finite"),
                                     (p, [1.0, 2.0, np.inf, 4.0], "readings must be finite"),
                                     (["a"] * 4, f, "readings must be numbers"),
                                     (p, f[:3], "4 pressure\\(s\\) but 3 force\\(s\\)")):
        with pytest.raises(ForceError, match=f"group g: {message}"):
            fit_hinge(pressure, force, "g")
    assert fit_hinge(p, f).slope == pytest.approx(100.0)


PULL_TEST = ROOT / "sample_data" / "pull_test.csv"
PULL_COLUMNS = "(columns: object, cup_mm, ball_diameter_mm, pressure_mpa, force_n)"


@pytest.mark.parametrize("table,flags,said", [
    (PULL_TEST, ["--pressure-col", "nope"], f"{PULL_TEST}: no column 'nope' {PULL_COLUMNS}"),
    (PULL_TEST, ["--group-by", "nope"], f"{PULL_TEST}: no grouping column 'nope' {PULL_COLUMNS}"),
    (PULL_TEST, ["--pressure-col", "force_n", "--force-col", "force_n"],
     f"{PULL_TEST}: 'force_n' cannot be both the pressure and the force column"),
    ("pressure_mpa,force_n\n0.01,\n,2\n", [], "{table}: no row with both 'pressure_mpa' and 'force_n'"),
    ("pressure_mpa,force_n\n0.01,1\n0.02,2\n", [], "group all: 2 sample(s), at least 3 needed"),
    ("pressure_mpa,force_n\n0.01,1\n0.01,2\n0.01,3\n0.01,3\n", [],
     "group all: no pressure spread in the linear part (4 samples)"),
])
def test_a_pull_test_that_cannot_be_fitted_is_named(tmp_path, table, flags, said):
    # columns that are not there, one column for both, no complete row, too few samples, one vacuum
    if isinstance(table, str):
        (tmp_path / "pull.csv").write_text(table)
        table = tmp_path / "pull.csv"
    r = CliRunner().invoke(cli, ["fit-force", str(table), "-o", str(tmp_path / "out"), *flags])
    assert r.exit_code == 1 and r.output.strip() == f"Error: {said.format(table=table)}", r.output
    assert not (tmp_path / "out").exists()
