"""What a calibration or a study runs with (`StudySetup`: the encoder, who drives, the monitor's
models, the folder its rollouts go to), and gathering its rollouts: stored ones are
read back, missing ones run in a pool of processes and are stored."""

from __future__ import annotations

from collections.abc import Generator, Iterable
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from pathlib import Path

from tqdm import tqdm

from lab.data.recording import check_recorded_twin
from lab.defaults import REFERENCE_EPISODES, REFERENCE_SEEDS, SUCCESS_ATTEMPTS
from lab.driving import Driving, build_command, load_driving
from lab.episode import Driver
from lab.paths import monitor_dir as default_monitor_dir
from lab.paths import on_device, require_built, rollout_key, study_dir
from lab.pool import default_workers, in_order, rollout_pool
from lab.rollouts.progress import fit_normalisations, progress_model
from lab.rollouts.store import Rollout, study_rollout
from lab.stored import read_json
from monitor.artifacts import load_models
from monitor.normalise import Normalisation
from monitor.progress import ProgressModel
from monitor.scoring import MonitorModels
from scenarios import Scenario
from twin.encoder import Encoder

RETRAIN_MONITOR = (
    "delete it to train it again (`twin train monitor`; `twin run` builds what is missing)"
)


@dataclass
class StudySetup:
    """The pieces a calibration or a study runs with, and the folder its rollouts go to
    (`lab.paths.study_dir`, keyed by who drives and the weights)."""

    task: str
    encoder: Encoder
    driving: Driving
    """Who drives (`lab.driving`)."""
    models: MonitorModels
    """The monitor's models, which score a rollout once it is over (`study_rollout`)."""
    monitor_dir: Path
    root: Path
    workers: int = field(default_factory=default_workers)
    reference: int = REFERENCE_EPISODES
    """Reference successes the normalisations are fitted on (`normalisations`)."""
    _pool: Executor | None = field(default=None, repr=False)
    _progress: ProgressModel | None = field(default=None, repr=False)
    _normalisations: dict[str, dict[str, Normalisation]] | None = field(default=None, repr=False)

    @property
    def progress(self) -> ProgressModel:
        """The monitor's progress model (`lab.rollouts.progress.progress_model`)."""
        if self._progress is None:
            self._progress = progress_model(self.monitor_dir, self.encoder, self.models.vaes)
        return self._progress

    def normalisations(self) -> dict[str, dict[str, Normalisation]]:
        """`{kind: {scorer: Normalisation}}` fitted on `reference` successes from
        `REFERENCE_SEEDS` (`lab.rollouts.progress.fit_normalisations`), rolled out (and stored)
        on first need."""
        if self._normalisations is None:
            self._normalisations = fit_normalisations(self.references())
        return self._normalisations

    def references(self) -> list[Rollout]:
        """The `reference` successes from `REFERENCE_SEEDS` (not normalised: what the
        normalisations and the tracking channel's scale are fitted on), rolled out (and stored)
        on first need."""
        reference, _ = self.successes(REFERENCE_SEEDS, self.reference, normalise=False)
        return reference

    def normalised_references(self) -> list[Rollout]:
        """The `references`, normalised as fitted on themselves (`normalisations`): what the
        tracking channel's union with the views is fitted on (`monitor.tracking.TrackingUnion`)."""
        reference = self.references()
        for r in reference:
            r.normalise(self.progress, self.normalisations())
        return reference

    @property
    def driver(self) -> Driver:
        return self.driving.driver

    @staticmethod
    def build(
        task: str,
        encoder: Encoder,
        policy: str,
        policy_dir: Path | None = None,
        monitor_dir: Path | None = None,
    ) -> StudySetup:
        """The setup with `policy` (`lab.driving.DRIVERS`) driving from `policy_dir` (None: the
        task's DINOv2-ACT folder for `act`); the monitor folder defaults to the task's."""
        return StudySetup.driven(
            task, encoder, load_driving(policy, task, encoder, policy_dir), monitor_dir
        )

    @staticmethod
    def driven(
        task: str, encoder: Encoder, driving: Driving, monitor_dir: Path | None = None
    ) -> StudySetup:
        """The setup with the loaded `driving`; the monitor folder defaults to the task's."""
        monitor_dir = monitor_dir or default_monitor_dir(task, encoder.identity)
        require_built(
            monitor_dir, "FoMo-FD monitor", f"twin train monitor {build_command(task, encoder)}"
        )
        models = load_models(monitor_dir, encoder.identity, encoder.device)
        check_current(driving, monitor_dir)
        key = on_device(rollout_key(driving.key, monitor_dir), encoder.device)
        root = study_dir(task, encoder.identity, key)
        return StudySetup(task, encoder, driving, models, monitor_dir, root)

    def collect(
        self,
        scenario: str,
        first_seed: int,
        count: int,
        want_success: bool,
        attempts: int,
        normalise: bool = True,
    ) -> tuple[list[Rollout], list[Rollout]]:
        """Rollouts of `task/scenario` with the wanted outcome until `count`, trying at most
        `attempts` seeds from `first_seed` and reusing saved ones; returns them and the tried
        rollouts of the other outcome, with their progress and (`normalise`) normalised scores
        (`Rollout.track`, `Rollout.normalise`). Missing
        rollouts run in `self.workers` processes (kept until `close()`), each on one thread, so
        that they do not depend on how many run at once; those computed ahead of the need are
        saved too, for a later, larger run."""
        name = f"{self.task}/{scenario}"
        norms = self.normalisations() if normalise else None
        seeds = range(first_seed, first_seed + attempts)
        missing = ((name, seed) for seed in seeds if not self.rollout_path(name, seed).exists())

        def keep_for_later(rollout: Rollout) -> None:  # computed ahead, not needed this time
            rollout.save(self.rollout_path(name, rollout.seed))

        fresh = (
            in_order(self._workers(), _rollout_in_worker, missing, 2 * self.workers, keep_for_later)
            if self.workers > 1
            else self._rollouts_here(name, missing)
        )
        kept: list[Rollout] = []
        others: list[Rollout] = []
        try:
            with tqdm(total=count, desc=f"rollouts {name}", unit="rollout") as bar:
                for seed in seeds:
                    if len(kept) >= count:
                        break
                    path = self.rollout_path(name, seed)
                    if path.exists():
                        rollout = Rollout.load(path)
                    else:
                        rollout = next(fresh)
                        assert rollout.seed == seed, (rollout.seed, seed)
                        rollout.save(path)
                    if norms is None:
                        rollout.track(self.progress)
                    else:
                        rollout.normalise(self.progress, norms)
                    if rollout.success == want_success:
                        kept.append(rollout)
                        bar.update(1)
                    else:
                        others.append(rollout)
        finally:
            fresh.close()
        return kept, others

    def rollout_path(self, scenario: str, seed: int) -> Path:
        """Where the rollout of the qualified `scenario` (`task/mode`) and `seed` is stored."""
        return self.root / "rollouts" / scenario.replace("/", "__") / f"{seed}.npz"

    def successes(
        self, first_seed: int, count: int, normalise: bool = True
    ) -> tuple[list[Rollout], int]:
        """`count` successful nominal rollouts from `first_seed` (`collect`, at most
        `SUCCESS_ATTEMPTS` seeds each) and how many were tried; RuntimeError if fewer succeed."""
        kept, failed = self.collect(
            "nominal", first_seed, count, True, SUCCESS_ATTEMPTS * count, normalise
        )
        tried = len(kept) + len(failed)
        if len(kept) < count:
            raise RuntimeError(
                f"only {len(kept)} of {tried} nominal rollouts from seed {first_seed} "
                f"succeeded; need {count}"
            )
        return kept, tried

    def spec(self) -> StudySpec:
        return StudySpec(
            self.task, self.encoder.spec, self.driving.name, self.driving.folders, self.monitor_dir
        )

    def _workers(self) -> Executor:
        if self._pool is None:
            self._pool = rollout_pool(self.workers, _worker_state, (self.spec(),))
        return self._pool

    def close(self) -> None:
        """Stop the worker processes, if any were started."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def __enter__(self) -> StudySetup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _rollouts_here(
        self, name: str, items: Iterable[tuple[str, int]]
    ) -> Generator[Rollout, None, None]:
        scenario = Scenario(name)
        try:
            for _, seed in items:
                yield study_rollout(scenario, seed, self.driver, self.encoder, self.models)
        finally:
            scenario.close()


def check_current(driving: Driving, monitor_dir: Path) -> None:
    """Refuse a DINOv2-ACT policy (its every training) or a monitor trained on demonstrations the
    twin recorded with another arm command or scene revision (`lab.data.recording`)."""
    for meta in driving.meta:
        check_recorded_twin(meta, driving.describe())
    check_recorded_twin(read_json(monitor_dir / "monitor.json", RETRAIN_MONITOR), str(monitor_dir))


@dataclass(frozen=True)
class StudySpec:
    """What a worker process needs to build the same `StudySetup` (plain, picklable data)."""

    task: str
    encoder: tuple[str, Path | None, str]
    policy: str
    policy_dirs: tuple[Path, ...]
    monitor_dir: Path

    def build(self) -> StudySetup:
        encoder = Encoder.from_spec(self.encoder)
        driving = load_driving(self.policy, self.task, encoder, self.policy_dirs)
        return StudySetup.driven(self.task, encoder, driving, self.monitor_dir)


@dataclass
class _Worker:
    setup: StudySetup
    scenarios: dict[str, Scenario]


def _worker_state(spec: StudySpec) -> _Worker:
    return _Worker(replace(spec.build(), workers=1), {})


def _rollout_in_worker(worker: _Worker, item: tuple[str, int]) -> Rollout:
    """One rollout `(scenario name, seed)` in a worker process."""
    name, seed = item
    if name not in worker.scenarios:
        worker.scenarios[name] = Scenario(name)
    setup = worker.setup
    return study_rollout(worker.scenarios[name], seed, setup.driver, setup.encoder, setup.models)
