"""Study rollouts per hour on this machine: every scorer stepped at every control step (the
`OnlineMonitor`, as study rollouts ran until issue 33) against the rollout's latents kept and all
scorers run on the whole rollout in batches once it is over (`lab.studies.rollouts.study_rollout`).

    .venv/bin/python benchmarks/study_throughput.py [--task ring_over_post] [--rollouts 6]
        [--policy act|expert] [--monitor DIR]

Both ways run the same nominal seeds one after the other in this process on one torch thread, as
a study's workers do, so the ratio is measured in one run. The task's monitor is used when it is
built (or `--monitor DIR`); otherwise the monitor's models have the default size and fresh weights,
and with `--policy act` the policy too (speed does not depend on the weights). Prints the CPU, the
encoder, seconds per rollout and per step (medians), rollouts per hour, the ratio, and how far the
batched scores are from the stepped ones.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from machine import add_device_option, describe
from policy_latency import fresh_policy

from lab.episode import Driver, ExpertDriver, Frame, Hook, PolicyDriver, rollout
from lab.paths import monitor_dir
from lab.pool import torch_threads
from lab.studies.rollouts import rollout_scores, study_rollout
from lab.train.monitor import train_monitor_models
from monitor.artifacts import load_models
from monitor.online import OnlineMonitor
from monitor.scoring import SCORERS, MonitorModels, SolverConfig
from monitor.train import MonitorData, MonitorTrainConfig
from monitor.world_model import WorldModelConfig
from scenarios import Scenario
from twin.constants import CAMERA_NAMES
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


def fresh_models(encoder: Encoder) -> MonitorModels:
    """The monitor's four models at their default sizes with fresh weights (no training step),
    on the encoder's device."""
    rng = np.random.default_rng(0)
    features = {
        v: rng.standard_normal((32, *encoder.grid, encoder.dim)).astype(np.float32)
        for v in CAMERA_NAMES
    }
    data = MonitorData(features, np.zeros((32, 7), np.float32), np.zeros(32, np.int64))
    untrained = MonitorTrainConfig(vae_steps=0, world_model_steps=0, logpzo_steps=0, rnd_steps=0)
    models, _ = train_monitor_models(data, encoder, WorldModelConfig(), untrained)
    return models


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="ring_over_post")
    parser.add_argument("--rollouts", type=int, default=6)
    parser.add_argument("--policy", choices=("act", "expert"), default="act")
    parser.add_argument("--monitor", type=Path, help="a trained monitor (default: the task's)")
    add_device_option(parser)
    args = parser.parse_args()
    encoder = Encoder.quiet(device=args.device)
    folder = args.monitor or monitor_dir(args.task, encoder.identity)
    trained = (folder / "monitor.json").exists()
    models = (
        load_models(folder, encoder.identity, encoder.device) if trained else fresh_models(encoder)
    )
    driver: Driver = PolicyDriver(fresh_policy(encoder)) if args.policy == "act" else ExpertDriver()
    scenario = Scenario(f"{args.task}/nominal")
    stepped, batched, steps, gaps = [], [], [], []
    scoring: dict[str, list[float]] = {"stepped": [], "batched": []}
    for seed in range(args.rollouts):
        hook = SteppedScoring(models)
        start = time.perf_counter()
        rollout(scenario, seed, driver, encoder=encoder, hooks=[hook])
        stepped.append(time.perf_counter() - start)
        start = time.perf_counter()
        result = study_rollout(scenario, seed, driver, encoder, models)
        batched.append(time.perf_counter() - start)
        steps.append(len(result.actions))
        scoring["stepped"].append(hook.seconds)
        start = time.perf_counter()  # the batched scoring alone, done again
        with torch_threads(1):
            rollout_scores(models, result.latents, result.actions)
        scoring["batched"].append(time.perf_counter() - start)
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
    print(f"{args.rollouts} rollouts of {int(np.median(steps))} steps (median), one torch thread")
    print(
        "\n| scoring | s per rollout | s per step | rollouts per hour | of which scoring, s per "
        "step |\n|---|---|---|---|---|"
    )
    for name, times, key in (
        ("every scorer at every step", stepped, "stepped"),
        ("batched after", batched, "batched"),
    ):
        per_step = np.median(np.array(times) / np.array(steps))
        median, score = float(np.median(times)), np.median(np.array(scoring[key]) / steps)
        print(f"| {name} | {median:.2f} | {per_step:.3f} | {3600 / median:.0f} | {score:.3f} |")
    ratio = float(np.median(np.array(stepped) / np.array(batched)))
    print(f"\nspeed-up (median of per-seed ratios): {ratio:.2f}x")
    print(f"largest relative score difference, batched against stepped: {max(gaps):.2e}")


if __name__ == "__main__":
    main()
