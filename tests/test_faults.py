"""Faults in the loop: every fault the supervisor watches (the policy raises or returns NaN, the
monitor raises or returns NaN, the monitor's verdict comes later than its budget, the cameras
freeze while the arm moves) crossed with every intervention, `none` included (a watchdog alarm
then engages the pause, also after the monitor's own alarm). Each run ends with the arm brought to
rest by the intervention, the watchdog's reason in `metrics.json`, and no non-finite command at
the arm.

The faults are injected by wrapping the real expert driver, the real tiny monitor and the
scenario's real observation (the code under test is the supervised loop around them). A covering
subset runs by default (each fault and each intervention at least once); the whole matrix is
behind the slow marker."""

from __future__ import annotations

import contextlib
import itertools
import math
import shutil
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from intervene.supervisor import WATCHDOG, WATCHDOG_FALLBACK, FrozenViews
from lab.closed_loop.config import RunConfig, RunParts, build_parts
from lab.closed_loop.supervised import run_episode
from lab.episode import Driver, Frame
from monitor.online import MonitorStep
from scenarios import Scenario
from twin.constants import OBS_IMAGE_FIXED, OBS_IMAGE_WRIST

FAULT_STEP = 5
"""The control step from which the injected fault acts."""


class FaultyDriver(Driver):
    """The expert, raising or proposing NaN from control step `at` on."""

    def __init__(self, inner: Driver, fault: str, at: int = FAULT_STEP) -> None:
        self.inner, self.fault, self.at = inner, fault, at

    def reset(self, scenario: Scenario) -> None:
        self.inner.reset(scenario)

    def command(self, scenario: Scenario, frame: Frame):  # type: ignore[no-untyped-def]
        action = self.inner.command(scenario, frame)
        if frame.step < self.at:
            return action
        if self.fault == "raises":
            raise RuntimeError("injected policy fault")
        return np.full(7, math.nan)


class FaultyMonitor:
    """The monitor, raising or scoring NaN from `FAULT_STEP` on, or (`alarms`) scoring far above
    every threshold from its first score on (everything else its own)."""

    def __init__(self, inner, fault: str) -> None:  # type: ignore[no-untyped-def]
        self.inner, self.fault, self.steps = inner, fault, 0

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return getattr(self.inner, name)

    def reset(self) -> None:
        self.steps = 0
        self.inner.reset()

    def update(self, latents, action) -> MonitorStep:  # type: ignore[no-untyped-def]
        result = self.inner.update(latents, action)
        self.steps += 1
        if self.fault == "alarms":
            result.scores = {
                s: {v: None if x is None else x + 1e9 for v, x in by_view.items()}
                for s, by_view in result.scores.items()
            }
            return result
        if self.steps <= FAULT_STEP:
            return result
        if self.fault == "raises":
            raise RuntimeError("injected monitor fault")
        result.scores = {s: dict.fromkeys(v, math.nan) for s, v in result.scores.items()}
        return result


@contextlib.contextmanager
def frozen_cameras() -> Iterator[None]:
    """From `FAULT_STEP` on, every scenario observes the images of the step before it (the state
    goes on), as a camera stream that froze."""
    observe, kept = Scenario.observe, {}

    def frozen(scenario: Scenario) -> dict[str, np.ndarray]:
        observation = observe(scenario)
        if scenario.steps < FAULT_STEP:
            kept.update({k: observation[k] for k in (OBS_IMAGE_FIXED, OBS_IMAGE_WRIST)})
            return observation
        return {**observation, **{k: v.copy() for k, v in kept.items()}}

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Scenario, "observe", frozen)
        yield


FAULTS = {
    "policy raises": "watchdog: policy raised RuntimeError: injected policy fault",
    "policy returns NaN": "watchdog: policy returned a non-finite value",
    "monitor raises": "watchdog: monitor raised RuntimeError: injected monitor fault",
    "monitor returns NaN": "watchdog: monitor returned a non-finite value",
    "monitor late": "watchdog: monitor verdict after 200 ms > 100 ms",
    "cameras freeze": f"{WATCHDOG}the camera images have not changed for 3 frames while the arm",
}
"""Each fault and how its alarm's reason begins."""
INTERVENTIONS = ("pause", "hold", "retract", "handoff", "none")
"""Every intervention; under `none` a watchdog alarm engages `WATCHDOG_FALLBACK` (pause)."""
COVERING = {(f, INTERVENTIONS[k % len(INTERVENTIONS)]) for k, f in enumerate(FAULTS)}
"""Each fault once, each intervention at least once."""


@pytest.fixture(scope="module")
def monitored(tmp_path_factory: pytest.TempPathFactory, tiny_monitored: Path) -> Path:
    cwd = tmp_path_factory.mktemp("faults") / "work"
    shutil.copytree(tiny_monitored, cwd)
    return cwd


def faulty(parts: RunParts, fault: str) -> RunParts:
    part, _, kind = fault.partition(" ")
    if part == "policy":
        return replace(parts, driver=FaultyDriver(parts.driver, kind))
    if kind in ("raises", "returns NaN"):
        return replace(parts, monitor=FaultyMonitor(parts.monitor, kind.split()[0]))
    return parts  # late: the run's latency is over the budget


