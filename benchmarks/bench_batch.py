"""End-to-end batch speed: detect (colour detector) + regions on 8 synth recordings, serial vs
``--jobs 2`` vs ``--dask local`` (2 workers), each cold (the first chain of its kind in this
process: imports, pool start) and warm (a second chain, as the pool stays up; against a second
serial chain), outputs checked byte-identical.

    .venv/bin/python benchmarks/bench_batch.py [--frames 4]
"""

import filecmp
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


def main():
    import argparse

    from apple_cli.synth import write_scene

    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=4, help="frames per recording")
    frames_each = ap.parse_args().frames
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for i in range(8):
            write_scene(tmp / "recs", i, 77, 3, 6, frames_each, "bag")
        recs = sorted((tmp / "recs").glob("*.bag"))
        serial, n = chain(recs, tmp / "serial")
        serial_warm, _ = chain(recs, tmp / "serial_warm")  # imports and first calls paid
        jobs2, _ = chain(recs, tmp / "jobs2", jobs=2)
        jobs2_warm, _ = chain(recs, tmp / "jobs2_warm", jobs=2)
        dask2, _ = chain(recs, tmp / "dask", jobs=2, dask="local")
        dask2_warm, _ = chain(recs, tmp / "dask_warm", jobs=2, dask="local")
        frames = 8 * frames_each
        print(f"8 recordings, {frames} frames, {n} clouds (detect + regions)")
        print(f"serial             {serial:6.1f} s  {frames / serial:5.1f} frames/s")
        print(f"  warm             {serial_warm:6.1f} s  {frames / serial_warm:5.1f} frames/s")
        for name, t, base in (("--jobs 2", jobs2, serial), ("  pool warm", jobs2_warm, serial_warm),
                              ("--dask local", dask2, serial), ("  cluster warm", dask2_warm, serial_warm)):
            print(f"{name:<18} {t:6.1f} s  {frames / t:5.1f} frames/s  speed-up {base / t:.2f}x")
        print("(cold: the first chain of its kind in this process, imports and pool / LocalCluster start included,")
        print(" against the first serial chain; warm: a second chain, against the second serial chain)")
        print("outputs identical:", all(same_tree(tmp / "serial", tmp / d)
                                        for d in ("serial_warm", "jobs2", "jobs2_warm", "dask", "dask_warm")))


if __name__ == "__main__":
    keep_heap_warm()  # the allocator policy of the CLI and its workers
    main()
