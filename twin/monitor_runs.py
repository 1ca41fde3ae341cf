"""`twin train monitor`, `twin calibrate` and `twin study offline`.

Folders: monitors in `artifacts/monitor/<task>/<encoder identity>/` (with
`thresholds_<controller>.json` once calibrated); studies in
`runs/study/<task>/<encoder identity>/`, whose `rollouts/` keep every
rollout's latents, actions, per-step scores and outcome (`.npz`), so that scoring again with
another scorer or threshold does not re-simulate.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Generator, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from monitor.artifacts import WEIGHTS as MONITOR_WEIGHTS
from monitor.artifacts import load_models, save_models
from monitor.calibration import JOINT_VIEW, conformal_threshold, joint_scores
from monitor.evaluation import auroc, rate_upper_bound
from monitor.online import OnlineMonitor
from monitor.rnd import RNDConfig
from monitor.scoring import SCORERS, MonitorModels, SolverConfig, batch_scores, make_scorer
from monitor.train import MonitorData, MonitorTrainConfig, train_monitor
from monitor.vae import VAEConfig
from monitor.world_model import WorldModelConfig
from policy.dino_act import PolicyEnsemble, ensemble_members, load_policies
from scenarios import Scenario
from scenarios.scenario import failure_names
from twin.constants import (
    CAMERA_NAMES,
    CONTROL_PERIOD,
    OBS_IMAGE_FIXED,
    OBS_IMAGE_WRIST,
    OBS_STATE,
)
from twin.encoder import Encoder
from twin.features import encode_dataset, slug
from twin.parallel import default_workers, ordered_map, spawn_pool, torch_threads
from twin.policy_runs import (
    default_checkpoint,
    default_demos,
    demo_actions,
    ensure_demos,
    open_dataset,
)
from twin.recording import recorded_action_noise, recording_meta
from twin.tables import write_tables

ALPHA = 0.05
MONITOR_VIEWS = (*CAMERA_NAMES, JOINT_VIEW)
"""The views a threshold is calibrated for: each camera and both together."""
SCALE_DEMOS = 20
"""Demonstrations whose median peak score scales each view in the joint score."""
SCALE_STATISTIC = "median episode peak"
CALIBRATION_SEEDS, NOMINAL_SEEDS, FAILURE_SEEDS = 200_000, 300_000, 400_000


def default_monitor(task: str, identity: str) -> Path:
    return Path("artifacts") / "monitor" / task / slug(identity)


def train_monitor_run(
    task: str,
    *,
    demos: Path | None,
    episodes: int,
    out: Path | None,
    encoder: Encoder,
    train: MonitorTrainConfig,
    wm: WorldModelConfig | None = None,
    on_step: Callable[[], None] | None = None,
) -> Path:
    """Train the VAEs, the world model, logpZO and RND on the task's demonstrations
    (`on_step()` before every training step)."""
    demos = demos or default_demos(task)
    ensure_demos(task, demos, episodes)
    noise = recorded_action_noise(recording_meta(demos))
    if noise > 0.0:
        raise ValueError(
            f"{demos} was recorded with executed-action noise ({noise * 1000:g} mm): its actions "
            "are not what the arm did, so a world model cannot learn from them; train the "
            "monitor on demonstrations recorded without --action-noise-mm"
        )
    dataset = open_dataset(demos)
    cache = encode_dataset(dataset, encoder)
    actions, frame_episodes = demo_actions(dataset)
    data = MonitorData(features=dict(cache.views), actions=actions, episodes=frame_episodes)
    wm = wm or WorldModelConfig()
    out = out or default_monitor(task, encoder.identity)
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    log = out / "train_log.jsonl"
    log.unlink(missing_ok=True)
    models, curves = train_monitor(
        data,
        encoder.identity,
        VAEConfig(feature_dim=encoder.dim),
        wm,
        RNDConfig(latent_shape=wm.latent_shape),
        train,
        log,
        on_step,
    )
    meta = {
        "task": task,
        "demonstrations": str(demos),
        "frames": len(data.actions),
        "train": asdict(train),
        "training_seconds": round(time.time() - start, 1),
        "final_losses": {k: float(np.mean(v[-50:])) for k, v in curves.items()},
        "encoder_pretrained": encoder.pretrained,
    }
    save_models(out, models, meta)
    return out


@dataclass
class Rollout:
    """One policy rollout as the study keeps it."""

    scenario: str
    seed: int
    success: bool
    failure_onset: int
    latents: dict[str, np.ndarray]
    actions: np.ndarray
    scores: dict[str, dict[str, np.ndarray]]

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {
            f"latents/{v}": z.astype(np.float16) for v, z in self.latents.items()
        }
        arrays.update(
            {f"scores/{s}/{v}": x for s, by_view in self.scores.items() for v, x in by_view.items()}
        )
        meta = np.array(
            json.dumps(
                {
                    "scenario": self.scenario,
                    "seed": self.seed,
                    "success": self.success,
                    "failure_onset": self.failure_onset,
                }
            )
        )
        partial = path.with_name(path.name + ".partial")  # an interrupted save leaves no rollout
        with partial.open("wb") as file:
            np.savez_compressed(file, actions=self.actions, meta=meta, **arrays)
        partial.replace(path)

    @staticmethod
    def load(path: Path) -> Rollout:
        with np.load(path) as f:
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
            return Rollout(
                meta["scenario"],
                meta["seed"],
                meta["success"],
                meta["failure_onset"],
                latents,
                f["actions"],
                scores,
            )

    def add_joint(self, scales: dict[str, dict[str, float]]) -> None:
        """Add each scorer's joint score (`monitor.calibration.joint_scores`) as the view
        `"both"`, derived from the stored camera views' scores (never saved)."""
        for scorer, scale in scales.items():
            if scorer in self.scores:
                views = {v: self.scores[scorer][v] for v in CAMERA_NAMES}
                self.scores[scorer][JOINT_VIEW] = joint_scores(views, scale)

    def peak(self, scorer: str, view: str) -> float:
        return float(np.nanmax(self.scores[scorer][view]))

    def steps_to_alarm(self, scorer: str, view: str, threshold: float) -> int | None:
        """Control steps from the failure's onset to the first score above `threshold` at or
        after it; None without an onset (-1) or without such a score."""
        if self.failure_onset < 0:
            return None
        above = np.flatnonzero(np.nan_to_num(self.scores[scorer][view], nan=-np.inf) > threshold)
        after = above[above >= self.failure_onset]
        return int(after[0]) - self.failure_onset if len(after) else None


