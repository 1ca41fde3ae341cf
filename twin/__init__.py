"""dvrk-twin: a PyBullet digital twin of the dVRK PSM.

`from twin import World, PSM, Kinematics`: `World(seed=0)` builds the scene with the arm at
`world.psm`; `world.step()` advances one 0.1 s control period; `Kinematics()` needs no world.
The names are loaded on first use, so that `twin --help` does not wait for torch and PyBullet.
"""

from __future__ import annotations

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

try:
    __version__ = version("dvrk-twin")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

_EXPORTS = {
    "PSM": "twin.arm",
    "CommandError": "twin.arm",
    "JointState": "twin.arm",
    "IKError": "twin.kinematics",
    "Kinematics": "twin.kinematics",
    "World": "twin.world",
}

if TYPE_CHECKING:
    from twin.arm import PSM, CommandError, JointState
    from twin.kinematics import IKError, Kinematics
    from twin.world import World

__all__ = ["PSM", "CommandError", "IKError", "JointState", "Kinematics", "World", "__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'twin' has no attribute {name!r}")
