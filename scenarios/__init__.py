"""Surgical tasks with scripted experts and injectable failure modes.

Importing the package registers every task (`TASKS`) and failure mode (`FAILURES`, under
`task/failure`); `Scenario(name)` runs one of them.
"""

from scenarios import (  # noqa: F401  (registration)
    failures,
    needle_pickup,
    ring_over_post,
    shunt_failures,
    shunt_insertion,
    tissue_failures,
    tissue_retraction,
)
from scenarios.base import FAILURES, TASKS
from scenarios.scenario import Scenario, resolve

__all__ = ["FAILURES", "TASKS", "Scenario", "resolve"]
