"""Forward and inverse kinematics of the PSM from its URDF, with pytorch-kinematics.

Poses are 4x4 homogeneous transforms of the tool tip in the RCM frame (the dVRK's
`local/measured_cp`). Every function takes a single configuration `(6,)` or a batch `(B, 6)` and
returns the matching shape.
"""

from __future__ import annotations

import numpy as np
import pytorch_kinematics as pk
import torch
from pytorch_kinematics.transforms import matrix_to_axis_angle

from twin.constants import JOINT_LOWER, JOINT_NAMES, JOINT_UPPER, PSM_URDF, TOOL_TIP_LINK


class IKError(RuntimeError):
    """Inverse kinematics did not reach the pose within tolerance."""


class Kinematics:
    """Kinematics of the serial chain RCM -> tool tip (6 joints, jaws excluded).

    Computation runs in float64 on the CPU; inputs and outputs are numpy arrays.
    """

    def __init__(self) -> None:
        chain = pk.build_serial_chain_from_urdf(PSM_URDF.read_bytes(), TOOL_TIP_LINK)
        if tuple(chain.get_joint_parameter_names()) != JOINT_NAMES:
            raise ValueError(
                f"URDF chain joints {chain.get_joint_parameter_names()} != {JOINT_NAMES}"
            )
        self._chain = chain.to(dtype=torch.float64)
        self.lower = JOINT_LOWER.copy()
        self.upper = JOINT_UPPER.copy()

    @staticmethod
    def _batch(q: np.ndarray) -> tuple[torch.Tensor, bool]:
        q = np.asarray(q, dtype=np.float64)
        single = q.ndim == 1
        if q.shape[-1] != len(JOINT_NAMES) or q.ndim not in (1, 2):
            raise ValueError(f"expected joint positions of shape (6,) or (B, 6), got {q.shape}")
        return torch.as_tensor(np.atleast_2d(q)), single

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Tool-tip pose in the RCM frame: `(6,) -> (4, 4)` or `(B, 6) -> (B, 4, 4)`."""
        th, single = self._batch(q)
        m = self._chain.forward_kinematics(th).get_matrix().numpy()
        return m[0] if single else m

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian in the RCM frame, rows `[v; w]`: `(6,) -> (6, 6)` or `(B, 6, 6)`."""
        th, single = self._batch(q)
        j = self._chain.jacobian(th).numpy()
        return j[0] if single else j

    def ik(
        self,
        target: np.ndarray,
        q_seed: np.ndarray,
        *,
        tol_m: float = 1e-6,
        tol_rad: float = 1e-5,
        max_iters: int = 200,
        damping: float = 1e-3,
    ) -> np.ndarray:
        """Joint positions within the limits that put the tool tip at `target`.

        Levenberg-Marquardt from `q_seed`, clipped to the joint limits after every step.
        `target`: (4, 4) or (B, 4, 4); `q_seed`: (6,) or (B, 6). Raises `IKError` naming the
        residual when a pose is not reached (out of reach or beyond the joint limits).
        """
        th, single = self._batch(q_seed)
        goal = torch.as_tensor(np.asarray(target, dtype=np.float64).reshape(-1, 4, 4))
        if goal.shape[0] != th.shape[0]:
            raise ValueError(f"{goal.shape[0]} targets for {th.shape[0]} seeds")
        lower, upper = torch.as_tensor(self.lower), torch.as_tensor(self.upper)
        eye = torch.eye(6, dtype=torch.float64)
        lam = torch.full((th.shape[0], 1, 1), damping, dtype=torch.float64)
        err = self._pose_error(goal, self._chain.forward_kinematics(th).get_matrix())
        for _ in range(max_iters):
            if self._converged(err, tol_m, tol_rad).all():
                break
            # Levenberg-Marquardt: a damped step, kept where it lowers the error.
            jac = self._chain.jacobian(th)
            jjt = jac @ jac.transpose(1, 2) + lam**2 * eye
            step = (jac.transpose(1, 2) @ torch.linalg.solve(jjt, err.unsqueeze(-1))).squeeze(-1)
            trial = torch.clamp(th + step, lower, upper)
            trial_err = self._pose_error(goal, self._chain.forward_kinematics(trial).get_matrix())
            better = trial_err.norm(dim=1) < err.norm(dim=1)
            th = torch.where(better[:, None], trial, th)
            err = torch.where(better[:, None], trial_err, err)
            lam = torch.where(better[:, None, None], lam / 3.0, lam * 4.0).clamp(1e-6, 1e3)
        ok = self._converged(err, tol_m, tol_rad)
        if not ok.all():
            bad = int((~ok).nonzero()[0, 0])
            raise IKError(
                f"IK did not converge for pose {bad}: position error "
                f"{float(err[bad, :3].norm()) * 1e3:.3f} mm, orientation error "
                f"{float(err[bad, 3:].norm()):.2e} rad (out of reach or beyond the joint limits)"
            )
        q = th.numpy()
        return q[0] if single else q

    @staticmethod
    def _pose_error(goal: torch.Tensor, current: torch.Tensor) -> torch.Tensor:
        """`(B, 6)` error `[dp; dw]` in the base frame between two `(B, 4, 4)` poses."""
        dp = goal[:, :3, 3] - current[:, :3, 3]
        rot = goal[:, :3, :3] @ current[:, :3, :3].transpose(1, 2)
        return torch.cat([dp, matrix_to_axis_angle(rot)], dim=1)

    @staticmethod
    def _converged(err: torch.Tensor, tol_m: float, tol_rad: float) -> torch.Tensor:
        return (err[:, :3].norm(dim=1) < tol_m) & (err[:, 3:].norm(dim=1) < tol_rad)
