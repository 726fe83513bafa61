from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
FIXTURE = DATA / "librealsense_single_depth_color_640x480.bag"


def real(name: str) -> Path:
    """A real file from ../shared/data/real, else its copy in tests/data."""
    for path in (REAL / name, DATA / name):
        if path.exists():
            return path
    pytest.skip(f"{REAL / name} not present")


def fixture_depth_frames() -> list:
    """Both depth frames of the real librealsense fixture, metres (float32, 0 = no depth): the
    recording reader pairs only one of them with its single colour frame."""
    import numpy as np
    from rosbags.highlevel import AnyReader

    from apple_cli.recordings.images import decode_depth

    with AnyReader([FIXTURE]) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("Depth_0/image/data")]
        return [decode_depth(reader.deserialize(raw, c.msgtype), 0.001).astype(np.float32)
                for c, _, raw in reader.messages(connections=conns)]


@pytest.fixture(scope="session")
def synth_noise_free(tmp_path_factory):
    """One noise-free scene, bag and MCAP."""
    from apple_cli.synth import write_scene

    out = tmp_path_factory.mktemp("synth0")
    summary = write_scene(out, 0, 11, 3, 4, 1, "both", noise_scale=0.0)
    return out, summary


@pytest.fixture(scope="session")
def synth_noisy(tmp_path_factory):
    from apple_cli.synth import write_scene

    out = tmp_path_factory.mktemp("synth1")
    summary = write_scene(out, 0, 5, 3, 4, 2, "both")
    return out, summary


def humble_sqlite3_copy(src: Path, dst: Path, typestore=None) -> Path:
    """``src`` (any recording rosbags reads) rewritten as ROS 2 Humble's ``ros2 bag record``
    writes it by default: a rosbag2 folder with sqlite3 storage of schema 3 and metadata
    version 5, which hold no message definitions. ``typestore`` converts ROS1 messages to CDR
    (the ROS 2 types of the same names); without it the raw bytes are copied."""
    import sqlite3

    import yaml
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    with AnyReader([src]) as reader, Writer(dst, version=8, storage_plugin=StoragePlugin.SQLITE3) as writer:
        store = typestore or reader.typestore
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store) for c in reader.connections}
        for c, t, raw in reader.messages():
            data = raw if typestore is None else typestore.serialize_cdr(reader.deserialize(raw, c.msgtype),
                                                                          conns[c.id].msgtype)
            writer.write(conns[c.id], t, data)
    db = next(dst.glob("*.db3"))
    with sqlite3.connect(db) as con:
        con.execute("DROP TABLE message_definitions")
        con.execute("UPDATE schema SET schema_version = 3, ros_distro = 'humble'")
    meta = yaml.safe_load((dst / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["version"] = 5
    for key in ("custom_data", "ros_distro"):
        info.pop(key, None)
    for topic in info["topics_with_message_count"]:
        topic["topic_metadata"].pop("type_description_hash", None)
    (dst / "metadata.yaml").write_text(yaml.safe_dump(meta))
    return dst
