"""The online study's per-mode summary, on hand-made `metrics.json` records."""

from __future__ import annotations

from twin.online_study import summary_row


def episode(success: bool, false_alarm: bool = False, ttd: float | None = None) -> dict:
    return {
        "task_success": success,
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
    row = summary_row("pause", "ring_drop", results, results)
    assert row["detection rate"] == "2/4" and row["median TTD s"] == "0.80"
    assert row["of which the policy fails unaided"] == "-"  # only nominal seeds are matched