@dataclass
class Controller:
    """Who drives the arm in a rollout: the DINOv2-ACT policy, or (without one) the expert."""

    policy: PolicyEnsemble | None

    def reset(self) -> None:
        if self.policy is not None:
            self.policy.reset()

    def act(self, scenario: Scenario, obs: dict, tokens: torch.Tensor) -> np.ndarray:
        if self.policy is None:
            return scenario.expert_action()
        return self.policy.select_action(tokens[0], tokens[1], obs[OBS_STATE])


def policy_rollout(
    scenario: Scenario, seed: int, controller: Controller, encoder: Encoder, monitor: OnlineMonitor
) -> Rollout:
    """Run the controller in closed loop with the monitor scoring every step, on one torch
    thread (as every rollout: see `twin.runner.run_episode`)."""
    with torch_threads(1):
        return _policy_rollout(scenario, seed, controller, encoder, monitor)


def _policy_rollout(
    scenario: Scenario, seed: int, controller: Controller, encoder: Encoder, monitor: OnlineMonitor
) -> Rollout:
    scenario.reset(seed)
    controller.reset()
    monitor.reset()
    latents: dict[str, list[np.ndarray]] = {v: [] for v in CAMERA_NAMES}
    actions, steps = [], []
    while not scenario.done:
        obs = scenario.observe()
        tokens = encoder.encode_views([obs[OBS_IMAGE_FIXED], obs[OBS_IMAGE_WRIST]])
        action = controller.act(scenario, obs, tokens)
        z = {v: monitor.models.latents(v, tokens[i : i + 1])[0] for i, v in enumerate(CAMERA_NAMES)}
        steps.append(monitor.update(z, action))
        for v in CAMERA_NAMES:
            latents[v].append(z[v].numpy())
        actions.append(action)
        scenario.step(action)
    scores = {
        s: {
            v: np.array([np.nan if st.scores[s][v] is None else st.scores[s][v] for st in steps])
            for v in CAMERA_NAMES
        }
        for s in monitor.scorers
    }
    onset = scenario.failure_onset
    return Rollout(
        str(scenario.name),
        seed,
        bool(scenario.evaluate()["success"]),
        -1 if onset is None else onset,
        {v: np.stack(x) for v, x in latents.items()},
        np.stack(actions).astype(np.float32),
        scores,
    )


