"""The one episode loop: who drives (`Driver`: the ACT policy, the scripted expert, a lerobot
policy: `lab.driving`) chooses the next command, the scenario executes it, and hooks see every step.

Recording, evaluation, calibration, the studies and `twin run` all roll out through `rollout`; they
differ only in the hooks that keep what they need (frames, latents and scores) and, for `twin run`,
in a driver that supervises another (`lab.closed_loop.supervised`). This is the only module of `lab`
that calls `Scenario.step`.

Every episode runs on one torch thread by default: more threads change floating-point rounding,
which the closed loop amplifies, so the same seed would not replay the same episode
(docs/results/build.md).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from intervene.supervisor import TrackingWatch
from scenarios import Scenario
from twin.constants import (
    JOINT_NAMES,
    OBS_IMAGE_FIXED,
    OBS_IMAGE_WRIST,
    OBS_STATE,
    TRACKING_TOLERANCE,
)
from twin.device import torch_threads

if TYPE_CHECKING:
    import torch

    from policy.dino_act import LoadedPolicy, PolicyEnsemble
    from scenarios.action_noise import ActionNoise, EpisodeNoise
    from twin.encoder import Encoder
    from twin.world import World


@dataclass
class Frame:
    """One control step as the loop sees it: the observation (both images `(224, 224, 3)` uint8
    and the state `(7,)`; the state alone when nothing needs the images), both views' patch
    tokens `(2, 16, 16, C)` when an encoder is given, the 7-D action the driver chose, the 7-D
    target the arm was sent for it (`executed`: the action moved by a demonstration's noise, else
    the action itself; set once the hooks saw the command, None under a `Tick` or a `Handover`),
    and how long observing and encoding took (`seconds["observe"]`, `seconds["encode"]`)."""

    step: int
    observation: dict[str, np.ndarray]
    tokens: torch.Tensor | None = None
    action: np.ndarray = field(default_factory=lambda: np.zeros(7))
    executed: np.ndarray | None = None
    seconds: dict[str, float] = field(default_factory=dict)


Tick = Callable[[], None]
"""A command for a whole control period: called before every physics step, it commands the arm
itself (an intervention controller), instead of one 7-D joint target for the period."""


@dataclass(frozen=True)
class Handover:
    """A command that hands over within the period: the 7-D joint target `action` until physics
    step `at` of the period, from then on `takeover` (a `Tick`) commands the arm."""

    action: np.ndarray
    takeover: Tick
    at: int


TRACKING = TrackingWatch(TRACKING_TOLERANCE, JOINT_NAMES)
"""The watchdog's tracking check at the real dVRK's tolerances."""


def tracking_alarm(scenario: Scenario, frame: Frame) -> str | None:
    """The watchdog's tracking check (`TRACKING`) as the frame's step begins: the arm's setpoint
    against the joints the frame measured; its reason, or None."""
    assert scenario.world is not None
    setpoint = scenario.world.psm.setpoint_js().position
    return TRACKING.check(setpoint, frame.observation[OBS_STATE][: len(setpoint)])


class Driver:
    """Chooses the command of every step; `limit` says how many steps the episode runs. A driver
    that supervises another (`lab.closed_loop.supervised`) also hears when each period is over."""

    def reset(self, scenario: Scenario) -> None:
        """A new episode starts (the scenario is reset)."""

    def command(self, scenario: Scenario, frame: Frame) -> np.ndarray | Tick | Handover:
        """A 7-D joint target (6 joints + jaw) for the next control period, a `Tick`, or a
        `Handover` from one to the other within the period."""
        raise NotImplementedError

    def after(self, scenario: Scenario, frame: Frame) -> None:
        """The control period is over (before the hooks hear it)."""

    def limit(self, scenario: Scenario) -> int:
        """Control steps the episode runs (asked before every step): the task's limit."""
        return scenario.task.max_steps


class Hook:
    """Sees every step of an episode: `before` once the command is chosen (it may round
    `frame.action` to what it keeps: the arm executes `frame.action` after the hooks saw it),
    `after` once the control period is over."""

    def reset(self, scenario: Scenario) -> None:
        """A new episode starts."""

    def before(self, scenario: Scenario, frame: Frame) -> None:
        """The step's command is chosen (`frame.action`), not yet executed."""

    def after(self, scenario: Scenario, frame: Frame) -> None:
        """The control period is over."""


class ExpertDriver(Driver):
    """The task's scripted expert, planned at the reset from the episode's seed."""

    def command(self, scenario: Scenario, frame: Frame) -> np.ndarray:
        return scenario.expert_action()


class PolicyDriver(Driver):
    """The DINOv2-ACT policy (one training or several averaged) on both views' tokens and the
    state."""

    def __init__(self, policy: PolicyEnsemble | LoadedPolicy) -> None:
        self.policy = policy

    def reset(self, scenario: Scenario) -> None:
        self.policy.reset()

    def command(self, scenario: Scenario, frame: Frame) -> np.ndarray:
        if frame.tokens is None:
            raise ValueError("the policy drives on encoded views: roll out with an encoder")
        tokens = frame.tokens
        return self.policy.select_action(tokens[0], tokens[1], frame.observation[OBS_STATE])


class FrameKeeper(Hook):
    """Keeps every step's observation and action (`frames`), the action as a dataset stores it
    (float32), which is then what the arm executes, and the target the arm was sent for it
    (`executed`, float32: the action itself, or moved by a demonstration's noise)."""

    def __init__(self) -> None:
        self.frames: list[tuple[dict[str, np.ndarray], np.ndarray]] = []
        self.executed: list[np.ndarray] = []

    def reset(self, scenario: Scenario) -> None:
        self.frames, self.executed = [], []

    def before(self, scenario: Scenario, frame: Frame) -> None:
        frame.action = np.asarray(frame.action, dtype=np.float32)
        self.frames.append((frame.observation, frame.action))

    def after(self, scenario: Scenario, frame: Frame) -> None:
        if frame.executed is None:
            raise ValueError("a FrameKeeper keeps episodes whose driver commands joint targets")
        self.executed.append(np.asarray(frame.executed, dtype=np.float32))


