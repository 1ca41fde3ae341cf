"""Study rollouts per hour on this machine: every scorer stepped at every control step (the
`OnlineMonitor`, as study rollouts ran until issue 33) against the rollout's latents kept and all
scorers run on the whole rollout in batches once it is over (`lab.rollouts.store.study_rollout`).

    .venv/bin/python benchmarks/study_throughput.py [--task ring_over_post] [--rollouts 6]
        [--policy act|expert] [--monitor DIR] [--before-encoder dinov2_vits14]

Both ways run the same nominal seeds one after the other in this process on one torch thread, as
a study's workers do, so the ratio is measured in one run. The task's monitor is used when it is
built (or `--monitor DIR`); otherwise the monitor's models have the default size and fresh weights,
and with `--policy act` the policy too (speed does not depend on the weights). Prints the CPU, the
encoder, seconds per rollout and per step (medians), rollouts per hour, the ratio, and how far the
batched scores are from the stepped ones. With `--before-encoder` the stepped rollouts encode with
that encoder, so that one run compares the study rollout before issue 33 (fp32 encoder, every
scorer at every step) with today's (the machine's default encoder, batched scoring).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from fresh import fresh_models, fresh_policy
from machine import add_device_option, describe

from lab.episode import Driver, ExpertDriver, Frame, Hook, PolicyDriver, rollout
from lab.paths import monitor_dir
from lab.rollouts.store import rollout_scores, study_rollout
from monitor.artifacts import load_models
from monitor.online import OnlineMonitor
from monitor.scoring import SCORERS, MonitorModels, SolverConfig
from scenarios import Scenario
from twin.constants import CAMERA_NAMES
from twin.device import torch_threads
from twin.encoder import Encoder


class SteppedScoring(Hook):
    """Every scorer on every step's window (the way study rollouts were scored before)."""

    def __init__(self, models: MonitorModels) -> None:
        self.monitor = OnlineMonitor(models, sorted(SCORERS), solver=SolverConfig())
        self.scores: dict[str, dict[str, list[float]]] = {}
        self.seconds = 0.0
        """Spent in the scorers this rollout."""

    def reset(self, scenario: Scenario) -> None:
        self.monitor.reset()
        self.scores = {s: {v: [] for v in CAMERA_NAMES} for s in SCORERS}
        self.seconds = 0.0

    def before(self, scenario: Scenario, frame: Frame) -> None:
        tokens = frame.tokens
        assert tokens is not None
        models = self.monitor.models
        z = {v: models.latents(v, tokens[i : i + 1])[0] for i, v in enumerate(CAMERA_NAMES)}
        start = time.perf_counter()
        step = self.monitor.update(z, frame.action)
        self.seconds += time.perf_counter() - start
        for s, by_view in step.scores.items():
            for v in CAMERA_NAMES:
                value = by_view[v]
                self.scores[s][v].append(np.nan if value is None else value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="ring_over_post")
    parser.add_argument("--rollouts", type=int, default=6)
    parser.add_argument("--policy", choices=("act", "expert"), default="act")
    parser.add_argument("--monitor", type=Path, help="a trained monitor (default: the task's)")
    parser.add_argument(
        "--before-encoder",
        help="the stepped rollouts' encoder, e.g. dinov2_vits14 (today's before issue 33; "
        "default: the batched rollouts'; fresh models only)",
    )
    add_device_option(parser)
    args = parser.parse_args()
    encoder = Encoder.quiet(device=args.device)
    folder = args.monitor or monitor_dir(args.task, encoder.identity)
    trained = (folder / "monitor.json").exists()
    models = (
        load_models(folder, encoder.identity, encoder.device) if trained else fresh_models(encoder)
    )
    before = (
        Encoder.quiet(args.before_encoder, device=args.device) if args.before_encoder else encoder
    )
    if trained and before.identity != encoder.identity:
        parser.error("--before-encoder times fresh models only: the trained monitor is another's")
    driver: Driver = PolicyDriver(fresh_policy(encoder)) if args.policy == "act" else ExpertDriver()
    scenario = Scenario(f"{args.task}/nominal")
    stepped, batched, steps, steps_before, gaps = [], [], [], [], []
    scoring: dict[str, list[float]] = {"stepped": [], "batched": []}
    for seed in range(args.rollouts):
        hook = SteppedScoring(models)
        start = time.perf_counter()
        rollout(scenario, seed, driver, encoder=before, hooks=[hook])
        stepped.append(time.perf_counter() - start)
        steps_before.append(len(hook.scores["wm-nc"]["wrist"]))
        start = time.perf_counter()
        result = study_rollout(scenario, seed, driver, encoder, models)
        batched.append(time.perf_counter() - start)
        steps.append(len(result.actions))
        scoring["stepped"].append(hook.seconds)
        start = time.perf_counter()  # the batched scoring alone, done again
        with torch_threads(1):
            rollout_scores(models, result.latents, result.actions)
        scoring["batched"].append(time.perf_counter() - start)
        if before is not encoder:  # other features: other scores
            continue
        for s in SCORERS:
            for v in CAMERA_NAMES:
                old, new = np.array(hook.scores[s][v]), result.scores[s][v]
                assert len(old) == len(new), (s, v, len(old), len(new))
                gaps.append(np.nanmax(np.abs(new - old) / np.maximum(np.abs(old), 1e-6)))
    scenario.close()
    torch.set_num_threads(1)
    print(describe(str(encoder.device)))
    weights = f"monitor {folder}" if trained else "monitor of the default size, fresh weights"
    policy = "the scripted expert" if args.policy == "expert" else "a fresh default-size policy"
    print(f"encoder {encoder.identity}; {weights}; {policy} drives {args.task}/nominal")
    if before is not encoder:
        print(f"the stepped rollouts' encoder: {before.identity}")
    print(f"{args.rollouts} rollouts of {int(np.median(steps))} steps (median), one torch thread")
    print(
        "\n| scoring | s per rollout | s per step | rollouts per hour | of which scoring, s per "
        "step |\n|---|---|---|---|---|"
    )
    for name, times, key, lengths in (
        ("every scorer at every step", stepped, "stepped", steps_before),
        ("batched after", batched, "batched", steps),
    ):
        per_step = np.median(np.array(times) / np.array(lengths))
        median, score = float(np.median(times)), np.median(np.array(scoring[key]) / lengths)
        print(f"| {name} | {median:.2f} | {per_step:.3f} | {3600 / median:.0f} | {score:.3f} |")
    ratio = float(np.median(np.array(stepped) / np.array(batched)))
    print(f"\nspeed-up (median of per-seed ratios): {ratio:.2f}x")
    if gaps:
        print(f"largest relative score difference, batched against stepped: {max(gaps):.2e}")


if __name__ == "__main__":
    main()