def run_with(monitored: Path, fault: str, intervention: str) -> dict:
    latency = 0.2 if fault == "monitor late" else 0.0
    config = RunConfig(
        "needle_pickup/needle_drop",
        intervene=intervention,
        seed=2,
        policy="expert",
        latency=latency,
        encoder="dinov2_tiny",
    )
    freeze = frozen_cameras() if fault == "cameras freeze" else contextlib.nullcontext()
    with contextlib.chdir(monitored), freeze:
        parts = build_parts(config)
        return run_episode(config, faulty(parts, fault), monitored / f"{fault}_{intervention}")


def cells(covering: bool) -> list[tuple[str, str]]:
    every = itertools.product(FAULTS, INTERVENTIONS)
    return [cell for cell in every if (cell in COVERING) == covering]


def check_stopped(metrics: dict, fault: str, intervention: str) -> None:
    assert metrics["alarm_reason"].startswith(FAULTS[fault]), metrics["alarm_reason"]
    steps = {"monitor late": 0, "cameras freeze": FAULT_STEP + FrozenViews.frames - 1}
    assert metrics["alarm_step"] == steps.get(fault, FAULT_STEP)
    assert metrics["transitions"][0]["reason"] == metrics["alarm_reason"]
    stop = metrics["stop"]
    assert stop is not None and stop["rest_s"] is not None, stop
    assert stop["measured_velocity_within_limits"]
    if intervention != "hold":  # hold is not jerk-limited: its setpoint stops at once
        assert stop["commanded_within_limits"], stop
    final = {"pause": "paused", "hold": "paused", "retract": "retracted", "handoff": "handed_off"}
    final["none"] = final[WATCHDOG_FALLBACK]
    assert metrics["final_mode"] == final[intervention]
    assert metrics["goals_clipped_to_joint_limits"] == 0


@pytest.mark.parametrize(("fault", "intervention"), cells(covering=True))
def test_a_fault_stops_the_arm_with_its_reason(
    monitored: Path, fault: str, intervention: str
) -> None:
    check_stopped(run_with(monitored, fault, intervention), fault, intervention)


@pytest.mark.slow
@pytest.mark.parametrize(("fault", "intervention"), cells(covering=False))
def test_every_fault_under_every_intervention(
    monitored: Path, fault: str, intervention: str
) -> None:
    check_stopped(run_with(monitored, fault, intervention), fault, intervention)


def test_under_none_a_policy_fault_after_the_monitors_alarm_pauses(monitored: Path) -> None:
    config = RunConfig(
        "needle_pickup/needle_drop",
        intervene="none",
        seed=2,
        policy="expert",
        encoder="dinov2_tiny",
    )
    with contextlib.chdir(monitored):
        parts = build_parts(config)
        driver = FaultyDriver(parts.driver, "NaN", at=2 * FAULT_STEP)
        monitor = FaultyMonitor(parts.monitor, "alarms")
        metrics = run_episode(
            config, replace(parts, driver=driver, monitor=monitor), monitored / "alarm_then_nan"
        )
    alarm = metrics["alarm_step"]
    fault = 2 * FAULT_STEP
    assert alarm < fault and not metrics["alarm_reason"].startswith(WATCHDOG)
    transitions = [(t["step"], t["from"], t["to"]) for t in metrics["transitions"]]
    assert transitions[:2] == [(alarm, "nominal", "alarm"), (fault, "alarm", "intervening")]
    assert FAULTS["policy returns NaN"] in metrics["transitions"][1]["reason"]
    assert metrics["final_mode"] == "paused" and metrics["stop"]["rest_s"] is not None
    assert metrics["stop"]["commanded_within_limits"]


def test_frozen_views_alarm_only_while_the_arm_moves() -> None:
    rng = np.random.default_rng(0)

    def views() -> list[np.ndarray]:
        return [rng.integers(0, 256, (8, 8, 3), dtype=np.uint8) for _ in range(2)]

    def moved(k: int) -> np.ndarray:
        return np.full(6, 0.004 * k)

    frozen, still = views(), np.zeros(6)
    check = FrozenViews()
    assert all(check.update(frozen, still) is None for _ in range(10))  # a still scene
    check = FrozenViews()
    assert all(check.update(views(), moved(k)) is None for k in range(10))  # a moving arm
    check = FrozenViews()
    reasons = [check.update(frozen, moved(k)) for k in range(5)]
    assert reasons[:3] == [None] * 3  # 3 unchanged frames, but the arm moved 0.008 < 0.01
    assert reasons[3] is not None and reasons[3].startswith(FAULTS["cameras freeze"])
    assert "joints up to 0.012" in reasons[3] and reasons[4] is not None
    changed = [frozen[0], views()[1]]  # one view that changes is a working camera
    check = FrozenViews()
    assert all(check.update(changed if k % 2 else frozen, moved(k)) is None for k in range(8))
