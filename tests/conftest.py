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
