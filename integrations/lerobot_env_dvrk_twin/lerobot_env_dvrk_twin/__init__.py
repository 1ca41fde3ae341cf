"""dvrk-twin's tasks for lerobot's own tooling: importing this (lerobot does, by its name)
registers the env type `dvrk_twin`, so that

    lerobot-eval --env.type=dvrk_twin --env.task=ring_over_post [--env.failure=ring_drop] \
        --policy.path=DIR --eval.n_episodes=10 --eval.batch_size=1

evaluates a lerobot policy trained on a `twin demo` recording on the twin's Gymnasium environment
(`dvrk_twin`, lerobot's observation layout)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

IMAGE = (224, 224, 3)


@EnvConfig.register_subclass("dvrk_twin")
@dataclass
class DvrkTwinEnv(EnvConfig):
    """A twin task (`task`) with a failure mode injected (`failure`) or none."""

    task: str | None = "ring_over_post"
    failure: str | None = None
    fps: int = 10
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(7,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(7,)),
            "pixels/fixed": PolicyFeature(type=FeatureType.VISUAL, shape=IMAGE),
            "pixels/wrist": PolicyFeature(type=FeatureType.VISUAL, shape=IMAGE),
        }
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "pixels/fixed": f"{OBS_IMAGES}.fixed",
            "pixels/wrist": f"{OBS_IMAGES}.wrist",
        }
    )

    @property
    def package_name(self) -> str:
        return "dvrk_twin"  # importing it registers the environments

    @property
    def gym_id(self) -> str:
        from lab.gym_env import env_id

        return env_id(self.task or "")

    @property
    def gym_kwargs(self) -> dict:
        return {"failure": self.failure, "observation": "lerobot"}
