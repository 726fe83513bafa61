"""Running one stage over many inputs: serially, on local processes (``--jobs``) or on a Dask
cluster (``--dask``). Results come back in input order, so the files the caller writes from
them are the same bytes whichever way they ran; a bad input is recorded and the batch goes on.
"""

from __future__ import annotations

import atexit
import contextlib
import os
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from apple_cli.errors import AppleSuctionError, SetupError


class BatchError(AppleSuctionError):
    """Some inputs of a batch failed (each is named)."""


@dataclass(frozen=True)
class Failure:
    """An input that could not be processed, and why.

    Attributes:
        item: the input (its path, as given).
        message: the one-line reason.
    """

    item: str
    message: str


HEAP_TOP_PAD = 16 << 20  # bytes the C heap grows by and keeps free at its top


def keep_heap_warm() -> None:
    """Have the C library's allocator grow and trim its heap in steps of ``HEAP_TOP_PAD``.

    The stages allocate and free numpy temporaries of a few MB per cloud; under glibc's default
    policy a fresh process hands them back to the OS and faults them in again, which costs a
    tenth of ``regions``. The CLI and the process-pool workers call this (a program that imports
    the library may too); Dask workers do not: there it made ``--dask local`` slower (their
    tasks run on a thread of their own). It does nothing where the C library has no ``mallopt``.
    """
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):  # no C library to ask, or not glibc
        return
    M_TOP_PAD = -2
    mallopt(M_TOP_PAD, HEAP_TOP_PAD)


# For Dask workers, whose tasks run on a thread of their own: glibc gives such a thread its own
# arena, where a numpy temporary of a few MB is mapped and unmapped on every call under the
# default policy. Read by glibc when the worker process starts (see :func:`_dask_client`;
# the README's recipe sets the same for workers started by hand).
DASK_WORKER_MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": str(64 << 20), "MALLOC_TOP_PAD_": str(HEAP_TOP_PAD)}


def _pool_worker_init(threads: int) -> None:
    keep_heap_warm()
    _worker_init(threads)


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
def _environment_restored():
    """This process's environment as it was before the block, whatever the block set (Dask's
    nanny leaves its pre-spawn variables, PYTHONHASHSEED among them, in the caller's)."""
    saved = dict(os.environ)
    try:
        yield
    finally:
        if dict(os.environ) != saved:
            os.environ.clear()
            os.environ.update(saved)


@contextlib.contextmanager
def _worker_threads(threads: int):
    """Thread-count variables for worker processes started inside the block (they read them
    when numpy, Open3D and torch load, before any initializer could run); this process's
    environment is left as it was."""
    with _environment_restored():
        os.environ.update({k: str(threads) for k in THREAD_VARS})
        yield


def _call(fn: Callable, item: Any):
    """Run ``fn(item)``, turning a toolkit error into a :class:`Failure` (picklable); a
    :class:`~apple_cli.errors.SetupError` ends the batch."""
    try:
        return fn(item)
    except SetupError:
        raise
    except AppleSuctionError as exc:
        return Failure(_item_name(item), str(exc))


def _item_name(item: Any) -> str:
    """How a failure names an input: its path where it has one."""
    return str(getattr(item, "path", item))


def _call_chunk(fn: Callable, chunk: list) -> list:
    """:func:`_call` over several items."""
    return [_call(fn, item) for item in chunk]


def run_batch(fn: Callable[[Any], Any], items: Sequence[Any], jobs: int = 1, dask: str | None = None,
              progress: Callable | None = None, label: str = "") -> tuple[list[Any], list[Failure]]:
    """Apply ``fn`` to every item.

    Args:
        fn: a picklable callable (module-level function or ``functools.partial`` of one).
        items: the inputs.
        jobs: worker processes (1: in this process). The workers stay up for the next batch
            of this process (see :func:`close_workers`); while they first start, this process
            takes items from the end of the queue itself.
        dask: ``"local"`` (a LocalCluster of ``jobs`` single-threaded workers, also kept) or a
            scheduler address to join; None: no Dask.
        progress: wraps an iterable of completions with a progress bar (``progress(it, label,
            length)``).
        label: the bar's label.

    Returns:
        ``(results, failures)``: results in input order (None where the item failed).
    """
    n = len(items)
    results: list[Any] = [None] * n
    failures: list[tuple[int, Failure]] = []
    it = _completions(fn, items, jobs, dask)
    try:
        with (progress(it, label, n) if progress else contextlib.nullcontext(it)) as done:
            for i, value in done:
                if isinstance(value, Failure):
                    failures.append((i, value))
                else:
                    results[i] = value
    except BaseException:
        if jobs > 1 or dask:
            close_workers()  # interrupted or broken: no half-used workers are kept for later
        raise
    return results, [f for _, f in sorted(failures, key=lambda x: x[0])]


