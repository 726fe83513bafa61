"""The chain: make targets rebuild only what changed, Dask equals serial, MCAP export round
trip, report numbers against the stage outputs."""

import csv
import dataclasses
import importlib
import inspect
import json
import os
import platform
import re
import shutil
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from apple_cli.cli import cli
from apple_cli.detect.stage import DetectOptions, detect_batch

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def two_scenes(tmp_path_factory):
    from apple_cli.synth import write_scene

    d = tmp_path_factory.mktemp("chain")
    for i in range(2):
        write_scene(d, i, 21, 2, 3, 1, "bag")
    return d


@pytest.fixture(scope="module")
def chain(two_scenes, tmp_path_factory):
    out = tmp_path_factory.mktemp("chain_out")
    runner = CliRunner()
    recs = [str(two_scenes / f"scene_000{i}.bag") for i in range(2)]
    for args in (["detect", *recs, "-o", out / "detect", "--detector", "color"],
                 ["regions", out / "detect", "-o", out / "regions"],
                 ["design-cup", out / "detect", "-o", out / "cup"]):
        r = runner.invoke(cli, list(map(str, args)))
        assert r.exit_code == 0, r.output
    return out


def test_dask_local_equals_serial(two_scenes, tmp_path):
    from apple_cli.batch import DASK_WORKER_MALLOC_ENV, _dask_client, close_workers

    recs = [two_scenes / f"scene_000{i}.bag" for i in range(2)]
    opts = DetectOptions(detector="color")
    detect_batch(recs, tmp_path / "serial", opts)
    close_workers()  # this test starts its own LocalCluster
    env_before = dict(os.environ)
    with socket.socket() as busy, warnings.catch_warnings():
        try:  # as another run's cluster would: Dask's default HTTP port taken
            busy.bind(("127.0.0.1", 8787))
            busy.listen()
        except OSError:
            pass  # taken already, which tests the same
        warnings.filterwarnings("error", message="Port .* is already in use")  # it warned before
        detect_batch(recs, tmp_path / "dask", opts, jobs=2, dask="local")
    assert dict(os.environ) == env_before  # the workers' settings do not leak into this process
    seen = _dask_client("local", 2).run(os.getenv, "MALLOC_MMAP_THRESHOLD_")  # the cluster kept for the chain
    assert sorted(seen.values()) == [DASK_WORKER_MALLOC_ENV["MALLOC_MMAP_THRESHOLD_"]] * 2
    detect_batch(recs, tmp_path / "procs", opts, jobs=2)
    files = sorted(p.relative_to(tmp_path / "serial") for p in (tmp_path / "serial").rglob("*") if p.is_file())
    assert len(files) > 4
    for other in ("dask", "procs"):
        for f in files:
            assert (tmp_path / "serial" / f).read_bytes() == (tmp_path / other / f).read_bytes(), (other, f)


def test_dask_scheduler_address_equals_serial(chain, tmp_path):
    # `--dask ADDRESS` joins a scheduler someone else started (here a LocalCluster of one process)
    from dask.distributed import LocalCluster

    from apple_cli.batch import _environment_restored, close_workers

    # (Dask's nanny would leave MALLOC_TRIM_THRESHOLD_ and others in this process's environment)
    with _environment_restored(), LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                               dashboard_address=":0") as cluster:
        r = CliRunner().invoke(cli, ["regions", str(chain / "detect"), "-o", str(tmp_path / "regions"),
                                     "--dask", cluster.scheduler_address])
        close_workers()  # the client this run joined with, before the cluster goes
        ran = cluster.scheduler.task_prefixes  # the clouds went to that scheduler, not serially here
    assert r.exit_code == 0, r.output
    assert "call_chunk" in ran  # batch._call_chunk tasks (Dask drops the leading underscore)
    files = sorted(p.name for p in (chain / "regions").iterdir() if p.is_file())
    assert len(files) > 3 and files == sorted(p.name for p in (tmp_path / "regions").iterdir() if p.is_file())
    for f in files:
        assert (chain / "regions" / f).read_bytes() == (tmp_path / "regions" / f).read_bytes(), f


def test_worker_pool_stays_warm_between_batches():
    # the second stage of a chain runs in the same worker processes; close_workers stops them.
    # (While a pool starts, this process takes items from the end of the queue itself.)
    from apple_cli.batch import _POOLS, close_workers, run_batch

    first, _ = run_batch(_worker_pid, list(range(80)), jobs=2)
    second, _ = run_batch(_worker_pid, list(range(6)), jobs=2)
    workers = set(first) - {os.getpid()}
    assert os.getpid() not in second and set(second) <= workers  # the same warm workers
    assert first[0] != os.getpid() and workers  # the head of a long queue goes to the workers
    close_workers()
    assert not _POOLS
    third, _ = run_batch(_worker_pid, list(range(80)), jobs=2)
    assert not (set(third) - {os.getpid()}) & set(second)
    close_workers()


def _worker_pid(_item):
    time.sleep(0.05)  # long enough that both workers take items
    return os.getpid()


def test_a_killed_worker_costs_only_the_input_that_kills_it(tmp_path):
    # the out-of-memory killer ends a worker with SIGKILL: the whole pool broke, every other
    # input of the batch was lost and the CLI ended in a BrokenProcessPool traceback. Now the
    # inputs in flight run again alone on a fresh pool: one that kills its worker once (two big
    # inputs at once) comes back, one that kills it alone too is the batch's one failure
    from apple_cli.batch import WORKER_KILLED, Failure, _process_pool, close_workers, run_batch

    _process_pool(2)[1].result()  # the pool is up, so every item goes to a worker
    items = [(i, str(tmp_path / f"once_{i}")) for i in range(12)]
    results, failures = run_batch(_killed_on, items, jobs=2)
    assert failures == [Failure(str(items[3]), WORKER_KILLED)]
    assert results == [None if i == 3 else i * 10 for i in range(12)]
    assert (tmp_path / "once_7").exists()  # item 7 did kill its worker once
    assert run_batch(_worker_pid, list(range(4)), jobs=2)[1] == []  # the fresh pool stays usable
    close_workers()


def test_a_killed_dask_worker_costs_only_the_input_that_kills_it(tmp_path):
    # Dask retries a task whose worker died up to distributed.scheduler.allowed-failures (0
    # here, to be quick), then its KilledWorker ended the CLI in a traceback: now that task's
    # items run again one at a time, and only the one that kills its worker alone fails
    import dask
    from dask.distributed import LocalCluster

    from apple_cli.batch import WORKER_KILLED, Failure, _environment_restored, close_workers, run_batch

    items = [(i, str(tmp_path / f"once_{i}")) for i in range(10)]
    with _environment_restored(), dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        results, failures = run_batch(_killed_on, items, dask=cluster.scheduler_address)
        close_workers()
    assert failures == [Failure(str(items[3]), WORKER_KILLED)]
    assert results == [None if i == 3 else i * 10 for i in range(10)]


def _killed_on(item):
    import multiprocessing
    import signal

    i, marker = item
    if multiprocessing.current_process().name != "MainProcess":  # never kill the test itself
        if i == 3 or (i == 7 and not os.path.exists(marker)):
            open(marker, "w").close()
            os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.05)
    return i * 10


