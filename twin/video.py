"""Writing what the cameras saw: MP4 videos and PNG stills (OpenCV)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np


def side_by_side(images: Iterable[np.ndarray]) -> np.ndarray:
    """Concatenate RGB images `(H, W_i, 3)` left to right into `(H, sum W_i, 3)`."""
    return np.concatenate(list(images), axis=1)


def write_png(path: Path, image: np.ndarray) -> None:
    """Write an RGB uint8 image `(H, W, 3)`."""
    if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")


def write_mp4(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """Write RGB uint8 frames `(H, W, 3)`, all the same size, as an MP4 (mp4v)."""
    if not frames:
        raise ValueError("no frames to write")
    height, width = frames[0].shape[:2]
    fourcc = cv2.VideoWriter_fourcc(*"mp4v")  # type: ignore[attr-defined]
    writer = cv2.VideoWriter(str(path), fourcc, fps, (width, height))
    if not writer.isOpened():
        raise OSError(f"could not open {path} for writing an MP4")
    try:
        for frame in frames:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()
