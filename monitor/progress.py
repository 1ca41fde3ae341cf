"""How far into the task a step is, estimated online from what the monitor sees.

Progress is the normalised time-in-task (0 at the first step, 1 at the last) of the nearest
demonstration phases: each step is described by the commanded joints and the spatial mean of each
view's latents, standardised, and its progress is the mean time-in-task of its `k` nearest
demonstration steps. It never reads the scenario or the step index: a paused arm (the same
joints, the same images) keeps its progress, and a rollout slower than the demonstrations reaches
a phase later, not sooner.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

NEIGHBOURS = 5


def progress_features(latents: Mapping[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
    """`(T, A + Z * views)`: the commanded joints `actions` `(T, A)` beside each view's latents
    `(T, H, W, Z)` averaged over the image (views in sorted order)."""
    pooled = [np.asarray(latents[v], dtype=np.float32).mean(axis=(1, 2)) for v in sorted(latents)]
    return np.concatenate([np.asarray(actions, dtype=np.float32), *pooled], axis=1)


def time_in_task(length: int) -> np.ndarray:
    """`(length,)` normalised time of an episode's steps: 0 ... 1."""
    return np.linspace(0.0, 1.0, length) if length > 1 else np.zeros(length)


@dataclass
class ProgressModel:
    """Nearest-neighbour regression of time-in-task on standardised `progress_features` (each
    feature divided by its standard deviation over the demonstrations, at least the median one:
    a joint that hardly moves in the demonstrations would otherwise dominate every distance)."""

    features: np.ndarray
    """`(N, D)` standardised features of the demonstration steps."""
    progress: np.ndarray
    """`(N,)` their time-in-task."""
    mean: np.ndarray
    std: np.ndarray
    neighbours: int = NEIGHBOURS

    @staticmethod
    def fit(episodes: Sequence[np.ndarray], neighbours: int = NEIGHBOURS) -> ProgressModel:
        """From the `progress_features` `(T_i, D)` of each demonstration."""
        if not episodes:
            raise ValueError("a progress model needs at least one demonstration")
        features = np.concatenate(episodes).astype(np.float32)
        progress = np.concatenate([time_in_task(len(e)) for e in episodes]).astype(np.float32)
        mean, std = features.mean(axis=0), features.std(axis=0)
        std = np.maximum(std, np.median(std)) + 1e-6  # a still joint must not decide alone
        k = min(neighbours, len(features))
        return ProgressModel((features - mean) / std, progress, mean, std, k)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """`(T,)` progress of `(T, D)` steps' features."""
        x = (np.asarray(features, dtype=np.float32) - self.mean) / self.std
        out = np.empty(len(x), dtype=np.float32)
        for start in range(0, len(x), 64):  # bounded memory: 64 x N distances at a time
            chunk = x[start : start + 64]
            d = (
                (chunk**2).sum(1)[:, None]
                - 2.0 * chunk @ self.features.T
                + (self.features**2).sum(1)[None, :]
            )
            nearest = np.argpartition(d, self.neighbours - 1, axis=1)[:, : self.neighbours]
            out[start : start + 64] = self.progress[nearest].mean(axis=1)
        return out

    def save(self, path: Path, **meta: str) -> None:
        """As `.npz`, with string `meta` (e.g. the monitor weights' digest) beside the arrays."""
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(path.name + ".partial")
        arrays: dict[str, np.ndarray] = {f"meta_{k}": np.array(v) for k, v in meta.items()}
        arrays.update(features=self.features, progress=self.progress, mean=self.mean)
        arrays.update(std=self.std, neighbours=np.array(self.neighbours))
        with partial.open("wb") as file:
            np.savez_compressed(file, **arrays)  # type: ignore[arg-type]
        partial.replace(path)

    @staticmethod
    def load(path: Path) -> tuple[ProgressModel, dict[str, str]]:
        """The model saved at `path` and its `meta`."""
        with np.load(path) as f:
            model = ProgressModel(
                f["features"], f["progress"], f["mean"], f["std"], int(f["neighbours"])
            )
            meta = {k[5:]: str(f[k]) for k in f.files if k.startswith("meta_")}
        return model, meta