def thresholds_from(calibration: list[Rollout], alpha: float) -> dict[str, dict[str, float]]:
    """`{scorer: {view: threshold}}` for every view of `MONITOR_VIEWS` (the rollouts need their
    joint scores: `Rollout.add_joint`)."""
    return {
        s: {
            v: conformal_threshold([r.peak(s, v) for r in calibration], alpha)
            for v in MONITOR_VIEWS
        }
        for s in SCORERS
    }


def score_scales(setup: StudySetup, demos: int = SCALE_DEMOS) -> dict[str, dict[str, float]]:
    """`{scorer: {view: scale}}` for the joint score: the median over the first `demos`
    demonstrations the monitor was trained on of each one's peak score, per scorer and camera
    view (peaks, as the threshold is calibrated on peaks: scaled so, the two views' tails meet;
    the median window score instead let WM-PE's fixed view, light-bodied and heavy-tailed, decide
    alone). Fitted on the demonstrations, not on calibration rollouts, so the joint threshold's
    guarantee holds. Kept in the monitor's folder as `score_scales.json` with the monitor
    weights' digest; computed again when the weights or the statistic differ."""
    path = setup.monitor_dir / "score_scales.json"
    digest = _file_digest(setup.monitor_dir / MONITOR_WEIGHTS)
    if path.exists():
        stored = json.loads(path.read_text())
        wanted = {"monitor": digest, "first_demonstrations": demos, "statistic": SCALE_STATISTIC}
        if all(stored.get(k) == x for k, x in wanted.items()):
            return stored["scales"]
    latents, actions, episodes = monitor_demo_latents(setup, demos)
    chosen = np.unique(episodes)
    traces: dict[str, dict[str, list[np.ndarray]]] = {
        s: {v: [] for v in CAMERA_NAMES} for s in SCORERS
    }
    scorers = {s: make_scorer(s, setup.monitor.models, SolverConfig()) for s in SCORERS}
    bar = tqdm(chosen, desc="scoring demonstrations for the joint view's scales", unit="episode")
    for episode in bar:
        frames = torch.from_numpy(np.flatnonzero(episodes == episode))
        for s, score in scorers.items():
            for v in CAMERA_NAMES:
                trace = batch_scores(score, v, latents[v][frames], actions[frames]).numpy()
                traces[s][v].append(trace)
    scales = {
        s: {
            v: float(np.median([np.nanmax(t) for t in traces[s][v] if np.isfinite(t).any()]))
            for v in CAMERA_NAMES
        }
        for s in SCORERS
    }
    record = {
        "monitor": digest,
        "first_demonstrations": demos,
        "statistic": SCALE_STATISTIC,
        "episodes_scored": len(chosen),
        "scales": scales,
    }
    path.write_text(json.dumps(record, indent=2))
    return scales


CONTROLLERS = ("act", "expert")


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12]


def _policy_digest(policy_dir: Path) -> str:
    """The digest of a policy folder's weights (of its members' digests for an ensemble)."""
    digests = [_file_digest(m / "model.safetensors") for m in ensemble_members(policy_dir)]
    if len(digests) == 1:
        return digests[0]
    return hashlib.sha256(" ".join(digests).encode()).hexdigest()[:12]


