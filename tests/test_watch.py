"""`twin watch` beside the served twin, end to end at tiny size: `ring_drop` served, the watch
connected, the alarm, the pause through the bridge, the arm at rest within its limits; on the
loopback in one process, and over ROS 2 in two where the extra is installed."""

from __future__ import annotations

import csv
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import run_twin

from lab.defaults import PAPER_LATENCY

COMMON = ["--task", "ring_over_post", "--policy", "expert", "--encoder", "dinov2_tiny"]
THRESHOLD = ["--threshold", "episode"]
"""The threshold kind `ring_watch` sets, named by every watch (the default is `progress`)."""


def watch(cwd: Path, out: Path, intervention: str, *extra: str) -> dict:
    """`twin watch` on the seed-0 ring drop served in this process (loopback, lockstep)."""
    link = ["--transport", "loopback", "--serve", "ring_drop", "--clock", "lockstep"]
    result = run_twin(
        "watch",
        *COMMON,
        *link,
        *THRESHOLD,
        "--intervene",
        intervention,
        "--out",
        str(out),
        "--json",
        *extra,
        cwd=cwd,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout)


def scores(out: Path) -> list[dict]:
    return list(csv.DictReader((out / "scores.csv").open()))


@pytest.fixture(scope="module")
def ring_watch(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float, int]:
    """A tiny ring-over-post monitor calibrated on the expert, whose wrist threshold is then set
    midway between the largest score before the drop's onset in a watch without intervention and
    the first score after the onset above that (so that the alarm is that step's); the folder,
    the threshold and the step the alarm must come at."""
    from lab.data.recording import record

    cwd = tmp_path_factory.mktemp("ring_watch")
    demos = cwd / "demos"
    record("ring_over_post", demos, 1, seed=0)
    training = ["--demos", str(demos), "--episodes", "1", "--size", "tiny"]
    trained = run_twin("train", "monitor", *COMMON[:2], *COMMON[4:], *training, cwd=cwd)
    assert trained.returncode == 0, trained.stderr[-3000:]
    calibration = ["--alpha", "0.5", "--episodes", "1", "--workers", "1"]
    calibrated = run_twin("calibrate", *COMMON, *calibration, cwd=cwd)
    assert calibrated.returncode == 0, calibrated.stderr[-3000:]
    metrics = watch(cwd, cwd / "none", "none")
    onset = metrics["served"]["failure_onset_step"]
    assert onset is not None, "the ring drops on seed 0"
    values = [
        (int(r["step"]), float(r["wm-nc_wrist"])) for r in scores(cwd / "none") if r["wm-nc_wrist"]
    ]
    before = max(v for s, v in values if s < onset)
    after = [v for s, v in values if s >= onset and v > before]
    # midway to the first score above it: the watch over ROS 2 (another process) scores within
    # float32 rounding of the loopback's (1e-7 relative), which must not move the alarm
    threshold = (before + after[0]) / 2 if after else sorted(v for _, v in values)[len(values) // 2]
    expected = next(s for s, v in values if v > threshold)
    (path,) = cwd.glob("artifacts/monitor/ring_over_post/*/thresholds_expert.json")
    calibration_file = json.loads(path.read_text())
    calibration_file["thresholds"]["episode"]["wm-nc"]["wrist"] = threshold
    path.write_text(json.dumps(calibration_file))
    return cwd, threshold, expected


def check_paused(metrics: dict, expected: int | None) -> None:
    """The alarm (at `expected` where given), the pause streamed through the bridge to rest
    within the limits, the served twin taken over by the stream."""
    assert metrics["alarm_reason"].startswith("wm-nc wrist score")
    if expected is not None:
        assert metrics["alarm_step"] == expected
    assert metrics["final_mode"] == "paused"
    assert [t["to"] for t in metrics["transitions"]] == ["alarm", "intervening", "paused"]
    stop = metrics["stop"]
    assert stop["rest_s"] is not None and stop["distance_mm"] > 0 and stop["jerk_limited"]
    assert stop["commanded_within_limits"] and stop["measured_velocity_within_limits"]
    served = metrics["served"] if "served" in metrics else None
    if served is not None:
        assert served["client_took_over_by"] == "servo_jp"
        assert served["client_took_over_s"] >= metrics["alarm_delivered_s"] - 1e-4
        assert served["client_commands_refused"] == 0


def test_watch_pauses_the_served_ring_drop_through_the_bridge(
    ring_watch: tuple[Path, float, int],
) -> None:
    cwd, threshold, expected = ring_watch
    out = cwd / "pause"
    metrics = watch(cwd, out, "pause")
    check_paused(metrics, expected)
    # the verdict on step t comes with frame t + 1 (its action is the setpoint reached then),
    # delivered the paper's latency later, at the next 10 ms state
    delivered = (expected + 1) * 0.1 + PAPER_LATENCY
    assert delivered <= metrics["alarm_delivered_s"] <= delivered + 0.0125
    for name in ("config.json", "metrics.json", "scores.csv", "scores.png", "episode.mp4"):
        assert (out / name).stat().st_size > 0, name
    config = json.loads((out / "config.json").read_text())
    assert config["clock"] == "lockstep" and config["intervene"] == "pause"
    modes = [r["mode"] for r in scores(out)]  # the mode the policy's node is told, every tick
    assert modes[0] == "nominal" and modes[-1] == "paused" and "intervening" in modes
    # the same seed replays: the scores up to the alarm are the watch without intervention's
    replay = [r["wm-nc_wrist"] for r in scores(out)][: expected + 1]
    assert replay == [r["wm-nc_wrist"] for r in scores(cwd / "none")][: expected + 1]
    assert float(scores(out)[expected]["wm-nc_wrist"]) > threshold


def _ros2_missing() -> str | None:
    try:
        import rclpy  # noqa: F401
        import sensor_msgs.msg  # noqa: F401
    except ImportError as error:
        return f"the ros2 extra is not installed (pip install -e '.[ros2]'): {error}"
    return None


@pytest.mark.skipif(_ros2_missing() is not None, reason=str(_ros2_missing()))
def test_watch_pauses_the_served_ring_drop_over_ros2(ring_watch: tuple[Path, float, int]) -> None:
    """`twin serve` and `twin watch` in two processes over ROS 2 (lockstep), discovery kept to
    this machine: the same alarm as on the loopback (the watch ticks once a period's messages
    are all in, whatever order DDS delivers them in)."""
    cwd, _, expected = ring_watch
    env = {
        **os.environ,
        # ROS 2's safe range on Linux: higher domains put DDS's ports among the ephemeral ones
        "ROS_DOMAIN_ID": str(random.Random(os.getpid()).randint(1, 101)),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
    }
    link = ["--transport", "ros2", "--clock", "lockstep"]
    served = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "lab.cli",
            "serve",
            "--scenario",
            "ring_drop",
            "--policy",
            "expert",
            *link,
        ],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        out = cwd / "ros2"
        watched = subprocess.run(
            [sys.executable, "-m", "lab.cli", "watch", *COMMON, *link, *THRESHOLD]
            + ["--out", str(out), "--json"],
            cwd=cwd,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        stdout, stderr = served.communicate(timeout=120)
    except subprocess.TimeoutExpired as late:  # with the served twin's own account
        served.kill()
        raise AssertionError(
            f"{late}; the served twin: {served.communicate()[1][-3000:]}"
        ) from late
    finally:
        served.kill()
    assert watched.returncode == 0, watched.stderr[-3000:]
    assert served.returncode == 0, stderr[-3000:]
    metrics = json.loads(watched.stdout)
    check_paused(metrics, expected)
    report = json.loads(stdout[stdout.index("{") :])
    assert report["client_took_over_by"] == "servo_jp" and report["failure_onset_step"] is not None
    assert metrics["ended"] == "1 s after the final state"


def test_a_real_clock_watch_stops_a_silent_arm_and_a_stale_one(
    tiny_monitored: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Clock `real`: no `measured_js` for the timeout, or a tick that finds another topic's
    message older than 100 ms, raises the watchdog's alarm and sends `hold` at once."""
    import shutil
    import time

    import numpy as np

    from bridge.messages import Empty, Header, JointState, PoseStamped, String
    from bridge.transport import Loopback
    from intervene.supervisor import Mode
    from lab.closed_loop.config import build_parts
    from lab.crtk.config import WatchConfig
    from lab.crtk.watch import Watcher

    shutil.copytree(tiny_monitored, tmp_path, dirs_exist_ok=True)
    monkeypatch.chdir(tmp_path)
    config = WatchConfig(task="needle_pickup", policy="expert", encoder="dinov2_tiny")
    parts = build_parts(config.run_config())

    def period(loop: Loopback, stamp: float, only_measured: bool = False) -> None:
        header = Header(stamp)
        if not only_measured:
            loop.publish("/PSM1/setpoint_js", JointState(header, (), np.zeros(6), np.zeros(6)))
            loop.publish("/PSM1/measured_cp", PoseStamped(header))
            loop.publish("/PSM1/jaw/setpoint_js", JointState(header, (), np.zeros(1)))
        loop.publish("/PSM1/measured_js", JointState(header, (), np.zeros(6), np.zeros(6)))

    for stale in (False, True):
        loop, holds, modes = Loopback(), [], []  # type: ignore[var-annotated]
        loop.subscribe("/PSM1/hold", Empty, holds.append)
        loop.subscribe("/PSM1/supervisor/mode", String, modes.append)
        watcher = Watcher(config, parts, loop)
        period(loop, 0.0)
        period(loop, 0.01)
        assert watcher.supervisor.mode is Mode.NOMINAL and len(watcher.record.log) == 2
        said = [m.data for m in modes]  # what the policy's node is told, every tick
        assert said == ["nominal", "nominal"]
        time.sleep(0.15)
        if stale:
            period(loop, 0.02, only_measured=True)
            reason = "watchdog: arm state stale: no /PSM1/setpoint_js message in 100 ms"
        else:
            watcher.check_alive(0.1)
            reason = "watchdog: no measured_js for 100 ms"
        assert watcher.supervisor.alarm_reason == reason and len(holds) == 1
        assert watcher.supervisor.mode is Mode.INTERVENING  # the pause goes on once state comes
        assert modes[-1].data == ("intervening" if stale else "nominal")  # no tick, no word


@pytest.mark.parametrize("clock", ["lockstep", "real"])
def test_a_watch_that_never_hears_the_arm_ends_in_one_line(
    clock: str, tiny_monitored: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No twin served: a watch on either clock ends once `NO_ARM` s pass without a first
    `measured_js` and says what to check, instead of waiting for ever (the real clock's watchdog
    needs a first state); the run folder holds its config."""
    import shutil

    from bridge.transport import Loopback
    from lab.closed_loop.config import build_parts
    from lab.crtk import watch as watching
    from lab.crtk.config import WatchConfig
    from lab.crtk.session import watch as watch_session

    shutil.copytree(tiny_monitored, tmp_path, dirs_exist_ok=True)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(watching, "NO_ARM", 0.3)
    config = WatchConfig(task="needle_pickup", policy="expert", encoder="dinov2_tiny", clock=clock)
    metrics = watch_session(config, build_parts(config.run_config()), Loopback(), tmp_path / "out")
    assert metrics["ended"] == (
        "no PSM1 measured_js in 0.3 s: is the arm (a dVRK or twin serve) publishing on this "
        "transport?"
    )
    assert metrics["frames"] == 0 and (tmp_path / "out" / "config.json").exists()


def test_a_joint_off_its_setpoint_beyond_the_dvrks_tolerance_stops_the_watched_arm(
    tiny_monitored: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The dVRK PID's tracking check in `twin watch`: a tick whose measured yaw is 0.6 rad off
    its setpoint (the tolerance is 0.5) raises the watchdog's alarm at once; 0.4 rad does not."""
    import shutil

    import numpy as np

    from bridge.messages import Header, JointState, PoseStamped
    from bridge.transport import Loopback
    from intervene.supervisor import Mode
    from lab.closed_loop.config import build_parts
    from lab.crtk.config import WatchConfig
    from lab.crtk.watch import Watcher

    shutil.copytree(tiny_monitored, tmp_path, dirs_exist_ok=True)
    monkeypatch.chdir(tmp_path)
    config = WatchConfig(task="needle_pickup", policy="expert", encoder="dinov2_tiny")
    loop = Loopback()
    watcher = Watcher(config, build_parts(config.run_config()), loop)
    for stamp, yaw in ((0.0, 0.0), (0.01, 0.4), (0.02, 0.6)):
        header = Header(stamp)
        loop.publish("/PSM1/setpoint_js", JointState(header, (), np.zeros(6), np.zeros(6)))
        loop.publish("/PSM1/measured_cp", PoseStamped(header))
        loop.publish("/PSM1/jaw/setpoint_js", JointState(header, (), np.zeros(1)))
        measured = np.array([yaw, 0, 0, 0, 0, 0], dtype=float)
        loop.publish("/PSM1/measured_js", JointState(header, (), measured, np.zeros(6)))
        if yaw < 0.5:
            assert watcher.supervisor.mode is Mode.NOMINAL
    assert watcher.supervisor.mode is Mode.INTERVENING
    reason = watcher.supervisor.alarm_reason
    assert reason.startswith("watchdog: tracking error: yaw measured 0.6 off its setpoint")
    with pytest.raises(ValueError, match="twin watch has no tracking channel"):
        WatchConfig(task="needle_pickup", policy="expert", encoder="dinov2_tiny", tracking="on")
