"""The `twin` command line: help, version, `twin sim`, and one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import pytest
from helpers import run_twin

import twin


def test_help_and_version() -> None:
    help_ = run_twin("--help")
    assert help_.returncode == 0 and "sim" in help_.stdout
    version = run_twin("--version")
    assert version.returncode == 0 and version.stdout.strip() == f"dvrk-twin {twin.__version__}"


def test_the_parser_is_built_without_the_heavy_packages() -> None:
    """`twin --help`, `--version` and a top-level usage error need no torch, simulator or lerobot:
    a registry's names are read when an option's help or check asks (`RegistryChoices`)."""
    code = (
        "import sys; from lab.cli.parser import build_parser; build_parser(); "
        "print(sorted(m for m in ('torch', 'pybullet', 'lerobot', 'timm') if m in sys.modules))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0 and result.stdout.strip() == "[]", result.stdout + result.stderr


def test_sim_writes_a_video_of_both_views_and_the_first_frame(tmp_path: Path) -> None:
    result = run_twin("sim", "--seed", "1", "--steps", "6", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    video = cv2.VideoCapture(str(tmp_path / "sim.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
    assert (video.get(cv2.CAP_PROP_FRAME_WIDTH), video.get(cv2.CAP_PROP_FRAME_HEIGHT)) == (448, 224)
    first = cv2.imread(str(tmp_path / "first_frame.png"))
    assert first.shape == (224, 448, 3)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("sim", "--steps", "-3"), "expected a positive integer, got '-3'"),
        (("sim", "--steps", "0"), "expected a positive integer, got '0'"),
        (("sim", "--seed", "abc"), "expected a non-negative integer, got 'abc'"),
        (("sim", "--seed", "-1"), "expected a non-negative integer, got '-1'"),
        (("calibrate", "--task", "needle_pickup", "--alpha", "2"), "miscoverage level in (0, 1)"),
        (
            ("calibrate", "--task", "needle_pickup", "--alpha", "0.01"),
            "--alpha 0.01 needs at least 99 calibration episodes (--episodes 19)",
        ),
        (
            ("study", "offline", "--task", "needle_pickup", "--alpha", "0.2", "--calibration", "3"),
            "needs at least 4 calibration episodes (--calibration 3)",
        ),
        (
            ("train", "monitor", "--task", "needle_pickup", "--demos", "no/such/folder"),
            "--demos no/such/folder does not exist: record it with `twin demo --task needle_pickup",
        ),
        (("fly",), "invalid choice"),
        (("sim", "--bogus"), "unrecognized arguments"),
    ],
)
def test_bad_arguments_give_one_line_and_a_non_zero_exit(
    args: tuple[str, ...], message: str
) -> None:
    result = run_twin(*args)
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1
    assert message in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("args", "command"),
    [
        (("--policy", "act"), "twin train policy --task needle_pickup --encoder dinov2_tiny"),
        (("--policy", "expert"), "twin train monitor --task needle_pickup --encoder dinov2_tiny"),
    ],
)
def test_a_missing_artifact_names_the_command_that_builds_it(
    tmp_path: Path, args: tuple[str, ...], command: str
) -> None:
    task = ("--task", "needle_pickup", "--encoder", "dinov2_tiny")
    result = run_twin("calibrate", *task, *args, cwd=tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].endswith(f"build it with `{command}`")
    assert not any(tmp_path.iterdir())  # nothing made before the refusal


def test_an_unwritable_output_folder_is_a_one_line_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    result = run_twin("sim", "--steps", "2", "--out", str(blocker / "sub"))
    assert result.returncode == 2  # refused at parse, before any work
    assert result.stderr.strip().splitlines() == [
        f"twin sim: error: argument --out: cannot write under '{blocker / 'sub'}': {blocker} is a "
        "file (see 'twin sim --help')"
    ]


def test_list_names_tasks_and_failure_modes() -> None:
    result = run_twin("list")
    assert result.returncode == 0
    assert "ring_over_post: blood_occlusion, insecure_grasp, lateral_grasp_drift" in result.stdout
    assert "needle_pickup: blood_occlusion, execution_mismatch" in result.stdout
    assert "interventions: none, pause, hold, retract, handoff" in result.stdout
    assert "ring_over_post, not recoverable by hand-off: blood_occlusion" in result.stdout
    assert "hand-off operators: scripted_expert" in result.stdout


def test_run_json_keeps_the_first_builds_messages_off_stdout(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    import json

    import lab.closed_loop.config
    import lab.closed_loop.supervised
    import lab.report.pages
    from lab.cli import main

    def build_parts(config: object) -> object:  # stands in for a first build: it announces
        print("recording 200 demonstrations ...")
        return SimpleNamespace(encoder=SimpleNamespace(use_threads=lambda threads: 1))

    monkeypatch.setattr(lab.closed_loop.config, "build_parts", build_parts)
    monkeypatch.setattr(
        lab.closed_loop.supervised, "run_episode", lambda config, parts, out: {"detected": True}
    )
    monkeypatch.setattr(lab.report.pages, "write_report", lambda folder: folder / "report.html")
    out = str(tmp_path / "run")
    code = main(["run", "--scenario", "ring_drop", "--intervene", "pause", "--json", "--out", out])
    captured = capsys.readouterr()
    assert code == 0 and json.loads(captured.out) == {"detected": True}
    assert "recording 200 demonstrations" in captured.err
    assert f"report: {tmp_path / 'run' / 'report.html'}" in captured.err


def _commands(parser, path=()):  # type: ignore[no-untyped-def]
    """Every (sub)command parser with its path of names, e.g. ('study', 'offline')."""
    import argparse

    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
    for sub in subs:
        for name, child in sub.choices.items():
            yield from _commands(child, (*path, name))


def test_every_option_says_what_it_means_and_every_command_has_an_example() -> None:
    from lab.cli.parser import build_parser

    commands = dict(_commands(build_parser()))
    assert ("run",) in commands and ("study", "offline") in commands and len(commands) == 13
    for path, parser in commands.items():
        assert parser.epilog and "example:\n  twin " + " ".join(path) in parser.epilog, path
        for action in parser._actions:
            if action.dest != "help":
                assert action.help, (path, action.option_strings)


def test_who_drives_is_called_policy_everywhere() -> None:
    from lab.cli.parser import build_parser

    for path, parser in _commands(build_parser()):
        options = {o for a in parser._actions for o in a.option_strings}
        assert "--controller" not in options and "--checkpoint" not in options, path
        if path in {("run",), ("calibrate",), ("study", "offline"), ("study", "online")}:
            assert "--policy" in options, path
        if path == ("eval", "policy"):
            assert {"--policy", "--policy-dir"} <= options
