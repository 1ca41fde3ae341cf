"""The online study's per-mode summary, on hand-made `metrics.json` records; its episodes kept
only for the thresholds they were made with."""

from __future__ import annotations

from pathlib import Path

import pytest

from lab.stored import StoredFileError
from lab.studies.online import check_thresholds
from lab.studies.online_tables import summary_row


def episode(
    success: bool, false_alarm: bool = False, ttd: float | None = None, onset: int | None = None
) -> dict:
    return {
        "task_success": success,
        "failure_onset_step": onset,
        "false_alarm": false_alarm,
        "detected": ttd is not None,
        "time_to_detection_s": ttd,
        "lead_time_s": None,
        "recovered": None,
    }


def test_false_interventions_are_matched_to_the_unaided_episodes_of_their_seeds() -> None:
    paused = [episode(False, True), episode(True), episode(False, True), episode(False, True)]
    unaided = [episode(False, True), episode(True), episode(True, True), episode(False)]
    row = summary_row("pause", "nominal", paused, unaided)
    assert row["false interventions"] == "3/4" and row["failed without recovery"] == 3
    assert row["of which the policy fails unaided"] == "2/3"  # seeds 0 and 3, not seed 2
    assert summary_row("pause", "nominal", paused, None)["of which the policy fails unaided"] == "-"


def test_failure_modes_report_detections_and_their_times() -> None:
    results = [episode(False, ttd=0.4), episode(False, ttd=1.2), episode(False), episode(True)]
    row = summary_row("none", "ring_drop", results, results)
    assert row["detection rate"] == "2/4" and row["median TTD s"] == "0.80"
    assert row["of which the policy fails unaided"] == "0/0"


def test_an_alarm_before_an_injection_that_never_came_is_the_policys_own_failure() -> None:
    paused = [episode(False, True), episode(False, True), episode(False, ttd=0.3, onset=20)]
    unaided = [
        episode(False, True),
        episode(False, True, onset=28),
        episode(False, ttd=0.3, onset=20),
    ]
    row = summary_row("pause", "ring_slippage", paused, unaided)
    # seed 0 failed with nothing injected; seed 1's failure came from the slippage at step 28
    assert row["false interventions"] == "2/3" and row["of which the policy fails unaided"] == "1/2"


def test_episodes_of_thresholds_calibrated_again_since_are_refused(tmp_path: Path) -> None:
    thresholds, root = tmp_path / "thresholds_act.json", tmp_path / "alarm"
    thresholds.write_text('{"alpha": 0.05}')
    check_thresholds(root, thresholds)  # a new folder records them
    (root / "pause" / "ring_drop" / "0").mkdir(parents=True)
    (root / "pause" / "ring_drop" / "0" / "metrics.json").write_text("{}")
    check_thresholds(root, thresholds)  # the same thresholds: its episodes are kept
    thresholds.write_text('{"alpha": 0.05, "again": true}')
    with pytest.raises(StoredFileError, match=r"\(calibrated again since\): delete .*alarm to run"):
        check_thresholds(root, thresholds)
    (root / "thresholds.json").unlink()  # episodes from before the thresholds were recorded
    with pytest.raises(StoredFileError, match="of thresholds it did not record"):
        check_thresholds(root, thresholds)
