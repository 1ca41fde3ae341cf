"""`twin run`: one closed-loop episode with the monitor watching and the supervisor ready to
intervene, and its run folder.

The run folder `runs/<date>/<time>_<scenario>_<intervention>/` holds `config.json` (enough to
replay the run), `metrics.json`, `scores.csv`, `scores.png` (both views, thresholds, onset and
alarm) and `episode.mp4` (both views with the live score and an alarm banner).
"""

from __future__ import annotations

import csv
import datetime
import json
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from intervene.controllers import JointLimits, JointSample, Pause, Retract
from intervene.handoff import make_operator
from intervene.supervisor import Mode, Supervisor
from monitor.calibration import JOINT_VIEW
from monitor.online import OnlineMonitor
from monitor.scoring import SCORERS, SolverConfig
from scenarios import Scenario
from twin import operators  # noqa: F401  (registers the scripted-expert operator)
from twin.constants import (
    ACCELERATION_LIMITS,
    CAMERA_NAMES,
    CONTROL_PERIOD,
    DEMONSTRATIONS,
    JERK_LIMITS,
    JOINT_LOWER,
    JOINT_UPPER,
    OBS_IMAGE_FIXED,
    OBS_IMAGE_WRIST,
    PHYSICS_HZ,
    VELOCITY_LIMITS,
)
from twin.encoder import Encoder
from twin.monitor_runs import Controller
from twin.parallel import torch_threads
from twin.video import side_by_side, write_mp4

PSM_LIMITS = JointLimits(
    JOINT_LOWER, JOINT_UPPER, VELOCITY_LIMITS, ACCELERATION_LIMITS, JERK_LIMITS
)
VIEW_CHOICES = ("wrist", "fixed", JOINT_VIEW)
"""The alarm views: one camera, or both together (`monitor.calibration.joint_scores`)."""
HANDOFF_EXTRA_STEPS = 60
"""The operator gets 6 s beyond the policy's episode limit to finish the task."""


@dataclass(frozen=True)
class RunConfig:
    """Everything that decides a run; saved as `config.json` so it can be replayed."""

    scenario: str
    intervene: str = "pause"
    seed: int = 0
    policy: str = "act"
    view: str = "wrist"
    scorer: str = "wm-nc"
    operator: str = "scripted_expert"
    retract_distance: float = 0.020
    latency_budget: float | None = None
    """Seconds the policy or the monitor may take per step before the watchdog pauses the arm
    (None: no latency check; a number: e.g. 0.1, one control period)."""
    encoder: str = "dinov2_vits14"
    encoder_weights: str | None = None

    def __post_init__(self) -> None:
        if self.view not in VIEW_CHOICES:
            raise ValueError(f"unknown view {self.view!r}; valid: {', '.join(VIEW_CHOICES)}")
        if self.scorer not in SCORERS:
            raise ValueError(f"unknown scorer {self.scorer!r}; valid: {', '.join(SCORERS)}")


@dataclass
class RunParts:
    encoder: Encoder
    controller: Controller
    monitor: OnlineMonitor
    thresholds: dict[str, dict[str, float]]
    artifacts: dict[str, str]


def _intervention(kind: str, distance: float) -> Pause | Retract:
    dt = 1.0 / PHYSICS_HZ
    return (
        Retract(PSM_LIMITS, dt, distance=distance) if kind == "retract" else Pause(PSM_LIMITS, dt)
    )


def run_episode(config: RunConfig, parts: RunParts, out: Path) -> dict:
    """Run one episode on one torch thread, write the run folder, return the metrics.

    One thread, as every study and evaluation rollout: more threads change floating-point
    rounding, which the closed loop amplifies, so a run on two threads drifted from the stored
    study rollout of its seed (WM-NC off by up to 29 from step 7 on); on one it is bit for bit."""
    with torch_threads(1):
        return _run_episode(config, parts, out)


