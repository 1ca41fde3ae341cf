"""Rolling episodes out in several processes while keeping their order: recordings and study
rollouts are written in seed order whatever the number of processes, so they do not depend on it.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections import deque
from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from itertools import islice
from typing import Any


def default_workers() -> int:
    """Processes by default: one per CPU core."""
    return os.cpu_count() or 1


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the block with torch on `threads` threads, then restore the count."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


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


def spawn_pool(
    workers: int, initializer: Callable[..., None], initargs: tuple[Any, ...]
) -> ProcessPoolExecutor:
    """`workers` fresh (spawned) processes, each started with `initializer(*initargs)` (both
    picklable: a module-level function and plain data)."""
    context = multiprocessing.get_context("spawn")
    return ProcessPoolExecutor(
        workers, mp_context=context, initializer=initializer, initargs=initargs
    )


def ordered_map[Item, Result](
    pool: ProcessPoolExecutor,
    fn: Callable[[Item], Result],
    items: Iterable[Item],
    ahead: int,
    unused: Callable[[Result], None] | None = None,
) -> Generator[Result, None, None]:
    """`fn(item)` for each item (`fn` module-level), computed in `pool` with at most `ahead`
    items in flight and yielded in the items' order. Closing the generator cancels the items
    not started; those already started (a pool cannot stop them) are waited for and, when they
    succeeded, handed to `unused` if given, instead of being thrown away."""
    pending: deque[Future[Result]] = deque()
    todo = iter(items)
    try:
        for item in islice(todo, ahead):
            pending.append(pool.submit(fn, item))
        while pending:
            result = pending.popleft().result()
            for item in islice(todo, 1):
                pending.append(pool.submit(fn, item))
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
