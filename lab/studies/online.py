"""`twin study online`: every intervention branched from the offline study's rollouts, per failure
mode and on the nominal seeds, summarised per mode and paired on the same seeds.

The episodes are the offline study's (`lab.studies.offline`, the same seeds and stored rollouts: the
failed rollouts of each failure mode, every nominal seed tried for the held-out successes); missing
rollouts are rolled out and stored as the offline study stores them. Each intervention is branched
from each rollout (`lab.closed_loop.branch`): the same episode as a whole `twin run`, without
rendering, encoding or the policy before the alarm. `none` and `hold` are branched always, as the
baselines of the paired table. A rollout's episodes are made in one worker, `none` first: when it
raised no alarm, every intervention gives that same episode (`lab.closed_loop.branch.same_episode`).
`whole=True` runs every episode whole instead, for comparison.

Episodes go to `runs/study_online/<task>/<encoder identity>/<rollout key>/<alarm>/<intervention>/
<scenario>/<seed>/` (run folders; `<alarm>` names the scorer, view, threshold kind and latency:
another alarm is another set of branches of the same rollouts); an episode whose `metrics.json`
exists is not run again, unless the thresholds were calibrated again since (`check_thresholds`).
Missing episodes run in `workers` processes, each on one torch thread.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from pathlib import Path

from tqdm import tqdm

from intervene.interventions import intervention_kind
from lab.closed_loop.branch import branch_episode, same_episode
from lab.closed_loop.config import RunConfig, RunParts, build_parts
from lab.closed_loop.supervised import run_episode
from lab.defaults import (
    FAILURE_ATTEMPTS,
    FAILURE_SEEDS,
    MODE_SEED_STRIDE,
    NOMINAL_SEEDS,
    SUCCESS_ATTEMPTS,
)
from lab.paths import file_digest, online_study_dir
from lab.pool import default_workers, map_items
from lab.rollouts.setup import StudySetup
from lab.rollouts.store import Rollout
from lab.stored import StoredFileError, read_json, write_json
from lab.studies.online_tables import BASELINES, write_study_tables
from monitor.statistics import DEFAULT_STATISTIC
from scenarios.scenario import failure_names

THRESHOLDS_RECORD = "thresholds.json"
"""What an alarm folder keeps of the thresholds its episodes were made with: their file and its
digest (`check_thresholds`)."""


@dataclass(frozen=True)
class Episode:
    """One study episode: its run config, its run folder, whether it writes a video."""

    config: RunConfig
    folder: Path
    video: bool


@dataclass(frozen=True)
class Branches:
    """A stored rollout and its episodes, one per intervention label, `none` first; with
    `whole` each is run whole instead of branched."""

    rollout: Path
    episodes: list[Episode]
    whole: bool = False

    @property
    def missing(self) -> list[Episode]:
        return [e for e in self.episodes if not (e.folder / "metrics.json").exists()]


def _worker_parts(base: RunConfig) -> RunParts:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the parent process has already warned
        return build_parts(base)


def _branch_rollout(parts: RunParts, item: Branches) -> None:
    """The rollout's missing episodes: `none` branched first; when it raised no alarm every
    other intervention's episode is the same one (`same_episode`), else each is branched."""
    if item.whole:
        for e in item.missing:
            run_episode(e.config, parts, e.folder)
        return
    stored = Rollout.load(item.rollout)
    first, *others = item.episodes
    if first in item.missing:
        branch_episode(first.config, parts, stored, first.folder, first.video)
    unaided = read_json(first.folder / "metrics.json", "delete its folder to run it again")
    for e in others:
        if (e.folder / "metrics.json").exists():
            continue
        if unaided["alarm_step"] is None:
            same_episode(first.folder, e.config, e.folder)
        else:
            branch_episode(e.config, parts, stored, e.folder, e.video)


def _run_missing(items: list[Branches], parts: RunParts, base: RunConfig, workers: int) -> None:
    """Run the episodes whose folder has no `metrics.json` yet, a rollout's in one worker."""
    missing = [item for item in items if item.missing]
    if not missing:
        return
    with tqdm(total=len(missing), desc="online study rollouts", unit="rollout") as bar:
        for _ in map_items(_branch_rollout, missing, parts, workers, _worker_parts, (base,)):
            bar.update(1)


def study_rollouts(
    setup: StudySetup, per_mode: int, nominal: int, modes: list[str] | None
) -> dict[str, list[Rollout]]:
    """`{mode: rollouts}` of the offline study in seed order, `"nominal"` first: every nominal
    seed tried for `nominal` held-out successes, and each failure mode's (`modes`, None: all)
    `per_mode` failed rollouts; missing ones are rolled out and stored."""
    kept, failed = setup.collect(
        "nominal", NOMINAL_SEEDS, nominal, True, SUCCESS_ATTEMPTS * nominal, normalise=False
    )
    chosen = {"nominal": sorted(kept + failed, key=lambda r: r.seed)}
    for k, mode in enumerate(failure_names(setup.task)):  # k, so the seeds, fixed per mode
        if modes is not None and mode not in modes:
            continue
        first = FAILURE_SEEDS + MODE_SEED_STRIDE * k
        fails, _ = setup.collect(
            mode, first, per_mode, False, FAILURE_ATTEMPTS * per_mode, normalise=False
        )
        chosen[mode] = fails
    return chosen