def test_make_rebuilds_only_the_touched_chain(two_scenes, tmp_path):
    if not (ROOT / ".venv" / ".installed").exists():
        pytest.skip("needs make setup")
    recs = f"{two_scenes}/scene_0000.bag {two_scenes}/scene_0001.bag"
    target = f"{tmp_path}/regions/regions.csv"
    cmd = ["make", "-C", str(ROOT), f"DEMO={tmp_path}", f"RECORDINGS={recs}", "DETECT_FLAGS=--detector color", "MODEL="]
    subprocess.run(cmd + [target], check=True, capture_output=True)
    assert subprocess.run(cmd + ["-q", target]).returncode == 0
    picks = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "regions").glob("*.pick.json")}
    assert any(n.startswith("scene_0000") for n in picks) and any(n.startswith("scene_0001") for n in picks)
    # the sample calibration puts the robot's base on the table, 0.8 m under the camera, z up:
    # every pick sits on an apple's upper side, 2-12 cm above the table, approached from above
    for name in picks:
        doc = json.loads((tmp_path / "regions" / name).read_text())
        if doc["status"] == "ok":
            assert doc["base_frame"] == "base_link" and 0.02 < doc["base"]["position"][2] < 0.12, (name, doc["base"])
            assert doc["base"]["approach"][2] < -0.5, (name, doc["base"])
    time.sleep(0.05)
    os.utime(two_scenes / "scene_0000.bag")
    assert subprocess.run(cmd + ["-q", target]).returncode != 0
    subprocess.run(cmd + [target], check=True, capture_output=True)
    after = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "regions").glob("*.pick.json")}
    for name, t in picks.items():
        if name.startswith("scene_0001"):
            assert after[name] == t, name  # the untouched recording's chain was not redone
        else:
            assert after[name] > t, name
    # a changed flag or input list is no newer file: each stage's settings file stands for them
    assert subprocess.run(cmd + ["-q", target]).returncode == 0
    assert subprocess.run(cmd + ["-q", target, "REGIONS_FLAGS=--pick-margin-mm 8"]).returncode != 0
    one = [a if not a.startswith("RECORDINGS=") else f"RECORDINGS={two_scenes}/scene_0001.bag" for a in cmd]
    assert subprocess.run(one + ["-q", f"{tmp_path}/detect/detections.csv"]).returncode != 0
    # the settings files are made by their rules, so a chain whose settings were deleted (what
    # `make clean demo` does after the Makefile is read) still builds
    shutil.rmtree(tmp_path / ".make")
    subprocess.run(cmd + [target], check=True, capture_output=True)
    assert subprocess.run(cmd + ["-q", target]).returncode == 0
    # a `make run` with its own flags leaves the demo's settings alone (it rewrote them, and the
    # next `make demo` redid the stages those flags reach)
    run = cmd + ["-n", "run", f"REC={two_scenes}/scene_0000.bag", f"OUT={tmp_path}/run",
                 "REGIONS_FLAGS=--pick-margin-mm 8", "CUP_FLAGS=--safety 3"]
    subprocess.run(run, check=True, capture_output=True)
    assert subprocess.run(cmd + ["-q", target]).returncode == 0


def test_make_run_chains_the_users_recordings_without_the_samples(two_scenes, tmp_path):
    # `make run` must not borrow the demo's calibration or pull test: base poses from the sample
    # calibration would look right and put the cup somewhere else
    cmd = ["make", "-C", str(ROOT), "-n", "run", f"REC={two_scenes}/*.bag", f"OUT={tmp_path}/run"]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    lines = [line for line in out.splitlines() if line.startswith(".venv/bin/apple-suction ")]
    assert [line.split()[1] for line in lines] == ["detect", "regions", "design-cup", "report", "export-mcap"], out
    assert f"detect {two_scenes}/scene_0000.bag {two_scenes}/scene_0001.bag -o {tmp_path}/run/detect" in lines[0]
    assert "sample_data" not in "\n".join(lines) and "--camera-to-base" not in "\n".join(lines)
    (tmp_path / "cal.yaml").write_bytes((ROOT / "sample_data" / "hand_eye.yaml").read_bytes())
    (tmp_path / "pull.csv").write_bytes((ROOT / "sample_data" / "pull_test.csv").read_bytes())
    given = [f"CAMERA_TO_BASE={tmp_path}/cal.yaml", f"PULL_TEST={tmp_path}/pull.csv", "FORCE_FLAGS=--group-by object"]
    both = subprocess.run(cmd + given, check=True, capture_output=True, text=True).stdout
    assert f"regions {tmp_path}/run/detect -o {tmp_path}/run/regions --camera-to-base {tmp_path}/cal.yaml" in both
    assert f"fit-force {tmp_path}/pull.csv -o {tmp_path}/run/force --group-by object" in both
    assert f"{tmp_path}/run/cup {tmp_path}/run/force -o {tmp_path}/run/report" in both
    for bad, said in ((["run"], "make run needs REC="), (["run", f"REC={tmp_path}/none/*.bag"], "no recording matches"),
                      (["run", f"REC={two_scenes}/scene_0000.bag {two_scenes}/typo.bag"], "matches '" + f"{two_scenes}/typo.bag'"),
                      (["run", f"REC={two_scenes}/*.bag", "OUT=out/demo"], "OUT is the demo's folder")):
        r = subprocess.run(["make", "-C", str(ROOT), "-n"] + bad, capture_output=True, text=True)
        assert r.returncode == 2 and said in r.stderr, (bad, r.stderr)


def test_later_stages_find_the_recordings_from_another_folder(two_scenes, tmp_path, monkeypatch):
    # camera.json keeps each recording's path as detect was given it, relative to where it ran;
    # report, export-mcap and evaluate-detect run from another folder, or on the tree copied
    # elsewhere, lost the images (and evaluate-detect said "no synth truth beside it")
    proj = tmp_path / "proj"
    (proj / "rec").mkdir(parents=True)
    shutil.copy(two_scenes / "scene_0000.bag", proj / "rec")
    shutil.copytree(two_scenes / "scene_0000.truth", proj / "rec" / "scene_0000.truth")
    monkeypatch.chdir(proj)
    for args in (["detect", "rec/scene_0000.bag", "-o", "out/det", "--detector", "color"],
                 ["regions", "out/det", "-o", "out/reg"]):
        r = CliRunner().invoke(cli, args)
        assert r.exit_code == 0, r.output
    cam = json.loads((proj / "out" / "det" / "camera.json").read_text())["recordings"]["scene_0000"]
    assert (cam["path"], cam["path_from_output"]) == ("rec/scene_0000.bag", "../../rec/scene_0000.bag")
    moved = tmp_path / "moved"
    proj.rename(moved)
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(cli, ["evaluate-detect", str(moved / "out" / "det")])
    assert r.exit_code == 0, r.output
    scores = json.loads(r.output.splitlines()[-1])
    assert (scores["truth_apples"], scores["recall"]) == (2, 1.0), scores
    r = CliRunner().invoke(cli, ["report", str(moved / "out" / "det"), str(moved / "out" / "reg"), "-o", "rep"])
    assert r.exit_code == 0 and "no figure" not in r.output and (tmp_path / "rep" / "figures" / "scene_0000.png").is_file()
    r = CliRunner().invoke(cli, ["export-mcap", str(moved / "out" / "det"), str(moved / "out" / "reg"), "-o", "x.mcap"])
    assert r.exit_code == 0 and "/apple_suction/color/image: 1" in r.output and "Warning" not in r.output, r.output


