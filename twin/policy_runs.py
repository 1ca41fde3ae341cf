"""`twin train policy` and `twin eval policy`: demonstrations -> feature cache -> DINOv2-ACT ->
closed-loop rollouts on held-out seeds.

Default folders: demonstrations in `data/demos/<task>_nominal` (the policy's in
`data/demos/<task>_nominal_dart<mm>mm` for a task with executed-action noise,
`POLICY_ACTION_NOISE`), checkpoints in `artifacts/policy/<task>/<encoder identity>`, evaluations in
`runs/eval/<task>/<time>`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from policy.dino_act import (
    ENSEMBLE_META,
    TWIN_META,
    LoadedPolicy,
    PolicyEnsemble,
    PolicySize,
    load_policies,
    load_policy,
    save_ensemble,
    save_policy,
)
from policy.train import Demonstrations, TrainConfig, run_training
from scenarios import Scenario
from twin.constants import CAMERA_NAMES, OBS_IMAGE_FIXED, OBS_IMAGE_WRIST
from twin.encoder import Encoder
from twin.features import encode_dataset, slug
from twin.parallel import default_workers, ordered_map, spawn_pool
from twin.recording import (
    SIDECAR,
    Episode,
    record,
    recorded_action_noise,
    recording_meta,
    rollout,
)
from twin.video import side_by_side, write_mp4

EVAL_SEED_OFFSET = 100_000
"""Evaluation seeds start here, far from the demonstration seeds (which start at 0)."""


STATE_NOISE: dict[str, float] = {"needle_pickup": 0.5, "ring_over_post": 0.1}
"""Each task's default `TrainConfig.state_noise`, the best measured on the same 40 held-out
seeds (README, "Why the state is noised"): needle pickup 16/40 and 15/40 with 0.5 (two training
seeds), 7/40 without; ring over post 19/40, 15/40 and 15/40 with 0.1 (three training seeds),
12/40 without, 10/40 with 0.5. A task not listed trains without noise, as lerobot's ACT does."""


POLICY_MEMBERS: dict[str, int] = {"ring_over_post": 2}
"""Each task's default number of trainings (seeds `--seed`, `--seed` + 1, ...) that its policy
averages (`PolicyEnsemble`), on the same 40 held-out seeds (README, "Why the ring's policy is two
trainings"): on the ring three 0.1-noise trainings alone 19/40, 15/40 and 15/40, two of them
averaged 28/40 (seeds 0 and 1) and 21/40 (1 and 2), all three 26/40; on the needle two 0.5-noise
trainings 16/40 and 15/40, averaged 15/40, so a task not listed trains one policy."""


POLICY_ACTION_NOISE: dict[str, float] = {"ring_over_post": 0.0015}
"""Each task's default executed-action noise (metres, `scenarios.action_noise`) of the policy's
demonstrations (DART; the monitor keeps clean ones), on the same 40 held-out seeds (README, "DART
demonstrations"): on the ring 1.5 mm gave 34/40 from one training against 19/40 for the same
training on clean demonstrations; on the needle 2 mm gave 8/40 against 16/40, so a task not
listed trains on clean demonstrations."""


def policy_members(task: str, members: int | None = None) -> int:
    """`members`, or the task's default (`POLICY_MEMBERS`) where it is None."""
    return POLICY_MEMBERS.get(task, 1) if members is None else members


def with_task_defaults(task: str, config: TrainConfig) -> TrainConfig:
    """`config` with the task's default state noise where it leaves it unset (None)."""
    if config.state_noise is not None:
        return config
    return replace(config, state_noise=STATE_NOISE.get(task, 0.0))


def default_demos(task: str) -> Path:
    """The task's clean nominal demonstrations (the monitor's, and the policy's without noise)."""
    return Path("data") / "demos" / f"{task}_nominal"


def policy_action_noise(task: str) -> float:
    """The executed-action noise (metres) of the task's policy demonstrations."""
    return POLICY_ACTION_NOISE.get(task, 0.0)