def _completions(fn: Callable, items: Sequence[Any], jobs: int, dask: str | None):
    """``(index, result or Failure)`` of every item, as they finish. An item whose worker the
    system kills even when it runs alone is a ``WORKER_KILLED`` Failure: on a process pool see
    :func:`_pool_completions`; on Dask, after the scheduler's own retries of its task
    (``distributed.scheduler.allowed-failures``), the task's items run again one at a time."""
    n = len(items)
    if dask:
        from dask.distributed import KilledWorker, as_completed

        client = _dask_client(dask, jobs)
        # a Dask task costs milliseconds of scheduling: short items travel in chunks, about
        # eight per worker, so the load still evens out
        workers = max(1, sum(client.nthreads().values()))
        size = max(1, n // (workers * 8))
        chunks = [list(range(i, min(n, i + size))) for i in range(0, n, size)]
        futures = client.map(_call_chunk, [fn] * len(chunks), [[items[j] for j in c] for c in chunks], pure=False)
        index = {f.key: c for f, c in zip(futures, chunks)}
        lost = []
        for fut in as_completed(futures):
            try:
                values = fut.result()
            except KilledWorker:  # its workers died on it as often as the scheduler allows
                lost.extend(index[fut.key])
                continue
            yield from zip(index[fut.key], values)
        client.cancel(futures)  # results are in: free them on the workers the client stays with
        for j in lost:  # one at a time: a worker that dies now dies on this item alone
            fut = client.submit(_call, fn, items[j], pure=False)
            try:
                yield j, fut.result()
            except KilledWorker:
                yield j, Failure(_item_name(items[j]), WORKER_KILLED)
            client.cancel(fut)
    elif jobs > 1 and n > 1:
        pool, started = _process_pool(jobs)
        # while the workers start (about 1.5 s the first time), this process works through the
        # queue from its far end itself; results go to the same slots, so the bytes are the same
        k = n
        while k > 0 and not started.done():
            k -= 1
            yield k, _call(fn, items[k])
        started.result()  # raises if the pool could not start
        yield from _pool_completions(fn, items, range(k), jobs)
    else:
        for i in range(n):
            yield i, _call(fn, items[i])


WORKER_KILLED = ("its worker process was killed while on it, also when it ran alone (the system's out-of-memory "
                 "killer does that): give each worker more memory (fewer --jobs, or fewer Dask workers per machine)")


def _pool_completions(fn: Callable, items: Sequence[Any], indices, jobs: int):
    """``(index, result or Failure)`` of ``items[indices]`` on the process pool.

    A worker killed from outside (the out-of-memory killer, a ``kill -9``) breaks the pool and
    fails every future in it. Then a fresh pool takes over: the items that were in flight run
    again one at a time, and one that kills its worker alone too is a :class:`Failure`
    (``WORKER_KILLED``); the others go on as before. At most ``2 * jobs`` items are in flight,
    so few are run again.
    """
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    queue, suspects = deque(indices), deque()
    while queue or suspects:
        alone = bool(suspects)
        source, window = (suspects, 1) if alone else (queue, 2 * jobs)
        pool, started = _process_pool(jobs)
        started.result()
        running: dict = {}
        broken = False
        while (source or running) and not broken:
            try:
                while source and len(running) < window:
                    fut = pool.submit(_call, fn, items[source[0]])
                    running[fut] = source.popleft()
            except BrokenProcessPool:  # broke since the last wait: what is running is lost
                broken = True
                break
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                if isinstance(fut.exception(), BrokenProcessPool):
                    broken = True
                else:
                    yield running.pop(fut), fut.result()
        if broken:
            _discard_pool(jobs)
            if alone:
                for i in running.values():
                    yield i, Failure(_item_name(items[i]), WORKER_KILLED)
            else:
                suspects.extend(running.values())


# Worker pools and Dask clients outlive one batch: the stages of a chain run in the same warm
# workers (a process pool costs about 1.5 s to start and import Open3D, a LocalCluster more).
_POOLS: dict = {}
_CLIENTS: dict = {}


def _process_pool(jobs: int):
    """The process pool of ``jobs`` workers, made on first use, and a future that is done once
    its workers are up (they start in the background)."""
    import multiprocessing as mp
    import threading
    from concurrent.futures import Future, ProcessPoolExecutor
    from multiprocessing import forkserver

    if jobs not in _POOLS:
        threads = max(1, (os.cpu_count() or 1) // jobs)
        # forkserver: workers fork from a clean server that imported the toolkit once (fork of
        # this process could copy threads' locks; spawn imports everything again per worker).
        # Open3D is imported lazily by the toolkit but costs about a second: preload it too.
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["apple_cli.detect.stage", "apple_cli.pipeline", "apple_cli.worker_imports"])
        with _worker_threads(threads):
            forkserver.ensure_running()  # the server, and so every worker, gets these variables
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_pool_worker_init,
                                   initargs=(threads,))
        started: Future = Future()

        def start():  # blocks until the server has imported everything
            try:
                for f in [pool.submit(abs, j) for j in range(jobs)]:
                    f.result()
                started.set_result(True)
            except BaseException as exc:  # noqa: BLE001 - handed to the batch that waits
                _POOLS.pop(jobs, None)  # the next batch tries afresh
                started.set_exception(exc)

        threading.Thread(target=start, name="apple-suction-pool-start", daemon=True).start()
        _POOLS[jobs] = pool, started
    return _POOLS[jobs]


