"""lerobot's own tooling on the twin, offline and at tiny size: `lerobot-train` trains a Diffusion
Policy (random-init backbone, two steps) on a `twin demo` recording as it is, and `lerobot-eval`
evaluates it on the twin through the env plug-in (`--env.type=dvrk_twin`, found by lerobot's
third-party discovery)."""

from __future__ import annotations

import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
OFFLINE = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}


def _run(*command: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        command, capture_output=True, text=True, timeout=900, cwd=cwd, env=OFFLINE
    )
    assert done.returncode == 0, (done.stdout[-2000:], done.stderr[-4000:])
    return done


@pytest.fixture(scope="module")
def diffusion(tmp_path_factory: pytest.TempPathFactory, one_demo: Path) -> Path:
    """A lerobot Diffusion Policy folder trained by `lerobot-train` on the recording."""
    work = tmp_path_factory.mktemp("lerobot")
    shutil.copytree(one_demo, work / "needle")
    _run(
        str(BIN / "lerobot-train"),
        "--dataset.repo_id=dvrk_twin/needle", f"--dataset.root={work / 'needle'}",
        "--policy.type=diffusion", "--policy.pretrained_backbone_weights=null",
        "--policy.horizon=16", "--policy.num_inference_steps=2",
        "--policy.device=cpu", "--policy.push_to_hub=false", "--steps=2", "--batch_size=2",
        "--num_workers=0", "--save_freq=2", "--log_freq=1",
        "--wandb.enable=false", f"--output_dir={work / 'train'}",
        cwd=work,
    )  # fmt: skip
    return work / "train" / "checkpoints" / "last" / "pretrained_model"


def test_lerobot_train_takes_a_twin_recording_as_it_is(diffusion: Path) -> None:
    config = json.loads((diffusion / "config.json").read_text())
    assert set(config["input_features"]) == {
        "observation.images.fixed",
        "observation.images.wrist",
        "observation.state",
    }
    assert config["input_features"]["observation.images.wrist"]["shape"] == [3, 224, 224]
    assert config["output_features"]["action"]["shape"] == [7]  # not the executed action
    assert config["type"] == "diffusion"


def test_lerobot_eval_runs_a_lerobot_policy_on_the_twin(diffusion: Path, tmp_path: Path) -> None:
    assert importlib.metadata.version("lerobot_env_dvrk_twin")  # installed by make setup
    _run(
        str(BIN / "lerobot-eval"),
        f"--policy.path={diffusion}", "--policy.device=cpu",
        "--env.type=dvrk_twin", "--env.task=needle_pickup", "--env.failure=needle_drop",
        "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={tmp_path / 'eval'}",
        cwd=tmp_path,
    )  # fmt: skip
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1 and info["per_group"].keys() == {"dvrk_twin"}
    (task,) = info["per_task"]
    assert len(task["metrics"]["successes"]) == 1  # two training steps and a drop: no success
    assert task["metrics"]["successes"] == [False] and task["metrics"]["max_rewards"] == [0.0]
    assert list((tmp_path / "eval" / "videos").rglob("*.mp4"))
