"""`twin train monitor`, `twin calibrate` (both run by the `tiny_monitored` fixture) and `twin study
offline` end to end at tiny size, with the scripted expert driving (a tiny policy would not succeed
often enough to calibrate)."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
from helpers import assert_golden, run_twin

from monitor.tracking import FLOOR
from twin.encoder import Encoder


def twin(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return run_twin(*args, cwd=cwd)


def test_train_calibrate_and_study_offline(tmp_path: Path, tiny_monitored: Path) -> None:
    shutil.copytree(tiny_monitored, tmp_path, dirs_exist_ok=True)
    (monitor,) = (tmp_path / "artifacts" / "monitor" / "needle_pickup").iterdir()
    config = json.loads((monitor / "monitor.json").read_text())
    assert config["encoder"].startswith("dinov2_tiny[random-init]@")
    assert config["world_model"]["history"] == 4 and config["world_model"]["horizon"] == 4
    stages = {
        json.loads(line)["stage"] for line in (monitor / "train_log.jsonl").read_text().splitlines()
    }
    assert stages == {"vae/fixed", "vae/wrist", "world model", "logpzo", "rnd"}
    curves = list(csv.DictReader((monitor / "training.csv").open()))  # the curves, per step
    assert len(curves) == len((monitor / "train_log.jsonl").read_text().splitlines())
    assert {row["stage"] for row in curves} == stages and all(r["loss"] for r in curves)
    assert (monitor / "training.png").stat().st_size > 0
    calibration = json.loads((monitor / "thresholds_expert.json").read_text())
    statistics = calibration.pop("statistics")  # held to their rules below, not to a golden
    tracking = calibration.pop("tracking")
    paper = tmp_path / "thresholds_paper.json"
    paper.write_text(json.dumps(calibration))
    assert_golden(paper, "thresholds_expert.json")
    thresholds, norms = calibration["thresholds"], calibration["normalisations"]
    assert set(thresholds) == set(norms) == {"episode", "progress"}
    for kind in ("episode", "progress"):
        assert set(thresholds[kind]) == set(norms[kind]) == {"wm-nc", "wm-pe", "logpzo", "rnd"}
        assert all(set(t) == {"fixed", "wrist", "both"} for t in thresholds[kind].values())
        assert all(set(n["joint"]) == {"fixed", "wrist"} for n in norms[kind].values())
    assert all(len(n["scales"]["wrist"]) == 10 for n in norms["progress"].values())
    assert calibration["reference"] == {"episodes": 1, "first_seed": 600_000}
    assert len(tracking["scale"]) == 6 and min(tracking["scale"]) > 0
    union = tracking["union"]  # every statistic's views beside the tracking channel, each a pair
    assert set(union) == {"score", "mean3", "cusum"}
    for name, by_kind in union.items():
        own = thresholds if name == "score" else statistics[name]
        for kind, by_scorer in by_kind.items():
            assert {s: set(v) for s, v in by_scorer.items()} == {
                s: set(v) for s, v in own[kind].items()
            }
            for by_view in by_scorer.values():
                assert all(arm >= FLOOR for _, arm in by_view.values())
    for scorer, by_view in union["score"]["progress"].items():  # one calibration success: its
        for view, (views, _) in by_view.items():  # union's peak, at or above the view's own
            own = thresholds["progress"][scorer][view]
            assert views >= own - 1e-6 * abs(own)
    assert set(statistics) == {"mean3", "cusum"}
    for kind in ("episode", "progress"):  # one calibration rollout: its peak of each statistic
        for scorer, by_view in thresholds[kind].items():
            mean3 = statistics["mean3"][kind][scorer]
            assert set(mean3) == set(by_view)
            assert all(mean3[v] <= by_view[v] * (1 + 1e-6) for v in by_view)  # a mean, no more
            expected = {"fixed", "wrist"} if kind == "progress" else set()
            assert set(statistics["cusum"][kind][scorer]) == expected  # one view's scale only
    assert (monitor / "progress.npz").exists()
    rollouts = sorted((tmp_path / "runs" / "study").rglob("*.npz"))
    assert [p.parent.name for p in rollouts] == ["needle_pickup__nominal"] * 2
    assert sorted(p.name for p in rollouts) == ["200000.npz", "600000.npz"]  # and the reference
    stamp = rollouts[0].stat().st_mtime_ns

    common = ["--task", "needle_pickup", "--encoder", "dinov2_tiny"]
    parts = [*common, "--policy", "expert", "--alpha", "0.5", "--workers", "1"]
    study = twin(
        tmp_path,
        "study",
        "offline",
        *parts,
        "--per-mode",
        "1",
        "--nominal",
        "1",
        "--calibration",
        "1",
    )
    assert study.returncode == 0, study.stderr[-3000:]
    assert rollouts[0].stat().st_mtime_ns == stamp  # the calibration rollout was reused, not re-run
    root = rollouts[0].parent.parent.parent
    table = list(csv.reader((root / "table.csv").open()))
    assert table[0][:4] == ["failure mode", "wm-nc fixed", "wm-nc wrist", "wm-nc both"]
    assert len(table) == 1 + 6 + 6  # header, six failure modes, then the other rows
    assert [row[0] for row in table[-6:]] == [
        "nominal, failed by itself (no failure injected; 0 of 1 run)",
        "no failure (false alarms)",
        "FAR, 95% upper bound (Clopper-Pearson)",
        "FDR overall",
        "median time to detection (rollouts)",
        "AUROC, failed vs held-out peaks",
    ]
    assert "dinov2_tiny[random-init]" in (root / "table.md").read_text()
    ttd = list(csv.reader((root / "time_to_detection.csv").open()))
    assert ttd[0] == table[0] and len(ttd) == 1 + 6
    assert (root / "wrist_traces.png").stat().st_size > 0
    assert_golden(root / "table.csv", "study.table.csv")  # as before the house move
    assert_golden(root / "time_to_detection.csv", "study.time_to_detection.csv")

    ablation = twin(
        tmp_path,
        "study",
        "offline",
        *parts,
        "--per-mode",
        "1",
        "--nominal",
        "1",
        "--calibration",
        "1",
        "--ablate",
        "action",
        "--size",
        "tiny",
    )
    assert ablation.returncode == 0, ablation.stderr[-3000:]
    rows = list(csv.reader((root / "ablation_action.csv").open()))
    assert [row[0] for row in rows[1:]] == [
        "conditioning=none",
        "conditioning=mod",
        "conditioning=tok",
        "conditioning=tok+mod",
    ]
    # the monitor's own variant is scored as stored, the others by a retrained world model
    assert [row[1] for row in rows[1:]] == ["retrained (5 steps, seed 0)"] * 3 + [
        "the monitor's (scores as stored)"
    ]

    refused = twin(
        tmp_path,
        "calibrate",
        "--task",
        "needle_pickup",
        "--monitor",
        str(monitor),
        "--policy",
        "expert",
        "--alpha",
        "0.5",
        "--episodes",
        "1",
    )
    assert (
        refused.returncode == 1
        and "made with encoder dinov2_tiny" in refused.stderr.splitlines()[-1]
    )


def test_rollouts_in_two_processes_equal_rollouts_in_one(tmp_path: Path, expert_setup) -> None:  # type: ignore[no-untyped-def]
    from dataclasses import replace

    from lab.rollouts.store import Rollout

    setup = expert_setup
    with replace(setup, root=tmp_path / "workers1", workers=1) as one:
        here, succeeded = one.collect("needle_drop", 5, 2, False, 2)
    assert succeeded == [] and [r.seed for r in here] == [5, 6]
    with replace(setup, root=tmp_path / "workers2", workers=2) as two:
        # One rollout is asked for; the second process has started seed 6 by then: it is kept.
        (first,), succeeded = two.collect("needle_drop", 5, 1, False, 2)
    saved = sorted((tmp_path / "workers2").rglob("*needle_drop/*.npz"))
    assert succeeded == [] and [path.name for path in saved] == ["5.npz", "6.npz"]
    assert not list((tmp_path / "workers2").rglob("*.partial"))
    kept_ahead = Rollout.load(saved[1])
    kept_ahead.normalise(two.progress, two.normalisations())  # as collect does
    for a, b in zip(here, [first, kept_ahead], strict=True):
        assert (a.seed, a.success, a.failure_onset) == (b.seed, b.success, b.failure_onset)
        np.testing.assert_array_equal(a.actions, b.actions)
        for scorer in a.scores:
            for view in a.scores[scorer]:
                np.testing.assert_array_equal(a.scores[scorer][view], b.scores[scorer][view])


def test_thresholds_of_other_weights_are_stale(tmp_path: Path, tiny_monitored: Path) -> None:
    from lab.paths import thresholds_path
    from lab.rollouts.calibration import stale_thresholds
    from monitor.artifacts import WEIGHTS

    shutil.copytree(tiny_monitored, tmp_path, dirs_exist_ok=True)
    (monitor,) = (tmp_path / "artifacts" / "monitor" / "needle_pickup").iterdir()
    path = thresholds_path(monitor, "expert")
    calibrated = json.loads(path.read_text())["rollouts"]
    assert stale_thresholds(path, "expert", monitor) is None  # calibrated on these very weights
    weights = monitor / WEIGHTS
    weights.write_bytes(weights.read_bytes() + b"\0")  # as if the monitor had been retrained
    reason = stale_thresholds(path, "expert", monitor)
    assert reason is not None and reason.count("expert_monitor@") == 2
    assert (
        stale_thresholds(thresholds_path(monitor, "act"), "expert", monitor)
        == "none calibrated yet"
    )
    unrecorded = json.loads(path.read_text())
    del unrecorded["rollouts"]  # a file written before thresholds recorded their rollouts
    path.write_text(json.dumps(unrecorded))
    assert "does not say which rollouts" in str(stale_thresholds(path, "expert", monitor))
    weights.write_bytes(weights.read_bytes()[:-1])
    older = json.loads(path.read_text()) | {"rollouts": calibrated}
    del older["normalisations"]  # a file written before the progress thresholds
    path.write_text(json.dumps(older))
    assert "no episode and progress thresholds" in str(stale_thresholds(path, "expert", monitor))


def test_the_progress_model_is_kept_with_its_monitor(expert_setup) -> None:  # type: ignore[no-untyped-def]
    from dataclasses import replace
    from functools import partial

    from lab.rollouts.progress import PROGRESS_FILE, progress_model
    from monitor.progress import ProgressModel

    setup = expert_setup
    path = setup.monitor_dir / PROGRESS_FILE
    fitted, meta = ProgressModel.load(path)  # written by the calibration
    assert len(fitted.progress) == 60 and fitted.progress.min() == 0 and fitted.progress.max() == 1
    marked = replace(fitted, progress=fitted.progress * 0.5)
    marked.save(path, **meta)
    fit = partial(progress_model, setup.monitor_dir, setup.encoder, setup.models.vaes)
    np.testing.assert_array_equal(fit().progress, marked.progress)  # read back
    marked.save(path, monitor="0" * 12)  # another monitor's
    np.testing.assert_array_equal(fit().progress, fitted.progress)  # fitted again
    (rollout,), _ = setup.collect("nominal", 0, 1, True, 1)  # the demonstration's seed
    assert rollout.progress is not None
    assert np.corrcoef(rollout.progress, np.arange(len(rollout.progress)))[0, 1] > 0.9
    norm = setup.normalisations()["progress"]["rnd"]
    expected = norm.apply(rollout.scores["rnd"], rollout.progress)["both"]
    np.testing.assert_array_equal(rollout.view_scores("rnd", "both", "progress"), expected)


def test_time_to_detection_counts_from_the_onset() -> None:
    from dataclasses import replace

    from lab.rollouts.store import Rollout

    scores = np.array([np.nan, 5.0, 1.0, 1.0, 3.0, 4.0])  # an early alarm at step 1
    rollout = Rollout("s", 0, False, 2, {}, np.zeros((6, 7)), {"wm-nc": {"wrist": scores}})
    assert rollout.steps_to_alarm("wm-nc", "wrist", 2.0) == 2  # step 4, not the early one
    assert rollout.steps_to_alarm("wm-nc", "wrist", 4.5) is None  # nothing after the onset
    assert replace(rollout, failure_onset=-1).steps_to_alarm("wm-nc", "wrist", 2.0) is None
    assert replace(rollout, failure_onset=0).steps_to_alarm("wm-nc", "wrist", 2.0) == 1


def test_table_counts_each_set_against_its_threshold(tmp_path: Path, tiny_encoder: Encoder) -> None:
    from lab.rollouts.store import Rollout
    from lab.rollouts.study import StudyRollouts
    from lab.studies.offline import write_table
    from monitor.scoring import SCORERS

    def rollout(seed: int, success: bool, onset: int, peak: float) -> Rollout:
        trace = np.array([np.nan, 0.5 * peak, peak, 0.5 * peak])
        scores = {s: {v: trace for v in ("fixed", "wrist", "both")} for s in SCORERS}
        return Rollout("t/m", seed, success, onset, {}, np.zeros((4, 7)), scores)

    thresholds = {s: {"fixed": 2.0, "wrist": 2.0, "both": 2.0} for s in SCORERS}
    study = StudyRollouts(
        calibration=[rollout(0, True, -1, 1.0)],
        held_out=[rollout(1, True, -1, 3.0), rollout(2, True, -1, 1.0), rollout(3, True, -1, 1.5)],
        failures={"drop": ([rollout(4, False, 0, 5.0), rollout(5, False, 2, 1.0)], 3)},
        calibration_tried=1,
        nominal_failed=[rollout(6, False, -1, 4.0), rollout(7, False, -1, 2.5)],
    )
    write_table(tmp_path, "t", tiny_encoder, 0.05, thresholds, study)
    rows = {row[0]: row[1:] for row in csv.reader((tmp_path / "table.csv").open())}
    assert rows["drop (2 failed of 3 run)"][0] == "1/2"
    assert rows["nominal, failed by itself (no failure injected; 2 of 5 run)"][0] == "2/2"
    assert rows["no failure (false alarms)"][0] == "1/3"
    assert rows["FDR overall"][0] == "50.0%"  # the policy's own failures are not in FDR
    assert rows["median time to detection (rollouts)"][0] == "0.1 s (1)"  # step 1, onset 0
    assert "held-out successes: 3 (of 5 run)" in (tmp_path / "table.md").read_text()
