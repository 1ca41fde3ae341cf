"""Wall time of recording expert demonstrations (`twin demo`, `twin run`'s first stage) with one
and with several simulator processes.

    .venv/bin/python benchmarks/recording_speed.py --task ring_over_post --episodes 8

Records the same seeds into a fresh temporary dataset per worker count and prints a markdown
table: seconds in all, seconds per kept episode, the speed-up over one process, and the median
seconds of an episode's commit (`Recorder.commit`: its parquet files closed, the sidecar written),
the price of a recording that a kill cannot break.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from machine import describe

from lab.data.recording import Recorder, record
from lab.pool import default_workers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="ring_over_post")
    parser.add_argument("--episodes", type=int, default=8, help="kept episodes per run")
    parser.add_argument(
        "--workers", type=int, nargs="+", default=sorted({1, default_workers()}), help="counts"
    )
    args = parser.parse_args()
    print(f"{describe()}; task {args.task}")
    print("| processes | episodes | seconds | s / episode | speed-up | commit s |")
    print("|---|---|---|---|---|---|")
    commits: list[float] = []
    commit = Recorder.commit

    def timed_commit(recorder: Recorder, seed: int) -> None:
        start = time.perf_counter()
        commit(recorder, seed)
        commits.append(time.perf_counter() - start)

    Recorder.commit = timed_commit  # type: ignore[method-assign,assignment]
    base = None
    for workers in args.workers:
        commits.clear()
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            result = record(
                f"{args.task}/nominal", Path(tmp) / "demos", args.episodes, seed=0, workers=workers
            )
            seconds = time.perf_counter() - start
        per_episode = seconds / result.kept
        base = base or per_episode
        print(
            f"| {workers} | {result.kept} | {seconds:.1f} | {per_episode:.2f} | "
            f"{base / per_episode:.2f}x | {statistics.median(commits):.3f} |"
        )


if __name__ == "__main__":
    main()
