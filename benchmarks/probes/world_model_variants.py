"""Detect sooner with the world model's other horizons, or with the arm's measured state? WM-NC
world models retrained at K = 1, 2, 3 and one conditioned on the measured joints as well as the
action (K = 4), each on the monitor's own demonstrations, rescoring a stored offline study (issue
54: "the combination of the world model's horizons K = 1..4" and "the world model conditioned on
the measured state").

    .venv/bin/python benchmarks/probes/world_model_variants.py --task ring_over_post
        --policy expert [--per-mode 10] [--nominal 20] [--calibration 19] [--view wrist]
        [--alpha 0.05] [--encoder dinov2_vits14] [--keep DIR] [--steps N] [--plot PATH]

Reads the study's stored rollouts (`twin study offline` with the same options must have run;
nothing is simulated). Each variant trains with the monitor's own training settings
(`monitor.json`; `--steps` shortens them, for a smoke run) and is kept in `--keep` (unset:
`runs/probes/world_model_variants/<task>/<encoder>/`), so a second run rescores without training.
Every variant's scores are progress-normalised on the study's reference successes, as `twin
calibrate` normalises the monitor's. Rows (as `alarm_statistics.py` evaluates them, each alone and
beside the tracking channel): the monitor's K = 4 (its stored scores), K = 1, 2, 3, their
combination `max K=1..4` (each step's largest normalised score over the four horizons: a causal
statistic fixed before calibration, so one conformal threshold keeps the guarantee), and the
state-conditioned K = 4.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
from alarm_statistics import Series, arm_channel, plot, print_rows, tracked_rows
from stored_study import open_stored_study, stored_study_parser
from tqdm import tqdm

from lab.data.datasets import open_dataset
from lab.paths import file_digest, slug
from lab.rollouts.progress import monitor_demo_latents
from lab.rollouts.setup import StudySetup
from lab.rollouts.store import Rollout, rollout_scores
from monitor.artifacts import WEIGHTS as MONITOR_WEIGHTS
from monitor.calibration import conformal_threshold
from monitor.normalise import Normalisation
from monitor.train import MonitorTrainConfig, train_world_model
from monitor.world_model import FlowWorldModel
from twin.constants import CAMERA_NAMES, OBS_STATE

STATE = "state-conditioned K=4"
"""The variant whose action chunk carries each step's measured joints and jaw beside the action."""


def conditioning(r: Rollout, with_state: bool) -> np.ndarray:
    """`(T, A)` what a variant's world model is conditioned on at each step of `r`: the action,
    and the measured state `(T, 7)` beside it for the state-conditioned one."""
    if not with_state:
        return r.actions
    if r.states is None:
        raise ValueError(f"rollout {r.scenario} {r.seed} keeps no measured states")
    return np.concatenate([r.actions, r.states], axis=1).astype(np.float32)


def looked_up(by: dict[int, np.ndarray]) -> Series:
    """The series of a rollout from `by`, keyed by the rollout's `id`."""
    return lambda r: by[id(r)]


def demo_states(setup: StudySetup) -> torch.Tensor:
    """`(N, 7)` the measured state of every frame of the monitor's demonstrations."""
    meta = json.loads((setup.monitor_dir / "monitor.json").read_text())
    table = open_dataset(Path(meta["demonstrations"])).hf_dataset.select_columns([OBS_STATE])
    return torch.from_numpy(np.asarray(table.with_format("numpy")[:][OBS_STATE], np.float32))


