"""A ViT's `forward_features` on OpenVINO's CPU runtime, in int8 by NNCF's post-training
quantization: the backend of the encoders `*_ov_int8` (`twin.encoder`).

NNCF's transformer preset (SmoothQuant, then static per-tensor activation scales) is calibrated
once on `calibration_views()`: seeded renders of the twin's scene (the tray with a few objects
of random colours, the table, the arm at `CALIBRATION_POSES` random poses) from both cameras, the
same on every machine. Static scales make a frame's features independent of the batch it is
encoded in. The quantized model is kept under `cache_root()`, keyed by the fp32 weights' digest,
the calibration views' and the versions of OpenVINO and NNCF, and made again when it changed
since. `OpenVinoViT.digest`, the digest of its tokens of the calibration views, is part of the
encoder's identity (another NNCF may choose other scales). It runs with OpenVINO's fp32
precision hint (no silent bf16 where the CPU has it) on as many threads as torch has at the call.
"""

from __future__ import annotations

import hashlib
import logging
import os
import warnings
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import torch
from timm.models.vision_transformer import VisionTransformer

from twin.constants import IMAGE_SIZE, JOINT_LOWER, JOINT_UPPER

CACHE_ENV = "DVRK_TWIN_CACHE"
"""Where the twin keeps what it derives once per machine (unset: `~/.cache/dvrk-twin`)."""
CALIBRATION_POSES = 16
"""Arm poses rendered for the calibration, each from both cameras."""
CALIBRATION_OBJECTS = 12
"""Seeded boxes, spheres and cylinders of random colours on the tray, so that the calibration
sees saturated colours as the tasks' objects show them."""
CALIBRATION_SEED = 0
POSE_SPAN = np.array([0.3, 0.35, 1.0, 0.5, 0.8, 0.8])
"""The calibration's poses: each joint uniform within this fraction of its range about the
middle, insertion from a third of its range upwards (the tool tip in view of the cameras)."""

log = logging.getLogger(__name__)