def _dask_client(dask: str, jobs: int):
    """A Dask client: of a LocalCluster of ``jobs`` single-threaded workers for ``"local"``,
    else joined to the scheduler at ``dask``; made on first use."""
    from dask.distributed import Client, LocalCluster

    key = (dask, jobs if dask == "local" else None)
    if key not in _CLIENTS:
        if dask == "local":
            import dask as dask_config

            # Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 for its workers, which hands every
            # freed numpy temporary back to the OS and faults it in again: our workers run a
            # quarter slower under it. Local workers get DASK_WORKER_MALLOC_ENV instead.
            environ = {f"distributed.nanny.pre-spawn-environ.{k}": v
                       for k, v in {"MALLOC_TRIM_THRESHOLD_": None, **DASK_WORKER_MALLOC_ENV}.items()}
            threads = max(1, (os.cpu_count() or 1) // max(1, jobs))
            with _worker_threads(threads), dask_config.config.set(environ):
                # None still binds the scheduler's HTTP server to 8787, and a second run at the
                # same time warns that the port is taken; ":0" takes any free one
                cluster = LocalCluster(n_workers=max(1, jobs), threads_per_worker=1, processes=True,
                                       dashboard_address=":0")
            client = Client(cluster)
        else:
            try:
                cluster, client = None, Client(dask)
            except (OSError, ValueError) as exc:  # no scheduler there, or not an address
                raise BatchError(f"cannot join the Dask scheduler at {dask}: {exc}") from None
        client.run(_worker_init, 1)
        _CLIENTS[key] = (client, cluster)
    return _CLIENTS[key][0]


def _discard_pool(jobs: int) -> None:
    """Shut down and forget the process pool of ``jobs`` workers (a broken one)."""
    pool, _ = _POOLS.pop(jobs, (None, None))
    if pool is not None:
        pool.shutdown(wait=True, cancel_futures=True)


def close_workers() -> None:
    """Stop the worker pools and Dask clients that :func:`run_batch` keeps between batches
    (also done at exit)."""
    pools, clients = list(_POOLS.values()), list(_CLIENTS.values())
    _POOLS.clear()
    _CLIENTS.clear()
    for pool, _ in pools:
        pool.shutdown(wait=True, cancel_futures=True)
    for client, cluster in clients:
        with contextlib.suppress(Exception):  # at exit Dask may have closed them already
            client.close()
            if cluster is not None:
                cluster.close()


atexit.register(close_workers)


def raise_for_failures(failures: list[Failure], total: int) -> None:
    """Raise one error naming every failed input, if any failed.

    Args:
        failures: what :func:`run_batch` returned as failed.
        total: how many inputs the batch had (a single input's message is the error itself).

    Raises:
        BatchError: ``failures`` is not empty.
    """
    if failures:
        detail = "; ".join(f.message if f.message.startswith(f.item) else f"{f.item}: {f.message}" for f in failures)
        raise BatchError(detail if total == 1 else f"{len(failures)} of {total} input(s) failed: {detail}")
