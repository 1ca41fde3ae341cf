"""Does a score react at a failure's onset? Per failure mode of a study: its peak before the
onset and after it, against the threshold.

    .venv/bin/python benchmarks/probes/monitor_onset_scores.py --task needle_pickup
        [--policy expert]
        [--per-mode 10] [--nominal 20] [--calibration 19] [--scorer wm-nc] [--view wrist]
        [--encoder dinov2_vits14] [--encoder-weights PATH]

Reads the study's stored rollouts (`twin study offline` with the same `--policy`,
`--per-mode` and `--nominal` must have run; nothing is simulated or scored again), calibrates the
threshold as the study does, and prints per failure mode, over the failed rollouts whose failure
was injected: the onset steps, the median peak score before the onset and after it, in how many
the peak after exceeds the peak before (the score reacted) and the threshold (detected at or after
the onset), beside the calibration successes' median score over the same steps. Then where in
the calibration successes their peaks lie (control steps). A mode whose scores rise after the
onset but stay below the threshold is missed by the threshold, not by the score. Nothing is
written.
"""

from __future__ import annotations

import platform

import numpy as np
from stored_study import open_stored_study, stored_study_parser

from lab.rollouts.calibration import thresholds_from
from lab.rollouts.store import Rollout
from lab.tables import markdown_table
from twin.constants import CAMERA_NAMES


def before_after(rollout: Rollout, scorer: str, view: str) -> tuple[float, float]:
    """The rollout's peak score before its failure's onset (NaN when there is no full window
    before it) and at or after it."""
    scores = rollout.scores[scorer][view]
    onset = rollout.failure_onset
    before = scores[:onset]
    return (
        float(np.nanmax(before)) if np.isfinite(before).any() else float("nan"),
        float(np.nanmax(scores[onset:])),
    )


def main() -> None:
    parser = stored_study_parser(__doc__.splitlines()[0])
    parser.add_argument("--view", default="wrist", choices=CAMERA_NAMES)
    args = parser.parse_args()
    encoder, setup, study = open_stored_study(args)
    threshold = thresholds_from(study.calibration, args.alpha)[args.scorer][args.view]
    rows = []
    for mode, (failed, _) in study.failures.items():
        injected = [r for r in failed if r.failure_onset >= 0]
        if not injected:
            rows.append([mode, "0", "-", "-", "-", "-", "-", "-"])
            continue
        pairs = np.array([before_after(r, args.scorer, args.view) for r in injected])
        onsets = [r.failure_onset for r in injected]
        lo, hi = min(onsets), max(onsets) + 1
        at_onset = np.concatenate(
            [r.scores[args.scorer][args.view][lo:hi] for r in study.calibration]
        )
        rose = int(np.sum(pairs[:, 1] > pairs[:, 0]))
        known_before = int(np.isfinite(pairs[:, 0]).sum())
        rows.append(
            [
                mode,
                str(len(injected)),
                f"{lo}-{hi - 1}",
                f"{np.nanmedian(at_onset):.0f}" if np.isfinite(at_onset).any() else "-",
                f"{np.nanmedian(pairs[:, 0]):.0f}" if known_before else "-",
                f"{np.median(pairs[:, 1]):.0f} ({pairs[:, 1].min():.0f}-{pairs[:, 1].max():.0f})",
                f"{rose}/{known_before}" if known_before else "-",
                f"{int(np.sum(pairs[:, 1] > threshold))}/{len(injected)}",
            ]
        )
    peak_steps = [int(np.nanargmax(r.scores[args.scorer][args.view])) for r in study.calibration]
    peaks = [r.peak(args.scorer, args.view) for r in study.calibration]
    print(f"machine: {platform.node() or 'unknown'}; encoder {encoder.identity}")
    print(
        f"{args.task}, {args.policy} rollouts, {args.scorer} {args.view}: threshold "
        f"{threshold:.0f} (alpha {args.alpha}, {len(peaks)} calibration peaks, median "
        f"{np.median(peaks):.0f}); calibration peaks at steps {min(peak_steps)}-{max(peak_steps)} "
        f"(median {np.median(peak_steps):.0f})\n"
    )
    header = [
        "failure mode",
        "injected",
        "onset steps",
        "successes at those steps (median)",
        "peak before onset (median)",
        "peak after onset (median, range)",
        "after > before",
        "after > threshold",
    ]
    print("\n".join(markdown_table(header, rows)))


if __name__ == "__main__":
    main()
