"""Detect sooner at the same false-alarm guarantee? Every alarm statistic of `monitor.statistics`
(the paper's per-step score, a short running mean, a CUSUM) rescored on a stored offline study.

    .venv/bin/python benchmarks/probes/alarm_statistics.py --task ring_over_post --policy expert
        [--per-mode 10] [--nominal 20] [--calibration 19] [--scorer wm-nc] [--view wrist]
        [--threshold progress] [--alpha 0.05] [--encoder dinov2_vits14] [--encoder-weights PATH]

Reads the study's stored rollouts (`twin study offline` with the same options must have run;
nothing is simulated). Per statistic, the threshold is calibrated exactly as `twin calibrate`
calibrates the score: the conformal threshold of the calibration successes' episode maxima of the
statistic of the `--threshold` kind's normalised scores. Prints, per statistic, the FDR (a failed
rollout whose statistic exceeds the threshold at least once, the paper's rule), the false alarms
on the held-out successes and their mean rate over 1000 random calibration / held-out splits of
all successes, and the median and 90th percentile time to detection per failure mode and over all
(the control steps from the onset to the first alarm at or after it, times the control period,
plus the paper's monitor latency). Nothing is written.
"""

from __future__ import annotations

import platform

import numpy as np
import torch
from stored_study import open_stored_study, stored_study_parser

from lab.defaults import PAPER_LATENCY
from lab.rollouts.store import Rollout
from lab.studies.comparison import SPLITS, split_false_alarms
from lab.tables import markdown_table
from monitor.calibration import conformal_threshold
from monitor.normalise import THRESHOLD_KINDS
from monitor.statistics import STATISTICS, alarm_series
from twin.constants import CONTROL_PERIOD


def seconds_to_alarm(series: np.ndarray, onset: int, threshold: float) -> float | None:
    """Seconds from the onset to the first value above `threshold` at or after it, the monitor's
    latency included; None without an onset or such a value."""
    if onset < 0:
        return None
    above = np.flatnonzero(np.nan_to_num(series, nan=-np.inf) > threshold)
    after = above[above >= onset]
    return float((after[0] - onset) * CONTROL_PERIOD + PAPER_LATENCY) if len(after) else None


def _spread(times: list[float]) -> str:
    if not times:
        return "-"
    return f"{np.median(times):.2f} / {np.percentile(times, 90):.2f} ({len(times)})"


def main() -> None:
    parser = stored_study_parser(__doc__.splitlines()[0])
    parser.add_argument("--view", default="wrist")
    parser.add_argument("--threshold", default="progress", choices=THRESHOLD_KINDS)
    args = parser.parse_args()
    torch.set_num_threads(2)
    encoder, _, study = open_stored_study(args)
    modes = list(study.failures)

    def series(rollout: Rollout, name: str) -> np.ndarray:
        return alarm_series(name, rollout.view_scores(args.scorer, args.view, args.threshold))

    header = ["statistic", "FDR", "false alarms", f"FAR, {SPLITS} splits", "all modes", *modes]
    rows = []
    for name, _ in STATISTICS.items():
        peaks = {
            id(r): float(np.nanmax(series(r, name)))
            for r in [*study.calibration, *study.held_out, *study.failed]
        }
        threshold = conformal_threshold([peaks[id(r)] for r in study.calibration], args.alpha)
        failed = study.failed
        found = sum(peaks[id(r)] > threshold for r in failed)
        alarms = sum(peaks[id(r)] > threshold for r in study.held_out)
        successes = np.array([peaks[id(r)] for r in [*study.calibration, *study.held_out]])
        rates = split_false_alarms(successes, len(study.calibration), args.alpha)
        times = {
            mode: [
                t
                for r in rollouts
                if (t := seconds_to_alarm(series(r, name), r.failure_onset, threshold)) is not None
            ]
            for mode, (rollouts, _) in study.failures.items()
        }
        rows.append(
            [
                name,
                f"{100 * found / max(len(failed), 1):.1f}% ({found}/{len(failed)})",
                f"{alarms}/{len(study.held_out)}",
                f"{rates.mean():.3f} (sd {rates.std():.3f})",
                _spread([t for m in modes for t in times[m]]),
                *(_spread(times[m]) for m in modes),
            ]
        )
    print(f"machine: {platform.node()}, torch threads {torch.get_num_threads()}")
    print(
        f"encoder {encoder.identity}; {args.task}, {args.policy} rollouts, {args.scorer} "
        f"{args.view}, {args.threshold} threshold, alpha {args.alpha}; time to detection: "
        f"median / p90 s (detected), latency {PAPER_LATENCY:.3f} s included\n"
    )
    print("\n".join(markdown_table(header, rows)))


if __name__ == "__main__":
    main()
