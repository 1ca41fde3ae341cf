"""The CRTK bridge: messages, the loopback, `CrtkArm`'s semantics, and the served twin's topics
against the dVRK's table (`bridge.topics`), with commands through it."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest

from bridge.arm import CrtkArm, StaleState
from bridge.messages import (
    Empty,
    Header,
    Image,
    JointState,
    OperatingState,
    PoseStamped,
    quaternion_of,
)
from bridge.topics import CAMERA_TOPICS, PSM_TOPICS, STATE_PERIOD, STEP, topic
from bridge.transport import Loopback, make_transport
from intervene.arm import Arm
from lab.crtk.serve import ServedTwin
from lab.episode import ExpertDriver, rollout
from scenarios import Scenario
from twin.constants import JOINT_NAMES, PHYSICS_HZ


def test_pose_and_image_messages_round_trip_and_refuse_a_wrong_size() -> None:
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation = q * np.sign(np.linalg.det(q))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, [0.1, -0.2, 0.05]
    assert np.allclose(PoseStamped.of(pose, Header()).matrix(), pose, atol=1e-12)
    assert np.isclose(np.linalg.norm(quaternion_of(rotation)), 1.0)
    image = rng.integers(0, 255, size=(4, 5, 3), dtype=np.uint8)
    assert np.array_equal(Image.of(image, Header()).array(), image)
    with pytest.raises(ValueError, match="needs 60 bytes"):
        Image(Header(), 4, 5, "rgb8", b"\0" * 59).array()


def test_the_loopback_delivers_at_once_and_keeps_one_type_per_topic() -> None:
    loop, got = Loopback(), []
    loop.subscribe("/a", Empty, got.append)
    loop.publish("/a", Empty())
    assert len(got) == 1
    with pytest.raises(TypeError, match="carries Empty"):
        loop.publish("/a", JointState())
    with pytest.raises(ValueError, match="valid: loopback, ros2"):
        make_transport("zmq")
    with pytest.raises(ValueError, match="valid: measured_js"):
        topic("interpolate_jp")  # the real arm has none


def test_crtk_arm_is_the_arm_protocol_and_refuses_stale_state_and_bad_commands() -> None:
    clock = [0.0]
    loop = Loopback()
    arm = CrtkArm(loop, "/PSM1/", timeout=0.1, clock=lambda: clock[0])
    assert isinstance(arm, Arm)
    sent: list[JointState] = []
    loop.subscribe("/PSM1/servo_jp", JointState, sent.append)
    with pytest.raises(StaleState, match="no /PSM1/measured_js message ever"):
        arm.measured_js()
    loop.publish("/PSM1/measured_js", JointState(position=np.arange(6.0)))
    assert np.array_equal(arm.measured_js().position, np.arange(6.0))
    clock[0] = 0.2
    with pytest.raises(StaleState, match="in 100 ms"):
        arm.measured_js()
    for bad in (np.full(6, np.nan), np.zeros(5)):
        with pytest.raises(ValueError):
            arm.servo_jp(bad)
    with pytest.raises(ValueError, match="non-finite"):
        arm.servo_jp(np.zeros(6), np.array([0, 0, np.inf, 0, 0, 0]))
    assert sent == []  # nothing reached the arm
    arm.servo_jp(np.ones(6), np.zeros(6), stamp=1.5)
    assert np.array_equal(sent[0].position, np.ones(6)) and sent[0].header.stamp == 1.5
    with pytest.raises(ValueError, match="valid: enable"):
        arm.state_command("warp")
    # a move is done when the operating state went busy and back
    arm.move_jp(np.zeros(6))
    assert not arm.move_done
    for busy in (False, True, False):
        loop.publish("/PSM1/operating_state", OperatingState(state="ENABLED", is_busy=busy))
    assert arm.move_done and not arm.is_busy()


class Tap:
    """Every message of the served topics, by topic; answers each `measured_js` with a step."""

    def __init__(self, loop: Loopback, namespace: str = "PSM1") -> None:
        self.messages: dict[str, list] = defaultdict(list)
        for t in PSM_TOPICS:
            if t.arm == "publish":
                loop.subscribe(t.under(namespace), t.kind, self.messages[t.name].append)
        for view, name in CAMERA_TOPICS.items():
            loop.subscribe(name, Image, self.messages[view].append)
        step = STEP.under(namespace)
        loop.subscribe(
            f"/{namespace}/measured_js", JointState, lambda _m: loop.publish(step, Empty())
        )


def serve(steps: int, client=None):  # type: ignore[no-untyped-def]
    """Serve `steps` control steps of a nominal needle pickup (seed 0) in lockstep on a
    loopback; the tap, the served twin, and the scenario's arm as it ended."""
    loop = Loopback()
    tap = Tap(loop)
    twin = ServedTwin(loop, ExpertDriver(), "PSM1", "lockstep", step_timeout=5.0)
    if client is not None:
        client(loop, twin)
    scenario = Scenario("needle_pickup")
    twin.stop = lambda: scenario.steps >= steps
    try:
        rollout(scenario, 0, twin)
        final = scenario.world.psm.setpoint_js().position.copy()  # type: ignore[union-attr]
        twin.finish()
    finally:
        scenario.close()
    return tap, twin, final


