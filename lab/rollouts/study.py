"""The rollouts of an offline study (`StudyRollouts`): calibration and held-out successes and the
failed rollouts of every failure mode, on their fixed seeds, read from the store or run."""

from __future__ import annotations

from dataclasses import dataclass

from lab.defaults import (
    CALIBRATION_SEEDS,
    FAILURE_ATTEMPTS,
    FAILURE_SEEDS,
    MODE_SEED_STRIDE,
    NOMINAL_SEEDS,
    SUCCESS_ATTEMPTS,
)
from lab.rollouts.setup import StudySetup
from lab.rollouts.store import Rollout
from scenarios.scenario import failure_names


@dataclass
class StudyRollouts:
    """A study's rollouts: calibration and held-out successes, the failed rollouts per failure
    mode with how many were run, how many nominal seeds the calibration set took, and the
    held-out nominal seeds the controller (policy or expert) failed on its own (none injected)."""

    calibration: list[Rollout]
    held_out: list[Rollout]
    failures: dict[str, tuple[list[Rollout], int]]
    calibration_tried: int
    nominal_failed: list[Rollout]

    @property
    def held_out_tried(self) -> int:
        """How many held-out nominal seeds were run for the held-out successes."""
        return len(self.held_out) + len(self.nominal_failed)

    @property
    def failed(self) -> list[Rollout]:
        return [r for rollouts, _ in self.failures.values() for r in rollouts]

    @staticmethod
    def gather(
        setup: StudySetup,
        per_mode: int,
        nominal: int,
        calibration: int,
        modes: list[str] | None = None,
    ) -> StudyRollouts:
        """The saved rollouts of the study (the failure modes `modes`, None: all), running those
        that are missing."""
        cal, cal_tried = setup.successes(CALIBRATION_SEEDS, calibration)
        held, held_failed = setup.collect(
            "nominal", NOMINAL_SEEDS, nominal, True, SUCCESS_ATTEMPTS * nominal
        )
        failures = {}
        for k, mode in enumerate(failure_names(setup.task)):  # k, so the seeds, fixed per mode
            if modes is not None and mode not in modes:
                continue
            first = FAILURE_SEEDS + MODE_SEED_STRIDE * k
            failed, succeeded = setup.collect(
                mode, first, per_mode, False, FAILURE_ATTEMPTS * per_mode
            )
            failures[mode] = (failed, len(failed) + len(succeeded))
        return StudyRollouts(cal, held, failures, cal_tried, held_failed)

    @staticmethod
    def stored(setup: StudySetup, per_mode: int, nominal: int, calibration: int) -> StudyRollouts:
        """The saved rollouts of the study, for a script that only reads them: a missing one is
        run in this process, on one core, instead of in a pool of workers."""
        setup.workers = 1
        with setup:
            return StudyRollouts.gather(setup, per_mode, nominal, calibration)
