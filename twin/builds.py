"""What `twin run` builds for a task on first use, each stage announced with its rough duration:
the expert demonstrations (recorded by one process per core; for a task whose policy learns from
demonstrations with executed-action noise, `twin.policy_runs.POLICY_ACTION_NOISE`, a second
recording for the policy), their feature caches, the DINOv2-ACT policy and the FoMo-FD monitor, and
the calibration of the thresholds.

When both the policy and the monitor are missing they train side by side: the policy in this
process, the monitor in a second one, each on half the cores (two small models train faster side
by side on one core each than one after the other on two); the one that finishes first hands its
cores to the other. The monitor's progress bars then go to `<monitor folder>/progress.log`.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from monitor.train import MonitorTrainConfig
from monitor.world_model import WorldModelConfig
from policy.dino_act import PolicySize, is_policy_folder
from policy.train import TrainConfig
from twin.encoder import Encoder, rough_minutes
from twin.features import encode_dataset
from twin.monitor_runs import (
    StudySetup,
    calibrate_run,
    default_monitor,
    stale_thresholds,
    thresholds_path,
    train_monitor_run,
)
from twin.parallel import ThreadsWhenDone, torch_threads
from twin.policy_runs import (
    default_checkpoint,
    default_demos,
    default_policy_demos,
    ensure_demos,
    open_dataset,
    policy_action_noise,
    policy_members,
    train_policy_run,
)


@dataclass(frozen=True)
class TaskArtifacts:
    """Where a task's built artifacts are (the policy folder is unused with the expert)."""

    policy_dir: Path
    monitor_dir: Path
    thresholds: Path


@dataclass(frozen=True)
class BuildSizes:
    """Model sizes and training lengths of a build (the defaults; tests pass tiny ones)."""

    policy: PolicySize = PolicySize()
    policy_train: TrainConfig = TrainConfig()
    policy_members: int | None = None
    """Trainings the policy averages (None: the task's, `twin.policy_runs.POLICY_MEMBERS`)."""
    monitor_train: MonitorTrainConfig = MonitorTrainConfig()
    world_model: WorldModelConfig = WorldModelConfig()


def _train_monitor(
    task: str,
    episodes: int,
    out: Path,
    encoder: Encoder,
    sizes: BuildSizes,
    on_step: Callable[[], None] | None = None,
) -> None:
    train_monitor_run(
        task,
        demos=None,
        episodes=episodes,
        out=out,
        encoder=encoder,
        train=sizes.monitor_train,
        wm=sizes.world_model,
        on_step=on_step,
    )


_events: tuple[Any, Any] | None = None
"""In the monitor's worker process: (policy done, monitor done)."""


def _keep_events(policy_done: Any, monitor_done: Any) -> None:
    global _events
    _events = (policy_done, monitor_done)


def _train_monitor_in_worker(
    task: str,
    episodes: int,
    out: Path,
    encoder: tuple[str, Path | None],
    sizes: BuildSizes,
    threads: tuple[int, int],
) -> None:
    """`_train_monitor` in the worker process on `threads[0]` threads, on `threads[1]` once the
    policy is done; its bars in progress.log; sets "monitor done" when it ends."""
    assert _events is not None, "monitor worker started without its events"
    policy_done, monitor_done = _events
    try:
        torch.set_num_threads(threads[0])
        model = Encoder.from_spec(encoder)
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "progress.log", "w") as log, contextlib.redirect_stderr(log):
            grow = ThreadsWhenDone(policy_done, threads[1])
            _train_monitor(task, episodes, out, model, sizes, grow)
    finally:
        monitor_done.set()


def _train_policy(
    task: str,
    episodes: int,
    out: Path,
    encoder: Encoder,
    sizes: BuildSizes,
    on_step: Callable[[], None] | None = None,
) -> None:
    train_policy_run(
        task,
        demos=None,
        episodes=episodes,
        out=out,
        encoder=encoder,
        size=sizes.policy,
        config=sizes.policy_train,
        members=sizes.policy_members,
        on_step=on_step,
    )


