"""A `twin watch` session: watch until the arm is done (or serve the twin in this process first),
then write the run folder of `twin run` (`lab.closed_loop.folder`) and print its summary."""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

from bridge.topics import STATE_PERIOD
from bridge.transport import Transport
from lab.closed_loop.config import RunParts
from lab.closed_loop.folder import write_run
from lab.closed_loop.record import stop_of, supervision
from lab.crtk.config import ServeConfig, WatchConfig
from lab.crtk.serve import serve_episode
from lab.crtk.watch import ALIVE_TIMEOUT, Watcher
from lab.stored import write_json
from twin.constants import CONTROL_PERIOD


def watch(
    config: WatchConfig,
    parts: RunParts,
    transport: Transport,
    out: Path,
    serve: ServeConfig | None = None,
) -> dict:
    """Watch until the arm is disabled, the final state is `AFTER` s old, `config.duration`
    passed or Ctrl-C; with `serve` the twin is served in this process first (the loopback,
    lockstep). Writes the run folder `out` (what was recorded, when interrupted too)."""
    watcher = Watcher(config, parts, transport)
    served = None
    try:
        if serve is not None:
            served = serve_episode(serve, transport, stop=lambda: watcher.done)
            watcher.state.ended = watcher.state.ended or "the served episode ended"
        else:  # lockstep: the twin waits for this watch's steps until its episode is over
            while not (watcher.done and (config.clock == "real" or watcher.gone())):
                time.sleep(STATE_PERIOD)
                watcher.check_alive(ALIVE_TIMEOUT)
    finally:
        metrics = watch_metrics(watcher)
        if served is not None:
            metrics["served"] = served
        write_watch(out, config, parts, metrics, watcher)
    return metrics


def write_watch(
    out: Path, config: WatchConfig, parts: RunParts, metrics: dict, watcher: Watcher
) -> None:
    """The run folder of `twin run` (`lab.closed_loop.folder.write_run`); without a frame, the
    config and the metrics alone."""
    limits = parts.thresholds.get(config.scorer, {})
    if watcher.record.rows:
        write_run(out, config, parts, metrics, watcher.record, limits, watcher.shown)
        return
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(asdict(config), indent=2))
    write_json(out / "metrics.json", metrics)


def summary(metrics: dict) -> str:
    """The watch's metrics as a person reads them."""
    stop, compute = metrics["stop"], metrics["monitor_compute_ms"]
    stopped = ""
    if stop is not None:
        rest = "never at rest" if stop["rest_s"] is None else f"at rest after {stop['rest_s']} s"
        limits = "kept" if stop["commanded_within_limits"] else "exceeded (commanded)"
        stopped = f", {rest}, tip travel {stop['distance_mm']:.1f} mm, limits {limits}"
    lines = [
        f"arm             {metrics['scenario']} ({metrics['clock']} clock), "
        f"{metrics['frames']} frames, ended: {metrics['ended']}",
        f"encoder         {metrics['encoder']}"
        + ("" if metrics["encoder_pretrained"] else "  [no pretrained DINOv2 weights]"),
        f"alarm           step {metrics['alarm_step']} ({metrics['alarm_reason'] or 'none'}), "
        f"delivered at {metrics['alarm_delivered_s']} s",
        f"intervention    {metrics['intervention']} -> {metrics['final_mode']}{stopped}",
        f"monitor compute median {compute['median']} ms, p95 {compute['p95']} ms (wall clock)",
    ]
    served = metrics.get("served")
    if served is not None:
        onset = served["failure_onset_step"]
        lines.append(
            f"served twin     {served['scenario']} seed {served['seed']}, failure onset "
            + ("none" if onset is None else f"step {onset} ({onset * CONTROL_PERIOD:.1f} s)")
            + f", task {'succeeded' if served['flags']['success'] else 'failed'}"
        )
    return "\n".join(lines)


def watch_metrics(watcher: Watcher) -> dict:
    """`metrics.json` of the watch."""
    supervisor, record, state = watcher.supervisor, watcher.record, watcher.state
    return {
        "scenario": f"watched /{watcher.config.namespace.strip('/')}",
        "intervention": watcher.config.intervene,
        "clock": watcher.config.clock,
        "encoder": watcher.parts.encoder.identity,
        "encoder_pretrained": watcher.parts.encoder.pretrained,
        "frames": state.frames,
        "failure_onset_step": None,
        "alarm_step": supervisor.alarm_step,
        "alarm_reason": supervisor.alarm_reason,
        "alarm_delivered_s": None if state.delivered is None else round(state.delivered, 4),
        "monitor_latency_s": watcher.config.latency,
        "stop": stop_of(supervisor.kind, record),
        **supervision(supervisor, record.compute),
        "ended": state.ended or "interrupted",
    }