def alarm_name(base: RunConfig) -> str:
    """The folder of one alarm rule:
    `<scorer>_<view>[_<threshold>][_<statistic>][_tracking]_latency-<L>` (the paper's episode
    threshold and per-step score, and the views alone, named by their absence)."""
    latency = base.latency if isinstance(base.latency, str) else f"{base.latency * 1e3:.4g}ms"
    kind = "" if base.threshold == "episode" else f"_{base.threshold}"
    statistic = "" if base.statistic == DEFAULT_STATISTIC else f"_{base.statistic}"
    tracking = "_tracking" if base.tracking == "on" else ""
    return f"{base.scorer}_{base.view}{kind}{statistic}{tracking}_latency-{latency}"


def check_thresholds(root: Path, thresholds: Path) -> None:
    """Refuse (`StoredFileError`) an alarm folder `root` whose episodes were made under other
    thresholds than the file `thresholds` holds now (calibrated again since), or under thresholds
    it did not record; record them in a new one (`THRESHOLDS_RECORD`)."""
    digest, record = file_digest(thresholds), root / THRESHOLDS_RECORD
    remedy = f"delete {root} to run its episodes again"
    if record.exists():
        made = read_json(record, remedy, ("digest",))["digest"]
        if made != digest:
            raise StoredFileError(
                f"{root} holds episodes made with the thresholds {made}; {thresholds} now holds "
                f"{digest} (calibrated again since): {remedy}"
            )
        return
    if any(root.rglob("metrics.json")):
        raise StoredFileError(f"{root} holds episodes of thresholds it did not record: {remedy}")
    root.mkdir(parents=True, exist_ok=True)
    write_json(record, {"thresholds": str(thresholds), "digest": digest})


def online_study(
    task: str,
    interventions: list[str],
    per_mode: int,
    nominal: int,
    base: RunConfig,
    workers: int | None = None,
    modes: list[str] | None = None,
    videos: int = 1,
    whole: bool = False,
    operators: list[str] | None = None,
) -> Path:
    """Run the study with the parts `base` names (built on first use) on the offline study's
    rollouts of the failure modes `modes` (None: all) and nominal seeds, `videos` episodes of
    each intervention and mode with a video; a hand-off once per operator of `operators`
    (default: the run's), labelled `<intervention>+<operator>` for an operator not the run's.
    Writes `table.md|csv` (a row per intervention and mode, then per intervention the
    recoverable modes and all failure modes together), `paired.md|csv` (against `none` and
    `hold` on the same seeds), `ttd.png` and `stops.png` into the study folder (a subset's into
    its subfolder `modes_<a+b>`) and returns it."""
    workers = workers or default_workers()
    parts = build_parts(base)
    monitor = Path(parts.artifacts["monitor"])
    setup = StudySetup.driven(task, parts.encoder, parts.driving, monitor)
    setup.workers = workers
    with setup:
        chosen = study_rollouts(setup, per_mode, nominal, modes)
    key = setup.root.name  # the offline study's rollout key: the same driver, weights, device
    alarm = alarm_name(base) + ("_whole" if whole else "")
    root = online_study_dir(task, parts.encoder.identity, key, alarm)
    check_thresholds(root, Path(parts.artifacts["thresholds"]))
    labels = branch_labels(interventions, operators or [base.operator], base.operator)
    extra = {b: (b, base.operator) for b in BASELINES if b not in labels}
    branched = {"none": ("none", base.operator), **labels, **extra}  # none first: the unaided
    items = [
        Branches(
            setup.rollout_path(f"{task}/{mode}", r.seed),
            [
                Episode(
                    replace(
                        base,
                        scenario=f"{task}/{mode}",
                        seed=r.seed,
                        intervene=intervention,
                        operator=operator,
                    ),
                    root / label / mode / str(r.seed),
                    i < videos,
                )
                for label, (intervention, operator) in branched.items()
            ],
            whole,
        )
        for mode, rollouts in chosen.items()
        for i, r in enumerate(rollouts)
    ]
    _run_missing(items, parts, base, workers)
    plan = {
        (label, mode): [root / label / mode / str(r.seed) for r in rollouts]
        for label in branched
        for mode, rollouts in chosen.items()
    }
    results = {
        group: [read_json(f / "metrics.json", "delete its folder to run it again") for f in folders]
        for group, folders in plan.items()
    }
    if modes is not None:
        root = root / f"modes_{'+'.join(modes)}"
    root.mkdir(parents=True, exist_ok=True)
    title = [
        f"# Online intervention study: {task}",
        "",
        f"Encoder: {parts.encoder.identity}; policy: {parts.driving.key}; alarm view: {base.view}; "
        f"scorer: {base.scorer}; threshold: {base.threshold}; "
        + ("every episode run whole." if whole else "branched from the offline study's rollouts.")
        + " Failure modes: the offline study's failed rollouts; nominal: every held-out seed.",
    ]
    write_study_tables(root, task, title, list(labels), results)
    return root


def branch_labels(
    interventions: list[str], operators: list[str], default: str
) -> dict[str, tuple[str, str]]:
    """`{label: (intervention, operator)}`: every intervention, a hand-off once per operator,
    labelled `<intervention>+<operator>` for an operator other than `default`."""
    labels: dict[str, tuple[str, str]] = {}
    for intervention in interventions:
        hand_off = intervention_kind(intervention).hand_off
        for operator in operators if hand_off else [default]:
            label = intervention if operator == default else f"{intervention}+{operator}"
            labels[label] = (intervention, operator)
    return labels
