"""The `twin` command line's argument types: an option's text to its value, or an
`argparse.ArgumentTypeError` whose message is the one-line usage error. Names are checked
against the registries only when an option is given (so that `twin --help` does not wait for
torch and PyBullet)."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from registry import Registry


@contextlib.contextmanager
def _refused() -> Iterator[None]:
    """A `ValueError` raised inside (an unknown name, with the valid ones) becomes the option's
    one-line usage error."""
    try:
        yield
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _names(text: str) -> list[str]:
    """Comma-separated names, blanks dropped."""
    return [name.strip() for name in text.split(",") if name.strip()]


def _integer(text: str, least: int, what: str) -> int:
    """`text` as an integer of at least `least`, else a usage error naming `what` it must be."""
    try:
        value = int(text)
    except ValueError:
        value = least - 1
    if value < least:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def miscoverage(text: str) -> float:
    """A conformal miscoverage level, in (0, 1) (`alpha_allowed` checks it against N)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a miscoverage level in (0, 1), got {text!r}")
    return value


def existing_path(text: str) -> Path:
    """A file or folder that must exist (weights, a policy or monitor folder)."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text!r} does not exist")
    return path


def output_folder(text: str) -> Path:
    """A folder to write into: refused when it, or the first of its parents that exists, is a
    file or cannot be written to."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a file, not a folder")
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write under {text!r}: {parent} is a file")
    if not os.access(parent, os.W_OK):
        raise argparse.ArgumentTypeError(f"cannot write under {text!r}: {parent} is read-only")
    return path


def _registered(text: str, registry: Registry[Any]) -> list[str]:
    """Comma-separated names of `registry`, refused at the first unknown one (or none given) with
    the registry's message."""
    names = _names(text)
    for name in names or [text]:
        if name not in registry:
            raise argparse.ArgumentTypeError(str(registry.unknown(name)))
    return names


def intervention_list(text: str) -> list[str]:
    """Comma-separated registered interventions (`twin study online --intervene`): their names."""
    from intervene.interventions import INTERVENTIONS

    return _registered(text, INTERVENTIONS)


def operator_list(text: str) -> list[str]:
    """Comma-separated registered hand-off operators (`twin study online --operators`)."""
    from intervene.handoff import OPERATORS
    from lab import operators  # noqa: F401  (registers the scripted-expert operator)

    return _registered(text, OPERATORS)


def mode_list(text: str) -> list[str]:
    """Comma-separated failure modes (`--modes`; checked against the task by `modes_of_task`)."""
    names = _names(text)
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated failure modes, got {text!r}")
    return names


def ensemble_coefficient(text: str) -> float | str:
    """ACT's temporal-ensembling coefficient (a finite number >= 0) or `none`."""
    if text == "none":
        return text
    return _non_negative_or(text, "a finite number >= 0 or 'none'")


def positive_int(text: str) -> int:
    return _integer(text, 1, "a positive integer")


def non_negative_int(text: str) -> int:
    return _integer(text, 0, "a non-negative integer")


def non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def latency(text: str) -> float | str:
    """`zero`, `measured`, or seconds >= 0."""
    if text in ("zero", "measured"):
        return 0.0 if text == "zero" else text
    return _non_negative_or(text, "seconds >= 0, 'zero' or 'measured'")


def _non_negative_or(text: str, expected: str) -> float:
    """`non_negative_float` for a value that may also be a word: its usage error says `expected`."""
    try:
        return non_negative_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None


def scenario_name(text: str) -> str:
    """A scenario (`task/failure`, `task`, or a failure name of one task), resolved."""
    from scenarios.scenario import resolve

    with _refused():
        return str(resolve(text))


def task_name(text: str) -> str:
    from scenarios.base import TASKS

    with _refused():
        TASKS.get(text)
    return text


def device_option(text: str) -> str:
    """`--device`: the device it resolves to here (`cpu`, `cuda:0`), or one line on why not."""
    from twin.device import resolve_device

    with _refused():
        return str(resolve_device(text))


def cluster_option(text: str) -> str:
    """`--cluster`: the Ray address it names (`""`: Ray's default), or one line on why not."""
    from lab.cluster import parse_cluster

    with _refused():
        return parse_cluster(text)
