"""The contact audit (`scenarios.contact`): what counts as chatter, and the expert's episodes that
chattered against the scene before the contact fix (issue 49) now run clean."""

from __future__ import annotations

import numpy as np
import pytest

from scenarios import Scenario
from scenarios.base import TASKS
from scenarios.contact import CHATTER_WINDOW, ContactLog, chatter, sign_flips

STEPS = 3 * CHATTER_WINDOW


def shaking(amplitude: float, period: int) -> np.ndarray:
    """`(STEPS, 6)` velocities: joint 4 alternating sign every `period` physics steps."""
    velocity = np.zeros((STEPS, 6))
    velocity[:, 4] = amplitude * np.where((np.arange(STEPS) // period) % 2 == 0, 1.0, -1.0)
    return velocity


def test_a_wrist_shaking_under_a_still_setpoint_chatters() -> None:
    found = chatter(shaking(1.0, 2), np.zeros((STEPS, 6)))
    assert found[:, 4].any() and not found[:, [0, 1, 2, 3, 5]].any()
    assert not found[:4].any()  # the first sign changes are not yet enough


def test_no_chatter_when_slow_moving_on_command_or_settling() -> None:
    still = np.zeros((STEPS, 6))
    assert not chatter(shaking(0.01, 2), still).any()  # below the speed that counts
    moving = np.zeros((STEPS, 6))
    moving[:, 4] = np.linspace(0.0, 0.5, STEPS)
    assert not chatter(shaking(1.0, 2), moving).any()  # the setpoint moves: a commanded motion
    one_swing = shaking(1.0, CHATTER_WINDOW)  # one reversal per window: settling, not chatter
    assert not chatter(one_swing, still).any()


def test_sign_flips_skip_slow_samples() -> None:
    velocity = np.array([[0.2], [0.01], [-0.2], [0.0], [-0.3], [0.3]])
    flips = sign_flips(velocity, np.array([0.05]))
    assert flips[:, 0].tolist() == [False, False, True, False, False, True]


# Seeds the audit flagged before the fix (benchmarks/contact_audit.py, 2026-12-22): every ring and
# most needle episodes had a finger on the tray under the foam; these touched the post (ring 5 and
# 41, the closest now), the vessel (shunt 16) or the tray (tissue 16, 17).
FLAGGED = [
    ("ring_over_post/nominal", 5),
    ("ring_over_post/nominal", 41),
    ("needle_pickup/nominal", 0),
    ("shunt_insertion/nominal", 16),
    ("tissue_retraction/nominal", 16),
]


def audited(name: str, seed: int) -> tuple[ContactLog, bool]:
    """The contact log and the success of the expert's episode of `name` for `seed`."""
    scenario = Scenario(name)
    try:
        world = scenario.reset(seed)
        log = ContactLog(scenario.task)
        world.substep_hooks.append(log.record)
        while not scenario.done:
            scenario.step(scenario.expert_action())
        return log, bool(scenario.evaluate()["success"])
    finally:
        scenario.close()


@pytest.mark.parametrize(("name", "seed"), FLAGGED)
def test_expert_episodes_flagged_before_the_fix_run_clean(name: str, seed: int) -> None:
    log, success = audited(name, seed)
    assert log.contact_steps == 0, log.touched()
    assert log.chattering_joints() == []
    assert success


# Failure-mode episodes whose wrist chattered, with no contact of the instrument at all, while a
# locked flap was held by fixed constraints that over-constrained it (the audit of 2026-12-22
# flagged needle intrusion seeds 1, 8, 12 and 15).
# And ring post misalignment, the ring lowered onto the moved post's top: seed 7's wrist yaw
# chattered with the fingers and clevis pressed on it, seed 8's roll with the held ring pushed
# into the clevis (the expert now backs off at the touch; a held object passes the clevis).
CHATTERED = [
    ("tissue_retraction/needle_intrusion", 12),
    ("tissue_retraction/needle_intrusion", 1),
    ("ring_over_post/post_misalignment", 7),
    ("ring_over_post/post_misalignment", 8),
]


@pytest.mark.parametrize(("name", "seed"), CHATTERED)
def test_failure_episodes_that_chattered_do_not(name: str, seed: int) -> None:
    log, success = audited(name, seed)
    assert log.chattering_joints() == []
    assert not success  # the failure still fails the task


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(TASKS.names()))
def test_no_nominal_expert_episode_touches_the_scene_or_chatters(task: str) -> None:
    """The audit's first criterion over seeds 0-49 of every task."""
    for seed in range(50):
        log, _ = audited(f"{task}/nominal", seed)
        assert (log.contact_steps, log.chattering_joints()) == (0, []), (seed, log.touched())
