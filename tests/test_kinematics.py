"""FK against the DH table and PyBullet; Jacobian against finite differences; IK round trips."""

from __future__ import annotations

import numpy as np
import pytest
from dvrk_dh import dh_fk
from helpers import random_joints, rotation_angle

from twin import IKError, Kinematics, World
from twin.bullet import pb


@pytest.fixture(scope="module")
def kin() -> Kinematics:
    return Kinematics()


def test_fk_equals_dh_table(kin: Kinematics) -> None:
    qs = random_joints(np.random.default_rng(1), 200, margin=0.0)
    poses = kin.fk(qs)
    assert poses.shape == (200, 4, 4)
    for q, pose in zip(qs, poses, strict=True):
        expected = dh_fk(q)
        assert np.linalg.norm(pose[:3, 3] - expected[:3, 3]) <= 1e-5
        assert rotation_angle(pose, expected) <= 1e-4


def test_fk_of_home_is_straight_down(kin: Kinematics) -> None:
    pose = kin.fk(np.array([0.0, 0.0, 0.12, 0.0, 0.0, 0.0]))
    # 0.12 m inserted, minus the 0.0156 m net shaft offset, plus the 9.1 mm wrist link.
    np.testing.assert_allclose(pose[:3, 3], [0.0, 0.0, -(0.12 - 0.0156) - 0.0091], atol=1e-9)
    np.testing.assert_allclose(pose[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)


def test_fk_equals_pybullet_link_pose(world: World) -> None:
    psm = world.psm
    for q in random_joints(np.random.default_rng(2), 25, margin=0.0):
        for joint, value in zip(psm.joint_indices, q, strict=True):
            pb.resetJointState(psm.body, joint, float(value), physicsClientId=world.client)
        expected = world.world_from_rcm @ dh_fk(q)
        measured = psm.measured_cp()
        assert np.linalg.norm(measured[:3, 3] - expected[:3, 3]) <= 1e-5
        assert rotation_angle(measured, expected) <= 1e-4
        local = psm.local_measured_cp()
        assert np.linalg.norm(local[:3, 3] - dh_fk(q)[:3, 3]) <= 1e-5
        assert rotation_angle(local, dh_fk(q)) <= 1e-4


def test_jacobian_matches_finite_differences(kin: Kinematics) -> None:
    q = random_joints(np.random.default_rng(3), 1)[0]
    jac = kin.jacobian(q)
    eps = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = eps
        plus, minus = kin.fk(q + dq), kin.fk(q - dq)
        np.testing.assert_allclose((plus[:3, 3] - minus[:3, 3]) / (2 * eps), jac[:3, i], atol=1e-6)
        skew = (plus[:3, :3] - minus[:3, :3]) / (2 * eps) @ kin.fk(q)[:3, :3].T
        omega = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
        np.testing.assert_allclose(omega, jac[3:, i], atol=1e-6)


def test_ik_round_trips_within_a_tenth_of_a_millimetre(kin: Kinematics) -> None:
    rng = np.random.default_rng(4)
    qs = random_joints(rng, 100, margin=0.1)
    targets = kin.fk(qs)
    seeds = np.clip(qs + rng.normal(0.0, 0.15, size=qs.shape), kin.lower, kin.upper)
    solved = kin.ik(targets, seeds)
    assert solved.shape == (100, 6)
    assert np.all(solved >= kin.lower) and np.all(solved <= kin.upper)
    reached = kin.fk(solved)
    errors = np.linalg.norm(reached[:, :3, 3] - targets[:, :3, 3], axis=1)
    assert errors.max() <= 1e-4
    assert max(rotation_angle(a, b) for a, b in zip(reached, targets, strict=True)) <= 1e-4


def test_ik_single_pose_shape(kin: Kinematics) -> None:
    q = np.array([0.1, -0.2, 0.13, 0.3, 0.2, -0.1])
    solved = kin.ik(kin.fk(q), q + 0.05)
    assert solved.shape == (6,)
    assert np.linalg.norm(kin.fk(solved)[:3, 3] - kin.fk(q)[:3, 3]) <= 1e-4


def test_ik_refuses_an_unreachable_pose(kin: Kinematics) -> None:
    target = kin.fk(np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0]))
    target[2, 3] = -0.5  # 500 mm below the RCM: beyond the 240 mm insertion range
    with pytest.raises(IKError, match="did not converge"):
        kin.ik(target, np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0]))


def test_fk_rejects_a_wrong_shape(kin: Kinematics) -> None:
    with pytest.raises(ValueError, match="shape"):
        kin.fk(np.zeros(5))
