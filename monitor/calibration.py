"""Split-conformal thresholds from the peak scores of successful calibration rollouts."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def calibration_episodes_needed(alpha: float) -> int:
    """The smallest N of calibration episodes for which alpha lies in [1/(N+1), 1)."""
    return math.ceil(1.0 / alpha - 1.0 - 1e-12)


def conformal_threshold(peak_scores: Sequence[float] | np.ndarray, alpha: float) -> float:
    """The ceil((N+1)(1-alpha))-th smallest of the N episode-peak scores.

    Under exchangeability a new successful episode's peak exceeds it with probability at most
    alpha. alpha must lie in [1/(N+1), 1): otherwise a `ValueError` names the smallest N that
    allows it.
    """
    scores = np.sort(np.asarray(peak_scores, dtype=float).ravel())
    n = len(scores)
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    if n == 0 or alpha < 1.0 / (n + 1):
        needed = calibration_episodes_needed(alpha)
        raise ValueError(
            f"alpha = {alpha} needs at least N = {needed} calibration episodes (have {n}); "
            f"alpha must be in [1/(N+1), 1)"
        )
    if not np.all(np.isfinite(scores)):
        raise ValueError("calibration scores must be finite")
    rank = math.ceil((n + 1) * (1.0 - alpha) - 1e-9)  # guard against float round-up
    return float(scores[rank - 1])


JOINT_VIEW = "both"
"""Both views as one score (`monitor.normalise.Normalisation`), calibrated as a view of its own."""
