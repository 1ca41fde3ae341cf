"""The online study's tables and plots from its episodes' `metrics.json`: per intervention and
mode (`table`), paired against `none` and `hold` on the same seeds (`paired`), the times to
detection and the stopping distances (`ttd.png`, `stops.png`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.tables import write_tables
from scenarios.base import FAILURES

BASELINES = ("none", "hold")
"""The interventions every other one is paired with on the same seeds."""

Results = dict[tuple[str, str], list[dict]]
"""`{(intervention, mode): metrics of its episodes in seed order}`."""


def write_study_tables(
    root: Path, task: str, title: list[str], interventions: list[str], results: Results
) -> None:
    """`table.md|csv`, `paired.md|csv`, `paired_seeds.csv`, `ttd.png` and `stops.png` in `root`
    for the `interventions` asked for (the baselines' episodes pair them)."""
    modes = list(dict.fromkeys(mode for _, mode in results))
    asked = {g: r for g, r in results.items() if g[0] in interventions}
    rows = [
        summary_row(intervention, mode, group, results.get(("none", mode)))
        for (intervention, mode), group in asked.items()
    ]
    recoverable = [m for m in modes[1:] if FAILURES.get(f"{task}/{m}").recoverable]
    for intervention in interventions:
        for label, chosen in (("recoverable modes", recoverable), ("all failure modes", None)):
            group = _pooled(asked, intervention, chosen)
            rows.append(summary_row(intervention, label, group, None))
    header = list(rows[0])
    write_tables(root / "table", title, header, [[r[h] for h in header] for r in rows])
    paired, seeds = paired_rows(results, interventions, modes, recoverable)
    note = [
        *title,
        "",
        "Paired on the same seeds: of the failure episodes, how many each intervention brought "
        "to rest within every limit, or completed, where `none` (the same episode unaided) did "
        "not; and against `hold`, the stops at rest within limits `hold` did not make and the "
        "stopping distance's difference per seed.",
    ]
    header = list(paired[0])
    write_tables(root / "paired", note, header, [[r[h] for h in header] for r in paired])
    _write_csv(root / "paired_seeds.csv", seeds)
    ttds = {
        group: [r["time_to_detection_s"] for r in episodes if r["detected"]]
        for group, episodes in asked.items()
    }
    _plot(root / "ttd.png", ttds, "time to detection (s), the monitor's latency included")
    stops = {
        (intervention, "all"): [
            r["stop"]["distance_mm"] for r in _pooled(asked, intervention, None, True) if r["stop"]
        ]
        for intervention in interventions
    }
    _plot(root / "stops.png", stops, "stopping distance of the tool tip (mm)")


def _pooled(
    results: Results, intervention: str, modes: list[str] | None, nominal: bool = False
) -> list[dict]:
    """The episodes of `intervention` over the failure modes `modes` (None: all), nominal too
    with `nominal`."""
    return [
        r
        for (i, mode), episodes in results.items()
        if i == intervention
        and (mode != "nominal" or nominal)
        and (modes is None or mode in modes or mode == "nominal")
        for r in episodes
    ]


def _kept_at_rest(metrics: dict) -> bool:
    """Whether the episode's stop came to rest within every limit (commanded and measured)."""
    stop = metrics["stop"]
    return bool(
        stop is not None
        and stop["rest_s"] is not None
        and stop["commanded_within_limits"]
        and stop["measured_velocity_within_limits"]
    )


def paired_rows(
    results: Results, interventions: list[str], modes: list[str], recoverable: list[str]
) -> tuple[list[dict[str, object]], list[dict[str, object]]]:
    """A row per intervention and failure mode (then the recoverable modes and all of them),
    each intervention's episodes set against the baselines' on the same seeds; and a row per
    episode with the figures the comparison is made of."""
    rows: list[dict[str, object]] = []
    seeds: list[dict[str, object]] = []
    groups = [(m, [m]) for m in modes if m != "nominal"]
    groups += [("recoverable modes", recoverable), ("all failure modes", modes[1:])]
    for intervention in interventions:
        if intervention in BASELINES:
            continue
        for label, chosen in groups:
            triples = [
                (r, results[("none", m)][k], results[("hold", m)][k])
                for m in chosen
                for k, r in enumerate(results[(intervention, m)])
            ]
            rows.append(_paired_row(intervention, label, triples))
            if label in modes:  # the pooled rows' episodes are the modes' rows
                seeds += [_seed_row(intervention, label, *t) for t in triples]
    return rows, seeds


def _paired_row(intervention: str, mode: str, triples: list[tuple[dict, dict, dict]]) -> dict:
    rested = [(_kept_at_rest(r), _kept_at_rest(n), _kept_at_rest(h)) for r, n, h in triples]
    done = [(r["task_success"], n["task_success"]) for r, n, _ in triples]
    both = [
        r["stop"]["distance_mm"] - h["stop"]["distance_mm"]
        for r, _, h in triples
        if r["stop"] is not None and h["stop"] is not None
    ]
    return {
        "intervention": intervention,
        "scenario": mode,
        "episodes": len(triples),
        "stops at rest within limits": sum(a for a, _, _ in rested),
        "of which none did not": sum(a and not b for a, b, _ in rested),
        "completed where none did not": sum(a and not b for a, b in done),
        "stops at rest within limits hold did not": sum(a and not c for a, _, c in rested),
        "median stop distance - hold's mm": _fmt(_percentile(both, 50)),
    }


def _seed_row(intervention: str, mode: str, r: dict, none: dict, hold: dict) -> dict:
    def distance(m: dict) -> object:
        return "-" if m["stop"] is None else m["stop"]["distance_mm"]

    return {
        "intervention": intervention,
        "scenario": mode,
        "seed": r["seed"],
        "detected": r["detected"],
        "at rest within limits": _kept_at_rest(r),
        "completed": r["task_success"],
        "none completed": none["task_success"],
        "hold at rest within limits": _kept_at_rest(hold),
        "stop distance mm": distance(r),
        "hold stop distance mm": distance(hold),
    }


def _write_csv(path: Path, rows: list[dict[str, object]]) -> None:
    import csv

    with path.open("w", newline="") as f:
        header = list(rows[0]) if rows else ["intervention", "scenario", "seed"]
        writer = csv.DictWriter(f, fieldnames=header)
        writer.writeheader()
        writer.writerows(rows)


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summary_row(
    intervention: str, mode: str, results: list[dict], unaided: list[dict] | None
) -> dict[str, object]:
    """One table row from the `metrics.json` of a mode's episodes under one intervention.
    `unaided`: the same seeds' episodes without intervention, when the study ran them; they tell
    how many false interventions came on episodes the policy fails on its own, with no failure
    injected (the same seed replays the same episode up to the alarm)."""
    detected = [r for r in results if r["detected"]]
    ttd = [r["time_to_detection_s"] for r in detected]
    lead = [r["lead_time_s"] for r in detected if r["lead_time_s"] is not None]
    recovered = [r["recovered"] for r in detected if r["recovered"] is not None]
    stops = [r["stop"] for r in results if r.get("stop") is not None]
    rested = [s for s in stops if s["rest_s"] is not None]
    kept = [s["commanded_within_limits"] and s["measured_velocity_within_limits"] for s in stops]
    false = [i for i, r in enumerate(results) if r["false_alarm"]]
    faults = [r for r in results if r.get("intervention_fault")]
    fails_unaided = "-"
    if unaided is not None:
        u = [unaided[i] for i in false]
        own = [r for r in u if not r["task_success"] and r["failure_onset_step"] is None]
        fails_unaided = f"{len(own)}/{len(false)}"
    return {
        "intervention": intervention,
        "scenario": mode,
        "episodes": len(results),
        "failed without recovery": sum(not r["task_success"] for r in results),
        "detection rate": "-" if mode == "nominal" else f"{len(detected)}/{len(results)}",
        "false interventions": f"{len(false)}/{len(results)}",
        "of which the policy fails unaided": fails_unaided,
        "median TTD s": _fmt(_percentile(ttd, 50)),
        "p90 TTD s": _fmt(_percentile(ttd, 90)),
        "median lead time s": _fmt(_percentile(lead, 50)),
        "stops at rest": f"{len(rested)}/{len(stops)}" if stops else "-",
        "median stopping distance mm": _fmt(_percentile([s["distance_mm"] for s in stops], 50)),
        "median stopping time s": _fmt(_percentile([s["rest_s"] for s in rested], 50)),
        "limits kept (commanded and measured)": f"{sum(kept)}/{len(kept)}" if kept else "-",
        "recovered of detected": f"{sum(recovered)}/{len(recovered)}" if recovered else "-",
        "intervention faults (paused by the supervisor)": f"{len(faults)}/{len(results)}"
        if faults
        else "-",
    }


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _plot(path: Path, values: dict, label: str) -> None:  # type: ignore[no-untyped-def]
    """A box per `(intervention, mode)` key of `values` (lists), nominal left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in values if k[1] != "nominal"]
    fig, ax = plt.subplots(figsize=(max(6, len(keys) * 0.6), 3.5))
    ax.boxplot([values[k] or [np.nan] for k in keys], showfliers=True)
    ax.set_xticks(range(1, len(keys) + 1), [f"{m}\n{i}" for i, m in keys], rotation=60, fontsize=7)
    ax.set_ylabel(label)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
