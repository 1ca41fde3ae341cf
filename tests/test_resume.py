"""A training killed midway goes on from its resume point to the weights, losses and loss log an
uninterrupted training gives; a resume point of other settings is set aside, a damaged one
refused; `twin train policy` killed and run again keeps its resume point until the policy is
saved."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import synthetic_episodes

from lab.stored import StoredFileError
from lab.train import resume as resuming
from lab.train.policy import train_policy_run
from lab.train.resume import RESUME, ResumeFile
from monitor.rnd import RNDConfig
from monitor.train import MonitorTrainConfig, train_monitor
from monitor.vae import VAEConfig
from monitor.world_model import WorldModelConfig
from policy.dino_act import TINY, load_policy
from policy.train import Demonstrations, TrainConfig, run_training
from twin.encoder import Encoder

KEY = {"training": "the test's"}


class Killed(Exception):
    """Stands for the Ctrl-C or SIGTERM that stops a training."""


def killed_at(call: int):  # type: ignore[no-untyped-def]
    """An `on_step` that stops the training before its `call`-th step (counting from 1)."""
    calls = []

    def on_step() -> None:
        calls.append(None)
        if len(calls) == call:
            raise Killed

    return on_step


def policy_demos() -> Demonstrations:
    rng = np.random.default_rng(0)
    n = 40
    return Demonstrations(
        fixed=rng.normal(size=(n, 16, 16, 32)).astype(np.float32),
        wrist=rng.normal(size=(n, 16, 16, 32)).astype(np.float32),
        states=rng.normal(size=(n, 7)).astype(np.float32),
        actions=rng.normal(size=(n, 7)).astype(np.float32),
        episodes=np.repeat(np.arange(4), 10),
    )


def test_a_policy_training_killed_midway_goes_on_to_the_same_weights(tmp_path: Path) -> None:
    demos = policy_demos()
    config = TrainConfig(steps=12, batch_size=4, state_noise=0.1)  # noise: torch's generator too
    whole = run_training(demos, TINY, config, tmp_path / "whole.jsonl")
    log, path = tmp_path / "parts.jsonl", tmp_path / RESUME
    with pytest.raises(Killed):
        run_training(demos, TINY, config, log, killed_at(8), resume=ResumeFile(path, KEY, 0.0))
    assert len(log.read_text().splitlines()) == 7 and path.exists()
    resume = ResumeFile(path, KEY)
    assert resume.resuming
    parts = run_training(demos, TINY, config, log, resume=resume)
    assert parts.losses == whole.losses
    assert log.read_text() == (tmp_path / "whole.jsonl").read_text()
    expected = whole.policy.state_dict()
    for name, value in parts.policy.state_dict().items():
        assert torch.equal(value, expected[name]), name


def test_a_monitor_training_killed_in_its_world_model_goes_on_to_the_same_models(
    tmp_path: Path,
) -> None:
    shape = (4, 4, 2)
    wm = WorldModelConfig(latent_shape=shape, history=2, horizon=2, hidden=16, depth=1, heads=2)
    train = MonitorTrainConfig(
        vae_steps=6, world_model_steps=8, logpzo_steps=4, rnd_steps=4, batch_size=8
    )
    sizes = (VAEConfig(feature_dim=16, latent_dim=2, hidden_dim=32), wm)
    args = (synthetic_episodes(episodes=3, length=12), "test-encoder@000", *sizes)
    rnd = RNDConfig(latent_shape=shape, hidden=32, output=8)

    def trained(log: Path, on_step=None, resume=None):  # type: ignore[no-untyped-def]
        return train_monitor(*args, rnd, train, log, on_step, resume=resume)

    whole, whole_curves = trained(tmp_path / "whole.jsonl")
    log, path = tmp_path / "parts.jsonl", tmp_path / RESUME
    with pytest.raises(Killed):  # the two VAEs' 12 steps done, 3 of the world model's
        trained(log, killed_at(16), ResumeFile(path, KEY, 0.0))
    models, curves = trained(log, resume=ResumeFile(path, KEY))
    assert curves == whole_curves
    assert log.read_text() == (tmp_path / "whole.jsonl").read_text()
    pairs = [(models.world_model, whole.world_model), (models.logpzo, whole.logpzo)]
    pairs += [(models.vaes[v], whole.vaes[v]) for v in whole.vaes]
    pairs += [(models.rnd[v], whole.rnd[v]) for v in whole.rnd]
    for module, expected in pairs:
        for name, value in module.state_dict().items():
            assert torch.equal(value, expected.state_dict()[name]), name


def test_a_resume_point_of_other_settings_is_set_aside_and_a_damaged_one_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    demos, path = policy_demos(), tmp_path / RESUME
    config = TrainConfig(steps=4, batch_size=4, state_noise=0.0)
    with pytest.raises(Killed):
        run_training(demos, TINY, config, None, killed_at(3), resume=ResumeFile(path, KEY, 0.0))
    other = ResumeFile(path, {"training": "another"})
    assert not other.resuming
    assert capsys.readouterr().out.strip() == (
        f"{path} is the resume point of another training (it differs in training): training "
        "from the first step"
    )
    path.write_bytes(b"not a resume point")
    with pytest.raises(StoredFileError, match=f"{RESUME} cannot be read .*delete .* first step"):
        ResumeFile(path, KEY)


def test_a_killed_policy_training_run_again_ends_as_one_run_whole(
    tmp_path: Path, one_demo: Path, tiny_encoder: Encoder, monkeypatch: pytest.MonkeyPatch
) -> None:
    def train(out: Path, on_step=None) -> Path:  # type: ignore[no-untyped-def]
        return train_policy_run(
            "needle_pickup",
            demos=one_demo,
            episodes=1,
            out=out,
            encoder=tiny_encoder,
            size=TINY,
            config=TrainConfig(steps=6, batch_size=4),
            members=1,
            on_step=on_step,
        )

    monkeypatch.setattr(resuming, "EVERY_S", 0.0)
    whole = load_policy(train(tmp_path / "whole"), tiny_encoder.identity).policy.state_dict()
    with pytest.raises(Killed):
        train(tmp_path / "parts", killed_at(4))
    assert (tmp_path / "parts" / RESUME).exists()
    parts = train(tmp_path / "parts")
    assert not (parts / RESUME).exists()  # the policy saved: no longer needed
    for name, value in load_policy(parts, tiny_encoder.identity).policy.state_dict().items():
        assert torch.equal(value, whole[name]), name