def rollout_key(policy_dir: Path | None, monitor_dir: Path) -> str:
    """The folder name for rollouts of one driver under one monitor: `expert` or
    `act@<policy weights digest>`, then `monitor@<weights digest>`, so that rollouts of
    retrained weights are never mistaken for the old ones."""
    driver = "expert" if policy_dir is None else f"act@{_policy_digest(policy_dir)}"
    return f"{driver}_monitor@{_file_digest(monitor_dir / MONITOR_WEIGHTS)}"


@dataclass
class StudySetup:
    """The pieces a calibration or a study runs with, and the folder its rollouts go to."""

    task: str
    encoder: Encoder
    controller: Controller
    monitor: OnlineMonitor
    monitor_dir: Path
    root: Path
    controller_name: str
    policy_dir: Path | None
    workers: int = field(default_factory=default_workers)
    _pool: ProcessPoolExecutor | None = field(default=None, repr=False)
    _scales: dict[str, dict[str, float]] | None = field(default=None, repr=False)

    @property
    def scales(self) -> dict[str, dict[str, float]]:
        """The joint score's per-view scales of this setup's monitor (`score_scales`)."""
        if self._scales is None:
            self._scales = score_scales(self)
        return self._scales

    @staticmethod
    def build(
        task: str,
        encoder: Encoder,
        controller: str,
        policy_dir: Path | None,
        monitor_dir: Path | None,
    ) -> StudySetup:
        if controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {controller!r}; valid: {', '.join(CONTROLLERS)}")
        policy = None
        if controller == "act":
            policy_dir = policy_dir or default_checkpoint(task, encoder.identity)
            policy = load_policies([policy_dir], encoder.identity)
        monitor_dir = monitor_dir or default_monitor(task, encoder.identity)
        models: MonitorModels = load_models(monitor_dir, encoder.identity)
        monitor = OnlineMonitor(models, sorted(SCORERS), solver=SolverConfig())
        key = rollout_key(policy_dir if policy else None, monitor_dir)
        root = Path("runs") / "study" / task / slug(encoder.identity) / key
        return StudySetup(
            task,
            encoder,
            Controller(policy),
            monitor,
            monitor_dir,
            root,
            controller,
            policy_dir if policy else None,
        )

    def collect(
        self,
        scenario: str,
        first_seed: int,
        count: int,
        want_success: bool,
        attempts: int,
    ) -> tuple[list[Rollout], list[Rollout]]:
        """Rollouts of `task/scenario` with the wanted outcome until `count`, trying at most
        `attempts` seeds from `first_seed` and reusing saved ones; returns them and the tried
        rollouts of the other outcome, with their joint scores (`Rollout.add_joint`). Missing
        rollouts run in `self.workers` processes (kept until `close()`), each on one thread, so
        that they do not depend on how many run at once; those computed ahead of the need are
        saved too, for a later, larger run."""
        name = f"{self.task}/{scenario}"
        scales = self.scales
        folder = self.root / "rollouts" / name.replace("/", "__")
        seeds = range(first_seed, first_seed + attempts)
        missing = ((name, seed) for seed in seeds if not (folder / f"{seed}.npz").exists())

        def keep_for_later(rollout: Rollout) -> None:  # computed ahead, not needed this time
            rollout.save(folder / f"{rollout.seed}.npz")

        fresh = (
            ordered_map(self._workers(), _study_rollout, missing, 2 * self.workers, keep_for_later)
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
                    path = folder / f"{seed}.npz"
                    if path.exists():
                        rollout = Rollout.load(path)
                    else:
                        rollout = next(fresh)
                        assert rollout.seed == seed, (rollout.seed, seed)
                        rollout.save(path)
                    rollout.add_joint(scales)
                    if rollout.success == want_success:
                        kept.append(rollout)
                        bar.update(1)
                    else:
                        others.append(rollout)
        finally:
            fresh.close()
        return kept, others

    def spec(self) -> StudySpec:
        return StudySpec(
            self.task,
            self.encoder.spec,
            self.controller_name,
            self.policy_dir,
            self.monitor_dir,
        )

    def _workers(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = spawn_pool(self.workers, _start_study_worker, (self.spec(),))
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
                yield policy_rollout(scenario, seed, self.controller, self.encoder, self.monitor)
        finally:
            scenario.close()


@dataclass(frozen=True)
class StudySpec:
    """What a worker process needs to build the same `StudySetup` (plain, picklable data)."""

    task: str
    encoder: tuple[str, Path | None]
    controller: str
    policy_dir: Path | None
    monitor_dir: Path

    def build(self) -> StudySetup:
        encoder = Encoder.from_spec(self.encoder)
        return StudySetup.build(
            self.task, encoder, self.controller, self.policy_dir, self.monitor_dir
        )


_worker_setup: StudySetup | None = None
_worker_scenarios: dict[str, Scenario] = {}


def _start_study_worker(spec: StudySpec) -> None:
    global _worker_setup
    torch.set_num_threads(1)
    _worker_setup = replace(spec.build(), workers=1)


def _study_rollout(item: tuple[str, int]) -> Rollout:
    """One rollout `(scenario name, seed)` in a worker process."""
    assert _worker_setup is not None, "study worker not started"
    name, seed = item
    if name not in _worker_scenarios:
        _worker_scenarios[name] = Scenario(name)
    setup = _worker_setup
    return policy_rollout(
        _worker_scenarios[name], seed, setup.controller, setup.encoder, setup.monitor
    )


def thresholds_path(monitor_dir: Path, controller: str) -> Path:
    """Thresholds are calibrated per controller: rollouts of the policy and of the expert differ."""
    return monitor_dir / f"thresholds_{controller}.json"


def stale_thresholds(path: Path, policy_dir: Path | None, monitor_dir: Path) -> str | None:
    """Why the thresholds at `path` do not hold for the policy (None: the expert) and monitor
    weights now in their folders, or None when they do: a policy or monitor retrained after
    the calibration makes its thresholds meaningless."""
    if not path.exists():
        return "none calibrated yet"
    calibrated = json.loads(path.read_text()).get("rollouts")
    if calibrated is None:
        return f"{path} does not say which rollouts it was calibrated on"
    current = rollout_key(policy_dir, monitor_dir)
    if calibrated != current:
        return f"{path} was calibrated on rollouts {calibrated}, the weights now give {current}"
    if "scales" not in json.loads(path.read_text()):
        return f"{path} has no threshold for both views together (calibrated before they had one)"
    return None


def calibrate_run(setup: StudySetup, episodes: int, alpha: float = ALPHA) -> Path:
    """Thresholds from `episodes` successful rollouts, stored beside the monitor."""
    calibration, failed = setup.collect("nominal", CALIBRATION_SEEDS, episodes, True, 4 * episodes)
    if len(calibration) < episodes:
        raise RuntimeError(
            f"only {len(calibration)} of {len(calibration) + len(failed)} rollouts succeeded; "
            f"need {episodes}"
        )
    out = thresholds_path(setup.monitor_dir, setup.controller_name)
    record = {
        "alpha": alpha,
        "episodes": episodes,
        "encoder": setup.encoder.identity,
        "rollouts": setup.root.name,
        "thresholds": thresholds_from(calibration, alpha),
        "scales": setup.scales,
    }
    out.write_text(json.dumps(record, indent=2))
    return out


@dataclass
class StudyRollouts:
    """A study's rollouts: calibration and held-out successes, the failed rollouts per failure
    mode with how many were run, how many nominal seeds the calibration set took, and the
    held-out nominal seeds the controller (policy or expert) failed on its own (none injected)."""

    calibration: list[Rollout]
    held_out: list[Rollout]
    failures: dict[str, tuple[list[Rollout], int]]
    calibration_tried: int
    nominal_failed: list[Rollout]

    @property
    def held_out_tried(self) -> int:
        """How many held-out nominal seeds were run for the held-out successes."""
        return len(self.held_out) + len(self.nominal_failed)

    @property
    def failed(self) -> list[Rollout]:
        return [r for rollouts, _ in self.failures.values() for r in rollouts]

    @staticmethod
    def gather(setup: StudySetup, per_mode: int, nominal: int, calibration: int) -> StudyRollouts:
        """The saved rollouts of the study, running those that are missing."""
        cal, cal_failed = setup.collect(
            "nominal", CALIBRATION_SEEDS, calibration, True, 4 * calibration
        )
        held, held_failed = setup.collect("nominal", NOMINAL_SEEDS, nominal, True, 4 * nominal)
        cal_tried = len(cal) + len(cal_failed)
        if len(cal) < calibration:
            raise RuntimeError(
                f"only {len(cal)} of {cal_tried} rollouts succeeded; need {calibration}"
            )
        failures = {}
        for k, mode in enumerate(failure_names(setup.task)):
            failed, succeeded = setup.collect(
                mode, FAILURE_SEEDS + 10_000 * k, per_mode, False, 2 * per_mode
            )
            failures[mode] = (failed, len(failed) + len(succeeded))
        return StudyRollouts(cal, held, failures, cal_tried, held_failed)

    @staticmethod
    def stored(setup: StudySetup, per_mode: int, nominal: int, calibration: int) -> StudyRollouts:
        """The saved rollouts of the study, for a script that only reads them: a missing one is
        run in this process, on one core, instead of in a pool of workers."""
        setup.workers = 1
        with setup:
            return StudyRollouts.gather(setup, per_mode, nominal, calibration)


def study_offline_run(
    setup: StudySetup, per_mode: int, nominal: int, calibration: int, alpha: float = ALPHA
) -> Path:
    """Table I and the Fig. 3 analog for one task, in `setup.root`."""
    study = StudyRollouts.gather(setup, per_mode, nominal, calibration)
    thresholds = thresholds_from(study.calibration, alpha)
    write_table(setup.root, setup.task, setup.encoder, alpha, thresholds, study)
    plot_traces(setup.root / "wrist_traces.png", study.calibration, study.failures, thresholds)
    return setup.root


def write_table(
    root: Path,
    task: str,
    encoder: Encoder,
    alpha: float,
    thresholds: dict[str, dict[str, float]],
    study: StudyRollouts,
) -> None:
    """`table.md/.csv` (detected/total per failure mode and the summary rows, per scorer and
    view) and `time_to_detection.md/.csv` (median seconds from onset to alarm per mode).

    A rollout counts as detected when its score exceeds the threshold at least once (the paper's
    rule, also before the onset); the time to detection counts only alarms at or after it. The
    nominal seeds the controller failed on its own get their own row, left out of FDR and FAR."""
    cal, held, failures = study.calibration, study.held_out, study.failures
    pairs = [(s, v) for s in SCORERS for v in MONITOR_VIEWS]
    header = ["failure mode"] + [f"{s} {v}" for s, v in pairs]

    def detected(rollouts: list[Rollout], pair: tuple[str, str]) -> int:
        return sum(r.peak(*pair) > thresholds[pair[0]][pair[1]] for r in rollouts)

    def median_ttd(rollouts: list[Rollout], pair: tuple[str, str]) -> str:
        steps = [r.steps_to_alarm(*pair, thresholds[pair[0]][pair[1]]) for r in rollouts]
        known = [k for k in steps if k is not None]
        return f"{np.median(known) * CONTROL_PERIOD:.1f} s ({len(known)})" if known else "-"

    failed = [r for rollouts, _ in failures.values() for r in rollouts]
    rows = [
        [f"{mode} ({len(rollouts)} failed of {attempted} run)"]
        + [f"{detected(rollouts, p)}/{len(rollouts)}" for p in pairs]
        for mode, (rollouts, attempted) in failures.items()
    ]
    own = study.nominal_failed
    rows.append(
        [
            f"nominal, failed by itself (no failure injected; {len(own)} of "
            f"{study.held_out_tried} run)"
        ]
        + [f"{detected(own, p)}/{len(own)}" for p in pairs]
    )
    alarms = {p: detected(held, p) for p in pairs}
    rows.append(["no failure (false alarms)"] + [f"{alarms[p]}/{len(held)}" for p in pairs])
    rows.append(
        ["FAR, 95% upper bound (Clopper-Pearson)"]
        + [f"{100 * rate_upper_bound(alarms[p], len(held)):.1f}%" if held else "-" for p in pairs]
    )
    rows.append(
        ["FDR overall"] + [f"{100 * detected(failed, p) / max(len(failed), 1):.1f}%" for p in pairs]
    )
    rows.append(["median time to detection (rollouts)"] + [median_ttd(failed, p) for p in pairs])
    rows.append(
        ["AUROC, failed vs held-out peaks"]
        + [
            f"{auroc([r.peak(*p) for r in held], [r.peak(*p) for r in failed]):.3f}"
            if held and failed
            else "-"
            for p in pairs
        ]
    )
    identity = f"Encoder: {encoder.identity}" + (
        ""
        if encoder.pretrained
        else " (no pretrained DINOv2 weights: seeded random initialisation)"
    )
    title = [
        f"# Offline failure detection: {task}",
        "",
        identity,
        f"Calibration: {len(cal)} successful rollouts (of {study.calibration_tried} run), "
        f"alpha = {alpha}; held-out successes: {len(held)} (of {study.held_out_tried} run).",
    ]
    write_tables(root / "table", title, header, rows)
    ttd_rows = [
        [mode] + [median_ttd(rollouts, p) for p in pairs]
        for mode, (rollouts, _) in failures.items()
    ]
    ttd_title = [
        f"# Time to detection: {task}",
        "",
        identity,
        "Median seconds from the failure's onset to the first score above the threshold at or "
        "after it (in brackets: how many rollouts have both); rollouts that failed before the "
        "failure was injected have no onset and are left out.",
    ]
    write_tables(root / "time_to_detection", ttd_title, header, ttd_rows)


def plot_traces(path: Path, cal: list[Rollout], failures: dict, thresholds: dict) -> None:  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SCORERS), figsize=(4 * len(SCORERS), 3.2))
    for ax, scorer in zip(axes, SCORERS, strict=True):
        for r in cal:
            ax.plot(r.scores[scorer]["wrist"], "b--", lw=0.8, alpha=0.6)
        for rollouts, _ in failures.values():
            for r in rollouts[:2]:
                ax.plot(r.scores[scorer]["wrist"], "r-", lw=1.0, alpha=0.8)
        ax.axhline(thresholds[scorer]["wrist"], color="gray", ls="-.")
        ax.set_title(f"{scorer} (wrist)")
        ax.set_xlabel("step")
        ax.set_yscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


