"""The watchdog's frozen-camera check (`intervene.supervisor.FrozenViews`) on the scripted
expert's episodes: alarms on nominal and failure seeds (false ones) and on the sensing failures
(`FailureMode.sensing`, e.g. `shunt_insertion/camera_freeze`), with the frames from the onset to
the alarm.

    .venv/bin/python benchmarks/frozen_views.py --nominal 10 --per-mode 5 --sensing 10

Prints a markdown table. The episodes render both views (no encoder, no monitor); seeds from
`--first-seed` on.
"""

from __future__ import annotations

import argparse
import statistics
import time

from machine import describe
from tqdm import tqdm

from intervene.supervisor import FrozenViews
from lab.episode import ExpertDriver, Frame, Hook, rollout
from scenarios.base import FAILURES, TASKS
from scenarios.scenario import Scenario, failure_names
from twin.constants import OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE


class ViewsWatch(Hook):
    """Applies the check to every frame; keeps the first alarm's step and the longest run of
    frames with unchanged views."""

    def reset(self, scenario: Scenario) -> None:
        self.check, self.longest = FrozenViews(), 0
        self.alarm: int | None = None

    def before(self, scenario: Scenario, frame: Frame) -> None:
        views = [frame.observation[OBS_IMAGE_FIXED], frame.observation[OBS_IMAGE_WRIST]]
        reason = self.check.update(views, frame.observation[OBS_STATE][:6])
        self.longest = max(self.longest, self.check.still)
        if reason is not None and self.alarm is None:
            self.alarm = frame.step


def row(name: str, seeds: range) -> str:
    """One table row: the alarms on `name`'s seeds and how long after the onset they came."""
    scenario, watch = Scenario(name), ViewsWatch()
    alarms, longest, delays = 0, 0, list[int]()
    try:
        for seed in tqdm(seeds, desc=name, leave=False):
            onset = rollout(scenario, seed, ExpertDriver(), hooks=[watch]).failure_onset
            longest = max(longest, watch.longest)
            if watch.alarm is not None:
                alarms += 1
                if onset is not None:
                    delays.append(watch.alarm - onset)
    finally:
        scenario.close()
    delay = f"{statistics.median(delays):.0f} ({min(delays)}-{max(delays)})" if delays else "-"
    return f"| {name} | {len(seeds)} | {alarms}/{len(seeds)} | {delay} | {longest} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nominal", type=int, default=10, help="nominal seeds per task")
    parser.add_argument("--per-mode", type=int, default=5, help="seeds per failure mode")
    parser.add_argument("--sensing", type=int, default=10, help="seeds per sensing failure")
    parser.add_argument("--first-seed", type=int, default=1000, help="the first seed of a row")
    parser.add_argument(
        "--task", action="append", choices=TASKS.names(), help="only these tasks (repeatable)"
    )
    args = parser.parse_args()
    first, start = args.first_seed, time.time()
    print(describe())
    check = FrozenViews()
    print(f"FrozenViews(frames={check.frames}, motion={check.motion})")
    print(
        "| scenario | seeds | alarms | frames from onset to alarm, median (range) "
        "| longest run of frames with both views unchanged |"
    )
    print("|---|---|---|---|---|")
    for task in args.task or TASKS.names():
        print(row(f"{task}/nominal", range(first, first + args.nominal)), flush=True)
        for failure in failure_names(task):
            count = args.sensing if FAILURES.get(f"{task}/{failure}").sensing else args.per_mode
            print(row(f"{task}/{failure}", range(first, first + count)), flush=True)
    print(f"\ntotal time {time.time() - start:.0f} s")


if __name__ == "__main__":
    main()
