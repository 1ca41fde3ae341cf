"""The OpenVINO int8 encoders: their own identity, batch- and thread-independent tokens close
to fp32's, the quantized model made once per machine and the same when made again."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from twin.device import torch_threads
from twin.encoder import Encoder
from twin.encoder_openvino import CACHE_ENV, OpenVinoViT, calibration_views


@pytest.fixture(scope="module")
def views() -> torch.Tensor:
    """Six rendered views of the twin (not the calibration's), `(6, 3, 224, 224)` uint8."""
    return torch.from_numpy(calibration_views(poses=3, seed=7)).permute(0, 3, 1, 2)


def test_the_calibration_is_seeded_and_sees_both_cameras() -> None:
    first, again = calibration_views(poses=2), calibration_views(poses=2)
    assert first.shape == (4, 224, 224, 3) and first.dtype == np.uint8
    assert np.array_equal(first, again)
    assert not np.array_equal(first[0], first[1])  # the fixed and the wrist camera
    assert not np.array_equal(calibration_views(poses=2, seed=1), first)


def test_its_identity_is_its_own_and_its_tokens_close_to_fp32(views: torch.Tensor) -> None:
    fp32 = Encoder.quiet("dinov2_tiny")
    int8 = Encoder.quiet("dinov2_tiny_ov_int8")
    assert int8.identity.startswith("dinov2_tiny_ov_int8[random-init]@")
    assert int8.identity.split("@")[1] != fp32.identity.split("@")[1]
    tokens = int8(views)
    assert tokens.shape == (6, 16, 16, 32) and tokens.dtype == torch.float32
    cosine = torch.nn.functional.cosine_similarity(tokens, fp32(views), dim=-1)
    assert cosine.mean() > 0.99


def test_a_frame_has_the_same_tokens_in_any_batch(views: torch.Tensor) -> None:
    encoder = Encoder.quiet("dinov2_tiny_ov_int8")
    with torch_threads(1):
        together = encoder(views)
        alone = torch.cat([encoder(views[i : i + 1]) for i in range(len(views))])
        assert torch.equal(together, alone)
        used = encoder.use_threads(2)  # 2 where two threads give one thread's tokens bit for bit
        assert used in (1, 2) and torch.equal(encoder(views), together)


def test_the_quantized_model_is_made_once_and_the_same_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, views: torch.Tensor
) -> None:
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "first"))
    made = Encoder.quiet("dinov2_tiny_ov_int8")
    saved = list((tmp_path / "first").rglob("model.xml"))
    assert len(saved) == 1 and saved[0].with_suffix(".bin").exists()
    monkeypatch.setattr(OpenVinoViT, "_quantize", lambda *args: pytest.fail("quantized again"))
    assert Encoder.quiet("dinov2_tiny_ov_int8").identity == made.identity  # read back
    monkeypatch.undo()
    for damaged in (saved[0].with_suffix(".bin"), saved[0]):  # cut short: made again, the same
        damaged.write_bytes(damaged.read_bytes()[:-100])
        assert Encoder.quiet("dinov2_tiny_ov_int8").identity == made.identity
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "second"))
    remade = Encoder.quiet("dinov2_tiny_ov_int8")  # quantized again from nothing
    assert remade.identity == made.identity
    assert torch.equal(remade(views), made(views))