def _train_side_by_side(
    task: str, episodes: int, encoder: Encoder, artifacts: TaskArtifacts, sizes: BuildSizes
) -> None:
    cores = os.cpu_count() or 2
    threads = max(1, cores // 2)
    members = policy_members(task, sizes.policy_members)
    print(
        f"training the DINOv2-ACT policy ({members} x {sizes.policy_train.steps} steps, into "
        f"{artifacts.policy_dir}) and, in a second process, the FoMo-FD monitor (VAEs, world "
        f"model, logpZO, RND, into {artifacts.monitor_dir}; its progress in progress.log there) "
        f"side by side, {threads} thread(s) each: {rough_minutes(40 * members)} ...",
        flush=True,
    )
    # the trainings read the demonstrations and their caches (one folder where the policy learns
    # without action noise): make them once, before they start
    for demos, noise in {
        default_demos(task): 0.0,
        default_policy_demos(task): policy_action_noise(task),
    }.items():
        ensure_demos(task, demos, episodes, noise)
        encode_dataset(open_dataset(demos), encoder)
    context = multiprocessing.get_context("spawn")
    policy_done, monitor_done = context.Event(), context.Event()
    with ProcessPoolExecutor(
        1, mp_context=context, initializer=_keep_events, initargs=(policy_done, monitor_done)
    ) as pool:
        monitor = pool.submit(
            _train_monitor_in_worker,
            task,
            episodes,
            artifacts.monitor_dir,
            encoder.spec,
            sizes,
            (threads, cores - threads),
        )
        try:
            with torch_threads(threads):
                grow = ThreadsWhenDone(monitor_done, cores - threads)
                _train_policy(task, episodes, artifacts.policy_dir, encoder, sizes, grow)
        finally:
            policy_done.set()
        monitor.result()


def build_models(
    task: str,
    encoder: Encoder,
    driver: str,
    demonstrations: int,
    sizes: BuildSizes = BuildSizes(),
) -> TaskArtifacts:
    """Record, encode and train what is missing for `task` with `driver` (`act` or `expert`) at
    the default folders; returns the folders (the thresholds file may not exist yet)."""
    monitor_dir = default_monitor(task, encoder.identity)
    artifacts = TaskArtifacts(
        default_checkpoint(task, encoder.identity),
        monitor_dir,
        thresholds_path(monitor_dir, driver),
    )
    need_policy = driver == "act" and not is_policy_folder(artifacts.policy_dir)
    need_monitor = not (monitor_dir / "monitor.json").exists()
    if need_policy and need_monitor and (os.cpu_count() or 1) >= 2:
        _train_side_by_side(task, demonstrations, encoder, artifacts, sizes)
    elif need_policy:
        members = policy_members(task, sizes.policy_members)
        print(
            f"training the DINOv2-ACT policy for {task} into {artifacts.policy_dir}: {members} x "
            f"{sizes.policy_train.steps} steps ({rough_minutes(30 * members)}) ...",
            flush=True,
        )
        _train_policy(task, demonstrations, artifacts.policy_dir, encoder, sizes)
    elif need_monitor:
        print(
            f"training the FoMo-FD monitor for {task} into {monitor_dir}: VAEs, world model, "
            f"logpZO, RND ({rough_minutes(30)}) ...",
            flush=True,
        )
        _train_monitor(task, demonstrations, monitor_dir, encoder, sizes)
    return artifacts


def build_missing(task: str, encoder: Encoder, driver: str, demonstrations: int) -> TaskArtifacts:
    """`build_models`, then the calibration of the thresholds if it is missing or was made on
    other weights (`stale_thresholds`)."""
    artifacts = build_models(task, encoder, driver, demonstrations)
    policy_dir = artifacts.policy_dir if driver == "act" else None
    stale = stale_thresholds(artifacts.thresholds, policy_dir, artifacts.monitor_dir)
    if stale:
        print(
            f"calibrating the thresholds ({stale}) on 19 successful {driver} rollouts of {task} "
            f"({rough_minutes(15, 20)}; saved rollouts of the same weights are reused) ...",
            flush=True,
        )
        with StudySetup.build(task, encoder, driver, None, None) as setup:
            calibrate_run(setup, 19)
    return artifacts
