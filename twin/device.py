"""Where the models compute: `--device auto|cpu|cuda[:N]` (auto: CUDA when torch sees a GPU).

Inputs and outputs of the encoder, the policy and the monitor stay on the CPU (numpy arrays and CPU
tensors); each moves its own inputs to its device. The device does not change an encoder's
identity (as its dtype does not): caches and checkpoints made on one device serve the others.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator

import torch

DEVICE_ENV = "DVRK_TWIN_DEVICE"
"""The default of `--device` when it is not given (the tests pin `cpu`)."""
DEVICE_CHOICES = "auto, cpu, cuda, cuda:N"


def default_device_name() -> str:
    """`$DVRK_TWIN_DEVICE`, else `auto`."""
    return os.environ.get(DEVICE_ENV) or "auto"


def resolve_device(name: str | torch.device | None = None) -> torch.device:
    """The device `name` names (None: `default_device_name()`); a device that is unknown or not
    here is refused in one line."""
    if isinstance(name, torch.device):
        return name
    name = (name or default_device_name()).strip().lower()
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda", torch.cuda.current_device())
        return torch.device("cpu")
    if name == "cpu":
        return torch.device("cpu")
    match = re.fullmatch(r"cuda(?::(\d+))?", name)
    if match is None:
        raise ValueError(f"unknown device {name!r}; valid: {DEVICE_CHOICES}")
    if not torch.cuda.is_available():
        raise ValueError(
            f"device {name!r}: torch {torch.__version__} sees no CUDA GPU here; use --device cpu"
        )
    index = int(match.group(1) or 0)
    if index >= torch.cuda.device_count():
        raise ValueError(
            f"device {name!r}: only {torch.cuda.device_count()} CUDA GPU(s) here "
            f"(cuda:0..cuda:{torch.cuda.device_count() - 1})"
        )
    return torch.device("cuda", index)


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the block with torch on `threads` threads, then restore the count."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)
