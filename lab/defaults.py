"""The application's default numbers in one place: how many demonstrations, seeds and rollouts,
each task's training recipe, the conformal level. Measurements behind them: `docs/results/`.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from policy.train import TrainConfig

DEMONSTRATIONS = 200
"""Expert demonstrations per task: enough for the policy to localise the object from its views
(why: docs/results/policy.md)."""

CALIBRATION_EPISODES = 19
"""Successful rollouts a conformal threshold is calibrated on (the paper's N)."""
ALPHA = 0.05
"""Conformal miscoverage level: the false-alarm rate a threshold promises at most."""
REFERENCE_EPISODES = 19
"""Reference successes per calibration: disjoint from the calibration's, they fit how scores are
normalised (`monitor.normalise`: the progress scale, the joint score of both views)."""
THRESHOLD = "progress"
"""The default threshold kind (`monitor.normalise.THRESHOLD_KINDS`): the one with the higher WM-NC
wrist FDR at FAR <= alpha on held-out rollouts (docs/results/monitor.md)."""

EVAL_SEEDS = 100_000
"""Evaluation seeds start here, far from the demonstration seeds (which start at 0)."""
CALIBRATION_SEEDS = 200_000
NOMINAL_SEEDS = 300_000
"""Held-out successes of the offline study."""
FAILURE_SEEDS = 400_000
"""Failure-mode rollouts of the offline study: mode k from
`FAILURE_SEEDS + MODE_SEED_STRIDE * k`."""
REFERENCE_SEEDS = 600_000
"""Reference successes of a calibration (`REFERENCE_EPISODES`)."""
MODE_SEED_STRIDE = 10_000

SUCCESS_ATTEMPTS = 4
"""Seeds tried per wanted success (calibration, held-out successes) before giving up."""
FAILURE_ATTEMPTS = 2
"""Seeds tried per wanted failed rollout of a failure mode."""
RECORDING_ATTEMPTS = 3
"""Seeds tried per wanted demonstration."""
EVAL_EPISODES = 20
EVAL_VIDEOS = 2
"""Evaluation episodes written as videos (the first ones)."""

HANDOFF_EXTRA_STEPS = 60
"""The hand-off operator gets 6 s beyond the policy's episode limit to finish the task."""
PAPER_LATENCY = 1.0 / 13.98
"""Seconds from an observation to the monitor's verdict by default: the paper's FoMo-FD runs at
13.98 Hz."""
RETRACT_DISTANCE = 0.020
"""How far `retract` withdraws the instrument along its shaft (m)."""

STATE_NOISE: dict[str, float] = {"needle_pickup": 0.5, "ring_over_post": 0.1}
"""Each task's default `TrainConfig.state_noise`, the best measured on held-out seeds
(docs/results/policy.md, "Why the state is noised"). A task not listed trains without noise, as
lerobot's ACT does."""

POLICY_MEMBERS: dict[str, int] = {"ring_over_post": 2, "needle_pickup": 2}
"""Each task's default number of trainings (seeds `--seed`, `--seed` + 1, ...) that its policy
averages (`PolicyEnsemble`; docs/results/policy.md, "Why the ring's policy is two trainings" and
"The needle's policy rebuilt after the contact fix"). A task not listed trains one policy."""

POLICY_ACTION_NOISE: dict[str, float] = {"ring_over_post": 0.0015}
"""Each task's default executed-action noise (metres, `scenarios.action_noise`) of the policy's
demonstrations (DART; the monitor keeps clean ones; docs/results/policy.md, "DART"). A task not
listed trains on clean demonstrations."""


def policy_members(task: str, members: int | None = None) -> int:
    """`members`, or the task's default (`POLICY_MEMBERS`) where it is None."""
    return POLICY_MEMBERS.get(task, 1) if members is None else members


def policy_action_noise(task: str) -> float:
    """The executed-action noise (metres) of the task's policy demonstrations."""
    return POLICY_ACTION_NOISE.get(task, 0.0)


def with_task_defaults(task: str, config: TrainConfig) -> TrainConfig:
    """`config` with the task's default state noise where it leaves it unset (None)."""
    if config.state_noise is not None:
        return config
    return replace(config, state_noise=STATE_NOISE.get(task, 0.0))
