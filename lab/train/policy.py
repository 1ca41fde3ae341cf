"""`twin train policy`: demonstrations -> feature cache -> DINOv2-ACT, one training or several
averaged (`PolicyEnsemble`)."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from lab.data.datasets import ensure_demos, load_demonstrations
from lab.data.recording import (
    recorded_action_noise,
    recorded_twin,
    recording_meta,
)
from lab.defaults import policy_action_noise, policy_members, with_task_defaults
from lab.paths import policy_demos, policy_dir
from lab.stored import read_json
from lab.train.curves import LOG, write_curves
from lab.train.resume import RESUME, ResumeFile
from policy.dino_act import (
    ENSEMBLE_META,
    TWIN_META,
    LoadedPolicy,
    PolicySize,
    load_policy,
    save_ensemble,
    save_policy,
)
from policy.train import Demonstrations, TrainConfig, run_training
from twin.encoder import Encoder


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
    policy folder. Missing demonstrations (`demos`, None: `lab.paths.policy_demos`) are recorded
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
        initial = load_policy(init, encoder.identity, encoder.device)
        if initial.meta.get("size") != asdict(size):
            raise ValueError(
                f"{init} was trained with size {initial.meta.get('size')}, not {asdict(size)}: a "
                "continued training keeps its checkpoint's size"
            )
    out = out or policy_dir(task, encoder.identity)
    if init is not None and out.resolve() == Path(init).resolve():
        raise ValueError(
            f"{out} is the checkpoint to go on from; give another --out for the new one"
        )
    demos = demos or policy_demos(task)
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
    recorded = recording_meta(demos)
    meta.update(recorded_twin(recorded))
    noise = recorded_action_noise(recorded)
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
        _train_member(out, data, size, config, meta, on_step, initial, str(encoder.device))
        return out
    names = []
    for k in range(members):
        member = replace(config, seed=config.seed + k)
        names.append(f"seed_{member.seed}")
        print(f"training member {k + 1} of {members} ({names[-1]}) ...", flush=True)
        _train_member(out / names[-1], data, size, member, meta, on_step, None, str(encoder.device))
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
    device: str = "cpu",
) -> None:
    """Train one checkpoint into `out` (from `init`'s weights when given), unless `out`
    already holds one of the same `meta` and `config`."""
    if (out / TWIN_META).exists():
        saved = read_json(out / TWIN_META, f"delete {out} to train it again")
        wanted = json.loads(json.dumps({**meta, "train": asdict(config)}, default=str))
        if {k: saved.get(k) for k in wanted} == wanted:
            print(f"{out} already holds this training; kept", flush=True)
            return
    out.mkdir(parents=True, exist_ok=True)
    (out / TWIN_META).unlink(missing_ok=True)  # an interrupted training never looks finished
    resume = ResumeFile(out / RESUME, {**meta, "train": asdict(config)})
    result = run_training(data, size, config, out / LOG, on_step, init, device, resume)
    trained = {
        **meta,
        "train": asdict(config),
        "total_steps": meta.get("initialised_from", {}).get("steps", 0) + config.steps,
        "training_seconds": round(result.seconds, 1),
        "device": device,
        "final_loss_mean_last_100": float(np.mean(result.losses[-100:])),
    }
    save_policy(out, result.policy, result.preprocessor, result.postprocessor, trained)
    resume.finish()
    write_curves(out)
