"""Running shard tasks: in-process, on local worker processes, or on a Ray cluster.

Every backend takes the worker's config node (``worker`` of the job config, resolved: a plain,
picklable dict with ``_target_``) and a list of :class:`~bagdata.build.plan.ShardTask` and yields
:class:`~bagdata.build.worker.ShardResult` as shards finish, ticking ``progress`` once per sample.
Every worker process builds its worker (and GL context) from that node itself
(:func:`make_worker`); local workers are *spawned*, never forked.

A full disk (``ENOSPC``) while a shard is written is not one shard's failure: every later shard would fail
too, so the backends stop and raise :class:`DiskFull` naming the shard (its temporary is gone; the shards
written before stay whole).
"""

from __future__ import annotations

import errno
import gc
import logging
import multiprocessing as mp
import queue

from typing import Callable, Iterator

import torch
from hydra.utils import instantiate

from bagdata.build.plan import ShardTask
from bagdata.cli.app import start_warp
from bagdata.build.worker import ShardResult, worker_threads
from bagdata.render.gl_targets import rasteriser_threads

logger = logging.getLogger(__name__)

DISTRIBUTORS = ("local", "ray")


class DiskFull(OSError):
    """No space left on the device while shard ``shard`` was written (``errno`` is ``ENOSPC``)."""

    def __init__(self, shard: str, message: str) -> None:
        super().__init__(message)
        self.errno = errno.ENOSPC
        self.shard = shard


def is_disk_full(err: BaseException) -> bool:
    """Whether ``err`` (or the error it was raised from) is an ``ENOSPC`` (or quota) ``OSError``."""
    while err is not None:
        if isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        err = err.__cause__ or err.__context__
    return False


def make_worker(worker: dict, library=None, gl_threads: int | None = 0):
    """Build the worker config node ``worker`` in this process. ``library``: the asset library the job
    planned from, given for the node's ``library`` argument instead of building it again (ignored for
    a worker whose node has no ``library``, e.g. ``bag-build task=objects``'s). ``gl_threads``: llvmpipe's
    rasteriser threads of the worker's renderer (:func:`~bagdata.render.gl_targets.rasteriser_threads`;
    in a process that has opened no GL context before)."""
    with rasteriser_threads(gl_threads):
        if library is not None and "library" in worker:
            return instantiate(worker, library=library)
        return instantiate(worker)


def run_inprocess(worker: dict, tasks: list[ShardTask], progress: Callable[[int], None],
                  library=None, gl_threads: int | None = 0) -> Iterator[ShardResult]:
    """Build the shards one after the other in this process (torch on one thread meanwhile, as in
    every worker, so the bytes written do not depend on the backend or the number of workers).
    gl_threads: llvmpipe's rasteriser threads (:func:`~bagdata.render.gl_targets.rasteriser_threads`) of the
    worker's renderer (where this process has opened no GL context before)."""
    threads = torch.get_num_threads()
    worker_threads()
    builder = make_worker(worker, library, gl_threads)
    try:
        for task in tasks:
            try:
                result = builder.run_shard(task, on_sample=lambda: progress(1))
            except Exception as e:
                if is_disk_full(e):
                    raise DiskFull(task.name, str(e)) from e
                raise
            if result.skipped:
                progress(len(task.samples))
            yield result
    finally:
        builder.close()
        torch.set_num_threads(threads)


def warp_log_level() -> int | None:
    """This process's Warp log threshold (``warp.config.log_level``; None where Warp has no such setting)."""
    import warp

    return getattr(warp.config, "log_level", None)


def _process_main(worker: dict, library, tasks: mp.Queue, results: mp.Queue, warp_level: int | None = None,
                  gl_threads: int | None = 0) -> None:
    """Body of a local worker process: build shards from ``tasks`` until a ``None`` arrives. ``warp_level``:
    the parent's Warp log threshold, so a spawned worker prints Warp's start-up and module-load lines
    only where its parent would (a console command keeps them off stdout). ``gl_threads``: llvmpipe's
    rasteriser threads in this process, set before its renderer opens the GL context."""
    import logging as _logging

    _logging.basicConfig(level=_logging.WARNING)
    if warp_level is not None:
        import warp

        warp.config.log_level = warp_level
    start_warp(report=False)  # Warp's native driver notice (CPU-only machines) captured: the parent logs the device
    worker_threads()
    builder = make_worker(worker, library, gl_threads)
    # what start-up built (models, library, modules) lives as long as the process: keep it out of the
    # collector's passes, which the renderer's many short-lived objects set off (~5 % of a sample)
    gc.collect()
    gc.freeze()
    try:
        while (task := tasks.get()) is not None:
            try:
                result = builder.run_shard(task, on_sample=lambda: results.put(("sample", None)))
            except Exception as e:  # noqa: BLE001 - a shard that cannot be written is reported, not fatal
                if is_disk_full(e):  # every later shard would fail too: report it and take no more
                    results.put(("disk_full", (task.name, str(e))))
                    break
                logger.exception("shard %s failed", task.name)
                results.put(("error", (task.name, f"{type(e).__name__}: {e}")))
                continue
            results.put(("shard", result))
    finally:
        builder.close()


