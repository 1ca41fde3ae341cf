"""What a threshold is calibrated on: each view's raw scores normalised by a nominal scale that
depends on progress (`kind="progress"`) or not (`"episode"`, the paper's), and both views joined
into one score under one threshold.

Everything here is fitted on *reference* successes: rollouts disjoint from the ones a conformal
threshold is calibrated on and from the ones it is tested on. The normalised score is then a
fixed function of each rollout, so the episode peaks of calibration and test successes stay
exchangeable and the threshold's false-alarm guarantee (at most alpha) holds, for each view and
for both together. Fitting it on the calibration rollouts themselves breaks that (tested).

- Progress scale: per view, the `SCALE_QUANTILE` of the reference steps' scores in each of
  `PROGRESS_BINS` bins of progress (`monitor.progress`), interpolated between bin centres; a
  phase that is quiet in every nominal rollout gets a small scale, a noisy one a large one.
- Joint score of both views: per view the surprise `-log S(r)` of each step's (normalised) score
  under the reference steps' scores (`ViewTransform`: their survival function, with a fitted
  Pareto tail beyond the data), then the largest over views. The views meet in tail
  probabilities, so a heavy-tailed view cannot set the joint threshold alone; per step, not per
  peak, so the fit has a thousand samples, not nineteen.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from monitor.calibration import JOINT_VIEW

THRESHOLD_KINDS = ("episode", "progress")
"""`episode`: one threshold per view on the raw score (the paper's); `progress`: on the score
divided by its progress-dependent nominal scale."""
PROGRESS_BINS = 10
SCALE_QUANTILE = 0.9
TAIL_QUANTILE = 0.95
BODY_POINTS = 64
MAX_SHAPE = 0.5


@dataclass(frozen=True)
class ProgressScale:
    """A view's nominal scale over progress: `values[b]` at the centre of bin b of [0, 1]."""

    values: tuple[float, ...]

    def __call__(self, progress: np.ndarray) -> np.ndarray:
        bins = len(self.values)
        centres = (np.arange(bins) + 0.5) / bins
        return np.interp(np.asarray(progress, dtype=float), centres, self.values)

    @staticmethod
    def fit(
        scores: Sequence[np.ndarray],
        progress: Sequence[np.ndarray],
        bins: int = PROGRESS_BINS,
        quantile: float = SCALE_QUANTILE,
    ) -> ProgressScale:
        """From reference rollouts' per-step scores `(T_i,)` and progress `(T_i,)` (NaN scores
        skipped); an empty bin takes its nearest filled bin's value."""
        s = np.concatenate([np.asarray(x, dtype=float) for x in scores])
        p = np.concatenate([np.asarray(x, dtype=float) for x in progress])
        keep = np.isfinite(s)
        s, p = s[keep], p[keep]
        if len(s) == 0:
            raise ValueError("no finite reference scores to fit a progress scale on")
        index = np.clip((p * bins).astype(int), 0, bins - 1)
        order = np.lexsort((s, index))  # by bin, then by score: each bin's scores sorted
        counts = np.bincount(index, minlength=bins)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        position = starts + quantile * np.maximum(counts - 1, 0)  # numpy's linear quantile
        low = np.floor(position).astype(int)
        high = np.minimum(low + 1, starts + np.maximum(counts - 1, 0))
        ranked = s[order]
        weight = position - low
        values = np.where(
            counts > 0,
            ranked[np.minimum(low, len(s) - 1)] * (1 - weight)
            + ranked[np.minimum(high, len(s) - 1)] * weight,
            np.nan,
        )
        filled = np.flatnonzero(np.isfinite(values))
        nearest = filled[np.abs(np.arange(bins)[:, None] - filled[None, :]).argmin(axis=1)]
        values = np.maximum(values[nearest], np.finfo(float).tiny)
        return ProgressScale(tuple(float(v) for v in values))


@dataclass(frozen=True)
class ViewTransform:
    """A view's score as its surprise under the reference steps' scores: `-log S(r)`, with `S`
    the survival function of the reference steps (the fraction at or above r), interpolated
    between `BODY_POINTS` quantiles up to the `TAIL_QUANTILE` and beyond it a generalised Pareto
    tail fitted to the excesses (method of moments, shape clipped to [0, `MAX_SHAPE`]: a bounded
    tail would give a score past its end an infinite surprise). Views then meet in the same
    units, tail probabilities, however heavy each view's tail is."""

    body: tuple[float, ...]
    """Scores at the quantiles `linspace(0, TAIL_QUANTILE, BODY_POINTS)`."""
    scale: float
    shape: float

    def __call__(self, scores: np.ndarray) -> np.ndarray:
        r = np.asarray(scores, dtype=float)
        levels = np.linspace(0.0, TAIL_QUANTILE, len(self.body))
        inside = -np.log1p(-np.interp(r, self.body, levels))
        excess = np.maximum(r - self.body[-1], 0.0) / self.scale
        tail = excess if self.shape < 1e-9 else np.log1p(self.shape * excess) / self.shape
        return np.where(r > self.body[-1], -np.log1p(-TAIL_QUANTILE) + tail, inside)

    def limit(self, surprise: float) -> float:
        """The score above which every score's surprise exceeds `surprise`: its exact inverse in
        the tail, in the body the next of the `body` quantiles (a limit above the inverse only
        removes alarms)."""
        start = -np.log1p(-TAIL_QUANTILE)
        if surprise <= start:
            levels = np.linspace(0.0, TAIL_QUANTILE, len(self.body))
            level = -np.expm1(-max(surprise, 0.0))
            return self.body[min(int(np.searchsorted(levels, level, "right")), len(self.body) - 1)]
        tail = surprise - start
        excess = tail if self.shape < 1e-9 else np.expm1(self.shape * tail) / self.shape
        return float(self.body[-1] + self.scale * excess)

    @staticmethod
    def fit(steps: np.ndarray) -> ViewTransform:
        """From the reference rollouts' finite step scores `(n,)`."""
        r = np.sort(np.asarray(steps, dtype=float))
        body = np.quantile(r, np.linspace(0.0, TAIL_QUANTILE, BODY_POINTS))
        excess = r[r > body[-1]] - body[-1]
        mean = float(excess.mean()) if len(excess) else 1.0
        var = float(excess.var(ddof=1)) if len(excess) > 1 else mean**2
        ratio = mean**2 / max(var, 1e-300)
        shape = float(np.clip(0.5 * (1.0 - ratio), 0.0, MAX_SHAPE))
        scale = max(mean * (1.0 - shape), 1e-12)  # the mean excess of a GPD is scale/(1-shape)
        return ViewTransform(tuple(float(b) for b in np.maximum.accumulate(body)), scale, shape)


@dataclass
class Normalisation:
    """For one scorer: how its raw per-view scores become the scores its thresholds are
    calibrated on (`apply`), fitted on reference successes (`fit`)."""

    kind: str
    joint: dict[str, ViewTransform]
    scales: dict[str, ProgressScale] = field(default_factory=dict)
    """Per view, with `kind="progress"` only."""

    @property
    def views(self) -> tuple[str, ...]:
        return tuple(self.joint)

    def normalised(self, view: str, scores: np.ndarray, progress: np.ndarray | None) -> np.ndarray:
        """One view's scores `(T,)` divided by their progress scale (`kind="progress"`)."""
        if self.kind == "episode":
            return np.asarray(scores, dtype=float)
        if progress is None:
            raise ValueError("a progress threshold needs the steps' progress")
        return np.asarray(scores, dtype=float) / self.scales[view](progress)

    def apply(
        self, scores: Mapping[str, np.ndarray], progress: np.ndarray | None
    ) -> dict[str, np.ndarray]:
        """`{view: (T,)}` for each camera view and `"both"` (NaN where a view has none yet), from
        raw `scores[view]` `(T,)` and the steps' `progress` `(T,)` (unused by `episode`)."""
        out = {v: self.normalised(v, scores[v], progress) for v in self.views}
        joined = np.stack([self.joint[v](out[v]) for v in self.views])
        out[JOINT_VIEW] = np.where(np.any(np.isnan(joined), axis=0), np.nan, joined.max(axis=0))
        return out

    def raw_limit(self, view: str, threshold: float, progress: np.ndarray) -> np.ndarray:
        """`(T,)` the threshold of a camera view in raw score units at each step's progress."""
        if self.kind == "episode":
            return np.full(len(progress), threshold)
        return threshold * self.scales[view](progress)

    @staticmethod
    def fit(
        kind: str,
        reference: Sequence[tuple[Mapping[str, np.ndarray], np.ndarray | None]],
        views: Sequence[str],
    ) -> Normalisation:
        """From reference successes, each `({view: raw scores (T,)}, progress (T,))`."""
        if kind not in THRESHOLD_KINDS:
            raise ValueError(f"unknown threshold {kind!r}; valid: {', '.join(THRESHOLD_KINDS)}")
        if not reference:
            raise ValueError("normalising scores needs at least one reference rollout")
        scales = {}
        if kind == "progress":
            progress = [p for _, p in reference if p is not None]
            if len(progress) < len(reference):
                raise ValueError("a progress threshold needs the reference rollouts' progress")
            scales = {v: ProgressScale.fit([s[v] for s, _ in reference], progress) for v in views}
        episode = Normalisation(kind, {}, scales)
        steps = {
            v: np.concatenate([episode.normalised(v, s[v], p) for s, p in reference]) for v in views
        }
        joint = {v: ViewTransform.fit(x[np.isfinite(x)]) for v, x in steps.items()}
        return Normalisation(kind, joint, scales)

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "joint": {v: asdict(t) for v, t in self.joint.items()},
            "scales": {v: list(s.values) for v, s in self.scales.items()},
        }

    @staticmethod
    def from_json(record: Mapping[str, Any]) -> Normalisation:
        return Normalisation(
            record["kind"],
            {
                v: ViewTransform(tuple(t["body"]), t["scale"], t["shape"])
                for v, t in record["joint"].items()
            },
            {v: ProgressScale(tuple(s)) for v, s in record["scales"].items()},
        )
