"""The twin's two RGB cameras, 224x224, rendered by PyBullet's TinyRenderer (deterministic).

- `fixed`: a workspace view from above and to the side, fixed in the world.
- `wrist`: rigidly attached to the instrument shaft 22 mm above the wrist and 22 mm off the
  shaft axis (on a bracket), looking past the jaws; it moves and rolls with the tool.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.bullet import pb
from twin.constants import CAMERA_NAMES, IMAGE_SIZE


@dataclass(frozen=True)
class CameraSpec:
    """Pinhole camera. Positions in m; `fov_deg` is the vertical field of view."""

    fov_deg: float
    near: float
    far: float

    def projection(self) -> list[float]:
        return pb.computeProjectionMatrixFOV(self.fov_deg, 1.0, self.near, self.far)


FIXED_EYE = np.array([0.11, -0.15, 0.15])
FIXED_TARGET = np.array([0.0, 0.0, 0.02])
FIXED_SPEC = CameraSpec(fov_deg=38.0, near=0.02, far=1.0)

WRIST_EYE_IN_SHAFT = np.array([0.022, 0.0, -0.022])
"""Wrist camera position in the shaft (roll link) frame, whose z axis runs down the shaft."""
WRIST_TARGET_IN_SHAFT = np.array([0.0, 0.0, 0.03])
"""The point the wrist camera looks at: 30 mm past the wrist, beyond the jaw tips."""
WRIST_SPEC = CameraSpec(fov_deg=60.0, near=0.003, far=0.6)

LIGHT_DIRECTION = [0.3, -0.5, 1.0]
RENDER_OPTIONS = {"renderer": pb.ER_TINY_RENDERER, "lightDirection": LIGHT_DIRECTION, "shadow": 0}
"""`getCameraImage`'s settings beyond the size and the matrices. Without a segmentation mask
(`flags=pb.ER_NO_SEGMENTATION_MASK`) the images are the same bit for bit and no faster
(`benchmarks/render_speed.py`, docs/results/speed.md)."""


def fixed_view() -> tuple[list[float], list[float]]:
    """View and projection matrices of the fixed camera."""
    view = pb.computeViewMatrix(FIXED_EYE.tolist(), FIXED_TARGET.tolist(), [0.0, 0.0, 1.0])
    return view, FIXED_SPEC.projection()


def wrist_view(world_from_shaft: np.ndarray) -> tuple[list[float], list[float]]:
    """View and projection matrices of the wrist camera for a shaft pose (4x4, world frame)."""
    eye = world_from_shaft[:3, :3] @ WRIST_EYE_IN_SHAFT + world_from_shaft[:3, 3]
    target = world_from_shaft[:3, :3] @ WRIST_TARGET_IN_SHAFT + world_from_shaft[:3, 3]
    up = world_from_shaft[:3, 0]
    view = pb.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist())
    return view, WRIST_SPEC.projection()


def render(
    client: int, view: list[float], projection: list[float], options: dict | None = None
) -> np.ndarray:
    """RGB image `(224, 224, 3)` uint8, under `options` (None: `RENDER_OPTIONS`)."""
    _, _, rgba, _, _ = pb.getCameraImage(
        IMAGE_SIZE,
        IMAGE_SIZE,
        viewMatrix=view,
        projectionMatrix=projection,
        physicsClientId=client,
        **(RENDER_OPTIONS if options is None else options),
    )
    image = np.asarray(rgba, dtype=np.uint8).reshape(IMAGE_SIZE, IMAGE_SIZE, 4)
    return np.ascontiguousarray(image[:, :, :3])


def check_camera_name(name: str) -> str:
    """`name` if it is a camera of the twin; a `ValueError` listing the cameras otherwise."""
    if name not in CAMERA_NAMES:
        raise ValueError(f"unknown camera {name!r}; valid: {', '.join(CAMERA_NAMES)}")
    return name
