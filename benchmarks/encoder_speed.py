"""The encoder's backends side by side in one run: seconds to encode one control step's two views
and one feature-cache batch (16 frames of both views), and the features' fidelity against eager
fp32 (per-patch cosine on demonstration frames).

    .venv/bin/python benchmarks/encoder_speed.py --encoder dinov2_vits14 [--threads 1]

Backends: eager fp32 (today's default on CPUs without native bf16), eager bf16 (only where the CPU
has it natively), `torch.compile`, ONNX Runtime fp32, and int8 Linear layers with dynamic
activations in torch (`twin.encoder.quantize_int8`, the encoder `dinov2_vits14_int8`) and in ONNX
Runtime (`quantize_dynamic`). Both int8
backends scale a layer's activations over the whole input tensor, so each image is encoded alone
(a frame's features must not depend on the batch it is in); their time is of two such calls.
ONNX Runtime needs `pip install onnxruntime onnx` (`.[bench]`); without it those rows are skipped.
OpenVINO fp32, and OpenVINO int8 by NNCF's post-training quantization as the encoders `*_ov_int8`
build it (`twin.encoder_openvino`: transformer preset, static activation scales calibrated on the
twin's seeded calibration views, so a frame's features never depend on its batch).

Fidelity is measured twice: on the encoder as built (the random-init stand-in's LayerScale of
1e-5 leaves its transformer blocks almost inert, so any backend looks faithful) and on the same
weights with every LayerScale set to 1.0 (blocks that contribute). Neither is pretrained DINOv2:
the figures may not carry over to its weights. Frames: one recorded needle-pickup expert episode.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from machine import describe
from timm.layers import LayerScale
from timm.models.vision_transformer import VisionTransformer

from lab.data.datasets import open_dataset
from lab.data.recording import record
from twin.constants import OBS_IMAGE_FIXED, OBS_IMAGE_WRIST
from twin.encoder import Encoder, native_bf16, normalise, quantize_int8
from twin.encoder_openvino import OpenVinoViT, calibration_views, convert

CACHE_BATCH = 32
"""Views in one batch of the feature cache: 16 frames of both views (`lab.data.features`)."""

Backend = Callable[[torch.Tensor], torch.Tensor]
"""Normalised views `(B, 3, 224, 224)` float32 -> the ViT's patch tokens `(B, T, C)`."""


def demonstration_views(frames: int, seed: int = 0) -> torch.Tensor:
    """`frames` frames of both views of the expert episode of `seed`, `(2 * frames, 3, 224, 224)`
    in [0, 1], the two views of a frame side by side."""
    with tempfile.TemporaryDirectory() as tmp:
        record("needle_pickup/nominal", Path(tmp) / "demo", 1, seed=seed)
        table = open_dataset(Path(tmp) / "demo").hf_dataset
        picked = np.linspace(0, len(table) - 1, frames).astype(int).tolist()
        rows = table[picked]
        fixed, wrist = (torch.stack(list(rows[key])) for key in (OBS_IMAGE_FIXED, OBS_IMAGE_WRIST))
    return torch.stack([fixed, wrist], dim=1).flatten(0, 1).float()


def per_image(backend: Backend) -> Backend:
    return lambda x: torch.cat([backend(x[i : i + 1]) for i in range(x.shape[0])])


def torch_backends(vit: VisionTransformer) -> dict[str, Backend]:
    found: dict[str, Backend] = {"eager fp32": vit.forward_features}
    if native_bf16():
        bf16 = copy.deepcopy(vit).to(torch.bfloat16)
        found["eager bf16"] = lambda x: bf16.forward_features(x.to(torch.bfloat16)).float()
    found["torch.compile fp32"] = torch.compile(copy.deepcopy(vit).forward_features)
    int8 = quantize_int8(copy.deepcopy(vit))
    found["torch int8 dynamic, per image"] = per_image(int8.forward_features)  # type: ignore[operator,arg-type]
    return found


def onnx_backends(vit: VisionTransformer, folder: Path) -> dict[str, Backend]:
    try:
        import onnxruntime as ort
        from onnxruntime.quantization import QuantType, quantize_dynamic
    except ImportError:
        print("ONNX Runtime rows skipped: `pip install onnxruntime onnx`")
        return {}

    class Features(torch.nn.Module):  # the ViT a submodule: its weights become initializers
        def __init__(self) -> None:
            super().__init__()
            self.vit = vit

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.vit.forward_features(x)

    fp32, int8 = folder / "encoder.onnx", folder / "encoder_int8.onnx"
    torch.onnx.export(
        Features(),
        (torch.zeros(2, 3, 224, 224),),
        str(fp32),
        input_names=["x"],
        output_names=["tokens"],
        dynamic_axes={"x": {0: "batch"}, "tokens": {0: "batch"}},
        dynamo=False,
        opset_version=17,
    )
    quantize_dynamic(
        str(fp32), str(int8), weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul", "Gemm"]
    )  # the Linear layers, as in torch
    options = ort.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")  # idle: no CPU

    def session(path: Path) -> Backend:
        run = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"]).run
        return lambda x: torch.from_numpy(run(None, {"x": x.numpy()})[0])

    return {
        "ONNX Runtime fp32": session(fp32),
        "ONNX Runtime int8 dynamic, per image": per_image(session(int8)),
    }


