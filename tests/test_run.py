"""`twin run` end to end at tiny size: every file of the run folder, each intervention."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import assert_golden, run_twin

from lab.rollouts.store import Rollout
from monitor.normalise import Normalisation
from monitor.progress import ProgressModel
from monitor.statistics import alarm_series


def twin(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return run_twin(*args, cwd=cwd)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory, tiny_monitored: Path) -> Path:
    """A copy of the folder with the tiny monitor and expert thresholds."""
    cwd = tmp_path_factory.mktemp("run") / "work"
    shutil.copytree(tiny_monitored, cwd)
    return cwd


def run_needle_drop(workdir: Path, out: Path, intervention: str, view: str, *extra: str) -> dict:
    """`twin run` on seed 2 of the needle drop with the expert driving; its metrics."""
    result = twin(
        workdir,
        "run",
        *("--scenario", "needle_drop", "--intervene", intervention, "--policy", "expert"),
        *("--encoder", "dinov2_tiny", "--seed", "2", "--view", view, "--out", str(out)),
        "--json",
        *extra,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    metrics = json.loads(result.stdout)
    assert metrics == json.loads((out / "metrics.json").read_text())
    assert f"report: {out / 'report.html'}" in result.stderr  # stdout carries the metrics alone
    return metrics


@pytest.mark.parametrize("intervention", ["pause", "hold", "retract", "handoff", "none"])
def test_run_writes_the_whole_run_folder(workdir: Path, intervention: str) -> None:
    out = workdir / f"run_{intervention}"
    view = "wrist"  # both views' joint score: test_a_run_replays_the_stored_study_rollout
    metrics = run_needle_drop(workdir, out, intervention, view, "--threshold", "episode")
    for name in ("config.json", "metrics.json", "scores.csv", "scores.png", "episode.mp4"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "report.html").stat().st_size > 0 and (out / "report_traces.png").exists()
    for name in ("config.json", "metrics.json", "scores.csv"):  # as recorded (tests/golden)
        assert_golden(out / name, f"run_{intervention}.{name}")
    config = json.loads((out / "config.json").read_text())
    assert config["scenario"] == "needle_pickup/needle_drop" and config["seed"] == 2
    assert config["view"] == view and set(config["thresholds"]["wm-nc"]) == {
        "fixed",
        "wrist",
        "both",
    }
    rows = list(csv.DictReader((out / "scores.csv").open()))
    views = ("fixed", "wrist", "both")
    columns = {"step", "mode", "progress", "latency_s"}
    columns |= {f"wm-nc_{v}" for v in views} | {f"threshold_{v}" for v in views}
    assert len(rows) >= 60 and set(rows[0]) == columns
    limit = config["thresholds"]["wm-nc"][view]
    assert {float(r[f"threshold_{view}"]) for r in rows if r[f"threshold_{view}"]} == {limit}
    above = [
        int(r["step"]) for r in rows if r[f"wm-nc_{view}"] and float(r[f"wm-nc_{view}"]) > limit
    ]
    assert metrics["alarm_step"] == (above[0] if above else None)  # the first score above it
    assert above, "the needle drop of seed 2 raises the alarm"
    assert metrics["alarm_reason"].startswith(f"wm-nc {view} score")
    # delivered after the paper's latency (1/13.98 s: 18 physics steps) within the same period
    assert metrics["alarm_delivered_s"] == pytest.approx((above[0] * 24 + 18) / 240, abs=1e-4)
    onset = metrics["failure_onset_step"]  # None where the arm stopped before the drop came
    if onset is not None:
        assert onset >= 21
        assert metrics["time_to_detection_s"] == pytest.approx(
            metrics["alarm_delivered_s"] - onset * 0.1, abs=1e-4
        )
    assert metrics["encoder"].startswith("dinov2_tiny[random-init]@")
    if intervention == "none":
        assert metrics["final_mode"] == "alarm" and metrics["stop"] is None
        return
    final = {"pause": "paused", "hold": "paused", "retract": "retracted", "handoff": "handed_off"}
    assert metrics["final_mode"] == final[intervention]
    assert [t["to"] for t in metrics["transitions"]][:2] == ["alarm", "intervening"]
    stop = metrics["stop"]
    assert stop["rest_s"] is not None and stop["rest_s"] > 0 and stop["distance_mm"] > 0
    assert stop["measured_velocity_within_limits"]
    if intervention == "hold":  # the motor brakes: not jerk-limited, and the record says so
        assert not stop["jerk_limited"] and "motor" in stop["note"]
    else:
        assert stop["jerk_limited"] and stop["commanded_within_limits"]
        assert all(v <= 1.0 + 1e-6 for v in stop["commanded_peak_fraction"].values())
    if intervention == "handoff":
        assert metrics["recovered"] == metrics["task_success"]


def test_a_progress_threshold_follows_the_steps_progress(workdir: Path) -> None:
    """Under the progress threshold (the default) each step's threshold is the calibrated one
    times the nominal scale at the step's estimated progress (`monitor.normalise`), drawn as such,
    and the alarm is the first score above its step's threshold."""
    out = workdir / "progress"
    metrics = run_needle_drop(workdir, out, "pause", "wrist")
    config = json.loads((out / "config.json").read_text())
    assert config["threshold"] == "progress"
    (calibrated,) = (workdir / "artifacts" / "monitor" / "needle_pickup").rglob("thresholds_*")
    record = json.loads(calibrated.read_text())
    limit = record["thresholds"]["progress"]["wm-nc"]["wrist"]
    norm = Normalisation.from_json(record["normalisations"]["progress"]["wm-nc"])
    rows = list(csv.DictReader((out / "scores.csv").open()))
    progress = np.array([float(r["progress"]) for r in rows])
    drawn = np.array([float(r["threshold_wrist"]) for r in rows])
    np.testing.assert_allclose(drawn, norm.raw_limit("wrist", limit, progress), rtol=1e-9)
    above = [
        int(r["step"])
        for r in rows
        if r["wm-nc_wrist"] and float(r["wm-nc_wrist"]) > float(r["threshold_wrist"])
    ]
    assert metrics["alarm_step"] == (above[0] if above else None)
    assert (out / "scores.png").exists()


