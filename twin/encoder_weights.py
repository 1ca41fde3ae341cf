"""Loading an encoder's pretrained weights: a file in timm's or torch hub's key layout
(.safetensors, .pth or .pt), or the Hugging Face hub's copy (its local cache, else a download
when the hub can be reached). A file that cannot be loaded is refused with the reason.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import torch
from timm.models.vision_transformer import VisionTransformer, checkpoint_filter_fn


class EncoderWeightsError(ValueError):
    """A weights file that cannot be loaded into the encoder; the message says why."""


GIVE_WEIGHTS = "give the encoder's own weights (timm or torch-hub layout, safetensors or .pt)"


def _read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise EncoderWeightsError(f"encoder weights {path} do not exist")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state: object = load_file(str(path))
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001  (any unreadable file is refused the same way)
        # one line of our own: torch's message advises weights_only=False, which we never use
        raise EncoderWeightsError(
            f"cannot read encoder weights {path}: not a readable safetensors or PyTorch state "
            f"dict ({type(error).__name__}); pickled code is never loaded; {GIVE_WEIGHTS}"
        ) from None
    for key in ("model", "state_dict", "teacher"):
        if isinstance(state, dict) and key in state and isinstance(state[key], dict):
            state = state[key]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise EncoderWeightsError(f"{path} does not hold a state dict of tensors; {GIVE_WEIGHTS}")
    return state


def load_weights(model: VisionTransformer, path: Path) -> None:
    """Load timm- or torch-hub-layout weights into `model`; `EncoderWeightsError` says why not."""
    state = checkpoint_filter_fn(_read_state_dict(path), model)
    missing, unexpected = (
        sorted(set(model.state_dict()) - set(state)),
        sorted(set(state) - set(model.state_dict())),
    )
    if missing or unexpected:
        raise EncoderWeightsError(
            f"{path} does not match the encoder: {len(missing)} keys missing {missing[:3]}, "
            f"{len(unexpected)} unexpected {unexpected[:3]}; {GIVE_WEIGHTS}"
        )
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as error:
        first = str(error).strip().splitlines()[0]
        raise EncoderWeightsError(
            f"{path} does not match the encoder ({first}); {GIVE_WEIGHTS}"
        ) from None


def hub_weights(repo: str) -> Path | None:
    """Pretrained weights from the local cache, else downloaded when the hub is reachable."""
    from huggingface_hub import hf_hub_download, try_to_load_from_cache

    cached = try_to_load_from_cache(repo, "model.safetensors")
    if isinstance(cached, str):
        return Path(cached)
    if os.environ.get("HF_HUB_OFFLINE") == "1":
        return None
    try:
        socket.create_connection(("huggingface.co", 443), timeout=2).close()
    except OSError:
        return None
    try:
        return Path(hf_hub_download(repo, "model.safetensors"))
    except Exception:  # noqa: BLE001  (no weights: fall back to the seeded initialisation)
        return None
