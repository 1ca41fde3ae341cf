"""A study rollout: one closed-loop episode, its latents and actions kept at every step and every
scorer's per-step scores computed on the whole rollout afterwards, kept as `.npz` (latents,
actions, per-step scores, outcome, the watchdog's camera check), so that scoring it again with
another scorer or threshold never re-simulates, and an intervention can branch from it
(`lab.closed_loop.branch`)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from intervene.supervisor import FrozenViews
from lab.episode import Driver, Frame, Hook, rollout
from lab.stored import reading
from monitor.normalise import Normalisation
from monitor.progress import ProgressModel, progress_features
from monitor.scoring import SCORERS, MonitorModels, SolverConfig, batch_scores, make_scorer
from monitor.statistics import DEFAULT_STATISTIC, alarm_series
from monitor.tracking import tracking_errors
from scenarios import Scenario
from twin.constants import CAMERA_NAMES, OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE
from twin.encoder import Encoder

FORMAT = 2
"""The stored rollout's format: 2 keeps the latents in float32, the executed actions in float64
and the watchdog's camera check, all a branch needs to replay the episode bit for bit; a
format-1 rollout (float16 latents, float32 actions) is still scored, but not branched from."""


@dataclass
class Rollout:
    """One rollout as the study keeps it: `latents[view]` `(T, 16, 16, 8)`, `actions` `(T, 7)` as
    the arm was sent them, `scores[scorer][view]` `(T,)` raw per camera view (NaN before the
    first full window); `failure_onset` -1 for none; `frozen_views` the step and reason of the
    watchdog's first frozen-camera alarm (`FrozenViews`), or None; `states` `(T, 7)` the measured
    joints and jaw at each step (None in a rollout stored before they were kept). `normalise`
    adds (never saved) each step's `progress` and the scores thresholds are calibrated on, per
    threshold kind: `normalised[kind][scorer][view]`, the view `"both"` included."""

    scenario: str
    seed: int
    success: bool
    failure_onset: int
    latents: dict[str, np.ndarray]
    actions: np.ndarray
    scores: dict[str, dict[str, np.ndarray]]
    progress: np.ndarray | None = None
    normalised: dict[str, dict[str, dict[str, np.ndarray]]] = field(default_factory=dict)
    frozen_views: tuple[int, str] | None = None
    format: int = FORMAT
    states: np.ndarray | None = None

    @property
    def branchable(self) -> bool:
        """Whether an intervention can branch from it bit for bit (format 2)."""
        return self.format >= 2

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {
            f"latents/{v}": z.astype(np.float32 if self.branchable else np.float16)
            for v, z in self.latents.items()
        }
        arrays.update(
            {f"scores/{s}/{v}": x for s, by_view in self.scores.items() for v, x in by_view.items()}
        )
        if self.states is not None:
            arrays["states"] = self.states.astype(np.float32)
        meta = np.array(
            json.dumps(
                {
                    "scenario": self.scenario,
                    "seed": self.seed,
                    "success": self.success,
                    "failure_onset": self.failure_onset,
                    "frozen_views": self.frozen_views,
                    "format": self.format,
                }
            )
        )
        partial = path.with_name(path.name + ".partial")  # an interrupted save leaves no rollout
        with partial.open("wb") as file:
            np.savez_compressed(file, actions=self.actions, meta=meta, **arrays)
        partial.replace(path)

    @staticmethod
    def load(path: Path) -> Rollout:
        with reading(path, "delete it to roll it out again"), np.load(path) as f:
            meta = json.loads(str(f["meta"]))
            latents = {
                k.split("/", 1)[1]: f[k].astype(np.float32)
                for k in f.files
                if k.startswith("latents/")
            }
            scores: dict[str, dict[str, np.ndarray]] = {}
            for k in f.files:
                if k.startswith("scores/"):
                    _, scorer, view = k.split("/")
                    scores.setdefault(scorer, {})[view] = f[k]
            frozen = meta.get("frozen_views")
            return Rollout(
                meta["scenario"],
                meta["seed"],
                meta["success"],
                meta["failure_onset"],
                latents,
                f["actions"],
                scores,
                frozen_views=None if frozen is None else (int(frozen[0]), str(frozen[1])),
                format=int(meta.get("format", 1)),
                states=f["states"] if "states" in f.files else None,
            )

    def tracking_errors(self) -> np.ndarray:
        """`(T, 6)` the arm's tracking error at each step (`monitor.tracking.tracking_errors`)."""
        if self.states is None:
            raise ValueError(
                f"rollout {self.scenario} {self.seed} keeps no measured states (stored before "
                "they were kept): delete it to roll it out again"
            )
        return tracking_errors(self.actions, self.states)

    def track(self, progress: ProgressModel) -> None:
        """`progress` `(T,)`: each step's progress by the monitor's model, from the rollout's
        latents and actions."""
        self.progress = progress.predict(progress_features(self.latents, self.actions))

    def normalise(
        self, progress: ProgressModel, normalisations: dict[str, dict[str, Normalisation]]
    ) -> None:
        """Each step's progress (`track`) and `normalised[kind][scorer]` for
        `normalisations[kind][scorer]` (`monitor.normalise`)."""
        self.track(progress)
        self.normalised = {
            kind: {s: n.apply(self.scores[s], self.progress) for s, n in by_scorer.items()}
            for kind, by_scorer in normalisations.items()
        }

    def view_scores(self, scorer: str, view: str, kind: str = "episode") -> np.ndarray:
        """`(T,)` the scores a `kind` threshold of `scorer` and `view` is calibrated on: raw
        for a camera view under `episode`, else from `normalise`."""
        if kind == "episode" and view in self.scores[scorer]:
            return self.scores[scorer][view]
        if kind not in self.normalised:
            raise ValueError(f"rollout {self.scenario} {self.seed} is not normalised for {kind}")
        return self.normalised[kind][scorer][view]

    def peak(
        self, scorer: str, view: str, kind: str = "episode", statistic: str = DEFAULT_STATISTIC
    ) -> float:
        """The episode maximum of the alarm `statistic` (`monitor.statistics`) of `view_scores`."""
        return float(np.nanmax(alarm_series(statistic, self.view_scores(scorer, view, kind))))

    def steps_to_alarm(
        self, scorer: str, view: str, threshold: float, kind: str = "episode"
    ) -> int | None:
        """Control steps from the failure's onset to the first score above `threshold` at or
        after it; None without an onset (-1) or without such a score."""
        if self.failure_onset < 0:
            return None
        step = first_above(self.view_scores(scorer, view, kind), self.failure_onset, threshold)
        return None if step is None else step - self.failure_onset


