"""Every file dvrk-twin reads back, damaged every way a disk, a kill or a wrong copy damages it
(corrupt, truncated, mismatched), is refused by the command that reads it: exit code 1, a last line
on stderr that names the file and how to make it again, no traceback, and nothing written."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from lab.cli import main

TINY = ("--task", "needle_pickup", "--encoder", "dinov2_tiny")
CALIBRATE = ("calibrate", *TINY, "--policy", "expert", "--episodes", "1", "--alpha", "0.5")
CALIBRATE += ("--workers", "1")
EVAL = ("eval", "policy", *TINY, "--policy-dir", "policy", "--episodes", "1", "--workers", "1")
TRAIN = ("train", "policy", *TINY, "--size", "tiny", "--steps", "1", "--batch-size", "2")
TRAIN += ("--demos", "demos", "--episodes", "1", "--members", "1", "--out", "retrained")
RUN = ("run", "--scenario", "needle_pickup", "--policy", "expert", "--encoder", "dinov2_tiny")
RUN += ("--out", "run")


def corrupt(path: Path) -> None:
    path.write_bytes(b"\x00not what it should be\xff\n" * 4)


def truncated(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def edited(change: Callable[[dict], None]) -> Callable[[Path], None]:
    """A damage that rewrites a JSON file with `change` applied: well-formed but mismatched."""

    def damage(path: Path) -> None:
        record = json.loads(path.read_text())
        change(record)
        path.write_text(json.dumps(record))

    return damage


def other_encoder(record: dict) -> None:
    record["encoder"] = "dinov2_tiny[random-init]@000000000000"


def wider_world_model(record: dict) -> None:
    record["world_model"]["hidden"] *= 2


def no_seeds(record: dict) -> None:
    del record["seeds"]


MONITOR = "artifacts/monitor/needle_pickup/*/"
CASES = [
    # (file, damage, command, what the last line says)
    ("policy/twin_policy.json", corrupt, EVAL, "twin_policy.json is corrupt"),
    ("policy/twin_policy.json", truncated, EVAL, "twin_policy.json is corrupt"),
    ("policy/twin_policy.json", edited(other_encoder), EVAL, "encoder"),
    ("policy/model.safetensors", corrupt, EVAL, "cannot load policy checkpoint"),
    ("policy/model.safetensors", truncated, EVAL, "cannot load policy checkpoint"),
    ("policy/config.json", corrupt, EVAL, "cannot load policy checkpoint"),
    ("policy/config.json", truncated, EVAL, "cannot load policy checkpoint"),
    (MONITOR + "monitor.json", corrupt, CALIBRATE, "monitor.json is corrupt"),
    (MONITOR + "monitor.json", truncated, CALIBRATE, "monitor.json is corrupt"),
    (MONITOR + "monitor.json", edited(other_encoder), CALIBRATE, "was made with encoder"),
    (MONITOR + "monitor.json", edited(wider_world_model), CALIBRATE, "cannot load monitor"),
    (MONITOR + "monitor.safetensors", corrupt, CALIBRATE, "cannot load monitor"),
    (MONITOR + "monitor.safetensors", truncated, CALIBRATE, "cannot load monitor"),
    (MONITOR + "progress.npz", corrupt, CALIBRATE, "progress.npz cannot be read"),
    (MONITOR + "progress.npz", truncated, RUN, "progress.npz cannot be read"),
    (MONITOR + "thresholds_expert.json", corrupt, RUN, "thresholds_expert.json cannot be read"),
    (MONITOR + "thresholds_expert.json", truncated, RUN, "thresholds_expert.json cannot be read"),
    ("runs/study/**/200000.npz", corrupt, CALIBRATE, ".npz cannot be read"),
    ("runs/study/**/200000.npz", truncated, CALIBRATE, ".npz cannot be read"),
    ("demos/twin_recording.json", corrupt, TRAIN, "twin_recording.json cannot be read"),
    ("demos/twin_recording.json", edited(no_seeds), TRAIN, "twin_recording.json has no seeds"),
    ("demos/data/chunk-000/file-000.parquet", truncated, TRAIN, "demos cannot be read"),
    ("demos/features/*/meta.json", corrupt, TRAIN, "meta.json cannot be read"),
    ("demos/features/*/wrist.npy", truncated, TRAIN, "wrist.npy cannot be read"),
    ("encoder.safetensors", corrupt, CALIBRATE, "cannot read encoder weights"),
    ("encoder.safetensors", truncated, CALIBRATE, "cannot read encoder weights"),
    ("encoder.pt", corrupt, CALIBRATE, "cannot read encoder weights"),
    (MONITOR + "monitor.safetensors", None, CALIBRATE, "does not match the encoder"),
]
"""A `None` damage gives the command the file as it is (the monitor's weights as the encoder's)."""

REMEDIES = ("delete", "to train it again", "to record it again", "give", "weights")


@pytest.fixture(scope="module")
def workspace(
    tmp_path_factory: pytest.TempPathFactory, tiny_monitored: Path, one_demo: Path
) -> Path:
    """The tiny monitored folder with the demonstrations (`demos`, their feature cache
    included), a tiny policy (`policy`) and the tiny encoder's weights in two formats."""
    import torch
    from safetensors.torch import save_file

    from twin.encoder import Encoder

    root = tmp_path_factory.mktemp("workspace")
    shutil.copytree(tiny_monitored, root, dirs_exist_ok=True)
    shutil.copytree(one_demo, root / "demos")
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(root)
        assert main([*TRAIN[:-1], "policy"]) == 0
    state = Encoder.quiet("dinov2_tiny").vit.state_dict()
    save_file({k: v.contiguous() for k, v in state.items()}, str(root / "encoder.safetensors"))
    torch.save(state, root / "encoder.pt")
    return root


