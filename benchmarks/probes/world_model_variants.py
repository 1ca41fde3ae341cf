"""Detect sooner with the world model's other horizons, or with the arm's measured state, and does
a world model trained on the policy's DART demonstrations detect as well? WM-NC world models
retrained beside the monitor's own, rescoring a stored offline study (issue 54: "the combination
of the world model's horizons K = 1..4", "the world model conditioned on the measured state";
issue 51: "one demonstration set for the policy and the monitor").

    .venv/bin/python benchmarks/probes/world_model_variants.py --task ring_over_post
        --policy expert [--variants K=1,K=2,K=3,K=4,state,dart] [--per-mode 10] [--nominal 20]
        [--calibration 19] [--view wrist] [--alpha 0.05] [--encoder dinov2_vits14] [--keep DIR]
        [--steps N] [--plot PATH] [--threads 2]

The variants (`VARIANTS`): `K=1`, `K=2`, `K=3` the horizon, trained on the monitor's
demonstrations; `K=4` the monitor's own world model trained again (with `--steps`: the FDR
against the world model's training length); `state` conditioned on the measured joints and jaw of
each step beside its action (K = 4); `dart` K = 4 trained on the policy's DART demonstrations
(their executed actions, their frames through the monitor's frozen VAEs, so the stored latents
stay valid).

Reads the study's stored rollouts (`twin study offline` with the same options must have run;
nothing is simulated). Each variant trains with the monitor's own training settings
(`monitor.json`; `--steps` sets the world model's steps) and is kept in `--keep` (unset:
`runs/probes/world_model_variants/<task>/<encoder>/`), so a second run rescores without training.
Every variant's scores are progress-normalised on the study's reference successes, as `twin
calibrate` normalises the monitor's. Rows (as `alarm_statistics.py` evaluates them, each alone and
beside the tracking channel): the monitor's K = 4 (its stored scores), each variant, and with K =
1, 2, 3 all there their combination `max K=1..4` (each step's largest normalised score over the
four horizons: a causal statistic fixed before calibration, so one conformal threshold keeps the
guarantee).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from alarm_statistics import Series, plot, print_rows, tracked_rows
from stored_study import open_stored_study, stored_study_parser
from tqdm import tqdm

from lab.data.datasets import open_dataset
from lab.paths import file_digest, policy_demos, slug
from lab.rollouts.progress import monitor_demo_latents
from lab.rollouts.setup import StudySetup
from lab.rollouts.store import Rollout, rollout_scores
from monitor.artifacts import WEIGHTS as MONITOR_WEIGHTS
from monitor.normalise import Normalisation
from monitor.train import MonitorTrainConfig, train_world_model
from monitor.world_model import FlowWorldModel
from twin.constants import CAMERA_NAMES, OBS_STATE


@dataclass(frozen=True)
class Variant:
    """A world model beside the monitor's: its horizon, whether each step's measured state
    conditions it beside the action, whether it trains on the policy's demonstrations."""

    horizon: int = 4
    with_state: bool = False
    policy_demos: bool = False


VARIANTS = {
    "K=1": Variant(horizon=1),
    "K=2": Variant(horizon=2),
    "K=3": Variant(horizon=3),
    "K=4": Variant(),
    "state": Variant(with_state=True),
    "dart": Variant(policy_demos=True),
}
MONITOR = "K=4 (the monitor's)"
COMBINED = "max K=1..4"


def conditioning(actions: np.ndarray, states: np.ndarray | None, with_state: bool) -> np.ndarray:
    """`(T, A)` what a variant's world model is conditioned on at each step: the `actions`
    `(T, 7)`, and the measured `states` `(T, 7)` beside them for a state-conditioned one."""
    if not with_state:
        return actions
    if states is None:
        raise ValueError("a state-conditioned world model needs the measured states")
    return np.concatenate([actions, states], axis=1).astype(np.float32)


def looked_up(by: dict[int, np.ndarray]) -> Series:
    """The series of a rollout from `by`, keyed by the rollout's `id`."""
    return lambda r: by[id(r)]


def variant_demos(setup: StudySetup, variant: Variant) -> Path:
    """The demonstrations a variant trains on: the policy's, or the monitor's own."""
    meta = json.loads((setup.monitor_dir / "monitor.json").read_text())
    return policy_demos(setup.task) if variant.policy_demos else Path(meta["demonstrations"])


def demonstrations(
    setup: StudySetup, demos: Path
) -> tuple[dict[str, torch.Tensor], np.ndarray, np.ndarray, np.ndarray]:
    """The demonstrations in `demos`: latents through the monitor's VAEs `{view: (N, H, W, Z)}`,
    executed actions `(N, 7)`, measured states `(N, 7)` and the episodes `(N,)`."""
    latents, actions, episodes = monitor_demo_latents(
        setup.monitor_dir, setup.encoder, setup.models.vaes, demos
    )
    table = open_dataset(demos).hf_dataset.select_columns([OBS_STATE])
    states = np.asarray(table.with_format("numpy")[:][OBS_STATE], np.float32)
    return latents, actions.numpy(), states, episodes


