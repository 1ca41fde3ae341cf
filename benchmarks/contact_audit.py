"""Where the scripted expert's instrument touches the scene and where its joints chatter, per task
and mode, at physics resolution (`scenarios.contact`).

    .venv/bin/python benchmarks/contact_audit.py [--nominal 50] [--per-mode 20] [--task T ...]
        [--noise 0.002]

For the nominal episodes (seeds 0, 1, ...) and each failure mode's: the episodes with an
unintended instrument contact (an instrument link on anything but the fingers on the task's object),
the physics steps in such contact (median and largest over the episodes that had one), the links
that touched, the smallest distance of the shaft and the wrist's clevis from anything (5 mm:
farther), the episodes in which a joint chatters and which joints, the expert's successes, and
the seeds flagged. `--noise` audits the demonstrations' executed-action noise (DART) instead of
the plain expert. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np
from machine import describe
from tqdm import tqdm

from lab.episode import ExpertDriver, Frame, Hook, rollout
from scenarios import Scenario
from scenarios.action_noise import ActionNoise
from scenarios.base import TASKS
from scenarios.contact import ContactLog
from scenarios.scenario import failure_names


class Audit(Hook):
    """Keeps a `ContactLog` of every episode it sees."""

    def __init__(self) -> None:
        self.log: ContactLog | None = None

    def reset(self, scenario: Scenario) -> None:
        assert scenario.world is not None
        self.log = ContactLog(scenario.task)
        scenario.world.substep_hooks.append(self.log.record)

    def before(self, scenario: Scenario, frame: Frame) -> None:
        """Nothing to keep before the step."""


def audit(name: str, seeds: range, noise: ActionNoise | None) -> list[dict]:
    """One row per seed: contact steps, links touched, chattering joints, success."""
    scenario, audit_hook, rows = Scenario(name), Audit(), []
    try:
        for seed in tqdm(seeds, desc=name, leave=False):
            outcome = rollout(
                scenario, seed, ExpertDriver(), hooks=[audit_hook], noise=noise, images=False
            )
            log = audit_hook.log
            assert log is not None
            rows.append(
                {
                    "seed": seed,
                    "contact_steps": log.contact_steps,
                    "touched": log.touched(),
                    "chatter": log.chattering_joints(),
                    "clearance": min(log.clearance),
                    "success": bool(outcome.flags["success"]),
                }
            )
    finally:
        scenario.close()
    return rows


def row(mode: str, rows: list[dict]) -> str:
    touching = [r for r in rows if r["contact_steps"]]
    chattering = [r for r in rows if r["chatter"]]
    steps = [r["contact_steps"] for r in touching]
    links: Counter[str] = sum((r["touched"] for r in rows), Counter())
    joints = Counter(j for r in chattering for j in r["chatter"])
    flagged = sorted({r["seed"] for r in touching + chattering})
    nearest = 1000 * min(r["clearance"] for r in rows)
    shown = ", ".join(map(str, flagged[:12])) + (" ..." if len(flagged) > 12 else "")
    return (
        f"| {mode} | {len(rows)} | {len(touching)} | "
        f"{f'{np.median(steps):.0f} ({max(steps)})' if steps else '-'} | "
        f"{', '.join(f'{k} {v}' for k, v in links.most_common()) or '-'} | {nearest:.1f} | "
        f"{len(chattering)} | "
        f"{', '.join(f'{k} {v}' for k, v in joints.most_common()) or '-'} | "
        f"{sum(r['success'] for r in rows)}/{len(rows)} | {shown or '-'} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nominal", type=int, default=50, help="nominal seeds per task")
    parser.add_argument(
        "--per-mode", type=int, default=20, help="seeds per failure mode (0: nominal only)"
    )
    parser.add_argument("--noise", type=float, default=0.0, help="DART noise std (m), 0: none")
    parser.add_argument(
        "--task", action="append", choices=TASKS.names(), help="only these tasks (repeatable)"
    )
    args = parser.parse_args()
    noise = ActionNoise(args.noise) if args.noise > 0.0 else None
    start = time.time()
    print(describe())
    print(
        "\n| task / mode | episodes | with unintended contact | contact steps, median (max) "
        "| links touched (steps) | shaft and clevis clearance, min mm | with chatter "
        "| joints chattering (episodes) | expert success | seeds flagged |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for task in args.task or TASKS.names():
        nominal = audit(f"{task}/nominal", range(args.nominal), noise)
        print(row(f"{task}/nominal", nominal), flush=True)
        for mode in failure_names(task) if args.per_mode else []:
            print(row(f"{task}/{mode}", audit(f"{task}/{mode}", range(args.per_mode), noise)))
    print(f"\n{time.time() - start:.0f} s")


if __name__ == "__main__":
    main()