def test_a_machine_without_libusb_gets_one_line_that_says_what_to_install(two_scenes, chain, tmp_path):
    # open3d links libusb-1.0-0, which `make setup` installs only as root; without it every
    # cloud of a batch failed with a bare "libusb-1.0.so.0: cannot open shared object file",
    # and any --jobs run, detect's too (which never needs open3d), ended in "Aborted!"
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(
        "import builtins\n_real = builtins.__import__\n"
        "def _imp(name, *a, **k):\n"
        "    if name.split('.')[0] == 'open3d':\n"
        "        raise OSError('libusb-1.0.so.0: cannot open shared object file: No such file or directory')\n"
        "    return _real(name, *a, **k)\n"
        "builtins.__import__ = _imp\n")
    env = {**os.environ, "PYTHONPATH": str(shim)}
    exe = [sys.executable, "-m", "apple_cli"]
    for jobs in ("1", "2"):
        r = subprocess.run(exe + ["regions", str(chain / "detect"), "-o", str(tmp_path / f"reg{jobs}"), "--jobs", jobs],
                           env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 1 and r.stderr.count("\n") == 1, r.stderr
        assert r.stderr.startswith("Error: open3d cannot load (libusb-1.0.so.0: cannot open shared object file"), r.stderr
        assert r.stderr.rstrip().endswith("install it with sudo apt-get install -y libusb-1.0-0"), r.stderr
        assert not (tmp_path / f"reg{jobs}" / "regions.csv").exists()
    r = subprocess.run(exe + ["detect", str(two_scenes / "scene_0000.bag"), str(two_scenes / "scene_0001.bag"),
                              "-o", str(tmp_path / "det"), "--jobs", "2", "--detector", "color"],
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "det" / "detections.csv").read_bytes() == (chain / "detect" / "detections.csv").read_bytes()


def test_a_recording_named_twice_is_read_once(two_scenes, chain, tmp_path):
    # a glob and a name for one file (`rec/*.bag rec/a.bag`) read it twice, as scene_0000 and
    # scene_0000_bag: its apples counted twice in detections.csv and the report
    again = two_scenes.parent / two_scenes.name / ".." / two_scenes.name / "scene_0000.bag"
    r = CliRunner().invoke(cli, ["detect", str(two_scenes / "scene_0000.bag"), str(two_scenes / "scene_0001.bag"),
                                 str(again), "-o", str(tmp_path / "det"), "--detector", "color"])
    assert r.exit_code == 0 and "2 input(s)" in r.output, r.output
    assert (tmp_path / "det" / "detections.csv").read_bytes() == (chain / "detect" / "detections.csv").read_bytes()


def test_mcap_round_trip(chain, tmp_path):
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    from apple_cli.ply import read_ply

    base = tmp_path / "base.json"
    base.write_text(json.dumps([[1, 0, 0, 0.5], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]]))
    r = CliRunner().invoke(cli, ["export-mcap", str(chain / "detect"), str(chain / "regions"), "-o",
                                 str(tmp_path / "r.mcap"), "--camera-to-base", str(base)])
    assert r.exit_code == 0, r.output
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with open(tmp_path / "r.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics == {"/apple_suction/color/image": "sensor_msgs/msg/Image",
                          "/apple_suction/color/annotations": "foxglove_msgs/msg/ImageAnnotations",
                          "/apple_suction/apples/cloud": "sensor_msgs/msg/PointCloud2",
                          "/apple_suction/picks": "geometry_msgs/msg/PoseStamped",
                          "/apple_suction/markers": "visualization_msgs/msg/MarkerArray",
                          "/apple_suction/base/picks": "geometry_msgs/msg/PoseStamped",
                          "/apple_suction/base/markers": "visualization_msgs/msg/MarkerArray",
                          "/tf_static": "tf2_msgs/msg/TFMessage"}
        assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
        msgs = [(ch.topic, ts.deserialize_cdr(m.data, sch.name)) for sch, ch, m in reader.iter_messages()
                if not sch.name.startswith("foxglove_msgs/")]
    clouds = [m for t, m in msgs if t == "/apple_suction/apples/cloud"]
    first = clouds[0]
    assert [f.name for f in first.fields] == ["x", "y", "z", "rgb", "radius", "label"]
    assert first.header.frame_id == "camera_color_optical_frame"
    data = np.frombuffer(first.data.tobytes(), np.uint8).reshape(first.width, first.point_step)
    xyz = data[:, :12].copy().view("<f4")
    labels = data[:, 20]
    rows = [r for r in csv.DictReader(open(chain / "detect" / "detections.csv")) if r["recording"] == "scene_0000"]
    plys = [read_ply(chain / "regions" / (Path(r["cloud"]).name[:-4] + ".regions.ply")) for r in rows if r["cloud"]]
    want = np.concatenate([p.points for p in plys]).astype(np.float32)
    assert np.array_equal(xyz, want)
    assert np.array_equal(labels, np.concatenate([p.extra["label"] for p in plys]))
    pick0 = json.loads((chain / "regions" / (Path(rows[0]["cloud"]).name[:-4] + ".pick.json")).read_text())
    poses = [m for t, m in msgs if t == "/apple_suction/picks"]
    p = poses[0].pose.position
    assert [p.x, p.y, p.z] == pytest.approx(pick0["position"])
    bp = [m for t, m in msgs if t == "/apple_suction/base/picks"][0].pose.position
    assert [bp.x, bp.y, bp.z] == pytest.approx([pick0["position"][0] + 0.5, -pick0["position"][1],
                                                1.0 - pick0["position"][2]])
    # one static transform relates the two frames, so a viewer shows both sets of topics together
    (tf,) = [m for t, m in msgs if t == "/tf_static"]
    (link,) = tf.transforms
    assert (link.header.frame_id, link.child_frame_id) == ("base", "camera_color_optical_frame")
    v, q = link.transform.translation, link.transform.rotation
    assert [v.x, v.y, v.z, q.x, q.y, q.z, q.w] == [0.5, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]  # a half turn about x
    markers = [m for t, m in msgs if t == "/apple_suction/markers"][0].markers
    assert markers[0].action == 3 and {mk.type for mk in markers[1:]} == {0, 3}  # DELETEALL; arrows, cylinders
    # the cup discs are amber where the pick kept its whole clearance, red where it was relaxed
    docs = [json.loads((chain / "regions" / (Path(r["cloud"]).name[:-4] + ".pick.json")).read_text())
            for r in rows if r["cloud"]]
    full = [d["full_clearance"] for d in docs if d["status"] == "ok"]
    assert [mk.color.g for mk in markers if mk.type == 3] == pytest.approx([0.8 if f else 0.2 for f in full])
    # Foxglove's Image panel draws each frame's boxes, in its pick's colour, and the seats where
    # the colour camera sees them; read with the types the file's own schemas define
    from rosbags.highlevel import AnyReader

    from apple_cli.camera import Intrinsics
    from apple_cli.export import pick_colour

    with AnyReader([tmp_path / "r.mcap"]) as reader:
        conn = [c for c in reader.connections if c.topic == "/apple_suction/color/annotations"]
        drawn = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conn)]
    camera = json.loads((chain / "detect" / "camera.json").read_text())["recordings"]["scene_0000"]
    frame0 = [r for r in rows if r["frame"] == "0"]
    first = drawn[0]
    assert len(drawn) == 2 and len(first.points) == len(first.texts) == len(frame0)
    for box, text, row in zip(first.points, first.texts, frame0):
        x1, y1, x2, y2 = (float(row[k]) for k in ("x1", "y1", "x2", "y2"))
        assert box.type == 2 and [(p.x, p.y) for p in box.points] == [(x1, y1), (x2, y1), (x2, y2), (x1, y2)]
        doc = json.loads((chain / "regions" / (Path(row["cloud"]).name[:-4] + ".pick.json")).read_text())
        c = box.outline_color
        assert (c.r, c.g, c.b) == pick_colour(doc) and text.text.startswith(f"apple {row['apple']}, track ")
    seats = [json.loads((chain / "regions" / (Path(r["cloud"]).name[:-4] + ".pick.json")).read_text())
             for r in frame0]
    seats = [d["position"] for d in seats if d["status"] == "ok"]
    want = Intrinsics.from_dict(camera["color_intrinsics"]).project(np.asarray(seats))
    assert np.allclose([(c.position.x, c.position.y) for c in first.circles], want)


