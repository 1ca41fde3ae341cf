"""Helpers shared by the tests."""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from monitor.train import MonitorData
from twin.constants import JOINT_LOWER, JOINT_UPPER


def pretend_native_bf16(monkeypatch: pytest.MonkeyPatch, native: bool) -> None:
    """Make torch report a CPU with (or without) native bf16 (AVX512-BF16, AMX tiles)."""
    for check in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"):
        monkeypatch.setattr(torch.cpu, check, lambda: native)


def random_joints(rng: np.random.Generator, n: int, margin: float = 0.05) -> np.ndarray:
    """`(n, 6)` joint positions inside the limits, `margin` of each range kept free; insertion
    at least 50 mm so the tool is past the cannula."""
    span = JOINT_UPPER - JOINT_LOWER
    low, high = JOINT_LOWER + margin * span, JOINT_UPPER - margin * span
    low[2] = max(low[2], 0.05)
    return rng.uniform(low, high, size=(n, 6))


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) of the rotation between the rotation parts of two 4x4 poses."""
    r = a[:3, :3].T @ b[:3, :3]
    return float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))


def run_twin(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """The `twin` command line in a subprocess, as a user runs it."""
    return subprocess.run(
        [sys.executable, "-m", "lab.cli", *args],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=cwd,
    )


GOLDEN = Path(__file__).parent / "golden"
_DIGEST = re.compile(r"@[0-9a-f]{12}")


def this_machine() -> dict[str, str]:
    """This CPU and torch as a golden file records them: the model name, torch's CPU capability
    and version, the CPU's family and model numbers."""
    first = open("/proc/cpuinfo").read().split("\n\n")[0]  # the first core's block
    pairs = (line.split(":", 1) for line in first.splitlines() if ":" in line)
    info = {key.strip(): value.strip() for key, value in pairs}
    return {
        "cpu": info.get("model name") or platform.processor(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
        "cpu_family": info.get("cpu family", ""),
        "cpu_model": info.get("model", ""),
    }


def same_machine(recorded: dict[str, str] | None = None) -> bool:
    """Whether this CPU is the one a golden record was made on: `recorded` (by default
    `golden/machine.json`, the one the golden files were recorded on), as far as it names it."""
    if recorded is None:
        recorded = json.loads((GOLDEN / "machine.json").read_text())
    here = this_machine()
    return all(recorded[key] == here[key] for key in here if key in recorded)


def _cell(text: str) -> object:
    try:
        return float(text)
    except ValueError:
        return text


def _compare(actual: object, golden: object, strict: bool, where: str) -> None:
    if isinstance(golden, dict):
        assert isinstance(actual, dict) and actual.keys() == golden.keys(), where
        for key in golden:
            _compare(actual[key], golden[key], strict, f"{where}.{key}")
    elif isinstance(golden, list):
        assert isinstance(actual, list) and len(actual) == len(golden), where
        for k, (a, g) in enumerate(zip(actual, golden, strict=True)):
            _compare(a, g, strict, f"{where}[{k}]")
    elif isinstance(golden, float) and not isinstance(golden, bool) and not strict:
        assert isinstance(actual, float), where
        assert math.isclose(actual, golden, rel_tol=1e-4, abs_tol=1e-9), (where, actual, golden)
    elif isinstance(golden, str) and not strict:
        assert isinstance(actual, str) and _DIGEST.sub("@", actual) == _DIGEST.sub("@", golden), (
            where,
            actual,
            golden,
        )
    else:
        assert actual == golden, (where, actual, golden)


RECORD_GOLDEN = "DVRK_TWIN_RECORD_GOLDEN"
"""Set to 1, the tests copy the files they make into `golden/` instead of comparing them."""


MACHINE_KEYS = ("monitor_compute_ms", "encoder_threads")
"""Metrics of the machine, not of the episode: the monitor's wall-clock timing, the encoder's
threads (`Encoder.use_threads`)."""


def assert_golden(path: Path, name: str) -> None:
    """The file at `path` holds what the golden file `name` holds (`golden/README.md`): exactly on
    the recording CPU; elsewhere numbers within a relative 1e-4 and weight digests left out. JSON
    files are compared as data (`metrics.json` without its timing), CSV files cell by cell."""
    strict = same_machine()
    golden_path = GOLDEN / name
    if os.environ.get(RECORD_GOLDEN) == "1":  # recording them again, on purpose (README)
        if name.endswith(".json"):
            recorded = json.loads(path.read_text())
            for key in MACHINE_KEYS:
                recorded.pop(key, None)
            golden_path.write_text(json.dumps(recorded, indent=2) + "\n")
        else:
            golden_path.write_bytes(path.read_bytes())
        return
    if name.endswith(".csv"):
        rows = [[_cell(c) for c in row] for row in csv.reader(path.open())]
        expected = [[_cell(c) for c in row] for row in csv.reader(golden_path.open())]
        _compare(rows, expected, strict, name)
        return
    actual = json.loads(path.read_text())
    for key in MACHINE_KEYS:
        actual.pop(key, None)
    _compare(actual, json.loads(golden_path.read_text()), strict, name)


def synthetic_episodes(episodes: int = 6, length: int = 20, seed: int = 0) -> MonitorData:
    """Features whose next frame follows the action: y_{t+1} = y_t + B a_t (smooth, nominal)."""
    rng = np.random.default_rng(seed)
    mix = rng.normal(size=(7, 16)) * 0.3
    features, actions, index = [], [], []
    for e in range(episodes):
        y = rng.normal(size=(4, 4, 16))
        for _ in range(length):
            a = np.sin(np.arange(7) + rng.normal(0, 0.1))
            features.append(y.copy())
            actions.append(a)
            index.append(e)
            y = y + (a @ mix)[None, None, :]
    f = np.asarray(features, dtype=np.float32)
    return MonitorData(
        {"fixed": f, "wrist": f.copy()}, np.asarray(actions, np.float32), np.asarray(index)
    )
