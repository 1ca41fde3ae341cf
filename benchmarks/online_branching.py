"""The online study branched from the offline study's rollouts against every episode run whole,
in one run on the same seeds and artifacts: wall time of the offline study, of the branched
online study and of the whole-run one, and whether their tables are the same.

    .venv/bin/python benchmarks/online_branching.py --task ring_over_post [--per-mode 2]
        [--nominal 3] [--calibration 3] [--alpha 0.25] [--videos 1] [--workers 2] [-- ARGS]

Run it in a folder where the task's monitor is built and calibrated for `--policy` (ARGS go to
every `twin study` command: `--policy expert`, `--encoder NAME`). The offline study runs first
(its rollouts are the online study's); each online study starts from no episodes of its own.
Prints the CPU, each command's wall time, the ratios, and the rows of the two online tables that
differ (none, where the branches are exact).
"""

from __future__ import annotations

import argparse
import csv
import shutil
import subprocess
import sys
import time
from pathlib import Path

from machine import describe


def twin(*args: str) -> tuple[float, str]:
    """Wall time (s) of `twin ARGS` and its last output line; exits on a failure."""
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "lab.cli", *args], capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        sys.exit(f"twin {' '.join(args)} failed:\n{done.stderr[-3000:]}")
    return time.perf_counter() - start, done.stdout.strip().splitlines()[-1]


def table(folder: Path) -> list[list[str]]:
    with (folder / "table.csv").open() as f:
        return list(csv.reader(f))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="ring_over_post")
    parser.add_argument("--per-mode", default="2")
    parser.add_argument("--nominal", default="3")
    parser.add_argument("--calibration", default="3")
    parser.add_argument("--reference", default="3")
    parser.add_argument("--alpha", default="0.25")
    parser.add_argument("--videos", default="1")
    parser.add_argument("--workers", default="2")
    parser.add_argument("--interventions", default="pause,hold,retract,handoff")
    parser.add_argument("rest", nargs="*", help="arguments for every twin study command")
    args = parser.parse_args()
    print(describe())
    common = ["--task", args.task, "--per-mode", args.per_mode, "--nominal", args.nominal]
    common += ["--workers", args.workers, *args.rest]
    offline, _ = twin(
        "study",
        "offline",
        *common,
        "--calibration",
        args.calibration,
        "--reference",
        args.reference,
        "--alpha",
        args.alpha,
    )
    online = [*common, "--intervene", args.interventions, "--videos", args.videos]
    roots = Path("runs") / "study_online" / args.task
    if roots.exists():
        shutil.rmtree(roots)  # each online study from no episodes of its own
    branched, line = twin("study", "online", *online)
    branched_root = Path(line.split(" in ", 1)[1])
    whole, line = twin("study", "online", *online, "--whole-runs")
    whole_root = Path(line.split(" in ", 1)[1])
    episodes = sum(1 for _ in branched_root.rglob("metrics.json"))
    print(f"offline study ({args.per_mode} per mode, {args.nominal} nominal): {offline:.1f} s")
    print(f"online study, branched ({episodes} episodes, none and hold included): {branched:.1f} s")
    print(f"online study, every episode whole: {whole:.1f} s")
    print(f"branched / offline: {branched / offline:.3f}; whole / branched {whole / branched:.2f}x")
    a, b = table(branched_root), table(whole_root)
    differ = [(x, y) for x, y in zip(a, b, strict=True) if x != y]
    print(f"tables: {len(a) - 1} rows, {len(differ)} differ")
    for x, y in differ:
        print("  branched:", x, "\n  whole:   ", y)


if __name__ == "__main__":
    main()