ABLATIONS = ("action", "horizon")


def rescored_peaks(models: MonitorModels, rollout: Rollout, scorer: str) -> dict[str, float]:
    """Peak score per view of a stored rollout, scored again with `models` (the default solver;
    batch scoring gives the `OnlineMonitor`'s scores, tested) without simulating it again."""
    score = make_scorer(scorer, models, SolverConfig())
    actions = torch.from_numpy(rollout.actions)
    return {
        v: float(
            np.nanmax(batch_scores(score, v, torch.from_numpy(rollout.latents[v]), actions).numpy())
        )
        for v in CAMERA_NAMES
    }


def monitor_demo_latents(
    setup: StudySetup, first: int | None = None
) -> tuple[dict[str, torch.Tensor], torch.Tensor, np.ndarray]:
    """The demonstrations the setup's monitor was trained on (all, or the `first` episodes),
    through its frozen VAEs: latents `{view: (N, H, W, Z)}`, actions `(N, A)` and the episode of
    every frame `(N,)`."""
    from monitor.train import demo_latents

    meta = json.loads((setup.monitor_dir / "monitor.json").read_text())
    dataset = open_dataset(Path(meta["demonstrations"]))
    cache = encode_dataset(dataset, setup.encoder)
    actions, episodes = demo_actions(dataset)
    frames = np.isin(episodes, np.unique(episodes)[:first]) if first else slice(None)
    features = {v: np.asarray(x[frames]) for v, x in cache.views.items()}
    latents = demo_latents(setup.monitor.models.vaes, features)
    return latents, torch.from_numpy(actions[frames]), episodes[frames]