def openvino_backends(vit: VisionTransformer, folder: Path) -> dict[str, Backend]:
    """OpenVINO's fp32 and the twin's OpenVINO int8 (`twin.encoder_openvino.OpenVinoViT`: NNCF's
    static scales calibrated on the twin's seeded calibration views), the latter kept in
    `folder`."""
    import openvino as ov

    calibration = normalise(torch.from_numpy(calibration_views()).permute(0, 3, 1, 2))
    int8 = OpenVinoViT(vit, calibration, "benchmark", folder)
    fp32 = ov.Core().compile_model(
        convert(vit), "CPU", {"INFERENCE_NUM_THREADS": torch.get_num_threads()}
    )
    return {
        "OpenVINO fp32": lambda x: torch.from_numpy(fp32(x.numpy())[0]),
        "OpenVINO int8 (NNCF, static; the twin's)": int8,
    }


def seconds(backend: Backend, step: torch.Tensor, repeats: int) -> float:
    """Median seconds of `backend` on one control step's two views."""
    with torch.inference_mode():
        backend(step)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            backend(step)
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def cosines(backend: Backend, reference: torch.Tensor, views: torch.Tensor) -> torch.Tensor:
    """Per-patch cosine of `backend`'s tokens against `reference` `(N, T, C)`, two views a call."""
    with torch.inference_mode():
        tokens = torch.cat([backend(views[i : i + 2]) for i in range(0, len(views), 2)])
    return torch.nn.functional.cosine_similarity(tokens, reference, dim=-1).flatten()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--encoder", default="dinov2_vits14")
    parser.add_argument(
        "--only",
        action="append",
        help="a backend to time, repeatable (unset: all; eager fp32 always)",
    )
    parser.add_argument("--frames", type=int, default=16, help="demonstration frames (x2 views)")
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per backend")
    parser.add_argument(
        "--threads", type=int, help="torch threads (unset: torch's; 1: as `twin run` and studies)"
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")  # the quantization API's deprecation notes
    encoder = Encoder.quiet(args.encoder, dtype=torch.float32)
    views = normalise(demonstration_views(args.frames))
    print(f"{describe()}; encoder {encoder.identity}; {len(views)} demonstration views")
    contributing = copy.deepcopy(encoder.vit)
    for module in contributing.modules():
        if isinstance(module, LayerScale):
            module.gamma.data.fill_(1.0)
    print("| backend | s per step (2 views) | speed-up | s per cache batch (16 x 2 views) "
          "| speed-up | cos mean, as built | cos min | cos mean, LayerScale 1.0 "
          "| cos min |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "built").mkdir()
        (Path(tmp) / "lifted").mkdir()
        built = {
            **torch_backends(encoder.vit),
            **onnx_backends(encoder.vit, Path(tmp) / "built"),
            **openvino_backends(encoder.vit, Path(tmp) / "built"),
        }
        lifted = {
            **torch_backends(contributing),
            **onnx_backends(contributing, Path(tmp) / "lifted"),
            **openvino_backends(contributing, Path(tmp) / "lifted"),
        }
        with torch.inference_mode():
            references = [
                built["eager fp32"](views),
                lifted["eager fp32"](views),
            ]
        base = batch_base = None
        wanted = None if args.only is None else {"eager fp32", *args.only}
        for name, backend in built.items():
            if wanted is not None and name not in wanted:
                continue
            step = seconds(backend, views[:2], args.repeats)
            batch = seconds(backend, views[:CACHE_BATCH], max(3, args.repeats // 4))
            base, batch_base = base or step, batch_base or batch
            fidelity = [
                cosines(b, ref, views)
                for b, ref in zip((backend, lifted[name]), references, strict=True)
            ]
            cells = " | ".join(f"{c.mean():.6f} | {c.min():.6f}" for c in fidelity)
            print(
                f"| {name} | {step:.3f} | {base / step:.2f}x | {batch:.3f} | "
                f"{batch_base / batch:.2f}x | {cells} |"
            )


if __name__ == "__main__":
    main()
