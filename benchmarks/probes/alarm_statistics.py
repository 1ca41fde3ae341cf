"""Detect sooner at the same false-alarm guarantee? Every alarm statistic of `monitor.statistics`
(the paper's per-step score, a short running mean, a CUSUM), alone and beside the arm's tracking
channel (`monitor.tracking`, `twin run --tracking on`), rescored on a stored offline study.

    .venv/bin/python benchmarks/probes/alarm_statistics.py --task ring_over_post --policy expert
        [--policy-dir DIR] [--per-mode 10] [--nominal 20] [--calibration 19] [--scorer wm-nc]
        [--view wrist] [--threshold progress] [--alpha 0.05] [--encoder dinov2_vits14]
        [--encoder-weights PATH] [--plot PATH]

Reads the study's stored rollouts (`twin study offline` with the same options must have run;
nothing is simulated). Per statistic, the threshold is calibrated exactly as `twin calibrate`
calibrates it: the conformal threshold of the calibration successes' episode maxima of the
statistic of the `--threshold` kind's normalised scores. A `+ tracking` row alarms as `twin run
--tracking on` does, on either the statistic or the tracking score (its scale fitted on the
study's reference successes), the two calibrated as one statistic (`TrackingUnion`, its
surprises fitted on the same reference successes, normalised). Prints, per row, the
FDR (a failed rollout that alarms at least once, the paper's rule), the false alarms on the
held-out successes and their mean rate over 1000 random calibration / held-out splits of all
successes (every channel recalibrated per split), and the median and 90th percentile time to
detection per failure mode and over all (the control steps from the onset to the first alarm at
or after it, times the control period, plus the paper's monitor latency). `--plot` draws the
times to detection per mode and row. Nothing else is written.
"""

from __future__ import annotations

import platform
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import torch
from stored_study import open_stored_study, stored_study_parser

from lab.defaults import PAPER_LATENCY
from lab.rollouts.store import Rollout, first_above
from lab.rollouts.study import StudyRollouts
from lab.studies.comparison import SPLITS
from lab.tables import markdown_table
from monitor.calibration import conformal_threshold
from monitor.normalise import THRESHOLD_KINDS
from monitor.statistics import STATISTICS, alarm_series
from monitor.tracking import TrackingScale, TrackingUnion
from twin.constants import CONTROL_PERIOD

Series = Callable[[Rollout], np.ndarray]
"""A rollout's alarm series `(T,)`."""
Calibrate = Callable[[list[list[np.ndarray]]], list[float]]
"""The thresholds of a row's channels from the calibration successes' series, `[rollout][channel]`
`(T,)`."""
Row = tuple[list[Series], Calibrate]


def spread(times: list[float]) -> str:
    if not times:
        return "-"
    return f"{np.median(times):.2f} / {np.percentile(times, 90):.2f} ({len(times)})"


def evaluate(study: StudyRollouts, row: Row) -> tuple[list[str], dict]:
    """A row's cells (FDR, false alarms, FAR over splits) and its seconds to detection per mode
    (the paper's latency included) for an alarm from any of its channels, calibrated together."""
    makers, calibrate = row
    everything = [*study.calibration, *study.held_out, *study.failed]
    series = {id(r): [make(r) for make in makers] for r in everything}
    peaks = {key: [float(np.nanmax(x)) for x in by] for key, by in series.items()}

    def limits(rollouts: list[Rollout]) -> list[float]:
        return calibrate([series[id(r)] for r in rollouts])

    def alarms(r: Rollout, at: list[float]) -> bool:
        return any(p > t for p, t in zip(peaks[id(r)], at, strict=True))

    calibrated = limits(study.calibration)
    found = sum(alarms(r, calibrated) for r in study.failed)
    false = sum(alarms(r, calibrated) for r in study.held_out)
    successes = [*study.calibration, *study.held_out]
    rng, rates = np.random.default_rng(0), []
    for _ in range(SPLITS):  # as lab.studies.comparison.split_false_alarms, recalibrated per split
        order = rng.permutation(len(successes))
        cut = len(study.calibration)
        at = limits([successes[i] for i in order[:cut]])
        rates.append(np.mean([alarms(successes[i], at) for i in order[cut:]]))
    times: dict[str, list[float]] = {}
    for mode, (rollouts, _) in study.failures.items():
        times[mode] = []
        for r in rollouts:
            steps = [
                first_above(x, r.failure_onset, t)
                for x, t in zip(series[id(r)], calibrated, strict=True)
            ]
            seen = [step for step in steps if step is not None]
            if r.failure_onset >= 0 and seen:
                times[mode].append((min(seen) - r.failure_onset) * CONTROL_PERIOD + PAPER_LATENCY)
    cells = [
        f"{100 * found / max(len(study.failed), 1):.1f}% ({found}/{len(study.failed)})",
        f"{false}/{len(study.held_out)}",
        f"{np.mean(rates):.3f} (sd {np.std(rates):.3f})",
    ]
    return cells, times