def _run_episode(config: RunConfig, parts: RunParts, out: Path) -> dict:
    view = config.view
    limits = parts.thresholds.get(config.scorer, {})
    if view not in limits:
        raise ValueError(f"no {config.scorer} threshold for the view {view!r}: recalibrate")
    scenario = Scenario(config.scenario)
    world = scenario.reset(config.seed)
    psm = world.psm
    parts.controller.reset()
    parts.monitor.reset()
    budget = config.latency_budget if config.latency_budget is not None else float("inf")
    supervisor = Supervisor(config.intervene, latency_budget=budget)
    shown = (*CAMERA_NAMES, JOINT_VIEW) if parts.monitor.scales else CAMERA_NAMES
    rows: list[dict] = []
    frames: list[np.ndarray] = []
    latencies: list[float] = []
    tip_path: list[np.ndarray] = []
    setpoints: list[JointSample] = []
    intervention = None
    operator = None
    action = np.append(psm.setpoint_js().position, psm.jaw.setpoint_js().position)
    rest_step = None

    def monitor_step(step: int, tokens, action: np.ndarray) -> dict[str, float | None]:  # type: ignore[no-untyped-def]
        start = time.perf_counter()
        latents = {
            v: parts.monitor.models.latents(v, tokens[i : i + 1])[0]
            for i, v in enumerate(CAMERA_NAMES)
        }
        result = supervisor.watch(step, "monitor", partial(parts.monitor.update, latents, action))
        latencies.append(time.perf_counter() - start)
        if result is None:
            return dict.fromkeys(shown)
        score = result.scores[config.scorer]
        if score[view] is not None and score[view] > limits[view]:
            supervisor.report(
                step, True, f"{config.scorer} {view} score {score[view]:.3g} > {limits[view]:.3g}"
            )
        return score

    limit = scenario.task.max_steps
    while scenario.steps < limit:
        step = scenario.steps
        obs = scenario.observe()
        tokens = parts.encoder.encode_views([obs[OBS_IMAGE_FIXED], obs[OBS_IMAGE_WRIST]])
        policy_turn = supervisor.policy_in_control
        if policy_turn:
            act = partial(parts.controller.act, scenario, obs, tokens)
            proposed = supervisor.watch(step, "policy", act)
            action = proposed if proposed is not None else action
        score = monitor_step(step, tokens, action) if policy_turn else None
        tip_path.append(psm.measured_cp()[:3, 3].copy())
        if supervisor.policy_in_control:
            scenario.step(action)
        elif supervisor.mode is Mode.HANDED_OFF:
            if operator is None:
                operator = make_operator(config.operator, scenario=scenario)
                operator.take_over()
                limit = scenario.task.max_steps + HANDOFF_EXTRA_STEPS
            action = operator.act(obs)
            scenario.step(action)
        elif supervisor.mode is Mode.INTERVENING:
            if intervention is None:
                kind = "pause" if config.intervene == "handoff" else config.intervene
                intervention = _intervention(kind, config.retract_distance)
            done = scenario_tick(scenario, psm, intervention, setpoints)
            action = np.append(psm.setpoint_js().position, psm.jaw.setpoint_js().position)
            if done:
                rest_step = scenario.steps
                supervisor.finished(scenario.steps)
                psm.hold()
        else:  # PAUSED or RETRACTED: hold
            scenario.step_supervised(lambda: None)
        if score is None:  # the monitor keeps watching while an intervention or operator drives
            score = monitor_step(step, tokens, action)
        rows.append(
            {
                "step": step,
                "mode": supervisor.mode.value,
                **{f"{config.scorer}_{v}": score[v] for v in shown},
            }
        )
        frames.append(_annotate(obs, config.scorer, score, limits, supervisor, shown))
    flags = scenario.evaluate()
    metrics = _metrics(
        config, parts, scenario, supervisor, flags, latencies, tip_path, setpoints, rest_step
    )
    _write(out, config, parts, metrics, rows, frames, limits, shown)
    scenario.close()
    return metrics


def scenario_tick(scenario: Scenario, psm, intervention, setpoints: list[JointSample]) -> bool:  # type: ignore[no-untyped-def]
    """One control period with `intervention` commanding the arm at every physics step (the
    jaw keeps its setpoint); True once its motion is over."""
    state = {"done": False}

    def tick() -> None:
        js = psm.measured_js()
        previous = setpoints[-1].acceleration if setpoints else np.zeros(6)
        sample, state["done"] = intervention.step(JointSample(js.position, js.velocity, previous))
        setpoints.append(sample)
        psm.servo_jp(sample.position, sample.velocity)

    scenario.step_supervised(tick)
    return state["done"]


