"""DINOv2-ACT at tiny size: feature cache, backbone swap, training, checkpoints, CLI."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import (
    GOLDEN,
    RECORD_GOLDEN,
    pretend_native_bf16,
    run_twin,
    same_machine,
    this_machine,
)

from lab.data.datasets import load_demonstrations, open_dataset
from lab.data.features import encode_dataset
from lab.defaults import STATE_NOISE, with_task_defaults
from lab.evaluate import EvalSpec, eval_policy_run, paired_success
from lab.paths import feature_cache_dir
from lab.train.policy import train_policy_run
from policy.dino_act import (
    TINY,
    CheckpointError,
    DinoACTPolicy,
    FeatureMapPassThrough,
    PolicyEnsemble,
    PolicySize,
    ensemble_members,
    load_policies,
    load_policy,
    new_policy,
    save_policy,
)
from policy.train import Demonstrations, TrainConfig, TrainResult, run_training, stats_of
from twin.encoder import Encoder


@pytest.fixture(scope="module")
def demos(one_demo: Path, tiny_encoder: Encoder) -> Demonstrations:
    return load_demonstrations(one_demo, tiny_encoder)


def test_cached_features_equal_features_computed_afresh(
    one_demo: Path, tiny_encoder: Encoder
) -> None:
    dataset = open_dataset(one_demo)
    cache = encode_dataset(dataset, tiny_encoder)
    assert cache.root == feature_cache_dir(one_demo, tiny_encoder.identity)
    assert cache.views["wrist"].shape == (60, 16, 16, 32)
    for index in (0, 33, 59):
        frame = dataset[index]
        fresh = tiny_encoder(
            torch.stack([frame["observation.images.fixed"], frame["observation.images.wrist"]])
        )
        cached = torch.from_numpy(
            np.stack([cache.views["fixed"][index], cache.views["wrist"][index]]).astype(np.float32)
        )
        torch.testing.assert_close(cached, fresh, atol=2e-3, rtol=2e-3)  # float16 storage
    again = encode_dataset(dataset, tiny_encoder)  # reuses the cache
    assert again.root == cache.root


def test_appended_episodes_are_encoded_alone(
    one_demo: Path, tiny_encoder: Encoder, tmp_path: Path
) -> None:
    from lab.data.recording import record

    root = tmp_path / "grown"
    shutil.copytree(one_demo, root)
    before = encode_dataset(open_dataset(root), tiny_encoder).views["wrist"][:].copy()
    record("needle_pickup", root, 1)
    encoded: list[int] = []
    hook = tiny_encoder.register_forward_hook(lambda _m, args, _o: encoded.append(len(args[0])))
    try:
        dataset = open_dataset(root)
        grown = encode_dataset(dataset, tiny_encoder)
    finally:
        hook.remove()
    assert sum(encoded) == 2 * 60  # both views of the new episode only
    assert grown.views["wrist"].shape[0] == 120
    np.testing.assert_array_equal(grown.views["wrist"][:60], before)
    frame = dataset[90]
    fresh = tiny_encoder(frame["observation.images.wrist"][None])[0]
    cached = torch.from_numpy(grown.views["wrist"][90].astype(np.float32))
    torch.testing.assert_close(cached, fresh, atol=2e-3, rtol=2e-3)


@pytest.mark.parametrize("native", [True, False])
def test_training_autocasts_to_bf16_only_where_the_cpu_computes_it_natively(
    monkeypatch: pytest.MonkeyPatch, native: bool
) -> None:
    pretend_native_bf16(monkeypatch, native)
    assert TrainConfig().bf16 is native
    assert TrainConfig(bf16=not native).bf16 is not native


def test_chunks_pad_past_the_episode_end(demos: Demonstrations) -> None:
    actions, pad = demos.chunk(np.array([0, 58]), 4)
    assert actions.shape == (2, 4, 7)
    assert not pad[0].any() and pad[1].tolist() == [False, False, True, True]
    np.testing.assert_array_equal(actions[1, 2], demos.actions[59])


def test_backbone_swap_gives_actions_of_the_right_shape(demos: Demonstrations) -> None:
    policy, pre, post = new_policy(32, (16, 16), TINY, stats_of(demos))
    assert isinstance(policy, DinoACTPolicy)
    assert isinstance(policy.model.backbone, FeatureMapPassThrough)
    assert policy.model.encoder_img_feat_input_proj.in_channels == 32  # 2x2 blocks averaged
    batch = pre(
        {k: v for k, v in demos.batch(np.array([3]), TINY.chunk_size).items() if "action" not in k}
    )
    chunk = policy.predict_action_chunk(batch)
    assert chunk.shape == (1, TINY.chunk_size, 7)
    action = post(policy.select_action(batch))
    assert action.shape == (1, 7) and torch.isfinite(action).all()


@pytest.mark.parametrize(
    ("pool", "merge", "channels"), [(1, "stack", 32), (2, "stack", 128), (2, "mean", 32)]
)
def test_token_pool_sets_the_number_of_image_tokens(pool: int, merge: str, channels: int) -> None:
    features = torch.zeros(1, 32, 16, 16)
    backbone = FeatureMapPassThrough(pool, merge)
    assert backbone(features)["feature_map"].shape == (1, channels, 16 // pool, 16 // pool)
    assert backbone.channels(32) == channels


def test_stacked_tokens_tell_the_patches_of_a_block_apart() -> None:
    """The same patch content in two patches of one 2x2 block: averaging gives the same token,
    stacking does not, and keeps the content intact."""
    first, second = torch.zeros(1, 8, 16, 16), torch.zeros(1, 8, 16, 16)
    first[0, :, 0, 0] = second[0, :, 0, 1] = torch.arange(1.0, 9.0)
    mean, stack = FeatureMapPassThrough(2, "mean"), FeatureMapPassThrough(2, "stack")
    torch.testing.assert_close(mean(first)["feature_map"], mean(second)["feature_map"])
    a, b = stack(first)["feature_map"], stack(second)["feature_map"]
    assert not torch.equal(a, b)
    assert sorted(a[0, :, 0, 0].tolist()) == sorted(b[0, :, 0, 0].tolist())


def test_an_unknown_token_merge_lists_the_valid_ones() -> None:
    with pytest.raises(ValueError, match="valid: stack, mean"):
        PolicySize(token_merge="max")


def test_training_steps_reduce_the_loss(demos: Demonstrations) -> None:
    size = PolicySize(**{**TINY.__dict__, "dropout": 0.0})
    result = run_training(demos, size, TrainConfig(steps=30, batch_size=8, lr=1e-3, state_noise=0))
    assert len(result.losses) == 30
    assert np.mean(result.losses[-5:]) < np.mean(result.losses[:5])


def test_state_noise_trains_deterministically_and_must_not_be_negative(
    demos: Demonstrations,
) -> None:
    config = TrainConfig(steps=30, batch_size=8, lr=1e-3, state_noise=0.5)
    first, again = (run_training(demos, TINY, config).losses for _ in range(2))
    assert first == again
    assert np.mean(first[-5:]) < np.mean(first[:5])
    plain_config = TrainConfig(steps=30, batch_size=8, lr=1e-3, state_noise=0.0)
    plain = run_training(demos, TINY, plain_config).losses
    assert plain[0] != first[0]  # the noise changes training from the first step on
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="state_noise >= 0"):
            TrainConfig(state_noise=bad)
    with pytest.raises(ValueError, match="state_noise is None"):
        run_training(demos, TINY, TrainConfig(steps=1))


def test_each_task_gets_its_default_state_noise_unless_one_is_given() -> None:
    unset = TrainConfig(steps=1)
    assert with_task_defaults("needle_pickup", unset).state_noise == STATE_NOISE["needle_pickup"]
    assert with_task_defaults("ring_over_post", unset).state_noise == STATE_NOISE["ring_over_post"]
    assert with_task_defaults("a_task_not_listed", unset).state_noise == 0.0
    given = TrainConfig(steps=1, state_noise=0.25)
    assert with_task_defaults("needle_pickup", given) == given


def train_and_save(
    folder: Path, demos: Demonstrations, identity: str, seed: int = 0
) -> TrainResult:
    """Two tiny training steps, saved as a checkpoint made with encoder `identity`."""
    config = TrainConfig(steps=2, batch_size=4, state_noise=0, seed=seed)
    result = run_training(demos, TINY, config)
    meta = {"encoder": identity}
    save_policy(folder, result.policy, result.preprocessor, result.postprocessor, meta)
    return result


def test_a_checkpoint_round_trips(
    tmp_path: Path, demos: Demonstrations, tiny_encoder: Encoder
) -> None:
    result = train_and_save(tmp_path, demos, tiny_encoder.identity)
    before = set(Path(tempfile.gettempdir()).glob("*.json"))
    loaded = load_policy(tmp_path, tiny_encoder.identity)
    left = set(Path(tempfile.gettempdir()).glob("*.json")) - before
    assert not [f for f in left if "n_obs_steps" in f.read_text()]  # lerobot's config copy
    fixed = torch.from_numpy(np.asarray(demos.fixed[5], dtype=np.float32))
    wrist = torch.from_numpy(np.asarray(demos.wrist[5], dtype=np.float32))
    result.policy.reset()
    loaded.reset()
    batch = result.preprocessor(
        {
            "observation.images.fixed": fixed.permute(2, 0, 1),
            "observation.images.wrist": wrist.permute(2, 0, 1),
            "observation.state": torch.as_tensor(demos.states[5], dtype=torch.float32),
        }
    )
    expected = result.postprocessor(result.policy.select_action(batch)).squeeze(0).numpy()
    np.testing.assert_allclose(
        loaded.select_action(fixed, wrist, demos.states[5]), expected, atol=1e-5
    )


def test_mismatched_or_corrupt_checkpoints_are_refused(
    tmp_path: Path, demos: Demonstrations, tiny_encoder: Encoder
) -> None:
    train_and_save(tmp_path, demos, tiny_encoder.identity)
    with pytest.raises(ValueError, match="made with encoder dinov2_tiny.*now is dinov2_vits14"):
        load_policy(tmp_path, "dinov2_vits14[random-init]@000000000000")
    (tmp_path / "model.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="cannot load policy checkpoint"):
        load_policy(tmp_path, tiny_encoder.identity)
    with pytest.raises(CheckpointError, match="not a dvrk-twin policy checkpoint"):
        load_policy(tmp_path / "nothing", tiny_encoder.identity)


def test_an_ensemble_acts_with_the_mean_of_its_members_actions(
    tmp_path: Path, demos: Demonstrations, tiny_encoder: Encoder
) -> None:
    for seed in (0, 1):
        train_and_save(tmp_path / str(seed), demos, tiny_encoder.identity, seed=seed)
    members = [load_policy(tmp_path / str(seed), tiny_encoder.identity) for seed in (0, 1)]
    alone = [load_policy(tmp_path / str(seed), tiny_encoder.identity) for seed in (0, 1)]
    ensemble = PolicyEnsemble(members)
    for k in range(3):  # a few steps, so that temporal ensembling mixes several chunks
        fixed = torch.from_numpy(np.asarray(demos.fixed[k], dtype=np.float32))
        wrist = torch.from_numpy(np.asarray(demos.wrist[k], dtype=np.float32))
        each = [policy.select_action(fixed, wrist, demos.states[k]) for policy in alone]
        assert not np.allclose(each[0], each[1])  # two trainings, two policies
        np.testing.assert_allclose(
            ensemble.select_action(fixed, wrist, demos.states[k]), np.mean(each, axis=0)
        )
    members[1].set_execution(None, 5)
    with pytest.raises(CheckpointError, match="must share chunk size"):
        PolicyEnsemble(members)
    members[1].meta["task"] = "ring_over_post"
    with pytest.raises(CheckpointError, match="must share a task"):
        PolicyEnsemble(members)


def test_an_ensemble_trains_its_members_once_and_loads_as_one_policy(
    tmp_path: Path, one_demo: Path, tiny_encoder: Encoder
) -> None:
    def train(steps: int) -> Path:
        config = TrainConfig(steps=steps, batch_size=4)
        out = tmp_path / "policy"
        return train_policy_run(
            "needle_pickup",
            demos=one_demo,
            episodes=1,
            out=out,
            encoder=tiny_encoder,
            size=TINY,
            config=config,
            members=2,
        )

    folder = train(2)
    members = ensemble_members(folder)
    seeds = [json.loads((m / "twin_policy.json").read_text())["train"]["seed"] for m in members]
    assert seeds == [0, 1]
    weights = [(m / "model.safetensors").stat().st_mtime_ns for m in members]
    train(2)  # an interrupted build run again: the members already trained are kept
    assert [(m / "model.safetensors").stat().st_mtime_ns for m in members] == weights
    train(3)  # other settings: trained again
    assert all(len((m / "train_log.jsonl").read_text().splitlines()) == 3 for m in members)
    for member in members:  # each training's curve
        curve = list(csv.DictReader((member / "training.csv").open()))
        assert [int(row["step"]) for row in curve] == [0, 1, 2]
        assert {row["stage"] for row in curve} == {"policy"}
        assert (member / "training.png").stat().st_size > 0
    assert len(load_policies([folder], tiny_encoder.identity).members) == 2
    with pytest.raises(CheckpointError, match="holds an ensemble of policies"):
        load_policy(folder, tiny_encoder.identity)
    (folder / "twin_ensemble.json").write_text("{")
    with pytest.raises(CheckpointError, match="twin_ensemble.json is corrupt"):
        load_policies([folder], tiny_encoder.identity)


def test_a_training_goes_on_from_a_checkpoint(
    tmp_path: Path, one_demo: Path, tiny_encoder: Encoder
) -> None:
    def train(out: str, config: TrainConfig, **kwargs: object) -> Path:
        kwargs.setdefault("size", TINY)
        kwargs.setdefault("members", 1)  # one checkpoint, not the task's ensemble
        return train_policy_run(
            "needle_pickup",
            demos=one_demo,
            episodes=1,
            out=tmp_path / out,
            encoder=tiny_encoder,
            config=config,
            **kwargs,  # type: ignore[arg-type]
        )

    first = train("first", TrainConfig(steps=2, batch_size=4))
    assert json.loads((first / "twin_policy.json").read_text())["total_steps"] == 2
    # a vanishing learning rate: the continued training starts from, and so keeps, the weights
    again = train("again", TrainConfig(steps=1, batch_size=4, lr=1e-12), init=first)
    before = load_policy(first, tiny_encoder.identity).policy.state_dict()
    after = load_policy(again, tiny_encoder.identity).policy.state_dict()
    assert before.keys() == after.keys()
    for name, weight in before.items():
        torch.testing.assert_close(after[name], weight, atol=1e-6, rtol=0)
    meta = json.loads((again / "twin_policy.json").read_text())
    assert meta["initialised_from"]["checkpoint"] == str(first)
    assert meta["initialised_from"]["steps"] == 2 and meta["total_steps"] == 3
    third = train("third", TrainConfig(steps=2, batch_size=4), init=again)
    assert json.loads((third / "twin_policy.json").read_text())["total_steps"] == 5
    fresh = load_policy(first, tiny_encoder.identity).policy.state_dict()
    moved = load_policy(third, tiny_encoder.identity).policy.state_dict()
    assert any(not torch.equal(moved[name], fresh[name]) for name in fresh)
    with pytest.raises(ValueError, match="keeps its checkpoint's size"):
        train("other", TrainConfig(steps=1), init=first, size=PolicySize(dim_model=32))
    with pytest.raises(ValueError, match="is one policy, not 2"):
        train("two", TrainConfig(steps=1), init=first, members=2)
    with pytest.raises(ValueError, match="is the checkpoint to go on from"):
        train("first", TrainConfig(steps=1), init=first)


def test_evaluation_in_two_processes_equals_evaluation_in_one(
    tmp_path: Path, demos: Demonstrations, tiny_encoder: Encoder
) -> None:
    train_and_save(tmp_path / "policy", demos, tiny_encoder.identity)
    spec = EvalSpec("needle_pickup", (tmp_path / "policy",), tiny_encoder.spec)
    one = eval_policy_run(spec, 2, 0, tmp_path / "one", tiny_encoder, videos=2, workers=1)
    two = eval_policy_run(spec, 2, 0, tmp_path / "two", tiny_encoder, videos=2, workers=2)
    assert one["seeds"] == two["seeds"] == [100_000, 100_001]
    assert one["per_episode"] == two["per_episode"] and two["workers"] == 2
    for k in range(2):  # the same frames: the same rollouts
        video = f"episode_{k}.mp4"
        assert (tmp_path / "one" / video).read_bytes() == (tmp_path / "two" / video).read_bytes()


def test_train_and_eval_policy_from_the_command_line(tmp_path: Path, one_demo: Path) -> None:
    twin = run_twin

    common = ["--task", "needle_pickup", "--encoder", "dinov2_tiny"]
    trained = twin(
        "train",
        "policy",
        *common,
        "--demos",
        str(one_demo),
        "--episodes",
        "1",
        "--steps",
        "3",
        "--size",
        "tiny",
        "--members",
        "2",
        "--out",
        str(tmp_path / "policy"),
    )
    assert trained.returncode == 0, trained.stderr[-2000:]
    members = ensemble_members(tmp_path / "policy")
    assert [m.name for m in members] == ["seed_0", "seed_1"]
    meta = json.loads((members[1] / "twin_policy.json").read_text())
    assert meta["encoder"].startswith("dinov2_tiny[random-init]@") and meta["episodes"] == 1
    assert meta["train"]["state_noise"] == STATE_NOISE["needle_pickup"]  # the task's default
    assert meta["train"]["seed"] == 1
    assert len((members[1] / "train_log.jsonl").read_text().splitlines()) == 3
    evaluated = twin(
        "eval",
        "policy",
        *common,
        "--episodes",
        "1",
        "--policy-dir",
        str(tmp_path / "policy"),
        "--out",
        str(tmp_path / "eval"),
    )
    assert evaluated.returncode == 0, evaluated.stderr[-2000:]
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["episodes"] == 1 and metrics["seeds"][0] >= 100_000
    assert metrics["encoder"] == meta["encoder"]
    assert (tmp_path / "eval" / "episode_0.mp4").stat().st_size > 0
    video = hashlib.sha256((tmp_path / "eval" / "episode_0.mp4").read_bytes()).hexdigest()
    found = {"seeds": metrics["seeds"], "per_episode": metrics["per_episode"]}
    if os.environ.get(RECORD_GOLDEN) == "1":  # recording them again, on purpose (golden/README)
        recorded = {**found, "episode_0.mp4 sha256": video, "video_recorded_on": this_machine()}
        (GOLDEN / "eval.json").write_text(json.dumps(recorded, indent=2) + "\n")
    golden = json.loads((GOLDEN / "eval.json").read_text())
    assert found == {key: golden[key] for key in found}
    if same_machine(golden["video_recorded_on"]):  # the same frames: the same policy actions
        assert video == golden["episode_0.mp4 sha256"]
    refused = twin(
        "eval",
        "policy",
        "--task",
        "needle_pickup",
        "--policy-dir",
        str(tmp_path / "policy"),
        "--episodes",
        "1",
        "--out",
        str(tmp_path / "eval2"),
    )
    assert refused.returncode == 1 and "made with encoder" in refused.stderr.splitlines()[-1]


def test_paired_success_counts_the_discordant_seeds_and_their_sign_test() -> None:
    outcomes = [(True, True)] * 4 + [(False, True)] * 12 + [(True, False)] * 3 + [(False, False)]
    a = [{"seed": s, "success": x} for s, (x, _) in enumerate(outcomes)]
    b = [{"seed": s, "success": y} for s, (_, y) in reversed(list(enumerate(outcomes)))]
    paired = paired_success(a, b)
    assert (paired.seeds, paired.a, paired.b, paired.gained, paired.lost) == (20, 7, 16, 12, 3)
    # exact two-sided sign test: 2 * P(X <= 3), X ~ Binomial(15, 1/2)
    assert paired.p_value == pytest.approx(2 * (1 + 15 + 105 + 455) / 2**15, abs=1e-12)
    assert paired_success(a, a).p_value == 1.0
    with pytest.raises(ValueError, match="different seeds"):
        paired_success(a, b[1:])
