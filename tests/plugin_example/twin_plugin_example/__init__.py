"""An example plug-in: `needle_pickup/long_release` (the jaw opens for a whole second while the
needle is carried, so it falls; a hand-off can grasp it again) and the intervention `freeze` (the
dVRK's PAUSED, as `hold`, under a name of its own)."""

from __future__ import annotations

from intervene.controllers import Hold
from intervene.interventions import InterventionKind, register_intervention
from scenarios.base import FAILURES
from scenarios.failures import UnintendedRelease


@FAILURES.register("needle_pickup/long_release")
class LongRelease(UnintendedRelease):
    """The jaw opens by itself for 1 s while the needle is carried."""

    fault_steps = 10
    recoverable = True


register_intervention(
    InterventionKind(
        "freeze", lambda limits, dt, settings: Hold(limits, dt), "paused", jerk_limited=False
    )
)