def cache_root() -> Path:
    """`$DVRK_TWIN_CACHE`, else `~/.cache/dvrk-twin` (`$XDG_CACHE_HOME` when set)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dvrk-twin"


def calibration_views(poses: int = CALIBRATION_POSES, seed: int = CALIBRATION_SEED) -> np.ndarray:
    """Both cameras' views of the twin's scene, with `CALIBRATION_OBJECTS` seeded objects on the
    tray, the arm at `poses` seeded random joint positions, `(2 * poses, 224, 224, 3)` uint8."""
    from twin.bullet import pb  # here: importing the encoder does not load the simulator
    from twin.world import World

    rng = np.random.default_rng(seed)
    middle, half = (JOINT_LOWER + JOINT_UPPER) / 2, (JOINT_UPPER - JOINT_LOWER) / 2
    views = []
    with World(seed) as world:
        arm = world.psm
        for _ in range(CALIBRATION_OBJECTS):
            _add_object(world.client, rng)
        for _ in range(poses):
            q = middle + half * POSE_SPAN * rng.uniform(-1.0, 1.0, len(middle))
            q[2] = rng.uniform(JOINT_LOWER[2] + 2 * half[2] / 3, JOINT_UPPER[2])
            for joint, value in zip(arm.joint_indices, q, strict=True):
                pb.resetJointState(arm.body, joint, float(value), physicsClientId=world.client)
            views += [world.render("fixed"), world.render("wrist")]
    return np.stack(views)


def _add_object(client: int, rng: np.random.Generator) -> None:
    """A visual-only box, sphere or cylinder of a random colour and size lying on the tray."""
    from twin.bullet import pb

    size = rng.uniform(0.004, 0.015)
    shapes = [
        {"shapeType": pb.GEOM_BOX, "halfExtents": [size, size / 2, size / 2]},
        {"shapeType": pb.GEOM_SPHERE, "radius": size},
        {"shapeType": pb.GEOM_CYLINDER, "radius": size / 2, "length": 2 * size},
    ]
    colour = [*rng.uniform(0.0, 1.0, 3), 1.0]
    shape = pb.createVisualShape(
        **shapes[rng.integers(len(shapes))], rgbaColor=colour, physicsClientId=client
    )
    position = [*rng.uniform(-0.07, 0.07, 2), size / 2]
    pb.createMultiBody(0.0, -1, shape, position, physicsClientId=client)


class _Features(torch.nn.Module):
    """The ViT as a submodule (its weights become the model's constants), `forward_features`."""

    def __init__(self, vit: VisionTransformer) -> None:
        super().__init__()
        self.vit = vit

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.vit.forward_features(x)


def convert(vit: VisionTransformer) -> Any:
    """`vit.forward_features` as an OpenVINO model (fp32) of views `(B, 3, 224, 224)`."""
    import openvino as ov

    with torch.inference_mode():
        return ov.convert_model(
            _Features(vit.eval()),
            example_input=torch.zeros(1, 3, IMAGE_SIZE, IMAGE_SIZE),
            input=[(-1, 3, IMAGE_SIZE, IMAGE_SIZE)],
        )


def _bin_digest(path: Path) -> str:
    """The digest of the weights and scales (the .bin) of the model at `path`."""
    return hashlib.sha256(path.with_suffix(".bin").read_bytes()).hexdigest()


def _is_whole(path: Path) -> bool:
    """Whether the model kept at `path` is as it was made (missing, cut short or changed since:
    it is made again)."""
    files = [path, path.with_suffix(".bin"), path.with_suffix(".sha256")]
    if not all(file.exists() for file in files):
        return False
    if _bin_digest(path) != files[2].read_text().strip():
        log.warning("the quantized encoder %s changed since it was made: making it again", path)
        return False
    return True


class OpenVinoViT:
    """`vit.forward_features` quantized to int8 and compiled for OpenVINO's CPU plugin; call it on
    normalised views `(B, 3, 224, 224)` float32, get the tokens `(B, T, C)` float32.

    `calibration` are the normalised views NNCF calibrates on, `(N, 3, 224, 224)`; `key` names
    the encoder and its fp32 weights; the quantized model is kept under it, the views' digest
    and the versions, in `cache` (unset: `cache_root()`).
    """

    def __init__(
        self, vit: VisionTransformer, calibration: torch.Tensor, key: str, cache: Path | None = None
    ) -> None:
        import openvino as ov

        self._core = ov.Core()
        views = hashlib.sha256(calibration.numpy().tobytes()).hexdigest()[:12]
        versions = f"openvino-{version('openvino')}_nncf-{version('nncf')}"
        folder = (cache or cache_root()) / "openvino" / f"{key}_calibration@{views}_{versions}"
        path = folder / "model.xml"
        if not _is_whole(path):
            self._quantize(vit, calibration, path)
        try:
            self._model = self._core.read_model(path)
        except RuntimeError:  # its graph damaged: made again
            log.warning("the quantized encoder %s cannot be read: making it again", path)
            self._quantize(vit, calibration, path)
            self._model = self._core.read_model(path)
        self._compiled: dict[int, Any] = {}
        tokens = self(calibration).numpy()
        self.digest = hashlib.sha256(tokens.tobytes()).hexdigest()[:12]
        """The quantized model's tokens of the calibration views: what its features are (the
        .bin's bytes differ from one quantization to the next in one process, its tokens not)."""

    def _quantize(self, vit: VisionTransformer, calibration: torch.Tensor, path: Path) -> None:
        """Quantize `vit` into `path`: its .xml and .bin, and the .bin's digest beside them."""
        logging.getLogger("torch.utils.cpp_extension").setLevel(logging.ERROR)  # NNCF's import
        import nncf
        import openvino as ov

        log.info("quantizing the encoder for OpenVINO (once on this machine) into %s", path)
        samples = nncf.Dataset([view[None].numpy() for view in calibration])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the tracer's notes on timm's shape checks
            quantized = nncf.quantize(
                convert(vit),
                samples,
                model_type=nncf.ModelType.TRANSFORMER,
                subset_size=len(calibration),
            )
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"partial-{os.getpid()}.xml")
        ov.save_model(quantized, partial, compress_to_fp16=False)
        digest = _bin_digest(partial)
        partial.with_suffix(".bin").replace(path.with_suffix(".bin"))
        partial.replace(path)
        path.with_suffix(".sha256").write_text(digest)  # last: the model is whole

    def __call__(self, views: torch.Tensor) -> torch.Tensor:
        threads = torch.get_num_threads()
        if threads not in self._compiled:
            config = {"INFERENCE_NUM_THREADS": threads, "INFERENCE_PRECISION_HINT": "f32"}
            self._compiled[threads] = self._core.compile_model(self._model, "CPU", config)
        out = self._compiled[threads](views.contiguous().numpy())[0]
        return torch.from_numpy(np.ascontiguousarray(out))
