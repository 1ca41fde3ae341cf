"""How well the monitor's progress estimate (`monitor.progress`) follows a rollout: on a task's
stored study rollouts (nothing is simulated), the correlation of each successful rollout's
estimated progress with its normalised step index, and the mean absolute difference between them.

    .venv/bin/python benchmarks/progress_tracking.py --task TASK [--encoder NAME] [--policy expert]

Needs the monitor (its `progress.npz`, written by `twin calibrate` or a study) and a study's
rollouts (`twin study offline`). Prints one line per rollout set and a summary: median and worst.
"""

from __future__ import annotations

import argparse

import numpy as np
from machine import describe

from lab.paths import RUNS, monitor_dir, slug
from lab.rollouts.progress import load_progress
from lab.rollouts.store import Rollout
from monitor.progress import progress_features, time_in_task
from twin.device import resolve_device
from twin.encoder import Encoder, default_encoder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--encoder", help="(unset: the CPU's default encoder)")
    parser.add_argument("--policy", default="expert", help="whose rollouts: expert or act")
    args = parser.parse_args()
    name = args.encoder or default_encoder(resolve_device("cpu"))
    identity = Encoder.quiet(name).identity
    model, _ = load_progress(monitor_dir(args.task, identity))
    root = RUNS / "study" / args.task / slug(identity)  # a key per weights: <policy>_monitor@...
    paths = sorted(root.glob(f"{args.policy}_*/rollouts/{args.task}__nominal/*.npz"))
    corr, error = [], []
    for path in paths:
        rollout = Rollout.load(path)
        if not rollout.success:
            continue
        progress = model.predict(progress_features(rollout.latents, rollout.actions))
        t = time_in_task(len(progress))
        corr.append(float(np.corrcoef(progress, t)[0, 1]))
        error.append(float(np.abs(progress - t).mean()))
    print(describe())
    print(f"{args.task}, {identity}, {len(corr)} successful nominal rollouts of {args.policy}")
    print(f"correlation with the step index: median {np.median(corr):.3f}, worst {min(corr):.3f}")
    print(
        f"mean |progress - step / last step|: median {np.median(error):.3f}, worst {max(error):.3f}"
    )


if __name__ == "__main__":
    main()
