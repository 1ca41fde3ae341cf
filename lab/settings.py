"""The settings several commands share, each defined once (its default, its meaning, its choices):
how a monitored arm is supervised (`SupervisionSettings`: `twin run`, `twin watch`, the online
study) and which encoder computes where (`EncoderSettings`). The configs inherit them
(`lab.closed_loop.config.RunConfig`, `lab.crtk.config.WatchConfig` and `ServeConfig`), and the
command line generates its options from their fields (`lab.cli.options.add_settings`: the option's
default, help and choices come from here). Imports neither torch nor the simulator, so the command
line can build its parser without them; a registry's names are read when first asked
(`RegistryChoices`)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, fields
from typing import Any

from lab.defaults import PAPER_LATENCY, RETRACT_DISTANCE, THRESHOLD
from monitor.calibration import JOINT_VIEW
from monitor.normalise import THRESHOLD_KINDS
from monitor.statistics import DEFAULT_STATISTIC, check_statistic
from twin.constants import CONTROL_PERIOD


class RegistryChoices:
    """A registry's names as `choices`, read from it whenever asked (loading the registry's
    package the first time, not when the parser is built; a plug-in registered later counts)."""

    def __init__(self, names: Callable[[], list[str]]) -> None:
        self._names = names

    def __contains__(self, name: object) -> bool:
        return name in self._names()

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())


def _encoders() -> list[str]:
    from twin.encoder import ENCODERS

    return ENCODERS.names()


def _interventions() -> list[str]:
    from intervene.interventions import INTERVENTIONS

    return list(INTERVENTIONS)


def _scorers() -> list[str]:
    from monitor.scoring import SCORERS

    return list(SCORERS)


def _statistics() -> list[str]:
    from monitor.statistics import STATISTICS

    return STATISTICS.names()


def _operators() -> list[str]:
    from intervene.handoff import OPERATORS
    from lab import operators  # noqa: F401  (registers the scripted-expert operator)

    return sorted(OPERATORS)


def _drivers() -> list[str]:
    from lab.driving import DRIVERS

    return DRIVERS.names()


ENCODER_CHOICES = RegistryChoices(_encoders)
INTERVENTION_CHOICES = RegistryChoices(_interventions)
SCORER_CHOICES = RegistryChoices(_scorers)
STATISTIC_CHOICES = RegistryChoices(_statistics)
OPERATOR_CHOICES = RegistryChoices(_operators)
POLICY_CHOICES = RegistryChoices(_drivers)
"""Who drives (`lab.driving.DRIVERS`)."""
VIEW_CHOICES = ("wrist", "fixed", JOINT_VIEW)
"""The alarm views: one camera (the paper's wrist view by default), or both together
(`monitor.normalise`)."""


def _setting(default: Any, help: str, choices: Any = None, kind: str = "") -> Any:
    """A dataclass field with the option's help, its choices and what one of them is called (for
    the message refusing another) in its metadata."""
    return field(default=default, metadata={"help": help, "choices": choices, "kind": kind})


@dataclass(frozen=True, kw_only=True)
class SupervisionSettings:
    """How the monitor and the supervisor watch an arm and what stops it on the alarm."""

    intervene: str = _setting(
        "pause", "what the arm does on the alarm", INTERVENTION_CHOICES, "intervention"
    )
    view: str = _setting(
        "wrist",
        "the view whose score raises the alarm (both: the two views' joint score under one "
        "threshold)",
        VIEW_CHOICES,
        "view",
    )
    scorer: str = _setting("wm-nc", "the failure score that alarms", SCORER_CHOICES, "scorer")
    threshold: str = _setting(
        THRESHOLD,
        "episode: one threshold per view on the score (the paper's); progress: on the score "
        "divided by its nominal scale at the step's estimated progress in the task",
        THRESHOLD_KINDS,
        "threshold",
    )
    statistic: str = _setting(
        DEFAULT_STATISTIC,
        "what of the scores crosses the threshold: score (each step's score, the paper's "
        "rule), mean3 (the mean of the last 3) or cusum (a CUSUM of the progress-normalised "
        "score of one camera view); each under its own calibrated threshold",
        STATISTIC_CHOICES,
        "alarm statistic",
    )
    tracking: str = _setting(
        "off",
        "on: the arm's tracking error (each joint measured against the target commanded the "
        "step before, in units of the successes' largest) alarms too, its threshold and the "
        "views' calibrated together, so that a success alarms on either with probability at "
        "most the calibration's alpha",
        ("off", "on"),
        "tracking channel",
    )
    latency: float | str = _setting(
        PAPER_LATENCY,
        "simulated seconds from an observation to the monitor's verdict on it (zero: at once; "
        "measured: encode + latents + score as timed; the default is the paper's 1/13.98 s)",
    )
    latency_budget: float | None = _setting(
        CONTROL_PERIOD,
        "seconds the monitor's verdict may take before the watchdog raises the alarm",
    )
    retract_distance: float = _setting(
        RETRACT_DISTANCE,
        "how far --intervene retract withdraws the instrument along its shaft (m)",
    )

    def __post_init__(self) -> None:
        for name, setting in self.__dataclass_fields__.items():
            meta, value = setting.metadata, getattr(self, name)
            if meta.get("choices") is not None and value not in meta["choices"]:
                valid = ", ".join(sorted(meta["choices"]))
                raise ValueError(f"unknown {meta['kind']} {value!r}; valid: {valid}")
        check_statistic(self.statistic, self.threshold, self.view)
        measured = self.latency == "measured"
        if not measured and not (isinstance(self.latency, float | int) and self.latency >= 0):
            raise ValueError(f"latency must be seconds >= 0 or 'measured', not {self.latency!r}")


@dataclass(frozen=True, kw_only=True)
class EncoderSettings:
    """Which encoder computes the views' features, with which weights, on which device."""

    encoder: str = ""
    """The encoder's registered name (empty: the device's `twin.encoder.default_encoder`)."""
    encoder_weights: str | None = None
    """A pretrained weights file (None: `twin.encoder`'s search, else a seeded random init)."""
    device: str = "cpu"
    """Where the encoder, the policy and the monitor compute (`twin.device`: `cpu`, `cuda:0`)."""


def settings_of(config: Any, *kinds: type) -> dict[str, Any]:
    """The values `config` (any object with them as attributes: a config, parsed options) holds
    for the fields of the settings classes `kinds`."""
    return {f.name: getattr(config, f.name) for kind in kinds for f in fields(kind)}
