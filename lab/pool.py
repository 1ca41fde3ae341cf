"""Process pools: work rolled out in several processes, results kept in the order of the items.

Recordings, evaluations and study rollouts are written in seed order whatever the number of
processes, and every worker runs torch on one thread, so a result does not depend on how many
processes made it. A worker holds one state, built once when it starts (a simulator, the loaded
models): `worker_pool(workers, build, args)` starts them, `in_order(pool, task, items)` runs
`task(state, item)` in them. After `use_cluster(address)` the rollouts' pools (`rollout_pool`,
`map_items`) are Ray actors instead (`lab.cluster`), with the same results in the same order.
"""

from __future__ import annotations

import multiprocessing
import os
from collections import deque
from collections.abc import Callable, Generator, Iterable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from functools import partial
from itertools import islice
from typing import Any

from lab.worker import call_state, start_worker

_cluster: str | None = None
"""The Ray address the rollouts' pools run on (`use_cluster`; `""`: Ray's default), or None:
local processes."""


def use_cluster(address: str | None) -> None:
    """Run this process's rollout pools on the Ray cluster at `address` (`lab.cluster.connect`),
    or (None) in local processes."""
    global _cluster
    if address is not None:
        from lab.cluster import connect

        connect(address)
    _cluster = address


def default_workers() -> int:
    """Workers by default: one per CPU core, of this machine or of the cluster in use."""
    if _cluster is not None:
        from lab.cluster import cluster_cpus

        return cluster_cpus()
    return os.cpu_count() or 1


class ThreadsWhenDone:
    """A training-step hook for two trainings side by side: once `partner_done` (an `Event`) is
    set, torch in this process runs on `threads` threads, taking the cores its partner freed.
    The switch changes floating-point rounding only, never a random draw."""

    def __init__(self, partner_done: Any, threads: int) -> None:
        self.partner_done, self.threads, self.switched = partner_done, threads, False

    def __call__(self) -> None:
        if not self.switched and self.partner_done.is_set():
            import torch

            torch.set_num_threads(self.threads)
            self.switched = True


def worker_pool(
    workers: int, build: Callable[..., Any], args: tuple[Any, ...] = (), threads: int = 1
) -> ProcessPoolExecutor:
    """`workers` fresh (spawned) processes on `threads` torch threads each, each holding the state
    `build(*args)` (`build` module-level, `args` picklable plain data)."""
    context = multiprocessing.get_context("spawn")
    return ProcessPoolExecutor(
        workers, mp_context=context, initializer=start_worker, initargs=(build, args, threads)
    )


def rollout_pool(
    workers: int, build: Callable[..., Any], args: tuple[Any, ...] = (), threads: int = 1
) -> Executor:
    """The workers rollouts run in: Ray actors on the cluster in use (`use_cluster`), else
    `worker_pool`'s local processes."""
    if _cluster is not None:
        from lab.cluster import RayPool

        return RayPool(workers, build, args, threads)
    return worker_pool(workers, build, args, threads)


def submit[Item, Result](
    pool: Executor, task: Callable[[Any, Item], Result], item: Item
) -> Future[Result]:
    """`task(state, item)` in one of the pool's workers (`task` module-level)."""
    return pool.submit(partial(call_state, task), item)


def in_order[Item, Result](
    pool: Executor,
    task: Callable[[Any, Item], Result],
    items: Iterable[Item],
    ahead: int,
    unused: Callable[[Result], None] | None = None,
) -> Generator[Result, None, None]:
    """`task(state, item)` for each item (`task` module-level; `state` the worker's), computed in
    `pool` with at most `ahead` items in flight and yielded in the items' order. Closing the
    generator cancels the items not started; those already started (a pool cannot stop them)
    are waited for and, when they succeeded, handed to `unused` if given, instead of being
    thrown away."""
    pending: deque[Future[Result]] = deque()
    todo = iter(items)
    try:
        for item in islice(todo, ahead):
            pending.append(submit(pool, task, item))
        while pending:
            result = pending.popleft().result()
            for item in islice(todo, 1):
                pending.append(submit(pool, task, item))
            yield result
    except GeneratorExit:
        started = [future for future in pending if not future.cancel()]
        if unused is not None:
            for future in started:
                if future.exception() is None:  # a failed one has nothing to keep
                    unused(future.result())
        raise
    finally:
        for future in pending:
            future.cancel()


def map_items[Item, Result](
    task: Callable[[Any, Item], Result],
    items: Iterable[Item],
    here: Any,
    workers: int,
    build: Callable[..., Any],
    args: tuple[Any, ...] = (),
) -> Generator[Result, None, None]:
    """`task(state, item)` for each item in order: in this process on the state `here` when
    `workers` is 1, else in a pool of `workers` workers each holding `build(*args)`
    (`rollout_pool`), stopped when the generator closes."""
    if workers <= 1:
        for item in items:
            yield task(here, item)
        return
    with rollout_pool(workers, build, args) as pool:
        yield from in_order(pool, task, items, 2 * workers)
