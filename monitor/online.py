"""The streaming monitor: one step's latents and action at a time, per-view scores and alarms.

The offline study and the online runner both use this object, so their scores are the same.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch

from monitor.calibration import JOINT_VIEW
from monitor.normalise import Normalisation
from monitor.progress import ProgressModel, progress_features
from monitor.scoring import MonitorModels, Scorer, SolverConfig, Window, make_scorer
from monitor.statistics import DEFAULT_STATISTIC, Accumulator, accumulator


@dataclass
class MonitorStep:
    """What the monitor says after step `step`: `scores[scorer][view]` (None until a full window
    exists; raw for a camera view, the joint score for `"both"`), `limits[scorer][view]` (the
    threshold at this step in the same units: it follows `progress` under a progress threshold)
    and `alarms[scorer][view]` (score above its limit)."""

    step: int
    progress: float | None = None
    scores: dict[str, dict[str, float | None]] = field(default_factory=dict)
    limits: dict[str, dict[str, float]] = field(default_factory=dict)
    alarms: dict[str, dict[str, bool]] = field(default_factory=dict)


class OnlineMonitor:
    """Keeps the last L + K latents per view and the last K actions.

    `update(latents, action)` takes the latents `{view: (H, W, Z)}` of the observation at step t
    and the action commanded at step t; the window scored at step t is (history ending at t - K,
    actions t-K .. t-1, endpoint z_t), so the first score comes at step L + K - 1.
    `thresholds[scorer][view]` turns scores into alarms (no threshold, no alarm), in the units
    of `normalisations[scorer]` (`monitor.normalise`: fitted on reference successes) when it is
    given, which also adds the joint score under the view `"both"`; a progress normalisation
    needs `progress` (`monitor.progress.ProgressModel`), which estimates each step's progress.
    The thresholds hold for the episode's `statistic` (`monitor.statistics`: the score itself
    by default, the paper's rule).
    """

    def __init__(
        self,
        models: MonitorModels,
        scorers: list[str],
        thresholds: dict[str, dict[str, float]] | None = None,
        solver: SolverConfig | None = None,
        normalisations: dict[str, Normalisation] | None = None,
        progress: ProgressModel | None = None,
        statistic: str = DEFAULT_STATISTIC,
    ) -> None:
        self.models = models.eval()
        self.scorers: dict[str, Scorer] = {
            name: make_scorer(name, models, solver) for name in scorers
        }
        self.thresholds = thresholds or {}
        self.normalisations = normalisations or {}
        self.progress = progress
        self.statistic = statistic
        accumulator(statistic)  # an unknown name is refused here, not at the first score
        if progress is None and any(n.kind == "progress" for n in self.normalisations.values()):
            raise ValueError("a progress threshold needs a progress model")
        self.window = models.history + models.horizon
        self.reset()

    def reset(self) -> None:
        self.step = -1
        self._latents: dict[str, deque[torch.Tensor]] = {
            view: deque(maxlen=self.window) for view in self.models.views
        }
        self._actions: deque[np.ndarray] = deque(maxlen=self.models.horizon + 1)
        self._states: dict[tuple[str, str], Accumulator] = {}

    def update(self, latents: dict[str, torch.Tensor], action: np.ndarray) -> MonitorStep:
        self.step += 1
        for view in self.models.views:
            self._latents[view].append(torch.as_tensor(latents[view]).float())
        self._actions.append(np.asarray(action, dtype=np.float32))
        latest = {v: q[-1].numpy() for v, q in self._latents.items()}
        progress = self.estimate_progress(latest, action)
        ready = self.step >= self.window - 1
        raw = {
            name: {
                v: float(scorer.score(v, self._window(v))[0]) if ready else None
                for v in self.models.views
            }
            for name, scorer in self.scorers.items()
        }
        return self.judge(self.step, raw, progress)

    def estimate_progress(self, latents: dict[str, np.ndarray], action: np.ndarray) -> float | None:
        """This step's progress from its latents `{view: (H, W, Z)}` and action (None without a
        progress model)."""
        if self.progress is None:
            return None
        latest = {v: np.asarray(z)[None] for v, z in latents.items()}
        features = progress_features(latest, np.asarray(action, dtype=np.float32)[None])
        return float(self.progress.predict(features)[0])

    def judge(
        self, step: int, raw: dict[str, dict[str, float | None]], progress: float | None
    ) -> MonitorStep:
        """The verdict on step `step` from each scorer's raw per-view scores `raw[scorer][view]`
        (None before a full window) and the step's progress: the joint score, each threshold as
        the score that crosses it at this step, in the scores' units (under the `statistic`'s
        rule: `monitor.statistics`), and the alarms (`update`, and a branch from stored scores).
        Steps must be judged in order, every one from the episode's first."""
        result = MonitorStep(step, progress)
        at = np.array([np.nan if progress is None else progress])
        for name in self.scorers:
            scores = dict(raw[name])
            calibrated: dict[str, float | None] = dict(scores)  # in the thresholds' units
            norm = self.normalisations.get(name)
            if norm is not None:
                calibrated[JOINT_VIEW] = None
                if all(scores[v] is not None for v in self.models.views):
                    values = {v: np.array([scores[v]]) for v in self.models.views}
                    applied = norm.apply(values, at)
                    calibrated = {v: float(x[0]) for v, x in applied.items()}
                scores[JOINT_VIEW] = calibrated[JOINT_VIEW]
            limits: dict[str, float] = {}
            for view, threshold in self.thresholds.get(name, {}).items():
                state = self._states.setdefault((name, view), accumulator(self.statistic))
                crossing = state.limit(threshold)
                if norm is not None and view in self.models.views:
                    crossing = float(norm.raw_limit(view, crossing, at)[0])
                limits[view] = crossing
                value = calibrated.get(view)
                state.push(float("nan") if value is None else value)
            result.scores[name], result.limits[name], result.alarms[name] = scores, limits, {}
            for view, value in scores.items():
                limit = limits.get(view)
                result.alarms[name][view] = (
                    value is not None and limit is not None and value > limit
                )
        return result

    def _window(self, view: str) -> Window:
        frames = list(self._latents[view])
        history = torch.stack(frames[: self.models.history])[None]
        actions = torch.from_numpy(np.stack(list(self._actions)[:-1]))[None]
        return Window(history, actions, frames[-1][None])