def _metrics(
    config, parts, scenario, supervisor, flags, latencies, tip_path, setpoints, rest_step
) -> dict:  # type: ignore[no-untyped-def]
    onset = scenario.failure_onset
    alarm = supervisor.alarm_step
    ttd = None if alarm is None or onset is None else alarm - onset
    grasp_losses = [e.step for e in scenario.task.grasp.events if e.kind in ("released", "slipped")]
    consequence = next((s for s in grasp_losses if onset is not None and s >= onset), None)
    travel = None
    if alarm is not None:
        path = np.array(tip_path[alarm:])
        travel = (
            float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum() * 1e3)
            if len(path) > 1
            else 0.0
        )
    peaks = {}
    if setpoints:
        vel = np.array([s.velocity for s in setpoints])
        acc = np.array([s.acceleration for s in setpoints])
        jerk = np.diff(acc, axis=0) * PHYSICS_HZ if len(acc) > 1 else np.zeros_like(acc)
        peaks = {
            "peak_velocity_fraction": float(np.max(np.abs(vel) / VELOCITY_LIMITS)),
            "peak_acceleration_fraction": float(np.max(np.abs(acc) / ACCELERATION_LIMITS)),
            "peak_jerk_fraction": float(np.max(np.abs(jerk) / JERK_LIMITS)) if len(jerk) else 0.0,
        }
    false_alarm = alarm is not None and (onset is None or alarm < onset)
    return {
        "scenario": str(scenario.name),
        "seed": config.seed,
        "intervention": config.intervene,
        "encoder": parts.encoder.identity,
        "encoder_pretrained": parts.encoder.pretrained,
        "detected": alarm is not None and not false_alarm,
        "false_alarm": false_alarm,
        "failure_onset_step": onset,
        "alarm_step": alarm,
        "alarm_reason": supervisor.alarm_reason,
        "time_to_detection_steps": ttd,
        "time_to_detection_s": None if ttd is None else round(ttd * CONTROL_PERIOD, 3),
        "consequence_step": consequence,
        "lead_time_s": None
        if consequence is None or alarm is None
        else round((consequence - alarm) * CONTROL_PERIOD, 3),
        "time_to_rest_s": None
        if rest_step is None or alarm is None
        else round((rest_step - alarm) * CONTROL_PERIOD, 3),
        "tool_tip_travel_after_alarm_mm": travel,
        **peaks,
        "task_success": bool(flags["success"]),
        "recovered": bool(flags["success"])
        if config.intervene == "handoff" and alarm is not None
        else None,
        "final_mode": supervisor.mode.value,
        "transitions": [
            {"step": t.step, "from": t.source.value, "to": t.target.value, "reason": t.reason}
            for t in supervisor.transitions
        ],
        "monitor_latency_ms": {
            "median": round(float(np.median(latencies)) * 1e3, 1) if latencies else None,
            "p95": round(float(np.percentile(latencies, 95)) * 1e3, 1) if latencies else None,
        },
        "flags": flags,
    }


