"""The supervision core of `twin run` and `twin watch`: the monitor's verdicts queued for their
delivery after the monitor's latency, the latency watchdog, delivery to the supervisor, the
intervention's motion engaged under the guard, and its settling into the final state.

Times are seconds on the clock that drives the core, whichever it is: `twin run` counts simulated
time in physics steps, `twin watch` the arm's message stamps. The adapters say when a frame was
seen, when a verdict was ready and what time it is now; the rules are here, once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from intervene.controllers import JointLimits
from intervene.guard import GuardedIntervention, guarded
from intervene.interventions import MotionSettings, intervention_kind
from intervene.motion import MotionLog, settled
from intervene.supervisor import WATCHDOG, WATCHDOG_FALLBACK, Supervisor

DUE_SLACK = 1e-9
"""Seconds of rounding a verdict's due time may be late by and still count as due."""


@dataclass(frozen=True)
class Verdict:
    """An alarm on control step `step` (the monitor's or the watchdog's) that acts once the
    clock reaches `due` (s)."""

    step: int
    due: float
    reason: str


@dataclass
class Supervision:
    """The supervisor of a run with its queue of verdicts (see the module docstring): the
    intervention `intervention`, a monitor verdict later than `latency_budget` (s; None: no
    budget) turned into the watchdog's alarm, the PSM's `limits` and the motions' `settings`."""

    intervention: str
    latency_budget: float | None
    limits: JointLimits
    settings: MotionSettings = field(default_factory=MotionSettings)
    pending: list[Verdict] = field(default_factory=list)
    motion_ended: float | None = None
    """When the intervention's motion ended (s), or None."""

    def __post_init__(self) -> None:
        self.supervisor = Supervisor(self.intervention)

    def verdict(
        self, step: int, seen: float, latency: float, reason: str | None, ready: float | None = None
    ) -> None:
        """Queue the monitor's verdict on `step`, whose frame came at `seen` (s) and which took
        `latency` s (ready at `ready` where the clock measured it, else `seen + latency`): the
        watchdog's alarm when it is later than the budget, due at the budget's end (or when it
        was ready), else the alarm of `reason` (None: no alarm) when it is ready."""
        budget = self.latency_budget
        if budget is not None and latency > budget:
            late = f"{WATCHDOG}monitor verdict after {latency * 1e3:.0f} ms > {budget * 1e3:.0f} ms"
            self.pending.append(Verdict(step, seen + budget if ready is None else ready, late))
        elif reason is not None:
            self.pending.append(Verdict(step, seen + latency if ready is None else ready, reason))

    def alarm(self, step: int, at: float, reason: str) -> None:
        """Queue an alarm of `reason` on `step` that acts at `at` (s): the watchdog's own."""
        self.pending.append(Verdict(step, at, reason))

    def deliver(self, until: float) -> Verdict | None:
        """The first queued verdict the supervisor hears that is due by `until` (s), reported
        to the supervisor (the queue then empty); None while none is due."""
        supervisor = self.supervisor
        self.pending = [v for v in self.pending if supervisor.hears(v.reason)]
        due = [v for v in self.pending if v.due <= until + DUE_SLACK]
        if not due:
            return None
        verdict = min(due, key=lambda v: v.due)
        self.pending.clear()
        supervisor.report(verdict.step, True, verdict.reason)
        return verdict

    def engage(self, dt: float) -> GuardedIntervention:
        """The engaged intervention's motion (or the watchdog's fallback under `none`), ticked
        every `dt` s, under the guard (`intervene.guard`)."""
        kind = self.supervisor.kind
        assert kind.motion is not None, f"{kind.name} has no motion"
        return guarded(kind, self.limits, dt, self.settings)

    def fallback(self, dt: float) -> GuardedIntervention:
        """The watchdog's fallback (a pause from the arm's setpoint), ticked every `dt` s under
        the guard: what takes the arm from a hand-off operator that failed."""
        return guarded(intervention_kind(WATCHDOG_FALLBACK), self.limits, dt, MotionSettings())

    def settle(self, log: MotionLog, step: int, now: float) -> bool:
        """The motion is over: enter its final state at control step `step` once the arm is at
        rest or the wait is over (`intervene.motion.settled`); whether it was entered now."""
        self.motion_ended = now if self.motion_ended is None else self.motion_ended
        if not settled(log, now - self.motion_ended):
            return False
        self.supervisor.finished(step)
        return True
