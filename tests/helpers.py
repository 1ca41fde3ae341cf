"""Helpers shared by the tests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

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
        [sys.executable, "-m", "twin.cli", *args],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=cwd,
    )
