"""The `twin` command line's parser pieces: one-line errors, choices read from the registries
when they are first needed (`lab.settings.RegistryChoices`, so that `twin --help` does not wait for
torch and PyBullet), the checks of options together, and the options several commands share: the
shared settings' generated from `lab.settings` (`add_settings`), the others here (their argument
types: `lab.cli.values`)."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any, NoReturn

from lab.cli.values import (
    cluster_option,
    device_option,
    existing_path,
    latency,
    miscoverage,
    mode_list,
    non_negative_float,
    output_folder,
    positive_int,
    task_name,
)
from lab.defaults import ALPHA, DEMONSTRATIONS
from lab.settings import ENCODER_CHOICES, POLICY_CHOICES, RegistryChoices


class Formatter(argparse.RawDescriptionHelpFormatter):
    """Help that keeps the examples' line breaks and names each option's default (an option
    without one says in its help what happens when it is unset)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        unset = default is None or default is False or default is argparse.SUPPRESS
        if not unset and action.option_strings:
            text += f" (default: {default})"
        return text


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr and exit code 2."""

    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        kwargs.setdefault("formatter_class", Formatter)
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs) -> argparse.Action:  # type: ignore[no-untyped-def]
        """As argparse's, but a registry's names (`RegistryChoices`) are read only when the help
        or a check asks: argparse would format them here, loading the registry's packages (torch,
        the simulator) for `twin --help`. Its names go into the help instead of the usage line."""
        if isinstance(kwargs.get("choices"), RegistryChoices) and "metavar" not in kwargs:
            kwargs["metavar"] = "NAME"
            kwargs["help"] = f"{kwargs.get('help', '')}: %(choices)s"
        return super().add_argument(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


SIZE_CHOICES = ("default", "tiny")


Check = Callable[[argparse.Namespace], "str | None"]
"""A check of a command's parsed options together, before any work: the usage error, or None."""


def alpha_allowed(option: str) -> Check:
    """`--alpha` against the number of calibration episodes that `option` gives: the conformal
    threshold needs alpha in [1/(N+1), 1)."""

    def check(args: argparse.Namespace) -> str | None:
        from monitor.calibration import calibration_episodes_needed

        n = getattr(args, option.lstrip("-").replace("-", "_"))
        if args.alpha >= 1.0 / (n + 1):
            return None
        needed = calibration_episodes_needed(args.alpha)
        return (
            f"--alpha {args.alpha} needs at least {needed} calibration episodes ({option} {n}): "
            "alpha must lie in [1/(N+1), 1)"
        )

    return check


def demos_exist(args: argparse.Namespace) -> str | None:
    """A `--demos` folder that does not exist is refused (the default one is recorded)."""
    if args.demos is None or args.demos.exists():
        return None
    return (
        f"--demos {args.demos} does not exist: record it with `twin demo --task {args.task} "
        f"--out {args.demos} --episodes {args.episodes}`, or leave --demos unset to use (and "
        "record) the task's default"
    )


def add_modes_option(parser: argparse.ArgumentParser) -> None:
    """`--modes`, checked against `--task` once parsed (`modes_of_task`, among the checks)."""
    parser.set_defaults(checks=[*(parser.get_default("checks") or []), modes_of_task])
    parser.add_argument(
        "--modes",
        type=mode_list,
        metavar="LIST",
        help="comma-separated failure modes of the task to run (unset: all; 'twin list' names "
        "them); a subset's tables go to the study folder's modes_<a+b>/",
    )


def modes_of_task(args: argparse.Namespace) -> str | None:
    """The check of `--modes` (after parsing, with `--task`): each one of the task's modes."""
    if args.modes is None:
        return None
    from scenarios.scenario import failure_names

    valid = failure_names(args.task)
    unknown = [mode for mode in args.modes if mode not in valid]
    if not unknown:
        return None
    return (
        f"argument --modes: unknown failure mode(s) {', '.join(unknown)} of {args.task}; valid: "
        f"{', '.join(valid)}"
    )


def add_encoder_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--encoder",
        choices=ENCODER_CHOICES,
        metavar="NAME",
        help="visual encoder of the policy and the monitor, a registered name: "
        "dinov2_vits14, dinov2_vits14_ov_int8 (on OpenVINO in int8, CPU only), "
        "dinov2_vits14_int8 (its Linear layers in int8 in torch, CPU only), "
        "dinov2_vits14_smooth (a smooth stand-in without pretrained weights), dinov2_tiny "
        "(tests); unset: dinov2_vits14_int8 on a CPU without AMX, else dinov2_vits14",
    )
    parser.add_argument(
        "--encoder-weights",
        type=existing_path,
        metavar="FILE",
        help="pretrained encoder weights (.safetensors/.pth); unset: $DVRK_TWIN_ENCODER_WEIGHTS, "
        "then the Hugging Face cache, else a seeded random initialisation",
    )
    parser.add_argument(
        "--device",
        type=device_option,
        default="",  # resolved by device_option: $DVRK_TWIN_DEVICE, else auto
        metavar="DEVICE",
        help="where the encoder, the policy and the monitor compute, in training and in use: "
        "auto (CUDA when torch sees a GPU, else cpu), cpu, cuda, cuda:N; unset: "
        "$DVRK_TWIN_DEVICE, else auto",
    )


