"""`twin study online`: the failure modes and nominal seeds of a task under each intervention,
one `twin run` episode each, summarised per failure mode.

Episodes go to `runs/study_online/<task>/<encoder identity>/<rollout key>/<scorer>_<view>/
<intervention>/<scenario>/<seed>/` (full run folders; the key names the driver and the weights,
see `lab.paths.rollout_key`); an episode whose `metrics.json` exists is not run again.
Missing episodes run in `workers` processes (default: one per CPU core), each on one torch
thread, so that an episode does not depend on how many run at once.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lab.defaults import MODE_SEED_STRIDE, ONLINE_SEEDS
from lab.paths import on_device, online_study_dir, rollout_key
from lab.pool import default_workers, map_items
from lab.run.config import RunConfig, RunParts, build_parts
from lab.run.supervised import run_episode
from lab.stored import read_json
from lab.tables import write_tables
from scenarios.base import FAILURES
from scenarios.scenario import failure_names

Episode = tuple[RunConfig, Path]
"""One study episode: its run config and its run folder."""


def _worker_parts(base: RunConfig) -> RunParts:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the parent process has already warned
        return build_parts(base)


def _run_in_worker(parts: RunParts, episode: Episode) -> None:
    run_episode(episode[0], parts, episode[1])


def _run_missing(episodes: list[Episode], parts: RunParts, base: RunConfig, workers: int) -> None:
    """Run the episodes whose folder has no `metrics.json` yet."""
    missing = [e for e in episodes if not (e[1] / "metrics.json").exists()]
    if not missing:
        return
    with tqdm(total=len(missing), desc="online study episodes", unit="episode") as bar:
        for _ in map_items(_run_in_worker, missing, parts, workers, _worker_parts, (base,)):
            bar.update(1)


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def online_study(
    task: str,
    interventions: list[str],
    per_mode: int,
    nominal: int,
    base: RunConfig,
    workers: int | None = None,
    modes: list[str] | None = None,
) -> Path:
    """Run the study with the parts `base` names (built on first use), on the failure modes
    `modes` (None: all) and nominal seeds. Writes `table.md` and `table.csv` (a row per
    intervention and mode, then per intervention the recoverable modes and all failure modes
    together), `ttd.png` and `stops.png` into the study folder (a subset's into its subfolder
    `modes_<a+b>`; the episodes are shared) and returns that folder."""
    parts = build_parts(base)
    key = on_device(
        rollout_key(parts.policy_dir, Path(parts.artifacts["monitor"])), parts.encoder.device
    )
    latency = base.latency if isinstance(base.latency, str) else f"{base.latency * 1e3:.4g}ms"
    kind = "" if base.threshold == "episode" else f"_{base.threshold}"
    alarm = f"{base.scorer}_{base.view}{kind}_latency-{latency}"  # another alarm: other episodes
    root = online_study_dir(task, parts.encoder.identity, key, alarm)
    every = ["nominal", *failure_names(task)]
    selected = ["nominal", *(modes or every[1:])]
    plan: dict[tuple[str, str], list[Episode]] = {}
    for intervention in interventions:
        for k, mode in enumerate(every):  # k, so the seeds, do not depend on the subset
            if mode not in selected:
                continue
            count = nominal if mode == "nominal" else per_mode
            seeds = [ONLINE_SEEDS + MODE_SEED_STRIDE * k + i for i in range(count)]
            plan[(intervention, mode)] = [
                (
                    replace(base, scenario=f"{task}/{mode}", intervene=intervention, seed=seed),
                    root / intervention / mode / str(seed),
                )
                for seed in seeds
            ]
    _run_missing(
        [e for group in plan.values() for e in group], parts, base, workers or default_workers()
    )
    results = {
        group: [
            read_json(folder / "metrics.json", "delete its folder to run it again")
            for _, folder in episodes
        ]
        for group, episodes in plan.items()
    }
    rows = [
        summary_row(intervention, mode, group, results.get(("none", mode)))
        for (intervention, mode), group in results.items()
    ]
    recoverable = [m for m in selected[1:] if FAILURES.get(f"{task}/{m}").recoverable]
    for intervention in interventions:
        for label, chosen in (("recoverable modes", recoverable), ("all failure modes", None)):
            group = [
                r
                for (i, mode), episodes in results.items()
                if i == intervention and mode != "nominal" and (chosen is None or mode in chosen)
                for r in episodes
            ]
            rows.append(summary_row(intervention, label, group, None))
    ttds = {
        group: [r["time_to_detection_s"] for r in episodes if r["detected"]]
        for group, episodes in results.items()
    }
    if modes is not None:
        root = root / f"modes_{'+'.join(modes)}"
    root.mkdir(parents=True, exist_ok=True)
    header = list(rows[0])
    title = [
        f"# Online intervention study: {task}",
        "",
        f"Encoder: {parts.encoder.identity}; policy: {base.policy}; alarm view: {base.view}; "
        f"scorer: {base.scorer}.",
    ]
    write_tables(root / "table", title, header, [[r[h] for h in header] for r in rows])
    _plot(root / "ttd.png", ttds, "time to detection (s), the monitor's latency included")
    stops = {
        (intervention, "all"): [
            r["stop"]["distance_mm"]
            for (i, _), episodes in results.items()
            if i == intervention
            for r in episodes
            if r["stop"] is not None
        ]
        for intervention in interventions
    }
    _plot(root / "stops.png", stops, "stopping distance of the tool tip (mm)")
    return root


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