class TrackingKeeper(Hook):
    """Keeps the arm's tracking at every step: the joint target commanded (`commanded`) and the
    state measured when it was chosen (`measured`), both `(7,)` (`monitor.tracking` pairs each
    target with the state after it), and the watchdog's first tracking alarm (`tracking_alarm`,
    as every step begins), or None."""

    def reset(self, scenario: Scenario) -> None:
        self.commanded: list[np.ndarray] = []
        self.measured: list[np.ndarray] = []
        self.watchdog: str | None = None

    def before(self, scenario: Scenario, frame: Frame) -> None:
        self.commanded.append(np.array(frame.action, dtype=float))
        self.measured.append(np.array(frame.observation[OBS_STATE], dtype=float))
        self.watchdog = self.watchdog or tracking_alarm(scenario, frame)


@dataclass
class Outcome:
    """How an episode ended: the task's flags and the failure's onset (None: none fired)."""

    seed: int
    flags: dict[str, bool]
    failure_onset: int | None


def rollout(
    scenario: Scenario,
    seed: int,
    driver: Driver,
    *,
    encoder: Encoder | None = None,
    hooks: Sequence[Hook] = (),
    noise: ActionNoise | None = None,
    images: bool = True,
    threads: int = 1,
) -> Outcome:
    """Run one episode of `scenario` for `seed` on `threads` torch threads (one, so that the
    same seed replays the same episode; a benchmark may measure more).

    Each step: observe (both images, unless `images` is False and there is no encoder), encode
    both views in one call when an `encoder` is given, let the driver choose, show the hooks, and
    execute. With `noise` the arm executes the driver's joint target moved by the episode's noise
    while the frame keeps the driver's own (`scenarios.action_noise`)."""
    with torch_threads(threads):
        return _rollout(
            scenario, seed, driver, encoder, hooks, noise, images or encoder is not None
        )


def _rollout(
    scenario: Scenario,
    seed: int,
    driver: Driver,
    encoder: Encoder | None,
    hooks: Sequence[Hook],
    noise: ActionNoise | None,
    images: bool,
) -> Outcome:
    steps = EpisodeSteps(scenario, encoder, hooks, noise, images)
    steps.reset(seed, driver)
    while scenario.steps < driver.limit(scenario):
        frame = steps.observe()
        steps.execute(frame, driver.command(scenario, frame))
        driver.after(scenario, frame)
        steps.finish(frame)
    return Outcome(seed, scenario.evaluate(), scenario.failure_onset)


class EpisodeSteps:
    """The episode loop's parts, one control step at a time: `reset` the episode, `observe` the
    step's `Frame`, `execute` the command chosen for it, `finish` the period. `rollout` runs them
    in a loop with a driver choosing; the Gymnasium environment (`lab.gym_env`) runs one step per
    `step(action)`, so both give the same episode for the same seed and commands."""

    def __init__(
        self,
        scenario: Scenario,
        encoder: Encoder | None = None,
        hooks: Sequence[Hook] = (),
        noise: ActionNoise | None = None,
        images: bool = True,
    ) -> None:
        self.scenario, self.encoder, self.hooks, self.noise = scenario, encoder, hooks, noise
        self.images = images or encoder is not None
        self.world: World | None = None
        self.episode_noise: EpisodeNoise | None = None

    def reset(self, seed: int, driver: Driver | None = None) -> World:
        """Build the scene for `seed`, then reset the driver (if any) and the hooks."""
        self.world = self.scenario.reset(seed)
        if driver is not None:
            driver.reset(self.scenario)
        for hook in self.hooks:
            hook.reset(self.scenario)
        self.episode_noise = self.noise.episode(seed) if self.noise is not None else None
        return self.world

    def observe(self) -> Frame:
        """The step's frame: both images (unless not `images` and no encoder) and the state,
        both views encoded in one call where an encoder is given."""
        scenario = self.scenario
        start = time.perf_counter()
        observation = scenario.observe() if self.images else {OBS_STATE: scenario.state()}
        frame = Frame(scenario.steps, observation)
        frame.seconds["observe"] = time.perf_counter() - start
        if self.encoder is not None:
            start = time.perf_counter()
            frame.tokens = self.encoder.encode_views(
                [observation[OBS_IMAGE_FIXED], observation[OBS_IMAGE_WRIST]]
            )
            frame.seconds["encode"] = time.perf_counter() - start
        return frame

    def execute(self, frame: Frame, command: np.ndarray | Tick | Handover) -> None:
        """Show the hooks the command, then execute it for one control period (a joint target
        moved by the episode's noise where there is one)."""
        scenario = self.scenario
        if isinstance(command, Handover):
            frame.action = command.action
        elif not callable(command):
            frame.action = command
        for hook in self.hooks:
            hook.before(scenario, frame)
        if isinstance(command, Handover):
            scenario.step(frame.action, takeover=command.takeover, at=command.at)
        elif callable(command):
            scenario.step_supervised(command)
        elif self.episode_noise is not None:
            assert self.world is not None
            frame.executed = self.episode_noise.executed(self.world.psm, frame.action)
            scenario.step(frame.executed)
        else:
            frame.executed = frame.action
            scenario.step(frame.action)

    def finish(self, frame: Frame) -> None:
        """The control period is over: the hooks hear it."""
        for hook in self.hooks:
            hook.after(self.scenario, frame)
