"""End-to-end batch speed: detect (colour detector) + regions on 8 synth recordings, serial vs
``--jobs 2`` vs ``--dask local`` (2 workers), each cold (pool start included) and warm (a second
chain in the same process, as the pool stays up), outputs checked byte-identical.

The machine's own ceiling comes last: the serial chain over four recordings in one fresh process,
then in two at once (started together once both have imported the toolkit): 2 x alone /
together is the most any two workers can gain here, as two busy cores each run slower than one.

    .venv/bin/python benchmarks/bench_batch.py [--frames 4]
"""

import filecmp
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

from apple_cli.batch import keep_heap_warm, run_batch
from apple_cli.detect.stage import DetectOptions, detect_batch
from apple_cli.pipeline import cloud_inputs, regions_for_file, write_regions_table


def chain(recs, out: Path, jobs=1, dask=None):
    t = time.perf_counter()
    detect_batch(recs, out / "det", DetectOptions(detector="color"), jobs=jobs, dask=dask)
    clouds = cloud_inputs([out / "det"])
    work = partial(regions_for_file, out=out / "reg", cup_curvature_mm=25.0, cup_diameter_mm=30.0, method="robust")
    rows, _ = run_batch(work, clouds, jobs, dask)
    write_regions_table(out / "reg" / "regions.csv", rows)
    return time.perf_counter() - t, len(clouds)


def same_tree(a: Path, b: Path) -> bool:
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and "parts" not in p.parts)
    return all(filecmp.cmp(a / f, b / f, shallow=False) for f in files)


def copy_chain(recs: list[str], out: str) -> None:
    """Child of :func:`machine_ceiling`: ready once imported, the serial chain on ``go``."""
    import importlib

    for module in ("cv2", "open3d", "scipy.ndimage", "apple_cli.recordings"):  # as the pool's workers have them
        importlib.import_module(module)
    print("ready", flush=True)
    sys.stdin.readline()
    t, _ = chain([Path(r) for r in recs], Path(out))
    print(f"{t:.4f}", flush=True)


def copies(recs: list[Path], out: Path, n: int) -> float:
    """Wall time of the slowest of ``n`` fresh processes running the same serial chain at once."""
    procs = [subprocess.Popen([sys.executable, __file__, "--copy", str(out / f"copy{i}"), *map(str, recs)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) for i in range(n)]
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    times = [float(p.stdout.readline()) for p in procs]
    for p in procs:
        p.wait()
    return max(times)


def machine_ceiling(recs: list[Path], out: Path) -> tuple[float, float]:
    """The most two workers can gain here: one process alone against two running the same
    chain at once (perfectly balanced, no coordination); ``(alone, together)`` seconds."""
    return copies(recs, out / "alone", 1), copies(recs, out / "together", 2)


def main():
    import argparse

    from apple_cli.synth import write_scene

    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=4, help="frames per recording")
    ap.add_argument("--copy", nargs="+", help=argparse.SUPPRESS)  # OUT REC...: a child of the ceiling run
    args = ap.parse_args()
    if args.copy:
        return copy_chain(args.copy[1:], args.copy[0])
    frames_each = args.frames
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for i in range(8):
            write_scene(tmp / "recs", i, 77, 3, 6, frames_each, "bag")
        recs = sorted((tmp / "recs").glob("*.bag"))
        serial, n = chain(recs, tmp / "serial")
        jobs2, _ = chain(recs, tmp / "jobs2", jobs=2)
        jobs2_warm, _ = chain(recs, tmp / "jobs2_warm", jobs=2)
        dask2, _ = chain(recs, tmp / "dask", jobs=2, dask="local")
        dask2_warm, _ = chain(recs, tmp / "dask_warm", jobs=2, dask="local")
        alone, together = machine_ceiling(recs[:4], tmp / "ceiling")
        frames = 8 * frames_each
        print(f"8 recordings, {frames} frames, {n} clouds (detect + regions)")
        print(f"serial             {serial:6.1f} s  {frames / serial:5.1f} frames/s")
        for name, t in (("--jobs 2", jobs2), ("  pool warm", jobs2_warm), ("--dask local", dask2),
                        ("  cluster warm", dask2_warm)):
            print(f"{name:<18} {t:6.1f} s  {frames / t:5.1f} frames/s  speed-up {serial / t:.2f}x")
        print(f"machine ceiling    {2 * alone / together:.2f}x  (4 recordings: one process alone {alone:.1f} s, "
              f"two at once {together:.1f} s)")
        print("(first runs include starting the pool / LocalCluster; warm: a second chain in the same process)")
        print("outputs identical:", all(same_tree(tmp / "serial", tmp / d) for d in ("jobs2", "jobs2_warm", "dask", "dask_warm")))


if __name__ == "__main__":
    keep_heap_warm()  # the allocator policy of the CLI and its workers
    main()