def trained_variants(
    setup: StudySetup, names: list[str], keep: Path, train: MonitorTrainConfig
) -> dict[str, FlowWorldModel]:
    """The world models of the variants `names`, read from `keep` where one of the same config,
    demonstrations, training and monitor weights is there, else trained and kept."""
    base = setup.models.world_model.config
    digest = file_digest(setup.monitor_dir / MONITOR_WEIGHTS)
    keep.mkdir(parents=True, exist_ok=True)
    models = {}
    loaded: dict[Path, tuple] = {}  # demonstrations read once for every variant trained on them
    for name in names:
        variant = VARIANTS[name]
        width = base.action_dim * (2 if variant.with_state else 1)
        config = replace(base, horizon=variant.horizon, action_dim=width)
        path = keep / f"{slug(name)}.pt"
        meta = json.loads(
            json.dumps(
                {
                    "variant": asdict(variant),
                    "config": asdict(config),
                    "train": asdict(train),
                    "monitor": digest,
                }
            )
        )
        if path.exists():
            saved = torch.load(path, weights_only=False)
            if saved["meta"] == meta:
                model = FlowWorldModel(config)
                model.load_state_dict(saved["state"])
                models[name] = model.eval()
                print(f"{name}: kept in {path}", flush=True)
                continue
        demos = variant_demos(setup, variant)
        if demos not in loaded:
            loaded[demos] = demonstrations(setup, demos)
        latents, actions, states, episodes = loaded[demos]
        conditioned = torch.from_numpy(conditioning(actions, states, variant.with_state))
        print(f"{name}: training ({train.world_model_steps} steps)", flush=True)
        model, _ = train_world_model(
            latents, conditioned, episodes, config, train, np.random.default_rng(train.seed)
        )
        torch.save({"meta": meta, "state": model.state_dict()}, path)
        models[name] = model.eval()
    return models


def main() -> None:
    parser = stored_study_parser(__doc__.splitlines()[0])
    parser.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated")
    parser.add_argument("--view", default="wrist", choices=CAMERA_NAMES)
    parser.add_argument("--keep", type=Path, help="where the retrained world models are kept")
    parser.add_argument("--steps", type=int, help="world-model steps (unset: the monitor's)")
    parser.add_argument("--plot", type=Path, help="a PNG of the times to detection per mode")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    encoder, setup, study = open_stored_study(args)
    setup.reference = args.calibration  # as the study fits its normalisations
    trained_as = json.loads((setup.monitor_dir / "monitor.json").read_text())["train"]
    train = MonitorTrainConfig(**trained_as)
    if args.steps is not None:
        train = replace(train, world_model_steps=args.steps)
    keep = args.keep or Path("runs/probes/world_model_variants") / args.task / slug(
        encoder.identity
    )
    names = args.variants.split(",")
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        parser.error(f"unknown variants {unknown}; valid: {', '.join(VARIANTS)}")
    variants = trained_variants(setup, names, keep, train)
    references = setup.normalised_references()  # the union is fitted on their series too
    everything = [*study.calibration, *study.held_out, *study.failed, *references]
    series: dict[str, dict[int, np.ndarray]] = {
        MONITOR: {id(r): r.view_scores("wm-nc", args.view, "progress") for r in everything}
    }
    with torch.inference_mode():
        for name, model in variants.items():
            models = replace(setup.models, world_model=model)
            with_state = VARIANTS[name].with_state

            def raw(r: Rollout, models=models, with_state=with_state) -> dict[str, np.ndarray]:  # type: ignore[no-untyped-def]
                inputs = conditioning(r.actions, r.states, with_state)
                return rollout_scores(models, r.latents, inputs, ["wm-nc"])["wm-nc"]

            raws = {
                id(r): raw(r) for r in tqdm(everything, desc=f"rescoring {name}", unit="rollout")
            }
            fitted = [(raws[id(r)], r.progress) for r in references]
            norm = Normalisation.fit("progress", fitted, CAMERA_NAMES)
            series[name] = {
                id(r): norm.normalised(args.view, raws[id(r)][args.view], r.progress)
                for r in everything
            }
    horizons = ["K=1", "K=2", "K=3", MONITOR]
    if all(k in series for k in horizons):
        series[COMBINED] = {
            key: np.fmax.reduce([series[k][key] for k in horizons]) for key in series[MONITOR]
        }
    views = {name: looked_up(by) for name, by in series.items()}
    rows, times = tracked_rows(study, views, references, args.alpha)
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
