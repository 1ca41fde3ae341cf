"""Writing what the cameras saw: MP4 videos (PyAV) and PNG stills (OpenCV)."""

from __future__ import annotations

from collections.abc import Iterable
from fractions import Fraction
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


X264_OPTIONS: dict[str, object] = {"crf": "20", "threads": "1", "x264-params": "mbtree=0"}
"""libx264's settings: the same frames give the same bytes every time. One thread; and no
macroblock tree, whose lookahead now and then codes a frame of the same input differently
(with x264's assembly on)."""


def write_mp4(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """Write RGB uint8 frames `(H, W, 3)`, all the same size, as an H.264 MP4 (yuv420p, the one a
    browser plays; an odd width or height is padded by a black pixel)."""
    import av  # PyAV, lerobot's video library

    if not frames:
        raise ValueError("no frames to write")
    height, width = frames[0].shape[:2]
    pad = ((0, height % 2), (0, width % 2), (0, 0))
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
        stream.width, stream.height = width + width % 2, height + height % 2
        stream.pix_fmt = "yuv420p"
        stream.options = dict(X264_OPTIONS)
        for frame in frames:
            image = av.VideoFrame.from_ndarray(np.pad(frame, pad), format="rgb24")
            container.mux(stream.encode(image))
        container.mux(stream.encode(None))