def default_policy_demos(task: str) -> Path:
    """The policy's default demonstrations: `default_demos`, or for a task with action noise
    (`POLICY_ACTION_NOISE`) a folder of its own named after the noise."""
    noise = policy_action_noise(task)
    if noise == 0.0:
        return default_demos(task)
    return default_demos(task).with_name(f"{task}_nominal_dart{noise * 1000:g}mm")


def default_checkpoint(task: str, identity: str) -> Path:
    return Path("artifacts") / "policy" / task / slug(identity)


def open_dataset(root: Path):  # type: ignore[no-untyped-def]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    meta = recording_meta(root)
    return LeRobotDataset(meta["repo_id"], root=root)


def ensure_demos(task: str, root: Path, episodes: int, action_noise: float = 0.0) -> int:
    """Record nominal expert demonstrations into `root` until it holds `episodes`, with
    executed-action noise `action_noise` (metres; a folder holds one noise only)."""
    have = len(recording_meta(root)["seeds"]) if (root / SIDECAR).exists() else 0
    if have < episodes:
        workers = default_workers()
        noise = f" with {action_noise * 1000:g} mm executed-action noise" if action_noise else ""
        print(
            f"recording {episodes - have} demonstrations of {task}{noise} into {root} (~10 s "
            f"each on one core; {workers} processes) ...",
            flush=True,
        )
        record(f"{task}/nominal", root, episodes - have, workers=workers, action_noise=action_noise)
    return max(have, episodes)


def demo_actions(dataset) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """Actions `(N, 7)` float32 and episode indices `(N,)` of a recorded dataset."""
    columns = dataset.hf_dataset.select_columns(["action", "episode_index"]).with_format("numpy")[:]
    return np.asarray(columns["action"], dtype=np.float32), np.asarray(
        columns["episode_index"]
    ).ravel()


def load_demonstrations(root: Path, encoder: Encoder) -> Demonstrations:
    """Features (from the cache, encoding it first if needed), states, actions, episodes."""
    dataset = open_dataset(root)
    cache = encode_dataset(dataset, encoder)
    table = dataset.hf_dataset.select_columns(["observation.state", "action", "episode_index"])
    columns = table.with_format("numpy")[:]
    return Demonstrations(
        fixed=cache.views["fixed"],
        wrist=cache.views["wrist"],
        states=np.asarray(columns["observation.state"], dtype=np.float64),
        actions=np.asarray(columns["action"], dtype=np.float64),
        episodes=np.asarray(columns["episode_index"]).ravel(),
    )


