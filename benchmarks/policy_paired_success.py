"""Two policies' closed-loop success on the same seeds, paired by seed, with a sign test.

    .venv/bin/python benchmarks/policy_paired_success.py \
        --a runs/eval/needle_pickup/A0 runs/eval/needle_pickup/A100000 \
        --b runs/eval/needle_pickup/B0 runs/eval/needle_pickup/B100000

Each folder is a `twin eval policy --out` folder (its `metrics.json`); the folders of one side
are pooled. Prints a markdown table: successes of each, seeds only `b` succeeded on (gained) and
only `a` (lost), and the exact two-sided sign test's p-value on those.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lab.evaluate import paired_success


def per_episode(folders: list[Path]) -> tuple[list[dict], set[str]]:
    """The pooled per-episode outcomes of eval folders, and the checkpoints they evaluated."""
    episodes: list[dict] = []
    checkpoints: set[str] = set()
    for folder in folders:
        if not (folder / "metrics.json").is_file():
            raise SystemExit(f"{folder} holds no metrics.json: give twin eval policy --out folders")
        metrics = json.loads((folder / "metrics.json").read_text())
        episodes += metrics["per_episode"]
        names = metrics.get("checkpoints") or [metrics["checkpoint"]]  # one, before ensembles
        checkpoints.add(f"{' + '.join(names)} ({metrics['encoder']})")
    return episodes, checkpoints


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--a", type=Path, nargs="+", required=True, help="eval folders of a")
    parser.add_argument("--b", type=Path, nargs="+", required=True, help="eval folders of b")
    args = parser.parse_args()
    a, a_checkpoints = per_episode(args.a)
    b, b_checkpoints = per_episode(args.b)
    paired = paired_success(a, b)
    print(f"a: {', '.join(sorted(a_checkpoints))}\nb: {', '.join(sorted(b_checkpoints))}")
    print("| seeds | a succeeded | b succeeded | gained by b | lost by b | sign test p |")
    print("|---|---|---|---|---|---|")
    print(
        f"| {paired.seeds} | {paired.a} | {paired.b} | {paired.gained} | {paired.lost} "
        f"| {paired.p_value:.3f} |"
    )


if __name__ == "__main__":
    main()
