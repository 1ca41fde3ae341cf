"""The PSM model: it validates, loads, and steps under random commands without NaN or limit
violations."""

from __future__ import annotations

import numpy as np
import pytest
import yourdfpy

from twin import World
from twin.constants import (
    JAW_LOWER,
    JAW_UPPER,
    JOINT_LOWER,
    JOINT_NAMES,
    JOINT_UPPER,
    PSM_URDF,
    VELOCITY_LIMITS,
)


def test_urdf_validates_in_yourdfpy() -> None:
    robot = yourdfpy.URDF.load(str(PSM_URDF))
    assert robot.validate()
    assert robot.actuated_joint_names == [*JOINT_NAMES, "jaw_left", "jaw_right"]
    for name, lower, upper in zip(JOINT_NAMES, JOINT_LOWER, JOINT_UPPER, strict=True):
        limit = robot.joint_map[name].limit
        assert (limit.lower, limit.upper) == pytest.approx((lower, upper))


def test_model_loads_in_pybullet(world: World) -> None:
    assert len(world.psm.joint_indices) == 6
    assert set(world.psm.link_index) >= {"tool_tip_link", "jaw_left_link", "jaw_right_link"}


def test_one_second_of_random_commands_keeps_every_limit() -> None:
    rng = np.random.default_rng(7)
    with World(seed=7) as world:
        psm = world.psm
        for _ in range(10):  # 10 control periods = 1 s
            # Half of the range beyond each limit on both sides: the arm must clip them.
            span = JOINT_UPPER - JOINT_LOWER
            psm.servo_jp(rng.uniform(JOINT_LOWER - 0.5 * span, JOINT_UPPER + 0.5 * span))
            psm.jaw.servo_jp(rng.uniform(JAW_LOWER - 0.5, JAW_UPPER + 0.5))
            world.step()
            js = psm.measured_js()
            for field in (js.position, js.velocity, js.effort, psm.measured_cp().ravel()):
                assert np.all(np.isfinite(field))
            assert np.all(js.position >= JOINT_LOWER - 1e-3)
            assert np.all(js.position <= JOINT_UPPER + 1e-3)
            assert np.all(np.abs(js.velocity) <= VELOCITY_LIMITS * 1.01)
            jaw = psm.jaw.measured_js().position[0]
            assert JAW_LOWER - 1e-2 <= jaw <= JAW_UPPER + 1e-2
