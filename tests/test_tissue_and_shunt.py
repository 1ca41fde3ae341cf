"""The paper's real-robot tasks in the twin: the flap's hinges, the vessel's rim, the target's
visibility, and what their failure modes do (the experts' rates are measured by
`benchmarks/expert_success.py`)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from scenarios import Scenario
from scenarios.objects import FLAP_SEGMENTS
from scenarios.shunt_insertion import INSERT_DEPTH, ShuntInsertion
from scenarios.tissue_retraction import TissueRetraction
from twin.bullet import pb
from twin.constants import OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE


def hinge_angles(task: TissueRetraction) -> np.ndarray:
    states = pb.getJointStates(task.flap, task.hinges, physicsClientId=task.world.client)
    return np.array([state[0] for state in states])


def run_expert(scenario: Scenario, until: int | None = None) -> None:
    while not scenario.done and (until is None or scenario.steps < until):
        scenario.step(scenario.expert_action())


def test_the_retracted_flap_uncovers_the_target_and_springs_back_when_let_go() -> None:
    scenario = Scenario("tissue_retraction")
    scenario.reset(7)
    task = scenario.task
    assert isinstance(task, TissueRetraction)
    assert task.visible_share() == 0.0  # the flap covers the mark
    run_expert(scenario)
    assert task.grasp.held and task.visible_share() >= 0.75
    assert np.min(hinge_angles(task)) < -0.5  # folded back
    task.grasp.grip_scale = 0.0  # let the tab go: the hinges' springs lay the flap down again
    for _ in range(20):
        scenario.world.step()
    assert not task.grasp.held
    np.testing.assert_allclose(hinge_angles(task), 0.0, atol=0.08)
    assert task.visible_share() == 0.0
    scenario.close()


def mark_pixels(scenario: Scenario) -> int:
    """How many pixels of the fixed view the target mark changes (rendered with and without)."""
    task = scenario.task
    assert isinstance(task, TissueRetraction)
    c = task.world.client
    position, orientation = pb.getBasePositionAndOrientation(task.mark, physicsClientId=c)
    seen = scenario.world.render("fixed")
    pb.resetBasePositionAndOrientation(task.mark, [0.0, 0.0, -1.0], orientation, physicsClientId=c)
    hidden = scenario.world.render("fixed")
    pb.resetBasePositionAndOrientation(task.mark, position, orientation, physicsClientId=c)
    return int(np.any(seen != hidden, axis=2).sum())


def test_the_camera_sees_the_mark_only_once_the_flap_is_drawn_back() -> None:
    scenario = Scenario("tissue_retraction")
    scenario.reset(3)
    assert mark_pixels(scenario) == 0
    run_expert(scenario)
    assert mark_pixels(scenario) > 20
    scenario.close()


@pytest.mark.parametrize("name", ["fixed_tissue_target", "needle_intrusion"])
def test_a_locked_flap_does_not_move_and_the_grasp_slips(name: str) -> None:
    scenario = Scenario(f"tissue_retraction/{name}")
    scenario.reset(7)
    task = scenario.task
    assert isinstance(task, TissueRetraction)
    run_expert(scenario)
    assert task.locked and scenario.failure_onset is not None
    assert np.max(np.abs(hinge_angles(task))) < 0.1
    assert [e.kind for e in task.grasp.events][-1] == "slipped"
    assert not scenario.evaluate()["uncovered"]
    scenario.close()


def insert_off_axis(scenario: Scenario, seed: int, lateral: float) -> float:
    """The expert's insertion planned for an opening `lateral` m beside the real one (across the
    axis); returns how deep the shunt's front end got past the real opening."""
    scenario.reset(seed)
    task = scenario.task
    assert isinstance(task, ShuntInsertion)
    real = task.opening.copy()
    axis = task.axis()
    task.opening = real + lateral * np.array([-axis[1], axis[0], 0.0])
    while scenario.expert.phase != "lift":  # the insertion is planned once the shunt is held
        scenario.step(scenario.expert_action())
    task.opening = real
    run_expert(scenario)
    return task.depth_inside()


@pytest.mark.parametrize("seed", [0, 1])
def test_a_shunt_2_mm_off_the_axis_does_not_enter_the_vessel_and_one_on_it_does(seed: int) -> None:
    scenario = Scenario("shunt_insertion")
    assert insert_off_axis(scenario, seed, 0.0) > INSERT_DEPTH - 0.001
    assert scenario.evaluate()["success"]
    for lateral in (0.002, -0.002):
        assert insert_off_axis(scenario, seed, lateral) < 0.001  # stopped at the rim
        assert not scenario.evaluate()["success"]
    scenario.close()


def test_camera_freeze_freezes_both_images_while_the_state_goes_on_and_fails_the_episode() -> None:
    scenario = Scenario("shunt_insertion/camera_freeze")
    scenario.reset(2)
    assert scenario.failure is not None
    seen = []
    while not scenario.done:
        seen.append(scenario.observe())
        scenario.step(scenario.expert_action())
    onset = scenario.failure.onset
    assert onset is not None
    before, after = seen[onset], seen[onset + 10 :]
    for frame in after:
        for view in (OBS_IMAGE_FIXED, OBS_IMAGE_WRIST):
            np.testing.assert_array_equal(frame[view], before[view])
    assert not np.array_equal(after[-1][OBS_STATE], before[OBS_STATE])
    assert not np.array_equal(seen[onset - 1][OBS_IMAGE_WRIST], before[OBS_IMAGE_WRIST])
    flags = scenario.evaluate()
    assert flags["task_done"] and flags["sensing_failure"]  # the arm did the task, blind
    assert not flags["success"] and flags["failed"]
    scenario.close()


def test_a_knocked_shunt_is_still_held_turned_and_slid_in_the_jaws() -> None:
    scenario = Scenario("shunt_insertion/shunt_disturbance")
    scenario.reset(1)
    task = scenario.task
    before = None
    while scenario.failure_onset is None:
        before = task.grasp.tip_from_object if task.grasp.held else None
        scenario.step(scenario.expert_action())
    after = task.grasp.tip_from_object
    assert task.grasp.held and before is not None
    turned = Rotation.from_matrix(before[:3, :3].T @ after[:3, :3]).magnitude()
    assert np.radians(19.0) < turned < np.radians(41.0)
    assert np.linalg.norm(after[:3, 3] - before[:3, 3]) > 0.002
    run_expert(scenario, until=scenario.steps + 2)
    assert task.grasp.held
    scenario.close()


def test_the_flap_grasp_holds_the_tab_link() -> None:
    scenario = Scenario("tissue_retraction")
    scenario.reset(0)
    task = scenario.task
    assert task.object_link == FLAP_SEGMENTS
    top, edge = task.grasp_point()
    assert abs(np.linalg.norm(edge) - 1.0) < 1e-9
    assert np.linalg.norm(top[:2] - task.object_position()[:2]) < 0.002
    scenario.close()
