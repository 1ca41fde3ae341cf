"""Shared fixtures: a fresh seeded world per test, a recorded demonstration, the tiny encoder and
a folder with a tiny trained and calibrated monitor. The tests compute on the CPU, on a machine
with a GPU too (`$DVRK_TWIN_DEVICE`, which the CLI processes they start inherit)."""

from __future__ import annotations

import os
import tempfile

# oneDNN's AVX512 kernels round the tiny models' convolutions differently from its AVX2 ones (a
# calibrated threshold 6e-4 apart): capped at AVX2, the tests compute alike on x86 CPUs with and
# without AVX512 (golden/README.md). Set before torch runs a kernel; the CLI processes inherit it.
os.environ.setdefault("ONEDNN_MAX_CPU_ISA", "AVX2")
from collections.abc import Iterator
from pathlib import Path

import pytest

from twin import World
from twin.device import DEVICE_ENV

os.environ[DEVICE_ENV] = "cpu"
# what the twin derives once per machine (the OpenVINO encoders' quantized models): per test run
os.environ.setdefault("DVRK_TWIN_CACHE", tempfile.mkdtemp(prefix="dvrk-twin-cache-"))


@pytest.fixture
def world() -> Iterator[World]:
    with World(seed=0) as w:
        yield w


@pytest.fixture(scope="session")
def one_demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dataset of one recorded needle-pickup expert episode (60 frames), shared read-only."""
    from lab.data.recording import record

    root = tmp_path_factory.mktemp("one_demo") / "needle"
    record("needle_pickup", root, 1, seed=0)
    return root


@pytest.fixture(scope="session")
def tiny_encoder():  # type: ignore[no-untyped-def]
    """The test-size encoder (same ViT family, 32 channels), seeded initialisation."""
    from twin.encoder import Encoder

    return Encoder.quiet("dinov2_tiny")


@pytest.fixture(scope="session")
def tiny_monitored(tmp_path_factory: pytest.TempPathFactory, one_demo: Path, tiny_encoder) -> Path:  # type: ignore[no-untyped-def]
    """A folder where `twin train monitor` (tiny size, on `one_demo`) and `twin calibrate`
    (expert, one rollout, alpha 0.5) have written their artifacts at the default paths, for the
    needle-pickup task and the tiny encoder. Shared: copy it before writing into it."""
    from helpers import run_twin

    from lab.data.datasets import open_dataset
    from lab.data.features import encode_dataset
    from lab.paths import monitor_dir

    encode_dataset(open_dataset(one_demo), tiny_encoder)  # the cache the other tests read
    cwd = tmp_path_factory.mktemp("monitored")
    monitor = cwd / monitor_dir("needle_pickup", tiny_encoder.identity)
    common = ["--task", "needle_pickup", "--encoder", "dinov2_tiny"]
    demos = ["--demos", str(one_demo), "--episodes", "1", "--size", "tiny"]
    trained = run_twin("train", "monitor", *common, *demos, "--out", str(monitor), cwd=cwd)
    assert trained.returncode == 0, trained.stderr[-3000:]
    written = sorted(str(p.relative_to(cwd)) for p in cwd.rglob("*"))
    assert (monitor / "monitor.json").exists(), (trained.stdout, written)
    # one process: a pool's start-up costs more than one tiny rollout (workers: test_monitor_cli)
    calibration = ["--policy", "expert", "--alpha", "0.5", "--episodes", "1", "--workers", "1"]
    calibrated = run_twin("calibrate", *common, *calibration, "--monitor", str(monitor), cwd=cwd)
    assert calibrated.returncode == 0, (calibrated.stderr[-3000:], written)
    return cwd


@pytest.fixture
def expert_setup(  # type: ignore[no-untyped-def]
    tmp_path: Path, tiny_monitored: Path, tiny_encoder, monkeypatch: pytest.MonkeyPatch
):
    """The expert's `StudySetup` in a copy of the monitored folder, the working directory, with
    one reference rollout (as the fixture's calibration)."""
    import shutil

    from lab.rollouts.setup import StudySetup

    shutil.copytree(tiny_monitored, tmp_path, dirs_exist_ok=True)
    monkeypatch.chdir(tmp_path)
    setup = StudySetup.build("needle_pickup", tiny_encoder, "expert", None, None)
    setup.reference = 1
    return setup
