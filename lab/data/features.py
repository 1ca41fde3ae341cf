"""Feature caches: a recorded dataset's frames encoded once, stored next to it.

`DATASET/features/<encoder identity>/` holds `fixed.npy` and `wrist.npy` (float16 patch tokens,
`(N, 16, 16, C)`, frame order of the dataset) and `meta.json` (identity, frame count, the
recorded episode seeds). Training and the studies read the cache; a cache made with another
encoder identity is never used. Episodes appended to the dataset later are encoded on their own.
An encoding under way writes `*.partial.npy` and `progress.json` (the frames done so far, saved
every `PROGRESS_BATCHES` batches); a killed one goes on from there when run again.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lab.data.recording import SIDECAR, recording_meta
from lab.durations import SECONDS_PER_FRAME, rough_minutes
from lab.paths import feature_cache_dir
from lab.stored import StoredFileError, read_json, reading, write_json
from twin.constants import CAMERA_NAMES, OBS_IMAGE_FIXED, OBS_IMAGE_WRIST
from twin.encoder import Encoder, check_identity

VIEW_KEYS = {"fixed": OBS_IMAGE_FIXED, "wrist": OBS_IMAGE_WRIST}
PROGRESS_BATCHES = 16
"""Batches between two saves of an encoding's progress (about a minute of dinov2_vits14 here)."""
_REMEDY = "delete {} to encode the frames again"


@dataclass(frozen=True)
class FeatureCache:
    """Memory-mapped features of one dataset: `views[name]` is `(N, 16, 16, C)` float16."""

    root: Path
    identity: str
    views: dict[str, np.ndarray]

    @property
    def num_frames(self) -> int:
        return int(next(iter(self.views.values())).shape[0])


def _recorded_seeds(dataset_root: Path) -> list[int] | None:
    if not (Path(dataset_root) / SIDECAR).exists():
        return None
    return recording_meta(dataset_root)["seeds"]


def _cache_meta(dataset_root: Path, identity: str) -> dict | None:
    meta_path = feature_cache_dir(dataset_root, identity) / "meta.json"
    if not meta_path.exists():
        return None
    meta = read_json(meta_path, _REMEDY.format(meta_path.parent), ("identity", "num_frames"))
    check_identity(meta["identity"], identity, f"feature cache {meta_path.parent}")
    return meta


def _open(root: Path, frames: int) -> dict[str, np.ndarray]:
    """The cache's arrays `{view: (N, H, W, C)}`, refused when one is unreadable or holds fewer
    than `frames`."""
    views = {}
    for name in CAMERA_NAMES:
        with reading(root / f"{name}.npy", _REMEDY.format(root)):
            views[name] = np.load(root / f"{name}.npy", mmap_mode="r")
        if views[name].shape[0] < frames:
            raise StoredFileError(
                f"{root / name}.npy holds {views[name].shape[0]} frames, fewer than the "
                f"{frames} of its meta.json; {_REMEDY.format(root)}"
            )
    return views


def _reusable_frames(meta: dict | None, seeds: list[int] | None, num_frames: int) -> int:
    """Frames of an older cache (`meta`) that a grown dataset (recorded `seeds`) still starts
    with: episodes are only ever appended, so a cache whose episode seeds begin the dataset's
    seeds covers its first frames."""
    if meta is None or seeds is None or meta["num_frames"] >= num_frames:
        return 0
    old = meta.get("seeds")
    return int(meta["num_frames"]) if old is not None and seeds[: len(old)] == old else 0


def encode_dataset(dataset, encoder: Encoder, batch_size: int = 16) -> FeatureCache:  # type: ignore[no-untyped-def]
    """Encode every frame of a `LeRobotDataset` (both views, one batched call per chunk of
    frames), or reuse its cache; after episodes were appended only the new frames are
    encoded. Returns the cache."""
    root_dataset = Path(dataset.root)
    n = dataset.num_frames
    root = feature_cache_dir(root_dataset, encoder.identity)
    meta = _cache_meta(root_dataset, encoder.identity)
    if meta is not None and meta["num_frames"] == n:
        return FeatureCache(root, encoder.identity, _open(root, n))
    root.mkdir(parents=True, exist_ok=True)
    seeds = _recorded_seeds(root_dataset)
    shape = (n, *encoder.grid, encoder.dim)
    wanted = {"identity": encoder.identity, "num_frames": n, "seeds": seeds}
    reuse = _frames_done(root, wanted)
    mode = "r+" if reuse else "w+"
    arrays = {
        name: np.lib.format.open_memmap(root / f"{name}.partial.npy", mode, np.float16, shape)
        for name in CAMERA_NAMES
    }
    if not reuse and (reuse := _reusable_frames(meta, seeds, n)):
        for name, old in _open(root, meta["num_frames"]).items():  # type: ignore[index]
            arrays[name][:reuse] = old[:reuse]
    table = dataset.hf_dataset
    batches = range(reuse, n, batch_size)
    openvino = encoder.openvino is not None
    minutes = rough_minutes(
        (n - reuse) * SECONDS_PER_FRAME / 60, encoding=True, int8=encoder.int8, openvino=openvino
    )
    rate = "dinov2_vits14" + ("_ov_int8" if openvino else "_int8" if encoder.int8 else "")
    print(
        f"encoding {n - reuse} frames of {root_dataset} with {encoder.identity} into the feature "
        f"cache (with {rate} {minutes}) ...",
        flush=True,
    )
    for k, start in enumerate(tqdm(batches, desc="encoding frames", unit="batch")):
        if k and k % PROGRESS_BATCHES == 0:
            _save_progress(root, arrays, {**wanted, "done": start})
        rows = table[start : start + batch_size]
        views = [
            torch.stack([torch.as_tensor(img) for img in rows[VIEW_KEYS[name]]])
            for name in CAMERA_NAMES
        ]
        count = views[0].shape[0]
        tokens = encoder(torch.cat(views))  # (2 * count, 16, 16, C)
        for i, name in enumerate(CAMERA_NAMES):
            arrays[name][start : start + count] = tokens[i * count : (i + 1) * count].numpy()
    for name, array in arrays.items():
        array.flush()
        (root / f"{name}.partial.npy").replace(root / f"{name}.npy")
    write_json(root / "meta.json", wanted)
    (root / "progress.json").unlink(missing_ok=True)
    return FeatureCache(root, encoder.identity, _open(root, n))


def _save_progress(root: Path, arrays: dict[str, np.ndarray], progress: dict) -> None:
    """The frames before `progress["done"]` are on disk (flushed first, then said so)."""
    for array in arrays.values():
        array.flush()  # type: ignore[attr-defined]
    write_json(root / "progress.json", progress)


def _frames_done(root: Path, wanted: dict) -> int:
    """Frames an interrupted encoding of the same frames with the same encoder finished, or 0."""
    path = root / "progress.json"
    if not path.exists() or not all((root / f"{v}.partial.npy").exists() for v in CAMERA_NAMES):
        return 0
    progress = read_json(path, "delete it to encode the frames from the start")
    return int(progress.get("done", 0)) if {k: progress.get(k) for k in wanted} == wanted else 0
