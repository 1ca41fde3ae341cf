"""Branching an intervention from a stored study rollout (`lab.closed_loop.branch`): the branched
episode's `metrics.json` equals a whole `twin run` of the same config, bit for bit (timings aside),
for every built-in intervention, and under another threshold kind or latency."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import pytest
from helpers import MACHINE_KEYS

from lab.closed_loop.branch import branch_episode
from lab.closed_loop.config import RunConfig, build_parts
from lab.closed_loop.supervised import run_episode
from lab.rollouts.store import Rollout, study_rollout
from scenarios import Scenario

INTERVENTIONS = ("none", "pause", "hold", "retract", "handoff")
EPISODES = (
    ("needle_pickup/needle_drop", 3, INTERVENTIONS),
    ("needle_pickup/execution_mismatch", 1, ("none", "pause", "handoff")),
)
STORED: dict[tuple[str, int], Path] = {}
"""Rollouts made once per scenario and seed for the module (the monitor is the same in every
copy of its folder)."""


@pytest.fixture
def monitored(tmp_path: Path, tiny_monitored: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    shutil.copytree(tiny_monitored, tmp_path, dirs_exist_ok=True)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def stored_rollout(config: RunConfig, folder: Path) -> Rollout:
    """The study rollout of the config's scenario and seed, saved and read back as a study
    keeps it."""
    from lab.rollouts.setup import StudySetup

    key = (config.scenario, config.seed)
    if key in STORED:
        return Rollout.load(STORED[key])
    parts = build_parts(config)
    setup = StudySetup.build(
        "needle_pickup", parts.encoder, "expert", None, Path(parts.artifacts["monitor"])
    )
    scenario = Scenario(config.scenario)
    try:
        made = study_rollout(scenario, config.seed, setup.driver, setup.encoder, setup.models)
    finally:
        scenario.close()
    path = folder.parent / f"rollout_{config.scenario.replace('/', '_')}_{config.seed}.npz"
    made.save(path)
    STORED[key] = path
    return Rollout.load(path)


def episode_metrics(metrics: dict) -> dict:
    """The metrics of the episode: the machine's timings and the branch's own record left out."""
    return {k: v for k, v in metrics.items() if k not in (*MACHINE_KEYS, "branch")}


def test_a_branch_replays_the_whole_run_of_every_intervention(monitored: Path) -> None:
    alarms = 0
    for scenario, seed, interventions in EPISODES:
        base = RunConfig(
            scenario, seed=seed, policy="expert", encoder="dinov2_tiny", threshold="episode"
        )
        stored = stored_rollout(base, monitored)
        parts = build_parts(base)
        for intervention in interventions:
            config = replace(base, intervene=intervention)
            out = monitored / "runs" / scenario.replace("/", "_") / intervention
            whole = run_episode(config, parts, out / "whole")
            branched = branch_episode(config, parts, stored, out / "branch")
            assert branched["branch"] == {"exact": True, "from": f"{scenario} seed {seed}"}
            assert episode_metrics(branched) == episode_metrics(whole), (scenario, intervention)
            assert not (out / "branch" / "episode.mp4").exists()
            alarms += whole["alarm_step"] is not None
    assert alarms >= 5  # the branches took over from an alarm, not only replayed


@pytest.mark.parametrize(
    "change",
    [
        {"threshold": "progress", "latency": 0.09},
        pytest.param({"latency": 0.0, "view": "both"}, marks=pytest.mark.slow),
        pytest.param({"latency": 0.25}, marks=pytest.mark.slow),  # past its budget: watchdog
        pytest.param({"threshold": "progress", "view": "fixed"}, marks=pytest.mark.slow),
    ],
)
def test_a_branch_under_another_alarm_rule_is_that_rules_whole_run(
    monitored: Path, change: dict
) -> None:
    base = RunConfig(
        "needle_pickup/needle_drop",
        seed=3,
        intervene="pause",
        policy="expert",
        encoder="dinov2_tiny",
        threshold="episode",
    )
    stored = stored_rollout(base, monitored)
    config = replace(base, **change)
    parts = build_parts(config)
    whole = run_episode(config, parts, monitored / "whole")
    branched = branch_episode(config, parts, stored, monitored / "branch", video=True)
    assert episode_metrics(branched) == episode_metrics(whole)
    assert (monitored / "branch" / "episode.mp4").stat().st_size > 0


def test_a_branch_that_cannot_be_exact_runs_whole_and_says_why(monitored: Path) -> None:
    base = RunConfig("needle_pickup/needle_drop", seed=3, policy="expert", encoder="dinov2_tiny")
    stored = stored_rollout(base, monitored)
    config = replace(base, latency="measured")
    branched = branch_episode(config, build_parts(config), stored, monitored / "run")
    assert branched["branch"]["exact"] is False
    assert "measured latency" in branched["branch"]["run_whole"]
    assert (monitored / "run" / "episode.mp4").exists()
    with pytest.raises(ValueError, match="the rollout is needle_pickup/needle_drop seed 3"):
        branch_episode(replace(base, seed=4), build_parts(base), stored, monitored / "other")


def test_without_an_alarm_every_intervention_is_the_unaided_episode(monitored: Path) -> None:
    from lab.closed_loop.branch import same_episode

    base = RunConfig(
        "needle_pickup/needle_drop",
        seed=3,
        policy="expert",
        encoder="dinov2_tiny",
        intervene="none",
    )
    stored = stored_rollout(base, monitored)
    parts = build_parts(base)
    never = {s: {v: 1e30 for v in limits} for s, limits in parts.thresholds.items()}
    parts.thresholds, parts.monitor.thresholds = never, never  # a threshold never crossed
    unaided = branch_episode(base, parts, stored, monitored / "none")
    assert unaided["alarm_step"] is None
    config = replace(base, intervene="handoff")
    whole = run_episode(config, parts, monitored / "handoff")
    same = same_episode(monitored / "none", config, monitored / "handoff_same")
    assert episode_metrics(same) == episode_metrics(whole)
    assert "no alarm" in same["branch"]["same_as"]
    alarmed = branch_episode(base, build_parts(base), stored, monitored / "alarmed")
    assert alarmed["alarm_step"] is not None
    with pytest.raises(ValueError, match="raised an alarm"):
        same_episode(monitored / "alarmed", replace(base, intervene="pause"), monitored / "x")