def test_mcap_markers_follow_each_apple_and_clear_the_frame_before(chain, tmp_path):
    # RViz and Foxglove keep a marker until its id is reused or it is deleted: each frame's
    # MarkerArray starts with a DELETEALL, and an apple's markers keep their id (its track in
    # regions.csv) from frame to frame, as its box's text says
    from rosbags.highlevel import AnyReader

    regions = tmp_path / "regions"
    shutil.copytree(chain / "regions", regions)
    with open(regions / "regions.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    for row in table:  # tracks that are not detect's apple numbers, as on a belt
        row["track"] = str(40 + 2 * int(row["apple"]) + int(row["frame"]))
    with open(regions / "regions.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(table[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(table)
    r = CliRunner().invoke(cli, ["export-mcap", str(chain / "detect"), str(regions), "-o", str(tmp_path / "r.mcap")])
    assert r.exit_code == 0, r.output
    with AnyReader([tmp_path / "r.mcap"]) as reader:
        conns = [c for c in reader.connections if c.topic in ("/apple_suction/markers",
                                                              "/apple_suction/color/annotations")]
        msgs = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages(connections=conns)]
    marker_arrays = [m.markers for t, m in msgs if t == "/apple_suction/markers"]
    texts = [[x.text for x in m.texts] for t, m in msgs if t == "/apple_suction/color/annotations"]
    frames = sorted({(row["recording"], int(row["frame"])) for row in table})
    assert len(marker_arrays) == len(texts) == len(frames)
    for (rec, frame), markers, said in zip(frames, marker_arrays, texts):
        assert markers[0].action == 3 and all(mk.action == 0 for mk in markers[1:])
        rows = [row for row in table if (row["recording"], int(row["frame"])) == (rec, frame)]
        want = [int(row["track"]) for row in rows if row["status"] == "ok"]
        assert [mk.id for mk in markers[1:] if mk.ns == "cup"] == want
        assert [mk.id for mk in markers[1:] if mk.ns == "approach"] == want
        assert [t.split(":")[0] for t in said] == [f"apple {row['apple']}, track {row['track']}" for row in rows]
    # a track edited by hand into something else is named; a regions output from before 0.2.13
    # has no tracks: the ids are the picks' order
    for track, want in (("1.5", "line 2: track '1.5' is not a whole number"),
                        ("2147483648", "track '2147483648' is not a whole number from 0 to 2147483647"),  # int32
                        (None, None)):
        table[0]["track"] = track
        with open(regions / "regions.csv", "w", newline="") as fh:
            columns = [k for k in table[0] if k != "track" or track]
            writer = csv.DictWriter(fh, fieldnames=columns, lineterminator="\n")
            writer.writeheader()
            writer.writerows([{k: row[k] for k in columns} for row in table])
        if want:
            r = CliRunner().invoke(cli, ["export-mcap", str(chain / "detect"), str(regions), "-o",
                                         str(tmp_path / "bad.mcap")])
            assert r.exit_code == 1 and want in r.output and not (tmp_path / "bad.mcap").exists(), r.output
    r = CliRunner().invoke(cli, ["export-mcap", str(chain / "detect"), str(regions), "-o", str(tmp_path / "old.mcap")])
    assert r.exit_code == 0, r.output
    with AnyReader([tmp_path / "old.mcap"]) as reader:
        conn = [c for c in reader.connections if c.topic == "/apple_suction/markers"]
        first = next(reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conn))
    discs = [mk.id for mk in first.markers if mk.ns == "cup"]
    assert first.markers[0].action == 3 and discs == list(range(len(discs)))


def test_picks_carry_the_stamp_of_their_frame(chain):
    # each detect cloud says in its header which recording, frame and apple it is and when the
    # frame was taken; regions passes that on to pick.json, regions.ply and regions.csv, so a
    # planner can look up tf or a conveyor's travel without joining tables
    from apple_cli.ply import read_ply

    detections = [r for r in csv.DictReader(open(chain / "detect" / "detections.csv")) if r["cloud"]]
    table = {r["cloud"]: r for r in csv.DictReader(open(chain / "regions" / "regions.csv"))}
    assert len(detections) == len(table) == 5
    for det in detections:
        want = {"recording": det["recording"], "frame": int(det["frame"]), "apple": int(det["apple"]),
                "stamp_ns": int(det["stamp_ns"])}
        name = Path(det["cloud"]).name
        assert read_ply(chain / "detect" / det["cloud"]).source == want
        assert read_ply(chain / "regions" / (name[:-4] + ".regions.ply")).source == want
        assert json.loads((chain / "regions" / (name[:-4] + ".pick.json")).read_text())["source"] == want
        row = table[name]
        assert {k: row[k] for k in want} == {k: str(v) for k, v in want.items()}


def test_cup_markers_show_relaxed_picks():
    # a relaxed pick's cup disc is red, a full-clearance one amber (an older pick.json: amber);
    # so is one whose tool path runs into another apple
    from rosbags.typesys import Stores, get_typestore

    from apple_cli.export import _markers

    ts = get_typestore(Stores.ROS2_HUMBLE)
    header = ts.types["std_msgs/msg/Header"](stamp=ts.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                             frame_id="camera_color_optical_frame")
    pose = {"position": [0.0, 0.0, 0.7], "approach": [0.0, 0.0, 1.0], "orientation_xyzw": [0.0, 0.0, 0.0, 1.0]}
    picks = [{**pose, "full_clearance": True}, {**pose, "full_clearance": False}, pose,
             {**pose, "full_clearance": True, "corridor_clear": False},
             {**pose, "full_clearance": True, "corridor_clear": True}]
    discs = [mk for mk in _markers(ts, header, picks, 0.03, False).markers if mk.type == 3]
    assert [(mk.color.r, round(mk.color.g, 3)) for mk in discs] == [(1.0, 0.8), (1.0, 0.2), (1.0, 0.8), (1.0, 0.2),
                                                                    (1.0, 0.8)]


