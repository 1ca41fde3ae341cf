"""The visual encoders shared by the policy and the monitor, in a registry.

The default, `dinov2_vits14`, is timm's `vit_small_patch14_dinov2` at 224x224: a batch of views
`(B, 3, 224, 224)` (uint8, or float in [0, 1]) becomes its patch tokens `(B, 16, 16, 384)`, frozen,
in inference mode. Pretrained weights come from, in this order:

1. a file given by the user (`weights=`, the CLI's `--encoder-weights`, or the environment
   variable `DVRK_TWIN_ENCODER_WEIGHTS`), in timm's or torch hub's key layout (.safetensors,
   .pth or .pt);
2. the local Hugging Face / timm cache;
3. a download, when the hub can be reached.

When none is available the same architecture is built from a fixed seeded initialisation and the
encoder's identity says so: `dinov2_vits14[random-init]@<digest>` (a warning is logged). The
identity always ends in a digest of the weights, so a checkpoint trained on one set of features
is refused with another. `dinov2_vits14_smooth` is that seeded stand-in with spatially smooth
patch filters (`EncoderSpec.filter_blur_px`), and has no pretrained weights of its own. The int8
variants: `dinov2_vits14_int8` (torch's dynamic int8 Linear layers) and `dinov2_vits14_ov_int8`
(OpenVINO, static int8 by NNCF: `twin/encoder_openvino.py`, its identity's digest covering the
quantized model too).
"""

from __future__ import annotations

import hashlib
import logging
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import timm
import torch
from timm.models.vision_transformer import VisionTransformer

from registry import Registry
from twin.constants import IMAGE_SIZE
from twin.device import resolve_device, torch_threads
from twin.encoder_openvino import OpenVinoViT, calibration_views
from twin.encoder_weights import hub_weights, load_weights

WEIGHTS_ENV = "DVRK_TWIN_ENCODER_WEIGHTS"
IMAGENET_MEAN = torch.tensor((0.485, 0.456, 0.406)).view(1, 3, 1, 1)
IMAGENET_STD = torch.tensor((0.229, 0.224, 0.225)).view(1, 3, 1, 1)
INIT_SEED = 0

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EncoderSpec:
    """How to build one registered encoder."""

    name: str
    build: Callable[[], VisionTransformer]
    hub_repo: str | None
    """The Hugging Face repository of its pretrained timm weights (None: none exist)."""
    filter_blur_px: float = 0.0
    """The seeded initialisation's patch filters blurred by a Gaussian of this many pixels (0:
    white noise, as timm initialises them); loaded weights replace them."""
    int8: bool = False
    """Linear layers in int8 with dynamic activations (`quantize_int8`), each image encoded
    alone; its features differ from fp32's, so its identity (its name) is its own."""
    openvino: bool = False
    """Run on OpenVINO's CPU runtime in int8 by NNCF's static quantization (`OpenVinoViT`); its
    identity includes the quantized model's digest."""
    dtype: torch.dtype | None = None
    """Its weights' dtype on every device (None: the device's, bf16 on a CPU with native bf16)."""


ENCODERS: Registry[EncoderSpec] = Registry("encoder")


def native_bf16() -> bool:
    """Whether this CPU computes bf16 natively (AVX512-BF16 or AMX tiles). Only there are bf16
    weights faster than fp32; elsewhere torch emulates bf16 and it is slower
    (docs/results/speed.md)."""
    return amx_tiles() or bool(getattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)())


def amx_tiles() -> bool:
    """Whether this CPU has AMX tiles: only there is the bf16 encoder faster than the int8 one."""
    return bool(getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)())


def default_encoder(device: torch.device) -> str:
    """The encoder used where none is named: `dinov2_vits14_int8` on a CPU without AMX tiles
    (the faster there, with features close to fp32's: docs/results/speed.md), `dinov2_vits14` on
    CUDA and on a CPU with AMX (where it runs in bf16)."""
    if device.type == "cpu" and not amx_tiles():
        return "dinov2_vits14_int8"
    return "dinov2_vits14"


