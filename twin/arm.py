"""The PSM in PyBullet with a CRTK-style API named after the dVRK's.

Commands only change a setpoint; the world applies it to the joint motors at every physics
step (`World.step()`), so a command takes effect over the following control period.

Command rules, the same for the arm and the jaw:
- a command with the wrong shape or any NaN/inf raises `CommandError` and changes nothing;
- joint goals outside the joint limits are **clipped** to the limits (`servo_*`, `interpolate_jp`,
  `move_*`), as the dVRK clips them, and counted (`PSM.clipped_goals`);
- Cartesian goals go through inverse kinematics and raise `IKError` when unreachable;
- `servo_*` goals are taken as they are, as the dVRK's PID takes each goal (the motors are
  capped at the dVRK's `move_*` velocity limits), so a slow stream of them leaves the arm at rest
  between goals; `interpolate_jp` (CRTK's command for slow streams) moves the setpoint linearly
  from the previous goal to the new one over one control period, its constant velocity fed
  forward (clipped to the velocity limits: the goal is then reached later); `move_*` goals follow
  a ruckig trajectory within the velocity, acceleration and jerk limits and end at rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.bullet import pb
from twin.constants import (
    ACCELERATION_LIMITS,
    CONTROL_PERIOD,
    EFFORT_LIMITS,
    JAW_ACCELERATION_LIMIT,
    JAW_EFFORT_LIMIT,
    JAW_JERK_LIMIT,
    JAW_JOINT_NAMES,
    JAW_LOWER,
    JAW_UPPER,
    JAW_VELOCITY_LIMIT,
    JERK_LIMITS,
    JOINT_LOWER,
    JOINT_NAMES,
    JOINT_UPPER,
    LINK_FRICTION,
    PHYSICS_HZ,
    TOOL_TIP_LINK,
    VELOCITY_LIMITS,
)
from twin.kinematics import Kinematics
from twin.trajectory import JointTrajectory

POSITION_GAIN = 0.6
VELOCITY_GAIN = 1.0


class CommandError(ValueError):
    """A command was refused (wrong shape, NaN or inf); the setpoint is unchanged."""


@dataclass(frozen=True)
class JointState:
    """CRTK joint state; each field `(n,)` (rad, insertion in m; effort N*m or N)."""

    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def pose_matrix(position: np.ndarray, quaternion_xyzw: np.ndarray) -> np.ndarray:
    """4x4 transform from a position `(3,)` and a PyBullet quaternion `(4,)` (x, y, z, w)."""
    t = np.eye(4)
    t[:3, :3] = np.asarray(pb.getMatrixFromQuaternion(quaternion_xyzw)).reshape(3, 3)
    t[:3, 3] = position
    return t


def link_pose(client: int, body: int, link: int) -> np.ndarray:
    """World pose (4x4) of a link's URDF frame; link -1 is the body's base."""
    if link == -1:
        position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=client)
        return pose_matrix(np.asarray(position), np.asarray(orientation))
    state = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
    return pose_matrix(np.asarray(state[4]), np.asarray(state[5]))


class _Setpoint:
    """Setpoint of `n` joints: direct goals (servo), linear interpolation over one control period
    (interpolate) or ruckig trajectories (move), clipped to the position limits and advanced
    once per physics step."""

    def __init__(
        self,
        start: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        limits: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> None:
        self.lower, self.upper, self.limits = lower, upper, limits
        self.position = np.clip(np.asarray(start, dtype=float), lower, upper)
        self.velocity = np.zeros_like(self.position)
        self.acceleration = np.zeros_like(self.position)
        self.trajectory: JointTrajectory | None = None
        self.goal: np.ndarray | None = None
        """The goal `interpolate` moves towards (None once reached, or for the other commands)."""
        self.clipped = 0
        """Goals that lay outside the position limits and were clipped to them."""

    def finite(self, command: np.ndarray) -> np.ndarray:
        """`command` as a float array of the setpoint's shape; `CommandError` otherwise."""
        command = np.asarray(command, dtype=float)
        if command.shape != self.position.shape:
            raise CommandError(f"expected shape {self.position.shape}, got {command.shape}")
        if not np.all(np.isfinite(command)):
            raise CommandError(f"refused a non-finite joint command {command.tolist()}")
        return command

    def checked(self, goal: np.ndarray) -> np.ndarray:
        """A finite goal clipped to the position limits (counted in `clipped` when it was out)."""
        goal = self.finite(goal)
        inside = np.clip(goal, self.lower, self.upper)
        self.clipped += int(not np.array_equal(inside, goal))
        return inside

    def servo(self, goal: np.ndarray, velocity: np.ndarray | None = None) -> None:
        self.position = self.checked(goal)
        self.velocity = np.zeros_like(self.position) if velocity is None else self.finite(velocity)
        self.acceleration[:] = 0.0
        self.trajectory, self.goal = None, None

    def interpolate(self, goal: np.ndarray, period: float) -> None:
        """Move linearly from the setpoint to `goal` over `period` seconds, at a velocity clipped
        to the velocity limits (then the goal is reached later)."""
        goal = self.checked(goal)
        vmax = self.limits[0]
        self.velocity = np.clip((goal - self.position) / period, -vmax, vmax)
        self.acceleration[:] = 0.0
        self.trajectory, self.goal = None, goal

    def move(self, goal: np.ndarray) -> None:
        goal = self.checked(goal)
        self.goal = None
        self.trajectory = JointTrajectory(
            self.position, self.velocity, self.acceleration, goal, self.limits, 1.0 / PHYSICS_HZ
        )

    def hold(self) -> None:
        self.servo(self.position)

    def advance(self) -> None:
        if self.goal is not None:
            self._interpolate_step()
        if self.trajectory is None:
            return
        pos, vel, acc = self.trajectory.step()
        self.position = np.clip(pos, self.lower, self.upper)
        self.velocity, self.acceleration = vel, acc
        if self.trajectory.done:
            self.trajectory = None

    def _interpolate_step(self) -> None:
        """One physics step towards `goal`: a joint that reached it last step stops; one that
        reaches it in this step lands on it, still moving (so a stream of goals, each given as
        the previous one is reached, moves on without stopping)."""
        assert self.goal is not None
        remaining = self.goal - self.position
        at_goal = remaining == 0.0
        self.velocity = np.where(at_goal, 0.0, self.velocity)
        step = self.velocity / PHYSICS_HZ
        arrives = np.abs(remaining) <= np.abs(step) * (1.0 + 1e-9) + 1e-15
        self.position = np.where(arrives, self.goal, self.position + step)
        if np.all(at_goal):
            self.goal = None


