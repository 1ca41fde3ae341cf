"""Progress-conditioned and joint thresholds (`monitor.normalise`, `monitor.progress`) on synthetic
exchangeable scores: the false-alarm guarantee holds when the normalisation is fitted on reference
rollouts, fails when it is fitted on the calibration's own rollouts, and the progress threshold
sees a rise in a quiet phase that the episode threshold misses."""

from __future__ import annotations

import numpy as np
import pytest

from monitor.calibration import conformal_threshold
from monitor.normalise import THRESHOLD_KINDS as THRESHOLDS
from monitor.normalise import Normalisation, ProgressScale, ViewTransform
from monitor.progress import ProgressModel, time_in_task

ALPHA, N, T, DRAWS = 0.05, 19, 60, 5000
VIEWS = ("fixed", "wrist")
TOLERANCE = 3.0 * np.sqrt(ALPHA * (1 - ALPHA) / DRAWS)
"""Three binomial standard deviations of a false-alarm rate measured on `DRAWS` successes."""


def rollouts(rng: np.random.Generator, n: int, rise: float = 1.0) -> tuple[dict, np.ndarray]:
    """`n` successes of `T` steps: a noisy phase (progress 0.1-0.3, scale 10) among quiet ones;
    the fixed view heavier-tailed than the wrist. `rise` multiplies the wrist's scores in the
    quiet phase 0.6-0.8 (a failure there). Scores `{view: (n, T)}`, progress `(n, T)`."""
    progress = np.sort(rng.uniform(size=(n, T)), axis=1)
    scale = np.where((progress > 0.1) & (progress < 0.3), 10.0, 1.0)
    wrist = scale * rng.gamma(2.0, 0.5, size=(n, T))
    wrist = np.where((progress > 0.6) & (progress < 0.8), rise * wrist, wrist)
    fixed = scale * rng.lognormal(0.0, 1.2, size=(n, T))
    return {"fixed": fixed, "wrist": wrist}, progress


def as_reference(scores: dict, progress: np.ndarray) -> list:
    return [({v: scores[v][i] for v in VIEWS}, progress[i]) for i in range(len(progress))]


def peaks(norm: Normalisation, scores: dict, progress: np.ndarray, view: str) -> np.ndarray:
    return np.nanmax(norm.apply(scores, progress)[view], axis=1)


@pytest.fixture(scope="module")
def false_alarms() -> dict[str, float]:
    """How often a new success's peak exceeds the threshold, over `DRAWS` draws of reference,
    calibration and one test success each: per threshold kind and view (`episode wrist`, ...)
    with the normalisation fitted on the reference rollouts, and `leak` with it fitted on the
    calibration's own rollouts (progress, both views)."""
    rng = np.random.default_rng(0)
    alarms = dict.fromkeys(["episode wrist", "episode both", "progress wrist", "progress both"], 0)
    alarms["leak"] = 0
    for _ in range(DRAWS):
        reference, calibration, test = rollouts(rng, N), rollouts(rng, N), rollouts(rng, 1)
        fits = {kind: (kind, as_reference(*reference), ("wrist", "both")) for kind in THRESHOLDS}
        fits["leak"] = ("progress", as_reference(*calibration), ("both",))
        for name, (kind, fitted_on, views) in fits.items():
            norm = Normalisation.fit(kind, fitted_on, VIEWS)
            for view in views:
                threshold = conformal_threshold(peaks(norm, *calibration, view), ALPHA)
                key = name if name == "leak" else f"{name} {view}"
                alarms[key] += int(peaks(norm, *test, view)[0] > threshold)
    return {key: count / DRAWS for key, count in alarms.items()}


def test_false_alarms_stay_within_alpha_with_reference_rollouts(false_alarms) -> None:  # type: ignore[no-untyped-def]
    for key, rate in false_alarms.items():
        if key != "leak":
            assert rate <= ALPHA + TOLERANCE, (key, rate)


def test_fitting_on_the_calibration_rollouts_breaks_the_guarantee(false_alarms) -> None:  # type: ignore[no-untyped-def]
    assert false_alarms["leak"] > ALPHA + TOLERANCE, false_alarms


def test_the_progress_threshold_sees_a_rise_in_a_quiet_phase() -> None:
    rng = np.random.default_rng(7)
    reference, calibration = rollouts(rng, N), rollouts(rng, N)
    failed = rollouts(rng, 200, rise=4.0)
    detected = {}
    for kind in ("episode", "progress"):
        norm = Normalisation.fit(kind, as_reference(*reference), VIEWS)
        threshold = conformal_threshold(peaks(norm, *calibration, "wrist"), ALPHA)
        detected[kind] = float(np.mean(peaks(norm, *failed, "wrist") > threshold))
    assert detected["episode"] < 0.2 and detected["progress"] > 0.8, detected


