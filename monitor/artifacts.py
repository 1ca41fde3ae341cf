"""Saving and loading trained monitors: `monitor.safetensors` plus `monitor.json` (the configs
and the encoder identity). A monitor made with another encoder, or a corrupt one, is refused."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from monitor.rnd import RND, RNDConfig
from monitor.scoring import MonitorModels
from monitor.vae import FeatureVAE, VAEConfig
from monitor.world_model import FlowWorldModel, WorldModelConfig

WEIGHTS, CONFIG = "monitor.safetensors", "monitor.json"


class MonitorCheckpointError(ValueError):
    """A monitor folder that is missing, corrupt or made for another encoder."""


RETRAIN = "delete it to train it again (`twin train monitor`; `twin run` builds what is missing)"


def _first_line(error: BaseException) -> str:
    """As `twin.errors.one_line`, which the monitor may not import (it knows no simulator)."""
    lines = str(error).strip().splitlines()
    return f"{type(error).__name__}: {lines[0][:160]}" if lines else type(error).__name__


def _modules(models: MonitorModels) -> dict[str, object]:
    out: dict[str, object] = {"world_model": models.world_model, "logpzo": models.logpzo}
    out.update({f"vae.{v}": m for v, m in models.vaes.items()})
    out.update({f"rnd.{v}": m for v, m in models.rnd.items()})
    return out


def save_models(directory: Path, models: MonitorModels, meta: dict | None = None) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {
        f"{prefix}.{key}": value.contiguous().cpu()
        for prefix, module in _modules(models).items()
        for key, value in module.state_dict().items()  # type: ignore[attr-defined]
    }
    save_file(tensors, str(directory / WEIGHTS))
    config = {
        "encoder": models.encoder,
        "vae": asdict(next(iter(models.vaes.values())).config),
        "world_model": asdict(models.world_model.config),
        "logpzo": asdict(models.logpzo.config),
        "rnd": asdict(next(iter(models.rnd.values())).config),
        **(meta or {}),
    }
    (directory / CONFIG).write_text(json.dumps(config, indent=2))


def _config(cls, values: dict):  # type: ignore[no-untyped-def]
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def load_models(directory: Path, encoder: str, device: str | torch.device = "cpu") -> MonitorModels:
    """The monitor in `directory`, on `device`; refused in one line when it is missing, corrupt
    or made with another encoder than `encoder` (an identity)."""
    directory = Path(directory)
    if not (directory / CONFIG).exists():
        raise MonitorCheckpointError(f"{directory} is not a monitor checkpoint (no {CONFIG})")
    try:
        config = json.loads((directory / CONFIG).read_text())
    except ValueError as error:  # not JSON, or not text at all
        raise MonitorCheckpointError(
            f"{directory / CONFIG} is corrupt ({_first_line(error)}); {RETRAIN}"
        ) from None
    if config.get("encoder") != encoder:
        raise MonitorCheckpointError(
            f"monitor {directory} was made with encoder {config.get('encoder')}, but the encoder "
            f"now is {encoder}; use the same encoder weights or retrain"
        )
    try:
        wm = _config(WorldModelConfig, config["world_model"])
        models = MonitorModels(
            vaes={v: FeatureVAE(_config(VAEConfig, config["vae"])) for v in wm.views},
            world_model=FlowWorldModel(wm),
            logpzo=FlowWorldModel(_config(WorldModelConfig, config["logpzo"])),
            rnd={v: RND(_config(RNDConfig, config["rnd"])) for v in wm.views},
            encoder=encoder,
        )
    except (KeyError, TypeError, ValueError) as error:
        raise MonitorCheckpointError(
            f"{directory / CONFIG} does not describe a monitor ({_first_line(error)}); {RETRAIN}"
        ) from None
    try:
        tensors = load_file(str(directory / WEIGHTS))
        for prefix, module in _modules(models).items():
            state = {
                k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")
            }
            module.load_state_dict(state, strict=True)  # type: ignore[attr-defined]
    except Exception as error:  # noqa: BLE001  (safetensors and torch raise many kinds)
        raise MonitorCheckpointError(
            f"cannot load monitor {directory} ({_first_line(error)}); {RETRAIN}"
        ) from None
    return models.to(torch.device(device)).eval()
