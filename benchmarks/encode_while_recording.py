"""Would encoding each demonstration in the recording worker that rolled it out shorten a build?
A build records its demonstrations (`twin demo`'s workers) and then encodes them in a second pass
(`lab.data.features.encode_dataset`, reading the frames back from the dataset); issue 51's item 2
asks whether the workers should encode each kept episode's views on the spot instead.

    .venv/bin/python benchmarks/encode_while_recording.py --task ring_over_post --episodes 20
        [--workers 2] [--encoder dinov2_vits14_int8]

Both ways record the same seeds into fresh temporary datasets with the same worker count:
`record` then `encode_dataset` (torch on all the threads, as a build runs it), against workers
that each hold a simulator and the encoder on one thread (`lab.pool.map_items`, as `record` runs
its workers) and encode every successful episode's views before handing it back, the dataset
written by `Recorder` in seed order as `record` writes it. Prints the seconds of each, their ratio
measured in this run, and whether the tokens the workers made equal the cache's byte for byte
(else the largest difference).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from itertools import count
from pathlib import Path

import numpy as np
from machine import describe

from lab.data.datasets import open_dataset
from lab.data.features import VIEW_KEYS, encode_dataset
from lab.data.recording import Episode, Recorder, record, record_episode
from lab.episode import ExpertDriver
from lab.pool import map_items
from scenarios.scenario import Scenario
from twin.constants import CAMERA_NAMES
from twin.encoder import Encoder


def _worker(name: str, spec: tuple[str, Path | None, str]) -> tuple[Scenario, Encoder]:
    """A worker's state: its simulator and its encoder."""
    return Scenario(name), Encoder.from_spec(spec)


def record_and_encode(
    state: tuple[Scenario, Encoder], seed: int
) -> tuple[Episode, dict[str, np.ndarray] | None]:
    """The episode of `seed` and, when it succeeded (a demonstration kept), its views' tokens
    `{view: (T, 16, 16, C)}` float16, as the cache stores them."""
    scenario, encoder = state
    episode = record_episode(scenario, seed, ExpertDriver())
    if not episode.flags["success"]:
        return episode, None
    return episode, {
        view: encoder.encode_views([obs[key] for obs, _ in episode.frames])
        .numpy()
        .astype(np.float16)
        for view, key in VIEW_KEYS.items()
    }


def in_workers(
    scenario_name: str, root: Path, episodes: int, workers: int, encoder: Encoder
) -> dict[str, np.ndarray]:
    """Record `episodes` successes from seed 0 into `root`, encoded in the workers; their tokens
    `{view: (N, 16, 16, C)}` in the dataset's frame order."""
    scenario = Scenario(scenario_name)
    recorder = Recorder(root, scenario_name, scenario.task_cls.instruction)
    here = (scenario, encoder)
    stream = map_items(
        record_and_encode, count(0), here, workers, _worker, (scenario_name, encoder.spec)
    )
    kept: list[dict[str, np.ndarray]] = []
    try:
        for episode, tokens in stream:
            if tokens is not None:
                recorder.add(episode)
                kept.append(tokens)
            if len(kept) >= episodes:
                break
    finally:
        stream.close()
        recorder.close()
        scenario.close()
    return {view: np.concatenate([t[view] for t in kept]) for view in CAMERA_NAMES}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="ring_over_post")
    parser.add_argument("--episodes", type=int, default=20, help="kept episodes per way")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--encoder", default=None, help="unset: the twin's default")
    args = parser.parse_args()
    encoder = Encoder(args.encoder)
    name = f"{args.task}/nominal"
    print(f"{describe()}; task {args.task}; encoder {encoder.identity}; {args.workers} workers")
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        record(name, Path(tmp) / "a", args.episodes, seed=0, workers=args.workers)
        recorded = time.perf_counter() - start
        cache = encode_dataset(open_dataset(Path(tmp) / "a"), encoder)
        separate = time.perf_counter() - start
        start = time.perf_counter()
        tokens = in_workers(name, Path(tmp) / "b", args.episodes, args.workers, encoder)
        together = time.perf_counter() - start
        frames = cache.num_frames
        same = all(np.array_equal(cache.views[v], tokens[v]) for v in CAMERA_NAMES)
        apart = max(
            (
                float(np.abs(cache.views[v].astype(np.float32) - tokens[v]).max())
                for v in CAMERA_NAMES
                if cache.views[v].shape == tokens[v].shape
            ),
            default=float("nan"),  # the two recordings hold different frames
        )
    print("| way | seconds | of which recording | frames | ratio |")
    print("|---|---|---|---|---|")
    print(f"| record, then encode_dataset | {separate:.1f} | {recorded:.1f} | {frames} | 1.00x |")
    print(
        f"| encoded in the recording workers | {together:.1f} | | {tokens['fixed'].shape[0]} | "
        f"{separate / together:.2f}x |"
    )
    print(f"tokens byte for byte the cache's: {same} (largest difference {apart:.3g})")


if __name__ == "__main__":
    main()
