"""WM-NC scoring speed and solver agreement on this machine.

    .venv/bin/python benchmarks/monitor_speed.py --task ring_over_post [--windows 200]

Times one window for both views with each solver setting (median, p95 over `--windows` windows)
and compares its scores with a fine reference solve (rk4, 32 steps) by Spearman rank correlation
on windows of the last fifth of the demonstration frames (the world model was trained on all
demonstrations, so these are not held out) and on the same windows with their endpoint replaced
by a random other frame (so that the comparison covers high scores as well as nominal ones).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from machine import add_device_option, describe

from lab.data.datasets import executed_actions, open_dataset
from lab.data.features import encode_dataset
from lab.paths import monitor_demos, monitor_dir
from monitor.artifacts import load_models
from monitor.scoring import SolverConfig, Window, make_scorer
from monitor.train import demo_latents, window_ends
from twin.encoder import Encoder


def ranks(x: np.ndarray) -> np.ndarray:
    out = np.empty(len(x))
    out[np.argsort(x)] = np.arange(len(x))
    return out


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(ranks(a), ranks(b))[0, 1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="ring_over_post")
    parser.add_argument("--windows", type=int, default=200)
    add_device_option(parser)
    args = parser.parse_args()
    encoder = Encoder.quiet(device=args.device)
    folder = monitor_dir(args.task, encoder.identity)
    models = load_models(folder, encoder.identity, encoder.device)
    dataset = open_dataset(monitor_demos(args.task))
    cache = encode_dataset(dataset, encoder)
    demo_action_array, episodes = executed_actions(dataset)
    actions = torch.from_numpy(demo_action_array)
    latents = demo_latents(models.vaes, dict(cache.views))
    L, K = models.history, models.horizon
    ends = window_ends(episodes, L, K) + K  # endpoint index
    rng = np.random.default_rng(0)
    chosen = np.sort(
        rng.choice(ends[-len(ends) // 5 :], size=min(args.windows, len(ends) // 5), replace=False)
    )
    swapped = rng.permutation(len(latents["wrist"]))[: len(chosen)]

    def window(view: str, i: int, endpoint: torch.Tensor) -> Window:
        hist = latents[view][i - K - L + 1 : i - K + 1][None]
        return Window(hist, actions[i - K : i][None], endpoint[None])

    reference = make_scorer("wm-nc", models, SolverConfig("rk4", 32))
    print(describe(str(encoder.device)))
    print(f"encoder {encoder.identity}")
    print(f"{len(chosen)} demonstration windows (+ as many with a swapped endpoint)\n")
    print("| solver | both views, median ms | p95 ms | Spearman vs rk4-32 (wrist) | (fixed) |")
    print("|---|---|---|---|---|")
    ref = {
        v: np.array(
            [float(reference.score(v, window(v, i, latents[v][i]))[0]) for i in chosen]
            + [
                float(reference.score(v, window(v, i, latents[v][j]))[0])
                for i, j in zip(chosen, swapped, strict=True)
            ]
        )
        for v in models.views
    }
    for solver in (
        SolverConfig("euler", 1),
        SolverConfig("euler", 2),
        SolverConfig("euler", 4),
        SolverConfig("midpoint", 4),
        SolverConfig("euler", 8),
    ):
        scorer = make_scorer("wm-nc", models, solver)
        times: list[float] = []
        scores: dict[str, list[float]] = {v: [] for v in models.views}
        for endpoint_of in ("own", "swapped"):
            for i, j in zip(chosen, swapped, strict=True):
                t0 = time.perf_counter()
                for v in models.views:
                    end = latents[v][i] if endpoint_of == "own" else latents[v][j]
                    scores[v].append(float(scorer.score(v, window(v, i, end))[0]))
                times.append(time.perf_counter() - t0)
        rho = {v: spearman(np.array(scores[v]), ref[v]) for v in models.views}
        print(
            f"| {solver.method} x{solver.steps} | {np.median(times) * 1e3:.1f} | "
            f"{np.percentile(times, 95) * 1e3:.1f} | {rho['wrist']:.4f} | {rho['fixed']:.4f} |"
        )


if __name__ == "__main__":
    main()
