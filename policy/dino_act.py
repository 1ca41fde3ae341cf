"""DINOv2-ACT: lerobot's ACT with the shared encoder's patch tokens in place of its ResNet.

`DinoACTPolicy` subclasses `lerobot.policies.act.ACTPolicy`: the backbone becomes a pass-through
of precomputed patch features `(B, C, 16, 16)` per view, and the 1x1 input projection maps C (384
for DINOv2 ViT-S/14) to the model width. Everything else is lerobot's: the 2-D sine positions (one
encoder token per patch per view), the VAE training objective, action chunking and temporal
ensembling, the normalisation processors and the save format.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy, ACTTemporalEnsembler
from lerobot.policies.act.processor_act import make_act_pre_post_processors
from torch import nn

from twin.constants import ACTION, OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE
from twin.encoder import check_identity
from twin.errors import one_line

Processor = Callable[[Any], Any]
"""One of lerobot's processor pipelines: the preprocessor takes a batch dict and returns the
normalised batch, the postprocessor takes normalised actions `(B, 7)` and returns joint targets."""

TWIN_META = "twin_policy.json"
ENSEMBLE_META = "twin_ensemble.json"
"""In a policy folder that holds several trainings of one configuration (`PolicyEnsemble`): the
names of their subfolders, `{"members": [...]}`."""


@dataclass(frozen=True)
class PolicySize:
    """Model size of DINOv2-ACT (lerobot `ACTConfig` fields)."""

    chunk_size: int = 20
    """Actions predicted per inference (2 s at 10 Hz)."""
    dim_model: int = 256
    n_heads: int = 8
    dim_feedforward: int = 1024
    n_encoder_layers: int = 2
    n_decoder_layers: int = 1
    latent_dim: int = 32
    kl_weight: float = 10.0
    dropout: float = 0.0
    """lerobot's default is 0.1; without it a training step is cheaper, which buys more steps
    instead (the demonstrations are the regulariser; docs/results/policy.md)."""
    temporal_ensemble_coeff: float | None = 0.01
    """ACT's temporal ensembling (None: execute chunks open loop, `chunk_size` steps each)."""
    token_pool: int = 2
    """Encoder tokens per view: 16x16 patches merged in `token_pool` blocks. 1 keeps one token
    per patch (514 encoder tokens); the default 2 keeps 64 per view (130 tokens), a fraction of
    the training cost (docs/results/speed.md)."""
    token_merge: str = "mean"
    """How a block of patches becomes one token: `stack` concatenates the patches' channels
    (pixel-unshuffle; the 1x1 projection then sees which patch of the block holds what), `mean`
    averages them (the projection cannot tell the block's patches apart)."""

    def __post_init__(self) -> None:
        if self.chunk_size < 1 or self.dim_model % self.n_heads:
            raise ValueError("chunk_size must be >= 1 and dim_model divisible by n_heads")
        check_token_merge(self.token_merge)


TOKEN_MERGES = ("stack", "mean")


def check_token_merge(merge: str) -> None:
    if merge not in TOKEN_MERGES:
        raise ValueError(f"unknown token_merge {merge!r}; valid: {', '.join(TOKEN_MERGES)}")


TINY = PolicySize(chunk_size=4, dim_model=16, n_heads=2, dim_feedforward=32, latent_dim=4)
"""For tests."""


def make_config(
    feature_dim: int, grid: tuple[int, int], size: PolicySize, device: str = "cpu"
) -> DinoACTConfig:
    """An `ACTConfig` for two views of `(feature_dim, *grid)` features, the 7-D state and action,
    computing on `device`."""
    visual = PolicyFeature(type=FeatureType.VISUAL, shape=(feature_dim, *grid))
    vector = PolicyFeature(type=FeatureType.STATE, shape=(7,))
    return DinoACTConfig(
        token_pool=size.token_pool,
        token_merge=size.token_merge,
        input_features={OBS_IMAGE_FIXED: visual, OBS_IMAGE_WRIST: visual, OBS_STATE: vector},
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(7,))},
        normalization_mapping={
            "VISUAL": NormalizationMode.IDENTITY,  # encoder tokens are layer-normalised already
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        },
        chunk_size=size.chunk_size,
        n_action_steps=1 if size.temporal_ensemble_coeff is not None else size.chunk_size,
        temporal_ensemble_coeff=size.temporal_ensemble_coeff,
        dim_model=size.dim_model,
        n_heads=size.n_heads,
        dim_feedforward=size.dim_feedforward,
        n_encoder_layers=size.n_encoder_layers,
        n_decoder_layers=size.n_decoder_layers,
        latent_dim=size.latent_dim,
        kl_weight=size.kl_weight,
        dropout=size.dropout,
        pretrained_backbone_weights=None,
        device=device,
    )