def train_policy_run(
    task: str,
    *,
    demos: Path | None,
    episodes: int,
    out: Path | None,
    encoder: Encoder,
    size: PolicySize,
    config: TrainConfig,
    members: int | None = None,
    on_step: Callable[[], None] | None = None,
    init: Path | None = None,
) -> Path:
    """The whole `twin train policy` (`on_step()` before every training step); returns the
    policy folder. Missing demonstrations (`demos`, None: `default_policy_demos`) are recorded
    with the task's `POLICY_ACTION_NOISE`. With `members` > 1 (None: the task's
    `POLICY_MEMBERS`) the folder is a `PolicyEnsemble` of that many trainings with seeds
    `config.seed`, `config.seed + 1`, ... in subfolders `seed_<s>`; a member already trained
    with the same settings and data (an interrupted build) is kept. With `init` (one checkpoint
    of `size`, made with `encoder`) its training goes on for `config.steps` more steps instead
    of starting afresh (one member); the new folder's meta names it and counts the steps of
    both in `total_steps`."""
    if init is not None and members not in (None, 1):
        raise ValueError(f"a training continued from {init} is one policy, not {members}")
    members = 1 if init is not None else policy_members(task, members)
    if members < 1:
        raise ValueError(f"members must be at least 1, not {members}")
    initial = None
    if init is not None:
        initial = load_policy(init, encoder.identity)
        if initial.meta.get("size") != asdict(size):
            raise ValueError(
                f"{init} was trained with size {initial.meta.get('size')}, not {asdict(size)}: a "
                "continued training keeps its checkpoint's size"
            )
    out = out or default_checkpoint(task, encoder.identity)
    if init is not None and out.resolve() == Path(init).resolve():
        raise ValueError(
            f"{out} is the checkpoint to go on from; give another --out for the new one"
        )
    demos = demos or default_policy_demos(task)
    count = ensure_demos(task, demos, episodes, policy_action_noise(task))
    data = load_demonstrations(demos, encoder)
    out.mkdir(parents=True, exist_ok=True)
    config = with_task_defaults(task, config)
    meta = {
        "encoder": encoder.identity,
        "encoder_pretrained": encoder.pretrained,
        "task": task,
        "demonstrations": str(demos),
        "episodes": count,
        "frames": int(len(data.states)),
        "size": asdict(size),
    }
    noise = recorded_action_noise(recording_meta(demos))
    if noise > 0.0:
        meta["demonstrations_action_noise"] = noise
    if initial is not None:
        meta["initialised_from"] = {
            "checkpoint": str(init),
            "steps": initial.meta.get("total_steps", initial.meta["train"]["steps"]),
            "demonstrations": initial.meta.get("demonstrations"),
        }
    if members == 1:
        (out / ENSEMBLE_META).unlink(missing_ok=True)
        _train_member(out, data, size, config, meta, on_step, initial)
        return out
    names = []
    for k in range(members):
        member = replace(config, seed=config.seed + k)
        names.append(f"seed_{member.seed}")
        print(f"training member {k + 1} of {members} ({names[-1]}) ...", flush=True)
        _train_member(out / names[-1], data, size, member, meta, on_step)
    save_ensemble(out, names)
    return out


def _train_member(
    out: Path,
    data: Demonstrations,
    size: PolicySize,
    config: TrainConfig,
    meta: dict,
    on_step: Callable[[], None] | None,
    init: LoadedPolicy | None = None,
) -> None:
    """Train one checkpoint into `out` (from `init`'s weights when given), unless `out`
    already holds one of the same `meta` and `config`."""
    if (out / TWIN_META).exists():
        saved = json.loads((out / TWIN_META).read_text())
        wanted = json.loads(json.dumps({**meta, "train": asdict(config)}, default=str))
        if {k: saved.get(k) for k in wanted} == wanted:
            print(f"{out} already holds this training; kept", flush=True)
            return
    out.mkdir(parents=True, exist_ok=True)
    result = run_training(data, size, config, out / "train_log.jsonl", on_step, init)
    trained = {
        **meta,
        "train": asdict(config),
        "total_steps": meta.get("initialised_from", {}).get("steps", 0) + config.steps,
        "training_seconds": round(result.seconds, 1),
        "final_loss_mean_last_100": float(np.mean(result.losses[-100:])),
    }
    save_policy(out, result.policy, result.preprocessor, result.postprocessor, trained)


def policy_controller(loaded: LoadedPolicy | PolicyEnsemble, encoder: Encoder):  # type: ignore[no-untyped-def]
    """A `(scenario, observation) -> action` callable: both views in one encoder call."""

    def act(scenario: Scenario, observation: dict[str, np.ndarray]) -> np.ndarray:
        tokens = encoder.encode_views([observation[OBS_IMAGE_FIXED], observation[OBS_IMAGE_WRIST]])
        return loaded.select_action(tokens[0], tokens[1], observation["observation.state"])

    return act


@dataclass(frozen=True)
class EvalSpec:
    """What an evaluation process needs (plain, picklable data): the policy checkpoints (several
    act as one `PolicyEnsemble`), the encoder spec and how chunks become actions (see
    `LoadedPolicy.set_execution`)."""

    task: str
    checkpoints: tuple[Path, ...]
    encoder: tuple[str, Path | None]
    execution: tuple[float | None, int] | None = None


