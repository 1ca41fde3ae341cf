"""The arm protocol the interventions and the supervisor's callers command: the CRTK subset they
need. The twin's `PSM` and the bridge's `CrtkArm` (a real dVRK or the served twin over a
transport) both satisfy it structurally."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


class JointReading(Protocol):
    """A joint state: `position` and `velocity` `(n,)`."""

    @property
    def position(self) -> np.ndarray: ...

    @property
    def velocity(self) -> np.ndarray: ...


@runtime_checkable
class Arm(Protocol):
    def measured_js(self) -> JointReading:
        """The measured joint state of the six joints."""
        ...

    def setpoint_js(self) -> JointReading:
        """The joint setpoint the arm's controller follows."""
        ...

    def measured_cp(self) -> np.ndarray:
        """The tool tip's pose, 4x4."""
        ...

    def servo_jp(self, q: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """A direct joint goal `(6,)`, with an optional velocity feed-forward `(6,)`."""

    def move_jp(self, q: np.ndarray) -> None:
        """A trajectory to the joint goal `(6,)`, ending at rest."""

    def hold(self) -> None:
        """Stay at the current setpoint."""

    def is_busy(self) -> bool:
        """Whether a `move_*` runs."""
        ...
