"""Training curves: every loss a training logged per step (`train_log.jsonl`, one JSON object a
step: the stage, the step, the loss and its parts) as `training.csv` beside it and as
`training.png`, one panel per stage (the policy has one, the monitor one per VAE, the world model,
logpZO and RND), so a user can see whether a training had converged."""

from __future__ import annotations

import csv
import json
from pathlib import Path

LOG = "train_log.jsonl"
TABLE = "training.csv"
PLOT = "training.png"
SMOOTHING = 50
"""Steps of the running mean drawn over each stage's raw loss."""


def read_log(path: Path) -> list[dict]:
    """The per-step records of a training log (a line cut short by an interruption is left
    out)."""
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def write_curves(folder: Path) -> None:
    """`training.csv` and `training.png` in `folder` from its `train_log.jsonl`."""
    rows = read_log(folder / LOG)
    if not rows:
        return
    columns = ["stage", "step", "loss"]
    columns += sorted({key for row in rows for key in row} - set(columns))
    with (folder / TABLE).open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({"stage": "policy", **row})
    _plot(folder / PLOT, rows)


def _plot(path: Path, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    stages: dict[str, list[float]] = {}
    for row in rows:
        stages.setdefault(str(row.get("stage", "policy")), []).append(float(row["loss"]))
    fig, axes = plt.subplots(
        1, len(stages), figsize=(3.6 * len(stages), 3.0), squeeze=False, layout="constrained"
    )
    for ax, (stage, losses) in zip(axes[0], stages.items(), strict=True):
        loss = np.asarray(losses)
        ax.plot(loss, lw=0.6, alpha=0.4, color="tab:blue")
        window = min(SMOOTHING, len(loss))
        mean = np.convolve(loss, np.ones(window) / window, mode="valid")
        ax.plot(np.arange(window - 1, len(loss)), mean, lw=1.4, color="tab:blue")
        ax.set_title(stage, fontsize=9)
        ax.set_xlabel("step")
        if np.all(loss > 0):
            ax.set_yscale("log")
    axes[0][0].set_ylabel("training loss")
    fig.savefig(path, dpi=100)
    plt.close(fig)