class Evaluator:
    """The loaded policies on the task's nominal scenario; `episode(seed)` rolls one out."""

    def __init__(self, spec: EvalSpec, encoder: Encoder | None = None) -> None:
        self.encoder = encoder or Encoder.from_spec(spec.encoder)
        self.loaded = load_policies(list(spec.checkpoints), self.encoder.identity)
        if spec.execution is not None:
            self.loaded.set_execution(*spec.execution)
        self.controller = policy_controller(self.loaded, self.encoder)
        self.scenario = Scenario(f"{spec.task}/nominal")

    def episode(self, seed: int, video: bool) -> tuple[dict[str, bool], list[np.ndarray] | None]:
        """The outcome flags of seed `seed` and, with `video`, its side-by-side frames."""
        self.loaded.reset()
        episode: Episode = rollout(self.scenario, seed, self.controller)  # on one thread
        frames = None
        if video:
            frames = [
                side_by_side(obs[f"observation.images.{v}"] for v in CAMERA_NAMES)
                for obs, _ in episode.frames
            ]
        return episode.flags, frames


_evaluator: Evaluator | None = None


def _start_eval_worker(spec: EvalSpec) -> None:
    global _evaluator
    torch.set_num_threads(1)
    _evaluator = Evaluator(spec)


def _eval_episode(item: tuple[int, bool]) -> tuple[dict[str, bool], list[np.ndarray] | None]:
    assert _evaluator is not None, "evaluation worker not started"
    return _evaluator.episode(*item)


def eval_policy_run(
    spec: EvalSpec,
    episodes: int,
    seed: int,
    out: Path,
    encoder: Encoder,
    videos: int = 2,
    workers: int = 1,
) -> dict:
    """Closed-loop rollouts on nominal seeds `EVAL_SEED_OFFSET + seed + k` in `workers`
    processes (one torch thread each, so the outcome does not depend on `workers`); writes
    `metrics.json` and `episode_<k>.mp4` for the first `videos` episodes into `out`."""
    from tqdm import tqdm

    here = Evaluator(spec, encoder)  # refuses a mismatched checkpoint before any process starts
    items = [(EVAL_SEED_OFFSET + seed + k, k < videos) for k in range(episodes)]
    out.mkdir(parents=True, exist_ok=True)
    results = []
    start = time.time()
    pool = spawn_pool(workers, _start_eval_worker, (spec,)) if workers > 1 else None
    outcomes = (
        ordered_map(pool, _eval_episode, items, 2 * workers)
        if pool is not None
        else (here.episode(*item) for item in items)
    )
    try:
        bar = tqdm(outcomes, total=episodes, desc=f"evaluating on {spec.task}", unit="episode")
        for k, ((episode_seed, _), (flags, frames)) in enumerate(zip(items, bar, strict=True)):
            results.append({"seed": episode_seed, **flags})
            if frames is not None:
                write_mp4(out / f"episode_{k}.mp4", frames, fps=10)
    finally:
        here.scenario.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    success = sum(r["success"] for r in results)
    config = here.loaded.config
    members = [member.meta for member in here.loaded.members]
    metrics = {
        "task": spec.task,
        "checkpoints": [str(checkpoint) for checkpoint in spec.checkpoints],
        "encoder": encoder.identity,
        "encoder_pretrained": encoder.pretrained,
        "episodes": episodes,
        "success": success,
        "success_rate": success / max(episodes, 1),
        "seeds": [r["seed"] for r in results],
        "per_episode": results,
        "demonstrations": [meta.get("episodes") for meta in members],
        "training_seconds": [meta.get("training_seconds") for meta in members],
        "temporal_ensemble_coeff": config.temporal_ensemble_coeff,
        "n_action_steps": config.n_action_steps,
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
