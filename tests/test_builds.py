"""`twin run`'s first build: with both missing, the policy and the monitor train side by side
(the monitor in a second process) from the task's demonstrations (the policy's recorded with the
task's executed-action noise where it has one)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import pytest

from lab.data.recording import recorded_action_noise, recording_meta
from lab.paths import monitor_demos, policy_demos
from lab.pool import ThreadsWhenDone, submit
from lab.train.build import BuildSizes, build_models
from monitor.train import MonitorTrainConfig
from monitor.world_model import WorldModelConfig
from policy.dino_act import TINY
from policy.train import TrainConfig
from twin.encoder import Encoder

TINY_BUILD = BuildSizes(
    policy=TINY,
    policy_train=TrainConfig(steps=3, batch_size=4),
    monitor_train=MonitorTrainConfig(3, 3, 3, 3, batch_size=4),
    world_model=WorldModelConfig(hidden=16, depth=1, heads=2),
    policy_members=2,
)


def test_policy_and_monitor_train_side_by_side(
    one_demo: Path, tiny_encoder: Encoder, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("lab.defaults.POLICY_ACTION_NOISE", {"needle_pickup": 0.002})
    shutil.copytree(one_demo, monitor_demos("needle_pickup"))
    grown: list[int] = []  # the thread counts each side takes once its partner is done

    class Recorded(ThreadsWhenDone):
        def __init__(self, partner_done: Any, threads: int) -> None:
            grown.append(threads)
            super().__init__(partner_done, threads)

    def recorded_submit(pool: Any, task: Any, item: Any) -> Any:
        grown.append(item[-1])  # the monitor worker's count travels in its job
        return submit(pool, task, item)

    monkeypatch.setattr("lab.train.build.ThreadsWhenDone", Recorded)
    monkeypatch.setattr("lab.train.build.submit", recorded_submit)
    built = build_models("needle_pickup", tiny_encoder, True, 1, TINY_BUILD)
    assert grown == [os.cpu_count(), os.cpu_count()]  # all the cores, the partner's too
    dart = policy_demos("needle_pickup")
    assert dart != monitor_demos("needle_pickup") and "2mm" in dart.name
    assert recorded_action_noise(recording_meta(dart)) == 0.002
    members = json.loads((built.policy_dir / "twin_ensemble.json").read_text())["members"]
    assert members == ["seed_0", "seed_1"]  # two trainings, one policy
    policy = json.loads((built.policy_dir / "seed_1" / "twin_policy.json").read_text())
    assert policy["train"]["seed"] == 1
    assert policy["demonstrations"] == str(dart)
    assert policy["demonstrations_action_noise"] == 0.002
    monitor = json.loads((built.monitor_dir / "monitor.json").read_text())
    assert monitor["demonstrations"] == str(monitor_demos("needle_pickup"))  # clean
    assert policy["encoder"] == monitor["encoder"] == tiny_encoder.identity
    assert monitor["train"]["vae_steps"] == 3
    assert "world model" in (built.monitor_dir / "progress.log").read_text()
    assert not list(built.monitor_dir.glob("thresholds_*.json"))  # calibrated by build_missing


def test_a_training_takes_the_cores_its_partner_freed() -> None:
    import threading

    import torch

    from twin.device import torch_threads

    partner_done = threading.Event()
    before = torch.get_num_threads()
    with torch_threads(1):
        grow = ThreadsWhenDone(partner_done, 2)
        grow()
        assert torch.get_num_threads() == 1 and not grow.switched
        partner_done.set()
        grow()
        assert torch.get_num_threads() == 2 and grow.switched
    assert torch.get_num_threads() == before
