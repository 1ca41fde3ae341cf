"""What each `twin` command does with its parsed arguments (heavy imports inside, so that the
parser stays fast)."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path

from lab.cli.options import encoder_settings, policy_settings
from lab.settings import SupervisionSettings, settings_of


def sim(args: argparse.Namespace) -> int:
    from lab.sim import run_sim

    result = run_sim(seed=args.seed, steps=args.steps, out=args.out)
    print(f"wrote {result.video} and {result.first_frame} ({result.steps} steps, seed {args.seed})")
    return 0


def listing(args: argparse.Namespace) -> int:
    from intervene.handoff import OPERATORS
    from intervene.interventions import INTERVENTIONS
    from lab import operators  # noqa: F401  (registers the scripted-expert operator)
    from lab.plugins import GROUP, load_plugins
    from scenarios.base import FAILURES, TASKS
    from scenarios.scenario import failure_names

    print("tasks and their failure modes (scenario = task/failure, or task for nominal):")
    for task in TASKS.names():
        print(f"  {task}: {', '.join(failure_names(task))}")
    for task in TASKS.names():
        lost = [m for m in failure_names(task) if not FAILURES.get(f"{task}/{m}").recoverable]
        print(f"  {task}, not recoverable by hand-off: {', '.join(lost) or 'none'}")
        blind = [m for m in failure_names(task) if FAILURES.get(f"{task}/{m}").sensing]
        if blind:
            names = ", ".join(blind)
            print(f"  {task}, sensing (failed from the onset, whatever the task did): {names}")
    print(f"interventions: {', '.join(INTERVENTIONS)}")
    print(f"hand-off operators: {', '.join(sorted(OPERATORS))}")
    print(f"plug-ins: {', '.join(load_plugins()) or 'none'} (entry points {GROUP!r})")
    return 0


def demo(args: argparse.Namespace) -> int:
    from lab.data.recording import record
    from lab.paths import demos_dir
    from lab.pool import default_workers

    if (args.task is None) == (args.scenario is None):
        raise ValueError("give exactly one of --task and --scenario")
    name = args.scenario or f"{args.task}/nominal"
    result = record(
        name,
        args.out or demos_dir(name),
        args.episodes,
        seed=args.seed,
        keep=args.keep,
        workers=args.workers or default_workers(),
        action_noise=args.action_noise_mm / 1000.0,
    )
    print(
        f"kept {result.kept} of {result.attempted} episodes of {name}; {result.root} now holds "
        f"{result.total_episodes}"
    )
    return 0 if result.kept == args.episodes else 1


def _encoder(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from twin.encoder import Encoder

    return Encoder(args.encoder, weights=args.encoder_weights, device=args.device)


def _policy_size(name: str, token_merge: str | None = None):  # type: ignore[no-untyped-def]
    from policy.dino_act import TINY, PolicySize

    size = TINY if name == "tiny" else PolicySize()
    return dataclasses.replace(size, token_merge=token_merge) if token_merge else size


def train_policy(args: argparse.Namespace) -> int:
    from lab.train.policy import train_policy_run
    from policy.train import TrainConfig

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


def eval_policy(args: argparse.Namespace) -> int:
    from lab.evaluate import EvalSpec, eval_policy_run
    from lab.paths import eval_dir
    from lab.pool import default_workers

    encoder = _encoder(args)
    folders = tuple(args.policy_dir or ())
    out = args.out or eval_dir(args.task)
    execution = None
    if args.ensemble is not None:
        execution = (None if args.ensemble == "none" else args.ensemble, args.action_steps)
    spec = EvalSpec(args.task, folders, encoder.spec, execution, args.policy)
    metrics = eval_policy_run(
        spec, args.episodes, args.seed, out, encoder, workers=args.workers or default_workers()
    )
    print(
        f"{args.task}: success {metrics['success']}/{metrics['episodes']} "
        f"({100 * metrics['success_rate']:.0f}%) with encoder {encoder.identity}; "
        f"metrics and videos in {out}"
    )
    return 0


def monitor_sizes(name: str):  # type: ignore[no-untyped-def]
    """The monitor's training config and world-model size: the defaults, or `tiny` for tests."""
    from monitor.train import MonitorTrainConfig
    from monitor.world_model import WorldModelConfig

    if name == "tiny":
        return MonitorTrainConfig(5, 5, 5, 5, batch_size=4), WorldModelConfig(
            hidden=16, depth=1, heads=2
        )
    return MonitorTrainConfig(), WorldModelConfig()


