"""Direct evaluation of the dVRK PSM's modified-DH table (shared/reference/dvrk_psm.md), an
oracle for the URDF: T_i = RotX(alpha_i) TransX(A_i) RotZ(theta_i) TransZ(D_i)."""

from __future__ import annotations

import numpy as np

# (alpha, A, theta, D, offset, type) per joint, straight from the table.
DH_TABLE = (
    (np.pi / 2, 0.0, 0.0, 0.0, np.pi / 2, "revolute"),
    (-np.pi / 2, 0.0, 0.0, 0.0, -np.pi / 2, "revolute"),
    (np.pi / 2, 0.0, 0.0, 0.0, -0.4318, "prismatic"),
    (0.0, 0.0, 0.0, 0.4162, 0.0, "revolute"),
    (-np.pi / 2, 0.0, 0.0, 0.0, -np.pi / 2, "revolute"),
    (-np.pi / 2, 0.0091, 0.0, 0.0, -np.pi / 2, "revolute"),
)
TOOL_TIP_OFFSET = np.array(
    [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(axis: int, d: float) -> np.ndarray:
    t = np.eye(4)
    t[axis, 3] = d
    return t


def dh_fk(q: np.ndarray) -> np.ndarray:
    """Tool-tip pose in the RCM frame (4x4) for joint positions `(6,)`."""
    t = np.eye(4)
    for (alpha, a, theta, d, offset, kind), qi in zip(DH_TABLE, q, strict=True):
        if kind == "revolute":
            theta = theta + qi + offset
        else:
            d = d + qi + offset
        t = t @ _rot_x(alpha) @ _trans(0, a) @ _rot_z(theta) @ _trans(2, d)
    return t @ TOOL_TIP_OFFSET
