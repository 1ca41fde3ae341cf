"""The twin as a Gymnasium environment, one per task (`dvrk_twin/RingOverPost-v0`, ...; registered
by `import dvrk_twin`), for a policy that drives from outside: the observation is a recorded
frame (`lab.data.recording.features`), the action the 7-D joint target the episode loop streams
through `interpolate_jp`.

It steps through the one episode loop's parts (`lab.episode.EpisodeSteps`), so the same seed and
actions give the same episode as `twin run` and the recordings.

    env = gymnasium.make("dvrk_twin/RingOverPost-v0", failure="ring_drop")
    observation, info = env.reset(seed=3)
    observation, reward, terminated, truncated, info = env.step(env.action_space.sample())

An episode runs the task's step limit, as `twin run` does: the twin judges a task at its end (a
needle lifted at step 30 may still be dropped by a failure injected later). There it ends,
`terminated` with reward 1 where the task succeeded, `truncated` (time ran out) where it did
not; every other step's reward is 0. `info`: the
scenario, seed and step, the failure's onset (None: not fired or nominal), the grasp's events
(control step; made, released or slipped), the task's flags and `is_success`.
`observation="lerobot"` gives lerobot's gym layout instead (`pixels` with `fixed` and `wrist`,
`agent_pos`), which `lerobot-eval` reads.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lab.episode import EpisodeSteps, Frame
from scenarios import Scenario
from twin.constants import (
    CAMERA_NAMES,
    CONTROL_PERIOD,
    IMAGE_SIZE,
    JAW_LOWER,
    JAW_UPPER,
    JOINT_LOWER,
    JOINT_UPPER,
    OBS_IMAGE_FIXED,
    OBS_IMAGE_WRIST,
    OBS_STATE,
)
from twin.video import side_by_side

OBSERVATION_KINDS = ("dataset", "lerobot")


def env_id(task: str) -> str:
    """`ring_over_post` -> `dvrk_twin/RingOverPost-v0`."""
    return "dvrk_twin/" + "".join(part.capitalize() for part in task.split("_")) + "-v0"


class TwinEnv(gym.Env):
    """One task of the twin, with a failure mode injected or none (`failure=None` or
    `"nominal"`)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1.0 / CONTROL_PERIOD)}

    def __init__(
        self,
        task: str,
        failure: str | None = None,
        observation: str = "dataset",
        render_mode: str | None = "rgb_array",
    ) -> None:
        if observation not in OBSERVATION_KINDS:
            valid = ", ".join(OBSERVATION_KINDS)
            raise ValueError(f"unknown observation kind {observation!r}; valid: {valid}")
        name = task if failure in (None, "nominal") else f"{task}/{failure}"
        self.scenario = Scenario(name)
        self.task = str(self.scenario.name)  # lerobot-eval's task name
        self.task_description = self.scenario.task_cls.instruction  # a recording's `task`
        self._max_episode_steps = self.scenario.task_cls.max_steps  # lerobot-eval reads it
        self.steps = EpisodeSteps(self.scenario)
        self.observation_kind, self.render_mode = observation, render_mode
        image = spaces.Box(0, 255, (IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8)
        state = spaces.Box(-np.inf, np.inf, (7,), np.float32)
        if observation == "dataset":
            self.observation_space = spaces.Dict(
                {OBS_IMAGE_FIXED: image, OBS_IMAGE_WRIST: image, OBS_STATE: state}
            )
        else:
            pixels = spaces.Dict({view: image for view in CAMERA_NAMES})
            self.observation_space = spaces.Dict({"pixels": pixels, "agent_pos": state})
        low = np.append(JOINT_LOWER, JAW_LOWER).astype(np.float32)
        high = np.append(JOINT_UPPER, JAW_UPPER).astype(np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self._frame: Frame | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict, dict]:
        """A new episode for `seed` (None: one drawn from the environment's generator)."""
        super().reset(seed=seed)
        episode = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        self.steps.reset(episode)
        self._frame = self.steps.observe()
        return self._observation(), self._info(self.scenario.evaluate())

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        """Execute the 7-D joint target for one control period (0.1 s); a NaN, infinite or
        wrong-shaped one is refused (`CommandError`) before it reaches the arm; after the step
        limit, `reset` first."""
        if self._frame is None or self.scenario.steps >= self._max_episode_steps:
            raise RuntimeError("call reset() before step(): the episode is over or not begun")
        self.steps.execute(self._frame, np.asarray(action, dtype=np.float64))
        self.steps.finish(self._frame)
        flags = self.scenario.evaluate()
        over = self.scenario.steps >= self._max_episode_steps
        success = over and bool(flags["success"])
        self._frame = self.steps.observe()
        info = self._info(flags)
        return self._observation(), float(success), success, over and not success, info

    def render(self) -> np.ndarray:
        """Both views side by side, `(224, 448, 3)` uint8."""
        if self._frame is None:
            raise RuntimeError("call reset() before render()")
        observation = self._frame.observation
        return side_by_side(observation[f"observation.images.{v}"] for v in CAMERA_NAMES)

    def close(self) -> None:
        self.scenario.close()

    def _observation(self) -> dict:
        assert self._frame is not None
        seen = self._frame.observation
        if self.observation_kind == "dataset":
            return {key: seen[key] for key in (OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE)}
        pixels = {v: seen[f"observation.images.{v}"] for v in CAMERA_NAMES}
        return {"pixels": pixels, "agent_pos": seen[OBS_STATE]}

    def _info(self, flags: dict[str, bool]) -> dict:
        scenario = self.scenario
        events = [(e.step, e.kind) for e in scenario.task.grasp.events]
        return {
            "scenario": str(scenario.name),
            "seed": scenario.seed,
            "step": scenario.steps,
            "failure_onset": scenario.failure_onset,
            "grasp_events": events,
            "flags": flags,
            "is_success": bool(flags["success"]),
        }


def register_envs() -> list[str]:
    """Register one environment per task (`env_id`); returns their ids."""
    from scenarios.base import TASKS

    ids = []
    for task in TASKS.names():
        ident = env_id(task)
        if ident not in gym.registry:
            gym.register(ident, entry_point="lab.gym_env:TwinEnv", kwargs={"task": task})
        ids.append(ident)
    return ids
