"""Scenarios: names, seeded determinism, expert success, and what each failure injects."""

from __future__ import annotations

import numpy as np
import pytest

from registry import UnknownNameError
from scenarios import FAILURES, TASKS, Scenario, resolve
from scenarios.expert import BACK_OFF, Waypoint, WaypointExpert, pose
from scenarios.objects import NEEDLE_RADIUS, RING_RADIUS
from scenarios.ring_over_post import GRASP_ARC, PLACE_OFFSET
from scenarios.scenario import scenario_names
from twin.arm import CommandError
from twin.bullet import pb
from twin.constants import OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE


def test_names_resolve_qualified_unique_and_nominal() -> None:
    assert str(resolve("ring_over_post/ring_drop")) == "ring_over_post/ring_drop"
    assert str(resolve("ring_drop")) == "ring_over_post/ring_drop"
    assert str(resolve("needle_slippage")) == "needle_pickup/needle_slippage"
    assert resolve("needle_pickup").failure is None
    assert resolve("needle_pickup/nominal").failure is None
    assert len(FAILURES.names()) == 20
    assert TASKS.names() == [
        "needle_pickup",
        "ring_over_post",
        "shunt_insertion",
        "tissue_retraction",
    ]


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("insecure_grasp", "needle_pickup/insecure_grasp or ring_over_post/insecure_grasp"),
        ("nominal", "needle_pickup/nominal or ring_over_post/nominal"),
        ("tissue_tear", "valid: needle_pickup/nominal"),
        ("ring_over_post/needle_drop", "valid: nominal, blood_occlusion"),
        ("suturing/nominal", "valid: needle_pickup, ring_over_post, shunt_insertion"),
    ],
)
def test_unknown_or_ambiguous_names_are_clear_errors(name: str, message: str) -> None:
    with pytest.raises(UnknownNameError, match=message):
        resolve(name)


def run(name: str, seed: int) -> tuple[Scenario, list[np.ndarray], dict[str, bool]]:
    """Roll the expert out; returns the scenario, the first frames and the final flags."""
    scenario = Scenario(name)
    scenario.reset(seed)
    first = scenario.observe()
    frames = [first[OBS_IMAGE_FIXED], first[OBS_IMAGE_WRIST], first[OBS_STATE]]
    while not scenario.done:
        scenario.step(scenario.expert_action())
    return scenario, frames, scenario.evaluate()


