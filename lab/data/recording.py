"""Recording scenario rollouts as LeRobotDataset v3 folders, with lerobot's own writer.

Every frame holds both camera images (224x224 RGB, stored as images in the parquet files), the state
(6 joints + jaw), the 7-D joint-target action (the driver's: a policy's label), the 7-D target the
arm was sent for it (`executed_action`: the action moved by the demonstrations' executed-action
noise, else the action itself: what a world model learns the arm's dynamics from), the task string,
and the per-frame fields the studies need: the episode's `seed`, `failure_onset` (control step, -1
for none), whether the failure is `failure_active` at that frame, and the episode's final `success`.

Episodes are buffered in memory and written whole when they end, each then made durable (its
parquet files closed, so complete) and committed in `twin_recording.json` beside the dataset: the
seeds recorded so far and the dataset's files and texts after the last finished episode. So a
recording killed at any moment (SIGKILL included) loses at most the episode in progress: the next
open puts the folder back to its last commit (`restore`), and recording into an existing folder
appends. With `workers > 1` the episodes are rolled out by that many processes (one simulator
each) and written in seed order by this one, so the dataset is the same as a one-process recording
of the same seeds.
"""

from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass
from itertools import count, islice
from pathlib import Path

import datasets
import numpy as np
from tqdm import tqdm

from lab.defaults import RECORDING_ATTEMPTS
from lab.episode import Driver, ExpertDriver, FrameKeeper, rollout
from lab.pool import map_items
from lab.stored import read_json, write_json
from scenarios.action_noise import ActionNoise
from scenarios.scenario import ARM_COMMAND, SCENE_REVISION, Scenario
from twin.constants import (
    ACTION,
    CONTROL_PERIOD,
    IMAGE_SIZE,
    JOINT_NAMES,
    OBS_IMAGE_FIXED,
    OBS_IMAGE_WRIST,
    OBS_STATE,
)

SIDECAR = "twin_recording.json"
FPS = round(1.0 / CONTROL_PERIOD)
STATE_NAMES = [*JOINT_NAMES, "jaw"]
EXECUTED = "executed_action"
"""The feature of the target the arm was sent (not named `action...`: lerobot's policies take
every feature so named as an action to predict)."""
EXTRA_FIELDS = ("seed", "failure_onset", "failure_active", "success")
KEEP_CHOICES = ("success", "failure", "all")


def features() -> dict[str, dict]:
    """The LeRobotDataset feature spec of a twin recording."""
    image = {
        "dtype": "image",
        "shape": (IMAGE_SIZE, IMAGE_SIZE, 3),
        "names": ["height", "width", "channel"],
    }
    vector = {"dtype": "float32", "shape": (7,), "names": STATE_NAMES}
    scalar = {"dtype": "int64", "shape": (1,), "names": None}
    return {
        OBS_IMAGE_FIXED: image,
        OBS_IMAGE_WRIST: dict(image),
        OBS_STATE: vector,
        ACTION: dict(vector),
        EXECUTED: dict(vector),
        **{name: dict(scalar) for name in EXTRA_FIELDS},
    }


@dataclass
class Episode:
    """A rolled-out episode: frames `(observation, action)`, the target executed for each, and its
    outcome."""

    seed: int
    frames: list[tuple[dict[str, np.ndarray], np.ndarray]]
    executed: list[np.ndarray]
    flags: dict[str, bool]
    failure_onset: int | None


def record_episode(
    scenario: Scenario, seed: int, driver: Driver, noise: ActionNoise | None = None
) -> Episode:
    """One episode of `scenario` for `seed` with every frame kept (`lab.episode.rollout`)."""
    keeper = FrameKeeper()
    outcome = rollout(scenario, seed, driver, hooks=[keeper], noise=noise)
    return Episode(seed, keeper.frames, keeper.executed, outcome.flags, outcome.failure_onset)


@dataclass(frozen=True)
class RecordingResult:
    root: Path
    kept: int
    attempted: int
    total_episodes: int


