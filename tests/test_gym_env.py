"""The twin as a Gymnasium environment (`import dvrk_twin`): Gymnasium's own checker on every task,
the same episode as the episode loop for the same seed and commands, bad input refused."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dvrk_twin
from lab.episode import ExpertDriver, Frame, Hook, rollout
from scenarios import Scenario
from scenarios.base import TASKS
from twin.arm import CommandError
from twin.constants import OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE


def test_one_environment_per_task_is_registered() -> None:
    assert dvrk_twin.ENV_IDS == [dvrk_twin.env_id(task) for task in TASKS.names()]
    assert "dvrk_twin/RingOverPost-v0" in dvrk_twin.ENV_IDS
    assert all(ident in gym.registry for ident in dvrk_twin.ENV_IDS)


@pytest.mark.filterwarnings("ignore:.*(symmetric and normalized|Box observation space):UserWarning")
@pytest.mark.parametrize("task", TASKS.names())
def test_gymnasium_checks_every_task(task: str) -> None:
    env = gym.make(dvrk_twin.env_id(task)).unwrapped
    try:
        check_env(env, skip_render_check=False)
    finally:
        env.close()


class StateKeeper(Hook):
    """Each step's observation, as the loop saw it."""

    def __init__(self) -> None:
        self.seen: list[dict[str, np.ndarray]] = []

    def before(self, scenario: Scenario, frame: Frame) -> None:
        self.seen.append(frame.observation)


@pytest.mark.parametrize(
    ("failure", "seed", "success"), [("needle_drop", 3, False), (None, 0, True)]
)
def test_the_same_seed_and_commands_give_the_loops_episode(
    failure: str | None, seed: int, success: bool
) -> None:
    """The expert's commands through `env.step` against `rollout` (the loop `twin run`, the
    recordings and the studies run): every frame, the onset and the flags the same; the episode
    ends at the step limit, terminated on a success, truncated otherwise."""
    kept = StateKeeper()
    name = "needle_pickup" if failure is None else f"needle_pickup/{failure}"
    outcome = rollout(Scenario(name), seed, ExpertDriver(), hooks=[kept])
    env = gym.make(dvrk_twin.env_id("needle_pickup"), failure=failure)
    observation, info = env.reset(seed=seed)
    scenario = env.unwrapped.scenario  # type: ignore[attr-defined]
    frames, rewards, done = [observation], [], False
    while not done:
        observation, reward, terminated, truncated, info = env.step(scenario.expert_action())
        rewards.append(reward)
        done = terminated or truncated
        if not done:
            frames.append(observation)
    assert (terminated, truncated) == (success, not success) and info["is_success"] is success
    assert rewards == [0.0] * (len(rewards) - 1) + [float(success)]
    assert len(frames) == len(kept.seen) == scenario.task.max_steps
    for ours, theirs in zip(frames, kept.seen, strict=True):
        for key in (OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE):
            assert np.array_equal(ours[key], theirs[key]), key
    assert info["failure_onset"] == outcome.failure_onset and info["flags"] == outcome.flags
    assert (outcome.failure_onset is None) is (failure is None)
    assert info["grasp_events"] and info["grasp_events"][0][1] == "made"
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(scenario.expert_action())
    env.close()


def test_lerobot_gets_its_layout() -> None:
    env = gym.make(dvrk_twin.env_id("needle_pickup"), observation="lerobot")
    observation, _ = env.reset(seed=0)
    assert set(observation) == {"pixels", "agent_pos"}
    assert set(observation["pixels"]) == {"fixed", "wrist"}
    assert observation["pixels"]["wrist"].shape == (224, 224, 3)
    env.close()


def test_bad_input_is_refused_in_one_line_and_never_reaches_the_arm() -> None:
    env = gym.make(dvrk_twin.env_id("needle_pickup"))
    env.reset(seed=1)
    scenario = env.unwrapped.scenario  # type: ignore[attr-defined]
    before = scenario.state().copy()
    with pytest.raises(CommandError, match="expected 7 finite values"):
        env.step(np.full(7, np.nan))
    assert scenario.steps == 0 and np.array_equal(scenario.state(), before)
    env.close()
    with pytest.raises(ValueError, match="valid: nominal, blood_occlusion"):
        gym.make(dvrk_twin.env_id("needle_pickup"), failure="nope")
    with pytest.raises(ValueError, match="valid: dataset, lerobot"):
        gym.make(dvrk_twin.env_id("needle_pickup"), observation="pixels")
