"""Is the world model trained long enough? WM-NC of a study, rescored after training the
monitor's world model on for more steps.

    .venv/bin/python benchmarks/monitor_training_length.py --task ring_over_post
        [--per-mode 5] [--nominal 10] [--calibration 19] [--steps 3000 4500] [--alpha 0.05]

Takes the default policy's and monitor's study rollouts (`twin study offline` with the same
`--per-mode` and `--nominal` must have run: nothing is simulated here, the VAEs and so the
rollouts' latents stay as they are), continues training the monitor's world model on the same
demonstrations with the same settings until each total of `--steps` (the optimiser restarts from
the saved weights), and after each rescores every rollout with WM-NC (the default solver),
recalibrates on the calibration successes and prints, per total of steps, the training loss
(flow matching plus the auxiliary head, both views; mean of the last 100 steps), the
thresholds, the false alarms on the held-out successes and the detections per failure mode. The
first row is the monitor as saved. Nothing is written.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np
from machine import describe
from tqdm import tqdm

from lab.defaults import ALPHA, CALIBRATION_EPISODES
from lab.rollouts.progress import monitor_demo_latents
from lab.rollouts.setup import StudySetup
from lab.rollouts.store import Rollout
from lab.rollouts.study import StudyRollouts
from lab.studies.ablation import rescored_peaks
from lab.tables import markdown_table
from monitor.calibration import conformal_threshold
from monitor.train import MonitorTrainConfig, train_world_model
from monitor.world_model import FlowWorldModel
from twin.constants import CAMERA_NAMES
from twin.encoder import Encoder


def peaks(world_model: FlowWorldModel, setup: StudySetup, rollouts: list[Rollout]) -> np.ndarray:
    """WM-NC episode peaks `(R, 2)` (views in `CAMERA_NAMES` order) with `world_model`."""
    models = replace(setup.models, world_model=world_model)
    return np.array(
        [
            [rescored_peaks(models, r, "wm-nc")[v] for v in CAMERA_NAMES]
            for r in tqdm(rollouts, desc="rescoring", unit="rollout")
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="ring_over_post")
    parser.add_argument("--per-mode", type=int, default=5)
    parser.add_argument("--nominal", type=int, default=10)
    parser.add_argument("--calibration", type=int, default=CALIBRATION_EPISODES)
    parser.add_argument("--steps", type=int, nargs="+", default=[3000, 4500])
    parser.add_argument("--alpha", type=float, default=ALPHA)
    args = parser.parse_args()
    encoder = Encoder.quiet()
    setup = StudySetup.build(args.task, encoder, "act")
    meta = json.loads((setup.monitor_dir / "monitor.json").read_text())
    done = int(meta["train"]["world_model_steps"])
    if sorted(args.steps) != args.steps or args.steps[0] <= done:
        parser.error(f"--steps must increase, from above the saved model's {done}")
    study = StudyRollouts.stored(setup, args.per_mode, args.nominal, args.calibration)
    train = MonitorTrainConfig(**meta["train"])
    latents, actions, episodes = monitor_demo_latents(
        setup.monitor_dir, setup.encoder, setup.models.vaes
    )
    modes = list(study.failures)
    rollouts = [*study.calibration, *study.held_out, *study.failed]
    n_cal, n_held = len(study.calibration), len(study.held_out)
    mode_of = [m for m in modes for _ in study.failures[m][0]]

    world_model = setup.models.world_model
    saved_log = [
        json.loads(line)
        for line in (setup.monitor_dir / "train_log.jsonl").read_text().splitlines()
    ]
    curve = [r["loss"] for r in saved_log if r["stage"] == "world model"]
    rng = np.random.default_rng(train.seed + 1)
    header = ["world-model steps", "training s", "loss (last 100 steps)"]
    header += [f"threshold {v}" for v in CAMERA_NAMES]
    header += [f"false alarms {v}" for v in CAMERA_NAMES] + [f"FDR {v}" for v in CAMERA_NAMES]
    header += [f"{m} (wrist)" for m in modes]
    wrist = CAMERA_NAMES.index("wrist")
    rows = []
    saved, seconds = done, 0.0
    for total in [saved, *args.steps]:
        if total > done:
            start = time.time()
            world_model, curve = train_world_model(
                latents,
                actions,
                episodes,
                world_model.config,
                replace(train, world_model_steps=total - done),
                rng,
                start=world_model,
            )
            seconds, done = time.time() - start, total
        p = peaks(world_model, setup, rollouts)
        if total == saved:  # its peaks are the ones stored with the rollouts
            stored = np.array([[r.peak("wm-nc", v) for v in CAMERA_NAMES] for r in rollouts])
            print(f"saved model: largest |rescored - stored| peak {np.abs(p - stored).max():.3g}")
        views = range(len(CAMERA_NAMES))
        limits = [conformal_threshold(list(p[:n_cal, j]), args.alpha) for j in views]
        held = p[n_cal : n_cal + n_held]
        failed = p[n_cal + n_held :]
        hits = failed > np.array(limits)[None, :]
        per_mode = [
            f"{sum(h for h, m in zip(hits[:, wrist], mode_of, strict=True) if m == mode)}/"
            f"{mode_of.count(mode)}"
            for mode in modes
        ]
        rows.append(
            [
                str(total),
                f"{seconds:.0f}",
                f"{np.mean(curve[-100:]):.3f}",
                *(f"{x:.0f}" for x in limits),
                *(f"{int((held[:, j] > limits[j]).sum())}/{n_held}" for j in views),
                *(f"{100 * hits[:, j].mean():.1f}%" for j in views),
                *per_mode,
            ]
        )
        print("\n".join(markdown_table(header, rows[-1:])), flush=True)
    print(f"\n{describe()}")
    print(f"encoder {encoder.identity}; monitor {setup.monitor_dir}; rollouts {setup.root}")
    print(
        f"{n_cal} calibration and {n_held} held-out successes, {len(failed)} failed rollouts; "
        f"alpha {args.alpha}\n"
    )
    print("\n".join(markdown_table(header, rows)))


if __name__ == "__main__":
    main()
