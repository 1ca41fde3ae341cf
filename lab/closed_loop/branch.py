"""An intervention branched from a stored study rollout (`lab.rollouts.store`): the same
`twin run` episode without rendering, encoding or the policy before the alarm.

Up to the alarm's delivery every intervention of a seed sees the episode the study rolled out
(one torch thread, the same seed, the same policy and monitor). So the branch rebuilds the
scenario at the seed and replays the stored actions through `interpolate_jp` at physics
resolution, while the supervisor hears the verdicts the stored scores give (the monitor's alarm
rule, `OnlineMonitor.judge`, on the rollout's raw scores, latents and actions) and the
watchdog's stored camera check; from the delivery on the intervention and the operator act as in
`twin run`. After the take-over nothing is scored (the verdicts of those steps are heard by
nobody); with `video` the episode is rendered for its video, the steps after the take-over
captioned without a score; without it only a hand-off operator that looks at the images
(`sees_images`) gets them rendered.

Where a branch could not be exact (a measured latency, a rollout stored before branching), the
episode is run whole (`run_episode`) and its metrics say so (`branch`).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from intervene.handoff import OPERATORS
from lab.closed_loop.folder import write_run
from lab.closed_loop.record import metrics_of
from lab.closed_loop.supervised import Scored, SupervisedDriver, run_episode, verdict_of
from lab.episode import Driver, Frame, Tick, rollout
from lab.rollouts.store import Rollout
from scenarios import Scenario, resolve
from twin.constants import CAMERA_NAMES, CONTROL_PERIOD, OBS_IMAGE_FIXED

if TYPE_CHECKING:
    from lab.closed_loop.config import RunConfig, RunParts


class Replay(Driver):
    """Drives with a stored rollout's actions `(T, 7)`, as the arm was sent them."""

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = actions

    def command(self, scenario: Scenario, frame: Frame) -> np.ndarray:
        return np.array(self.actions[frame.step], dtype=float)


class BranchDriver(SupervisedDriver):
    """`twin run`'s supervised driver on a stored rollout: its actions replayed, its stored
    scores judged by the run's monitor (`OnlineMonitor.judge`), its camera check replayed."""

    def __init__(self, config: RunConfig, parts: RunParts, stored: Rollout, video: bool) -> None:
        super().__init__(config, replace(parts, driver=Replay(stored.actions)))
        self.stored = stored
        self.keep_frames = video

    def _score(self, frame: Frame) -> Scored | None:
        if self.record.takeover is not None:  # the episode has left the stored one
            return None
        t, monitor, stored = frame.step, self.parts.monitor, self.stored
        progress = monitor.estimate_progress(
            {v: stored.latents[v][t] for v in CAMERA_NAMES}, stored.actions[t]
        )
        ready = t >= monitor.window - 1
        raw = {
            name: {v: float(stored.scores[name][v][t]) if ready else None for v in CAMERA_NAMES}
            for name in monitor.scorers
        }
        return verdict_of(monitor.judge(t, raw, progress), self.config, self.shown, None)

    def _operate(self, scenario: Scenario, frame: Frame) -> np.ndarray | Tick:
        """The operator's command, with the step's images rendered for an operator that looks at
        them (`sees_images`, true unless the operator says otherwise)."""
        sees = getattr(OPERATORS.get(self.config.operator), "sees_images", True)
        if sees and OBS_IMAGE_FIXED not in frame.observation:
            frame.observation = scenario.observe()
        return super()._operate(scenario, frame)

    def _check_views(self, frame: Frame) -> None:
        frozen = self.stored.frozen_views
        if frozen is not None and frozen[0] == frame.step:
            self.supervision.alarm(frame.step, frame.step * CONTROL_PERIOD, frozen[1])


def why_not_exact(config: RunConfig, stored: Rollout) -> str | None:
    """Why a branch of `config` from `stored` could not replay the whole run bit for bit, or
    None when it can."""
    if config.latency == "measured":
        return "a measured latency depends on the run's own timing"
    if not stored.branchable:
        return f"the rollout was stored in format {stored.format}, before branching"
    return None


def branch_episode(
    config: RunConfig, parts: RunParts, stored: Rollout, out: Path, video: bool = False
) -> dict:
    """The episode of `config` branched from `stored` (its scenario and seed), the run folder
    written as `twin run` writes it (`episode.mp4` only with `video`); returns the metrics, whose
    `branch` says where it branched from, or why it was run whole. `stored` is a rollout of the
    parts' policy and monitor (a study's rollouts are kept per policy and monitor weights)."""
    if stored.seed != config.seed or stored.scenario != str(resolve(config.scenario)):
        raise ValueError(
            f"the rollout is {stored.scenario} seed {stored.seed}, the run "
            f"{resolve(config.scenario)} seed {config.seed}"
        )
    reason = why_not_exact(config, stored)
    if reason is not None:
        metrics = run_episode(config, parts, out)
        return _mark(out, metrics, {"exact": False, "run_whole": reason})
    limits = parts.thresholds.get(config.scorer, {})
    if config.view not in limits:
        raise ValueError(f"no {config.scorer} threshold for the view {config.view!r}: recalibrate")
    scenario = Scenario(config.scenario)
    driver = BranchDriver(config, parts, stored, video)
    try:
        outcome = rollout(scenario, config.seed, driver, images=video)
        metrics = metrics_of(
            config, parts, scenario, driver.supervisor, driver.record, driver.fault, outcome.flags
        )
        metrics["branch"] = {"exact": True, "from": f"{stored.scenario} seed {stored.seed}"}
        write_run(out, config, parts, metrics, driver.record, limits, driver.shown)
    finally:
        scenario.close()
    return metrics


def same_episode(source: Path, config: RunConfig, out: Path) -> dict:
    """The episode of `config` written from the run folder `source` of the same scenario and
    seed under another intervention that raised no alarm: without an alarm no intervention acts,
    so every one gives that episode (the same verdicts, none delivered; `tests/test_branch.py`).
    Copies the folder with the config's intervention and operator; returns the metrics."""
    import json
    import shutil

    from lab.stored import read_json

    metrics = read_json(source / "metrics.json", "delete its folder to run it again")
    if metrics["alarm_step"] is not None or metrics["transitions"]:
        raise ValueError(f"{source} raised an alarm: its intervention acted")
    out.mkdir(parents=True, exist_ok=True)
    for name in ("scores.csv", "episode.mp4", "scores.png"):
        if (source / name).exists():
            shutil.copyfile(source / name, out / name)
    settings = json.loads((source / "config.json").read_text())
    settings.update(intervene=config.intervene, operator=config.operator)
    (out / "config.json").write_text(json.dumps(settings, indent=2))
    was = metrics["intervention"]
    branch = {**metrics.get("branch", {}), "same_as": f"{was}: no alarm, so no intervention"}
    return _mark(out, {**metrics, "intervention": config.intervene}, branch)


def _mark(out: Path, metrics: dict, branch: dict) -> dict:
    from lab.stored import write_json

    metrics = {**metrics, "branch": branch}
    write_json(out / "metrics.json", metrics)
    return metrics
