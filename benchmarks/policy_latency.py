"""Per-step latency of the closed loop on this machine: render both views, encode both views
(one batched call), DINOv2-ACT `select_action`; plus the encoder's bf16-vs-fp32 agreement and the
speed of the dtype this machine does not default to (bf16 only where the CPU has it natively).

    .venv/bin/python benchmarks/policy_latency.py [--steps 200] [--checkpoint DIR]

Without --checkpoint the policy has the default size and fresh weights (latency does not depend
on the weights); a policy folder of several trainings runs them all, as `twin run` does. Prints
markdown tables with medians and p95 in milliseconds.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from policy.dino_act import LoadedPolicy, PolicyEnsemble, PolicySize, load_policies, new_policy
from scenarios import Scenario
from twin.constants import OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE
from twin.encoder import Encoder


def ms(values: list[float]) -> str:
    return f"{np.median(values) * 1e3:.1f} | {np.percentile(values, 95) * 1e3:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--checkpoint", help="a trained policy (default: fresh default-size one)")
    args = parser.parse_args()
    encoder = Encoder.quiet()  # bf16 where the CPU has it natively, fp32 elsewhere
    other_dtype = torch.float32 if encoder.dtype == torch.bfloat16 else torch.bfloat16
    other = Encoder.quiet(dtype=other_dtype)
    if args.checkpoint:
        acting = load_policies([args.checkpoint], encoder.identity)
    else:
        stats = {
            k: {"mean": np.zeros(7), "std": np.ones(7), "min": -np.ones(7), "max": np.ones(7)}
            for k in (OBS_STATE, "action")
        }
        policy, pre, post = new_policy(encoder.dim, encoder.grid, PolicySize(), stats)
        policy.eval()
        acting = PolicyEnsemble([LoadedPolicy(policy, pre, post, {})])
    scenario = Scenario("ring_over_post")
    scenario.reset(0)
    times: dict[str, list[float]] = {"render": [], "encode": [], "policy": [], "encode+policy": []}
    agreement, other_times = [], []
    for step in range(args.steps):
        t0 = time.perf_counter()
        obs = scenario.observe()
        t1 = time.perf_counter()
        tokens = encoder.encode_views([obs[OBS_IMAGE_FIXED], obs[OBS_IMAGE_WRIST]])
        t2 = time.perf_counter()
        acting.select_action(tokens[0], tokens[1], obs[OBS_STATE])
        t3 = time.perf_counter()
        for key, value in zip(times, (t1 - t0, t2 - t1, t3 - t2, t3 - t1), strict=True):
            times[key].append(value)
        if step % 10 == 0:
            t4 = time.perf_counter()
            reference = other.encode_views([obs[OBS_IMAGE_FIXED], obs[OBS_IMAGE_WRIST]])
            other_times.append(time.perf_counter() - t4)
            agreement.append(
                float(
                    torch.nn.functional.cosine_similarity(
                        reference.flatten(0, 2), tokens.flatten(0, 2)
                    ).mean()
                )
            )
        scenario.step(scenario.expert_action())
        if scenario.done:
            scenario.reset(step + 1)
    print(
        f"machine: {platform.node()} ({platform.machine()}), torch threads "
        f"{torch.get_num_threads()}, encoder {encoder.identity}, {args.steps} steps, "
        f"{len(acting.members)} policy training(s)"
    )
    print("\n| stage | median ms | p95 ms |\n|---|---|---|")
    for key, values in times.items():
        print(f"| {key} | {ms(values)} |")
    print(
        "\n| encoder dtype (both views, one call) | median ms | p95 ms | cosine bf16-fp32 (mean) |"
    )
    print("|---|---|---|---|")
    cosine = f"{np.mean(agreement):.6f}"
    default = str(encoder.dtype).removeprefix("torch.")
    print(f"| {default} (default here) | {ms(times['encode'])} | {cosine} |")
    print(f"| {str(other_dtype).removeprefix('torch.')} | {ms(other_times)} | {cosine} |")


if __name__ == "__main__":
    main()