def first_above(series: np.ndarray, start: int, threshold: float) -> int | None:
    """The first step at or after `start` whose value of `series` `(T,)` is above `threshold`
    (NaN never is), or None."""
    above = np.flatnonzero(np.nan_to_num(series, nan=-np.inf) > threshold)
    after = above[above >= start]
    return int(after[0]) if len(after) else None


class LatentKeeper(Hook):
    """Keeps each step's frozen latents of both views (the monitor's VAEs on the step's tokens),
    the action the arm is sent, the measured state and the watchdog's camera check
    (`FrozenViews`, as `twin run` makes it): all that scoring the rollout afterwards, or branching
    from it, needs."""

    def __init__(self, models: MonitorModels) -> None:
        self.models = models
        self.latents: dict[str, list[np.ndarray]] = {}
        self.actions: list[np.ndarray] = []
        self.states: list[np.ndarray] = []
        self.frozen = FrozenViews()
        self.frozen_views: tuple[int, str] | None = None

    def reset(self, scenario: Scenario) -> None:
        self.latents = {v: [] for v in CAMERA_NAMES}
        self.actions, self.states = [], []
        self.frozen, self.frozen_views = FrozenViews(), None

    def before(self, scenario: Scenario, frame: Frame) -> None:
        tokens = frame.tokens
        assert tokens is not None, "the monitor needs an encoder"
        for i, v in enumerate(CAMERA_NAMES):
            self.latents[v].append(self.models.latents(v, tokens[i : i + 1])[0].numpy())
        self.actions.append(np.array(frame.action, dtype=np.float64))
        observation = frame.observation
        self.states.append(np.array(observation[OBS_STATE], dtype=np.float32))
        views = [observation[OBS_IMAGE_FIXED], observation[OBS_IMAGE_WRIST]]
        reason = self.frozen.update(views, observation[OBS_STATE][:6])
        if reason is not None and self.frozen_views is None:
            self.frozen_views = (frame.step, reason)


def rollout_scores(
    models: MonitorModels,
    latents: dict[str, np.ndarray],
    actions: np.ndarray,
    scorers: Iterable[str] = SCORERS,
) -> dict[str, dict[str, np.ndarray]]:
    """`{scorer: {view: (T,)}}` of a whole rollout (`latents[view]` `(T, H, W, Z)`, `actions`
    `(T, A)`), scored in batches of windows (`monitor.scoring.batch_scores`, tested equal to the
    `OnlineMonitor`'s step-by-step scores to float rounding); NaN before the first full window."""
    a = torch.from_numpy(np.asarray(actions, dtype=np.float32))
    scores: dict[str, dict[str, np.ndarray]] = {}
    for name in scorers:
        scorer = make_scorer(name, models, SolverConfig())
        scores[name] = {
            v: batch_scores(scorer, v, torch.from_numpy(np.asarray(latents[v])).float(), a).numpy()
            for v in CAMERA_NAMES
        }
    return scores


def study_rollout(
    scenario: Scenario, seed: int, driver: Driver, encoder: Encoder, models: MonitorModels
) -> Rollout:
    """The driver in closed loop (`lab.episode.rollout`) keeping each step's latents and action,
    then every scorer on the whole rollout at once: a study rollout raises no alarm, so nothing
    needs its scores while it runs."""
    keeper = LatentKeeper(models)
    outcome = rollout(scenario, seed, driver, encoder=encoder, hooks=[keeper])
    latents = {v: np.stack(x) for v, x in keeper.latents.items()}
    actions = np.stack(keeper.actions)
    return Rollout(
        str(scenario.name),
        seed,
        bool(outcome.flags["success"]),
        -1 if outcome.failure_onset is None else outcome.failure_onset,
        latents,
        actions,
        rollout_scores(models, latents, actions),
        frozen_views=keeper.frozen_views,
        states=np.stack(keeper.states),
    )