def trained_variants(
    setup: StudySetup, keep: Path, train: MonitorTrainConfig
) -> dict[str, FlowWorldModel]:
    """The retrained world models by row name, read from `keep` where one of the same config,
    training and monitor weights is there, else trained and kept."""
    base = setup.models.world_model.config
    action_dim = base.action_dim
    wanted = {f"K={k}": (replace(base, horizon=k), False) for k in (1, 2, 3)}
    wanted[STATE] = (replace(base, action_dim=2 * action_dim), True)
    digest = file_digest(setup.monitor_dir / MONITOR_WEIGHTS)
    keep.mkdir(parents=True, exist_ok=True)
    inputs: tuple | None = None
    models = {}
    for name, (config, with_state) in wanted.items():
        path = keep / f"{slug(name)}.pt"
        meta = {"config": asdict(config), "train": asdict(train), "monitor": digest}
        if path.exists():
            saved = torch.load(path, weights_only=False)
            if saved["meta"] == json.loads(json.dumps(meta)):
                model = FlowWorldModel(config)
                model.load_state_dict(saved["state"])
                models[name] = model.eval()
                print(f"{name}: kept in {path}", flush=True)
                continue
        if inputs is None:
            latents, actions, episodes = monitor_demo_latents(
                setup.monitor_dir, setup.encoder, setup.models.vaes
            )
            inputs = (latents, actions, episodes, demo_states(setup))
        latents, actions, episodes, states = inputs
        conditioned = torch.cat([actions, states], dim=1) if with_state else actions
        print(f"{name}: training ({train.world_model_steps} steps)", flush=True)
        model, _ = train_world_model(
            latents, conditioned, episodes, config, train, np.random.default_rng(train.seed)
        )
        torch.save({"meta": json.loads(json.dumps(meta)), "state": model.state_dict()}, path)
        models[name] = model.eval()
    return models


def main() -> None:
    parser = stored_study_parser(__doc__.splitlines()[0])
    parser.add_argument("--view", default="wrist", choices=CAMERA_NAMES)
    parser.add_argument("--keep", type=Path, help="where the retrained world models are kept")
    parser.add_argument("--steps", type=int, help="world-model steps (unset: the monitor's)")
    parser.add_argument("--plot", type=Path, help="a PNG of the times to detection per mode")
    args = parser.parse_args()
    torch.set_num_threads(2)
    encoder, setup, study = open_stored_study(args)
    setup.reference = args.calibration  # as the study fits its normalisations
    trained_as = json.loads((setup.monitor_dir / "monitor.json").read_text())["train"]
    train = MonitorTrainConfig(**trained_as)
    if args.steps is not None:
        train = replace(train, world_model_steps=args.steps)
    keep = args.keep or Path("runs/probes/world_model_variants") / args.task / slug(
        encoder.identity
    )
    variants = trained_variants(setup, keep, train)
    references = setup.references()
    for r in references:
        r.track(setup.progress)
    everything = [*study.calibration, *study.held_out, *study.failed]
    series: dict[str, dict[int, np.ndarray]] = {
        "K=4 (the monitor's)": {
            id(r): r.view_scores("wm-nc", args.view, "progress") for r in everything
        }
    }
    with torch.inference_mode():
        for name, model in variants.items():
            models = replace(setup.models, world_model=model)
            with_state = name == STATE

            def raw(r: Rollout, models=models, with_state=with_state) -> dict[str, np.ndarray]:  # type: ignore[no-untyped-def]
                return rollout_scores(models, r.latents, conditioning(r, with_state), ["wm-nc"])[
                    "wm-nc"
                ]

            fitted = [(raw(r), r.progress) for r in tqdm(references, desc=f"{name} references")]
            norm = Normalisation.fit("progress", fitted, CAMERA_NAMES)
            series[name] = {
                id(r): norm.normalised(args.view, raw(r)[args.view], r.progress)
                for r in tqdm(everything, desc=f"rescoring {name}", unit="rollout")
            }
    horizons = ["K=1", "K=2", "K=3", "K=4 (the monitor's)"]
    series["max K=1..4"] = {
        key: np.fmax.reduce([series[k][key] for k in horizons]) for key in series[horizons[-1]]
    }
    views = {
        name: (looked_up(series[name]), lambda p: conformal_threshold(p, args.alpha))
        for name in [*horizons, "max K=1..4", STATE]
    }
    rows, times = tracked_rows(study, views, arm_channel(references, args.alpha))
    title = (
        f"{args.task}, {args.policy} driving, wm-nc {args.view}, progress threshold, alpha "
        f"{args.alpha}; encoder {encoder.identity}; world models {train.world_model_steps} steps"
    )
    print_rows("world model", title, rows, list(study.failures))
    if args.plot:
        plot(args.plot, {k: v for k, v in times.items() if "tracking" not in k}, title)
        print(f"\nplot: {args.plot}")


if __name__ == "__main__":
    main()
