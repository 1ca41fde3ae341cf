"""The `twin` command line.

Examples:
    twin run --scenario ring_drop --intervene pause
    twin --version
    twin list
    twin sim --seed 0 --steps 60 --out runs/sim
    twin demo --task ring_over_post --episodes 50 --out data/demos/ring_over_post
    twin demo --scenario ring_drop --episodes 20 --out data/failures/ring_drop
    twin train policy --task ring_over_post
    twin eval policy --task ring_over_post --episodes 20
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

import twin
from twin.constants import DEMONSTRATIONS


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _positive_int(text: str) -> int:
    value = _non_negative_int(text)
    if value == 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return value


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def _cmd_sim(args: argparse.Namespace) -> int:
    from twin.sim import run_sim

    result = run_sim(seed=args.seed, steps=args.steps, out=args.out)
    print(f"wrote {result.video} and {result.first_frame} ({result.steps} steps, seed {args.seed})")
    return 0


def _scenario(text: str) -> str:
    from scenarios.scenario import resolve

    try:
        return str(resolve(text))
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _task(text: str) -> str:
    from scenarios.base import TASKS

    try:
        TASKS.get(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


def _cmd_list(args: argparse.Namespace) -> int:
    from scenarios.base import TASKS
    from scenarios.scenario import failure_names

    print("tasks and their failure modes (scenario = task/failure, or task for nominal):")
    for task in TASKS.names():
        print(f"  {task}: {', '.join(failure_names(task))}")
    from intervene.handoff import OPERATORS
    from intervene.supervisor import INTERVENTIONS
    from twin import operators  # noqa: F401  (registers the scripted-expert operator)

    print(f"interventions: {', '.join(INTERVENTIONS)}")
    print(f"hand-off operators: {', '.join(sorted(OPERATORS))}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from twin.parallel import default_workers
    from twin.recording import record

    if (args.task is None) == (args.scenario is None):
        raise ValueError("give exactly one of --task and --scenario")
    name = args.scenario or f"{args.task}/nominal"
    out = args.out or Path("data") / "demos" / name.replace("/", "_")
    workers = args.workers or default_workers()
    result = record(
        name,
        out,
        args.episodes,
        seed=args.seed,
        keep=args.keep,
        workers=workers,
        action_noise=args.action_noise_mm / 1000.0,
    )
    print(
        f"kept {result.kept} of {result.attempted} episodes of {name}; {result.root} now holds "
        f"{result.total_episodes}"
    )
    return 0 if result.kept == args.episodes else 1


def _encoder(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from twin.encoder import Encoder

    return Encoder(args.encoder, weights=args.encoder_weights)


def _policy_size(name: str, token_merge: str | None = None):  # type: ignore[no-untyped-def]
    import dataclasses

    from policy.dino_act import TINY, PolicySize

    size = TINY if name == "tiny" else PolicySize()
    return dataclasses.replace(size, token_merge=token_merge) if token_merge else size


def _cmd_train_policy(args: argparse.Namespace) -> int:
    from policy.train import TrainConfig
    from twin.policy_runs import train_policy_run

    encoder = _encoder(args)
    given = {
        "steps": args.steps,
        "batch_size": args.batch_size,
        "seed": args.seed,
        "state_noise": args.state_noise,
    }
    config = TrainConfig(**{k: v for k, v in given.items() if v is not None})
    out = train_policy_run(
        args.task,
        demos=args.demos,
        episodes=args.episodes,
        out=args.out,
        encoder=encoder,
        size=_policy_size(args.size, args.token_merge),
        config=config,
        members=args.members,
        init=args.init_from,
    )
    print(f"policy for {args.task} written to {out} (encoder {encoder.identity})")
    return 0


def _cmd_eval_policy(args: argparse.Namespace) -> int:
    import datetime

    from twin.parallel import default_workers
    from twin.policy_runs import EvalSpec, default_checkpoint, eval_policy_run

    encoder = _encoder(args)
    checkpoints = tuple(args.checkpoint or [default_checkpoint(args.task, encoder.identity)])
    stamp = datetime.datetime.now().strftime("%Y-%m-%d/%H%M%S")
    out = args.out or Path("runs") / "eval" / args.task / stamp
    execution = None
    if args.ensemble is not None:
        execution = (None if args.ensemble == "none" else float(args.ensemble), args.action_steps)
    spec = EvalSpec(args.task, checkpoints, encoder.spec, execution)
    metrics = eval_policy_run(
        spec, args.episodes, args.seed, out, encoder, workers=args.workers or default_workers()
    )
    print(
        f"{args.task}: success {metrics['success']}/{metrics['episodes']} "
        f"({100 * metrics['success_rate']:.0f}%) with encoder {encoder.identity}; "
        f"metrics and videos in {out}"
    )
    return 0


def _monitor_sizes(name: str):  # type: ignore[no-untyped-def]
    from monitor.train import MonitorTrainConfig
    from monitor.world_model import WorldModelConfig

    if name == "tiny":
        return MonitorTrainConfig(5, 5, 5, 5, batch_size=4), WorldModelConfig(
            hidden=16, depth=1, heads=2
        )
    return MonitorTrainConfig(), WorldModelConfig()


def _cmd_train_monitor(args: argparse.Namespace) -> int:
    from twin.monitor_runs import train_monitor_run

    encoder = _encoder(args)
    train, wm = _monitor_sizes(args.size)
    out = train_monitor_run(
        args.task,
        demos=args.demos,
        episodes=args.episodes,
        out=args.out,
        encoder=encoder,
        train=train,
        wm=wm,
    )
    print(f"monitor for {args.task} written to {out} (encoder {encoder.identity})")
    return 0


def _study_setup(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from twin.monitor_runs import StudySetup

    setup = StudySetup.build(args.task, _encoder(args), args.controller, args.policy, args.monitor)
    setup.workers = args.workers or setup.workers
    return setup


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from twin.monitor_runs import calibrate_run

    with _study_setup(args) as setup:
        out = calibrate_run(setup, args.episodes, args.alpha)
    print(f"thresholds for {args.task} written to {out}")
    return 0


def _cmd_study_offline(args: argparse.Namespace) -> int:
    from twin.monitor_runs import study_offline_run

    with _study_setup(args) as setup:
        root = study_offline_run(setup, args.per_mode, args.nominal, args.calibration, args.alpha)
        if args.ablate:
            from twin.monitor_runs import ablation_run

            train, _ = _monitor_sizes(args.size)
            ablation_run(
                setup, args.ablate, args.per_mode, args.nominal, args.calibration, args.alpha, train
            )
            print((root / f"ablation_{args.ablate}.md").read_text())
    print((root / "table.md").read_text())
    print(f"table.md, time_to_detection.md (and .csv) and wrist_traces.png in {root}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    import json

    from twin.runner import RunConfig, build_parts, run_episode, run_folder, summary

    config = RunConfig(
        scenario=args.scenario,
        intervene=args.intervene,
        seed=args.seed,
        policy=args.policy,
        view=args.view,
        scorer=args.scorer,
        retract_distance=args.retract_distance,
        latency_budget=args.latency_budget,
        encoder=args.encoder,
        encoder_weights=str(args.encoder_weights) if args.encoder_weights else None,
    )
    # with --json stdout carries the metrics alone: the first build's announcements go to stderr
    with contextlib.redirect_stdout(sys.stderr) if args.json else contextlib.nullcontext():
        parts = build_parts(config)
        out = args.out or run_folder(config)
        metrics = run_episode(config, parts, out)
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(summary(metrics))
        print(f"run folder: {out}")
    return 0


def _cmd_study_online(args: argparse.Namespace) -> int:
    from twin.online_study import online_study
    from twin.runner import RunConfig, build_parts

    interventions = [name.strip() for name in args.intervene.split(",") if name.strip()]
    for name in interventions:
        if name not in ("none", "pause", "retract", "handoff"):
            raise ValueError(f"unknown intervention {name!r}; valid: none, pause, retract, handoff")
    base = RunConfig(
        scenario=f"{args.task}/nominal",
        policy=args.controller,
        view=args.view,
        encoder=args.encoder,
        encoder_weights=str(args.encoder_weights) if args.encoder_weights else None,
    )
    root = online_study(
        args.task, interventions, args.per_mode, args.nominal, build_parts, base, args.workers
    )
    print((root / "table.md").read_text())
    print(f"table.md, table.csv and ttd.png in {root}")
    return 0


def _add_training_options(parser: argparse.ArgumentParser, out_help: str) -> None:
    """The options every `twin train` command shares, encoder options included."""
    parser.add_argument("--task", type=_task, required=True)
    parser.add_argument("--demos", type=Path, help="demonstrations (recorded if missing)")
    parser.add_argument(
        "--episodes", type=_positive_int, default=DEMONSTRATIONS, help="demonstrations"
    )
    parser.add_argument(
        "--size",
        choices=("default", "tiny"),
        default="default",
        help="tiny: for tests and smoke runs",
    )
    parser.add_argument("--out", type=Path, help=out_help)
    _add_encoder_options(parser)


def _add_encoder_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--encoder", default="dinov2_vits14", help="visual encoder (registry name)")
    parser.add_argument(
        "--encoder-weights",
        type=Path,
        help="pretrained weights file (default: $DVRK_TWIN_ENCODER_WEIGHTS, then the hub cache)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="twin", description="dvrk-twin: a digital twin of the dVRK PSM.")
    parser.add_argument("--version", action="version", version=f"dvrk-twin {twin.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    run = sub.add_parser("run", help="one monitored episode with an intervention on alarm")
    run.add_argument(
        "--scenario", type=_scenario, required=True, help="task/failure, e.g. ring_drop"
    )
    run.add_argument(
        "--intervene", choices=("none", "pause", "retract", "handoff"), default="pause"
    )
    run.add_argument("--seed", type=_non_negative_int, default=0)
    run.add_argument("--policy", choices=("act", "expert"), default="act", help="who drives")
    run.add_argument(
        "--view",
        choices=("wrist", "fixed", "both"),
        default="wrist",
        help="alarm view (both: the two views' joint score, one threshold)",
    )
    run.add_argument("--scorer", choices=("wm-nc", "wm-pe", "logpzo", "rnd"), default="wm-nc")
    run.add_argument("--retract-distance", type=float, default=0.020, help="m (retract)")
    run.add_argument(
        "--latency-budget",
        type=float,
        help="s per policy/monitor call before the watchdog pauses (default: no latency check)",
    )
    run.add_argument("--out", type=Path, help="run folder (default: runs/<date>/<time>_...)")
    run.add_argument("--json", action="store_true", help="print metrics.json instead of a summary")
    _add_encoder_options(run)
    run.set_defaults(handler=_cmd_run)
    sim = sub.add_parser("sim", help="move the arm along a short ruckig trajectory, write a video")
    sim.add_argument("--seed", type=_non_negative_int, default=0, help="episode seed (default 0)")
    sim.add_argument("--steps", type=_positive_int, default=60, help="control steps of 0.1 s")
    sim.add_argument("--out", type=Path, default=Path("runs/sim"), help="output folder")
    sim.set_defaults(handler=_cmd_sim)

    listing = sub.add_parser("list", help="list the tasks, failure modes and interventions")
    listing.set_defaults(handler=_cmd_list)

    demo = sub.add_parser("demo", help="record scripted-expert episodes as a LeRobotDataset")
    demo.add_argument("--task", type=_task, help="record nominal episodes of this task")
    demo.add_argument(
        "--scenario", type=_scenario, help="record rollouts of a scenario (task/failure)"
    )
    demo.add_argument("--episodes", type=_positive_int, default=50, help="episodes to keep")
    demo.add_argument("--out", type=Path, help="dataset folder (appends when it exists)")
    demo.add_argument(
        "--seed", type=_non_negative_int, help="first seed (default: after the last one)"
    )
    demo.add_argument(
        "--keep",
        choices=("success", "failure", "all"),
        help="outcomes to keep (default: success, or failure with an injected failure)",
    )
    demo.add_argument(
        "--action-noise-mm",
        type=_non_negative_float,
        default=0.0,
        help="execute the expert's targets with a random tool-tip offset of this std (mm), "
        "labelled with the expert's own (DART; for policy training only)",
    )
    demo.add_argument(
        "--workers",
        type=_positive_int,
        help="simulator processes (default: one per CPU core)",
    )
    demo.set_defaults(handler=_cmd_demo)

    train = sub.add_parser("train", help="train a model").add_subparsers(
        dest="what", metavar="WHAT", parser_class=_Parser, required=True
    )
    train_policy = train.add_parser("policy", help="train DINOv2-ACT on expert demonstrations")
    _add_training_options(train_policy, "checkpoint folder")
    train_policy.add_argument(
        "--steps", type=_positive_int, help="training steps (default: the first build's)"
    )
    train_policy.add_argument("--batch-size", type=_positive_int, help="(default: the build's)")
    train_policy.add_argument("--seed", type=_non_negative_int, default=0)
    train_policy.add_argument(
        "--members",
        type=_positive_int,
        help="trainings with seeds --seed, --seed + 1, ... acting as one policy, their actions "
        "averaged (default: the task's, twin.policy_runs.POLICY_MEMBERS)",
    )
    train_policy.add_argument(
        "--state-noise",
        type=float,
        help="std of noise on the normalised state in training (0: none; default: the task's, "
        "twin.policy_runs.STATE_NOISE)",
    )
    train_policy.add_argument(
        "--token-merge",
        choices=("stack", "mean"),  # policy.dino_act.TOKEN_MERGES (not imported: lerobot is slow)
        help="how each 2x2 block of patches becomes one token: its channels averaged (default) "
        "or stacked",
    )
    train_policy.add_argument(
        "--init-from",
        type=Path,
        metavar="CKPT",
        help="go on training this checkpoint (one training of the same size and encoder; its "
        "normalisation kept) for --steps more steps instead of starting afresh",
    )
    train_policy.set_defaults(handler=_cmd_train_policy)

    evaluate = sub.add_parser("eval", help="evaluate a model").add_subparsers(
        dest="what", metavar="WHAT", parser_class=_Parser, required=True
    )
    eval_policy = evaluate.add_parser("policy", help="closed-loop rollouts on held-out seeds")
    eval_policy.add_argument("--task", type=_task, required=True)
    eval_policy.add_argument("--episodes", type=_positive_int, default=20)
    eval_policy.add_argument("--seed", type=_non_negative_int, default=0)
    eval_policy.add_argument(
        "--checkpoint",
        type=Path,
        nargs="+",
        help="policy folder (default: the task's); several act as one, their actions averaged "
        "(trainings of one configuration with different --seed)",
    )
    eval_policy.add_argument("--out", type=Path, help="folder for metrics.json and videos")
    eval_policy.add_argument(
        "--ensemble",
        help="temporal-ensembling coefficient, or 'none' to run chunks (default: the checkpoint's)",
    )
    eval_policy.add_argument(
        "--action-steps",
        type=_positive_int,
        default=1,
        help="with --ensemble none: steps per chunk",
    )
    eval_policy.add_argument(
        "--workers", type=_positive_int, help="rollout processes (default: one per CPU core)"
    )
    _add_encoder_options(eval_policy)
    eval_policy.set_defaults(handler=_cmd_eval_policy)

    train_monitor = train.add_parser("monitor", help="train FoMo-FD (VAEs, world model), baselines")
    _add_training_options(train_monitor, "monitor folder")
    train_monitor.set_defaults(handler=_cmd_train_monitor)

    def add_parts(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--task", type=_task, required=True)
        parser.add_argument("--policy", type=Path, help="policy folder (default: the task's)")
        parser.add_argument("--monitor", type=Path, help="monitor folder (default: the task's)")
        parser.add_argument(
            "--controller",
            choices=("act", "expert"),
            default="act",
            help="who drives the rollouts (default: the DINOv2-ACT policy)",
        )
        parser.add_argument("--alpha", type=float, default=0.05, help="conformal miscoverage level")
        parser.add_argument(
            "--workers", type=_positive_int, help="rollout processes (default: one per CPU core)"
        )
        _add_encoder_options(parser)

    calibrate = sub.add_parser("calibrate", help="conformal thresholds from successful rollouts")
    add_parts(calibrate)
    calibrate.add_argument("--episodes", type=_positive_int, default=19)
    calibrate.set_defaults(handler=_cmd_calibrate)

    study = sub.add_parser("study", help="run a study").add_subparsers(
        dest="what", metavar="WHAT", parser_class=_Parser, required=True
    )
    offline = study.add_parser("offline", help="the paper's Table I on policy rollouts")
    add_parts(offline)
    offline.add_argument(
        "--per-mode", type=_positive_int, default=20, help="failed rollouts per mode"
    )
    offline.add_argument("--nominal", type=_positive_int, default=20, help="held-out successes")
    offline.add_argument(
        "--calibration", type=_positive_int, default=19, help="calibration successes"
    )
    offline.add_argument("--ablate", choices=("action", "horizon"), help="also run an ablation")
    offline.add_argument(
        "--size",
        choices=("default", "tiny"),
        default="default",
        help="training size of the ablation's world models (tiny: tests)",
    )
    offline.set_defaults(handler=_cmd_study_offline)

    online = study.add_parser("online", help="failure modes and nominal seeds under interventions")
    online.add_argument("--task", type=_task, required=True)
    online.add_argument("--intervene", default="pause,retract,handoff", help="comma-separated")
    online.add_argument("--per-mode", type=_positive_int, default=10, help="episodes per mode")
    online.add_argument("--nominal", type=_positive_int, default=10, help="nominal episodes")
    online.add_argument("--controller", choices=("act", "expert"), default="act", help="who drives")
    online.add_argument("--view", choices=("wrist", "fixed", "both"), default="wrist")
    online.add_argument(
        "--workers", type=_positive_int, help="episode processes (default: one per CPU core)"
    )
    _add_encoder_options(online)
    online.set_defaults(handler=_cmd_study_online)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int] | None = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        return handler(args)
    except (OSError, ValueError, RuntimeError) as error:
        print(f"twin: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("twin: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
