"""Executed-action noise for demonstrations: the arm is moved by the seeded offset, the recording
keeps the expert's own targets and what the arm was sent, and the monitor learns from the latter."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import run_twin

from lab.data.datasets import executed_actions, open_dataset
from lab.data.recording import EXECUTED, SIDECAR, record
from scenarios.action_noise import ActionNoise
from scenarios.scenario import Scenario
from twin.constants import ACTION, OBS_STATE


def _executed(seed: int, noise: ActionNoise, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The executed actions `(steps, 7)` over the first `steps` of the expert's episode of
    `seed`, and the tool-tip offsets `(steps, 3)` (world frame) that moved them."""
    scenario = Scenario("needle_pickup/nominal")
    try:
        scenario.reset(seed)
        assert scenario.world is not None
        psm = scenario.world.psm
        episode = noise.episode(seed)
        executed, offsets = [], []
        for _ in range(steps):
            action = scenario.expert_action().astype(np.float32)
            moved = episode.executed(psm, action)
            tip = [(psm.world_from_rcm @ psm.kinematics.fk(a[:6]))[:3, 3] for a in (action, moved)]
            np.testing.assert_allclose(tip[1] - tip[0], episode.offset, atol=2e-5)
            assert moved[6] == action[6]
            executed.append(moved)
            offsets.append(episode.offset)
            scenario.step(moved)
        return np.stack(executed), np.stack(offsets)
    finally:
        scenario.close()


def test_the_tool_tip_is_moved_by_the_seeded_offset() -> None:
    noise = ActionNoise(0.002)
    executed, offsets = _executed(3, noise, 25)
    again, _ = _executed(3, noise, 25)
    other, _ = _executed(4, noise, 25)
    np.testing.assert_array_equal(executed, again)
    assert not np.allclose(executed, other)
    assert 0.0005 < np.abs(offsets).max() < 0.01  # mm-scale, correlated: not white jitter
    assert np.abs(np.diff(offsets, axis=0)).max() < 0.5 * np.abs(offsets).max()


def test_the_offset_process_has_the_stated_std_and_correlation() -> None:
    episode = ActionNoise(0.003, time_constant=0.5).episode(0)
    offsets = np.stack([episode.advance().copy() for _ in range(20_000)])[200:]
    assert np.std(offsets) == pytest.approx(0.003, rel=0.05)
    lag_one = np.corrcoef(offsets[:-1, 0], offsets[1:, 0])[0, 1]
    assert lag_one == pytest.approx(np.exp(-0.1 / 0.5), abs=0.02)


def test_a_noisy_recording_keeps_the_experts_targets_and_what_the_arm_was_sent(
    tmp_path: Path,
) -> None:
    record("needle_pickup", tmp_path / "clean", 1, seed=0)
    record("needle_pickup", tmp_path / "noisy", 1, seed=0, action_noise=0.002)
    meta = json.loads((tmp_path / "noisy" / SIDECAR).read_text())
    assert meta["action_noise"] == 0.002
    columns = [OBS_STATE, ACTION, EXECUTED]
    clean, noisy = (
        open_dataset(tmp_path / name).hf_dataset.select_columns(columns).with_format("numpy")[:]
        for name in ("clean", "noisy")
    )
    # the expert follows its own commanded path, so its targets are those of the clean episode,
    # while the arm, moved by the noise, was elsewhere
    np.testing.assert_array_equal(np.stack(noisy[ACTION]), np.stack(clean[ACTION]))
    tip_moved = np.abs(np.stack(noisy[OBS_STATE]) - np.stack(clean[OBS_STATE]))[:, :3].max()
    assert tip_moved > 1e-3
    # what the arm was sent: the moved targets with noise, the targets themselves without
    sent, _ = _executed(0, ActionNoise(0.002), len(noisy[ACTION]))
    np.testing.assert_array_equal(np.stack(noisy[EXECUTED]), sent)
    np.testing.assert_array_equal(np.stack(clean[EXECUTED]), np.stack(clean[ACTION]))
    with pytest.raises(ValueError, match="recorded with action noise 0.002 m"):
        record("needle_pickup", tmp_path / "noisy", 1)
    # the monitor learns the arm's dynamics from what it was sent, so the noisy set serves it
    result = run_twin(
        "train", "monitor", "--task", "needle_pickup", "--demos", str(tmp_path / "noisy"),
        "--episodes", "1", "--size", "tiny", "--out", str(tmp_path / "monitor"),
        "--encoder", "dinov2_tiny",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    trained = json.loads((tmp_path / "monitor" / "monitor.json").read_text())
    assert trained["action_noise"] == 0.002


def test_a_noisy_recording_without_what_the_arm_was_sent_is_refused(tmp_path: Path) -> None:
    (tmp_path / SIDECAR).write_text(json.dumps({"seeds": [0], "action_noise": 0.002}))
    before = SimpleNamespace(features={ACTION: {}}, root=tmp_path)  # recorded before EXECUTED
    with pytest.raises(ValueError, match="before the executed actions were kept"):
        executed_actions(before)


def test_the_noise_is_refused_when_negative(tmp_path: Path) -> None:
    result = run_twin(
        "demo", "--task", "needle_pickup", "--action-noise-mm", "-1", "--out", str(tmp_path)
    )
    assert result.returncode == 2 and "expected a finite number >= 0" in result.stderr
    with pytest.raises(ValueError, match="std must be"):
        ActionNoise(float("nan"))