class Jaw:
    """The jaw as a separate CRTK device: one opening angle (rad, 0 = closed, negative squeezes);
    each finger turns by half of it."""

    def __init__(self, client: int, body: int, finger_joints: tuple[int, int]) -> None:
        self._client, self._body, self._joints = client, body, finger_joints
        self._setpoint = _Setpoint(
            np.zeros(1),
            np.array([JAW_LOWER]),
            np.array([JAW_UPPER]),
            (
                np.array([JAW_VELOCITY_LIMIT]),
                np.array([JAW_ACCELERATION_LIMIT]),
                np.array([JAW_JERK_LIMIT]),
            ),
        )

    def measured_js(self) -> JointState:
        states = pb.getJointStates(self._body, self._joints, physicsClientId=self._client)
        return JointState(
            position=np.array([sum(s[0] for s in states)]),
            velocity=np.array([sum(s[1] for s in states)]),
            effort=np.array([sum(s[3] for s in states) / 2.0]),
        )

    def setpoint_js(self) -> JointState:
        sp = self._setpoint
        return JointState(sp.position.copy(), sp.velocity.copy(), np.zeros(1))

    def servo_jp(self, angle: float) -> None:
        self._setpoint.servo(np.atleast_1d(angle))

    def interpolate_jp(self, angle: float) -> None:
        """Move to `angle` linearly over one control period (see `PSM.interpolate_jp`)."""
        self._setpoint.interpolate(np.atleast_1d(angle), CONTROL_PERIOD)

    def move_jp(self, angle: float) -> None:
        self._setpoint.move(np.atleast_1d(angle))

    def is_busy(self) -> bool:
        return self._setpoint.trajectory is not None

    def _apply(self) -> None:
        self._setpoint.advance()
        half = float(self._setpoint.position[0]) / 2.0
        for joint in self._joints:
            pb.setJointMotorControl2(
                self._body,
                joint,
                pb.POSITION_CONTROL,
                targetPosition=half,
                targetVelocity=float(self._setpoint.velocity[0]) / 2.0,
                force=JAW_EFFORT_LIMIT / 2.0,
                positionGain=POSITION_GAIN,
                velocityGain=VELOCITY_GAIN,
                maxVelocity=JAW_VELOCITY_LIMIT / 2.0,
                physicsClientId=self._client,
            )