def tracked_rows(
    study: StudyRollouts,
    views: Mapping[str, Series],
    references: list[Rollout],
    alpha: float,
) -> tuple[list[list[str]], dict[str, dict[str, list[float]]]]:
    """Two rows per named views' alarm series, alone (its conformal threshold) and beside the
    tracking channel as `twin run --tracking on` alarms on both (`name + tracking`: its scale
    fitted on the `references`, the two calibrated together, `TrackingUnion`): the cells of
    `evaluate`, then the median / p90 time to detection over all modes and per mode; and the
    times per row and mode."""
    scale = TrackingScale.fit([r.tracking_errors() for r in references])

    def arm(r: Rollout) -> np.ndarray:
        return scale.score(r.tracking_errors())

    def alone(calibration: list[list[np.ndarray]]) -> list[float]:
        return [conformal_threshold([float(np.nanmax(x[0])) for x in calibration], alpha)]

    modes = list(study.failures)
    rows, times = [], {}
    for name, view in views.items():
        fitted = TrackingUnion.fit([(view(r), arm(r)) for r in references])

        def union(
            calibration: list[list[np.ndarray]], fitted: TrackingUnion = fitted
        ) -> list[float]:
            return list(fitted.thresholds([(x[0], x[1]) for x in calibration], alpha))

        for label, row in ((name, ([view], alone)), (f"{name} + tracking", ([view, arm], union))):
            cells, times[label] = evaluate(study, row)
            every = spread([t for m in modes for t in times[label][m]])
            rows.append([label, *cells, every, *(spread(times[label][m]) for m in modes)])
    return rows, times


def print_rows(first: str, title: str, rows: list[list[str]], modes: list[str]) -> None:
    """The machine, `title` and the table of `tracked_rows`, its first column named `first`."""
    print(
        f"machine: {platform.node()}, {platform.processor() or platform.machine()}, "
        f"torch threads {torch.get_num_threads()}"
    )
    print(
        f"{title}; time to detection: median / p90 s (detected), latency "
        f"{PAPER_LATENCY:.3f} s included\n"
    )
    header = [first, "FDR", "false alarms", f"FAR, {SPLITS} splits", "all modes", *modes]
    print("\n".join(markdown_table(header, rows)))


def plot(path: Path, times: dict[str, dict[str, list[float]]], title: str) -> None:
    """Times to detection `times[row][mode]` as points per mode, one colour per row."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(times)
    modes = list(next(iter(times.values())))
    figure, axes = plt.subplots(figsize=(1.6 * len(modes) + 2, 4))
    width = 0.8 / len(rows)
    for k, row in enumerate(rows):
        for m, mode in enumerate(modes):
            values = times[row][mode]
            x = m - 0.4 + width * (k + 0.5) + np.linspace(-0.3, 0.3, len(values)) * width
            axes.scatter(x, values, s=10, color=f"C{k}", label=row if m == 0 else None)
            if values:
                axes.hlines(np.median(values), x.min() - 0.02, x.max() + 0.02, color=f"C{k}")
    axes.set_xticks(range(len(modes)), [m.replace("_", "\n") for m in modes])
    axes.set_ylabel("time to detection (s), latency included")
    axes.set_title(title, fontsize=9)
    axes.legend(fontsize=7, ncol=2)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main() -> None:
    parser = stored_study_parser(__doc__.splitlines()[0])
    parser.add_argument("--view", default="wrist")
    parser.add_argument("--threshold", default="progress", choices=THRESHOLD_KINDS)
    parser.add_argument("--plot", type=Path, help="a PNG of the times to detection per mode")
    args = parser.parse_args()
    torch.set_num_threads(2)
    encoder, setup, study = open_stored_study(args)
    setup.reference = args.calibration  # as the study fits its normalisations

    references = setup.normalised_references()  # as `twin calibrate` fits the union

    def statistic(name: str) -> Series:
        return lambda r: alarm_series(name, r.view_scores(args.scorer, args.view, args.threshold))

    views = {name: statistic(name) for name in STATISTICS.names()}
    rows, times = tracked_rows(study, views, references, args.alpha)
    title = (
        f"{args.task}, {args.policy} driving, {args.scorer} {args.view}, {args.threshold} "
        f"threshold, alpha {args.alpha}; encoder {encoder.identity}"
    )
    print_rows("statistic", title, rows, list(study.failures))
    if args.plot:
        plot(args.plot, times, title)
        print(f"\nplot: {args.plot}")


if __name__ == "__main__":
    main()
