"""A scenario: a task with an optional injected failure, run step by step in a seeded world.

Addressed as `task/failure` (`ring_over_post/ring_drop`), `task` or `task/nominal` (no
injection), or a failure name alone when only one task has it (`ring_drop`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from registry import UnknownNameError
from scenarios.base import FAILURES, TASKS, FailureMode, Task
from scenarios.expert import WaypointExpert
from twin.arm import CommandError
from twin.constants import OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE
from twin.world import World

NOMINAL = "nominal"
ARM_COMMAND = "interpolate_jp"
"""How `Scenario.step` sends an action to the arm: interpolated over the control period, so the
arm moves on between steps. Recordings and what is trained on them name it, and one made with
another command is refused."""
SCENE_REVISION = 3
"""The revision of the scenes and their contact model that recordings, and what is trained on
them, name; a recording of another revision is refused (`docs/results/contact.md` tells what
each changed)."""


@dataclass(frozen=True)
class ScenarioName:
    """A resolved scenario name; `failure` is None for a nominal run."""

    task: str
    failure: str | None

    def __str__(self) -> str:
        return f"{self.task}/{self.failure or NOMINAL}"


def failure_names(task: str) -> list[str]:
    """The failure modes registered for `task` (unqualified): the twin's own in name order, then
    those of plug-ins (`lab.plugins`) in name order, so that a plug-in's mode never moves a
    built-in one (the studies draw each mode's seeds from its place in this list)."""
    names = [name for name in FAILURES.names() if name.startswith(f"{task}/")]
    names.sort(key=lambda name: not FAILURES.get(name).__module__.startswith("scenarios."))
    return [name.split("/", 1)[1] for name in names]


def scenario_names() -> list[str]:
    """Every valid qualified scenario name, nominal ones included."""
    return [f"{task}/{NOMINAL}" for task in TASKS.names()] + FAILURES.names()


def resolve(name: str) -> ScenarioName:
    """Parse a scenario name; unknown or ambiguous names raise `UnknownNameError` naming the
    valid (or the qualified) forms."""
    if "/" in name:
        task, failure = name.split("/", 1)
        TASKS.get(task)
        if failure == NOMINAL:
            return ScenarioName(task, None)
        if failure not in failure_names(task):
            raise UnknownNameError(
                f"unknown failure mode {failure!r} for task {task!r}; valid: "
                f"{', '.join([NOMINAL, *failure_names(task)])}"
            )
        return ScenarioName(task, failure)
    if name in TASKS:
        return ScenarioName(name, None)
    matches = [task for task in TASKS.names() if name in [NOMINAL, *failure_names(task)]]
    if len(matches) == 1:
        return ScenarioName(matches[0], name)
    if len(matches) > 1:
        forms = " or ".join(f"{task}/{name}" for task in matches)
        raise UnknownNameError(f"ambiguous scenario {name!r}: say {forms}")
    raise UnknownNameError(f"unknown scenario {name!r}; valid: {', '.join(scenario_names())}")


class Scenario:
    """One task with an optional failure. `reset(seed)` builds the world; then alternate
    `observe()`, an action (`expert_action()` or a policy's) and `step(action)` until `done`.

    Actions are 7-D joint targets `(6 joints, jaw)` for the next control period. Every random
    choice comes from generators seeded by the seed: the scene, the expert's noise and the
    failure each have their own stream, so a seed gives the same scene and expert with or without
    the injection.
    """

    def __init__(self, name: str) -> None:
        self.name = resolve(name)
        self.task_cls = TASKS.get(self.name.task)
        self.failure_cls = FAILURES.get(str(self.name)) if self.name.failure else None
        self.world: World | None = None
        self.task: Task
        self.failure: FailureMode | None = None
        self.expert: WaypointExpert
        self.seed = 0

    def reset(self, seed: int) -> World:
        """Build the scene for `seed`; returns the world at its randomised start."""
        self.seed = int(seed)
        if self.world is None:
            self.world = World(seed=self.seed)
        else:
            self.world.reset(self.seed)
        scene_rng, expert_rng, failure_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(3)
        )
        self.task = self.task_cls(self.world)
        self.task.build(scene_rng)
        self.failure = self.failure_cls(self.task, failure_rng) if self.failure_cls else None
        if self.failure is not None:
            self.failure.setup()
        self.expert = self.task.expert(expert_rng)
        return self.world

    @property
    def failure_onset(self) -> int | None:
        """Control step at which the injected failure fired (None: nominal, or not yet)."""
        return self.failure.onset if self.failure else None

    @property
    def steps(self) -> int:
        assert self.world is not None
        return self.world.steps

    @property
    def done(self) -> bool:
        return self.steps >= self.task.max_steps

    def state(self) -> np.ndarray:
        """Measured joint positions and jaw angle, `(7,)` float32."""
        assert self.world is not None
        psm = self.world.psm
        return np.append(psm.measured_js().position, psm.jaw.measured_js().position).astype(
            np.float32
        )

    def observe(self) -> dict[str, np.ndarray]:
        """Both camera images `(224, 224, 3)` uint8 and the state `(7,)`."""
        assert self.world is not None
        observation = {
            OBS_IMAGE_FIXED: self.world.render("fixed"),
            OBS_IMAGE_WRIST: self.world.render("wrist"),
            OBS_STATE: self.state(),
        }
        return observation if self.failure is None else self.failure.observe(observation)

    def expert_action(self) -> np.ndarray:
        """The scripted expert's next 7-D joint target."""
        return self.expert.action()

    def step(
        self,
        action: np.ndarray,
        takeover: Callable[[], None] | None = None,
        at: int = 0,
    ) -> None:
        """Execute a 7-D joint target for one control period through `interpolate_jp` (arm and
        jaw): the arm moves from the previous target to this one over the period. With
        `takeover` (an intervention controller), from physics step `at` of the period on it
        commands the arm itself, before each physics step, instead. A NaN/inf or wrong-shaped
        action raises `CommandError` and never reaches the arm."""
        assert self.world is not None
        action = np.asarray(action, dtype=float)
        if action.shape != (7,) or not np.all(np.isfinite(action)):
            raise CommandError(f"refused action {action.tolist()}: expected 7 finite values")
        q, jaw = action[:6], float(action[6])
        if self.failure is not None:
            self.failure.tick(self.steps)
            q, jaw = self.failure.actuate(self.steps, q, jaw)
        self.world.psm.interpolate_jp(q)
        self.world.psm.jaw.interpolate_jp(jaw)
        if takeover is None:
            self.world.step()
        else:
            self._step_with(lambda substep: takeover() if substep >= at else None)

    def step_supervised(self, tick: Callable[[], None]) -> None:
        """Advance one control period with `tick` commanding the arm before every physics step
        (an intervention controller; the jaw keeps its setpoint); the failure's scene effects go
        on, its actuator perturbations act on executed actions only."""
        assert self.world is not None
        if self.failure is not None:
            self.failure.tick(self.steps)
        self._step_with(lambda _substep: tick())

    def _step_with(self, command: Callable[[int], None]) -> None:
        assert self.world is not None
        self.world.command_hooks.append(command)
        try:
            self.world.step()
        finally:
            self.world.command_hooks.remove(command)

    def evaluate(self) -> dict[str, bool]:
        """The task's flags; after a sensing failure (`FailureMode.sensing`) has fired, `success`
        is false whatever the task did (its own outcome kept as `task_done`) and
        `sensing_failure` is set."""
        flags = self.task.evaluate()
        if self.failure is not None and self.failure.sensing and self.failure.active:
            flags = {**flags, "task_done": flags["success"], "sensing_failure": True}
            flags["success"], flags["failed"] = False, True
        return flags

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
            self.world = None
