"""The parser of every `twin` command: each option with its help and default, each command with
an example (`twin COMMAND --help`)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import twin
from lab.cli import commands
from lab.cli.hardware import add_hardware
from lab.cli.options import (
    Parser,
    add_encoder_options,
    add_modes_option,
    add_policy_option,
    add_settings,
    add_study_options,
    add_training_options,
    add_workers_option,
    alpha_allowed,
)
from lab.cli.values import (
    ensemble_coefficient,
    existing_path,
    intervention_list,
    non_negative_float,
    non_negative_int,
    operator_list,
    output_folder,
    positive_int,
    scenario_name,
    task_name,
)
from lab.defaults import CALIBRATION_EPISODES, EVAL_EPISODES
from lab.settings import OPERATOR_CHOICES, SupervisionSettings


def _command(
    sub: argparse._SubParsersAction,  # type: ignore[type-arg]
    name: str,
    summary: str,
    example: str,
    handler: Callable[[argparse.Namespace], int],
) -> argparse.ArgumentParser:
    parser = sub.add_parser(
        name, help=summary, description=summary, epilog=f"example:\n  {example}"
    )
    parser.set_defaults(handler=handler, usage_error=parser.error)
    return parser


def _add_run(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    run = _command(
        sub,
        "run",
        "one monitored episode with an intervention on alarm, and its run folder",
        "twin run --scenario ring_drop --intervene pause",
        commands.run,
    )
    run.add_argument(
        "--scenario",
        type=scenario_name,
        required=True,
        help="task/failure (e.g. ring_over_post/ring_drop), a task for a nominal run, or a "
        "failure name that only one task has (ring_drop); 'twin list' names them",
    )
    run.add_argument("--seed", type=non_negative_int, default=0, help="the episode's seed")
    add_policy_option(run, "the episode")
    add_settings(run, SupervisionSettings)
    run.add_argument(
        "--operator",
        choices=OPERATOR_CHOICES,
        default="scripted_expert",
        help="who takes over after --intervene handoff",
    )
    run.add_argument(
        "--out",
        type=output_folder,
        metavar="DIR",
        help="run folder (unset: runs/<date>/<time>_...)",
    )
    run.add_argument("--json", action="store_true", help="print metrics.json, not a summary")
    add_encoder_options(run)


def _add_demo(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    demo = _command(
        sub,
        "demo",
        "record episodes of a scenario as a LeRobotDataset",
        "twin demo --task ring_over_post --episodes 50",
        commands.demo,
    )
    demo.add_argument("--task", type=task_name, help="record nominal episodes of this task")
    demo.add_argument(
        "--scenario", type=scenario_name, help="record rollouts of a scenario (task/failure)"
    )
    demo.add_argument("--episodes", type=positive_int, default=50, help="episodes to keep")
    demo.add_argument(
        "--out",
        type=output_folder,
        metavar="DIR",
        help="dataset folder, appended to when it exists (unset: data/demos/<task>_<failure>)",
    )
    demo.add_argument(
        "--seed",
        type=non_negative_int,
        help="first seed to try (unset: one past the last one recorded there)",
    )
    demo.add_argument(
        "--keep",
        choices=("success", "failure", "all"),
        help="outcomes to keep (unset: success, or failure with an injected failure)",
    )
    demo.add_argument(
        "--action-noise-mm",
        type=non_negative_float,
        default=0.0,
        metavar="MM",
        help="execute the expert's targets with a random tool-tip offset of this std (mm), "
        "labelled with the expert's own (DART; for policy training only)",
    )
    add_workers_option(demo, "simulator")


def _add_train(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    train = sub.add_parser("train", help="train the policy or the monitor").add_subparsers(
        dest="what", metavar="WHAT", parser_class=Parser, required=True
    )
    policy = _command(
        train,
        "policy",
        "train DINOv2-ACT on expert demonstrations",
        "twin train policy --task ring_over_post",
        commands.train_policy,
    )
    add_training_options(policy, "policy folder (unset: artifacts/policy/<task>/<encoder>)")
    policy.add_argument(
        "--steps", type=positive_int, metavar="N", help="training steps (unset: 6000)"
    )
    policy.add_argument("--batch-size", type=positive_int, metavar="N", help="(unset: 16)")
    policy.add_argument(
        "--seed", type=non_negative_int, default=0, help="the (first) training's seed"
    )
    policy.add_argument(
        "--members",
        type=positive_int,
        metavar="N",
        help="trainings with seeds --seed, --seed + 1, ... acting as one policy, their actions "
        "averaged (unset: the task's, lab.defaults.POLICY_MEMBERS)",
    )
    policy.add_argument(
        "--state-noise",
        type=non_negative_float,
        metavar="STD",
        help="std of noise on the normalised state in training (0: none; unset: the task's, "
        "lab.defaults.STATE_NOISE)",
    )
    policy.add_argument(
        "--token-merge",
        choices=("stack", "mean"),  # policy.dino_act.TOKEN_MERGES (not imported: lerobot is slow)
        help="how each 2x2 block of patches becomes one token: its channels averaged (unset: "
        "mean) or stacked",
    )
    policy.add_argument(
        "--init-from",
        type=existing_path,
        metavar="CKPT",
        help="go on training this checkpoint (one training of the same size and encoder; its "
        "normalisation kept) for --steps more steps instead of starting afresh",
    )
    monitor = _command(
        train,
        "monitor",
        "train FoMo-FD (VAEs, world model) and the baselines logpZO and RND",
        "twin train monitor --task ring_over_post",
        commands.train_monitor,
    )
    add_training_options(monitor, "monitor folder (unset: artifacts/monitor/<task>/<encoder>)")


def _add_eval(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    evaluate = sub.add_parser("eval", help="evaluate who drives").add_subparsers(
        dest="what", metavar="WHAT", parser_class=Parser, required=True
    )
    policy = _command(
        evaluate,
        "policy",
        "closed-loop rollouts on held-out nominal seeds",
        "twin eval policy --task ring_over_post --episodes 20",
        commands.eval_policy,
    )
    policy.add_argument("--task", type=task_name, required=True, help="the task to evaluate on")
    add_policy_option(policy, "the rollouts", several=True)
    policy.add_argument(
        "--episodes", type=positive_int, default=EVAL_EPISODES, help="episodes to roll out"
    )
    policy.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="the first episode's seed is 100000 + SEED, far from the demonstrations'",
    )
    policy.add_argument(
        "--out",
        type=output_folder,
        metavar="DIR",
        help="folder for metrics.json and videos (unset: runs/eval/<task>/<date>/<time>)",
    )
    policy.add_argument(
        "--ensemble",
        type=ensemble_coefficient,
        metavar="COEFF",
        help="temporal-ensembling coefficient, or 'none' to run chunks (unset: the checkpoint's)",
    )
    policy.add_argument(
        "--action-steps",
        type=positive_int,
        default=1,
        metavar="N",
        help="with --ensemble none: steps per chunk",
    )
    add_workers_option(policy, "rollout")
    add_encoder_options(policy)


def _add_studies(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    calibrate = _command(
        sub,
        "calibrate",
        "conformal thresholds from successful rollouts, kept beside the monitor",
        "twin calibrate --task ring_over_post --policy expert",
        commands.calibrate,
    )
    add_study_options(calibrate)
    calibrate.add_argument(
        "--episodes",
        type=positive_int,
        default=CALIBRATION_EPISODES,
        help="successful rollouts to calibrate on",
    )
    calibrate.set_defaults(checks=[alpha_allowed("--episodes")])
    study = sub.add_parser("study", help="run a study").add_subparsers(
        dest="what", metavar="WHAT", parser_class=Parser, required=True
    )
    offline = _command(
        study,
        "offline",
        "the paper's Table I on stored rollouts: every scorer, every view",
        "twin study offline --task ring_over_post --per-mode 20 --nominal 20",
        commands.study_offline,
    )
    add_study_options(offline)
    offline.add_argument(
        "--per-mode", type=positive_int, default=20, metavar="N", help="failed rollouts per mode"
    )
    offline.add_argument(
        "--nominal", type=positive_int, default=20, metavar="N", help="held-out successes"
    )
    offline.add_argument(
        "--calibration",
        type=positive_int,
        default=CALIBRATION_EPISODES,
        metavar="N",
        help="calibration successes",
    )
    offline.set_defaults(checks=[alpha_allowed("--calibration")])
    add_modes_option(offline)
    offline.add_argument(
        "--ablate",
        choices=("action", "horizon"),
        help="also run an ablation of WM-NC: the action conditioning or the horizon K",
    )
    offline.add_argument(
        "--size",
        choices=("default", "tiny"),
        default="default",
        help="training size of the ablation's world models (tiny: tests)",
    )
    online = _command(
        study,
        "online",
        "every intervention branched from the offline study's rollouts, paired on their seeds",
        "twin study online --task ring_over_post --intervene none,pause,handoff",
        commands.study_online,
    )
    online.add_argument("--task", type=task_name, required=True, help="the task to run")
    online.add_argument(
        "--intervene",
        type=intervention_list,
        default="pause,hold,retract,handoff",
        metavar="LIST",
        help="comma-separated interventions ('twin list' names them)",
    )
    online.add_argument(
        "--per-mode",
        type=positive_int,
        default=10,
        metavar="N",
        help="failed rollouts per mode (the offline study's)",
    )
    online.add_argument(
        "--nominal",
        type=positive_int,
        default=20,
        metavar="N",
        help="held-out nominal successes whose seeds are run (the offline study's)",
    )
    online.add_argument(
        "--operators",
        type=operator_list,
        default="scripted_expert",
        metavar="LIST",
        help="the hand-off operators: each hand-off runs once per operator ('twin list')",
    )
    online.add_argument(
        "--videos",
        type=non_negative_int,
        default=1,
        metavar="N",
        help="episodes of each intervention and mode that write episode.mp4 (the first ones)",
    )
    online.add_argument(
        "--whole-runs",
        action="store_true",
        help="run every episode whole instead of branching it (to compare)",
    )
    add_policy_option(online, "the episodes")
    add_settings(
        online, SupervisionSettings, ("view", "threshold", "statistic", "tracking", "latency")
    )
    add_modes_option(online)
    add_workers_option(online, "episode")
    add_encoder_options(online)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="twin",
        description="dvrk-twin: a digital twin of the dVRK PSM.",
        epilog="example:\n  twin run --scenario ring_drop --intervene pause",
    )
    parser.add_argument("--version", action="version", version=f"dvrk-twin {twin.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    _add_run(sub)
    sim = _command(
        sub,
        "sim",
        "move the arm along seeded ruckig moves, write a video of both views",
        "twin sim --seed 0 --steps 60 --out runs/sim",
        commands.sim,
    )
    sim.add_argument("--seed", type=non_negative_int, default=0, help="episode seed")
    sim.add_argument(
        "--steps", type=positive_int, default=60, metavar="N", help="control steps of 0.1 s"
    )
    sim.add_argument("--out", type=output_folder, default=Path("runs/sim"), help="output folder")
    _command(
        sub,
        "list",
        "list the tasks, failure modes, interventions, operators and plug-ins",
        "twin list",
        commands.listing,
    )
    _add_demo(sub)
    _add_train(sub)
    _add_eval(sub)
    _add_studies(sub)
    report = _command(
        sub,
        "report",
        "write report.html for a run folder, an offline study or an online study",
        "twin report runs/2026-12-23/101500_ring_over_post_ring_drop_pause",
        commands.report,
    )
    report.add_argument(
        "path", type=existing_path, help="the run folder or the study folder (its tables)"
    )
    add_hardware(sub, _command)
    return parser