def ablation_run(
    setup: StudySetup,
    kind: str,
    per_mode: int,
    nominal: int,
    calibration: int,
    alpha: float = ALPHA,
    train: MonitorTrainConfig | None = None,
) -> Path:
    """The paper's ablations (`action`: conditioning modes; `horizon`: K = 1..4): retrain the
    world model per variant on the same demonstrations and rescore the study's stored rollouts
    with WM-NC. The variant the monitor was trained as, with the same training config, is the
    monitor's own world model (its row matches `table.md`). Writes `ablation_<kind>.md` and
    `.csv` into the study folder."""
    if kind not in ABLATIONS:
        raise ValueError(f"unknown ablation {kind!r}; valid: {', '.join(ABLATIONS)}")

    from monitor.train import train_world_model
    from monitor.world_model import CONDITIONING_MODES

    study = StudyRollouts.gather(setup, per_mode, nominal, calibration)
    cal, held, failed = study.calibration, study.held_out, study.failed
    models = setup.monitor.models
    latents, actions, episodes = monitor_demo_latents(setup)
    base = models.world_model.config
    variants = (
        [replace(base, conditioning=m) for m in CONDITIONING_MODES]
        if kind == "action"
        else [replace(base, horizon=k) for k in (1, 2, 3, 4)]
    )
    train = train or MonitorTrainConfig()
    trained_as = json.loads((setup.monitor_dir / "monitor.json").read_text())["train"]
    header = ["variant", "world model", "FDR fixed", "FDR wrist", "FAR fixed", "FAR wrist"]
    everything = (*cal, *held, *failed)
    rows = []
    for variant in variants:
        if variant == base and asdict(train) == trained_as:
            source = "the monitor's (scores as stored)"
            peaks = {id(r): {v: r.peak("wm-nc", v) for v in CAMERA_NAMES} for r in everything}
        else:
            rng = np.random.default_rng(train.seed)
            world_model, _ = train_world_model(latents, actions, episodes, variant, train, rng)
            source = f"retrained ({train.world_model_steps} steps, seed {train.seed})"
            variant_models = replace(models, world_model=world_model)
            peaks = {
                id(r): rescored_peaks(variant_models, r, "wm-nc")
                for r in tqdm(
                    everything,
                    desc=f"rescoring {variant.conditioning} K={variant.horizon}",
                    unit="rollout",
                )
            }
        limit = {
            v: conformal_threshold([peaks[id(r)][v] for r in cal], alpha) for v in CAMERA_NAMES
        }

        def rate(rollouts: list[Rollout], view: str, peaks=peaks, limit=limit) -> float:  # type: ignore[no-untyped-def]
            return (
                100
                * sum(peaks[id(r)][view] > limit[view] for r in rollouts)
                / max(len(rollouts), 1)
            )

        name = (
            f"conditioning={variant.conditioning}" if kind == "action" else f"K={variant.horizon}"
        )
        rows.append(
            [
                name,
                source,
                *(f"{rate(failed, v):.1f}%" for v in CAMERA_NAMES),
                *(f"{rate(held, v):.1f}%" for v in CAMERA_NAMES),
            ]
        )
    title = [
        f"# Ablation ({kind}) of WM-NC: {setup.task}",
        "",
        f"Encoder: {setup.encoder.identity}; {len(cal)} calibration, {len(held)} held-out "
        f"successes, {len(failed)} failed rollouts; alpha = {alpha}.",
    ]
    write_tables(setup.root / f"ablation_{kind}", title, header, rows)
    return setup.root