def default_dtype() -> torch.dtype:
    """The encoder's weights by default: bf16 on a CPU with native bf16, fp32 elsewhere."""
    return torch.bfloat16 if native_bf16() else torch.float32


def _register(spec: EncoderSpec) -> None:
    ENCODERS.register(spec.name)(spec)


_register(
    EncoderSpec(
        "dinov2_vits14",
        lambda: cast(
            VisionTransformer,
            timm.create_model("vit_small_patch14_dinov2", pretrained=False, img_size=224),
        ),
        "timm/vit_small_patch14_dinov2.lvd142m",
    )
)
_register(
    EncoderSpec(
        "dinov2_tiny",
        # The same architecture family at test size (patch 14, LayerScale), for fast tests.
        lambda: VisionTransformer(
            img_size=224, patch_size=14, embed_dim=32, depth=1, num_heads=2, init_values=1e-5
        ),
        None,
        # fp32 everywhere: the tests' figures are then the same on CPUs with and without bf16
        dtype=torch.float32,
    )
)


def _variant(name: str, of: str, pretrained: bool = True, **options: Any) -> None:
    """Register `name`: the architecture of the encoder `of` (with its hub weights where
    `pretrained`), built with `options` (`EncoderSpec`'s fields)."""
    base = ENCODERS.get(of)
    _register(EncoderSpec(name, base.build, base.hub_repo if pretrained else None, **options))


# dinov2_vits14 with int8 Linear layers: the faster on a CPU without AMX, mean per-patch cosine
# > 0.999 to fp32 (benchmarks/encoder_speed.py, docs/results/speed.md)
_variant("dinov2_vits14_int8", "dinov2_vits14", int8=True)
# dinov2_vits14 on OpenVINO in int8 by NNCF (twin/encoder_openvino.py); dinov2_tiny's for tests
_variant("dinov2_vits14_ov_int8", "dinov2_vits14", openvino=True)
_variant("dinov2_tiny_ov_int8", "dinov2_tiny", openvino=True)
# A stand-in only (no hub weights): smooth first-layer filters, as a pretrained ViT's are, keep
# the needle's heading in the features (docs/results/policy.md).
_variant("dinov2_vits14_smooth", "dinov2_vits14", pretrained=False, filter_blur_px=7.0)


@torch.no_grad()
def blur_patch_filters(vit: VisionTransformer, sigma: float) -> None:
    """Blur each patch-embedding filter `(C, 3, p, p)` of `vit` in place by a Gaussian of `sigma`
    pixels (zero outside the patch), each kept at its norm."""
    proj = vit.patch_embed.proj
    weight = proj.weight.detach().float()
    radius = int(np.ceil(3 * sigma))
    taps = torch.exp(-0.5 * (torch.arange(-radius, radius + 1) / sigma) ** 2)
    taps = taps / taps.sum()
    flat = weight.reshape(-1, 1, *weight.shape[-2:])
    flat = torch.nn.functional.conv2d(flat, taps.view(1, 1, -1, 1), padding=(radius, 0))
    flat = torch.nn.functional.conv2d(flat, taps.view(1, 1, 1, -1), padding=(0, radius))
    smooth = flat.reshape(weight.shape)
    norms = weight.flatten(1).norm(dim=1) / smooth.flatten(1).norm(dim=1)
    proj.weight.copy_((smooth * norms.view(-1, 1, 1, 1)).to(proj.weight.dtype))


