"""Every option of every `twin` command refuses a bad value before any work: exit code 2 and one
line on stderr that says what is wanted. The list of options is read from the parser itself, so
an option added without a bad-value case here fails `test_every_option_has_a_bad_value_case`."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from lab.cli import hardware, main
from lab.cli import values as types
from lab.cli.parser import build_parser

BLOCKER = "tests/test_cli_options.py/inside"
"""An output folder under a file (this one), which cannot be made."""

BY_TYPE: dict[Callable[[str], object], tuple[str, str]] = {
    types.positive_int: ("0", "expected a positive integer, got '0'"),
    types.non_negative_int: ("-1", "expected a non-negative integer, got '-1'"),
    types.non_negative_float: ("-1", "expected a finite number >= 0, got '-1'"),
    types.latency: ("soon", "expected seconds >= 0, 'zero' or 'measured', got 'soon'"),
    types.miscoverage: ("2", "expected a miscoverage level in (0, 1), got '2'"),
    types.task_name: ("bogus", "unknown task 'bogus'; valid: needle_pickup, ring_over_post"),
    types.scenario_name: ("bogus", "unknown scenario 'bogus'; valid: needle_pickup/nominal"),
    types.existing_path: ("no/such/path", "'no/such/path' does not exist"),
    types.output_folder: (BLOCKER, "is a file"),
    types.ensemble_coefficient: ("soft", "expected a finite number >= 0 or 'none', got 'soft'"),
    types.intervention_list: ("pause,freeze", "unknown intervention 'freeze'; valid: "),
    types.mode_list: (",", "expected comma-separated failure modes, got ','"),
    types.operator_list: ("nobody", "unknown operator 'nobody'; valid: "),
    types.device_option: ("tpu", "unknown device 'tpu'; valid: auto, cpu, cuda, cuda:N"),
    types.cluster_option: ("slurm", "unknown cluster 'slurm'; valid: ray, ray:ADDRESS"),
    hardware.positive_seconds: ("0", "expected seconds > 0, got '0'"),
    hardware.arm_name: ("PSM-1", "expected a ROS name (a letter, then letters, digits or _)"),
    hardware.topic_name: ("camera left", "expected a topic name like /camera/left/image_raw"),
}
"""The bad value and the message for every option of a type."""

BY_OPTION: dict[str, tuple[str, str]] = {
    "--demos": ("no/such/folder", "--demos no/such/folder does not exist: record it with"),
}
"""Options whose check is their own (not their type's)."""

REQUIRED = {"--task": "needle_pickup", "--scenario": "needle_drop"}


def commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Iterator:
    """(command words, the command's parser) of every command."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from commands(sub, (*path, name))
    if path:
        yield path, parser


def valued_options() -> list[tuple[tuple[str, ...], argparse.ArgumentParser, argparse.Action]]:
    """Every option that takes a value, of every command."""
    found = []
    for path, parser in commands(build_parser()):
        for action in parser._actions:
            if action.option_strings and action.nargs != 0 and action.dest != "help":
                found.append((path, parser, action))
    return found


def bad_case(action: argparse.Action) -> tuple[str, str] | None:
    option = action.option_strings[0]
    if option in BY_OPTION:
        return BY_OPTION[option]
    if action.type in BY_TYPE:
        return BY_TYPE[action.type]
    if action.choices is not None:
        return "bogus", "invalid choice: 'bogus'"
    return None


def test_every_option_has_a_bad_value_case() -> None:
    missing = [
        f"twin {' '.join(path)} {action.option_strings[0]}"
        for path, _, action in valued_options()
        if bad_case(action) is None
    ]
    assert not missing, f"no bad-value case for {missing}"


CASES = [
    pytest.param(path, parser, action, id=f"{' '.join(path)} {action.option_strings[0]}")
    for path, parser, action in valued_options()
    if bad_case(action) is not None
]


@pytest.mark.parametrize(("path", "parser", "action"), CASES)
def test_a_bad_value_is_one_line_and_exit_2(
    path: tuple[str, ...],
    parser: argparse.ArgumentParser,
    action: argparse.Action,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(Path(__file__).parent.parent)  # BLOCKER is relative to the repository
    option = action.option_strings[0]
    value, message = bad_case(action)  # type: ignore[misc]
    required = [
        word
        for other in parser._actions
        if other.required and other.option_strings and other.option_strings[0] != option
        for word in (other.option_strings[0], REQUIRED[other.option_strings[0]])
    ]
    with pytest.raises(SystemExit) as exited:
        main([*path, *required, option, value])
    assert exited.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines
    assert not Path("no").exists()  # nothing was made for a refused value