class FeatureMapPassThrough(nn.Module):
    """Stands in for ACT's backbone: the features `(B, C, 16, 16)` are computed once by the
    shared encoder. With `pool` > 1 each `pool x pool` block of patches becomes one token: its
    patches' channels stacked, `(B, C * pool**2, 16 / pool, 16 / pool)`, or (`merge="mean"`)
    averaged, `(B, C, 16 / pool, 16 / pool)`."""

    def __init__(self, pool: int, merge: str = "mean") -> None:
        super().__init__()
        check_token_merge(merge)
        self.pool, self.merge = pool, merge

    def channels(self, feature_dim: int) -> int:
        """Channels of each token for encoder features of `feature_dim` channels."""
        return feature_dim * self.pool**2 if self.merge == "stack" else feature_dim

    def forward(self, features: torch.Tensor) -> dict[str, torch.Tensor]:
        if self.pool > 1:
            if self.merge == "stack":
                features = nn.functional.pixel_unshuffle(features, self.pool)
            else:
                features = nn.functional.avg_pool2d(features, self.pool)
        return {"feature_map": features}


@PreTrainedConfig.register_subclass("dino_act")
@dataclass
class DinoACTConfig(ACTConfig):
    """`ACTConfig` plus how the encoder's patch grid becomes encoder tokens."""

    token_pool: int = 1
    """1: one token per patch per view (16x16); 2: one per 2x2 block of patches (8x8)."""
    token_merge: str = "mean"
    """How a block becomes a token (`PolicySize.token_merge`); `mean` for checkpoints saved
    before the field existed, which averaged."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.token_pool < 1:
            raise ValueError(f"token_pool must be >= 1, got {self.token_pool}")
        check_token_merge(self.token_merge)


class DinoACTPolicy(ACTPolicy):
    """ACT over precomputed encoder patch features `(B, C, 16, 16)` for both views."""

    config_class = DinoACTConfig
    name = "dino_act"

    def __init__(self, config: DinoACTConfig, **kwargs: object) -> None:
        super().__init__(config, **kwargs)
        feature_dim = config.input_features[OBS_IMAGE_FIXED].shape[0]
        backbone = FeatureMapPassThrough(config.token_pool, config.token_merge)
        self.model.backbone = backbone
        self.model.encoder_img_feat_input_proj = nn.Conv2d(
            backbone.channels(feature_dim), config.dim_model, 1
        )


class CheckpointError(ValueError):
    """A policy checkpoint that is missing, corrupt or made for another encoder."""


RETRAIN = "delete it to train it again (`twin train policy`; `twin run` builds what is missing)"


@dataclass
class LoadedPolicy:
    """A trained policy with lerobot's processors and what it was trained on."""

    policy: DinoACTPolicy
    preprocessor: Processor
    postprocessor: Processor
    meta: dict

    def reset(self) -> None:
        self.policy.reset()

    def set_execution(self, temporal_ensemble_coeff: float | None, n_action_steps: int = 1) -> None:
        """How predicted chunks become actions at run time: ACT's temporal ensembling with
        `temporal_ensemble_coeff`, or (None) the first `n_action_steps` of each new chunk."""
        config = self.policy.config
        config.temporal_ensemble_coeff = temporal_ensemble_coeff
        config.n_action_steps = 1 if temporal_ensemble_coeff is not None else n_action_steps
        if temporal_ensemble_coeff is not None:
            self.policy.temporal_ensembler = ACTTemporalEnsembler(
                temporal_ensemble_coeff, config.chunk_size
            )
        self.policy.reset()

    @torch.no_grad()
    def select_action(
        self, fixed: torch.Tensor, wrist: torch.Tensor, state: np.ndarray
    ) -> np.ndarray:
        """Patch features `(16, 16, C)` of each view and the state `(7,)` -> action `(7,)`."""
        batch = {
            OBS_IMAGE_FIXED: fixed.permute(2, 0, 1).float(),
            OBS_IMAGE_WRIST: wrist.permute(2, 0, 1).float(),
            OBS_STATE: torch.as_tensor(np.asarray(state), dtype=torch.float32),
        }
        batch = self.preprocessor(batch)
        action = self.policy.select_action(batch)
        action = self.postprocessor(action)
        return action.squeeze(0).numpy().astype(np.float64)