class Recorder:
    """Appends episodes of one scenario to a LeRobotDataset at `root` (created if missing)."""

    def __init__(
        self, root: Path, scenario_name: str, instruction: str, action_noise: float = 0.0
    ) -> None:
        self.root = Path(root)
        self.scenario_name, self.instruction = scenario_name, instruction
        sidecar = self.root / SIDECAR
        if sidecar.exists() and not recording_meta(self.root)["seeds"]:
            shutil.rmtree(self.root)  # ours, and not one episode finished: start it afresh
        if (self.root / "meta" / "info.json").exists():
            if not sidecar.exists():
                raise ValueError(f"{self.root} holds a dataset that dvrk-twin did not record")
            self.meta = restore(self.root)
            if self.meta["task"] != instruction:
                raise ValueError(
                    f"{self.root} holds episodes of {self.meta['scenario']!r}; cannot append "
                    f"{scenario_name!r} (another task)"
                )
            check_recorded_twin(self.meta, str(self.root))
            check_executed_actions(self.root)
            if recorded_action_noise(self.meta) != action_noise:
                raise ValueError(
                    f"{self.root} was recorded with action noise "
                    f"{recorded_action_noise(self.meta)} m; cannot append episodes with "
                    f"{action_noise} m"
                )
            self.dataset = _lerobot().resume(repo_id=self.meta["repo_id"], root=self.root)
        else:
            if self.root.exists() and any(self.root.iterdir()):
                raise ValueError(
                    f"{self.root} exists and is not a dvrk-twin dataset; choose another --out"
                )
            repo_id = f"dvrk-twin/{scenario_name.replace('/', '_')}"
            self.meta = {
                "repo_id": repo_id,
                "scenario": scenario_name,
                "task": instruction,
                "action_noise": action_noise,
                "arm_command": ARM_COMMAND,
                "scene_revision": SCENE_REVISION,
                "seeds": [],
            }
            self.dataset = _lerobot().create(
                repo_id=repo_id,
                fps=FPS,
                features=features(),
                root=self.root,
                robot_type="dvrk_psm",
                use_videos=False,
                metadata_buffer_size=1,
            )
            self._write_sidecar()
        # every episode in files of its own, so that closing them completes it (`commit`)
        self.dataset.meta.update_chunk_settings(data_files_size_in_mb=ONE_EPISODE_PER_FILE)

    @property
    def seeds(self) -> list[int]:
        return list(self.meta["seeds"])

    def add(self, episode: Episode) -> None:
        """Write `episode` and commit it (see the module docstring)."""
        onset = -1 if episode.failure_onset is None else episode.failure_onset
        success = int(episode.flags["success"])
        for step, ((observation, action), executed) in enumerate(
            zip(episode.frames, episode.executed, strict=True)
        ):
            active = int(onset >= 0 and step >= onset)
            frame = {
                **observation,
                ACTION: action,
                EXECUTED: executed,
                "seed": np.array([episode.seed]),
                "failure_onset": np.array([onset]),
                "failure_active": np.array([active]),
                "success": np.array([success]),
                "task": self.instruction,
            }
            self.dataset.add_frame(frame)
        self.dataset.save_episode()
        self.commit(episode.seed)

    def commit(self, seed: int) -> None:
        """Make the episode just saved durable (its parquet files closed, so complete; the next
        episode opens new ones) and record it, with the dataset's files and texts, in the
        sidecar."""
        self.dataset.writer.close_writer()  # the episode's frames
        self.dataset.meta._close_writer()  # its row of episode metadata (lerobot 0.6.1)
        self.meta["seeds"].append(seed)
        self.meta["committed"] = _snapshot(self.root)
        self._write_sidecar()

    def _write_sidecar(self) -> None:
        write_json(self.root / SIDECAR, self.meta)

    def close(self) -> None:
        """Drop the episode in progress (never committed) and close the dataset."""
        try:
            pending = self.dataset.has_pending_frames()
        except KeyError:  # interrupted inside lerobot's save_episode, which takes the buffer apart
            pending = True
        if pending:
            self.dataset.clear_episode_buffer()
        self.dataset.finalize()


ONE_EPISODE_PER_FILE = 1e-6
"""lerobot's `data_files_size_in_mb` for a recording: below any episode's size, so that lerobot
starts new data and metadata files for every episode (a closed parquet file cannot grow)."""
DATASET_FOLDERS = ("data", "meta")
"""The folders lerobot writes a dataset into (the feature cache beside them is not its)."""
REWRITTEN = ("meta/info.json", "meta/stats.json")
"""The dataset's files that lerobot rewrites in place at every episode; all others are new files."""


def _dataset_files(root: Path) -> list[str]:
    """The dataset's files, relative to `root`."""
    return sorted(
        str(path.relative_to(root))
        for folder in DATASET_FOLDERS
        for path in (root / folder).rglob("*")
        if path.is_file()
    )


def _snapshot(root: Path) -> dict:
    """What a commit records: the dataset's files and the texts of those rewritten in place."""
    texts = {name: (root / name).read_text() for name in REWRITTEN}
    return {"files": _dataset_files(root), "texts": texts}


def restore(root: Path) -> dict:
    """Put the recording at `root` back to its last commit, and return its sidecar: the files of
    an episode killed before its commit are removed, the texts rewritten in place restored."""
    meta = recording_meta(root)
    committed = meta.get("committed")
    if committed is None:  # recorded before commits were (2026-12-18): kept as it is
        return meta
    now = set(_dataset_files(root))
    lost = sorted(set(committed["files"]) - now - set(REWRITTEN))
    if lost:
        raise ValueError(
            f"{root} is damaged: {lost[0]} of its last finished episode is missing; delete the "
            "folder to record it again"
        )
    for name in sorted(now - set(committed["files"])):
        (root / name).unlink()
    for name, text in committed["texts"].items():
        path = root / name
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
    return meta


def recording_meta(root: Path) -> dict:
    """The sidecar (`SIDECAR`) of the recording at `root`: repo id, scenario, task, noise, seeds
    and the last commit."""
    return read_json(Path(root) / SIDECAR, f"delete {root} to record it again", ("seeds",))


