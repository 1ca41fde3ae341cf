"""The interventions `twin run --intervene` can engage on an alarm, in a registry like the hand-off
operators (`intervene.handoff`): each names the motion that brings the arm to rest, the state the
supervisor ends in, and whether an operator takes over once the arm is at rest."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from intervene.controllers import Hold, Intervention, JointLimits, Pause, Retract
from registry import Registry


@dataclass(frozen=True)
class MotionSettings:
    """What the motions take besides the limits: the retract's withdrawal along the shaft (m)."""

    retract_distance: float = 0.020


Motion = Callable[[JointLimits, float, MotionSettings], Intervention]
"""Builds an intervention's controller for the limits, the tick period `dt` (s) and settings."""


@dataclass(frozen=True)
class InterventionKind:
    """One registered intervention: `motion` None records the alarm and lets the policy go on;
    `final` is the supervisor's state once the motion is over (`intervene.supervisor.Mode`
    value); with `hand_off` an operator drives from there."""

    name: str
    motion: Motion | None
    final: str | None
    hand_off: bool = False
    jerk_limited: bool = True
    """Whether the motion keeps the jerk limit (`hold` stops as the motors brake)."""


INTERVENTIONS: Registry[InterventionKind] = Registry("intervention")


def register_intervention(kind: InterventionKind) -> InterventionKind:
    return INTERVENTIONS.add(kind.name, kind)


def intervention_kind(name: str) -> InterventionKind:
    return INTERVENTIONS.get(name)


def _pause(limits: JointLimits, dt: float, settings: MotionSettings) -> Intervention:
    return Pause(limits, dt)


def _hold(limits: JointLimits, dt: float, settings: MotionSettings) -> Intervention:
    return Hold(limits, dt)


def _retract(limits: JointLimits, dt: float, settings: MotionSettings) -> Intervention:
    return Retract(limits, dt, distance=settings.retract_distance)


register_intervention(InterventionKind("none", None, None))
register_intervention(InterventionKind("pause", _pause, "paused"))
register_intervention(InterventionKind("hold", _hold, "paused", jerk_limited=False))
register_intervention(InterventionKind("retract", _retract, "retracted"))
register_intervention(InterventionKind("handoff", _pause, "handed_off", hand_off=True))