def run_local(worker: dict, tasks: list[ShardTask], num_workers: int, progress: Callable[[int], None],
              library=None, gl_threads: int | None = 0) -> Iterator[ShardResult | tuple[str, str]]:
    """Build the shards on ``num_workers`` spawned processes (in process when 1). ``library``: the
    asset library, handed to the workers (pickled) so they need not build it again. ``gl_threads``:
    llvmpipe's rasteriser threads in each worker (``bag-build``'s ``gl_threads``).

    Yields a :class:`ShardResult` per finished shard, or ``(shard name, reason)`` for a shard whose
    writing failed. Raises ``RuntimeError`` if every worker died with shards left.
    """
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers}")
    if num_workers == 1 or len(tasks) <= 1:
        yield from run_inprocess(worker, tasks, progress, library, gl_threads)
        return
    ctx = mp.get_context("spawn")
    task_q, result_q = ctx.Queue(), ctx.Queue()
    for t in tasks:
        task_q.put(t)
    n = min(num_workers, len(tasks))
    for _ in range(n):
        task_q.put(None)
    level = warp_log_level()
    procs = [ctx.Process(target=_process_main, args=(worker, library, task_q, result_q, level, gl_threads),
                         daemon=True) for _ in range(n)]
    for p in procs:
        p.start()
    left = len(tasks)
    try:
        while left:
            try:
                kind, payload = result_q.get(timeout=5.0)
            except queue.Empty:
                if not any(p.is_alive() for p in procs):
                    raise RuntimeError(f"all {n} build workers exited with {left} shards left "
                                       f"(exit codes {[p.exitcode for p in procs]})") from None
                continue
            if kind == "sample":
                progress(1)
                continue
            if kind == "disk_full":
                for p in procs:  # the others would only fill the disk further: stop them now
                    p.terminate()
                raise DiskFull(*payload)
            left -= 1
            if kind == "shard" and payload.skipped:
                progress(next(len(t.samples) for t in tasks if t.name == payload.name))
            yield payload
    finally:
        for p in procs:
            p.join(timeout=30)
            if p.is_alive():
                p.terminate()


def run_ray(worker: dict, tasks: list[ShardTask], num_workers: int, address: str | None, num_cpus: int | None,
            progress: Callable[[int], None], library=None, gl_threads: int | None = 0) -> Iterator[ShardResult]:
    """Build the shards on Ray actors (one worker each, ``gl_threads`` rasteriser threads in each),
    joining ``address`` or a local instance.

    Needs the optional ``ray`` extra (``pip install 'bag-toolkit[ray]'``).
    """
    try:
        import ray
        from ray.util import ActorPool
    except ImportError as e:
        raise RuntimeError("distributor=ray needs Ray: pip install 'bag-toolkit[ray]' (or pip install ray)") from e
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)

    @ray.remote(num_cpus=1)
    class _Actor:
        def __init__(self, worker: dict, library, gl_threads: int | None) -> None:
            start_warp(report=False)
            worker_threads()
            self.worker = make_worker(worker, library, gl_threads)

        def run(self, task: ShardTask) -> ShardResult:
            return self.worker.run_shard(task)

    try:
        n = max(1, min(num_workers, len(tasks)))
        lib_ref = ray.put(library)
        pool = ActorPool([_Actor.remote(worker, lib_ref, gl_threads) for _ in range(n)])
        sizes = {t.name: len(t.samples) for t in tasks}
        for result in pool.map_unordered(lambda actor, task: actor.run.remote(task), tasks):
            progress(sizes[result.name])
            yield result
    finally:
        if started:
            ray.shutdown()