def test_mcap_carries_the_alternative_picks(chain, tmp_path):
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    base = tmp_path / "base.json"
    base.write_text(json.dumps([[1, 0, 0, 0.5], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]]))
    r = CliRunner().invoke(cli, ["regions", str(chain / "detect"), "-o", str(tmp_path / "reg"), "--alternatives", "2"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["export-mcap", str(chain / "detect"), str(tmp_path / "reg"), "-o",
                                 str(tmp_path / "r.mcap"), "--camera-to-base", str(base), "--no-images"])
    assert r.exit_code == 0, r.output
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with open(tmp_path / "r.mcap", "rb") as fh:
        msgs = [(ch.topic, m.log_time, ts.deserialize_cdr(m.data, sch.name))
                for sch, ch, m in make_reader(fh).iter_messages() if not sch.name.startswith("foxglove_msgs/")]
    arrays = [m for t, _, m in msgs if t == "/apple_suction/pick_alternatives"]
    in_base = [m for t, _, m in msgs if t == "/apple_suction/base/pick_alternatives"]
    rows = [r for r in csv.DictReader(open(chain / "detect" / "detections.csv")) if r["cloud"]]
    # the first frame's alternatives, in the order of its clouds
    first = (rows[0]["recording"], rows[0]["frame"])
    docs = [json.loads((tmp_path / "reg" / (Path(r["cloud"]).name[:-4] + ".pick.json")).read_text())
            for r in rows if (r["recording"], r["frame"]) == first]
    want = [a for d in docs if d["status"] == "ok" for a in d["alternatives"]]
    assert want and len(arrays) == len(in_base) >= 1
    got = np.array([[p.position.x, p.position.y, p.position.z] for p in arrays[0].poses])
    assert np.allclose(got, [a["position"] for a in want], atol=1e-12)
    assert arrays[0].header.frame_id == "camera_color_optical_frame" and in_base[0].header.frame_id == "base"
    b = in_base[0].poses[0].position
    assert [b.x, b.y, b.z] == pytest.approx([want[0]["position"][0] + 0.5, -want[0]["position"][1],
                                             1.0 - want[0]["position"][2]])


def test_mcap_frame_names(chain, tmp_path):
    # a planner whose frame is not "base", a camera that realsense-ros named after itself
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    base = tmp_path / "base.json"
    base.write_text(json.dumps([[1, 0, 0, 0.5], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]]))
    args = ["export-mcap", str(chain / "detect"), str(chain / "regions"), "-o", str(tmp_path / "r.mcap"),
            "--camera-to-base", str(base), "--no-images"]
    r = CliRunner().invoke(cli, args + ["--base-frame", "base_link", "--camera-frame", "cam_left_color_optical_frame"])
    assert r.exit_code == 0, r.output
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with open(tmp_path / "r.mcap", "rb") as fh:
        frames = {}
        for sch, ch, m in make_reader(fh).iter_messages():
            if sch.name.startswith("foxglove_msgs/"):  # image annotations have no frame: they go with the image
                continue
            msg = ts.deserialize_cdr(m.data, sch.name)
            headers = ([mk.header for mk in msg.markers] if hasattr(msg, "markers") else
                       [t.header for t in msg.transforms] if hasattr(msg, "transforms") else [msg.header])
            frames.setdefault(ch.topic, set()).update(h.frame_id for h in headers)
    assert frames == {"/apple_suction/apples/cloud": {"cam_left_color_optical_frame"},
                      "/apple_suction/picks": {"cam_left_color_optical_frame"},
                      "/apple_suction/markers": {"cam_left_color_optical_frame"},
                      "/apple_suction/base/picks": {"base_link"}, "/apple_suction/base/markers": {"base_link"},
                      "/tf_static": {"base_link"}}
    for flag, name, message in (("--base-frame", "/base_link", "starts with '/', which tf2 refuses: 'base_link'"),
                                ("--camera-frame", "", "the camera frame name is empty"),
                                ("--base-frame", "base link", "holds spaces")):
        r = CliRunner().invoke(cli, args + [flag, name])
        assert r.exit_code == 2 and message in r.output, r.output
    # a body frame's name: where tf holds that frame, Foxglove draws the clouds turned a quarter;
    # one name for both frames: tf2 drops a transform from a frame to itself
    r = CliRunner().invoke(cli, args + ["--camera-frame", "camera_link"])
    assert r.exit_code == 0 and "'camera_link' is, by realsense-ros's names, a body frame" in r.output, r.output
    same = args[:4] + [str(tmp_path / "same.mcap")] + args[5:] + ["--camera-frame", "world", "--base-frame", "world"]
    r = CliRunner().invoke(cli, same)
    assert r.exit_code == 1 and "the camera and base frames are both 'world'" in r.output, r.output
    assert not (tmp_path / "same.mcap").exists()


def test_an_export_with_another_calibration_than_regions_used_says_so(chain, tmp_path):
    # a calibration redone since regions: the export's base poses follow the new one, while
    # regions.csv and the pick.json files keep the old; that went without a word
    from conftest import DATA

    from apple_cli.handeye import read_hand_eye

    old, new = DATA / "easy_handeye2_eye_on_base.calib", tmp_path / "redone.json"
    redone = read_hand_eye(old).matrix.copy()
    redone[:3, 3] += [0.012, -0.016, 0.0]  # 20 mm away
    new.write_text(json.dumps(redone.tolist()))
    r = CliRunner().invoke(cli, ["regions", str(chain / "detect"), "-o", str(tmp_path / "reg"), "--camera-to-base",
                                 str(old)])
    assert r.exit_code == 0, r.output
    n = len(list(csv.DictReader(open(tmp_path / "reg" / "regions.csv"))))
    for calib, said in ((new, f"Warning: {n} of {n} pick(s) got their base poses from another camera_to_base in "
                              "regions (up to 20.0 mm and 0.00 deg from this --camera-to-base)"), (old, None)):
        r = CliRunner().invoke(cli, ["export-mcap", str(chain / "detect"), str(tmp_path / "reg"), "-o",
                                     str(tmp_path / "r.mcap"), "--no-images", "--camera-to-base", str(calib)])
        assert r.exit_code == 0, r.output
        assert (said in r.stderr and "rerun regions --camera-to-base to match" in r.stderr) if said else not r.stderr
    # a pick.json whose recorded transform is damaged is named, as without --camera-to-base (not a traceback)
    pick = sorted((tmp_path / "reg").glob("*.pick.json"))[0]
    doc = json.loads(pick.read_text())
    doc["camera_to_base"] = "oops"
    pick.write_text(json.dumps(doc))
    r = CliRunner().invoke(cli, ["export-mcap", str(chain / "detect"), str(tmp_path / "reg"), "-o",
                                 str(tmp_path / "r.mcap"), "--no-images", "--camera-to-base", str(new)])
    assert r.exit_code == 1 and r.output.strip().startswith(f"Error: {pick}: camera_to_base: not a matrix"), r.output


def test_frame_names_from_the_calibration(chain, tmp_path):
    # an easy_handeye2 calibration names both frames: regions records the base's with its poses,
    # and export-mcap labels its messages with them; a flag still wins
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    from conftest import DATA

    calib = DATA / "easy_handeye2_eye_on_base.calib"
    r = CliRunner().invoke(cli, ["regions", str(chain / "detect"), "-o", str(tmp_path / "reg"), "--camera-to-base",
                                 str(calib)])
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(open(tmp_path / "reg" / "regions.csv")))
    assert {row["base_frame"] for row in rows} == {"panda_link0"}
    assert {row["base_frame"] for row in csv.DictReader(open(chain / "regions" / "regions.csv"))} == {""}
    assert json.loads((tmp_path / "reg" / (rows[0]["cloud"][:-4] + ".pick.json")).read_text())["base_frame"] == \
        "panda_link0"
    ts = get_typestore(Stores.ROS2_HUMBLE)

    def frame_ids(*args):
        r = CliRunner().invoke(cli, ["export-mcap", str(chain / "detect"), *args, "-o", str(tmp_path / "r.mcap"),
                                     "--no-images"])
        assert r.exit_code == 0, r.output
        with open(tmp_path / "r.mcap", "rb") as fh:
            return {ch.topic: ts.deserialize_cdr(m.data, sch.name).header.frame_id
                    for sch, ch, m in make_reader(fh).iter_messages(topics=["/apple_suction/picks",
                                                                            "/apple_suction/base/picks"])}

    camera = "cam_left_color_optical_frame"
    plain = str(chain / "regions")  # regions without a calibration: export-mcap's carries the poses
    assert frame_ids(plain, "--camera-to-base", str(calib)) == {"/apple_suction/picks": camera,
                                                                "/apple_suction/base/picks": "panda_link0"}
    assert frame_ids(plain, "--camera-to-base", str(calib), "--base-frame", "world")["/apple_suction/base/picks"] \
        == "world"
    # no calibration given to export-mcap: the picks' own base poses, in the frame they recorded,
    # and the transform they recorded as the static one between the frames
    assert frame_ids(str(tmp_path / "reg")) == {"/apple_suction/picks": "camera_color_optical_frame",
                                                "/apple_suction/base/picks": "panda_link0"}
    with open(tmp_path / "r.mcap", "rb") as fh:
        ((sch, _, m),) = list(make_reader(fh).iter_messages(topics=["/tf_static"]))
    (link,) = ts.deserialize_cdr(m.data, sch.name).transforms
    from apple_cli.handeye import read_hand_eye

    want = read_hand_eye(calib).matrix
    v, q = link.transform.translation, link.transform.rotation
    assert (link.header.frame_id, link.child_frame_id) == ("panda_link0", "camera_color_optical_frame")
    assert [v.x, v.y, v.z] == pytest.approx(want[:3, 3].tolist(), abs=1e-12)
    from apple_cli.camera import quaternion_to_rotation

    assert quaternion_to_rotation([q.x, q.y, q.z, q.w]) == pytest.approx(want[:3, :3], abs=1e-12)
    # picks recorded in two differently named base frames cannot share one name
    r = CliRunner().invoke(cli, ["regions", str(chain / "detect"), "-o", str(tmp_path / "reg2"), "--camera-to-base",
                                 str(DATA / "easy_handeye_eye_on_base.yaml")])
    assert r.exit_code == 0, r.output
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for k, row in enumerate(rows):
        stem = row["cloud"][:-4]
        for suffix in (".pick.json", ".regions.ply"):
            src = tmp_path / ("reg" if k % 2 else "reg2") / (stem + suffix)
            (mixed / (stem + suffix)).write_bytes(src.read_bytes())
    (mixed / "regions.csv").write_bytes((tmp_path / "reg" / "regions.csv").read_bytes())
    r = CliRunner().invoke(cli, ["export-mcap", str(chain / "detect"), str(mixed), "-o", str(tmp_path / "m.mcap")])
    assert r.exit_code == 1 and "differently named frames (base_link, panda_link0)" in r.output, r.output
    assert frame_ids(str(mixed), "--base-frame", "base_link")["/apple_suction/base/picks"] == "base_link"
    # picks of which only some were made with a calibration share no transform to publish
    for k, row in enumerate(rows):
        stem = row["cloud"][:-4]
        for suffix in (".pick.json", ".regions.ply"):
            src = (tmp_path / "reg" if k % 2 else chain / "regions") / (stem + suffix)
            (mixed / (stem + suffix)).write_bytes(src.read_bytes())
    assert frame_ids(str(mixed))["/apple_suction/base/picks"] == "panda_link0"
    with open(tmp_path / "r.mcap", "rb") as fh:
        assert not list(make_reader(fh).iter_messages(topics=["/tf_static"]))


