"""Where the policy puts the jaws when it closes them, and where it lets the object go: the grasp
and placement errors of DINOv2-ACT.

    .venv/bin/python benchmarks/probes/policy_grasp_error.py --task ring_over_post [--episodes 10]
        [--seed S] [--expert] [--policy-dir DIR] [--holdout DIR] [--holdout-episodes 10] [--trace]

Open loop, on held-out expert demonstrations (recorded into --holdout first if missing, seeds from
50000): the tool-tip position of the action the policy predicts for the expert's closing step, from
the chunk it predicts at frame 0 (the arm still at its start pose, so only the views tell where the
object is) and at 5 steps before closing (the arm already on its way), against the expert's. Closed
loop, on the evaluation seeds of `twin eval policy --seed S` (one torch thread, as there, so the
outcomes are the evaluation's): the horizontal distance of the tool tip from the task's nominal
grasp point when the policy first commands the jaw closed (the ring's expert grasps anywhere within
2.4 mm along the rim of it, so up to 2.4 mm there is by design), its part across the rim (signed,
outwards positive; a finger lands on the object when it is too large), the tip's horizontal
distance from the object's centre (`from centre`: the needle's arc centre, 8 mm inside the arc's
middle, or the ring's centre; a policy that sees where the object is but not how it is turned
closes there, where the grasp points of all headings average), the tip's height above the
point (`tip height`; the expert closes 4.3-5.7 mm above it) and the angle
between the jaws' closing plane and the object's tangent there (`jaw yaw error`; the expert's is
0); for a task with a placement goal (`Task.goal_offset`), the object's horizontal distance from
its goal and its height above it when the grasp first lets go (`--expert` measures the scripted
expert the same way). `--trace` adds every step of every closed-loop episode: jaw command, held,
the tip's distance from the grasp point and height above it, the object's distance from its goal
and height above it. `--holdout-episodes 0` leaves the open-loop part out. Prints markdown tables,
errors in mm.
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import numpy as np
import torch

from lab.data.datasets import load_demonstrations
from lab.data.recording import record
from lab.defaults import EVAL_SEEDS
from lab.episode import ExpertDriver, Frame, Hook, PolicyDriver, rollout
from lab.paths import policy_dir
from lab.tables import markdown_table
from policy.dino_act import LoadedPolicy, load_policy
from policy.train import Demonstrations
from scenarios import Scenario
from scenarios.grasp import CLOSE_BELOW
from twin.encoder import Encoder
from twin.kinematics import Kinematics

HOLDOUT_SEEDS = 50_000
LEAD = 5


def tip(kinematics: Kinematics, action: np.ndarray) -> np.ndarray:
    return kinematics.fk(np.asarray(action[:6], dtype=np.float64))[:3, 3]


def open_loop(loaded: LoadedPolicy, demos: Demonstrations, kinematics: Kinematics) -> dict:
    """Median tip error (mm) at the expert's closing step, predicted from frame 0 and from
    `LEAD` steps before closing."""
    chunk_size = loaded.policy.config.chunk_size
    errors: dict[str, list[float]] = {"frame 0": [], f"{LEAD} steps before closing": []}
    for episode in np.unique(demos.episodes):
        frames = np.flatnonzero(demos.episodes == episode)
        close = int(np.argmax(demos.actions[frames, 6] < CLOSE_BELOW))
        for name, start in zip(errors, (0, close - LEAD), strict=True):
            if not 0 <= close - start < chunk_size:
                continue
            batch = loaded.preprocessor(demos.batch(np.array([frames[start]]), chunk_size))
            with torch.no_grad():
                chunk = loaded.postprocessor(loaded.policy.predict_action_chunk(batch))
            predicted = chunk.numpy()[0, close - start]
            expert = demos.actions[frames[close]]
            error = tip(kinematics, predicted) - tip(kinematics, expert)
            errors[name].append(float(np.linalg.norm(error)) * 1e3)
    return errors


class GraspWatch(Hook):
    """Where the jaw first closes and where the object is let go, and every step's trace, for one
    row per episode (`rows`: tuples of the trace as in `TRACE_COLUMNS`)."""

    def __init__(self) -> None:
        self.rows: list[dict] = []

    def reset(self, scenario: Scenario) -> None:
        point, tangent = scenario.task.grasp_point()
        outwards = np.cross(tangent, [0.0, 0.0, 1.0]) / np.linalg.norm(tangent)
        centre = scenario.task.object_position()
        if np.dot(outwards[:2], point[:2] - centre[:2]) < 0:
            outwards = -outwards
        self.point, self.tangent, self.outwards, self.centre = point, tangent, outwards, centre
        row: dict = {"seed": scenario.seed, "step": None, "xy": np.nan, "across": np.nan}
        row.update(centre=np.nan, height=np.nan, yaw=np.nan, release=None)
        row.update(goal_xy=np.nan, goal_height=np.nan, trace=[])
        self.rows.append(row)
        self.held = False

    def before(self, scenario: Scenario, frame: Frame) -> None:
        row, point, tangent = self.rows[-1], self.point, self.tangent
        if row["step"] is None and frame.action[6] < CLOSE_BELOW:
            assert scenario.world is not None
            pose = scenario.world.psm.measured_cp()
            offset = pose[:3, 3] - point
            along = abs(float(np.dot(pose[:3, 0], tangent))) / np.linalg.norm(tangent)
            row.update(
                step=frame.step,
                xy=float(np.linalg.norm(offset[:2])) * 1e3,
                across=float(np.dot(offset, self.outwards)) * 1e3,
                centre=float(np.linalg.norm(pose[:2, 3] - self.centre[:2])) * 1e3,
                height=float(offset[2]) * 1e3,
                yaw=float(np.degrees(np.arccos(min(along, 1.0)))),
            )

    def after(self, scenario: Scenario, frame: Frame) -> None:
        row = self.rows[-1]
        let_go = self.held and not scenario.task.grasp.held
        self.held = scenario.task.grasp.held
        goal = scenario.task.goal_offset()
        if let_go and row["release"] is None and goal is not None:
            row.update(
                release=scenario.steps,
                goal_xy=float(np.linalg.norm(goal[:2])) * 1e3,
                goal_height=float(goal[2]) * 1e3,
            )
        goal = np.full(3, np.nan) if goal is None else goal * 1e3
        assert scenario.world is not None
        tip_now = (scenario.world.psm.measured_cp()[:3, 3] - self.point) * 1e3
        row["trace"].append(
            (
                scenario.steps,
                float(frame.action[6]),
                self.held,
                float(np.linalg.norm(tip_now[:2])),
                float(tip_now[2]),
                float(np.linalg.norm(goal[:2])),
                float(goal[2]),
            )
        )


def closed_loop(
    loaded: LoadedPolicy, encoder: Encoder, task: str, seeds: range, expert: bool
) -> list[dict]:
    """One row per seed: where the jaw first closed and where the object was let go, the
    outcome flags, and the per-step trace (`row["trace"]`: tuples as in `TRACE_COLUMNS`)."""
    driver = ExpertDriver() if expert else PolicyDriver(loaded)
    scenario = Scenario(f"{task}/nominal")
    watch = GraspWatch()
    try:
        for seed in seeds:
            outcome = rollout(
                scenario, seed, driver, encoder=None if expert else encoder, hooks=[watch]
            )
            watch.rows[-1].update(outcome.flags)
    finally:
        scenario.close()
    return watch.rows


TRACE_COLUMNS = [
    "step",
    "jaw command (rad)",
    "held",
    "tip from grasp point (mm)",
    "tip above it (mm)",
    "object from goal (mm)",
    "object above goal (mm)",
]


def print_trace(row: dict) -> None:
    print(f"\nseed {row['seed']}: after every step\n")
    cells = [
        (step, f"{jaw:.2f}", held, *(f"{mm:.1f}" for mm in millimetres))
        for step, jaw, held, *millimetres in row["trace"]
    ]
    print("\n".join(markdown_table(TRACE_COLUMNS, cells)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="ring_over_post")
    parser.add_argument("--policy-dir", type=Path, help="policy folder (default: the task's)")
    parser.add_argument("--episodes", type=int, default=10, help="closed-loop episodes")
    parser.add_argument("--holdout", type=Path, help="held-out demonstrations (default: runs/)")
    parser.add_argument("--holdout-episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0, help="as in twin eval policy")
    parser.add_argument("--expert", action="store_true", help="closed loop: the expert drives")
    parser.add_argument("--trace", action="store_true", help="print every closed-loop step")
    args = parser.parse_args()
    encoder = Encoder.quiet()
    loaded = load_policy(
        args.policy_dir or policy_dir(args.task, encoder.identity), encoder.identity
    )
    errors: dict[str, list[float]] = {}
    if args.holdout_episodes > 0:
        holdout = args.holdout or Path("runs") / "holdout" / f"{args.task}_nominal"
        if not (holdout / "meta" / "info.json").exists():
            record(f"{args.task}/nominal", holdout, args.holdout_episodes, seed=HOLDOUT_SEEDS)
        errors = open_loop(loaded, load_demonstrations(holdout, encoder), Kinematics())
    seeds = range(EVAL_SEEDS + args.seed, EVAL_SEEDS + args.seed + args.episodes)
    rows = closed_loop(loaded, encoder, args.task, seeds, args.expert)

    threads = torch.get_num_threads()
    print(f"\n{args.task}, encoder {encoder.identity}, {platform.node()}, {threads} threads")
    print(f"policy trained on {loaded.meta.get('episodes')} demonstrations\n")
    if errors:
        print(
            "| open loop: predicted from | held-out episodes | median tip error at closing (mm) |"
        )
        print("|---|---|---|")
        for name, values in errors.items():
            print(f"| {name} | {len(values)} | {np.median(values):.1f} |")
    columns = ["seed", "closes at step", "xy error (mm)", "across the rim (mm)", "from centre (mm)"]
    columns += ["tip height (mm)"]
    columns += ["jaw yaw error (deg)", "lets go at step", "from goal (mm)", "above goal (mm)"]
    columns += ["grasped", "success"]
    print(f"\nclosed loop, {'expert' if args.expert else 'policy'} driving")
    print("\n| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for row in rows:
        print(
            f"| {row['seed']} | {row['step']} | {row['xy']:.1f} | {row['across']:.1f} | "
            f"{row['centre']:.1f} | {row['height']:.1f} | "
            f"{row['yaw']:.0f} | {row['release']} | {row['goal_xy']:.1f} | "
            f"{row['goal_height']:.1f} | {row['grasped']} | {row['success']} |"
        )
    if args.trace:
        for row in rows:
            print_trace(row)
    success = sum(row["success"] for row in rows)
    print(
        f"\nclosed loop: median grasp xy error {np.nanmedian([r['xy'] for r in rows]):.1f} mm "
        f"({np.nanmedian([r['centre'] for r in rows]):.1f} mm from the object's centre), "
        f"median distance from the goal when letting go "
        f"{np.nanmedian([r['goal_xy'] for r in rows]):.1f} mm, success {success}/{len(rows)}"
    )


if __name__ == "__main__":
    main()
