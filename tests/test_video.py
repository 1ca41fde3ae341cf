"""The videos a run, an evaluation and `twin sim` write: the same frames give the same file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from twin.video import write_mp4


def test_the_same_frames_give_the_same_bytes_every_time(tmp_path: Path) -> None:
    """libx264 with its macroblock tree on coded a frame of this noisy clip differently now and
    then (with its AVX-512 assembly), so two evaluations of the same seeds wrote different files."""
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (224, 448, 3), dtype=np.uint8) for _ in range(30)]
    written = set()
    for k in range(10):
        write_mp4(tmp_path / f"clip_{k}.mp4", frames, fps=10)
        written.add((tmp_path / f"clip_{k}.mp4").read_bytes())
    assert len(written) == 1


def test_an_odd_size_is_padded_to_an_even_one(tmp_path: Path) -> None:
    import av

    write_mp4(tmp_path / "odd.mp4", [np.full((5, 7, 3), 200, dtype=np.uint8)] * 3, fps=10)
    with av.open(str(tmp_path / "odd.mp4")) as container:
        decoded = [frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)]
    assert len(decoded) == 3 and decoded[0].shape == (6, 8, 3)
