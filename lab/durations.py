"""The rough durations a build announces for its stages: as measured on 2 cores with native bf16,
widened on a CPU without it (the measurements behind each number: docs/results/build.md)."""

from __future__ import annotations

from twin.encoder import amx_tiles, native_bf16

SLOWER_WITHOUT_NATIVE_BF16 = (2.0, 5.0)
"""How much longer a build's stages take on a 2-core CPU without native bf16 than the durations
they announce (a policy training step in fp32, a batch of the feature cache)."""

SLOWER_ENCODING_WITHOUT_AMX = 2.1
"""How much longer the bf16 encoder's stages take on a CPU with native bf16 but no AMX tiles
(AVX512-BF16 alone) than announced; training there is as fast as announced."""
SLOWER_INT8_ENCODING_WITHOUT_AMX = (1.7, 1.8)
"""The same for the int8 encoder (the default there). On a CPU without native bf16 the general
widening applies."""

OPENVINO_ENCODING_WITHOUT_AMX = (0.3, 0.4)
"""The same for the OpenVINO int8 encoder, faster than announced there (0.33 s per batch of 16
frames in `benchmarks/encoder_speed.py` against the announced 1.2)."""

SECONDS_PER_FRAME = 0.075
"""Both views of one frame through the default encoder (1.2 s per batch of 16 frames)."""
SECONDS_PER_DEMONSTRATION = 10
"""One demonstration recorded on one core."""
POLICY_TRAINING_MINUTES = 30
"""One policy training (6000 steps) alone."""
SIDE_BY_SIDE_MINUTES = 40
"""One policy training beside the monitor's, each on one core."""
MONITOR_TRAINING_MINUTES = 30
CALIBRATION_MINUTES = (30, 40)
"""19 calibration and 19 reference rollouts."""


def rough_minutes(
    low: float,
    high: float | None = None,
    encoding: bool = False,
    int8: bool = False,
    openvino: bool = False,
) -> str:
    """A stage's announced duration: `low` (to `high`) minutes as measured on 2 cores with native
    bf16, widened by `SLOWER_WITHOUT_NATIVE_BF16` on a CPU without it, and for an `encoding`
    stage by `SLOWER_ENCODING_WITHOUT_AMX` (`SLOWER_INT8_ENCODING_WITHOUT_AMX` for the `int8`
    encoder, `OPENVINO_ENCODING_WITHOUT_AMX` for the `openvino` one) on a CPU with native bf16
    but no AMX tiles."""
    high = low if high is None else high
    where = "on 2 cores"
    if not native_bf16():
        slow, slower = SLOWER_WITHOUT_NATIVE_BF16
        low, high, where = slow * low, slower * high, f"{where} without native bf16"
    elif encoding and not amx_tiles():
        slow, slower = (
            OPENVINO_ENCODING_WITHOUT_AMX
            if openvino
            else SLOWER_INT8_ENCODING_WITHOUT_AMX
            if int8
            else (SLOWER_ENCODING_WITHOUT_AMX,) * 2
        )
        low, high, where = slow * low, slower * high, f"{where} without AMX"
    if round(high) < 1:
        return f"under a minute {where}"
    span = f"{low:.0f}" if round(low) == round(high) else f"{low:.0f}-{high:.0f}"
    return f"about {span} minutes {where}"
