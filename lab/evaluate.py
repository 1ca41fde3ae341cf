"""`twin eval policy`: closed-loop rollouts of who drives (the DINOv2-ACT policy, several trainings
averaged, the scripted expert or a lerobot policy: `lab.driving`) on held-out nominal seeds, and
paired comparisons of two evaluations on the same seeds."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lab.defaults import EVAL_SEEDS, EVAL_VIDEOS
from lab.driving import load_driving
from lab.episode import FrameKeeper, rollout
from lab.pool import map_items
from scenarios import Scenario
from twin.constants import CAMERA_NAMES
from twin.encoder import Encoder
from twin.video import side_by_side, write_mp4


@dataclass(frozen=True)
class EvalSpec:
    """What an evaluation process needs (plain, picklable data): who drives
    (`lab.driving.DRIVERS`), the policy folders (none: the task's default; several DINOv2-ACT
    folders act as one `PolicyEnsemble`), the encoder spec and how the DINOv2-ACT policy's chunks
    become actions (see `LoadedPolicy.set_execution`)."""

    task: str
    policy_dirs: tuple[Path, ...]
    encoder: tuple[str, Path | None, str]
    execution: tuple[float | None, int] | None = None
    policy: str = "act"


class Evaluator:
    """Who drives on the task's nominal scenario; `episode(seed)` rolls one out."""

    def __init__(self, spec: EvalSpec, encoder: Encoder | None = None) -> None:
        self.encoder = encoder or Encoder.from_spec(spec.encoder)
        self.driving = load_driving(spec.policy, spec.task, self.encoder, spec.policy_dirs)
        self.loaded = self.driving.policy if spec.policy == "act" else None
        if spec.execution is not None:
            if self.loaded is None:
                raise ValueError("--ensemble and --action-steps set the DINOv2-ACT policy's chunks")
            self.loaded.set_execution(*spec.execution)
        self.scenario = Scenario(f"{spec.task}/nominal")

    def episode(self, seed: int, video: bool) -> tuple[dict[str, bool], list[np.ndarray] | None]:
        """The outcome flags of seed `seed` and, with `video`, its side-by-side frames."""
        keeper = FrameKeeper()
        encoder = self.encoder if self.driving.encoded else None
        outcome = rollout(self.scenario, seed, self.driving.driver, encoder=encoder, hooks=[keeper])
        frames = None
        if video:
            frames = [
                side_by_side(obs[f"observation.images.{v}"] for v in CAMERA_NAMES)
                for obs, _ in keeper.frames
            ]
        return outcome.flags, frames


def _episode_in_worker(
    evaluator: Evaluator, item: tuple[int, bool]
) -> tuple[dict[str, bool], list[np.ndarray] | None]:
    return evaluator.episode(*item)


def eval_policy_run(
    spec: EvalSpec,
    episodes: int,
    seed: int,
    out: Path,
    encoder: Encoder,
    videos: int = EVAL_VIDEOS,
    workers: int = 1,
) -> dict:
    """Closed-loop rollouts on nominal seeds `EVAL_SEEDS + seed + k` in `workers` processes (one
    torch thread each, so the outcome does not depend on `workers`); writes `metrics.json` and
    `episode_<k>.mp4` for the first `videos` episodes into `out`."""
    here = Evaluator(spec, encoder)  # refuses a mismatched checkpoint before any process starts
    items = [(EVAL_SEEDS + seed + k, k < videos) for k in range(episodes)]
    out.mkdir(parents=True, exist_ok=True)
    results = []
    start = time.time()
    outcomes = map_items(_episode_in_worker, items, here, workers, Evaluator, (spec,))
    try:
        bar = tqdm(outcomes, total=episodes, desc=f"evaluating on {spec.task}", unit="episode")
        for k, ((episode_seed, _), (flags, frames)) in enumerate(zip(items, bar, strict=True)):
            results.append({"seed": episode_seed, **flags})
            if frames is not None:
                write_mp4(out / f"episode_{k}.mp4", frames, fps=10)
    finally:
        outcomes.close()
        here.scenario.close()
    success = sum(r["success"] for r in results)
    members = [member.meta for member in here.loaded.members] if here.loaded else []
    config = here.loaded.config if here.loaded else None
    metrics = {
        "task": spec.task,
        "policy": spec.policy,
        "policy_dirs": [str(folder) for folder in here.driving.folders],
        "driver": here.driving.key,
        "encoder": encoder.identity,
        "encoder_pretrained": encoder.pretrained,
        "episodes": episodes,
        "success": success,
        "success_rate": success / max(episodes, 1),
        "seeds": [r["seed"] for r in results],
        "per_episode": results,
        "demonstrations": [meta.get("episodes") for meta in members],
        "training_seconds": [meta.get("training_seconds") for meta in members],
        "temporal_ensemble_coeff": config.temporal_ensemble_coeff if config else None,
        "n_action_steps": config.n_action_steps if config else None,
        "eval_seconds": round(time.time() - start, 1),
        "workers": workers,
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics


@dataclass(frozen=True)
class PairedSuccess:
    """Two policies' outcomes on the same seeds: how many each succeeded on, on how many only
    `b` succeeded (`gained`) or only `a` (`lost`), and the exact two-sided sign test's p-value
    on those discordant seeds (1.0 when there are none)."""

    seeds: int
    a: int
    b: int
    gained: int
    lost: int
    p_value: float


def paired_success(a: list[dict], b: list[dict]) -> PairedSuccess:
    """Compare two evaluations' `per_episode` lists (dicts with `seed` and `success`), which
    must cover the same seeds."""
    from scipy.stats import binomtest

    first = {int(r["seed"]): bool(r["success"]) for r in a}
    second = {int(r["seed"]): bool(r["success"]) for r in b}
    if first.keys() != second.keys():
        only = sorted(first.keys() ^ second.keys())
        raise ValueError(
            f"the two evaluations cover different seeds ({len(first)} and {len(second)}; "
            f"{len(only)} in one only, e.g. {only[:5]}): evaluate both with the same --seed "
            "and --episodes"
        )
    gained = sum(second[s] and not first[s] for s in first)
    lost = sum(first[s] and not second[s] for s in first)
    p = binomtest(gained, gained + lost, 0.5).pvalue if gained + lost else 1.0
    return PairedSuccess(
        len(first), sum(first.values()), sum(second.values()), gained, lost, float(p)
    )
