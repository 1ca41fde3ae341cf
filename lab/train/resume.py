"""Where an interrupted training goes on from: one file beside the model it makes, `resume.pt`,
that holds for each stage of the training (the policy has one; the monitor's VAEs, world model,
logpZO and RND one each) the trained parameters, the optimiser's state, the steps done and their
losses, the random generators' states and how much of the loss log was written, saved every
`every_s` seconds at the end of a step and at the end of each stage. Going on from it gives the
weights an uninterrupted training gives (on the same threads and device). The file is made for one
training (`key`: its settings and data) and deleted when the model is saved."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import IO, Any

import numpy as np
import torch

from lab.stored import reading

RESUME = "resume.pt"
EVERY_S = 120.0
"""Seconds between two saves of a stage (a training killed between them loses at most that)."""


class ResumeFile:
    """The resume point of one training at `path`, for the training described by `key` (its
    settings and data, JSON-able). A damaged file is refused with the reason; one made for another
    training is set aside (the training starts from its first step, and says so)."""

    def __init__(self, path: Path, key: dict, every_s: float | None = None) -> None:
        self.path, self.every_s = path, EVERY_S if every_s is None else every_s
        self.key = json.loads(json.dumps(key, default=str))
        self.stages: dict[str, dict[str, Any]] = {}
        self.log_bytes: int | None = None
        """How much of the loss log the last save had written (None: nothing to cut back)."""
        self.opened = self.saved_at = time.monotonic()
        self.earlier = 0.0
        """The seconds the training had run, up to its last save, before this process."""
        if not path.exists():
            return
        with reading(path, f"delete {path} to train from the first step"):
            stored = torch.load(path, map_location="cpu", weights_only=False)
            stored_key, stages = stored["key"], stored["stages"]
            log_bytes, seconds = stored["log_bytes"], float(stored["seconds"])
        if stored_key == self.key:
            self.stages, self.log_bytes, self.earlier = stages, log_bytes, seconds
            return
        changed = sorted(
            k for k in {*stored_key, *self.key} if stored_key.get(k) != self.key.get(k)
        )
        print(
            f"{path} is the resume point of another training (it differs in "
            f"{', '.join(changed)}): training from the first step",
            flush=True,
        )

    @property
    def resuming(self) -> bool:
        """Whether a stage has steps to go on from."""
        return bool(self.stages)

    def restore(
        self,
        stage: str,
        optimizer: torch.optim.Optimizer,
        rng: np.random.Generator,
        log: Path | None = None,
    ) -> tuple[int, list[float]]:
        """Put `stage`'s saved state into the optimiser's parameters, the optimiser, `rng` and
        torch's generators, and (the first time) cut `log` back to what the last save had
        written; returns the steps done and their losses (none saved: 0 and [], nothing
        changed)."""
        saved = self.stages.get(stage)
        if saved is None:
            return 0, []
        with torch.no_grad():
            for parameter, value in zip(_parameters(optimizer), saved["parameters"], strict=True):
                parameter.copy_(value)
        optimizer.load_state_dict(saved["optimizer"])
        rng.bit_generator.state = saved["rng"]
        torch.set_rng_state(saved["torch_rng"])
        if saved["cuda_rng"] is not None:
            torch.cuda.set_rng_state_all(saved["cuda_rng"])
        if log is not None and log.exists() and self.log_bytes is not None:
            os.truncate(log, self.log_bytes)
            self.log_bytes = None
        print(f"going on from {self.path}: {stage} at step {len(saved['losses'])}", flush=True)
        return len(saved["losses"]), list(saved["losses"])

    def save(
        self,
        stage: str,
        optimizer: torch.optim.Optimizer,
        rng: np.random.Generator,
        losses: list[float],
        log: IO[str] | None = None,
        force: bool = False,
    ) -> None:
        """After a finished step: keep `stage`'s state when `every_s` have passed since the last
        save, or with `force` (a stage's end); the file is replaced whole, with the seconds the
        training has run so far."""
        if not force and time.monotonic() - self.saved_at < self.every_s:
            return
        if log is not None:
            log.flush()
        self.stages[stage] = {
            "parameters": [p.detach().cpu().clone() for p in _parameters(optimizer)],
            "optimizer": optimizer.state_dict(),
            "rng": rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else None,
            "losses": list(losses),
        }
        written = 0 if log is None else log.tell()
        seconds = self.earlier + time.monotonic() - self.opened
        stored = {"key": self.key, "stages": self.stages, "log_bytes": written, "seconds": seconds}
        partial = self.path.with_name(self.path.name + ".partial")
        torch.save(stored, partial)
        partial.replace(self.path)
        self.saved_at = time.monotonic()

    def finish(self) -> None:
        """The training's model is saved: the resume point is no longer needed."""
        self.path.unlink(missing_ok=True)


def _parameters(optimizer: torch.optim.Optimizer) -> list[torch.Tensor]:
    return [p for group in optimizer.param_groups for p in group["params"]]
