"""The `twin` command line: `twin COMMAND --help` for each command's options and an example.

twin run --scenario ring_drop --intervene pause
twin list
twin sim --seed 0 --steps 60 --out runs/sim
twin demo --task ring_over_post --episodes 50
twin train policy --task ring_over_post
twin train monitor --task ring_over_post
twin eval policy --task ring_over_post --episodes 20
twin calibrate --task ring_over_post
twin study offline --task ring_over_post --per-mode 20 --nominal 20
twin study online --task ring_over_post --intervene pause,retract,handoff
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Callable, Sequence

from lab.cli.parser import build_parser
from lab.plugins import PluginError, load_plugins


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _join_cluster(args: argparse.Namespace) -> None:
    """`--cluster` (or `$RAY_ADDRESS` for a command that has `--cluster`): its workers are Ray
    actors (`lab.cluster`)."""
    import os

    from lab.cluster import CLUSTER_ENV
    from lab.pool import use_cluster

    if not hasattr(args, "cluster"):
        return
    address = args.cluster if args.cluster is not None else os.environ.get(CLUSTER_ENV)
    if address is not None:
        use_cluster(address)


def main(argv: Sequence[str] | None = None) -> int:
    signal.signal(signal.SIGTERM, _interrupt)  # a `kill` or a scheduler stops it as Ctrl-C does
    try:
        load_plugins()  # before the arguments: their names are valid choices
    except PluginError as error:
        print(f"twin: error: {error}", file=sys.stderr)
        return 1
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int] | None = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    if hasattr(args, "encoder") and args.encoder is None:  # unset: this machine's default
        import torch

        from twin.encoder import default_encoder

        args.encoder = default_encoder(torch.device(args.device))
    for check in getattr(args, "checks", ()):  # options checked together, before any work
        if (message := check(args)) is not None:
            args.usage_error(message)
    try:
        _join_cluster(args)
        return handler(args)
    except (OSError, ValueError, RuntimeError) as error:
        message = "; ".join(line.strip() for line in str(error).splitlines() if line.strip())
        print(f"twin: error: {message or type(error).__name__}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(
            "twin: interrupted; what was finished is kept: run it again to go on", file=sys.stderr
        )
        return 130


if __name__ == "__main__":
    sys.exit(main())
