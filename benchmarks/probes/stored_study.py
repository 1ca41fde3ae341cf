"""What the benchmarks that read a stored offline study share: their command-line options and
opening the study's rollouts."""

from __future__ import annotations

import argparse
from pathlib import Path

from lab.defaults import ALPHA, CALIBRATION_EPISODES
from lab.driving import DRIVERS
from lab.rollouts.setup import StudySetup
from lab.rollouts.study import StudyRollouts
from monitor.scoring import SCORERS
from twin.encoder import ENCODERS, Encoder


def stored_study_parser(description: str) -> argparse.ArgumentParser:
    """A parser with the options that name a stored study (as `twin study offline` ran it), the
    scorer, the false-alarm level and the encoder (and weights) the study ran with."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--task", default="ring_over_post")
    parser.add_argument("--policy", default="act", choices=DRIVERS, help="who drove the study")
    parser.add_argument(
        "--policy-dir", type=Path, help="the policy folder the study ran (unset: the task's)"
    )
    parser.add_argument("--per-mode", type=int, default=10)
    parser.add_argument("--nominal", type=int, default=20)
    parser.add_argument("--calibration", type=int, default=CALIBRATION_EPISODES)
    parser.add_argument("--scorer", default="wm-nc", choices=sorted(SCORERS))
    parser.add_argument("--alpha", type=float, default=ALPHA)
    parser.add_argument("--encoder", default="dinov2_vits14", choices=ENCODERS.names())
    parser.add_argument("--encoder-weights", type=Path, help="the study's pretrained weights file")
    return parser


def open_stored_study(args: argparse.Namespace) -> tuple[Encoder, StudySetup, StudyRollouts]:
    """The encoder (its missing-weights warning silenced: the tables name its identity), the
    study's setup and its stored rollouts for the options of `stored_study_parser`."""
    encoder = Encoder.quiet(args.encoder, weights=args.encoder_weights)
    setup = StudySetup.build(args.task, encoder, args.policy, args.policy_dir)
    study = StudyRollouts.stored(setup, args.per_mode, args.nominal, args.calibration)
    return encoder, setup, study