def train_monitor(args: argparse.Namespace) -> int:
    from lab.train.monitor import train_monitor_run

    encoder = _encoder(args)
    train, wm = monitor_sizes(args.size)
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
    from lab.rollouts.setup import StudySetup

    setup = StudySetup.build(args.task, _encoder(args), args.policy, args.policy_dir, args.monitor)
    setup.workers = args.workers or setup.workers
    calibration = args.episodes if args.command == "calibrate" else args.calibration
    setup.reference = args.reference or calibration
    return setup


def calibrate(args: argparse.Namespace) -> int:
    from lab.rollouts.calibration import calibrate_run

    with _study_setup(args) as setup:
        out = calibrate_run(setup, args.episodes, args.alpha, setup.reference)
    print(f"thresholds for {args.task} written to {out}")
    return 0


def study_offline(args: argparse.Namespace) -> int:
    from lab.studies.offline import study_offline_run

    with _study_setup(args) as setup:
        root = study_offline_run(
            setup, args.per_mode, args.nominal, args.calibration, args.alpha, args.modes
        )
        if args.ablate:
            from lab.studies.ablation import ablation_run

            train, _ = monitor_sizes(args.size)
            ablation_run(
                setup,
                args.ablate,
                args.per_mode,
                args.nominal,
                args.calibration,
                args.alpha,
                train,
                args.modes,
            )
            print((root / f"ablation_{args.ablate}.md").read_text())
    print((root / "table.md").read_text())
    print((root / "thresholds.md").read_text())
    print(
        "table.md, table_progress.md, time_to_detection*.md, thresholds.md (and .csv) and "
        f"wrist_traces.png in {root}"
    )
    _print_report(root)
    return 0


def _print_report(folder: Path, stream=None) -> None:  # type: ignore[no-untyped-def]
    """Write the folder's report page and name it."""
    from lab.report.pages import write_report

    print(f"report: {write_report(folder)}", file=stream or sys.stdout)


def report(args: argparse.Namespace) -> int:
    _print_report(args.path)
    return 0


def _run_config(args: argparse.Namespace, **given: object):  # type: ignore[no-untyped-def]
    from lab.closed_loop.config import RunConfig

    return RunConfig(
        **policy_settings(args),
        **encoder_settings(args),
        **given,  # type: ignore[arg-type]
    )


def run(args: argparse.Namespace) -> int:
    from lab.closed_loop.config import build_parts
    from lab.closed_loop.record import summary
    from lab.closed_loop.supervised import run_episode
    from lab.paths import run_dir

    config = _run_config(
        args,
        scenario=args.scenario,
        seed=args.seed,
        operator=args.operator,
        **settings_of(args, SupervisionSettings),
    )
    # with --json stdout carries the metrics alone: the first build's announcements go to stderr
    with contextlib.redirect_stdout(sys.stderr) if args.json else contextlib.nullcontext():
        parts = build_parts(config)
        parts.encoder.use_threads(os.cpu_count() or 1)  # the one episode's spare cores
        out = args.out or run_dir(config.scenario, config.intervene)
        metrics = run_episode(config, parts, out)
    return show_run(args.json, metrics, summary, out)


def show_run(as_json: bool, metrics: dict, summary: Callable[[dict], str], out: Path) -> int:
    """A run's metrics on stdout, as JSON or as its summary and folder, and its report page
    (named on stderr with `as_json`: stdout carries the metrics alone) (`twin run`, `twin
    watch`)."""
    if as_json:
        print(json.dumps(metrics, indent=2))
    else:
        print(summary(metrics))
        print(f"run folder: {out}")
    _print_report(out, sys.stderr if as_json else sys.stdout)
    return 0


def study_online(args: argparse.Namespace) -> int:
    from lab.studies.online import online_study

    base = _run_config(
        args,
        scenario=f"{args.task}/nominal",
        view=args.view,
        threshold=args.threshold,
        statistic=args.statistic,
        tracking=args.tracking,
        latency=args.latency,
    )
    root = online_study(
        args.task,
        args.intervene,
        args.per_mode,
        args.nominal,
        base,
        args.workers,
        args.modes,
        args.videos,
        args.whole_runs,
        args.operators,
    )
    print((root / "table.md").read_text())
    print((root / "paired.md").read_text())
    print(f"table, paired, ttd.png and stops.png in {root}")
    _print_report(root)
    return 0
