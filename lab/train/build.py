"""What `twin run` builds for a task on first use, each stage announced with its rough duration
(`lab.durations`): the expert demonstrations (recorded by one process per core; for a task whose
policy learns from demonstrations with executed-action noise, `lab.defaults.POLICY_ACTION_NOISE`,
a second recording for the policy), their feature caches, the DINOv2-ACT policy and the FoMo-FD
monitor, and the calibration of the thresholds.

When both the policy and the monitor are missing they train side by side: the policy in this
process, the monitor in a second one, each on half the cores (two small models train faster side
by side on one core each than one after the other on two); the one that finishes first hands its
cores to the other. The monitor's progress bars then go to `<monitor folder>/progress.log`.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lab.data.datasets import ensure_demos, open_dataset
from lab.data.features import encode_dataset
from lab.defaults import CALIBRATION_EPISODES, policy_action_noise, policy_members
from lab.driving import Driving, load_driving
from lab.durations import (
    CALIBRATION_MINUTES,
    MONITOR_TRAINING_MINUTES,
    POLICY_TRAINING_MINUTES,
    SIDE_BY_SIDE_MINUTES,
    rough_minutes,
)
from lab.paths import monitor_demos, monitor_dir, policy_demos, policy_dir, thresholds_path
from lab.pool import ThreadsWhenDone, submit, worker_pool
from lab.rollouts.calibration import calibrate_run, stale_thresholds
from lab.rollouts.setup import StudySetup
from lab.train.monitor import train_monitor_run
from lab.train.policy import train_policy_run
from monitor.train import MonitorTrainConfig
from monitor.world_model import WorldModelConfig
from policy.dino_act import PolicySize, is_policy_folder
from policy.train import TrainConfig
from twin.device import torch_threads
from twin.encoder import Encoder


@dataclass(frozen=True)
class TaskArtifacts:
    """Where a task's built artifacts are (the default policy folder, unused unless the twin's own
    policy drives from it)."""

    policy_dir: Path
    monitor_dir: Path


@dataclass(frozen=True)
class BuildSizes:
    """Model sizes and training lengths of a build (the defaults; tests pass tiny ones)."""

    policy: PolicySize = PolicySize()
    policy_train: TrainConfig = TrainConfig()
    policy_members: int | None = None
    """Trainings the policy averages (None: the task's, `lab.defaults.POLICY_MEMBERS`)."""
    monitor_train: MonitorTrainConfig = MonitorTrainConfig()
    world_model: WorldModelConfig = WorldModelConfig()


def _train_monitor(
    task: str, episodes: int, out: Path, encoder: Encoder, sizes: BuildSizes, on_step: Any = None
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


def _train_policy(
    task: str, episodes: int, out: Path, encoder: Encoder, sizes: BuildSizes, on_step: Any = None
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


def _events(policy_done: Any, monitor_done: Any) -> tuple[Any, Any]:
    """The monitor worker's state: the events (policy done, monitor done)."""
    return policy_done, monitor_done


def _train_monitor_in_worker(
    events: tuple[Any, Any],
    job: tuple[str, int, Path, tuple[str, Path | None, str], BuildSizes, int],
) -> None:
    """`_train_monitor` in the worker process, on the threads it started with and on `job[-1]`
    once the policy is done; its bars in progress.log; sets "monitor done" when it ends."""
    policy_done, monitor_done = events
    task, episodes, out, encoder, sizes, threads = job
    try:
        model = Encoder.from_spec(encoder)
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "progress.log", "w") as log, contextlib.redirect_stderr(log):
            grow = ThreadsWhenDone(policy_done, threads)
            _train_monitor(task, episodes, out, model, sizes, grow)
    finally:
        monitor_done.set()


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
        f"side by side, {threads} thread(s) each: "
        f"{rough_minutes(SIDE_BY_SIDE_MINUTES * members)} ...",
        flush=True,
    )
    # the trainings read the demonstrations and their caches (one folder where the policy learns
    # without action noise): make them once, before they start
    for demos, noise in {
        monitor_demos(task): 0.0,
        policy_demos(task): policy_action_noise(task),
    }.items():
        ensure_demos(task, demos, episodes, noise)
        encode_dataset(open_dataset(demos), encoder)
    context = multiprocessing.get_context("spawn")
    policy_done, monitor_done = context.Event(), context.Event()
    with worker_pool(1, _events, (policy_done, monitor_done), threads) as pool:
        job = (task, episodes, artifacts.monitor_dir, encoder.spec, sizes, cores)
        monitor = submit(pool, _train_monitor_in_worker, job)
        try:
            with torch_threads(threads):
                grow = ThreadsWhenDone(monitor_done, cores)  # all of them, the partner's too
                _train_policy(task, episodes, artifacts.policy_dir, encoder, sizes, grow)
        finally:
            policy_done.set()
        monitor.result()


def build_models(
    task: str,
    encoder: Encoder,
    train_policy: bool,
    demonstrations: int,
    sizes: BuildSizes = BuildSizes(),
) -> TaskArtifacts:
    """Record, encode and train what is missing for `task` at the default folders: the monitor,
    and with `train_policy` the DINOv2-ACT policy; returns the folders."""
    monitor = monitor_dir(task, encoder.identity)
    artifacts = TaskArtifacts(policy_dir(task, encoder.identity), monitor)
    need_policy = train_policy and not is_policy_folder(artifacts.policy_dir)
    need_monitor = not (monitor / "monitor.json").exists()
    if need_policy and need_monitor and (os.cpu_count() or 1) >= 2:
        _train_side_by_side(task, demonstrations, encoder, artifacts, sizes)
    elif need_policy:
        members = policy_members(task, sizes.policy_members)
        print(
            f"training the DINOv2-ACT policy for {task} into {artifacts.policy_dir}: {members} x "
            f"{sizes.policy_train.steps} steps "
            f"({rough_minutes(POLICY_TRAINING_MINUTES * members)}) ...",
            flush=True,
        )
        _train_policy(task, demonstrations, artifacts.policy_dir, encoder, sizes)
    elif need_monitor:
        print(
            f"training the FoMo-FD monitor for {task} into {monitor}: VAEs, world model, "
            f"logpZO, RND ({rough_minutes(MONITOR_TRAINING_MINUTES)}) ...",
            flush=True,
        )
        _train_monitor(task, demonstrations, monitor, encoder, sizes)
    return artifacts


def build_missing(
    task: str,
    encoder: Encoder,
    policy: str,
    demonstrations: int,
    calibration: int = CALIBRATION_EPISODES,
    policy_dir: Path | None = None,
) -> tuple[Driving, Path, Path]:
    """`build_models` (the DINOv2-ACT policy only where `act` drives from the default folder),
    then load who drives (`lab.driving`) and calibrate its thresholds on `calibration` successes
    if they are missing or were made on other weights (`stale_thresholds`); returns the driving,
    the monitor folder and the thresholds file."""
    artifacts = build_models(task, encoder, policy == "act" and policy_dir is None, demonstrations)
    driving = load_driving(policy, task, encoder, policy_dir)
    thresholds = thresholds_path(artifacts.monitor_dir, driving.label)
    stale = stale_thresholds(thresholds, driving.key, artifacts.monitor_dir)
    if stale:
        print(
            f"calibrating the thresholds ({stale}) on {calibration} successful {policy} rollouts "
            f"of {task} and {calibration} reference ones ({rough_minutes(*CALIBRATION_MINUTES)}; "
            "saved rollouts of the same "
            "weights are reused) ...",
            flush=True,
        )
        with StudySetup.driven(task, encoder, driving, artifacts.monitor_dir) as setup:
            calibrate_run(setup, calibration, reference=calibration)
    return driving, artifacts.monitor_dir, thresholds