def test_an_alarm_statistic_alarms_where_it_crosses_its_own_threshold(workdir: Path) -> None:
    """`--statistic cusum`: the run alarms at the first step whose CUSUM of the
    progress-normalised scores exceeds the CUSUM's calibrated threshold, and draws each step's
    threshold as the score that would cross it then; on raw scores it is refused in one line."""
    out = workdir / "cusum"
    metrics = run_needle_drop(workdir, out, "pause", "wrist", "--statistic", "cusum")
    assert json.loads((out / "config.json").read_text())["statistic"] == "cusum"
    (calibrated,) = (workdir / "artifacts" / "monitor" / "needle_pickup").rglob("thresholds_*")
    record = json.loads(calibrated.read_text())
    limit = record["statistics"]["cusum"]["progress"]["wm-nc"]["wrist"]
    norm = Normalisation.from_json(record["normalisations"]["progress"]["wm-nc"])
    rows = list(csv.DictReader((out / "scores.csv").open()))
    scores = np.array([float(r["wm-nc_wrist"] or "nan") for r in rows])
    progress = np.array([float(r["progress"]) for r in rows])
    statistic = alarm_series("cusum", norm.normalised("wrist", scores, progress))
    crossed = np.flatnonzero(np.nan_to_num(statistic, nan=-np.inf) > limit)
    drawn = np.array([float(r["threshold_wrist"]) for r in rows])
    above = np.flatnonzero(np.nan_to_num(scores, nan=-np.inf) > drawn)
    assert metrics["alarm_step"] == (int(crossed[0]) if len(crossed) else None)
    assert above.tolist() == crossed.tolist()
    raw = ("--statistic", "cusum", "--threshold", "episode", "--policy", "expert")
    refused = twin(workdir, "run", "--scenario", "needle_drop", *raw, "--encoder", "dinov2_tiny")
    assert refused.returncode == 1 and "cusum needs one camera view" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1