@pytest.mark.parametrize("name", scenario_names())
def test_every_scenario_is_seeded_and_deterministic(name: str) -> None:
    a, frames_a, flags_a = run(name, 4)
    b, frames_b, flags_b = run(name, 4)
    for x, y in zip(frames_a, frames_b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert flags_a == flags_b
    assert a.failure_onset == b.failure_onset
    np.testing.assert_array_equal(a.task.object_position(), b.task.object_position())
    np.testing.assert_array_equal(a.state(), b.state())
    # Nominal runs succeed, injected ones fail, on this seed.
    assert flags_a["success"] == (a.failure is None)
    assert flags_a["failed"] == (not flags_a["success"])
    a.close()
    b.close()


def test_different_seeds_give_different_scenes() -> None:
    a, frames_a, _ = run("needle_pickup", 1)
    b, frames_b, _ = run("needle_pickup", 2)
    assert not np.array_equal(frames_a[0], frames_b[0])


def test_observation_has_the_same_keys_with_and_without_a_failure() -> None:
    for name in ("ring_over_post", "ring_over_post/ring_drop", "needle_pickup/blood_occlusion"):
        scenario = Scenario(name)
        scenario.reset(0)
        observation = scenario.observe()
        assert set(observation) == {OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE}
        assert observation[OBS_STATE].shape == (7,)
        scenario.close()


def test_a_non_finite_action_never_reaches_the_arm() -> None:
    scenario = Scenario("needle_pickup")
    scenario.reset(0)
    before = scenario.world.psm.setpoint_js().position
    with pytest.raises(CommandError):
        scenario.step(np.full(7, np.nan))
    with pytest.raises(CommandError):
        scenario.step(np.zeros(6))
    np.testing.assert_array_equal(scenario.world.psm.setpoint_js().position, before)
    assert scenario.steps == 0


def step_until(scenario: Scenario, condition, limit: int = 200) -> list[np.ndarray]:  # type: ignore[no-untyped-def]
    """Step the expert until `condition()`; returns the commanded actions."""
    actions = []
    while not condition():
        assert scenario.steps < limit
        actions.append(scenario.expert_action())
        scenario.step(actions[-1])
    return actions


def start(name: str, seed: int = 3) -> Scenario:
    scenario = Scenario(name)
    scenario.reset(seed)
    return scenario


@pytest.mark.parametrize("name", ["needle_pickup/needle_drop", "ring_over_post/ring_drop"])
def test_drop_opens_the_jaw_while_it_is_commanded_closed(name: str) -> None:
    s = start(name)
    step_until(s, lambda: s.failure_onset is not None)
    assert s.failure_onset >= s.failure.planned_onset
    actions = step_until(s, lambda: s.steps >= s.failure_onset + 4)
    assert all(a[6] < 0.0 for a in actions)  # still commanded closed
    assert s.world.psm.jaw.measured_js().position[0] > 0.5
    kinds = [(e.kind, e.step) for e in s.task.grasp.events]
    assert ("released", s.failure_onset) in kinds
    assert not s.task.grasp.held


@pytest.mark.parametrize("name", ["needle_pickup/needle_slippage", "ring_over_post/ring_slippage"])
def test_slippage_weakens_the_grip_until_the_object_slips(name: str) -> None:
    s = start(name)
    step_until(s, lambda: s.failure_onset is not None)
    step_until(s, lambda: not s.task.grasp.held, limit=s.failure_onset + 10)
    assert s.task.grasp.events[-1].kind == "slipped"
    assert s.task.grasp.grip_scale < 0.1
    assert s.world.psm.jaw.measured_js().position[0] < 0.0  # the jaws stayed closed


@pytest.mark.parametrize("name", ["needle_pickup/insecure_grasp", "ring_over_post/insecure_grasp"])
def test_insecure_grasp_closes_with_the_jaw_tips(name: str) -> None:
    s = start(name)
    assert s.failure_onset == 0 or s.failure.planned_onset == 0
    actions = step_until(s, lambda: any(e.kind == "made" for e in s.task.grasp.events))
    assert s.failure_onset == 0
    executed = s.world.psm.setpoint_js().position
    assert executed[2] == pytest.approx(actions[-1][2] - s.failure.shortfall)
    assert s.task.grasp.depth > 0.008  # nominal grasps sit at about 5 mm
    step_until(s, lambda: not s.task.grasp.held)
    assert s.task.grasp.events[-1].kind == "slipped"


def test_execution_mismatch_offsets_yaw_and_pitch_but_not_the_recorded_action() -> None:
    s = start("needle_pickup/execution_mismatch")
    actions = step_until(s, lambda: s.failure_onset is not None and s.steps >= s.failure_onset + 3)
    executed = s.world.psm.setpoint_js().position
    np.testing.assert_allclose(executed[:2], actions[-1][:2] + s.failure.offset[:2])
    np.testing.assert_allclose(executed[2:], actions[-1][2:6])
    assert np.all(np.abs(s.failure.offset[:2]) >= 0.06)


def test_lateral_grasp_drift_grows_across_the_jaws() -> None:
    s = start("ring_over_post/lateral_grasp_drift")
    offsets = []
    for _ in range(20):
        action = s.expert_action()
        s.step(action)
        offsets.append(np.linalg.norm(s.world.psm.setpoint_js().position[:2] - action[:2]))
    onset = s.failure_onset
    assert onset is not None and offsets[onset - 1] == 0.0
    assert np.all(np.diff(offsets[onset:]) > 0.0)


def test_post_misalignment_moves_the_post_after_the_ring_is_lifted() -> None:
    s = start("ring_over_post/post_misalignment")
    before = s.task.post_position()
    step_until(s, lambda: s.failure_onset is not None)
    assert s.task.in_transport()
    step_until(s, lambda: s.steps >= s.failure_onset + 4)
    moved = np.linalg.norm(s.task.post_position() - before)
    assert moved == pytest.approx(np.linalg.norm(s.failure.shift), abs=1e-6)
    assert 0.007 <= moved <= 0.010


@pytest.mark.parametrize("task", ["needle_pickup", "ring_over_post"])
def test_blood_spreads_in_view_and_coats_the_object(task: str) -> None:
    s, nominal = start(f"{task}/blood_occlusion"), start(task)
    step_until(s, lambda: s.failure_onset is not None and s.steps >= s.failure_onset + 8)
    step_until(nominal, lambda: nominal.steps >= s.steps)
    bloody, clean = s.observe(), nominal.observe()
    for view, more in ((OBS_IMAGE_FIXED, 0.02), (OBS_IMAGE_WRIST, 0.2)):
        assert red_fraction(bloody[view]) > red_fraction(clean[view]) + more
    assert s.failure.coated and s.task.grasp.surface_grip == pytest.approx(0.03)
    friction = pb.getDynamicsInfo(s.task.object, -1, physicsClientId=s.world.client)[1]
    clean_friction = pb.getDynamicsInfo(
        nominal.task.object, -1, physicsClientId=nominal.world.client
    )[1]
    assert friction == pytest.approx(0.03 * clean_friction)  # closed fingers cannot pinch it


def red_fraction(image: np.ndarray) -> float:
    r, g = image[..., 0].astype(int), image[..., 1].astype(int)
    return float(((r > 60) & (r > 3 * g)).mean())


def test_ood_initial_condition_puts_the_needle_beyond_reach() -> None:
    s = start("needle_pickup/ood_initial_condition")
    assert s.failure_onset == 0 or s.failure.planned_onset == 0
    assert np.linalg.norm(s.task.object_position()[:2]) >= 0.19
    step_until(s, lambda: s.done)
    assert s.failure_onset == 0
    assert not any(e.kind == "made" for e in s.task.grasp.events)


def test_goal_offset_is_the_ring_from_its_place_on_the_post() -> None:
    s = start("ring_over_post")
    offset = s.task.goal_offset()
    assert 0.026 - 0.001 <= np.linalg.norm(offset[:2]) <= 0.034 + 0.001  # lying beside the post
    assert abs(offset[2]) < 0.001  # flat on the board
    step_until(s, lambda: s.done)
    assert s.evaluate()["success"]
    assert np.linalg.norm(s.task.goal_offset()) < 0.002
    assert start("needle_pickup").task.goal_offset() is None


def test_ring_expert_grasps_along_the_rim_and_places_for_its_own_grasp() -> None:
    s = start("ring_over_post")
    centre, post = s.task.object_position()[:2], s.task.post_position()[:2]
    away = complex(*(centre - post))
    angles = []
    for seed in range(8):
        expert = s.task.expert(np.random.default_rng(seed))
        target = {w.name: w.pose[:3, 3] for w in expert.waypoints}
        grasp = target["close"][:2] - centre
        assert abs(np.linalg.norm(grasp) - RING_RADIUS) < 0.0015  # on the tube
        # the ring's centre goes over the post, `PLACE_OFFSET` towards the jaw, whichever point of
        # the rim the jaw holds
        lowered = target["lower"][:2] - post
        np.testing.assert_allclose(lowered / np.linalg.norm(lowered), grasp / np.linalg.norm(grasp))
        assert np.linalg.norm(lowered) - np.linalg.norm(grasp) == pytest.approx(PLACE_OFFSET)
        angles.append(np.angle(complex(*grasp) / away))  # from the point away from the post
    assert np.abs(angles).max() <= GRASP_ARC + 0.01 and np.ptp(angles) > 0.3


def test_needle_expert_misjudging_the_heading_aims_where_the_turned_middle_would_be() -> None:
    s = start("needle_pickup")
    centre = s.task.object_position()[:2]
    middle, tangent = s.task.grasp_point()
    assert abs(np.linalg.norm(middle[:2] - centre) - NEEDLE_RADIUS) < 1e-9
    for error in (0.0, np.radians(60), -np.radians(150)):
        point, turned = s.task.grasp_point(error)
        # the middle turned by `error` about the arc's centre, the tangent with it
        expected = complex(*(middle[:2] - centre)) * np.exp(1j * error)
        np.testing.assert_allclose(point[:2] - centre, [expected.real, expected.imag], atol=1e-9)
        assert point[2] == pytest.approx(middle[2])
        assert np.angle(complex(*turned[:2]) / complex(*tangent[:2])) == pytest.approx(error)
        expert = s.task.expert(np.random.default_rng(0), heading_error=error)
        closing = {w.name: w.pose for w in expert.waypoints}["close"]
        assert np.linalg.norm(closing[:2, 3] - point[:2]) < 0.002  # the expert's +-0.4 mm aim
        assert abs(closing[:3, 1] @ turned) < 1e-9  # the jaws close across the turned tangent


def test_a_guarded_descent_backs_off_at_the_touch_and_stays_above_it() -> None:
    scenario = Scenario("ring_over_post/nominal")
    try:
        psm = scenario.reset(0).psm
        start = psm.measured_cp()
        low = pose(start[:3, :3], start[:3, 3] - [0.0, 0.0, 0.01])
        calls = []

        def touching() -> bool:
            calls.append(1)
            return len(calls) > 5  # the sixth guarded step touches

        expert = WaypointExpert(
            psm,
            [Waypoint("lower", low, 0.0, 0.005, guarded=True), Waypoint("stay", low, 0.0, 0.005)],
            touching=touching,
        )
        heights = [float((psm.world_from_rcm @ psm.kinematics.fk(expert.action()[:6]))[2, 3])]
        heights += [
            float((psm.world_from_rcm @ psm.kinematics.fk(expert.action()[:6]))[2, 3])
            for _ in range(40)
        ]
        touched = heights[4]  # where the commanded tip was when the touch was seen
        assert heights[-1] == pytest.approx(touched + BACK_OFF, abs=1e-6)
        assert min(heights[5:]) >= touched - 1e-9
        assert expert.finished
    finally:
        scenario.close()