class PSM:
    """The Patient Side Manipulator: six joints (yaw, pitch, insertion, roll, wrist pitch,
    wrist yaw) and a `jaw`. Cartesian poses are of the tool tip, 4x4 homogeneous transforms."""

    def __init__(
        self, client: int, body: int, world_from_rcm: np.ndarray, start: np.ndarray
    ) -> None:
        self.client, self.body = client, body
        self.world_from_rcm = np.array(world_from_rcm, dtype=float)
        self.kinematics = Kinematics()
        index = {
            pb.getJointInfo(body, i, physicsClientId=client)[1].decode(): i
            for i in range(pb.getNumJoints(body, physicsClientId=client))
        }
        self.joint_indices = tuple(index[name] for name in JOINT_NAMES)
        self.tool_tip_link = index["tool_tip"]
        self.link_index = {
            pb.getJointInfo(body, i, physicsClientId=client)[12].decode(): i for i in index.values()
        }
        if TOOL_TIP_LINK not in self.link_index:
            raise ValueError(f"the PSM model has no link {TOOL_TIP_LINK!r}")
        self.jaw = Jaw(client, body, (index[JAW_JOINT_NAMES[0]], index[JAW_JOINT_NAMES[1]]))
        self._setpoint = _Setpoint(
            start, JOINT_LOWER, JOINT_UPPER, (VELOCITY_LIMITS, ACCELERATION_LIMITS, JERK_LIMITS)
        )
        for joint, q in zip(self.joint_indices, self._setpoint.position, strict=True):
            pb.resetJointState(body, joint, float(q), physicsClientId=client)
        for link, friction in LINK_FRICTION.items():
            pb.changeDynamics(
                body, self.link_index[link], lateralFriction=friction, physicsClientId=client
            )

    # -- joint space -------------------------------------------------------------------------
    def measured_js(self) -> JointState:
        """Measured positions, velocities and motor efforts of the six joints."""
        states = pb.getJointStates(self.body, self.joint_indices, physicsClientId=self.client)
        return JointState(
            position=np.array([s[0] for s in states]),
            velocity=np.array([s[1] for s in states]),
            effort=np.array([s[3] for s in states]),
        )

    def setpoint_js(self) -> JointState:
        """The commanded setpoint; position control, so the effort field is zero."""
        sp = self._setpoint
        return JointState(sp.position.copy(), sp.velocity.copy(), np.zeros(len(JOINT_NAMES)))

    def servo_jp(self, q: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Direct joint goal `(6,)`, clipped to the joint limits; optionally with a velocity
        feed-forward `(6,)` (CRTK's servo_jp takes both)."""
        self._setpoint.servo(q, velocity)

    def interpolate_jp(self, q: np.ndarray) -> None:
        """Joint goal `(6,)`, clipped to the joint limits, reached linearly over one control
        period: at every physics step the setpoint moves by its share, with that constant
        velocity fed forward (clipped to the velocity limits, the goal then reached later). For a
        client streaming goals once per period, as the policies and experts do at 10 Hz."""
        self._setpoint.interpolate(q, CONTROL_PERIOD)

    @property
    def clipped_goals(self) -> int:
        """Joint goals of the arm that lay outside the joint limits and were clipped to them, as
        the dVRK clips them, since the arm was made."""
        return self._setpoint.clipped

    def servo_jr(self, dq: np.ndarray) -> None:
        """Joint goal relative to the current setpoint, `(6,)`."""
        self._setpoint.servo(self._setpoint.position + self._setpoint.finite(dq))

    def move_jp(self, q: np.ndarray) -> None:
        """Ruckig trajectory to the joint goal `(6,)`, within velocity/acceleration/jerk limits."""
        self._setpoint.move(q)

    def is_busy(self) -> bool:
        """True while a `move_*` trajectory of the arm is running."""
        return self._setpoint.trajectory is not None

    def hold(self) -> None:
        """Stay at the current setpoint (`servo_jp(setpoint_jp)`), ending any `move_*`."""
        self._setpoint.hold()

    # -- Cartesian space ---------------------------------------------------------------------
    def measured_cp(self) -> np.ndarray:
        """Tool-tip pose in the world frame, 4x4."""
        return link_pose(self.client, self.body, self.tool_tip_link)

    def local_measured_cp(self) -> np.ndarray:
        """Tool-tip pose in the RCM frame, 4x4: the pose the dVRK's DH table gives."""
        return self.kinematics.fk(self.measured_js().position)

    def servo_cp(self, pose_world: np.ndarray) -> None:
        """Direct Cartesian goal (tool tip, world frame, 4x4), via IK from the setpoint."""
        self._setpoint.servo(self._ik(pose_world))

    def move_cp(self, pose_world: np.ndarray) -> None:
        """Trajectory to a Cartesian goal (world frame); interpolates in joint space."""
        self._setpoint.move(self._ik(pose_world))

    def _ik(self, pose_world: np.ndarray) -> np.ndarray:
        pose_world = np.asarray(pose_world, dtype=float)
        if pose_world.shape != (4, 4) or not np.all(np.isfinite(pose_world)):
            raise CommandError(f"expected a finite 4x4 pose, got shape {pose_world.shape}")
        local = np.linalg.solve(self.world_from_rcm, pose_world)
        return self.kinematics.ik(local, self._setpoint.position)

    # -- simulation --------------------------------------------------------------------------
    def _apply(self) -> None:
        """Advance the setpoints one physics step and send them to the motors."""
        self._setpoint.advance()
        sp = self._setpoint
        for i, joint in enumerate(self.joint_indices):
            pb.setJointMotorControl2(
                self.body,
                joint,
                pb.POSITION_CONTROL,
                targetPosition=float(sp.position[i]),
                targetVelocity=float(sp.velocity[i]),
                force=float(EFFORT_LIMITS[i]),
                positionGain=POSITION_GAIN,
                velocityGain=VELOCITY_GAIN,
                maxVelocity=float(VELOCITY_LIMITS[i]),
                physicsClientId=self.client,
            )
        self.jaw._apply()