@dataclass
class PolicyEnsemble:
    """Policies trained for one task on the same data with different seeds, acting as one: each
    member predicts its chunks and ensembles them in time as usual, and the action is the mean of
    the members' actions. Temporal ensembling and the unnormaliser are linear, so this is ACT's
    temporal ensembling of the members' averaged chunks; members that chunk or ensemble
    differently are refused."""

    members: list[LoadedPolicy]

    def __post_init__(self) -> None:
        if not self.members:
            raise CheckpointError("an ensemble needs at least one policy")
        tasks = {member.meta.get("task") for member in self.members}
        if len(tasks) > 1:
            raise CheckpointError(
                f"policies of an ensemble must share a task, not {sorted(map(str, tasks))}"
            )

        def execution(config: DinoACTConfig) -> tuple:
            return (config.chunk_size, config.n_action_steps, config.temporal_ensemble_coeff)

        expected = execution(self.members[0].policy.config)
        for member in self.members[1:]:
            if execution(member.policy.config) != expected:
                raise CheckpointError(
                    "policies of an ensemble must share chunk size, action steps and temporal "
                    f"ensembling: {expected} and {execution(member.policy.config)}"
                )

    @property
    def config(self) -> DinoACTConfig:
        """The first member's config (the execution settings are the same for all)."""
        return self.members[0].policy.config

    def reset(self) -> None:
        for member in self.members:
            member.reset()

    def set_execution(self, temporal_ensemble_coeff: float | None, n_action_steps: int = 1) -> None:
        """`LoadedPolicy.set_execution` for every member."""
        for member in self.members:
            member.set_execution(temporal_ensemble_coeff, n_action_steps)

    def select_action(
        self, fixed: torch.Tensor, wrist: torch.Tensor, state: np.ndarray
    ) -> np.ndarray:
        """Patch features `(16, 16, C)` of each view and the state `(7,)` -> mean action `(7,)`."""
        actions = [member.select_action(fixed, wrist, state) for member in self.members]
        return np.mean(actions, axis=0)


def save_policy(
    directory: Path,
    policy: DinoACTPolicy,
    preprocessor,
    postprocessor,
    meta: dict,  # type: ignore[no-untyped-def]
) -> None:
    """lerobot's save format (config.json, model.safetensors, processors) plus `twin_policy.json`
    with the encoder identity and the training data."""
    directory.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(directory)
    preprocessor.save_pretrained(directory)
    postprocessor.save_pretrained(directory)
    (directory / TWIN_META).write_text(json.dumps(meta, indent=2, default=str))


@contextmanager
def temporary_files_removed() -> Iterator[None]:
    """lerobot's `PreTrainedConfig.from_pretrained` writes the config to a temporary file it never
    deletes (one per load); inside this block such files go to a folder removed afterwards."""
    with tempfile.TemporaryDirectory(prefix="dvrk-twin-") as scratch:
        previous, tempfile.tempdir = tempfile.tempdir, scratch
        try:
            yield
        finally:
            tempfile.tempdir = previous


def is_policy_folder(directory: Path) -> bool:
    """Whether `directory` holds a trained policy: one checkpoint or an ensemble of them."""
    return (directory / TWIN_META).exists() or (directory / ENSEMBLE_META).exists()


