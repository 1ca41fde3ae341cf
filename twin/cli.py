"""The `twin` command line.

Examples:
    twin --version
    twin sim --seed 0 --steps 60 --out runs/sim
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

import twin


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


def _cmd_sim(args: argparse.Namespace) -> int:
    from twin.sim import run_sim

    result = run_sim(seed=args.seed, steps=args.steps, out=args.out)
    print(f"wrote {result.video} and {result.first_frame} ({result.steps} steps, seed {args.seed})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="twin", description="dvrk-twin: a digital twin of the dVRK PSM.")
    parser.add_argument("--version", action="version", version=f"dvrk-twin {twin.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sim = sub.add_parser("sim", help="move the arm along a short ruckig trajectory, write a video")
    sim.add_argument("--seed", type=_non_negative_int, default=0, help="episode seed (default 0)")
    sim.add_argument("--steps", type=_positive_int, default=60, help="control steps of 0.1 s")
    sim.add_argument("--out", type=Path, default=Path("runs/sim"), help="output folder")
    sim.set_defaults(handler=_cmd_sim)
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
