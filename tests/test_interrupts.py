"""Interrupted work resumes: a recording, a training, a study's rollouts and a first build, killed
mid-way with SIGTERM (as `kill` or a scheduler stops a job) or SIGKILL (nothing can be caught), at
tiny size, and a feature cache's encoding interrupted in-process. The next run keeps every finished
piece and redoes only the rest; a killed training restarts from its first step (it keeps no
checkpoint of its own mid-way, and never looks finished).

Each command runs in its own process group, killed whole, as a scheduler kills a job."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from lab.cli import main

TINY = ("--task", "needle_pickup", "--encoder", "dinov2_tiny")
SIGNALS = [pytest.param(signal.SIGTERM, id="SIGTERM"), pytest.param(signal.SIGKILL, id="SIGKILL")]
SIGKILL_THEN_SLOW_SIGTERM = [
    pytest.param(signal.SIGTERM, id="SIGTERM", marks=pytest.mark.slow),
    pytest.param(signal.SIGKILL, id="SIGKILL"),
]
"""Where SIGTERM takes the path of Ctrl-C that an in-process test covers too, it runs with
the slow tests only (to keep the default run short)."""


def kill_when(
    args: list[str], cwd: Path, ready: Callable[[], bool], sig: int, timeout: float = 240.0
) -> subprocess.CompletedProcess[str]:
    """Run `args` in `cwd`, send `sig` to its process group once `ready()`, and wait for it."""
    process = subprocess.Popen(
        args, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + timeout
    while not ready():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "never got mid-way"
        time.sleep(0.2)
    os.killpg(process.pid, sig)
    out, err = process.communicate(timeout=120)
    return subprocess.CompletedProcess(args, process.returncode, out, err)


def twin(*args: str) -> list[str]:
    return [sys.executable, "-m", "lab.cli", *args]


def seeds(demos: Path) -> list[int]:
    try:
        return json.loads((demos / "twin_recording.json").read_text())["seeds"]
    except (OSError, ValueError):
        return []


def check_stopped(result: subprocess.CompletedProcess[str], sig: int) -> None:
    if sig == signal.SIGTERM:  # handled as Ctrl-C: the finished work kept, one line said so
        assert result.returncode == 130, result.stderr[-2000:]
        assert "Traceback" not in result.stderr
        assert result.stderr.strip().splitlines()[-1].startswith("twin: interrupted")
    else:
        assert result.returncode == -signal.SIGKILL


@pytest.mark.parametrize("sig", SIGKILL_THEN_SLOW_SIGTERM)
def test_a_killed_recording_keeps_its_finished_episodes(tmp_path: Path, sig: int) -> None:
    from lab.data.datasets import open_dataset

    demos = tmp_path / "demos"
    args = twin("demo", "--task", "needle_pickup", "--episodes", "3", "--workers", "1")
    args += ["--out", str(demos)]
    ready = lambda: len(seeds(demos)) == 1  # noqa: E731  (one finished, the second under way)
    check_stopped(kill_when(args, tmp_path, ready, sig), sig)
    assert seeds(demos) == [0]
    assert main(["demo", "--task", "needle_pickup", "--episodes", "1", "--out", str(demos)]) == 0
    assert seeds(demos) == [0, 1]
    dataset = open_dataset(demos)
    assert dataset.num_episodes == 2
    assert np.unique(np.asarray(dataset.hf_dataset["seed"])).tolist() == [0, 1]


@pytest.fixture(scope="module")
def workspace(
    tmp_path_factory: pytest.TempPathFactory, tiny_monitored: Path, one_demo: Path
) -> Path:
    """The tiny monitored folder with the demonstrations as `demos`."""
    root = tmp_path_factory.mktemp("interrupted")
    shutil.copytree(tiny_monitored, root, dirs_exist_ok=True)
    shutil.copytree(one_demo, root / "demos")
    return root


@pytest.mark.parametrize("sig", SIGNALS)
def test_a_killed_training_never_looks_finished_and_restarts(
    workspace: Path, tmp_path: Path, sig: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    shutil.copytree(workspace, tmp_path, dirs_exist_ok=True)
    train = ["train", "policy", *TINY, "--size", "tiny", "--batch-size", "2", "--demos", "demos"]
    train += ["--episodes", "1", "--members", "1", "--out", "policy"]
    monkeypatch.chdir(tmp_path)
    assert main([*train, "--steps", "1"]) == 0  # a finished training, then one killed over it
    log = tmp_path / "policy" / "train_log.jsonl"
    stamp = log.stat().st_mtime_ns
    ready = lambda: log.stat().st_mtime_ns != stamp  # noqa: E731  (the new training began)
    check_stopped(kill_when(twin(*train, "--steps", "100000"), tmp_path, ready, sig), sig)
    assert not (tmp_path / "policy" / "twin_policy.json").exists()
    evaluate = ["eval", "policy", *TINY, "--policy-dir", "policy", "--episodes", "1"]
    assert main(evaluate) == 1  # refused: not a checkpoint, rather than half of one
    assert main([*train, "--steps", "2"]) == 0
    assert json.loads((tmp_path / "policy" / "twin_policy.json").read_text())["train"]["steps"] == 2


@pytest.mark.parametrize("sig", SIGKILL_THEN_SLOW_SIGTERM)
def test_a_killed_study_keeps_its_finished_rollouts(
    workspace: Path, tmp_path: Path, sig: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    shutil.copytree(workspace, tmp_path, dirs_exist_ok=True)
    (folder,) = {p.parent for p in (tmp_path / "runs" / "study").rglob("*.npz")}
    before = {p: p.stat().st_mtime_ns for p in folder.glob("*.npz")}
    study = ["calibrate", *TINY, "--policy", "expert", "--alpha", "0.2", "--workers", "1"]
    study += ["--episodes", "4"]
    ready = lambda: len(list(folder.glob("*.npz"))) == len(before) + 1  # noqa: E731
    check_stopped(kill_when(twin(*study), tmp_path, ready, sig), sig)
    finished = {p: p.stat().st_mtime_ns for p in folder.glob("*.npz")}
    assert len(finished) == len(before) + 1 and not list(folder.glob("*.partial"))
    monkeypatch.chdir(tmp_path)
    assert main(study) == 0
    after = {p: p.stat().st_mtime_ns for p in folder.glob("*.npz")}
    assert {p: after[p] for p in finished} == finished  # kept, not rolled out again
    assert len(after) >= 4


BUILD = """
import sys
sys.path.insert(0, {tests!r})
from test_builds import TINY_BUILD
from lab.train.build import build_models
from twin.encoder import Encoder
build_models("needle_pickup", Encoder.quiet("dinov2_tiny"), True, 2, TINY_BUILD)
"""


def test_a_killed_first_build_keeps_its_finished_stages(tmp_path: Path) -> None:
    from lab.paths import monitor_demos

    demos = tmp_path / monitor_demos("needle_pickup")
    build = [sys.executable, "-c", BUILD.format(tests=str(Path(__file__).parent))]
    ready = lambda: len(seeds(demos)) == 1  # noqa: E731  (recording its demonstrations)
    check_stopped(kill_when(build, tmp_path, ready, signal.SIGKILL), signal.SIGKILL)
    assert seeds(demos) == [0]
    done = subprocess.run(build, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert seeds(demos) == [0, 1]  # the first episode kept, the second recorded
    assert "recording 1 demonstrations" in done.stdout
    assert list((tmp_path / "artifacts" / "policy").rglob("twin_ensemble.json"))
    assert list((tmp_path / "artifacts" / "monitor").rglob("monitor.json"))


def test_a_killed_encoding_goes_on_from_its_last_saved_batch(
    one_demo: Path,
    tmp_path: Path,
    tiny_encoder,
    monkeypatch: pytest.MonkeyPatch,  # type: ignore[no-untyped-def]
) -> None:
    import lab.data.features as features
    from lab.data.datasets import open_dataset

    monkeypatch.setattr(features, "PROGRESS_BATCHES", 2)
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    for copy in (whole, resumed):
        shutil.copytree(one_demo, copy, ignore=shutil.ignore_patterns("features"))
    reference = features.encode_dataset(open_dataset(whole), tiny_encoder, batch_size=4)
    calls: list[int] = []

    class Killed(torch.nn.Module):
        """The tiny encoder, killed (Ctrl-C) in its call `after + 1`."""

        def __init__(self, after: int | None) -> None:
            super().__init__()
            self.after = after
            self.identity, self.grid = tiny_encoder.identity, tiny_encoder.grid
            self.dim, self.int8 = tiny_encoder.dim, tiny_encoder.int8
            self.openvino = tiny_encoder.openvino

        def forward(self, views: torch.Tensor) -> torch.Tensor:
            calls.append(len(views))
            if self.after is not None and len(calls) > self.after:
                raise KeyboardInterrupt  # in the 8th batch: the first 6 were saved
            return tiny_encoder(views)

    with pytest.raises(KeyboardInterrupt):
        features.encode_dataset(open_dataset(resumed), Killed(7), batch_size=4)  # type: ignore[arg-type]
    calls.clear()
    cache = features.encode_dataset(open_dataset(resumed), Killed(None), batch_size=4)  # type: ignore[arg-type]
    assert len(calls) == 15 - 6  # 60 frames in batches of 4, the first 6 batches kept
    for view, tokens in reference.views.items():
        np.testing.assert_array_equal(cache.views[view], tokens)
    assert (
        not list(cache.root.glob("*.partial.npy")) and not (cache.root / "progress.json").exists()
    )
