"""A worker's state: in each worker of a pool (a local process of `lab.pool` or a Ray actor of
`lab.cluster`), the one object `build(*args)` made when the worker started (a simulator, the
loaded models), which every task given to that worker receives."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

_state: Any = None
"""In a worker: what `build` made when it started."""


def start_worker(build: Callable[..., Any], args: tuple[Any, ...], threads: int) -> None:
    """In a new worker (a process or a Ray actor): torch on `threads` threads, the plug-ins, and
    the state `build(*args)`."""
    import torch

    from lab.plugins import load_plugins

    global _state
    torch.set_num_threads(threads)
    load_plugins()  # a spawned worker knows the plug-ins' tasks and modes too
    _state = build(*args)


def call_state(task: Callable[[Any, Any], Any], item: Any) -> Any:
    """In a worker: `task(state, item)` with the worker's state."""
    return task(_state, item)
