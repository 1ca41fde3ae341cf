"""Who drives, loaded (`Driving`): the twin's DINOv2-ACT policy, the task's scripted expert, or any
lerobot policy folder, each with the key its rollouts and thresholds are kept under, so that
calibrations and studies of different drivers or weights never mix. `DRIVERS` names them
(`--policy`); `load_driving` is the one way a command loads one.

    expert                      the scripted expert (no folder)
    act@<weights digest>        the DINOv2-ACT policy (one training, or several acting as one)
    lerobot-<type>@<digest>     a lerobot policy folder (e.g. lerobot-diffusion@1a2b3c4d5e6f)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lab.episode import Driver, ExpertDriver, Frame, PolicyDriver
from lab.paths import file_digest, policy_digest, policy_dir, require_built
from registry import Registry

if TYPE_CHECKING:
    from policy.lerobot_policy import LerobotPolicy
    from scenarios import Scenario
    from twin.encoder import Encoder


@dataclass(frozen=True)
class Driving:
    """A loaded driver and what names it: `name` (`DRIVERS`), the policy `folders` (none for the
    expert), the `key` of its rollouts, the `label` its thresholds file is named after
    (`lab.paths.thresholds_path`), whether it drives on the encoder's patch tokens (`encoded`),
    the loaded `policy` (None for the expert) and its trainings' `twin_policy.json` records
    (`meta`, the twin's own policy only: checked against the twin's revision by the callers)."""

    name: str
    driver: Driver
    folders: tuple[Path, ...]
    key: str
    label: str
    encoded: bool
    policy: Any = None
    meta: tuple[dict, ...] = field(default_factory=tuple)

    def describe(self) -> str:
        """What a run's record names as its policy."""
        return ", ".join(map(str, self.folders)) if self.folders else "scripted expert"


class LerobotDriver(Driver):
    """A lerobot policy (`policy.lerobot_policy`) on the raw observation and the task's
    instruction. At every reset torch's generator is seeded with the episode's seed, so that a
    policy that samples (a Diffusion Policy's noise) replays the same episode for the same seed."""

    def __init__(self, policy: LerobotPolicy) -> None:
        self.policy = policy

    def reset(self, scenario: Scenario) -> None:
        import torch

        torch.manual_seed(scenario.seed)
        self.policy.reset()

    def command(self, scenario: Scenario, frame: Frame) -> np.ndarray:
        return self.policy.select_action(frame.observation, scenario.task_cls.instruction)


Loader = Callable[[str, "Encoder", tuple[Path, ...]], Driving]
"""`(task, encoder, policy folders) -> Driving` (no folders: the default, where there is one)."""

DRIVERS: Registry[Loader] = Registry("policy")
"""Who drives (`--policy`): each name's loader."""


def load_driving(
    name: str, task: str, encoder: Encoder, folders: Sequence[Path] | Path | None = None
) -> Driving:
    """The driver `name` (`DRIVERS`) for `task` from the policy `folders` (None or none: the
    task's default DINOv2-ACT folder; the expert takes none, a lerobot policy exactly one)."""
    if folders is None:
        given: tuple[Path, ...] = ()
    elif isinstance(folders, Path):
        given = (folders,)
    else:
        given = tuple(folders)
    return DRIVERS.get(name)(task, encoder, given)


def build_command(task: str, encoder: Encoder) -> str:
    """The flags that name `task` and `encoder` in a command that builds for them."""
    from twin.encoder import default_encoder

    flags = f"--task {task}"
    if encoder.name != default_encoder(encoder.device):
        flags += f" --encoder {encoder.name}"
    return flags


@DRIVERS.register("act")
def _act(task: str, encoder: Encoder, folders: tuple[Path, ...]) -> Driving:
    from policy.dino_act import load_policies

    folders = folders or (policy_dir(task, encoder.identity),)
    for folder in folders:
        require_built(
            folder, "DINOv2-ACT policy", f"twin train policy {build_command(task, encoder)}"
        )
    loaded = load_policies(list(folders), encoder.identity, encoder.device)
    key = f"act@{policy_digest(*folders)}"
    meta = tuple(member.meta for member in loaded.members)
    return Driving("act", PolicyDriver(loaded), folders, key, "act", True, loaded, meta)


@DRIVERS.register("expert")
def _expert(task: str, encoder: Encoder, folders: tuple[Path, ...]) -> Driving:
    if folders:
        raise ValueError(
            "--policy-dir is for --policy act or lerobot: the scripted expert has none"
        )
    return Driving("expert", ExpertDriver(), (), "expert", "expert", False)


@DRIVERS.register("lerobot")
def _lerobot(task: str, encoder: Encoder, folders: tuple[Path, ...]) -> Driving:
    from policy.lerobot_policy import WEIGHTS, load_lerobot_policy

    if len(folders) != 1:
        raise ValueError(
            "--policy lerobot drives one lerobot policy folder: give it with --policy-dir DIR "
            "(lerobot-train writes one to <output_dir>/checkpoints/last/pretrained_model)"
        )
    (folder,) = folders
    require_built(folder, "lerobot policy", "lerobot-train ... (docs/policies.md)")
    loaded = load_lerobot_policy(folder, encoder.device)
    key = f"lerobot-{loaded.kind}@{file_digest(folder / WEIGHTS)}"
    return Driving("lerobot", LerobotDriver(loaded), folders, key, key, False, loaded)
