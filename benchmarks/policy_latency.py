"""Per-step latency of the closed loop on this machine: render both views, encode both views
(one batched call), DINOv2-ACT `select_action`; plus the encoder's bf16-vs-fp32 agreement.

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
    encoders = {dtype: Encoder.quiet(dtype=dtype) for dtype in (torch.float32, torch.bfloat16)}
    encoder = encoders[torch.bfloat16]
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
    agreement, fp32_times = [], []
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
            reference = encoders[torch.float32].encode_views(
                [obs[OBS_IMAGE_FIXED], obs[OBS_IMAGE_WRIST]]
            )
            fp32_times.append(time.perf_counter() - t4)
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
    print("\n| encoder dtype (both views, one call) | median ms | p95 ms | cosine to fp32 (mean) |")
    print("|---|---|---|---|")
    print(f"| fp32 | {ms(fp32_times)} | 1 |")
    print(f"| bf16 (default) | {ms(times['encode'])} | {np.mean(agreement):.6f} |")


if __name__ == "__main__":
    main()
