"""Seconds per DINOv2-ACT training step (default size, batch 16) in fp32 and under CPU bf16
autocast, on random features of the encoder's shape (the speed does not depend on their values).

    .venv/bin/python benchmarks/policy_training_speed.py --steps 30 --threads 1

Prints a markdown table: median and p95 step time per precision (the first 5 steps are warm-up),
and the speed-up of bf16 (below 1 where the CPU has no native bf16: there fp32 is the default).
One thread is what a policy gets in the first build (it trains beside the monitor).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from machine import describe

from policy.dino_act import PolicySize
from policy.train import Demonstrations, TrainConfig, run_training
from twin.encoder import native_bf16


def synthetic_demos(frames: int, channels: int, seed: int) -> Demonstrations:
    """`frames` frames in episodes of 100 with random features `(frames, 16, 16, channels)`."""
    rng = np.random.default_rng(seed)
    views = [rng.standard_normal((frames, 16, 16, channels)).astype(np.float16) for _ in range(2)]
    return Demonstrations(
        fixed=views[0],
        wrist=views[1],
        states=rng.standard_normal((frames, 7)),
        actions=rng.standard_normal((frames, 7)),
        episodes=np.arange(frames) // 100,
    )


def step_times(demos: Demonstrations, config: TrainConfig) -> np.ndarray:
    """Seconds of each training step after the first 5."""
    return np.asarray(run_training(demos, PolicySize(), config).step_seconds[5:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    demos = synthetic_demos(400, 384, seed=0)
    default = "bf16 autocast" if TrainConfig().bf16 else "fp32"
    print(f"{describe()}; native bf16: {native_bf16()} (default here: {default})")
    print("| precision | median s / step | p95 s / step | speed-up |")
    print("|---|---|---|---|")
    base = None
    for bf16 in (False, True):
        config = TrainConfig(steps=args.steps + 5, state_noise=0.5, bf16=bf16)
        times = step_times(demos, config)
        median = float(np.median(times))
        base = base or median
        name = "bf16 autocast" if bf16 else "fp32"
        print(f"| {name} | {median:.3f} | {np.percentile(times, 95):.3f} | {base / median:.2f}x |")


if __name__ == "__main__":
    main()
