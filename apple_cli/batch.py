"""Running one stage over many inputs: serially, on local processes (``--jobs``) or on a Dask
cluster (``--dask``). Results come back in input order, so the files the caller writes from
them are the same bytes whichever way they ran; a bad input is recorded and the batch goes on.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from apple_cli.errors import AppleSuctionError


class BatchError(AppleSuctionError):
    """Some inputs of a batch failed (each is named)."""


@dataclass(frozen=True)
class Failure:
    """An input that could not be processed, and why."""

    item: str
    message: str


def _worker_init(threads: int) -> None:
    # Each process gets its share of the cores: two workers with all threads each would fight.
    # Libraries not loaded yet read the thread variables set by _worker_threads.
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(threads)


THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _worker_threads(threads: int):
    """Thread-count variables for worker processes started inside the block (they read them
    when numpy, Open3D and torch load, before any initializer could run)."""
    old = {k: os.environ.get(k) for k in THREAD_VARS}
    os.environ.update({k: str(threads) for k in THREAD_VARS})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _call(fn: Callable, item: Any):
    """Run ``fn(item)``, turning a toolkit error into a :class:`Failure` (picklable)."""
    try:
        return fn(item)
    except AppleSuctionError as exc:
        return Failure(str(getattr(item, "path", item)), str(exc))


def run_batch(fn: Callable[[Any], Any], items: Sequence[Any], jobs: int = 1, dask: str | None = None,
              progress: Callable | None = None, label: str = "") -> tuple[list[Any], list[Failure]]:
    """Apply ``fn`` to every item.

    Args:
        fn: a picklable callable (module-level function or ``functools.partial`` of one).
        items: the inputs.
        jobs: worker processes (1: in this process).
        dask: ``"local"`` (a LocalCluster of ``jobs`` single-threaded workers) or a scheduler
            address to join; None: no Dask.
        progress: wraps an iterable of completions with a progress bar (``progress(it, label,
            length)``).
        label: the bar's label.

    Returns:
        ``(results, failures)``: results in input order (None where the item failed).
    """
    n = len(items)
    results: list[Any] = [None] * n
    failures: list[tuple[int, Failure]] = []

    def record(i, value):
        if isinstance(value, Failure):
            failures.append((i, value))
        else:
            results[i] = value

    def bar(it):
        return progress(it, label, n) if progress else _plain(it)

    if dask:
        from dask.distributed import Client, LocalCluster, as_completed

        with _worker_threads(max(1, (os.cpu_count() or 1) // max(1, jobs))):
            cluster = LocalCluster(n_workers=max(1, jobs), threads_per_worker=1, processes=True,
                                   dashboard_address=None) if dask == "local" else None
        try:
            with Client(cluster if cluster is not None else dask) as client:
                client.run(_worker_init, 1)
                futures = client.map(_call, [fn] * n, list(items), pure=False)
                index = {f.key: i for i, f in enumerate(futures)}
                with bar(as_completed(futures)) as done:
                    for fut in done:
                        record(index[fut.key], fut.result())
        finally:
            if cluster is not None:
                cluster.close()
    elif jobs > 1 and n > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed as futures_done

        threads = max(1, (os.cpu_count() or 1) // jobs)
        # forkserver: workers fork from a clean server that imported the toolkit once (fork of
        # this process could copy threads' locks; spawn imports everything again per worker)
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["apple_cli.detect.stage", "apple_cli.pipeline"])
        with _worker_threads(threads), ProcessPoolExecutor(max_workers=jobs, mp_context=ctx,
                                                            initializer=_worker_init, initargs=(threads,)) as pool:
            futures = {pool.submit(_call, fn, item): i for i, item in enumerate(items)}
            with bar(futures_done(futures)) as done:
                for fut in done:
                    record(futures[fut], fut.result())
    else:
        with bar(iter(range(n))) as done:
            for i in done:
                record(i, _call(fn, items[i]))
    return results, [f for _, f in sorted(failures, key=lambda x: x[0])]


class _plain:
    """A context manager over an iterable, standing in for a progress bar."""

    def __init__(self, it):
        self.it = it

    def __enter__(self):
        return self.it

    def __exit__(self, *exc):
        return False


def raise_for_failures(failures: list[Failure], total: int) -> None:
    """One :class:`BatchError` naming every failed input, if any failed."""
    if failures:
        detail = "; ".join(f.message if f.message.startswith(f.item) else f"{f.item}: {f.message}" for f in failures)
        raise BatchError(detail if total == 1 else f"{len(failures)} of {total} input(s) failed: {detail}")
