"""The streaming monitor: one step's latents and action at a time, per-view scores and alarms.

The offline study and the online runner both use this object, so their scores are the same.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch

from monitor.calibration import JOINT_VIEW, joint_scores
from monitor.scoring import MonitorModels, Scorer, SolverConfig, Window, make_scorer


@dataclass
class MonitorStep:
    """What the monitor says after step `step`: `scores[scorer][view]` (None until a full window
    exists) and `alarms[scorer][view]` (score above its threshold)."""

    step: int
    scores: dict[str, dict[str, float | None]] = field(default_factory=dict)
    alarms: dict[str, dict[str, bool]] = field(default_factory=dict)


class OnlineMonitor:
    """Keeps the last L + K latents per view and the last K actions.

    `update(latents, action)` takes the latents `{view: (H, W, Z)}` of the observation at step t
    and the action commanded at step t; the window scored at step t is (history ending at t - K,
    actions t-K .. t-1, endpoint z_t), so the first score comes at step L + K - 1.
    `thresholds[scorer][view]` turns scores into alarms (no threshold, no alarm). With
    `scales[scorer]` (`{view: scale}`, `lab.studies.calibration.score_scales`) the step also gets
    the scorer's joint score under the view `"both"` (`monitor.calibration.joint_scores`).
    """

    def __init__(
        self,
        models: MonitorModels,
        scorers: list[str],
        thresholds: dict[str, dict[str, float]] | None = None,
        solver: SolverConfig | None = None,
        scales: dict[str, dict[str, float]] | None = None,
    ) -> None:
        self.models = models.eval()
        self.scorers: dict[str, Scorer] = {
            name: make_scorer(name, models, solver) for name in scorers
        }
        self.thresholds = thresholds or {}
        self.scales = scales or {}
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
        result = MonitorStep(self.step)
        ready = self.step >= self.window - 1
        for name, scorer in self.scorers.items():
            scores: dict[str, float | None] = dict.fromkeys(self.models.views)
            if ready:
                views = {v: float(scorer.score(v, self._window(v))[0]) for v in self.models.views}
                scores.update(views)
            if name in self.scales:
                scale = self.scales[name]
                scores[JOINT_VIEW] = float(joint_scores(views, scale)) if ready else None
            result.scores[name], result.alarms[name] = scores, {}
            for view, value in scores.items():
                limit = self.thresholds.get(name, {}).get(view)
                result.alarms[name][view] = (
                    value is not None and limit is not None and value > limit
                )
        return result

    def _window(self, view: str) -> Window:
        frames = list(self._latents[view])
        history = torch.stack(frames[: self.models.history])[None]
        actions = torch.from_numpy(np.stack(list(self._actions)[:-1]))[None]
        return Window(history, actions, frames[-1][None])
