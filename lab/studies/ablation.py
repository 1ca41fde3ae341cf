"""The paper's ablations of WM-NC (`twin study offline --ablate action|horizon`): the world model
retrained per variant on the same demonstrations, the study's stored rollouts rescored."""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lab.defaults import ALPHA
from lab.rollouts.progress import monitor_demo_latents
from lab.rollouts.setup import RETRAIN_MONITOR, StudySetup
from lab.rollouts.store import Rollout, rollout_scores
from lab.rollouts.study import StudyRollouts
from lab.stored import read_json
from lab.studies.offline import results_folder
from lab.tables import write_tables
from monitor.calibration import conformal_threshold
from monitor.scoring import MonitorModels
from monitor.train import MonitorTrainConfig
from twin.constants import CAMERA_NAMES

ABLATIONS = ("action", "horizon")


def rescored_peaks(models: MonitorModels, rollout: Rollout, scorer: str) -> dict[str, float]:
    """Peak score per view of a stored rollout, scored again with `models`
    (`lab.rollouts.store.rollout_scores`) without simulating it again."""
    scores = rollout_scores(models, rollout.latents, rollout.actions, [scorer])[scorer]
    return {v: float(np.nanmax(scores[v])) for v in CAMERA_NAMES}


def ablation_run(
    setup: StudySetup,
    kind: str,
    per_mode: int,
    nominal: int,
    calibration: int,
    alpha: float = ALPHA,
    train: MonitorTrainConfig | None = None,
    modes: list[str] | None = None,
) -> Path:
    """The paper's ablations (`action`: conditioning modes; `horizon`: K = 1..4): retrain the
    world model per variant on the same demonstrations and rescore the study's stored rollouts
    with WM-NC. The variant the monitor was trained as, with the same training config, is the
    monitor's own world model (its row matches `table.md`). Writes `ablation_<kind>.md` and
    `.csv` into the study's results folder (`lab.studies.offline.results_folder`)."""
    if kind not in ABLATIONS:
        raise ValueError(f"unknown ablation {kind!r}; valid: {', '.join(ABLATIONS)}")

    from monitor.train import train_world_model
    from monitor.world_model import CONDITIONING_MODES

    study = StudyRollouts.gather(setup, per_mode, nominal, calibration, modes)
    cal, held, failed = study.calibration, study.held_out, study.failed
    models = setup.models
    latents, actions, episodes = monitor_demo_latents(
        setup.monitor_dir, setup.encoder, setup.models.vaes
    )
    base = models.world_model.config
    variants = (
        [replace(base, conditioning=m) for m in CONDITIONING_MODES]
        if kind == "action"
        else [replace(base, horizon=k) for k in (1, 2, 3, 4)]
    )
    train = train or MonitorTrainConfig()
    trained_as = read_json(setup.monitor_dir / "monitor.json", RETRAIN_MONITOR, ("train",))["train"]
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
    root = results_folder(setup, modes)
    write_tables(root / f"ablation_{kind}", title, header, rows)
    return root
