"""The supervisor: who controls the arm, as a small explicit state machine.

    NOMINAL --alarm or watchdog--> ALARM --intervention--> INTERVENING
        --> PAUSED | RETRACTED | HANDED_OFF

The interventions are registered in `intervene.interventions`. With `none` the monitor's alarm is
recorded and the policy keeps control (the state stays ALARM). Every transition is logged with its
control step and reason. The watchdog turns a failing component (an exception or a NaN output;
a monitor verdict later than its budget, `intervene.supervision`) into an alarm, which under
`none` engages `WATCHDOG_FALLBACK`, also after the monitor's alarm: a component that failed or
fell behind never keeps the arm.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from intervene.interventions import intervention_kind


class Mode(Enum):
    NOMINAL = "nominal"
    ALARM = "alarm"
    INTERVENING = "intervening"
    PAUSED = "paused"
    RETRACTED = "retracted"
    HANDED_OFF = "handed_off"


_ALLOWED = {
    Mode.NOMINAL: {Mode.ALARM},
    Mode.ALARM: {Mode.INTERVENING},
    Mode.INTERVENING: {Mode.PAUSED, Mode.RETRACTED, Mode.HANDED_OFF},
    Mode.PAUSED: set(),
    Mode.RETRACTED: set(),
    Mode.HANDED_OFF: set(),
}


@dataclass(frozen=True)
class Transition:
    step: int
    source: Mode
    target: Mode
    reason: str


WATCHDOG = "watchdog: "
"""How every watchdog alarm's reason begins."""
WATCHDOG_FALLBACK = "pause"
"""The intervention a watchdog alarm engages when the run's is `none`."""


class WatchdogFault(RuntimeError):
    """A supervised component failed; the message says which and how."""


@dataclass
class FrozenViews:
    """The watchdog's check on the cameras: every view the same image, bit for bit, for `frames`
    frames in a row while the arm moved more than `motion` since the views last changed (the
    largest joint displacement: rad, m for the insertion). A frozen stream, not a still scene: a
    still arm's unchanged images never alarm."""

    frames: int = 3
    motion: float = 0.01
    _views: list[np.ndarray] = field(default_factory=list)
    _since: np.ndarray | None = None
    """The joints when the views last changed."""
    still: int = 0
    """Frames in a row whose views were those of the frame before."""

    def update(self, views: list[np.ndarray], joints: np.ndarray) -> str | None:
        """This frame's images and the arm's measured joints `(6,)`: the watchdog's reason (it
        begins `WATCHDOG`) while the views are frozen, else None."""
        same = len(views) == len(self._views) and all(
            np.array_equal(a, b) for a, b in zip(views, self._views, strict=True)
        )
        self._views = [np.array(v, copy=True) for v in views]
        if not same or self._since is None:
            self._since, self.still = np.array(joints, dtype=float), 0
            return None
        self.still += 1
        moved = float(np.max(np.abs(np.asarray(joints, dtype=float) - self._since)))
        if self.still < self.frames or moved <= self.motion:
            return None
        return (
            f"{WATCHDOG}the camera images have not changed for {self.still} frames while the "
            f"arm moved (joints up to {moved:.3f} rad or m)"
        )


@dataclass(frozen=True)
class TrackingWatch:
    """The watchdog's check on the arm, as the real dVRK's PID makes it: a joint measured more
    than its `tolerance` `(6,)` (rad, m for the insertion) off its setpoint (a joint blocked or
    stalled; a setpoint executed off by an offset is the monitor's to see, `monitor.tracking`);
    `names` name the joints in its reason."""

    tolerance: np.ndarray
    names: tuple[str, ...]

    def check(self, setpoint: np.ndarray, measured: np.ndarray) -> str | None:
        """The watchdog's reason (it begins `WATCHDOG`) when a joint is `measured` `(6,)`
        beyond its tolerance off its `setpoint` `(6,)`, else None."""
        error = np.abs(np.asarray(setpoint, dtype=float) - np.asarray(measured, dtype=float))
        beyond = np.flatnonzero(error > self.tolerance)
        if not len(beyond):
            return None
        j = int(beyond[0])
        return (
            f"{WATCHDOG}tracking error: {self.names[j]} measured {error[j]:.3g} off its "
            f"setpoint, beyond the tolerance {self.tolerance[j]:g}"
        )


@dataclass
class Supervisor:
    """Decides, step by step, whether the policy, an intervention or the operator drives."""

    intervention: str = "pause"
    mode: Mode = Mode.NOMINAL
    transitions: list[Transition] = field(default_factory=list)
    alarm_step: int | None = None
    alarm_reason: str | None = None

    def __post_init__(self) -> None:
        self.kind = intervention_kind(self.intervention)

    def _go(self, step: int, target: Mode, reason: str) -> None:
        if target not in _ALLOWED[self.mode]:
            raise RuntimeError(f"illegal transition {self.mode.value} -> {target.value}")
        self.transitions.append(Transition(step, self.mode, target, reason))
        self.mode = target

    def hears(self, reason: str) -> bool:
        """Whether an alarm with `reason` acts now: any alarm while nominal, and a watchdog's
        after the monitor's under `none` (the policy keeps control then, but a part that
        failed or fell behind must not)."""
        return self.mode is Mode.NOMINAL or (
            self.mode is Mode.ALARM and reason.startswith(WATCHDOG)
        )

    def report(self, step: int, alarm: bool, reason: str = "alarm") -> None:
        """The monitor's verdict for this step (or a watchdog fault, with its reason)."""
        if not alarm or not self.hears(reason):
            return
        engaged = ""
        if self.mode is Mode.NOMINAL:
            self.alarm_step, self.alarm_reason = step, reason
            self._go(step, Mode.ALARM, reason)
        else:
            engaged = f" after {reason}"
        if self.kind.motion is None and reason.startswith(WATCHDOG):
            self.kind = intervention_kind(WATCHDOG_FALLBACK)
        if self.kind.motion is not None:
            self._go(step, Mode.INTERVENING, f"{self.kind.name} engaged{engaged}")

    def finished(self, step: int) -> None:
        """The intervention's motion is over: enter its final state."""
        if self.mode is Mode.INTERVENING and self.kind.final is not None:
            self._go(step, Mode(self.kind.final), f"{self.kind.name} complete")

    @property
    def policy_in_control(self) -> bool:
        return self.mode in (Mode.NOMINAL, Mode.ALARM)

    def watch(self, step: int, name: str, call: Callable[[], Any]) -> Any:
        """Run a supervised `call`; on an exception or a non-finite result raise the alarm
        (reason `watchdog: ...`) and return None."""
        try:
            result = call()
        except Exception as error:  # noqa: BLE001  (any failure of a supervised part pauses)
            self.report(step, True, f"{WATCHDOG}{name} raised {type(error).__name__}: {error}")
            return None
        if not _finite(result):
            self.report(step, True, f"{WATCHDOG}{name} returned a non-finite value")
            return None
        return result


def _finite(value: Any) -> bool:
    if value is None:
        return True
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, np.ndarray) or hasattr(value, "__array__"):
        return bool(np.all(np.isfinite(np.asarray(value, dtype=float))))
    return True
