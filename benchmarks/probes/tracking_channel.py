"""Does the arm's tracking error (`monitor.tracking`) see the failures, and never the successes?
The expert drives every task; no encoder, no monitor, nothing stored.

    .venv/bin/python benchmarks/probes/tracking_channel.py [--tasks needle_pickup,...]
        [--reference 19] [--calibration 19] [--held-out 40] [--per-mode 10] [--alpha 0.05]

Per task: the per-joint scale is fitted on `--reference` successes (seeds from
`REFERENCE_SEEDS`), the threshold on the episode peaks of `--calibration` successes
(`CALIBRATION_SEEDS`: `tracking_threshold`, their conformal threshold, at least twice the
reference scale), as `twin calibrate` does for the world model's scores. Prints the false
alarms on `--held-out` successes (`NOMINAL_SEEDS`), and per failure mode (the offline study's
seeds) how many of `--per-mode` failed episodes the channel raises on at or after the onset, the
median seconds from the onset to that alarm, how many raise before the onset, and how many the
watchdog's tracking check at the real dVRK's tolerance raises on (`TrackingWatch`: a joint off
its own setpoint). Nothing is written.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from lab.defaults import (
    ALPHA,
    CALIBRATION_SEEDS,
    FAILURE_SEEDS,
    MODE_SEED_STRIDE,
    NOMINAL_SEEDS,
    REFERENCE_SEEDS,
)
from lab.episode import ExpertDriver, TrackingKeeper, rollout
from lab.tables import markdown_table
from monitor.tracking import TrackingScale, tracking_errors, tracking_threshold
from scenarios import Scenario
from scenarios.base import TASKS
from scenarios.scenario import failure_names
from twin.constants import CONTROL_PERIOD

Episode = tuple[np.ndarray, int, bool]
"""An episode's tracking errors `(T, 6)`, its failure's onset (-1: none) and whether the
watchdog's tracking check (a joint off its setpoint beyond the dVRK's tolerance) alarmed."""


def episodes(name: str, first: int, count: int, success: bool) -> list[Episode]:
    """`count` of the expert's episodes of `name` from seed `first` that succeeded (or failed),
    trying at most 3 * `count` seeds."""
    scenario, kept = Scenario(name), TrackingKeeper()
    out: list[Episode] = []
    try:
        for seed in range(first, first + 3 * count):
            if len(out) == count:
                break
            outcome = rollout(scenario, seed, ExpertDriver(), hooks=[kept], images=False)
            if bool(outcome.flags["success"]) != success:
                continue
            errors = tracking_errors(np.stack(kept.commanded), np.stack(kept.measured))
            onset = -1 if outcome.failure_onset is None else outcome.failure_onset
            out.append((errors, onset, kept.watchdog is not None))
    finally:
        scenario.close()
    return out


def task_rows(task: str, args: argparse.Namespace) -> list[list[object]]:
    reference = episodes(task, REFERENCE_SEEDS, args.reference, True)
    scale = TrackingScale.fit([errors for errors, _, _ in reference])
    calibration = episodes(task, CALIBRATION_SEEDS, args.calibration, True)
    threshold = tracking_threshold(
        [np.nanmax(scale.score(errors)) for errors, _, _ in calibration], args.alpha
    )
    held = episodes(task, NOMINAL_SEEDS, args.held_out, True)
    alarms = sum(np.nanmax(scale.score(errors)) > threshold for errors, _, _ in held)
    stopped = sum(watchdog for _, _, watchdog in held)
    rows: list[list[object]] = [
        [task, "no failure (false alarms)", f"{alarms}/{len(held)}", "-", "-", f"{stopped}"]
    ]
    for k, mode in enumerate(failure_names(task)):
        failed = episodes(
            f"{task}/{mode}", FAILURE_SEEDS + MODE_SEED_STRIDE * k, args.per_mode, False
        )
        delays, early = [], 0
        for errors, onset, _ in failed:
            above = np.flatnonzero(np.nan_to_num(scale.score(errors), nan=-np.inf) > threshold)
            early += int(len(above) > 0 and onset >= 0 and above[0] < onset)
            after = above[above >= onset] if onset >= 0 else above[:0]
            if len(after):
                delays.append((after[0] - onset) * CONTROL_PERIOD)
        rows.append(
            [
                task,
                mode,
                f"{len(delays)}/{len(failed)}",
                f"{np.median(delays):.1f} s" if delays else "-",
                f"{early}",
                f"{sum(watchdog for _, _, watchdog in failed)}",
            ]
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=",".join(TASKS.names()))
    parser.add_argument("--reference", type=int, default=19)
    parser.add_argument("--calibration", type=int, default=19)
    parser.add_argument("--held-out", type=int, default=40)
    parser.add_argument("--per-mode", type=int, default=10)
    parser.add_argument("--alpha", type=float, default=ALPHA)
    args = parser.parse_args()
    start = time.time()
    header = ["task", "failure mode", "raised at or after the onset", "median delay", "before it"]
    header.append("watchdog (dVRK tolerance)")
    rows = [row for task in args.tasks.split(",") for row in task_rows(task, args)]
    print(f"machine: {platform.node()}; the expert driving; alpha {args.alpha}")
    print(f"{time.time() - start:.0f} s\n")
    print("\n".join(markdown_table(header, rows)))


if __name__ == "__main__":
    main()