def ensemble_members(directory: Path) -> list[Path]:
    """The checkpoint folders of a policy folder: the members its `ENSEMBLE_META` lists, or the
    folder itself when it is one checkpoint."""
    meta_path = Path(directory) / ENSEMBLE_META
    if not meta_path.exists():
        return [Path(directory)]
    try:
        names = json.loads(meta_path.read_text())["members"]
    except (ValueError, KeyError, TypeError) as error:
        raise CheckpointError(f"{meta_path} is corrupt ({one_line(error)}); {RETRAIN}") from None
    return [Path(directory) / str(name) for name in names]


def save_ensemble(directory: Path, members: list[str]) -> None:
    """Mark `directory` as an ensemble of the checkpoints in its subfolders `members`."""
    (directory / ENSEMBLE_META).write_text(json.dumps({"members": members}, indent=2))


def load_policies(
    directories: list[Path], encoder_identity: str, device: str | torch.device = "cpu"
) -> PolicyEnsemble:
    """Every checkpoint of the policy folders `directories` (see `ensemble_members`) as one
    `PolicyEnsemble` on `device`; each refused as `load_policy` refuses it."""
    members = [m for directory in directories for m in ensemble_members(directory)]
    return PolicyEnsemble([load_policy(member, encoder_identity, device) for member in members])


def load_policy(
    directory: Path, encoder_identity: str, device: str | torch.device = "cpu"
) -> LoadedPolicy:
    """Load a checkpoint onto `device` (wherever it was trained); refuse one that is missing,
    corrupt or made with another encoder."""
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.processor.converters import (
        batch_to_transition,
        policy_action_to_transition,
        transition_to_batch,
        transition_to_policy_action,
    )

    directory = Path(directory)
    meta_path = directory / TWIN_META
    if not meta_path.exists() and (directory / ENSEMBLE_META).exists():
        members = ", ".join(str(m) for m in ensemble_members(directory))
        raise CheckpointError(
            f"{directory} holds an ensemble of policies ({ENSEMBLE_META}); give one of its "
            f"members ({members})"
        )
    if not meta_path.exists():
        raise CheckpointError(f"{directory} is not a dvrk-twin policy checkpoint (no {TWIN_META})")
    try:
        meta = json.loads(meta_path.read_text())
    except ValueError as error:  # not JSON, or not text at all
        raise CheckpointError(f"{meta_path} is corrupt ({one_line(error)}); {RETRAIN}") from None
    check_identity(meta.get("encoder", "?"), encoder_identity, f"policy checkpoint {directory}")
    try:
        with temporary_files_removed():
            config = DinoACTConfig.from_pretrained(str(directory))
            config.device = str(device)
            policy = DinoACTPolicy.from_pretrained(str(directory), config=config)
        preprocessor = PolicyProcessorPipeline.from_pretrained(
            str(directory),
            config_filename="policy_preprocessor.json",
            to_transition=batch_to_transition,
            to_output=transition_to_batch,
            overrides={"device_processor": {"device": str(device)}},
        )
        postprocessor = PolicyProcessorPipeline.from_pretrained(
            str(directory),
            config_filename="policy_postprocessor.json",
            to_transition=policy_action_to_transition,
            to_output=transition_to_policy_action,
        )
    except Exception as error:  # noqa: BLE001  (lerobot/safetensors raise many kinds)
        raise CheckpointError(
            f"cannot load policy checkpoint {directory} ({one_line(error)}); {RETRAIN}"
        ) from None
    policy.eval()
    return LoadedPolicy(policy, preprocessor, postprocessor, meta)


def new_policy(  # type: ignore[no-untyped-def]
    feature_dim: int, grid: tuple[int, int], size: PolicySize, stats: dict, device: str = "cpu"
):
    """A fresh policy on `device` with lerobot's pre/post processors for dataset `stats`."""
    config = make_config(feature_dim, grid, size, device)
    policy = DinoACTPolicy(config)
    preprocessor, postprocessor = make_act_pre_post_processors(config, dataset_stats=stats)
    return policy, preprocessor, postprocessor


def size_dict(size: PolicySize) -> dict:
    return asdict(size)
