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


def test_a_lerobot_policy_acts_as_lerobot_eval_feeds_it(diffusion: Path, tiny_encoder) -> None:  # type: ignore[no-untyped-def]
    """The twin's `LerobotDriver` gives the policy what lerobot-eval gives it from the Gymnasium
    environment (images in [0, 1] channels first, the state, the instruction), so the same seed
    gives the same action; and the same seed replays the same episode."""
    import gymnasium as gym
    import numpy as np
    import torch
    from lerobot.envs.utils import preprocess_observation

    import dvrk_twin  # noqa: F401  (registers the environments)
    from lab.driving import load_driving
    from lab.episode import Driver, Frame, Hook, rollout
    from scenarios import Scenario

    driving = load_driving("lerobot", "needle_pickup", tiny_encoder, diffusion)
    assert driving.key.startswith("lerobot-diffusion@") and driving.label == driving.key
    assert not driving.encoded and driving.folders == (diffusion,)

    env = gym.make("dvrk_twin/NeedlePickup-v0", observation="lerobot")
    observation, _ = env.reset(seed=3)
    batched = {k: np.asarray(v)[None] for k, v in observation.items() if k != "pixels"}
    batched["pixels"] = {k: np.asarray(v)[None] for k, v in observation["pixels"].items()}
    lerobot_batch = preprocess_observation(batched)
    lerobot_batch["task"] = [env.unwrapped.task_description]
    policy = driving.policy
    policy.reset()
    torch.manual_seed(3)
    expected = policy.postprocessor(policy.policy.select_action(policy.preprocessor(lerobot_batch)))
    env.close()

    class Actions(Hook):
        def reset(self, scenario: Scenario) -> None:
            self.actions: list[np.ndarray] = []

        def before(self, scenario: Scenario, frame: Frame) -> None:
            self.actions.append(np.array(frame.action))

    class FirstSteps(Driver):
        def reset(self, scenario: Scenario) -> None:
            driving.driver.reset(scenario)

        def command(self, scenario: Scenario, frame: Frame) -> np.ndarray:
            return driving.driver.command(scenario, frame)

        def limit(self, scenario: Scenario) -> int:
            return 12

    kept, scenario, driver = Actions(), Scenario("needle_pickup"), FirstSteps()
    try:
        rollout(scenario, 3, driver, hooks=[kept])
        first = kept.actions
        rollout(scenario, 3, driver, hooks=[kept])
    finally:
        scenario.close()
    np.testing.assert_allclose(first[0], expected.reshape(-1).numpy(), rtol=1e-5, atol=1e-6)
    assert len(first) == 12 and all(
        np.array_equal(a, b) for a, b in zip(first, kept.actions, strict=True)
    )


def test_a_lerobot_policy_drives_eval_calibrate_run_and_the_online_study(
    diffusion: Path,
    tiny_monitored: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """`--policy lerobot --policy-dir DIR` drives `twin eval policy`, `twin calibrate`, `twin run`
    and `twin study online`, its rollouts and thresholds under its own key, beside the expert's.

    A policy trained for two steps never succeeds, and the thresholds are calibrated on the
    deployed policy's successes: here every nominal episode counts as one (the task's own
    judgement is not what this test is about; `twin calibrate` refuses a policy that never
    succeeds in one line, as for any driver)."""
    from lab.cli import main
    from scenarios import Scenario

    shutil.copytree(tiny_monitored, tmp_path, dirs_exist_ok=True)
    monkeypatch.chdir(tmp_path)
    judged = Scenario.evaluate

    def nominal_succeeds(self: Scenario) -> dict[str, bool]:
        flags = judged(self)
        return flags if self.failure is not None else {**flags, "success": True, "failed": False}

    monkeypatch.setattr(Scenario, "evaluate", nominal_succeeds)
    lerobot = ("--policy", "lerobot", "--policy-dir", str(diffusion), "--encoder", "dinov2_tiny")
    task = ("--task", "needle_pickup", *lerobot, "--workers", "1")

    assert main(["eval", "policy", *task, "--episodes", "1", "--out", "eval"]) == 0
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["policy"] == "lerobot" and metrics["driver"].startswith("lerobot-diffusion@")
    key = metrics["driver"]

    assert main(["calibrate", *task, "--alpha", "0.5", "--episodes", "1"]) == 0
    (thresholds,) = (tmp_path / "artifacts" / "monitor").rglob(f"thresholds_{key}.json")
    assert json.loads(thresholds.read_text())["rollouts"].startswith(f"{key}_monitor@")
    assert (thresholds.parent / "thresholds_expert.json").exists()  # the expert's kept apart

    run = ("--scenario", "needle_drop", "--intervene", "pause", "--seed", "2", "--out", "run")
    assert main(["run", *run, *lerobot, "--threshold", "episode", "--json"]) == 0
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["policy"] == "lerobot" and config["policy_dir"] == str(diffusion)
    assert config["artifacts"]["driver"] == key
    assert config["artifacts"]["thresholds"] == str(thresholds.relative_to(tmp_path))

    study = ("study", "online", *task, "--modes", "needle_drop", "--per-mode", "1")
    study += ("--nominal", "1", "--intervene", "pause", "--videos", "0")
    assert main([*study, "--threshold", "episode"]) == 0
    (table,) = (tmp_path / "runs" / "study_online").rglob("modes_needle_drop/table.md")
    assert f"/{key}_monitor@" in str(table) and f"policy: {key}" in table.read_text()
    (rollouts,) = (tmp_path / "runs" / "study").glob(f"needle_pickup/*/{key}_monitor@*")
    assert list(rollouts.rglob("needle_pickup__needle_drop/*.npz"))
    capsys.readouterr()

    bad = tmp_path / "bad"
    shutil.copytree(diffusion, bad)
    config = json.loads((bad / "config.json").read_text())
    config["input_features"]["observation.images.top"] = config["input_features"].pop(
        "observation.images.wrist"
    )
    (bad / "config.json").write_text(json.dumps(config))
    refusals = {
        str(bad): "takes observation.images.top (3, 224, 224), which the twin does not give",
        str(tmp_path / "eval"): "is not a lerobot policy folder (no config.json and",
    }
    for folder, reason in refusals.items():
        given = ["calibrate", "--task", "needle_pickup", "--policy", "lerobot"]
        assert main([*given, "--policy-dir", folder, "--encoder", "dinov2_tiny"]) == 1
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line.startswith("twin: error: ") and reason in line, line
