"""`twin serve` and `twin watch`: the twin served as a dVRK PSM over CRTK topics, and the monitor
with the supervisor beside any CRTK arm (`lab.crtk`)."""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from dataclasses import fields

from bridge.arm import TIMEOUT
from bridge.topics import CAMERA_TOPICS
from bridge.transport import TRANSPORTS
from lab.cli.options import (
    add_encoder_options,
    add_policy_option,
    add_settings,
    encoder_settings,
    policy_settings,
)
from lab.cli.values import (
    non_negative_float,
    non_negative_int,
    output_folder,
    scenario_name,
    task_name,
)
from lab.crtk.config import CLOCKS, ServeConfig
from lab.settings import SupervisionSettings, settings_of

Command = Callable[..., argparse.ArgumentParser]


def positive_seconds(text: str) -> float:
    """Seconds > 0."""
    value = non_negative_float(text)
    if value == 0:
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text!r}")
    return value


_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def arm_name(text: str) -> str:
    """A ROS namespace of one name (`PSM1`)."""
    if not _NAME.fullmatch(text.strip("/")):
        raise argparse.ArgumentTypeError(
            f"expected a ROS name (a letter, then letters, digits or _), got {text!r}"
        )
    return text.strip("/")


def topic_name(text: str) -> str:
    """An absolute ROS topic name (`/camera/left/image_raw`)."""
    if not text.startswith("/") or not all(_NAME.fullmatch(p) for p in text[1:].split("/")):
        raise argparse.ArgumentTypeError(
            f"expected a topic name like /camera/left/image_raw, got {text!r}"
        )
    return text


def _add_link(parser: argparse.ArgumentParser, clock_help: str) -> None:
    parser.add_argument(
        "--transport",
        choices=TRANSPORTS,
        default="ros2",
        help="ros2 (the extra: pip install -e '.[ros2]'), or loopback: in this process",
    )
    parser.add_argument(
        "--arm",
        type=arm_name,
        default="PSM1",
        metavar="NAME",
        help="the arm's namespace (default: PSM1)",
    )
    parser.add_argument("--clock", choices=CLOCKS, default="real", help=clock_help)


def add_hardware(sub: argparse._SubParsersAction, command: Command) -> None:  # type: ignore[type-arg]
    serve = command(
        sub,
        "serve",
        "serve the twin as a dVRK PSM over CRTK topics (both camera views included)",
        "twin serve --scenario ring_drop --policy expert",
        serve_twin,
    )
    serve.add_argument(
        "--scenario", type=scenario_name, required=True, help="task/failure to serve"
    )
    serve.add_argument("--seed", type=non_negative_int, default=0, help="the episode's seed")
    add_policy_option(serve, "the served twin")
    _add_link(
        serve,
        "real: simulated time follows the wall clock; lockstep: one 10 ms state period per "
        "client message on <arm>/twin/step",
    )
    add_encoder_options(serve)
    watch = command(
        sub,
        "watch",
        "the monitor and the supervisor beside a CRTK arm: the served twin or a real dVRK",
        "twin watch --task ring_over_post --intervene pause",
        watch_arm,
    )
    watch.add_argument(
        "--task", type=task_name, required=True, help="whose monitor and thresholds watch"
    )
    add_policy_option(watch, "the arm (whose calibrated thresholds apply)")
    watched = [f.name for f in fields(SupervisionSettings) if f.name != "tracking"]
    add_settings(watch, SupervisionSettings, watched)  # no tracking channel (WatchConfig)
    watch.set_defaults(tracking="off")
    for view in ("fixed", "wrist"):
        watch.add_argument(
            f"--{view}-topic",
            type=topic_name,
            default=CAMERA_TOPICS[view],
            metavar="TOPIC",
            help=f"the {view} view's sensor_msgs/Image topic (default: {CAMERA_TOPICS[view]})",
        )
    _add_link(
        watch,
        "real: the verdict's latency is measured; lockstep: the served twin waits for this "
        "watch, the verdict lands --latency simulated seconds after its frame",
    )
    watch.add_argument(
        "--serve",
        type=scenario_name,
        metavar="SCENARIO",
        help="serve this scenario in this process first (with --transport loopback; --seed "
        "and the served --policy as given)",
    )
    watch.add_argument("--seed", type=non_negative_int, default=0, help="the served seed")
    watch.add_argument(
        "--state-timeout",
        type=positive_seconds,
        default=TIMEOUT,
        metavar="S",
        help="clock real: seconds an arm's state message stays fresh before the watchdog holds "
        "the arm (default: the dVRK client's 0.1)",
    )
    watch.add_argument(
        "--duration",
        type=non_negative_float,
        metavar="S",
        help="stop after S seconds of the arm's clock (unset: when it is disabled, or 1 s "
        "after the intervention's final state)",
    )
    watch.add_argument("--out", type=output_folder, metavar="DIR", help="run folder")
    watch.add_argument("--json", action="store_true", help="print metrics.json, not a summary")
    add_encoder_options(watch)
    watch.set_defaults(checks=(_serve_needs_loopback,))


def _serve_needs_loopback(args: argparse.Namespace) -> str | None:
    if args.serve is not None and args.transport != "loopback":
        return "--serve runs the twin in this process: use it with --transport loopback"
    if args.serve is None and args.transport == "loopback":
        return "--transport loopback reaches only this process: add --serve SCENARIO"
    return None


def _serve_config(args: argparse.Namespace, scenario: str) -> ServeConfig:
    """The `ServeConfig` of `scenario` with the parsed seed, policy, arm, clock and encoder."""
    return ServeConfig(
        scenario=scenario,
        seed=args.seed,
        **policy_settings(args),
        namespace=args.arm,
        clock=args.clock,
        **encoder_settings(args),
    )


def serve_twin(args: argparse.Namespace) -> int:
    from bridge.transport import make_transport
    from lab.crtk.serve import serve_episode

    if args.transport == "loopback":
        args.usage_error("--transport loopback reaches only this process: use twin watch --serve")
    config = _serve_config(args, args.scenario)
    transport = make_transport(args.transport, "dvrk_twin_serve")
    try:
        print(f"serving {config.scenario} (seed {config.seed}) as /{config.namespace}", flush=True)
        served = serve_episode(config, transport)
    finally:
        transport.close()
    print(json.dumps(served, indent=2))
    return 0


def watch_arm(args: argparse.Namespace) -> int:
    import contextlib

    from bridge.transport import make_transport
    from lab.cli.commands import show_run
    from lab.closed_loop.config import build_parts
    from lab.crtk.config import WatchConfig
    from lab.crtk.session import summary, watch
    from lab.paths import run_dir

    config = WatchConfig(
        task=args.task,
        **policy_settings(args),
        **settings_of(args, SupervisionSettings),
        namespace=args.arm,
        fixed_topic=args.fixed_topic,
        wrist_topic=args.wrist_topic,
        clock=args.clock,
        duration=args.duration,
        state_timeout=args.state_timeout,
        **encoder_settings(args),
        seed=args.seed if args.serve else None,
    )
    serve = None
    if args.serve is not None:
        serve = _serve_config(args, args.serve)
    with contextlib.redirect_stdout(sys.stderr) if args.json else contextlib.nullcontext():
        parts = build_parts(config.run_config())
        out = args.out or run_dir(f"watch_{config.namespace}", config.intervene)
        transport = make_transport(args.transport, "dvrk_twin_watch")
        try:
            metrics = watch(config, parts, transport, out, serve)
        finally:
            transport.close()
    return show_run(args.json, metrics, summary, out)
