"""Latency of one closed-loop step on this machine, stage by stage, for one encoder or several in
the same run: render both views, encode both views (one batched call), DINOv2-ACT
`select_action`, and the monitor (both views' latents and WM-NC, as `twin run` scores a step).

    .venv/bin/python benchmarks/policy_latency.py [--steps 200] [--threads 1]
        [--encoders dinov2_vits14,dinov2_vits14_int8,dinov2_vits14_int8:2]
        [--policy-dir DIR] [--monitor DIR]

The scripted expert drives ring over post (`lab.episode.rollout`, episodes of seeds 0, 1, ...)
while the policy acts on every step's views and state, its action timed and left unused, and the
monitor scores the step; on one torch thread by default, as `twin run` and the studies
(`--threads 2` for both cores). Each encoder runs the same seeds one after the other, so the
expert makes the same frames and the step's speed-up is a ratio measured in one run; every 10th
step's tokens are compared with the first encoder's (per-patch cosine). By default the encoders
are fp32 `dinov2_vits14`, this machine's default (`twin.encoder.default_encoder`) and the default
encoding on every core (`name:N`: on N threads, as `twin run` does where `Encoder.use_threads`
finds the tokens of one thread bit for bit; the rest of the step stays on one). Without
--policy-dir / --monitor (one encoder only) the policy and the monitor have the default sizes and
fresh weights (latency does not depend on the weights); a policy folder of several trainings runs
them all, as `twin run` does. Prints the CPU and markdown tables of medians and p95 in ms.
"""

from __future__ import annotations

import argparse
import os
import time
from itertools import count
from pathlib import Path

import numpy as np
import torch
from fresh import fresh_models, fresh_policy
from machine import add_device_option, describe

from lab.episode import ExpertDriver, Frame, Hook, rollout
from monitor.artifacts import load_models
from monitor.online import OnlineMonitor
from monitor.scoring import SolverConfig
from policy.dino_act import PolicyEnsemble, load_policies
from scenarios import Scenario
from twin.constants import CAMERA_NAMES, OBS_STATE
from twin.device import resolve_device
from twin.encoder import ENCODERS, Encoder, default_encoder

STAGES = ("render", "encode", "policy", "monitor", "step")
SCORER = "wm-nc"
"""The scorer `twin run` steps by default."""
KEEP_EVERY = 10
"""Every this many steps a step's tokens are kept for the comparison of encoders."""


class Timing(Hook):
    """Times each step's stages (seconds per stage) and keeps every 10th step's tokens."""

    def __init__(self, policy: PolicyEnsemble, monitor: OnlineMonitor, steps: int) -> None:
        self.policy, self.monitor, self.left = policy, monitor, steps
        self.times: dict[str, list[float]] = {stage: [] for stage in STAGES}
        self.tokens: list[torch.Tensor] = []

    def reset(self, scenario: Scenario) -> None:
        self.monitor.reset()

    def before(self, scenario: Scenario, frame: Frame) -> None:
        if self.left <= 0:
            return
        tokens = frame.tokens
        assert tokens is not None
        start = time.perf_counter()
        self.policy.select_action(tokens[0], tokens[1], frame.observation[OBS_STATE])
        policy = time.perf_counter() - start
        start = time.perf_counter()
        models = self.monitor.models
        latents = {v: models.latents(v, tokens[i : i + 1])[0] for i, v in enumerate(CAMERA_NAMES)}
        self.monitor.update(latents, frame.action)
        monitor = time.perf_counter() - start
        stages = (frame.seconds["observe"], frame.seconds["encode"], policy, monitor)
        for stage, seconds in zip(STAGES, (*stages, sum(stages)), strict=True):
            self.times[stage].append(seconds)
        if len(self.times["step"]) % KEEP_EVERY == 1:
            self.tokens.append(tokens.float().cpu())
        self.left -= 1


