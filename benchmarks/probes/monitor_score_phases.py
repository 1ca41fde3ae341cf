"""Where in a successful rollout the world-model scores are high, and why: WM-NC against the
spread of the world model's own predictions, per phase of the task.

    .venv/bin/python benchmarks/probes/monitor_score_phases.py --rollouts DIR [--monitor DIR]
        [--episodes 10] [--stride 3] [--samples 8]

Reads saved study rollouts (`DIR/*.npz`, e.g. `runs/study/<task>/<encoder>/<key>/rollouts/
<task>__nominal`), keeps the successful ones, and for every `--stride`-th window of each
compares, per view and phase (from the commanded jaw at the window's endpoint: `reach` before
the first close, `hold` while closed, `after release` once opened again: withdrawing and at
rest): the saved WM-NC and WM-PE scores and the spread of the
world model's prediction, `tr Cov / sigma^2` of `--samples` endpoints drawn by integrating the
flow forward from independent noise (euler, 16 steps). WM-NC is an inverse-transport score: where
the model is sure of the next latent (a small spread), a small error maps back to a large noise.
Prints a markdown table (medians).
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lab.paths import monitor_dir
from lab.rollouts.store import Rollout
from monitor.artifacts import load_models
from monitor.ode import integrate
from monitor.scoring import WMPE, MonitorModels, SolverConfig, Window, windows
from scenarios.grasp import CLOSE_BELOW
from twin.encoder import Encoder


def phases(jaw: np.ndarray) -> list[str]:
    """The phase of every step `(T,)` from the commanded jaw angle `jaw` `(T,)`."""
    closed = jaw < CLOSE_BELOW
    first_close = int(np.argmax(closed)) if closed.any() else len(jaw)
    return [
        "reach" if t < first_close else "hold" if closed[t] else "after release"
        for t in range(len(jaw))
    ]


def spread(models: MonitorModels, view: str, repeated: Window) -> float:
    """`tr Cov / sigma^2` of world-model predictions of one window's endpoint, one from each copy
    of the window in `repeated` `(S, ...)`."""
    sigma = models.world_model.config.sigma
    field = WMPE(models, SolverConfig()).field(view, repeated)
    x0 = sigma * torch.randn_like(repeated.endpoint)
    with torch.no_grad():
        drawn = integrate(field, x0, 0.0, 1.0, 16)
    return float(drawn.var(0, unbiased=True).sum() / sigma**2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rollouts", type=Path, required=True)
    parser.add_argument("--monitor", type=Path)
    parser.add_argument("--task", default="ring_over_post")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--stride", type=int, default=3)
    parser.add_argument("--samples", type=int, default=8)
    args = parser.parse_args()
    if min(args.episodes, args.stride, args.samples) < 1 or args.samples < 2:
        parser.error("--episodes and --stride must be >= 1, --samples >= 2")
    torch.manual_seed(0)
    encoder = Encoder.quiet()
    monitor = args.monitor or monitor_dir(args.task, encoder.identity)
    models = load_models(monitor, encoder.identity).eval()
    paths = sorted(args.rollouts.glob("*.npz"))
    rollouts = [r for r in map(Rollout.load, paths) if r.success][: args.episodes]
    if not rollouts:
        raise SystemExit(f"no successful rollouts in {args.rollouts}")
    L, K = models.history, models.horizon
    rows: dict[tuple[str, str], dict[str, list[float]]] = {}
    for rollout in tqdm(rollouts, desc="scoring phases", unit="rollout"):
        actions = torch.from_numpy(rollout.actions).float()
        phase_of = phases(rollout.actions[:, 6])
        latents = {view: torch.from_numpy(rollout.latents[view]) for view in models.views}
        for end in range(L + K - 1, len(actions), args.stride):
            repeated_end = torch.full((args.samples,), end)
            for view in models.views:
                repeated = windows(latents[view], actions, L, K, repeated_end)
                row = rows.setdefault((view, phase_of[end]), {"nc": [], "pe": [], "spread": []})
                row["nc"].append(float(rollout.scores["wm-nc"][view][end]))
                row["pe"].append(float(rollout.scores["wm-pe"][view][end]))
                row["spread"].append(spread(models, view, repeated))
    sigma2 = models.world_model.config.sigma**2
    print(f"machine: {platform.node()}, torch threads {torch.get_num_threads()}")
    print(f"encoder {encoder.identity}; monitor {monitor}")
    print(f"{len(rollouts)} successful rollouts from {args.rollouts}\n")
    print(
        "| view | phase | windows | WM-NC | WM-PE | prediction spread tr Cov / sigma^2 | "
        "WM-PE / sigma^2 over the spread |"
    )
    print("|---|---|---|---|---|---|---|")
    order = ["reach", "hold", "after release"]
    for (view, phase), row in sorted(rows.items(), key=lambda k: (k[0][0], order.index(k[0][1]))):
        ratio = np.array(row["pe"]) / sigma2 / np.array(row["spread"])
        print(
            f"| {view} | {phase} | {len(row['nc'])} | {np.median(row['nc']):.0f} | "
            f"{np.median(row['pe']):.0f} | {np.median(row['spread']):.1f} | "
            f"{np.median(ratio):.1f} |"
        )


if __name__ == "__main__":
    main()
