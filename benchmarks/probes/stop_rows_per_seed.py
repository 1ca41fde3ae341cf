"""Why do two failure modes give the same row of the stop benchmark? Per seed, for each mode: the
failure's onset, the expert's phase at the alarm, the commanded joint speed of the yaw, pitch and
insertion then and the stop's tip distance, to four decimals (`benchmarks/stop_profile.py`'s stop).

    .venv/bin/python benchmarks/probes/stop_rows_per_seed.py --task needle_pickup \
        --modes blood_occlusion,execution_mismatch [--seeds 20] [--intervene pause]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from handoff_recovery import drive_to_alarm  # noqa: E402
from stop_profile import stop  # noqa: E402

from lab.defaults import PAPER_LATENCY  # noqa: E402
from scenarios import Scenario  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--modes", required=True, help="comma-separated failure modes")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--delay", type=int, default=3)
    parser.add_argument("--intervene", default="pause")
    args = parser.parse_args()
    modes = args.modes.split(",")
    heads = [f"{m}: onset, phase, joint speed, distance mm" for m in modes]
    print("| seed | " + " | ".join(heads) + " |")
    print("|---" * (len(modes) + 1) + "|")
    scenarios = {m: Scenario(f"{args.task}/{m}") for m in modes}
    for seed in range(args.seeds):
        cells = []
        for scenario in scenarios.values():
            if not drive_to_alarm(scenario, seed, args.delay):
                cells.append("never fired")
                continue
            assert scenario.world is not None and scenario.failure is not None
            phase = scenario.expert.phase
            speed = float(abs(scenario.world.psm.setpoint_js().velocity[:3]).sum())
            metrics = stop(scenario, args.intervene, PAPER_LATENCY)
            onset = scenario.failure.onset
            cells.append(f"{onset}, {phase}, {speed:.5f}, {metrics['distance_mm']:.4f}")
        print(f"| {seed} | " + " | ".join(cells) + " |", flush=True)
    for scenario in scenarios.values():
        scenario.close()


if __name__ == "__main__":
    main()