def test_report_numbers_match_the_stages(chain, tmp_path):
    r = CliRunner().invoke(cli, ["report", str(chain / "detect"), str(chain / "regions"), str(chain / "cup"),
                                 "-o", str(tmp_path)])
    assert r.exit_code == 0, r.output
    summary = {row["recording"]: row for row in csv.DictReader(open(tmp_path / "summary.csv"))}
    det = list(csv.DictReader(open(chain / "detect" / "detections.csv")))
    reg = {row["cloud"]: row for row in csv.DictReader(open(chain / "regions" / "regions.csv"))}
    for name, row in summary.items():
        mine = [d for d in det if d["recording"] == name]
        assert int(row["apples"]) == len(mine)
        assert int(row["picks_ok"]) == sum(reg[Path(d["cloud"]).name]["status"] == "ok" for d in mine if d["cloud"])
        fr = [float(reg[Path(d["cloud"]).name]["suitable_fraction"]) for d in mine if d["cloud"]]
        assert float(row["suitable_fraction_mean"]) == pytest.approx(np.mean(fr), abs=1e-4)
        noise = [float(reg[Path(d["cloud"]).name]["noise_mm"]) for d in mine if d["cloud"]]
        assert float(row["noise_mm_median"]) == pytest.approx(np.median(noise), abs=1e-4)
        full = [json.loads((chain / "regions" / f"{Path(d['cloud']).stem}.pick.json").read_text())["full_clearance"]
                for d in mine if d["cloud"]]
        assert int(row["picks_full_clearance"]) == sum(f is True for f in full)
    assert sum(int(row["picks_full_clearance"]) for row in summary.values()) > 0   # not all relaxed
    md = (tmp_path / "summary.md").read_text()
    rec = json.loads((chain / "cup" / "cup_design.json").read_text())["recommended"]
    assert f"port d_s {rec['port_diameter_mm']:g} mm" in md
    assert (tmp_path / "figures" / "scene_0000.png").read_bytes()[:4] == b"\x89PNG"
    assert "not this cup's" not in md  # regions labelled for the recommended cup
    # labels made for another lip than the recommended one hold for that lip only: said, with the flags
    other = rec["curvature_radius_mm"] + 10
    r = CliRunner().invoke(cli, ["regions", str(chain / "detect"), "-o", str(tmp_path / "r2"), "--cup-curvature-mm",
                                 str(other)])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["report", str(chain / "detect"), str(tmp_path / "r2"), str(chain / "cup"), "-o",
                                 str(tmp_path / "rep"), "--no-figures"])
    assert r.exit_code == 0, r.output
    assert (f"- {tmp_path / 'r2'} labelled for a rim of {rec['rim_diameter_mm']:g} mm and a lip of {other:g} mm, not "
            f"this cup's: rerun regions --cup-diameter-mm {rec['rim_diameter_mm']:g} --cup-curvature-mm "
            f"{rec['curvature_radius_mm']:g} for its seals and picks") in (tmp_path / "rep" / "summary.md").read_text()