def _annotate(obs, scorer, score, limits, supervisor, shown) -> np.ndarray:  # type: ignore[no-untyped-def]
    frame = side_by_side(obs[f"observation.images.{v}"] for v in CAMERA_NAMES)
    strip = np.full((40, frame.shape[1], 3), 255, dtype=np.uint8)
    for i, view in enumerate(shown):
        value = score[view]
        text = (
            f"{scorer} {view}: "
            + ("-" if value is None else f"{value:.3g}")
            + (f" / {limits[view]:.3g}" if view in limits else "")
        )
        cv2.putText(
            strip,
            text,
            (6 + frame.shape[1] * i // len(shown), 25),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.42,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    image = np.concatenate([frame, strip], axis=0)
    if supervisor.mode is not Mode.NOMINAL:
        cv2.rectangle(image, (0, 0), (image.shape[1], 22), (200, 0, 0), -1)
        label = f"ALARM step {supervisor.alarm_step} - {supervisor.mode.value}"
        cv2.putText(
            image, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
        )
    return image


def _write(out, config, parts, metrics, rows, frames, limits, shown) -> None:  # type: ignore[no-untyped-def]
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(
        json.dumps(
            {**asdict(config), "artifacts": parts.artifacts, "thresholds": parts.thresholds},
            indent=2,
        )
    )
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    with (out / "scores.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    write_mp4(out / "episode.mp4", frames, fps=1.0 / CONTROL_PERIOD)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(shown), figsize=(5 * len(shown), 3.2), sharex=True)
    for ax, view in zip(axes, shown, strict=True):
        values = [
            np.nan if r[f"{config.scorer}_{view}"] is None else r[f"{config.scorer}_{view}"]
            for r in rows
        ]
        ax.plot(values, "k-", lw=1.2, label=f"{config.scorer} score")
        if view in limits:
            ax.axhline(limits[view], color="gray", ls="-.", label="threshold")
        if metrics["failure_onset_step"] is not None:
            ax.axvline(
                metrics["failure_onset_step"], color="orange", ls="--", label="failure onset"
            )
        if metrics["alarm_step"] is not None:
            ax.axvline(metrics["alarm_step"], color="red", ls="-", label="alarm")
        ax.set_title("both views (joint)" if view == JOINT_VIEW else f"{view} view")
        ax.set_xlim(0, len(rows))
        ax.set_xlabel("control step (0.1 s)")
    axes[0].legend(fontsize=7)
    fig.suptitle(
        f"{metrics['scenario']} seed {config.seed}, {config.intervene}; {parts.encoder.identity}",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(out / "scores.png", dpi=100)
    plt.close(fig)


def run_folder(config: RunConfig, root: Path = Path("runs")) -> Path:
    now = datetime.datetime.now()
    name = f"{now:%H%M%S}_{config.scenario.replace('/', '_')}_{config.intervene}"
    return root / f"{now:%Y-%m-%d}" / name


def summary(metrics: dict) -> str:
    lines = [
        f"scenario        {metrics['scenario']} (seed {metrics['seed']})",
        f"encoder         {metrics['encoder']}"
        + ("" if metrics["encoder_pretrained"] else "  [no pretrained DINOv2 weights]"),
        f"failure onset   step {metrics['failure_onset_step']}",
        f"alarm           step {metrics['alarm_step']} ({metrics['alarm_reason'] or 'none'})",
        f"time to detect  {metrics['time_to_detection_s']} s"
        + ("  (false alarm: before the onset)" if metrics["false_alarm"] else ""),
        f"intervention    {metrics['intervention']} -> {metrics['final_mode']}"
        + (
            f", at rest after {metrics['time_to_rest_s']} s, tip travel "
            f"{metrics['tool_tip_travel_after_alarm_mm']:.1f} mm"
            if metrics["time_to_rest_s"] is not None
            else ""
        ),
        f"outcome         task {'succeeded' if metrics['task_success'] else 'failed'}"
        + ("" if metrics["recovered"] is None else f", recovered: {metrics['recovered']}"),
        f"monitor latency median {metrics['monitor_latency_ms']['median']} ms, "
        f"p95 {metrics['monitor_latency_ms']['p95']} ms",
    ]
    return "\n".join(lines)


def build_parts(config: RunConfig, demonstrations: int = DEMONSTRATIONS) -> RunParts:
    """Load the run's encoder, policy, monitor and thresholds, building what is missing first
    (`twin.builds`)."""
    from monitor.artifacts import load_models
    from policy.dino_act import load_policies
    from scenarios import resolve
    from twin.builds import build_missing

    task = resolve(config.scenario).task
    encoder = Encoder(config.encoder, weights=config.encoder_weights)
    built = build_missing(task, encoder, config.policy, demonstrations)
    policy = load_policies([built.policy_dir], encoder.identity) if config.policy == "act" else None
    models = load_models(built.monitor_dir, encoder.identity)
    calibration = json.loads(built.thresholds.read_text())
    scales = calibration["scales"][config.scorer]
    monitor = OnlineMonitor(
        models, [config.scorer], solver=SolverConfig(), scales={config.scorer: scales}
    )
    artifacts = {
        "policy": str(built.policy_dir) if policy else "scripted expert",
        "monitor": str(built.monitor_dir),
        "thresholds": str(built.thresholds),
    }
    return RunParts(encoder, Controller(policy), monitor, calibration["thresholds"], artifacts)