def recorded_action_noise(meta: dict) -> float:
    """The executed-action noise (m) a recording's sidecar `meta` was made with (0 for none)."""
    return float(meta.get("action_noise", 0.0))


def recorded_twin(meta: dict) -> dict:
    """The arm command and the scene revision a recording's (or training's) `meta` names, to
    keep with what is trained on it (`servo_jp` and 1 before they were recorded)."""
    return {
        "arm_command": str(meta.get("arm_command", "servo_jp")),
        "scene_revision": int(meta.get("scene_revision", 1)),
    }


def check_recorded_twin(meta: dict, what: str) -> None:
    """Refuse `what` (a recording, a policy, a monitor) made while the twin commanded the arm
    otherwise or had other scenes than now (`ARM_COMMAND`, `SCENE_REVISION`): its motion is not
    what the twin does any more."""
    made = recorded_twin(meta)
    again = "delete it to rebuild, or record or train into a new folder"
    if made["arm_command"] != ARM_COMMAND:
        raise ValueError(
            f"{what} was made when the twin streamed actions with {made['arm_command']} (the arm "
            f"at rest at every control boundary); the twin now uses {ARM_COMMAND}: {again}"
        )
    if made["scene_revision"] != SCENE_REVISION:
        raise ValueError(
            f"{what} was made with the twin's scene revision {made['scene_revision']} (an older "
            f"contact model, docs/results/contact.md); the twin is at revision {SCENE_REVISION}: "
            f"{again}"
        )


def check_executed_actions(root: Path) -> None:
    """Refuse the recording at `root` if it was made before the executed targets were kept
    (`EXECUTED`): its frames have another layout than a recording's now."""
    info = read_json(root / "meta" / "info.json", "delete it to record again")
    if EXECUTED not in info.get("features", {}):
        raise ValueError(
            f"{root} was recorded before the executed actions were kept (no {EXECUTED}); "
            "delete it to record again, or record into a new folder"
        )


def _lerobot():  # type: ignore[no-untyped-def]
    logging.getLogger("lerobot").setLevel(logging.WARNING)
    datasets.disable_progress_bars()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset


def _recorder(name: str, driver: Driver, noise: ActionNoise | None):  # type: ignore[no-untyped-def]
    """A worker's state: its simulator, the driver and the noise."""
    return Scenario(name), driver, noise


def _record_in_worker(state: tuple[Scenario, Driver, ActionNoise | None], seed: int) -> Episode:
    scenario, driver, noise = state
    return record_episode(scenario, seed, driver, noise)


def record(
    scenario_name: str,
    root: Path,
    episodes: int,
    *,
    seed: int | None = None,
    keep: str | None = None,
    driver: Driver | None = None,
    workers: int = 1,
    action_noise: float = 0.0,
) -> RecordingResult:
    """Record `episodes` kept episodes of `scenario_name` into `root`.

    Seeds are tried upwards from `seed` (default: one past the largest seed already recorded),
    skipping recorded ones, at most `RECORDING_ATTEMPTS` per episode. `keep` chooses which
    outcomes are saved: `success` (the default for nominal scenarios), `failure` (the default with
    an injected failure: rollouts that really failed) or `all`. `driver` (default: the scripted
    expert; picklable with `workers > 1`) drives; `workers` processes roll the episodes out (see
    the module docstring). `action_noise` > 0 records with executed-action noise of that std in
    metres (`scenarios.action_noise`); a folder holds episodes of one noise only.
    """
    scenario = Scenario(scenario_name)
    driver = driver or ExpertDriver()
    if keep is None:
        keep = "failure" if scenario.name.failure else "success"
    if keep not in KEEP_CHOICES:
        raise ValueError(f"unknown keep {keep!r}; valid: {', '.join(KEEP_CHOICES)}")
    recorder = Recorder(root, str(scenario.name), scenario.task_cls.instruction, action_noise)
    noise = ActionNoise(action_noise) if action_noise > 0.0 else None
    done = set(recorder.seeds)
    first = seed if seed is not None else (max(done) + 1 if done else 0)
    candidates = islice((s for s in count(first) if s not in done), RECORDING_ATTEMPTS * episodes)
    here = (scenario, driver, noise)
    args = (str(scenario.name), driver, noise)
    stream = map_items(_record_in_worker, candidates, here, workers, _recorder, args)
    kept = attempted = 0
    try:
        with tqdm(total=episodes, desc=f"recording {scenario.name}", unit="episode") as bar:
            for episode in stream:
                attempted += 1
                if keep == "all" or (keep == "success") == episode.flags["success"]:
                    recorder.add(episode)
                    kept += 1
                    bar.update(1)
                bar.set_postfix(attempted=attempted)
                if kept >= episodes:
                    break
    finally:
        stream.close()
        recorder.close()
        scenario.close()
    return RecordingResult(root, kept, attempted, len(recorder.seeds))