def test_report_summarises_clouds_labelled_without_their_detect_output(chain, tmp_path):
    # the chain's clouds copied out and labelled on their own, and a PLY from elsewhere (no source)
    from apple_cli.ply import PointCloud, read_ply, write_ply

    src = tmp_path / "mine"
    src.mkdir()
    for ply in sorted((chain / "detect" / "clouds").glob("*.ply"))[:3]:
        shutil.copy(ply, src / ply.name.replace("_f", "_own_f"))
    write_ply(src / "from_elsewhere.ply", PointCloud(read_ply(ply).points))
    r = CliRunner().invoke(cli, ["regions", str(src), "-o", str(tmp_path / "reg")])
    assert r.exit_code == 0, r.output
    mine = list(csv.DictReader(open(tmp_path / "reg" / "regions.csv")))
    names = list(dict.fromkeys(m["recording"] for m in mine if m["recording"]))
    assert len(names) == 2  # the copies come from both sample scenes
    r = CliRunner().invoke(cli, ["report", str(chain / "detect"), str(chain / "regions"), str(tmp_path / "reg"),
                                 "-o", str(tmp_path / "rep"), "--no-figures"])
    assert r.exit_code == 0 and "recording(s), 3 regions-only row(s)" in r.output, r.output
    rows = list(csv.DictReader(open(tmp_path / "rep" / "summary.csv")))
    alone = [row for row in rows if row["recording"].endswith("(regions only)")]
    # one row per recording the clouds came from (before: one per regions folder), and the
    # folder's for the cloud that names none
    assert [row["recording"] for row in alone] == [f"{n} (regions only)" for n in names] + \
        [f"{tmp_path / 'reg'} (regions only)"]
    for row, name in zip(alone, names + [""]):
        clouds = [m for m in mine if m["recording"] == name]
        assert row["apples"] == "" and int(row["clouds"]) == len(clouds)
        assert int(row["picks_ok"]) == sum(m["status"] == "ok" for m in clouds)
        assert float(row["suitable_fraction_mean"]) == pytest.approx(
            np.mean([float(m["suitable_fraction"]) for m in clouds]), abs=1e-4)
    md = (tmp_path / "rep" / "summary.md").read_text()
    recordings = [row for row in rows if row not in alone]
    assert md.splitlines()[2].startswith(f"{len(recordings)} recording(s), "
                                         f"{sum(int(row['apples']) for row in recordings)} detection(s)")
    # one recording's clouds in two regions folders: each row says which folder it counts
    for ply in src.glob("*_own_*.ply"):
        ply.rename(ply.with_name(ply.name.replace("_own_", "_again_")))
    (src / "from_elsewhere.ply").unlink()
    r = CliRunner().invoke(cli, ["regions", str(src), "-o", str(tmp_path / "reg2")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["report", str(tmp_path / "reg"), str(tmp_path / "reg2"), "-o", str(tmp_path / "rep2"),
                                 "--no-figures"])
    assert r.exit_code == 0, r.output
    assert [row["recording"] for row in csv.DictReader(open(tmp_path / "rep2" / "summary.csv"))] == \
        [f"{n} (regions only, {tmp_path / 'reg'})" for n in names] + [f"{tmp_path / 'reg'} (regions only)"] + \
        [f"{n} (regions only, {tmp_path / 'reg2'})" for n in names]


def test_info_summarises_what_the_stages_wrote(chain, tmp_path):
    """info on a stage folder, a stage's file, a chain's OUT or a report says what report would
    (before: each was refused as "not a recording"), writing nothing; a pick.json gives its
    pick. Where no regions output labels a recording's clouds, its pick columns are empty, not 0
    picks made."""
    det = list(csv.DictReader(open(chain / "detect" / "detections.csv")))
    reg = list(csv.DictReader(open(chain / "regions" / "regions.csv")))
    ok = sum(row["status"] == "ok" for row in reg)
    before = sorted(p.relative_to(chain) for p in chain.rglob("*"))

    def info(*args):
        r = CliRunner().invoke(cli, ["info", *map(str, args)])
        assert r.exit_code == 0, r.output
        return r.output

    out = info(chain).splitlines()
    assert out[0] == f"{chain}  (stage outputs: detect {chain / 'detect'}, regions {chain / 'regions'}, cup {chain / 'cup'})"
    assert out[1] == f"  2 recording(s), {len(det)} detection(s), {len(reg)} cloud(s), {ok} pick(s) ok."
    for name in ("scene_0000", "scene_0001"):
        mine = [d for d in det if d["recording"] == name]
        picks = [r for r in reg if r["recording"] == name]
        line = next(x for x in out if x.startswith(f"  {name}: "))
        assert f": 1 frame(s), {len(mine)} detection(s), diameter " in line, line   # the scenes have one frame
        assert f", {len(picks)} labelled: {sum(r['status'] == 'ok' for r in picks)} pick(s) ok (" in line, line
    rec = json.loads((chain / "cup" / "cup_design.json").read_text())["recommended"]
    assert any(x.startswith(f"  Cup recommendation ({chain / 'cup'}): port d_s {rec['port_diameter_mm']:g} mm") for x in out)
    # a stage's file: its folder
    assert info(chain / "detect" / "camera.json").splitlines()[1] == f"  2 recording(s), {len(det)} detection(s), " \
        f"{len(reg)} cloud(s)."
    def alone(name):
        mine = [r for r in reg if r["recording"] == name]
        return (f"  {name} (regions only): {len(mine)} cloud(s), {len(mine)} labelled: "
                f"{sum(r['status'] == 'ok' for r in mine)} pick(s) ok "
                f"({sum(r['full_clearance'] == '1' for r in mine)} with full clearance); suitable fraction "
                f"{np.mean([float(r['suitable_fraction']) for r in mine]):.2f} (mean); "
                f"{len({r['track'] for r in mine})} apple(s) over the frames")

    assert info(chain / "regions" / "regions.csv").splitlines()[1:] == [
        f"  {len(reg)} cloud(s), {ok} pick(s) ok.", alone("scene_0000"), alone("scene_0001")]
    doc = json.loads(info("--json", chain / "detect"))
    assert doc["stages"] == {"detect": [str(chain / "detect")]}
    assert [row["apples"] for row in doc["rows"]] == [sum(d["recording"] == n for d in det)
                                                      for n in ("scene_0000", "scene_0001")]
    assert all(row["picks_ok"] is None and row["suitable_fraction_mean"] is None for row in doc["rows"])
    first = next(r for r in reg if r["status"] == "ok")
    pick = chain / "regions" / f"{Path(first['cloud']).stem}.pick.json"
    lines = info(pick).splitlines()
    assert lines[0] == f"{pick}  (a regions pick, robust, cup rim 30 mm, lip 25 mm)"
    assert lines[1] == f"  from {first['recording']}, frame {first['frame']}, apple {first['apple']}"
    assert lines[2] == f"  status ok, {first['n_points']} points, suitable fraction {float(first['suitable_fraction']):.2f}"
    xyz = ", ".join(f"{float(first[k]):.4f}" for k in "xyz")
    assert lines[3].startswith(f"  camera optical frame: position [{xyz}] m, approach ["), lines[3]
    assert json.loads(info("--json", pick))["position"] == json.loads(pick.read_text())["position"]
    # with --alternatives, each further seat too
    cloud = chain / "detect" / "clouds" / Path(first["cloud"]).name
    r = CliRunner().invoke(cli, ["regions", str(cloud), "-o", str(tmp_path / "alt"), "--alternatives", "1"])
    assert r.exit_code == 0, r.output
    seat = json.loads((tmp_path / "alt" / pick.name).read_text())["alternatives"][0]
    xyz = ", ".join(f"{v:.4f}" for v in seat["position"])
    assert any(x.startswith(f"  alternative 1: camera optical frame: position [{xyz}] m, approach [")
               for x in info(tmp_path / "alt" / pick.name).splitlines())
    assert sorted(p.relative_to(chain) for p in chain.rglob("*")) == before   # info wrote nothing
    # a report: its rows read back from summary.csv; a detect-only report leaves the picks empty
    r = CliRunner().invoke(cli, ["report", str(chain / "detect"), "-o", str(tmp_path / "rep"), "--no-figures"])
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(open(tmp_path / "rep" / "summary.csv")))
    assert [row["picks_ok"] for row in rows] == ["", ""]
    assert [int(row["clouds"]) for row in rows] == [sum(bool(d["cloud"]) and d["recording"] == n for d in det)
                                                    for n in ("scene_0000", "scene_0001")]
    assert (tmp_path / "rep" / "summary.md").read_text().splitlines()[2] == \
        f"2 recording(s), {len(det)} detection(s), {len(reg)} cloud(s)."
    out = info(tmp_path / "rep").splitlines()
    assert out[0] == f"{tmp_path / 'rep'}  (a report output: summary.md, summary.csv, 0 figure(s))"
    assert out[1].startswith("  scene_0000: 1 frame(s), ") and "labelled" not in out[1], out[1]
    assert json.loads(info("--json", tmp_path / "rep" / "summary.md"))["rows"][0]["apples"] == \
        sum(d["recording"] == "scene_0000" for d in det)
    # a report of 0.2.8, before the picks_corridor_blocked column
    old = tmp_path / "old"
    old.mkdir()
    lines = (tmp_path / "rep" / "summary.csv").read_text().splitlines()
    (old / "summary.csv").write_text("".join(line.rsplit(",", 1)[0] + "\n" for line in lines))
    assert info(old).splitlines()[1:-1] == out[1:-1]
    # given to a stage, the report is named (before: a folder without metadata.yaml is not a
    # rosbag2 recording)
    r = CliRunner().invoke(cli, ["detect", str(tmp_path / "rep"), "-o", str(tmp_path / "d")])
    assert r.exit_code == 1 and r.output == (f"Error: {tmp_path / 'rep'}: a report output folder (summary.csv), not a "
                                             "recording: the batch summary, which info shows (no other command reads "
                                             "it)\n"), r.output


HEAP_CHURN = """
import resource, sys
import numpy as np
if sys.argv[1] == "warm":
    from apple_cli.batch import keep_heap_warm
    keep_heap_warm()
x = np.random.default_rng(0).standard_normal(300_000)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(200):  # a few 2.4 MB temporaries per round, as a cloud's fit makes
    y = np.sqrt(np.abs(x) + 1.0) * 2.0
    del y
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="a glibc allocator policy")
def test_keep_heap_warm_stops_the_page_fault_churn():
    # glibc's default policy returns each freed temporary to the OS and faults it in again
    faults = {mode: int(subprocess.run([sys.executable, "-c", HEAP_CHURN, mode], capture_output=True, text=True,
                                        check=True).stdout) for mode in ("default", "warm")}
    assert faults["warm"] * 20 < faults["default"], faults


def _readme_python_section() -> str:
    """The README's "From Python" section: what a ROS node is told to import."""
    text = (ROOT / "README.md").read_text()
    return text.split("\n## From Python", 1)[1].split("\n## ", 1)[0]


