"""dvrk-twin for Python programs that bring their own policy: importing it loads the installed
plug-ins and registers one Gymnasium environment per task (`lab.gym_env`).

    import gymnasium
    import dvrk_twin

    env = gymnasium.make("dvrk_twin/RingOverPost-v0", failure="ring_drop")
"""

from lab.gym_env import TwinEnv, env_id, register_envs
from lab.plugins import load_plugins

load_plugins()
ENV_IDS = register_envs()
"""The registered ids, one per task (`twin list` names the tasks)."""

__all__ = ["ENV_IDS", "TwinEnv", "env_id"]