def test_the_served_twin_publishes_the_dvrk_topics_with_their_types_and_rates() -> None:
    tap, _, _ = serve(5)
    published = {t.name for t in PSM_TOPICS if t.arm == "publish"}
    assert published <= set(tap.messages)
    for t in PSM_TOPICS:
        if t.arm != "publish":
            continue
        messages = tap.messages[t.name]
        assert all(isinstance(m, t.kind) for m in messages), t.name
        if t.period is None:
            continue
        stamps = np.array([m.header.stamp for m in messages])
        gaps = np.diff(stamps)
        # every 10 ms of simulated time, at physics resolution (2 or 3 physics steps)
        assert len(stamps) == 5 * 10 + 1, t.name
        assert np.all((gaps > 1.9 / PHYSICS_HZ) & (gaps < 3.1 / PHYSICS_HZ)), t.name
        assert np.mean(gaps) == pytest.approx(STATE_PERIOD, rel=0.02)
    for view in CAMERA_TOPICS:
        images = tap.messages[view]
        assert len(images) == 5 and images[0].array().shape == (224, 224, 3)
        assert np.diff([m.header.stamp for m in images]) == pytest.approx([0.1] * 4)
    measured = tap.messages["measured_js"][-1]
    assert measured.name == JOINT_NAMES and measured.position.shape == (6,)
    states = [(m.state, m.is_busy) for m in tap.messages["operating_state"]]
    assert states[0] == ("ENABLED", False) and states[-1] == ("DISABLED", False)
    local, world = tap.messages["local/measured_cp"][-1], tap.messages["measured_cp"][-1]
    assert local.header.frame_id == "rcm" and world.header.frame_id == "world"
    assert np.allclose(world.matrix()[:3, 3] - local.matrix()[:3, 3], [0.0, 0.0, 0.15], atol=1e-5)


def test_a_client_takes_over_and_bad_commands_never_reach_the_arm() -> None:
    """The first command of a client idles the driver; a raw NaN goal is refused by the twin;
    a move_jp goes busy and back; `pause` holds the arm and motion is ignored."""
    goal = np.array([0.1, -0.1, 0.12, 0.0, 0.0, 0.0])
    events = {}

    def client(loop: Loopback, twin: ServedTwin) -> None:
        arm = CrtkArm(loop, "PSM1")

        def on_state(message: JointState) -> None:
            t = round(message.header.stamp / STATE_PERIOD)
            if t == 5:
                loop.publish("/PSM1/servo_jp", JointState(position=np.full(6, np.nan)))
                arm.move_jp(goal)
            if t == 150 and arm.move_done:
                events["done"] = message.header.stamp
                arm.state_command("pause")
                arm.servo_jp(np.zeros(6))  # ignored while paused

        loop.subscribe("/PSM1/measured_js", JointState, on_state)

    tap, twin, final = serve(16, client)
    assert twin.record.takeover_by == "move_jp" and twin.record.takeover_s == pytest.approx(
        5 * STATE_PERIOD, abs=1.5 / PHYSICS_HZ
    )
    assert twin.record.refused == 1
    busy = [m.is_busy for m in tap.messages["operating_state"]]
    assert True in busy and "done" in events
    assert np.allclose(final, goal, atol=1e-7)  # reached, and the paused arm ignored zeros
    assert tap.messages["operating_state"][-2].state == "PAUSED"