def files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


@pytest.mark.parametrize(
    ("pattern", "damage", "command", "message"),
    [
        pytest.param(*case, id=f"{case[0]}-{getattr(case[1], '__name__', 'as is')}")
        for case in CASES
    ],
)
def test_a_damaged_file_is_refused_in_one_line(
    pattern: str,
    damage: Callable[[Path], None] | None,
    command: tuple[str, ...],
    message: str,
    workspace: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    shutil.copytree(workspace, tmp_path, dirs_exist_ok=True)
    (path,) = tmp_path.glob(pattern)
    if damage is not None:
        damage(path)
    if path.name.startswith("encoder") or damage is None:
        command = (*command, "--encoder-weights", str(path))
    before = files(tmp_path)
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    code = main(list(command))
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert code == 1, err[-2000:]
    assert "Traceback" not in err
    assert last.startswith("twin: error: ") and message in last, last
    assert any(word in last for word in REMEDIES), last
    assert files(tmp_path) == before, files(tmp_path) ^ before  # nothing written, nothing left


def test_a_recording_killed_in_an_episode_is_put_back_to_its_last_finished_one(
    workspace: Path, tmp_path: Path
) -> None:
    from lab.data.datasets import open_dataset

    demos = tmp_path / "demos"
    shutil.copytree(workspace / "demos", demos)
    info = (demos / "meta" / "info.json").read_text()
    # what lerobot's writer leaves when killed in the next episode: a parquet file without its
    # footer, and info.json rewritten in place (half of it, here)
    (demos / "data" / "chunk-000" / "file-001.parquet").write_bytes(b"PAR1 unfinished")
    (demos / "meta" / "info.json").write_text(info[: len(info) // 2])
    dataset = open_dataset(demos)
    assert dataset.num_episodes == 1 and len(dataset.hf_dataset) == 60
    assert not (demos / "data" / "chunk-000" / "file-001.parquet").exists()
    assert (demos / "meta" / "info.json").read_text() == info
