"""The encoder registry, weight loading (timm and torch-hub layouts), identities, shapes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import pretend_native_bf16
from safetensors.torch import save_file

from lab.durations import rough_minutes
from registry import UnknownNameError
from twin.device import torch_threads
from twin.encoder import (
    ENCODERS,
    WEIGHTS_ENV,
    Encoder,
    blur_patch_filters,
    check_identity,
    native_bf16,
)
from twin.encoder_weights import EncoderWeightsError


def test_the_default_is_vit_small_patch14_dinov2_returning_16x16x384() -> None:
    with pytest.warns(UserWarning, match=r"dinov2_vits14\[random-init\]"):
        encoder = Encoder("dinov2_vits14")
    assert not encoder.pretrained
    assert encoder.identity.startswith("dinov2_vits14[random-init]@")
    views = np.random.default_rng(0).integers(0, 255, size=(2, 224, 224, 3), dtype=np.uint8)
    tokens = encoder.encode_views(list(views))
    assert tokens.shape == (2, 16, 16, 384) and tokens.dtype == torch.float32
    assert not any(p.requires_grad for p in encoder.parameters())


@pytest.mark.parametrize("native", [True, False])
def test_bf16_weights_only_where_the_cpu_computes_bf16_natively(
    monkeypatch: pytest.MonkeyPatch, native: bool
) -> None:
    pretend_native_bf16(monkeypatch, native)
    assert native_bf16() is native
    expected = torch.bfloat16 if native else torch.float32
    encoder = Encoder.quiet("dinov2_vits14")
    assert encoder.dtype == expected
    assert {p.dtype for p in encoder.vit.parameters()} == {expected}
    forced = Encoder.quiet("dinov2_vits14", dtype=torch.float32)
    assert {p.dtype for p in forced.vit.parameters()} == {torch.float32}
    assert forced.identity == encoder.identity  # the identity names the weights, not the dtype
    tiny = Encoder.quiet("dinov2_tiny")  # the tests' encoder: fp32 on every CPU (its spec)
    assert {p.dtype for p in tiny.vit.parameters()} == {torch.float32}


def test_announced_durations_widen_on_a_cpu_without_native_bf16_or_amx(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pretend_native_bf16(monkeypatch, True)
    assert rough_minutes(30) == "about 30 minutes on 2 cores"
    assert rough_minutes(15, 20) == "about 15-20 minutes on 2 cores"
    assert rough_minutes(0.01) == "under a minute on 2 cores"  # a cache of a few frames
    assert rough_minutes(20, encoding=True) == "about 20 minutes on 2 cores"  # AMX tiles
    assert rough_minutes(20, encoding=True, int8=True) == "about 20 minutes on 2 cores"
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)  # AVX512-BF16 alone
    assert rough_minutes(20, encoding=True) == "about 42 minutes on 2 cores without AMX"
    assert (
        rough_minutes(20, encoding=True, int8=True) == "about 34-36 minutes on 2 cores without AMX"
    )
    openvino = rough_minutes(20, encoding=True, openvino=True)
    assert openvino == "about 6-8 minutes on 2 cores without AMX"
    assert rough_minutes(30) == "about 30 minutes on 2 cores"  # training: as fast as announced
    pretend_native_bf16(monkeypatch, False)  # as measured: 2.3x (training) to 4.8x (cache)
    assert rough_minutes(30) == "about 60-150 minutes on 2 cores without native bf16"
    assert rough_minutes(15, 20) == "about 30-100 minutes on 2 cores without native bf16"
    assert rough_minutes(0.01) == "under a minute on 2 cores without native bf16"
    int8 = rough_minutes(20, encoding=True, int8=True)
    assert int8 == "about 40-100 minutes on 2 cores without native bf16"


def test_seeded_initialisation_is_reproducible(tiny_encoder: Encoder) -> None:
    again = Encoder.quiet("dinov2_tiny")
    assert again.identity == tiny_encoder.identity
    x = torch.rand(1, 3, 224, 224)
    torch.testing.assert_close(again(x), tiny_encoder(x))


def test_unknown_encoder_lists_the_valid_ones() -> None:
    with pytest.raises(UnknownNameError, match="dinov2_tiny, dinov2_tiny_ov_int8, dinov2_vits14"):
        Encoder("resnet18")


def other_weights(encoder: Encoder) -> dict[str, torch.Tensor]:
    """The tiny encoder's state dict with every tensor changed (timm layout, float32)."""
    return {k: v.float() + 0.01 for k, v in encoder.vit.state_dict().items()}


