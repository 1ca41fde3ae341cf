"""`--device`: what it resolves to, the one-line refusals, and that the device travels with the
encoder to worker processes and into the study keys."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from lab.paths import on_device
from twin.device import resolve_device
from twin.encoder import Encoder


def test_devices_resolve_and_unknown_ones_are_refused_in_one_line() -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device(None) == torch.device("cpu")  # the tests pin the CPU
    with pytest.raises(ValueError, match="unknown device 'gpu'; valid: auto, cpu, cuda, cuda:N"):
        resolve_device("gpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="sees no CUDA GPU here; use --device cpu"):
            resolve_device("cuda:0")


def test_the_encoder_carries_its_device_to_a_worker() -> None:
    encoder = Encoder.quiet("dinov2_tiny", device="cpu")
    assert encoder.spec[2] == "cpu"
    again = Encoder.from_spec(encoder.spec)
    assert (again.device, again.identity) == (encoder.device, encoder.identity)


def test_study_keys_name_a_device_other_than_the_cpu() -> None:
    assert on_device("expert_monitor@abc", torch.device("cpu")) == "expert_monitor@abc"
    assert on_device("expert_monitor@abc", "cuda:1") == "expert_monitor@abc_on-cuda1"


def test_the_cli_refuses_an_unknown_device_in_one_line() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "lab.cli", "run", "--scenario", "needle_drop", "--device", "tpu"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert "unknown device 'tpu'; valid: auto, cpu, cuda, cuda:N" in result.stderr
    assert len(result.stderr.strip().splitlines()) <= 3  # usage line(s) and the reason
