"""Training curves (`lab.train.curves`): a training's per-step log as `training.csv` and
`training.png`, one panel per stage; a line cut short by an interruption is left out."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from lab.train.curves import LOG, PLOT, TABLE, write_curves


def test_the_log_becomes_a_table_and_a_plot_per_stage(tmp_path: Path) -> None:
    lines = [json.dumps({"stage": "vae/wrist", "step": k, "loss": 1.0 / (k + 1)}) for k in range(3)]
    lines += [json.dumps({"stage": "rnd", "step": k, "loss": 0.5, "mse": 0.1}) for k in range(2)]
    (tmp_path / LOG).write_text("\n".join(lines) + '\n{"stage": "rnd", "st')  # killed mid-line
    write_curves(tmp_path)
    rows = list(csv.DictReader((tmp_path / TABLE).open()))
    assert [(r["stage"], int(r["step"])) for r in rows] == [
        ("vae/wrist", 0), ("vae/wrist", 1), ("vae/wrist", 2), ("rnd", 0), ("rnd", 1)
    ]  # fmt: skip
    assert float(rows[1]["loss"]) == 0.5 and rows[3]["mse"] == "0.1" and rows[0]["mse"] == ""
    assert (tmp_path / PLOT).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_policy_log_has_one_stage(tmp_path: Path) -> None:
    (tmp_path / LOG).write_text(json.dumps({"step": 0, "loss": 2.0, "l1_loss": 1.0}) + "\n")
    write_curves(tmp_path)
    (row,) = csv.DictReader((tmp_path / TABLE).open())
    assert row == {"stage": "policy", "step": "0", "loss": "2.0", "l1_loss": "1.0"}