def test_the_tracking_channel_stops_an_execution_mismatch_at_once(workdir: Path) -> None:
    """`--tracking on`: the yaw and pitch executing their commands off by an offset alarm through
    the arm's tracking channel within 0.3 s of the onset, long before the views show it."""
    out = workdir / "tracking"
    result = twin(
        workdir,
        "run",
        *("--scenario", "needle_pickup/execution_mismatch", "--seed", "400000"),
        *("--policy", "expert", "--encoder", "dinov2_tiny", "--tracking", "on"),
        *("--out", str(out), "--json"),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    metrics = json.loads(result.stdout)
    assert metrics["alarm_reason"].startswith("arm tracking score")
    onset = metrics["failure_onset_step"]
    assert onset is not None and onset <= metrics["alarm_step"] <= onset + 3
    assert metrics["final_mode"] == "paused"
    assert json.loads((out / "config.json").read_text())["tracking"] == "on"
    rows = list(csv.DictReader((out / "scores.csv").open()))  # the score shown, as it alarmed
    score = np.array([float(r["tracking_score"] or "nan") for r in rows])
    limit = {float(r["threshold_tracking"]) for r in rows}
    assert len(limit) == 1 and np.isnan(score[0])
    (crossed,) = np.flatnonzero(np.nan_to_num(score[: metrics["alarm_step"] + 1]) > limit.pop())
    assert crossed == metrics["alarm_step"]
    assert (out / "report_traces.png").exists()  # the page's traces plot the channel too


def test_latency_is_simulated_and_the_watchdog_stops_a_late_monitor(workdir: Path) -> None:
    at_once = run_needle_drop(workdir, workdir / "zero", "pause", "wrist", "--latency", "zero")
    assert at_once["alarm_delivered_s"] == pytest.approx(at_once["alarm_step"] * 0.1)  # at once
    late = run_needle_drop(workdir, workdir / "late", "pause", "wrist", "--latency", "0.2")
    assert late["alarm_step"] == 0 and late["alarm_delivered_s"] == pytest.approx(0.1)
    assert late["alarm_reason"] == "watchdog: monitor verdict after 200 ms > 100 ms"
    assert late["stop"]["rest_s"] is not None and late["final_mode"] == "paused"
    rows = list(csv.DictReader((workdir / "late" / "scores.csv").open()))
    assert {float(r["latency_s"]) for r in rows} == {0.2}


def test_a_run_replays_the_stored_study_rollout_of_its_seed(workdir: Path) -> None:
    """`twin run` on the seed of the calibration rollout (run by `twin calibrate` in another
    process, scored in batches once it was over) replays it: every step's score as stored, to the
    rounding of batched against one-window matrix products, on whatever number of threads torch
    has."""
    (stored,) = (workdir / "runs" / "study").rglob("needle_pickup__nominal/200000.npz")
    rollout = Rollout.load(stored)
    out = workdir / "replay"
    result = twin(
        workdir,
        "run",
        *("--scenario", "needle_pickup", "--seed", str(rollout.seed), "--intervene", "none"),
        *("--policy", "expert", "--encoder", "dinov2_tiny", "--view", "both", "--out", str(out)),
    )
    assert result.returncode == 0, result.stderr[-3000:]
    rows = list(csv.DictReader((out / "scores.csv").open()))
    assert len(rows) == len(rollout.actions)
    (monitor,) = (workdir / "artifacts" / "monitor" / "needle_pickup").iterdir()
    record = json.loads((monitor / "thresholds_expert.json").read_text())
    norm = Normalisation.from_json(record["normalisations"]["episode"]["wm-nc"])
    rollout.normalise(ProgressModel.load(monitor / "progress.npz")[0], {"episode": {"wm-nc": norm}})
    for view in ("fixed", "wrist", "both"):
        replayed = [float(r[f"wm-nc_{view}"]) if r[f"wm-nc_{view}"] else np.nan for r in rows]
        stored = rollout.view_scores("wm-nc", view)
        np.testing.assert_allclose(replayed, stored, rtol=1e-3, atol=1e-5)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["task_success"] == rollout.success
    assert metrics["encoder_threads"] in (1, os.cpu_count())  # `Encoder.use_threads`


def test_an_episode_runs_on_one_torch_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    from lab import episode

    before = torch.get_num_threads()
    monkeypatch.setattr(episode, "_rollout", lambda *_: {"threads": torch.get_num_threads()})
    assert episode.rollout(None, 0, None) == {"threads": 1}  # type: ignore[arg-type]
    assert torch.get_num_threads() == before


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "insecure_grasp"], "ambiguous"),
        (["--scenario", "ring_drop", "--intervene", "freeze"], "invalid choice"),
        (["--scenario", "ring_drop", "--view", "top"], "invalid choice"),
    ],
)
def test_run_refuses_bad_arguments_in_one_line(
    tmp_path: Path, args: list[str], message: str
) -> None:
    result = twin(tmp_path, "run", *args)
    assert result.returncode == 2 and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_study_online_writes_its_table(workdir: Path) -> None:
    result = twin(
        workdir,
        "study",
        "online",
        "--task",
        "needle_pickup",
        "--intervene",
        "pause",
        "--per-mode",
        "1",
        "--nominal",
        "1",
        "--policy",
        "expert",
        "--encoder",
        "dinov2_tiny",
    )
    assert result.returncode == 0, result.stderr[-3000:]
    tables = list((workdir / "runs" / "study_online").rglob("table.csv"))
    # another scorer, view, threshold or latency: other branches of the same rollouts
    assert tables[0].parent.name == "wm-nc_wrist_progress_latency-71.53ms"
    rows = list(csv.DictReader(tables[0].open()))
    assert [r["scenario"] for r in rows][:2] == ["nominal", "blood_occlusion"] and len(rows) == 9
    assert [r["scenario"] for r in rows][-2:] == ["recoverable modes", "all failure modes"]
    assert (tables[0].parent / "ttd.png").stat().st_size > 0
    assert (tables[0].parent / "stops.png").stat().st_size > 0
    assert (tables[0].parent / "paired.csv").stat().st_size > 0
