"""Hand-off: pause, then an operator drives. Operators are registered, swappable components.

In the twin the operator is the task's scripted expert restarted from the current state (it is
registered by the twin, which knows the tasks); on the real arm it would be the surgeon at the
console. An operator gets the observation and returns a 7-D joint target (6 joints + jaw).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from registry import Registry


class Operator(Protocol):
    """A hand-off operator. A class may say `sees_images = False` when its `act` never reads the
    observation's images (a branched study then renders none for it, `lab.closed_loop.branch`)."""

    def take_over(self) -> None:
        """Called once, when control passes to the operator (the arm is at rest)."""

    def act(self, observation: Any) -> np.ndarray:
        """The next 7-D joint target."""
        ...


OPERATORS: Registry[Callable[..., Operator]] = Registry("operator")


def register_operator(name: str) -> Callable[[Callable[..., Operator]], Callable[..., Operator]]:
    return OPERATORS.register(name)


def make_operator(name: str, **context: Any) -> Operator:
    return OPERATORS.get(name)(**context)
