"""Any lerobot policy folder driving on the twin's raw observation: a Diffusion Policy, an ACT with
its ResNet, a SmolVLA or pi0 fine-tune, as `lerobot-train` saves it (`config.json` with the
policy's type, `model.safetensors`, the pre- and post-processors' files).

The folder is loaded through lerobot's factory (`get_policy_class`, `make_pre_post_processors`),
so the policy normalises and unnormalises as it was trained to. The twin gives what a `twin demo`
recording holds and lerobot's loader would hand the policy: both views as float images `(3, 224,
224)` in [0, 1], the 7-D state, and the task's instruction as `task`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policy.dino_act import TWIN_META, CheckpointError, Processor, temporary_files_removed
from twin.constants import ACTION, IMAGE_SIZE, OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE
from twin.errors import one_line

CONFIG = "config.json"
WEIGHTS = "model.safetensors"
TWIN_INPUTS: dict[str, tuple[int, ...]] = {
    OBS_IMAGE_FIXED: (3, IMAGE_SIZE, IMAGE_SIZE),
    OBS_IMAGE_WRIST: (3, IMAGE_SIZE, IMAGE_SIZE),
    OBS_STATE: (7,),
}
"""What the twin gives a policy (a policy may take some of it), channels first as lerobot's."""
ACTION_SHAPE = (7,)
NOT_A_FOLDER = (
    "lerobot-train writes one to <output_dir>/checkpoints/<step>/pretrained_model; "
    "`--policy act` drives the twin's own DINOv2-ACT"
)


@dataclass
class LerobotPolicy:
    """A loaded lerobot policy (`kind`: its registered type, e.g. `diffusion`) with its processors;
    `inputs` are the observation keys it takes."""

    policy: Any
    preprocessor: Processor
    postprocessor: Processor
    kind: str
    inputs: tuple[str, ...]

    def reset(self) -> None:
        """A new episode: the policy's queues (observation history, action chunk) are emptied."""
        self.policy.reset()

    @torch.no_grad()
    def select_action(self, observation: dict[str, np.ndarray], instruction: str) -> np.ndarray:
        """The observation (images `(224, 224, 3)` uint8, state `(7,)`) and the task's
        instruction -> joint target `(7,)`."""
        batch: dict[str, Any] = {"task": [instruction]}
        for key in self.inputs:
            value = torch.as_tensor(np.asarray(observation[key]))
            if key == OBS_STATE:
                batch[key] = value.float().unsqueeze(0)
            else:
                batch[key] = value.permute(2, 0, 1).float().div(255.0).unsqueeze(0)
        action = self.postprocessor(self.policy.select_action(self.preprocessor(batch)))
        return action.reshape(-1).cpu().numpy().astype(np.float64)


def _features(config: dict, field: str, folder: Path) -> dict[str, tuple[int, ...]]:
    features = config.get(field)
    if not isinstance(features, dict) or not features:
        raise CheckpointError(f"{folder / CONFIG} names no {field}; {NOT_A_FOLDER}")
    try:
        return {str(k): tuple(int(n) for n in v["shape"]) for k, v in features.items()}
    except (KeyError, TypeError, ValueError):
        raise CheckpointError(f"{folder / CONFIG} has malformed {field}") from None


def check_features(config: dict, folder: Path) -> tuple[str, ...]:
    """The observation keys the policy of `config` (its `config.json`) takes; refuse, naming the
    mismatch, a policy that takes what the twin does not give or acts in another space."""
    given = ", ".join(f"{k} {shape}" for k, shape in TWIN_INPUTS.items())
    inputs = _features(config, "input_features", folder)
    for key, shape in inputs.items():
        if key not in TWIN_INPUTS:
            raise CheckpointError(
                f"the policy in {folder} takes {key} {shape}, which the twin does not give "
                f"(it gives {given})"
            )
        if shape != TWIN_INPUTS[key]:
            raise CheckpointError(
                f"the policy in {folder} takes {key} of shape {shape}; the twin gives "
                f"{TWIN_INPUTS[key]}"
            )
    action = _features(config, "output_features", folder).get(ACTION)
    if action != ACTION_SHAPE:
        raise CheckpointError(
            f"the policy in {folder} acts with {ACTION} of shape {action}; the twin's arm takes a "
            f"7-D joint target {ACTION_SHAPE}"
        )
    return tuple(inputs)


def read_config(folder: Path) -> dict:
    """The folder's `config.json`, refused in one line when the folder is not a lerobot policy."""
    folder = Path(folder)
    if (folder / TWIN_META).exists():
        raise CheckpointError(
            f"{folder} is the twin's own DINOv2-ACT policy: drive it with `--policy act`"
        )
    path = folder / CONFIG
    if not path.is_file() or not (folder / WEIGHTS).is_file():
        raise CheckpointError(
            f"{folder} is not a lerobot policy folder (no {CONFIG} and {WEIGHTS}); {NOT_A_FOLDER}"
        )
    try:
        config = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as error:
        raise CheckpointError(f"{path} is corrupt ({one_line(error)})") from None
    if not isinstance(config, dict) or not isinstance(config.get("type"), str):
        raise CheckpointError(f"{path} names no policy type; {NOT_A_FOLDER}")
    return config


def load_lerobot_policy(folder: Path, device: str | torch.device = "cpu") -> LerobotPolicy:
    """Load the lerobot policy folder onto `device`; refuse, in one line, a folder that is not
    one, whose features do not match the twin's, or that does not load."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    folder = Path(folder)
    config = read_config(folder)
    inputs = check_features(config, folder)
    try:
        with temporary_files_removed():
            policy_config = PreTrainedConfig.from_pretrained(str(folder))
            policy_config.device = str(device)
            policy = get_policy_class(config["type"]).from_pretrained(
                str(folder), config=policy_config
            )
        preprocessor, postprocessor = make_pre_post_processors(
            policy_config,
            pretrained_path=str(folder),
            preprocessor_overrides={"device_processor": {"device": str(device)}},
        )
    except Exception as error:  # noqa: BLE001  (lerobot, draccus and safetensors raise many kinds)
        raise CheckpointError(
            f"cannot load the lerobot policy in {folder} ({one_line(error)})"
        ) from None
    policy.eval()
    return LerobotPolicy(policy, preprocessor, postprocessor, config["type"], inputs)