@pytest.mark.parametrize("suffix", [".safetensors", ".pth"])
def test_timm_layout_weights_load_and_change_the_identity(
    tmp_path: Path, tiny_encoder: Encoder, suffix: str
) -> None:
    state = other_weights(tiny_encoder)
    path = tmp_path / f"weights{suffix}"
    if suffix == ".safetensors":
        save_file(state, str(path))
    else:
        torch.save({"model": state}, path)
    loaded = Encoder("dinov2_tiny", weights=path, dtype=torch.float32)
    assert loaded.pretrained and loaded.identity.startswith(f"dinov2_tiny[file:{path.name}]@")
    assert loaded.identity != tiny_encoder.identity
    for key, value in state.items():
        torch.testing.assert_close(loaded.vit.state_dict()[key], value)


def test_torch_hub_layout_weights_load(tmp_path: Path, tiny_encoder: Encoder, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    state = other_weights(tiny_encoder)
    # DINOv2's hub checkpoints carry a mask token and a 37x37 position grid (518 px).
    state["mask_token"] = torch.zeros(1, 32)
    grid = state["pos_embed"][:, 1:].reshape(1, 16, 16, 32).permute(0, 3, 1, 2)
    big = torch.nn.functional.interpolate(grid, size=(37, 37), mode="bicubic")
    state["pos_embed"] = torch.cat(
        [state["pos_embed"][:, :1], big.permute(0, 2, 3, 1).reshape(1, 37 * 37, 32)], dim=1
    )
    path = tmp_path / "hub.pth"
    torch.save(state, path)
    monkeypatch.setenv(WEIGHTS_ENV, str(path))  # the documented environment variable
    loaded = Encoder("dinov2_tiny", dtype=torch.float32)
    assert loaded.identity.startswith("dinov2_tiny[file:hub.pth]@")
    assert loaded.vit.pos_embed.shape == (1, 257, 32)
    torch.testing.assert_close(
        loaded.vit.state_dict()["blocks.0.attn.qkv.weight"], state["blocks.0.attn.qkv.weight"]
    )


def test_wrong_or_corrupt_weights_are_refused_with_the_reason(
    tmp_path: Path, tiny_encoder: Encoder
) -> None:
    wrong = tmp_path / "wrong.safetensors"
    save_file({"fc.weight": torch.zeros(3, 3)}, str(wrong))
    with pytest.raises(EncoderWeightsError, match="does not match the encoder"):
        Encoder("dinov2_tiny", weights=wrong)
    resized = tmp_path / "resized.safetensors"
    state = other_weights(tiny_encoder)
    state["blocks.0.attn.qkv.weight"] = torch.zeros(5, 5)
    save_file(state, str(resized))
    with pytest.raises(EncoderWeightsError, match="does not match the encoder"):
        Encoder("dinov2_tiny", weights=resized)
    corrupt = tmp_path / "corrupt.pth"
    corrupt.write_bytes(b"not a checkpoint")
    with pytest.raises(EncoderWeightsError, match="cannot read") as refused:
        Encoder("dinov2_tiny", weights=corrupt)
    # one line, and never torch's advice to unpickle the file
    assert "\n" not in str(refused.value) and "weights_only" not in str(refused.value)
    with pytest.raises(EncoderWeightsError, match="do not exist"):
        Encoder("dinov2_tiny", weights=tmp_path / "missing.safetensors")


def test_check_identity_names_both() -> None:
    with pytest.raises(ValueError, match=r"made with encoder a@1.*encoder now is b@2"):
        check_identity("a@1", "b@2", "checkpoint x")


def test_registry_has_the_default() -> None:
    assert "dinov2_vits14" in ENCODERS


def neighbour_step(filters: torch.Tensor) -> float:
    """Mean absolute difference between horizontally adjacent taps of `(C, 3, p, p)` filters."""
    return float((filters[..., 1:] - filters[..., :-1]).abs().mean())


def test_blurred_patch_filters_are_smooth_and_keep_their_norms() -> None:
    vit = Encoder.quiet("dinov2_tiny", dtype=torch.float32).vit
    before = vit.patch_embed.proj.weight.detach().clone()
    blur_patch_filters(vit, 4.0)
    after = vit.patch_embed.proj.weight.detach()
    torch.testing.assert_close(after.flatten(1).norm(dim=1), before.flatten(1).norm(dim=1))
    assert neighbour_step(after) < 0.3 * neighbour_step(before)


def test_the_smooth_stand_in_differs_from_the_default_only_in_its_patch_filters() -> None:
    plain = Encoder.quiet("dinov2_vits14", dtype=torch.float32)
    smooth = Encoder.quiet("dinov2_vits14_smooth", dtype=torch.float32)
    assert smooth.identity.startswith("dinov2_vits14_smooth[random-init]@")
    assert smooth.identity.split("@")[1] != plain.identity.split("@")[1]
    differ = [
        key
        for key, value in smooth.vit.state_dict().items()
        if not torch.equal(value, plain.vit.state_dict()[key])
    ]
    assert differ == ["patch_embed.proj.weight"]


def test_the_int8_encoder_is_its_own_identity_and_batch_independent() -> None:
    fp32 = Encoder.quiet("dinov2_vits14", dtype=torch.float32)
    int8 = Encoder.quiet("dinov2_vits14_int8")
    assert int8.identity.startswith("dinov2_vits14_int8[random-init]@")
    assert int8.identity != fp32.identity  # features differ: caches and checkpoints are its own
    images = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (3, 3, 224, 224)))
    together = int8(images.to(torch.uint8))
    alone = torch.cat([int8(images[i : i + 1].to(torch.uint8)) for i in range(3)])
    torch.testing.assert_close(together, alone, rtol=0, atol=0)  # a frame's features, any batch
    cosine = torch.nn.functional.cosine_similarity(together, fp32(images.to(torch.uint8)), dim=-1)
    assert together.shape == (3, 16, 16, 384) and cosine.min() > 0.99