def encoder_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The `lab.settings.EncoderSettings` the encoder options (`add_encoder_options`) gave."""
    weights = str(args.encoder_weights) if args.encoder_weights else None
    return {"encoder": args.encoder, "encoder_weights": weights, "device": args.device}


def add_policy_option(parser: argparse.ArgumentParser, what: str, several: bool = False) -> None:
    """`--policy` and its `--policy-dir` (with `several`: one or more folders acting as one)."""
    parser.add_argument(
        "--policy",
        choices=POLICY_CHOICES,
        default="act",
        help=f"who drives {what}: act (the twin's DINOv2-ACT policy), expert (the task's scripted "
        "expert) or lerobot (a lerobot policy folder, --policy-dir)",
    )
    parser.add_argument(
        "--policy-dir",
        type=existing_path,
        nargs="+" if several else None,
        metavar="DIR",
        help="the policy folder: a DINOv2-ACT one with --policy act (unset: "
        "artifacts/policy/<task>/<encoder>, built on first use"
        + ("; several act as one, their actions averaged" if several else "")
        + "), a lerobot one with --policy lerobot (lerobot-train's "
        "checkpoints/last/pretrained_model)",
    )


def policy_settings(args: argparse.Namespace) -> dict[str, Any]:
    """Who drives and from which folder, as a run's, a watch's or a served twin's config holds
    them (`add_policy_option`'s single folder)."""
    return {"policy": args.policy, "policy_dir": str(args.policy_dir) if args.policy_dir else None}


def add_workers_option(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--workers",
        type=positive_int,
        metavar="N",
        help=f"{what} processes, one torch thread each (unset: one per CPU core, of the cluster "
        "with --cluster)",
    )
    parser.add_argument(
        "--cluster",
        type=cluster_option,
        metavar="ray[:ADDRESS]",
        help="run the workers as actors on a Ray cluster: `ray` (one started here, or "
        "$RAY_ADDRESS's) or `ray:ADDRESS` (e.g. ray:auto on a node of a running cluster); unset: "
        "local processes, or the cluster at $RAY_ADDRESS when it is set",
    )


def add_training_options(parser: argparse.ArgumentParser, out_help: str) -> None:
    """The options every `twin train` command shares, encoder options included."""
    parser.add_argument("--task", type=task_name, required=True, help="the task to train for")
    parser.add_argument(
        "--demos",
        type=Path,
        metavar="DIR",
        help="demonstrations folder, made by `twin demo --out DIR` (unset: the task's default "
        "under data/demos/, recorded when missing)",
    )
    parser.add_argument(
        "--episodes",
        type=positive_int,
        default=DEMONSTRATIONS,
        metavar="N",
        help="demonstrations to train on",
    )
    parser.add_argument(
        "--size", choices=SIZE_CHOICES, default="default", help="tiny: for tests and smoke runs"
    )
    parser.add_argument("--out", type=output_folder, metavar="DIR", help=out_help)
    add_encoder_options(parser)
    parser.set_defaults(checks=[demos_exist])


def add_study_options(parser: argparse.ArgumentParser) -> None:
    """The options of `twin calibrate` and `twin study offline`."""
    parser.add_argument("--task", type=task_name, required=True, help="the task to roll out")
    add_policy_option(parser, "the rollouts")
    parser.add_argument(
        "--monitor",
        type=existing_path,
        metavar="DIR",
        help="monitor folder (unset: artifacts/monitor/<task>/<encoder>)",
    )
    parser.add_argument(
        "--alpha",
        type=miscoverage,
        default=ALPHA,
        help="conformal miscoverage level: the false-alarm rate a threshold promises at most",
    )
    parser.add_argument(
        "--reference",
        type=positive_int,
        metavar="N",
        help="reference successes (seeds of their own) that the score normalisations of both "
        "threshold kinds and of the joint view are fitted on (unset: as many as the "
        "calibration successes)",
    )
    add_workers_option(parser, "rollout")
    add_encoder_options(parser)


SETTING_TYPES: dict[str, tuple[Callable[[str], Any], str]] = {
    "latency": (latency, "S|zero|measured"),
    "latency_budget": (non_negative_float, "S"),
    "retract_distance": (non_negative_float, "M"),
}
"""How the command line reads a shared setting without choices (`lab.settings`): its argument
type and metavar."""


def add_settings(
    parser: argparse.ArgumentParser, kind: type, names: Sequence[str] | None = None
) -> None:
    """An option `--name` for each field of the settings class `kind` (`lab.settings`; only
    `names` when given), with the field's default, help and choices, or its `SETTING_TYPES`."""
    for setting in fields(kind):
        if names is not None and setting.name not in names:
            continue
        meta = setting.metadata
        how = (
            {"choices": meta["choices"]}
            if meta.get("choices") is not None
            else dict(zip(("type", "metavar"), SETTING_TYPES[setting.name], strict=True))
        )
        parser.add_argument(
            f"--{setting.name.replace('_', '-')}", default=setting.default, help=meta["help"], **how
        )