def quantize_int8(vit: VisionTransformer) -> torch.nn.Module:
    """`vit` with its Linear layers in int8: per-tensor weights, activations quantized at run
    time over each call's input (so one image a call keeps a frame's features independent of
    its batch)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.ao's note that torchao will replace it
        return torch.ao.quantization.quantize_dynamic(vit, {torch.nn.Linear}, dtype=torch.qint8)


def _digest(model: torch.nn.Module) -> str:
    h = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().to(torch.float32).contiguous().numpy().tobytes())
    return h.hexdigest()[:12]


class Encoder(torch.nn.Module):
    """A frozen ViT returning patch tokens; call it on `(B, 3, H, W)` views, get `(B, h, w, C)`.

    `identity` names the encoder and its weights, e.g. `dinov2_vits14[lvd142m]@1a2b3c4d5e6f` or
    `dinov2_vits14[random-init]@...`; `pretrained` is False for the seeded initialisation;
    `Encoder.from_spec(e.spec)` builds the same encoder again (in another process). `dtype` is
    its weights' (None: `default_dtype()`, bf16 where the CPU has it natively; fp32 on CUDA).
    `device` is where it computes (`twin.device.resolve_device`; None: `--device`'s default);
    the policy and the monitor compute where their encoder does. `name` None: the device's
    `default_encoder`.
    """

    def __init__(
        self,
        name: str | None = None,
        weights: str | Path | None = None,
        dtype: torch.dtype | None = None,
        device: str | torch.device | None = None,
    ) -> None:
        super().__init__()
        self.device = resolve_device(device)
        name = name or default_encoder(self.device)
        spec = ENCODERS.get(name)
        if (spec.int8 or spec.openvino) and self.device.type != "cpu":
            raise ValueError(f"the encoder {name} runs on the CPU only (int8 on x86)")
        with torch.random.fork_rng():
            torch.manual_seed(INIT_SEED)
            self.vit = spec.build()
        if spec.filter_blur_px > 0:
            blur_patch_filters(self.vit, spec.filter_blur_px)
        weights = weights or os.environ.get(WEIGHTS_ENV) or None
        self.name, self.weights = name, None if weights is None else Path(weights)
        if weights is not None:
            load_weights(self.vit, Path(weights))
            source = f"file:{Path(weights).name}"
        elif spec.hub_repo and (hub := hub_weights(spec.hub_repo)) is not None:
            load_weights(self.vit, hub)
            source = spec.hub_repo.split(".", 1)[-1]
        else:
            source = "random-init"
        self.pretrained = source != "random-init"
        digest = _digest(self.vit)
        self.openvino: OpenVinoViT | None = None
        if spec.openvino:
            self.vit.eval().float()
            views = torch.from_numpy(calibration_views()).permute(0, 3, 1, 2)
            self.openvino = OpenVinoViT(self.vit, normalise(views), f"{name}@{digest}")
            digest = hashlib.sha256(f"{digest}{self.openvino.digest}".encode()).hexdigest()[:12]
        self.identity = f"{name}[{source}]@{digest}"
        if not self.pretrained:
            message = (
                f"no pretrained weights for {name} (set {WEIGHTS_ENV} or --encoder-weights); "
                f"using a seeded random initialisation: {self.identity}. Its patch features are "
                "local random projections of the pixels, not DINOv2's; results made with them "
                "are not the paper's."
            )
            warnings.warn(message, stacklevel=2)
        self.vit.eval().requires_grad_(False)
        self.int8 = spec.int8
        fallback = default_dtype() if self.device.type == "cpu" else torch.float32
        fp32 = spec.int8 or spec.openvino
        self.dtype = torch.float32 if fp32 else dtype or spec.dtype or fallback
        self.vit.to(self.dtype)
        if spec.int8:
            self.vit = cast(VisionTransformer, quantize_int8(self.vit))
        grid = self.vit.patch_embed.grid_size
        self.grid: tuple[int, int] = (int(grid[0]), int(grid[1]))
        self.dim: int = int(self.vit.embed_dim)
        self.to(self.device)
        self.threads: int | None = None
        """The torch threads it encodes on (None: the caller's); set by `use_threads`."""

    @property
    def spec(self) -> tuple[str, Path | None, str]:
        """`(name, weights file, device)`: plain data to build the same encoder elsewhere."""
        return self.name, self.weights, str(self.device)

    @staticmethod
    def quiet(
        name: str | None = None,
        weights: str | Path | None = None,
        dtype: torch.dtype | None = None,
        device: str | torch.device | None = None,
    ) -> Encoder:
        """The encoder without the missing-weights warning, for a caller that names its
        `identity` with every result it prints (benchmarks) or whose process has warned; `name`
        None: the device's default (`default_encoder`), as everywhere else."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return Encoder(name, weights=weights, dtype=dtype, device=device)

    @staticmethod
    def from_spec(spec: tuple[str, Path | None, str]) -> Encoder:
        """The encoder of `spec`, without repeating the start-up warning (the process that
        made the spec has given it)."""
        return Encoder.quiet(spec[0], weights=spec[1], device=spec[2])

    def use_threads(self, threads: int) -> int:
        """Encode on `threads` torch threads from now on if that gives the tokens of one thread
        bit for bit, so that a closed loop on one thread replays the same episode with the
        encoder on spare cores; the count it will use (1 where they differ, or on a GPU).
        Checked on a seeded pair of views: which kernels run, and how they split the work among
        threads, depend on the shapes, not the pixels."""
        self.threads = None
        if threads <= 1 or self.device.type != "cpu":
            return 1
        rng = np.random.default_rng(INIT_SEED)
        size = (IMAGE_SIZE, IMAGE_SIZE, 3)
        views = [rng.integers(0, 256, size, dtype=np.uint8) for _ in range(2)]
        with torch_threads(1):
            one = self.encode_views(views)
        with torch_threads(threads):
            same = torch.equal(self.encode_views(views), one)
        self.threads = threads if same else None
        return self.threads or 1

    @torch.inference_mode()
    def forward(self, images: torch.Tensor | np.ndarray) -> torch.Tensor:
        """Views `(B, 3, 224, 224)` uint8 or float in [0, 1] -> patch tokens `(B, 16, 16, C)`
        float32, on the CPU; on `threads` torch threads when `use_threads` set them."""
        if self.threads is None:
            return self._tokens(images)
        with torch_threads(self.threads):
            return self._tokens(images)

    def _tokens(self, images: torch.Tensor | np.ndarray) -> torch.Tensor:
        x = torch.as_tensor(images).to(self.device)
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"expected views of shape (B, 3, H, W), got {tuple(x.shape)}")
        x = normalise(x).to(self.dtype)
        if self.openvino is not None:
            tokens = self.openvino(x)
        elif self.int8:  # one image a call: its activations' scale is its own
            tokens = torch.cat([self.vit.forward_features(x[i : i + 1]) for i in range(len(x))])
        else:
            tokens = self.vit.forward_features(x)
        tokens = tokens[:, self.vit.num_prefix_tokens :]
        return tokens.float().reshape(x.shape[0], *self.grid, self.dim).cpu()

    def encode_views(self, views: list[np.ndarray]) -> torch.Tensor:
        """Several RGB images `(224, 224, 3)` uint8 in one batched call -> `(V, 16, 16, C)`."""
        batch = torch.from_numpy(np.stack(views)).permute(0, 3, 1, 2)
        return self(batch)


def normalise(views: torch.Tensor) -> torch.Tensor:
    """Views `(B, 3, H, W)` uint8 or float in [0, 1] -> ImageNet-normalised float32."""
    x = views.float() / 255.0 if views.dtype == torch.uint8 else views.float()
    return (x - IMAGENET_MEAN.to(x.device)) / IMAGENET_STD.to(x.device)


def check_identity(expected: str, actual: str, what: str) -> None:
    """Refuse `what` (a checkpoint, a cache) made with another encoder identity."""
    if expected != actual:
        raise ValueError(
            f"{what} was made with encoder {expected}, but the encoder now is {actual}; "
            "use the same encoder weights or retrain"
        )


logging.getLogger("timm").setLevel(logging.WARNING)
