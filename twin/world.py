"""The simulated scene: one PyBullet client in DIRECT mode, a table with a tray, the PSM.

The client id is held by the world and passed explicitly to everything that talks to PyBullet;
nothing uses PyBullet's implicit default client.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from twin.arm import PSM, link_pose
from twin.bullet import pb
from twin.camera import check_camera_name, fixed_view, render, wrist_view
from twin.constants import (
    CONTROL_PERIOD,
    HOME_JOINTS,
    PHYSICS_HZ,
    PSM_URDF,
    RCM_POSITION_WORLD,
    SHAFT_LINK,
    SUBSTEPS,
)

TRAY_HALF_EXTENTS = (0.09, 0.09, 0.002)
"""The tray's top face is the work surface, at z = 0."""
TRAY_TEXTURE = PSM_URDF.parent.parent / "textures" / "tray_grid.png"
"""A silicone training pad with a grid, so that camera motion shows in the images."""
TRAY_FRICTION = 0.1
"""The tray is smooth: the jaw fingers that reach it through a foam board or pad (an offset arm)
slide on it; with PyBullet's default they stuck and slipped, and the wrist chattered."""
TABLE_HALF_EXTENTS = (0.6, 0.6, 0.02)
TABLE_TOP = -2 * TRAY_HALF_EXTENTS[2]
"""The table around the tray is lower than the work surface by the tray's thickness."""


class World:
    """A seeded twin scene. `World(seed=0)` builds it; `world.psm` is the arm.

    Physics runs at 240 Hz; `step()` advances one control period of 0.1 s (24 physics steps).
    `rng` is the generator every random choice of the episode draws from.
    """

    def __init__(self, seed: int = 0) -> None:
        self.client = pb.connect(pb.DIRECT)
        self.reset(seed)

    def reset(self, seed: int) -> None:
        """Rebuild the scene from scratch with the arm at home, and reseed `rng`."""
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.steps = 0
        self.substep_hooks: list[Callable[[int], None]] = []
        self.command_hooks: list[Callable[[int], None]] = []
        c = self.client
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0.0, 0.0, -9.81, physicsClientId=c)
        pb.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=c)
        pb.setPhysicsEngineParameter(numSolverIterations=100, physicsClientId=c)
        self.table = self._box(
            TABLE_HALF_EXTENTS, (0.0, 0.0, TABLE_TOP - TABLE_HALF_EXTENTS[2]), (0.42, 0.44, 0.47)
        )
        self.tray = self._box(TRAY_HALF_EXTENTS, (0.0, 0.0, -0.002), (1.0, 1.0, 1.0))
        pb.changeDynamics(self.tray, -1, lateralFriction=TRAY_FRICTION, physicsClientId=c)
        texture = pb.loadTexture(str(TRAY_TEXTURE), physicsClientId=c)
        pb.changeVisualShape(self.tray, -1, textureUniqueId=texture, physicsClientId=c)
        self.world_from_rcm = np.eye(4)
        self.world_from_rcm[:3, 3] = RCM_POSITION_WORLD
        body = pb.loadURDF(
            str(PSM_URDF),
            basePosition=RCM_POSITION_WORLD.tolist(),
            useFixedBase=True,
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=c,
        )
        self.psm = PSM(c, body, self.world_from_rcm, HOME_JOINTS)
        self._shaft_link = self.psm.link_index[SHAFT_LINK]

    def _box(
        self,
        half_extents: tuple[float, float, float],
        position: tuple[float, float, float],
        rgb: tuple[float, float, float],
    ) -> int:
        c = self.client
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half_extents, physicsClientId=c)
        visual = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=half_extents, rgbaColor=[*rgb, 1.0], physicsClientId=c
        )
        return pb.createMultiBody(0.0, shape, visual, list(position), physicsClientId=c)

    @property
    def time(self) -> float:
        """Simulated time since the last reset, in seconds."""
        return self.steps * CONTROL_PERIOD

    def step(self) -> None:
        """Advance one control period of `SUBSTEPS` physics steps. At each, every one of
        `command_hooks` is called with the physics step's index in the period (a controller
        commanding the arm at 240 Hz), the arm's setpoints are applied, the physics stepped, and
        every one of `substep_hooks` called with the control step's index."""
        for substep in range(SUBSTEPS):
            for command in self.command_hooks:
                command(substep)
            self.psm._apply()
            pb.stepSimulation(physicsClientId=self.client)
            for hook in self.substep_hooks:
                hook(self.steps)
        self.steps += 1

    def render(self, camera: str) -> np.ndarray:
        """RGB image `(224, 224, 3)` uint8 of the camera `fixed` or `wrist`."""
        return render(self.client, *self.camera_matrices(camera))

    def camera_matrices(self, camera: str) -> tuple[list[float], list[float]]:
        """View and projection matrices of the camera `fixed` or `wrist` now."""
        if check_camera_name(camera) == "fixed":
            return fixed_view()
        return wrist_view(link_pose(self.client, self.psm.body, self._shaft_link))

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
