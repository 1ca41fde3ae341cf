"""One scorer on both views at once, two ways: a rollout alarms when either view's score crosses
that view's own threshold, or when the joint score (`twin run --view both`) crosses its one
threshold; against each view alone.

    .venv/bin/python benchmarks/monitor_either_view.py --task ring_over_post [--controller act]
        [--per-mode 10] [--nominal 20] [--calibration 19] [--scorer wm-nc] [--alpha 0.05]
        [--encoder dinov2_vits14] [--encoder-weights PATH]

Reads the study's stored rollouts (`twin study offline` with the same `--controller`,
`--per-mode` and `--nominal` must have run; nothing is simulated or scored again), calibrates each
view's threshold as the study does and prints per failure mode the failed rollouts detected by the
fixed view, the wrist view, either and the joint score, then false alarms on the held-out
successes and FDR. Each view's threshold keeps its false-alarm rate within alpha; either of the
two keeps it within 2 alpha only (a union bound); the joint score's threshold within alpha. Then
every rollout the joint score missed: its onset and its peak per view. Nothing is written.
"""

from __future__ import annotations

import platform

from stored_study import open_stored_study, stored_study_parser

from monitor.calibration import JOINT_VIEW
from twin.constants import CAMERA_NAMES
from twin.monitor_runs import MONITOR_VIEWS, Rollout, thresholds_from
from twin.tables import markdown_table


def alarms(
    rollout: Rollout, scorer: str, thresholds: dict[str, float], views: tuple[str, ...]
) -> bool:
    """Whether any of `views` crosses its threshold anywhere in the rollout (the study's rule)."""
    return any(rollout.peak(scorer, view) > thresholds[view] for view in views)


def main() -> None:
    args = stored_study_parser(__doc__.split("\n\n")[0]).parse_args()
    encoder, setup, study = open_stored_study(args)
    thresholds = thresholds_from(study.calibration, args.alpha)[args.scorer]
    rules = {
        "fixed": ("fixed",),
        "wrist": ("wrist",),
        "either (2 alpha)": tuple(CAMERA_NAMES),
        "both (joint)": (JOINT_VIEW,),
    }
    rows, detected, missed = [], dict.fromkeys(rules, 0), []
    for mode, (rollouts, _) in study.failures.items():
        cells = []
        for name, views in rules.items():
            hits = sum(alarms(r, args.scorer, thresholds, views) for r in rollouts)
            detected[name] += hits
            cells.append(f"{hits}/{len(rollouts)}")
        rows.append([mode, *cells])
        missed += [r for r in rollouts if not alarms(r, args.scorer, thresholds, (JOINT_VIEW,))]
    held = study.held_out
    false = [sum(alarms(r, args.scorer, thresholds, v) for r in held) for v in rules.values()]
    rows.append(["false alarms (held-out successes)", *(f"{f}/{len(held)}" for f in false)])
    total = len(study.failed)
    rows.append(["FDR", *(f"{100 * detected[n] / max(total, 1):.1f}%" for n in rules)])
    print(
        f"\n{args.task}, {setup.root.name}, {args.scorer}, alpha {args.alpha} per view; thresholds "
        + ", ".join(f"{v} {thresholds[v]:.4g}" for v in MONITOR_VIEWS)
        + f"; encoder {encoder.identity}; {platform.node()}"
    )
    print("\n".join(markdown_table(["failure mode", *rules], rows)))
    header = ["missed rollout", "seed", "onset step", *(f"{v} peak" for v in MONITOR_VIEWS)]
    misses = [
        [
            r.scenario,
            r.seed,
            r.failure_onset,
            *(f"{r.peak(args.scorer, v):.4g}" for v in MONITOR_VIEWS),
        ]
        for r in missed
    ]
    print("\n" + "\n".join(markdown_table(header, misses)))


if __name__ == "__main__":
    main()
