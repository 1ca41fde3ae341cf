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
    """

    def __init__(
        self,
        models: MonitorModels,
        scorers: list[str],
        thresholds: dict[str, dict[str, float]] | None = None,
        solver: SolverConfig | None = None,
        normalisations: dict[str, Normalisation] | None = None,
        progress: ProgressModel | None = None,
    ) -> None:
        self.models = models.eval()
        self.scorers: dict[str, Scorer] = {
            name: make_scorer(name, models, solver) for name in scorers
        }
        self.thresholds = thresholds or {}
        self.normalisations = normalisations or {}
        self.progress = progress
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
        (None before a full window) and the step's progress: the joint score, the thresholds in
        the scores' units and the alarms (`update`, and a branch from stored scores)."""
        result = MonitorStep(step, progress)
        for name in self.scorers:
            scores = dict(raw[name])
            limits = dict(self.thresholds.get(name, {}))
            norm = self.normalisations.get(name)
            if norm is not None:
                at = np.array([np.nan if progress is None else progress])
                if all(scores[v] is not None for v in self.models.views):
                    values = {v: np.array([scores[v]]) for v in self.models.views}
                    scores[JOINT_VIEW] = float(norm.apply(values, at)[JOINT_VIEW][0])
                else:
                    scores[JOINT_VIEW] = None
                for view in self.models.views:
                    if view in limits:
                        limits[view] = float(norm.raw_limit(view, limits[view], at)[0])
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
