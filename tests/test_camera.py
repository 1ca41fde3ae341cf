"""Both cameras: shape, determinism, and the wrist camera moving with the tool."""

from __future__ import annotations

import numpy as np
import pytest

from twin import World
from twin.constants import CAMERA_NAMES


def test_views_are_224_rgb(world: World) -> None:
    for name in CAMERA_NAMES:
        image = world.render(name)
        assert image.shape == (224, 224, 3) and image.dtype == np.uint8
        assert image.std() > 5.0  # a scene, not a blank frame


def test_the_set_up_built_pybullet_with_numpy() -> None:
    """`scripts/bootstrap.sh` builds PyBullet with numpy, so a picture comes back as an array,
    not as a tuple of 200,704 ints that costs more to convert than to render."""
    from twin.bullet import pb

    assert pb.isNumpyEnabled(), "rebuild PyBullet with numpy: rm .venv/.installed; make setup"


def test_same_seed_same_images() -> None:
    frames = []
    for _ in range(2):
        with World(seed=3) as world:
            world.psm.move_jp(np.array([0.2, 0.1, 0.13, 0.5, 0.2, 0.1]))
            for _ in range(3):
                world.step()
            frames.append([world.render(name) for name in CAMERA_NAMES])
    for a, b in zip(*frames, strict=True):
        np.testing.assert_array_equal(a, b)


def test_wrist_camera_moves_with_the_tool(world: World) -> None:
    fixed, wrist = world.render("fixed"), world.render("wrist")
    world.psm.servo_jp(np.array([0.25, -0.2, 0.14, 1.0, 0.0, 0.0]))
    for _ in range(10):
        world.step()
    # The wrist camera sees the whole scene move; the fixed one only the instrument.
    assert changed_fraction(world.render("wrist"), wrist) > 0.3
    assert 0.0 < changed_fraction(world.render("fixed"), fixed) < 0.2


def changed_fraction(a: np.ndarray, b: np.ndarray) -> float:
    return float((np.abs(a.astype(int) - b).sum(axis=2) > 0).mean())


def test_unknown_camera_lists_the_valid_ones(world: World) -> None:
    with pytest.raises(ValueError, match="fixed, wrist"):
        world.render("endoscope")