def test_the_default_encoder_is_int8_on_a_cpu_without_amx(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import twin.encoder as module

    monkeypatch.setattr(module, "amx_tiles", lambda: False)  # AVX2, or AVX512-BF16 alone
    assert module.default_encoder(torch.device("cpu")) == "dinov2_vits14_int8"
    assert module.default_encoder(torch.device("cuda:0")) == "dinov2_vits14"  # int8 is CPU only
    monkeypatch.setattr(module, "amx_tiles", lambda: True)
    assert module.default_encoder(torch.device("cpu")) == "dinov2_vits14"  # bf16 is faster there
    from lab.closed_loop.config import RunConfig

    assert RunConfig("needle_pickup").encoder == "dinov2_vits14"
    assert RunConfig("needle_pickup", encoder="dinov2_tiny").encoder == "dinov2_tiny"


def test_spare_threads_encode_the_tokens_of_one_thread(world) -> None:  # type: ignore[no-untyped-def]
    """`twin run` encodes on the machine's cores only where that gives one thread's tokens bit
    for bit, so the episode is the one a study's one-thread rollout of the seed made."""
    encoder = Encoder.quiet("dinov2_tiny")
    views = [world.render("fixed"), world.render("wrist")]
    with torch_threads(1):  # the rest of the test run keeps its own count
        one = encoder.encode_views(views)
        used = encoder.use_threads(2)
        assert used in (1, 2) and encoder.threads == (2 if used == 2 else None)
        assert torch.get_num_threads() == 1  # the caller's count is left as it was
        assert torch.equal(encoder.encode_views(views), one)
        assert torch.get_num_threads() == 1
        assert encoder.use_threads(1) == 1 and encoder.threads is None


def test_threads_that_change_the_tokens_are_not_used(monkeypatch: pytest.MonkeyPatch) -> None:
    encoder = Encoder.quiet("dinov2_tiny")
    tokens = encoder._tokens
    monkeypatch.setattr(
        encoder, "_tokens", lambda images: tokens(images) + 1e-6 * torch.get_num_threads()
    )
    assert encoder.use_threads(2) == 1 and encoder.threads is None