def measure(args: argparse.Namespace, entry: str) -> tuple[str, Encoder, Timing, int]:
    """The closed loop's stages for the encoder of `entry` (`name`, or `name:N`: encoding on N
    threads where `Encoder.use_threads` allows) over `args.steps` steps: its row's label, the
    encoder, the timing and the number of policy trainings that acted."""
    name, _, threads = entry.partition(":")
    encoder = Encoder.quiet(name, device=args.device)
    label = encoder.identity
    if threads:
        used = encoder.use_threads(int(threads))
        label += f", encoding on {used} thread(s)"
    policy = (
        load_policies([args.policy_dir], encoder.identity, encoder.device)
        if args.policy_dir
        else fresh_policy(encoder)
    )
    models = (
        load_models(args.monitor, encoder.identity, encoder.device)
        if args.monitor
        else fresh_models(encoder)
    )
    timing = Timing(policy, OnlineMonitor(models, [SCORER], solver=SolverConfig()), args.steps)
    scenario = Scenario("ring_over_post")
    for seed in count():
        if timing.left <= 0:
            break
        rollout(
            scenario, seed, ExpertDriver(), encoder=encoder, hooks=[timing], threads=args.threads
        )
    scenario.close()
    return label, encoder, timing, len(policy.members)


def ms(values: list[float]) -> str:
    return f"{np.median(values) * 1e3:.1f} / {np.percentile(values, 95) * 1e3:.1f}"


def cosine(tokens: list[torch.Tensor], reference: list[torch.Tensor]) -> str:
    """Mean (min) per-patch cosine of kept tokens `(2, 16, 16, C)` against the reference's."""
    values = torch.cat(
        [
            torch.nn.functional.cosine_similarity(a.flatten(0, 2), b.flatten(0, 2), dim=-1)
            for a, b in zip(tokens, reference, strict=True)
        ]
    )
    return f"{float(values.mean()):.6f} ({float(values.min()):.6f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument(
        "--encoders",
        help="comma-separated, NAME or NAME:THREADS (default: dinov2_vits14, this machine's "
        "default, and the default on every core)",
    )
    parser.add_argument("--policy-dir", help="a trained policy (one encoder; default: fresh)")
    parser.add_argument("--monitor", type=Path, help="a trained monitor (one encoder)")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads (1: as `twin run` and the studies)"
    )
    add_device_option(parser)
    args = parser.parse_args()
    device = resolve_device(args.device)
    default = default_encoder(device)
    cores = os.cpu_count() or 1
    names = (
        args.encoders.split(",")
        if args.encoders
        else list(dict.fromkeys(["dinov2_vits14", default, f"{default}:{cores}"]))
    )
    for entry in names:
        name, _, threads = entry.partition(":")
        if name not in ENCODERS or not (threads or "1").isdigit():
            parser.error(
                f"--encoders: {entry!r} is not NAME[:THREADS]; names: {', '.join(ENCODERS)}"
            )
    if len(names) > 1 and (args.policy_dir or args.monitor):
        parser.error("--policy-dir and --monitor are trained for one encoder: name one")
    runs = [measure(args, name) for name in names]
    torch.set_num_threads(args.threads)
    print(describe(str(device)))
    print(f"{args.steps} steps per encoder, {args.threads} torch thread(s), scorer {SCORER}")
    print("\n| encoder | trainings | " + " | ".join(STAGES) + " | step speed-up | cosine |")
    print("|---|---|" + "---|" * (len(STAGES) + 2))
    first = runs[0][2]
    for label, _, timing, members in runs:
        ratio = np.median(first.times["step"]) / np.median(timing.times["step"])
        stages = " | ".join(ms(timing.times[stage]) for stage in STAGES)
        row = f"| {label} | {members} | {stages} | {ratio:.2f}x"
        print(f"{row} | {cosine(timing.tokens, first.tokens)} |")
    print("\nms per step, median / p95; cosine: per-patch, mean (min), against the first encoder")


if __name__ == "__main__":
    main()