def median_peak_joint(norm: Normalisation, reference: tuple, scores: dict, progress) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Peaks of the location-only joint score: each view's normalised peak divided by its median
    reference peak, the larger of the two (the rule the issue found fragile)."""
    scale = {
        v: np.median(np.nanmax(norm.normalised(v, reference[0][v], reference[1]), 1)) for v in VIEWS
    }
    return np.max(
        [np.nanmax(norm.normalised(v, scores[v], progress), 1) / scale[v] for v in VIEWS], 0
    )


def test_both_views_stay_close_to_the_better_view() -> None:
    """The fixed view's heavy tail must not set the joint threshold: failures only the wrist
    sees, over 40 draws. The location-only rule loses most of them; the tail transform keeps
    most."""
    gaps: dict[str, list[float]] = {"tail transform": [], "median peak": []}
    for seed in range(40):
        rng = np.random.default_rng(seed)
        reference, calibration = rollouts(rng, N), rollouts(rng, N)
        failed = rollouts(rng, 100, rise=4.0)
        norm = Normalisation.fit("progress", as_reference(*reference), VIEWS)
        rate = {}
        for rule in ("wrist", "both", "median peak"):
            cal, fail = (
                (median_peak_joint(norm, reference, *x) for x in (calibration, failed))
                if rule == "median peak"
                else (peaks(norm, *x, rule) for x in (calibration, failed))
            )
            rate[rule] = float(np.mean(fail > conformal_threshold(cal, ALPHA)))
        gaps["tail transform"].append(rate["wrist"] - rate["both"])
        gaps["median peak"].append(rate["wrist"] - rate["median peak"])
    mean = {rule: float(np.mean(g)) for rule, g in gaps.items()}
    assert mean["tail transform"] < 0.2 and mean["median peak"] > 0.5, mean


def test_a_progress_scale_interpolates_and_fills_empty_bins() -> None:
    scale = ProgressScale.fit([np.array([1.0, 1.0, 3.0, 3.0])], [np.array([0.0, 0.05, 0.9, 0.95])])
    assert scale(np.array([0.0]))[0] == pytest.approx(1.0)
    assert scale(np.array([1.0]))[0] == pytest.approx(3.0)
    assert 1.0 < scale(np.array([0.5]))[0] < 3.0  # bins 1-8 empty: filled, then interpolated
    steps = np.random.default_rng(0).exponential(2.0, size=20_000)
    transform = ViewTransform.fit(steps)
    assert transform.shape == pytest.approx(0.0, abs=0.1)  # an exponential tail
    surprise = transform(np.array([0.0, 2.0 * np.log(20), 2.0 * np.log(1000)]))
    np.testing.assert_allclose(surprise, [0.0, np.log(20), np.log(1000)], rtol=0.05, atol=0.01)
    assert np.all(np.diff(transform(np.linspace(0, 50, 500))) >= 0)  # monotone, body to tail


@pytest.mark.parametrize("surprise", [0.3, 1.5, np.log(20), 4.0, 9.0])
def test_a_transforms_limit_lets_every_score_above_it_exceed_the_surprise(surprise: float) -> None:
    """`ViewTransform.limit`: in the tail its exact inverse, in the body the next body quantile,
    so no score above the limit falls at or below the surprise (an alarm above the limit is an
    alarm of the surprise)."""
    rng = np.random.default_rng(1)
    transform = ViewTransform.fit(np.round(rng.gamma(0.5, 2.0, size=5_000), 1))  # ties in the body
    limit = transform.limit(surprise)
    above = np.linspace(limit, limit + 30.0, 3001)[1:]
    assert np.all(transform(above) > surprise)
    if surprise > -np.log1p(-0.95):  # beyond the body: exact
        assert transform(np.array([limit]))[0] == pytest.approx(surprise)


def test_a_normalisation_round_trips_through_json() -> None:
    scores, progress = rollouts(np.random.default_rng(0), 5)
    norm = Normalisation.fit("progress", as_reference(scores, progress), VIEWS)
    again = Normalisation.from_json(norm.to_json())
    for view in (*VIEWS, "both"):
        np.testing.assert_array_equal(
            norm.apply(scores, progress)[view], again.apply(scores, progress)[view]
        )
    with pytest.raises(ValueError, match="valid: episode, progress"):
        Normalisation.fit("phase", as_reference(scores, progress), VIEWS)


def test_progress_rises_along_a_rollout_and_stalls_while_paused() -> None:
    """Demonstrations: joints and latents that move with time-in-task plus noise. A held-out
    rollout's progress rises; held at one step (a paused arm) it stays where it was."""
    rng = np.random.default_rng(0)

    def episode(length: int) -> np.ndarray:
        t = time_in_task(length)[:, None]
        path = np.concatenate([np.sin(3 * t + np.arange(7)), np.cos(2 * t + np.arange(16))], 1)
        return path + 0.02 * rng.standard_normal(path.shape)

    model = ProgressModel.fit([episode(int(rng.integers(50, 70))) for _ in range(30)])
    progress = model.predict(episode(60))
    assert np.corrcoef(progress, time_in_task(60))[0, 1] > 0.95
    assert progress[0] < 0.1 and progress[-1] > 0.9
    held = episode(60)[[30] * 10]
    paused = model.predict(held)
    assert np.ptp(paused) == 0.0
