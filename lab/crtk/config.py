"""What decides a served twin (`twin serve`) and a watch (`twin watch`); each is saved with its
record."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from bridge.arm import TIMEOUT
from bridge.topics import CAMERA_TOPICS
from lab.settings import EncoderSettings, SupervisionSettings, settings_of

if TYPE_CHECKING:
    from lab.closed_loop.config import RunConfig

CLOCKS = ("real", "lockstep")
"""`real`: paced by the wall clock; `lockstep`: the served twin waits for the watch's
`twin/step` after every state period."""


def check_clock(clock: str) -> None:
    if clock not in CLOCKS:
        raise ValueError(f"unknown clock {clock!r}; valid: {', '.join(CLOCKS)}")


@dataclass(frozen=True)
class ServeConfig(EncoderSettings):
    """What `twin serve` serves: the scenario, its seed, who drives (`lab.driving.DRIVERS`,
    from the policy folder `policy_dir`), the arm's namespace and the clock (and the encoder the
    policy drives on)."""

    scenario: str
    seed: int = 0
    policy: str = "act"
    policy_dir: str | None = None
    namespace: str = "PSM1"
    clock: str = "real"

    def __post_init__(self) -> None:
        check_clock(self.clock)


@dataclass(frozen=True)
class WatchConfig(SupervisionSettings, EncoderSettings):
    """Everything that decides a watch (with the shared settings: `lab.settings`; `latency`:
    lockstep, simulated seconds from a frame to the verdict on it, `real` measures it); saved as
    `config.json`. `policy` names whose calibrated thresholds apply (the driver on the arm);
    `duration` ends the watch after so many seconds of the arm's clock (None: when the arm is
    disabled, or `lab.crtk.watch.AFTER` s after the final state)."""

    task: str
    policy: str = "act"
    policy_dir: str | None = None
    namespace: str = "PSM1"
    fixed_topic: str = CAMERA_TOPICS["fixed"]
    wrist_topic: str = CAMERA_TOPICS["wrist"]
    clock: str = "real"
    duration: float | None = None
    state_timeout: float = TIMEOUT
    """Clock `real`: seconds an arm's state message stays fresh (the dVRK client's 0.1)."""
    seed: int | None = None
    """The served twin's seed where known (the record's title)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_clock(self.clock)
        if self.tracking == "on":
            raise ValueError(
                "twin watch has no tracking channel: it needs the targets the policy sent, and "
                "the watch sees only what the arm executes (its setpoint); the watchdog's "
                "tracking check runs in every watch"
            )
        if self.clock == "real":
            object.__setattr__(self, "latency", "measured")
        object.__setattr__(self, "encoder", self.run_config().encoder)

    def run_config(self) -> RunConfig:
        """The `twin run` configuration whose parts (encoder, monitor, thresholds) it loads."""
        from lab.closed_loop.config import RunConfig  # torch: not for `twin --help` (`lab.cli`)

        return RunConfig(
            scenario=self.task,
            policy=self.policy,
            policy_dir=self.policy_dir,
            **settings_of(self, SupervisionSettings, EncoderSettings),
        )
