"""Reading recorded demonstrations, and recording those a training needs when they are missing."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.data.features import encode_dataset
from lab.data.recording import (
    EXECUTED,
    SIDECAR,
    check_recorded_twin,
    record,
    recorded_action_noise,
    recording_meta,
    restore,
)
from lab.durations import SECONDS_PER_DEMONSTRATION
from lab.pool import default_workers
from lab.stored import reading
from policy.train import Demonstrations
from twin.constants import ACTION
from twin.encoder import Encoder


def open_dataset(root: Path):  # type: ignore[no-untyped-def]
    """The LeRobotDataset recorded at `root` (offline, from its folder), put back to its last
    finished episode first if a recording into it was killed (`restore`)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    meta = restore(Path(root))
    with reading(Path(root), f"delete {root} to record it again"):
        return LeRobotDataset(meta["repo_id"], root=root)


def ensure_demos(task: str, root: Path, episodes: int, action_noise: float = 0.0) -> int:
    """Record nominal expert demonstrations into `root` until it holds `episodes`, with
    executed-action noise `action_noise` (metres; a folder holds one noise only); returns how
    many it holds. A folder recorded by another twin (`check_recorded_twin`) is refused."""
    have = 0
    if (root / SIDECAR).exists():
        meta = recording_meta(root)
        check_recorded_twin(meta, str(root))  # before anything is encoded or appended
        have = len(meta["seeds"])
    if have < episodes:
        workers = default_workers()
        noise = f" with {action_noise * 1000:g} mm executed-action noise" if action_noise else ""
        print(
            f"recording {episodes - have} demonstrations of {task}{noise} into {root} "
            f"(~{SECONDS_PER_DEMONSTRATION} s each on one core; {workers} processes) ...",
            flush=True,
        )
        record(f"{task}/nominal", root, episodes - have, workers=workers, action_noise=action_noise)
    return max(have, episodes)


def executed_actions(dataset) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """What the arm was sent at every frame of a recorded dataset `(N, 7)` float32 (`EXECUTED`,
    which a world model learns the arm's dynamics from) and the episode of every frame `(N,)`. A
    recording without it gives its actions where it was made without executed-action noise (then
    they are what the arm was sent) and is refused where it was made with some."""
    column = EXECUTED
    if EXECUTED not in dataset.features:
        noise = recorded_action_noise(recording_meta(Path(dataset.root)))
        if noise > 0.0:
            raise ValueError(
                f"{dataset.root} was recorded with {noise * 1000:g} mm executed-action noise "
                f"before the executed actions were kept (no {EXECUTED}): its actions are not "
                "what the arm did; record it again"
            )
        column = ACTION
    columns = dataset.hf_dataset.select_columns([column, "episode_index"]).with_format("numpy")[:]
    return np.asarray(columns[column], dtype=np.float32), np.asarray(
        columns["episode_index"]
    ).ravel()


def load_demonstrations(root: Path, encoder: Encoder) -> Demonstrations:
    """Features (from the cache, encoding it first if needed), states, actions, episodes."""
    dataset = open_dataset(root)
    cache = encode_dataset(dataset, encoder)
    table = dataset.hf_dataset.select_columns(["observation.state", "action", "episode_index"])
    columns = table.with_format("numpy")[:]
    return Demonstrations(
        fixed=cache.views["fixed"],
        wrist=cache.views["wrist"],
        states=np.asarray(columns["observation.state"], dtype=np.float64),
        actions=np.asarray(columns["action"], dtype=np.float64),
        episodes=np.asarray(columns["episode_index"]).ravel(),
    )
