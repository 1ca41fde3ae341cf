"""Ray as the pool of `lab.pool` (`--cluster ray[:ADDRESS]`, or `$RAY_ADDRESS`): each worker is a
Ray actor holding the same state a local worker process holds (a simulator, the loaded models),
built once and reused across the items it is given.

Items are still yielded in their order and every actor runs torch on one thread, so a study, a
calibration, an evaluation or a recording gives the same results, item for item, as with the local
processes. The state's arguments (plain data: names and paths) go to the object store once and reach
every actor by reference; the actors work in this process's working directory and read the
artifacts those paths name, so on a cluster of several machines the working directory (`data/`,
`artifacts/`, `runs/`) must be on a file system every node sees at the same path, with dvrk-twin
installed on each. An actor that dies is restarted (its state built
again) and its unfinished items are rerun (Ray's actor restarts and task retries).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Executor, Future
from typing import Any

from lab.worker import start_worker

CLUSTER_ENV = "RAY_ADDRESS"
"""Ray's own variable: when it is set, the commands with `--workers` use that cluster."""


def parse_cluster(text: str) -> str:
    """`--cluster`: `ray` (a Ray started here, or `$RAY_ADDRESS`'s) or `ray:ADDRESS` -> the
    address to give `ray.init` (`""`: its default)."""
    kind, _, address = text.partition(":")
    if kind != "ray":
        raise ValueError(f"unknown cluster {text!r}; valid: ray, ray:ADDRESS (e.g. ray:auto)")
    return address


def connect(address: str) -> None:
    """Join the Ray cluster at `address` (`""`: `$RAY_ADDRESS`, else a Ray started here) unless
    this process has joined one already."""
    import ray

    if not ray.is_initialized():
        ray.init(address=address or None, log_to_driver=False, include_dashboard=False)


def cluster_cpus() -> int:
    """How many CPUs the joined cluster has: the default number of workers on it."""
    import ray

    return max(1, int(ray.cluster_resources().get("CPU", 1)))


class _Actor:
    """One worker: the state `build(*args)` (`lab.worker`), as in a local worker process. A state
    that cannot be built (a damaged file, say) is raised by every call, as its own exception
    (Ray's task error is an instance of its class), not as a dead actor's."""

    def __init__(
        self, build: Callable[..., Any], args: tuple[Any, ...], threads: int, cwd: str
    ) -> None:
        os.chdir(cwd)  # the relative paths of data/, artifacts/ and runs/ mean what they mean here
        self._failed: Exception | None = None
        try:
            start_worker(build, args, threads)
        except Exception as error:  # noqa: BLE001  (raised again by every call)
            self._failed = error

    def run(self, call: Callable[[Any], Any], item: Any) -> Any:
        if self._failed is not None:
            raise self._failed
        return call(item)


class RayPool(Executor):
    """`workers` Ray actors, each holding `build(*args)` on `threads` torch threads; `submit`
    gives an item to the actor with the fewest in flight."""

    def __init__(
        self, workers: int, build: Callable[..., Any], args: tuple[Any, ...], threads: int
    ) -> None:
        import ray

        actor = ray.remote(num_cpus=threads, max_restarts=-1, max_task_retries=-1)(_Actor)
        self._shared: Any = ray.put(args)  # once, by reference, for every actor; held while the
        # pool lives: a restarted actor reads it again (dropped, Ray frees it and the restart fails)
        cwd = os.getcwd()
        self._actors: list[Any] = [
            actor.remote(build, self._shared, threads, cwd) for _ in range(workers)
        ]
        self._in_flight = [0] * workers
        self._pending: dict[int, Any] = {}
        """The refs of the calls not done yet (done ones are dropped, so Ray can free their
        results)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        """`fn(*args)` in an actor (the pool's calls give one item: `fn(item)`)."""
        (item,) = args
        k = min(range(len(self._actors)), key=self._in_flight.__getitem__)
        self._in_flight[k] += 1
        ref = self._actors[k].run.remote(fn, item)
        self._pending[id(ref)] = ref
        future: Future[Any] = ref.future()
        future.set_running_or_notify_cancel()  # given to an actor: it cannot be taken back, so
        # a closed `in_order` waits for it and keeps its result, as with local processes

        def done(_: Future[Any], k: int = k, key: int = id(ref)) -> None:
            self._in_flight[k] -= 1
            self._pending.pop(key, None)

        future.add_done_callback(done)
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        import ray

        if cancel_futures:
            for ref in list(self._pending.values()):
                ray.cancel(ref)
        for actor in self._actors:
            ray.kill(actor)
        self._actors, self._pending, self._shared = [], {}, None
