"""Per-step latency of the closed loop on this machine: render both views, encode both views
(one batched call), DINOv2-ACT `select_action`; plus the encoder's bf16-vs-fp32 agreement and the
speed of the dtype this machine does not default to (bf16 only where the CPU has it natively).

    .venv/bin/python benchmarks/policy_latency.py [--steps 200] [--policy-dir DIR] [--threads 1]

The scripted expert drives ring over post (`lab.episode.rollout`, episodes of seeds 0, 1, ...)
while the policy acts on every step's views and state, its action timed and left unused; on one
torch thread by default, as `twin run` and the studies (`--threads 2` for both cores). Without
--policy-dir the policy has the default size and fresh weights (latency does not depend on the
weights); a policy folder of several trainings runs them all, as `twin run` does. Prints markdown
tables with medians and p95 in milliseconds, and the CPU.
"""

from __future__ import annotations

import argparse
import time
from itertools import count

import numpy as np
import torch
from machine import add_device_option, describe

from lab.episode import ExpertDriver, Frame, Hook, rollout
from policy.dino_act import LoadedPolicy, PolicyEnsemble, PolicySize, load_policies, new_policy
from scenarios import Scenario
from twin.constants import OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE
from twin.encoder import Encoder


def ms(values: list[float]) -> str:
    return f"{np.median(values) * 1e3:.1f} | {np.percentile(values, 95) * 1e3:.1f}"


def fresh_policy(encoder: Encoder) -> PolicyEnsemble:
    """A DINOv2-ACT policy of the default size with fresh weights and unit statistics (latency
    does not depend on the weights)."""
    stats = {
        k: {"mean": np.zeros(7), "std": np.ones(7), "min": -np.ones(7), "max": np.ones(7)}
        for k in (OBS_STATE, "action")
    }
    policy, pre, post = new_policy(
        encoder.dim, encoder.grid, PolicySize(), stats, str(encoder.device)
    )
    return PolicyEnsemble([LoadedPolicy(policy.eval(), pre, post, {})])


class Timing(Hook):
    """Times each step's stages; every 10 steps encodes the views again in the other dtype."""

    def __init__(self, acting: PolicyEnsemble, other: Encoder, steps: int) -> None:
        self.acting, self.other, self.left = acting, other, steps
        self.times: dict[str, list[float]] = {
            "render": [],
            "encode": [],
            "policy": [],
            "encode+policy": [],
        }
        self.agreement: list[float] = []
        self.other_times: list[float] = []

    def before(self, scenario: Scenario, frame: Frame) -> None:
        if self.left <= 0:
            return
        obs, tokens = frame.observation, frame.tokens
        assert tokens is not None
        start = time.perf_counter()
        self.acting.select_action(tokens[0], tokens[1], obs[OBS_STATE])
        policy = time.perf_counter() - start
        encode = frame.seconds["encode"]
        for key, value in zip(
            self.times, (frame.seconds["observe"], encode, policy, encode + policy), strict=True
        ):
            self.times[key].append(value)
        if len(self.times["render"]) % 10 == 1:
            start = time.perf_counter()
            reference = self.other.encode_views([obs[OBS_IMAGE_FIXED], obs[OBS_IMAGE_WRIST]])
            self.other_times.append(time.perf_counter() - start)
            cosine = torch.nn.functional.cosine_similarity(
                reference.flatten(0, 2), tokens.flatten(0, 2)
            )
            self.agreement.append(float(cosine.mean()))
        self.left -= 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--policy-dir", help="a trained policy (default: fresh default-size one)")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads (1: as `twin run` and the studies)"
    )
    add_device_option(parser)
    args = parser.parse_args()
    encoder = Encoder.quiet(device=args.device)  # bf16 where the CPU has it natively, else fp32
    other_dtype = torch.float32 if encoder.dtype == torch.bfloat16 else torch.bfloat16
    other = Encoder.quiet(dtype=other_dtype, device=args.device)
    acting = (
        load_policies([args.policy_dir], encoder.identity, encoder.device)
        if args.policy_dir
        else fresh_policy(encoder)
    )
    scenario = Scenario("ring_over_post")
    timing = Timing(acting, other, args.steps)
    for seed in count():
        if timing.left <= 0:
            break
        rollout(
            scenario, seed, ExpertDriver(), encoder=encoder, hooks=[timing], threads=args.threads
        )
    scenario.close()
    torch.set_num_threads(args.threads)
    print(describe(str(encoder.device)))
    print(
        f"encoder {encoder.identity}, {args.steps} steps, {len(acting.members)} policy training(s)"
    )
    print("\n| stage | median ms | p95 ms |\n|---|---|---|")
    for key, values in timing.times.items():
        print(f"| {key} | {ms(values)} |")
    print(
        "\n| encoder dtype (both views, one call) | median ms | p95 ms | cosine bf16-fp32 (mean) |"
    )
    print("|---|---|---|---|")
    cosine = f"{np.mean(timing.agreement):.6f}"
    default = str(encoder.dtype).removeprefix("torch.")
    print(f"| {default} (default here) | {ms(timing.times['encode'])} | {cosine} |")
    print(f"| {str(other_dtype).removeprefix('torch.')} | {ms(timing.other_times)} | {cosine} |")


if __name__ == "__main__":
    main()
