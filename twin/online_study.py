"""`twin study online`: the failure modes and nominal seeds of a task under each intervention,
one `twin run` episode each, summarised per failure mode.

Episodes go to `runs/study_online/<task>/<encoder identity>/<rollout key>/<intervention>/
<scenario>/<seed>/` (full run folders; the key names the driver and the weights, see
`twin.monitor_runs.rollout_key`); an episode whose `metrics.json` exists is not run again.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from scenarios.scenario import failure_names
from twin.features import slug
from twin.monitor_runs import rollout_key
from twin.runner import RunConfig, RunParts, run_episode
from twin.tables import write_tables

ONLINE_SEEDS = 500_000


def _episode(config: RunConfig, parts: RunParts, folder: Path) -> dict:
    path = folder / "metrics.json"
    if path.exists():
        return json.loads(path.read_text())
    return run_episode(config, parts, folder)


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def online_study(
    task: str,
    interventions: list[str],
    per_mode: int,
    nominal: int,
    parts_for,
    base: RunConfig,  # type: ignore[no-untyped-def]
) -> Path:
    """Run the study; `parts_for(config)` gives the loaded parts. Writes `table.md`, `table.csv`
    and `ttd.png` into the study folder and returns it."""
    rows, ttds = [], {}
    for intervention in interventions:
        config0 = RunConfig(
            **{**base.__dict__, "scenario": f"{task}/nominal", "intervene": intervention}
        )
        parts = parts_for(config0)
        policy_dir = Path(parts.artifacts["policy"]) if parts.controller.policy else None
        key = rollout_key(policy_dir, Path(parts.artifacts["monitor"]))
        root = Path("runs") / "study_online" / task / slug(parts.encoder.identity) / key
        for k, mode in enumerate(["nominal", *failure_names(task)]):
            count = nominal if mode == "nominal" else per_mode
            results: list[dict] = []
            for i in tqdm(range(count), desc=f"{intervention} {mode}", unit="episode"):
                seed = ONLINE_SEEDS + 10_000 * k + i
                config = RunConfig(
                    **{**config0.__dict__, "scenario": f"{task}/{mode}", "seed": seed}
                )
                results.append(_episode(config, parts, root / intervention / mode / str(seed)))
            detected = [r for r in results if r["detected"]]
            ttd = [r["time_to_detection_s"] for r in detected]
            ttds[(intervention, mode)] = ttd
            lead = [r["lead_time_s"] for r in detected if r["lead_time_s"] is not None]
            recovered = [r["recovered"] for r in results if r["recovered"] is not None]
            rows.append(
                {
                    "intervention": intervention,
                    "scenario": mode,
                    "episodes": len(results),
                    "failed without recovery": sum(not r["task_success"] for r in results),
                    "detection rate": "-"
                    if mode == "nominal"
                    else f"{len(detected)}/{len(results)}",
                    "false interventions": f"{sum(r['false_alarm'] for r in results)}/{count}",
                    "median TTD s": _fmt(_percentile(ttd, 50)),
                    "p90 TTD s": _fmt(_percentile(ttd, 90)),
                    "median lead time s": _fmt(_percentile(lead, 50)),
                    "recovery rate": f"{sum(recovered)}/{len(recovered)}" if recovered else "-",
                }
            )
    root.mkdir(parents=True, exist_ok=True)
    header = list(rows[0])
    title = [
        f"# Online intervention study: {task}",
        "",
        f"Encoder: {parts.encoder.identity}; policy: {base.policy}; alarm view: {base.view}; "
        f"scorer: {base.scorer}.",
    ]
    write_tables(root / "table", title, header, [[r[h] for h in header] for r in rows])
    _plot(root / "ttd.png", ttds)
    return root


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _plot(path: Path, ttds: dict) -> None:  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in ttds if k[1] != "nominal"]
    fig, ax = plt.subplots(figsize=(max(6, len(keys) * 0.6), 3.5))
    ax.boxplot([ttds[k] or [np.nan] for k in keys], showfliers=True)
    ax.set_xticks(range(1, len(keys) + 1), [f"{m}\n{i}" for i, m in keys], rotation=60, fontsize=7)
    ax.set_ylabel("time to detection (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
