"""Would a threshold that follows the task's phases detect more? The paper's episode-level
threshold against one on scores divided by the demonstrations' per-step median.

    .venv/bin/python benchmarks/probes/monitor_step_threshold.py --task needle_pickup
        [--policy expert]
        [--per-mode 10] [--nominal 20] [--calibration 19] [--scorer wm-nc] [--demos 50]
        [--encoder dinov2_vits14] [--encoder-weights PATH]

Reads a stored study (`twin study offline` with the same `--policy`, `--per-mode` and
`--nominal` must have run; nothing is simulated). Scores the first `--demos` demonstrations the
monitor was trained on with `--scorer`, takes the median score of every control step over them
(`m_t`, `(T,)`; steps past the longest demonstration use its last value), and compares two rules,
each calibrated by the conformal threshold on the calibration successes' episode peaks: `peak`
(the paper's: the largest `s_t`) and `per-step` (the largest `s_t / m_t`). The normaliser is
fitted on the demonstrations, not on the calibration rollouts, so the calibration and a test
rollout stay exchangeable and the false-alarm guarantee holds for both rules. Prints, per rule and
view, the false alarms on the held-out successes, the detections per failure mode and the FDR.
Nothing is written.
"""

from __future__ import annotations

import platform
import warnings

import numpy as np
import torch
from stored_study import open_stored_study, stored_study_parser
from tqdm import tqdm

from lab.rollouts.progress import monitor_demo_latents
from lab.rollouts.setup import StudySetup
from lab.rollouts.store import Rollout
from lab.tables import markdown_table
from monitor.calibration import conformal_threshold
from monitor.scoring import SolverConfig, batch_scores, make_scorer
from twin.constants import CAMERA_NAMES


def step_medians(setup: StudySetup, scorer: str, demos: int) -> dict[str, np.ndarray]:
    """Per view, the median score of every control step `(T,)` over the first `demos`
    demonstrations (NaN where no window is full yet)."""
    latents, actions, episodes = monitor_demo_latents(
        setup.monitor_dir, setup.encoder, setup.models.vaes
    )
    score = make_scorer(scorer, setup.models, SolverConfig())
    chosen = np.unique(episodes)[:demos]
    traces: dict[str, list[np.ndarray]] = {v: [] for v in CAMERA_NAMES}
    for episode in tqdm(chosen, desc="scoring demonstrations", unit="episode"):
        frames = torch.from_numpy(np.flatnonzero(episodes == episode))
        for v in CAMERA_NAMES:
            trace = batch_scores(score, v, latents[v][frames], actions[frames]).numpy()
            traces[v].append(trace)
    longest = max(len(t) for t in traces[CAMERA_NAMES[0]])
    out = {}
    for v in CAMERA_NAMES:
        padded = np.full((len(traces[v]), longest), np.nan)
        for i, trace in enumerate(traces[v]):
            padded[i, : len(trace)] = trace
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN steps before a full window
            out[v] = np.nanmedian(padded, axis=0)
    return out


def ratio_peak(rollout: Rollout, scorer: str, view: str, medians: np.ndarray) -> float:
    """The largest `s_t / m_t` of a rollout (`m_t` held at its last value past its end)."""
    scores = rollout.scores[scorer][view]
    steps = np.minimum(np.arange(len(scores)), len(medians) - 1)
    return float(np.nanmax(scores / medians[steps]))


def main() -> None:
    parser = stored_study_parser(__doc__.splitlines()[0])
    parser.add_argument("--demos", type=int, default=50)
    args = parser.parse_args()
    torch.set_num_threads(2)
    encoder, setup, study = open_stored_study(args)
    medians = step_medians(setup, args.scorer, args.demos)
    modes = list(study.failures)
    header = ["rule", "view", "false alarms", *modes, "FDR"]
    rows = []
    for rule in ("peak", "per-step"):
        for v in CAMERA_NAMES:

            def peak(r: Rollout, v: str = v, rule: str = rule) -> float:
                if rule == "peak":
                    return r.peak(args.scorer, v)
                return ratio_peak(r, args.scorer, v, medians[v])

            threshold = conformal_threshold(
                np.array([peak(r) for r in study.calibration]), args.alpha
            )
            alarms = sum(peak(r) > threshold for r in study.held_out)
            found = {m: sum(peak(r) > threshold for r in study.failures[m][0]) for m in modes}
            total = sum(len(study.failures[m][0]) for m in modes)
            rows.append(
                [
                    rule,
                    v,
                    f"{alarms}/{len(study.held_out)}",
                    *(f"{found[m]}/{len(study.failures[m][0])}" for m in modes),
                    f"{100 * sum(found.values()) / max(total, 1):.1f}%",
                ]
            )
    print(f"machine: {platform.node()}, torch threads {torch.get_num_threads()}")
    print(
        f"encoder {encoder.identity}; {args.task}, {args.policy} rollouts, {args.scorer}, "
        f"alpha {args.alpha}; per-step medians over {args.demos} demonstrations\n"
    )
    print("\n".join(markdown_table(header, rows)))


if __name__ == "__main__":
    main()
