"""`twin demo` recordings: LeRobotDataset v3 that lerobot reloads, appends, failure fields,
interruption safety."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import run_twin
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lab.data.datasets import ensure_demos
from lab.data.recording import SIDECAR, features, record
from lab.episode import ExpertDriver
from twin.constants import ACTION, OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE


def load(root: Path) -> LeRobotDataset:
    meta = json.loads((root / SIDECAR).read_text())
    return LeRobotDataset(meta["repo_id"], root=root)


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("demos") / "needle"
    result = record("needle_pickup", root, 2, seed=0)
    assert (result.kept, result.attempted, result.total_episodes) == (2, 2, 2)
    return root


def test_dataset_reloads_with_the_declared_features(demos: Path) -> None:
    dataset = load(demos)
    assert dataset.num_episodes == 2
    assert dataset.fps == 10
    for name, spec in features().items():
        assert dataset.features[name]["dtype"] == spec["dtype"]
        assert tuple(dataset.features[name]["shape"]) == tuple(spec["shape"])
    frame = dataset[3]
    assert frame[OBS_IMAGE_FIXED].shape == (3, 224, 224)
    assert frame[OBS_IMAGE_WRIST].shape == (3, 224, 224)
    assert frame[OBS_STATE].shape == (7,) and frame[ACTION].shape == (7,)
    assert frame["task"] == "Pick up the needle from the tissue pad and lift it."
    assert int(frame["failure_onset"]) == -1 and int(frame["success"]) == 1
    assert sorted({int(s) for s in dataset.hf_dataset["seed"]}) == [0, 1]


def test_recording_again_appends_new_seeds(demos: Path) -> None:
    result = record("needle_pickup", demos, 1)
    assert result.total_episodes == 3
    assert json.loads((demos / SIDECAR).read_text())["seeds"] == [0, 1, 2]
    assert load(demos).num_episodes == 3


def test_recording_with_two_processes_writes_the_same_episodes(demos: Path, tmp_path: Path) -> None:
    result = record("needle_pickup", tmp_path / "parallel", 2, seed=0, workers=2)
    assert (result.kept, result.attempted) == (2, 2)
    parallel, serial = load(tmp_path / "parallel"), load(demos)
    n = parallel.num_frames
    columns = [OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE, ACTION, "seed"]
    got = parallel.hf_dataset.select_columns(columns).with_format("numpy")[:]
    want = serial.hf_dataset.select(range(n)).select_columns(columns).with_format("numpy")[:]
    for column in columns:
        np.testing.assert_array_equal(np.stack(got[column]), np.stack(want[column]))


def test_another_task_cannot_be_appended(demos: Path) -> None:
    with pytest.raises(ValueError, match="cannot append"):
        record("ring_over_post", demos, 1)


def test_failed_rollouts_are_recorded_with_their_onset(tmp_path: Path) -> None:
    root = tmp_path / "drops"
    record("needle_drop", root, 1, seed=0)
    dataset = load(root)
    onset = np.asarray(dataset.hf_dataset["failure_onset"]).ravel()
    active = np.asarray(dataset.hf_dataset["failure_active"]).ravel()
    assert onset[0] >= 21 and np.all(onset == onset[0])
    np.testing.assert_array_equal(active, np.arange(len(active)) >= onset[0])
    assert np.all(np.asarray(dataset.hf_dataset["success"]) == 0)


def test_an_interrupted_recording_keeps_the_finished_episodes(tmp_path: Path) -> None:
    root = tmp_path / "interrupted"
    calls = {"n": 0}

    class InterruptingExpert(ExpertDriver):
        def command(self, scenario, frame):  # type: ignore[no-untyped-def]
            calls["n"] += 1
            if calls["n"] > 60 + 10:  # first episode (60 steps) done, second in progress
                raise KeyboardInterrupt
            return scenario.expert_action()

    with pytest.raises(KeyboardInterrupt):
        record("needle_pickup", root, 3, seed=0, driver=InterruptingExpert())
    dataset = load(root)
    assert dataset.num_episodes == 1
    assert json.loads((root / SIDECAR).read_text())["seeds"] == [0]


def test_an_interrupt_inside_lerobots_save_keeps_the_finished_episodes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "interrupted_in_save"
    save = LeRobotDataset.save_episode
    calls = {"n": 0}

    def interrupted_save(self: LeRobotDataset, *args: object, **kwargs: object) -> None:
        calls["n"] += 1
        if calls["n"] == 2:  # lerobot has begun taking the buffer apart when the signal comes
            self.writer.episode_buffer.pop("size")
            raise KeyboardInterrupt
        save(self, *args, **kwargs)

    monkeypatch.setattr(LeRobotDataset, "save_episode", interrupted_save)
    with pytest.raises(KeyboardInterrupt):
        record("needle_pickup", root, 3, seed=0)
    monkeypatch.undo()
    assert load(root).num_episodes == 1
    assert json.loads((root / SIDECAR).read_text())["seeds"] == [0]


def test_demo_cli_refuses_bad_names_in_one_line(tmp_path: Path) -> None:
    for args, message in [
        (["--task", "suturing"], "valid: needle_pickup, ring_over_post"),
        (["--scenario", "insecure_grasp"], "ambiguous"),
        (["--task", "needle_pickup", "--scenario", "ring_drop"], "exactly one of"),
    ]:
        result = run_twin("demo", *args, "--out", str(tmp_path / "x"))
        assert result.returncode != 0
        assert message in result.stderr and "Traceback" not in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("key", "message"),
    [
        ("arm_command", "streamed actions with servo_jp"),  # before interpolate_jp
        ("scene_revision", "scene revision 1 .an older contact model.*at revision 3"),
    ],
)
def test_a_recording_made_by_an_earlier_twin_is_refused(
    demos: Path, tmp_path: Path, key: str, message: str
) -> None:
    old = tmp_path / "old"
    shutil.copytree(demos, old)
    meta = json.loads((old / SIDECAR).read_text())
    del meta[key]  # as every recording made before it was
    (old / SIDECAR).write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=message):
        record("needle_pickup", old, 1)
    with pytest.raises(ValueError, match=message):
        ensure_demos("needle_pickup", old, 1)  # the build: refused before it encodes anything