def _readme_python_blocks() -> list[str]:
    """The indented code blocks of the README's "From Python" section, in order."""
    blocks, current = [], []
    for line in _readme_python_section().splitlines():
        if line.startswith("    ") or (current and not line.strip()):
            current.append(line[4:])
        elif current:
            blocks.append("\n".join(current).strip() + "\n")
            current = []
    return blocks + (["\n".join(current).strip() + "\n"] if current else [])


def test_the_readmes_contents_links_lead_to_its_headings():
    # GitHub's anchors: the heading lower-cased, punctuation but hyphens dropped, spaces hyphens
    text = (ROOT / "README.md").read_text()
    anchors = {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-")
               for h in re.findall(r"^#{2,3} (.+)$", text, flags=re.M)}
    links = re.findall(r"\]\(#([^)]+)\)", text)
    assert len(links) >= 10 and not set(links) - anchors, set(links) - anchors


def _documented_names(doc: str, header: str) -> set[str]:
    """The names an ``Args:`` or ``Attributes:`` section of a docstring describes."""
    parts = re.split(rf"(?:^|\n){header}:\n", doc, maxsplit=1)
    names: set[str] = set()
    for line in (parts[1].split("\n\n", 1)[0] if len(parts) == 2 else "").splitlines():
        if m := re.match(r" {4}([\w*, ]+):", line):
            names |= {n.strip().lstrip("*") for n in m.group(1).split(",")}
    return names


def _library_modules():
    """Every module of apple_cli but the CLI's, by file (``apple_cli.detect`` is a namespace
    package, which ``pkgutil.walk_packages`` does not enter)."""
    for path in sorted((ROOT / "apple_cli").rglob("*.py")):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        if not name.startswith("apple_cli.cli") and name != "apple_cli.__main__":
            yield importlib.import_module(name)


def _undocumented(obj) -> list[str]:
    """The arguments (or a dataclass's fields) that ``obj``'s docstrings do not describe."""
    doc = inspect.getdoc(obj) or ""
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
        wanted = {f.name for f in dataclasses.fields(obj) if not f.name.startswith("_")}
        return sorted(wanted - _documented_names(doc, "Attributes"))
    if inspect.isclass(obj):  # the constructor's, in the class's docstring or its own
        init = vars(obj).get("__init__")
        if init is None:
            return []
        wanted = set(inspect.signature(init).parameters) - {"self"}
        return sorted(wanted - _documented_names(doc, "Args") - _documented_names(inspect.getdoc(init) or "", "Args"))
    wanted = set(inspect.signature(obj).parameters) - {"self", "cls"}
    return sorted(wanted - _documented_names(doc, "Args"))


def test_every_public_function_of_the_library_documents_each_argument():
    # a user reading help() on any public function, class or dataclass of apple_cli (the CLI's
    # modules aside) finds every argument and field described
    gaps = {}
    modules = list(_library_modules())
    assert "apple_cli.detect.yolo" in {m.__name__ for m in modules}
    for module in modules:
        for name, obj in vars(module).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
                continue
            if inspect.isclass(obj) and issubclass(obj, Exception):
                continue
            members = [(name, obj)] if inspect.isfunction(obj) or inspect.isclass(obj) else []
            if inspect.isclass(obj):
                members += [(f"{name}.{m}", f) for m, f in vars(obj).items()
                            if not m.startswith("_") and inspect.isfunction(f)]
            gaps.update({f"{module.__name__}.{q}": missing for q, member in members
                         if (missing := _undocumented(member))})
    assert not gaps, gaps


def test_every_function_the_readme_gives_a_ros_node_says_what_it_returns():
    # the README's "From Python" section is the API a node builds on: each function it names
    # says what comes back (its arguments: the test above)
    section = _readme_python_section()
    named = [(m, n.strip()) for m, what in re.findall(r"from (apple_cli[\w.]*) import ([\w, ]+)", section)
             for n in what.split(",")]
    named += [tuple(d.rsplit(".", 1)) for d in re.findall(r"`(apple_cli(?:\.\w+)+)", section)]
    modules = [importlib.import_module(m) for m in dict.fromkeys(m for m, _ in named)]
    modules += [getattr(m, n) for m, n in ((importlib.import_module(m), n) for m, n in named)
                if inspect.ismodule(getattr(m, n))]
    calls = set(re.findall(r"`(?:[\w.]+\.)?(\w+)[(`]", section))
    objects = {}
    for module in modules:
        for name in {n for _, n in named} | calls:
            obj = getattr(module, name, None)
            if callable(obj) and getattr(obj, "__module__", "").startswith("apple_cli"):
                objects.setdefault(name, obj)
                if inspect.isclass(obj):
                    objects.update({f"{name}.{m}": getattr(obj, m) for m in calls if m in vars(obj)})
    assert {"label_cloud", "apples_in_frame", "frame_from_messages", "AppleTracker.update",
            "cloud_centre", "pull_test_topics", "DetectOptions", "ToolCorridor"} <= set(objects)
    silent = [name for name, obj in objects.items() if inspect.isfunction(obj)
              and inspect.signature(obj).return_annotation not in (None, "None")
              and "\nReturns:\n" not in "\n" + (inspect.getdoc(obj) or "")]
    assert not silent, silent


def test_the_readmes_python_example_gives_the_clis_picks(tmp_path, monkeypatch):
    # a ROS node follows the README's code: run as written (the sample bag and calibration for
    # its file names), it must pick where `detect` + `regions` pick, in both frames
    import apple_cli.regions as regions

    made = []

    def recording_label_cloud(*args, **kwargs):
        made.append(label_cloud(*args, **kwargs))
        return made[-1]

    label_cloud = regions.label_cloud
    monkeypatch.setattr(regions, "label_cloud", recording_label_cloud)
    bag, calibration = ROOT / "sample_data" / "scene_0000.bag", ROOT / "sample_data" / "hand_eye.yaml"
    example, to_base = _readme_python_blocks()[:2]
    assert '"scene.bag"' in example and '"hand_eye.yaml"' in to_base
    scope: dict = {}
    exec(example.replace('"scene.bag"', repr(str(bag))), scope)
    exec(to_base.replace('"hand_eye.yaml"', repr(str(calibration))), scope)
    monkeypatch.undo()

    runner = CliRunner()
    for args in (["detect", bag, "-o", tmp_path / "det"],
                 ["regions", tmp_path / "det", "-o", tmp_path / "reg", "--camera-to-base", calibration]):
        r = runner.invoke(cli, list(map(str, args)))
        assert r.exit_code == 0, r.output
    table = list(csv.DictReader(open(tmp_path / "reg" / "regions.csv")))
    assert len(table) == len(made) == 8 and all(r["status"] == "ok" for r in table)
    for row, result in zip(table, made):
        pick = result.pick
        assert pick.status == row["status"]
        assert pick.position == pytest.approx([float(row[k]) for k in "xyz"], abs=2e-6)
        assert pick.approach == pytest.approx([float(row[k]) for k in ("ux", "uy", "uz")], abs=2e-6)
        assert (pick.full_clearance, pick.corridor_clear) == (row["full_clearance"] == "1", row["corridor_clear"] == "1")
    in_base, last = scope["in_base"], table[-1]
    assert in_base["position"] == pytest.approx([float(last[k]) for k in ("base_x", "base_y", "base_z")], abs=2e-6)
    assert in_base["approach"] == pytest.approx([float(last[k]) for k in ("base_ux", "base_uy", "base_uz")], abs=2e-6)
