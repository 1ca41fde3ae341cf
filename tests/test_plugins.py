"""Plug-ins (`lab.plugins`): a package installed offline from a local path (tests/plugin_example)
registers a failure mode and an intervention through the entry-point group `dvrk_twin.plugins`;
they appear in `twin list`, drive `twin run`, and an offline study of that mode alone
(`--modes`) rolls out in spawned workers, which find the plug-in too."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).parent / "plugin_example"
TINY = ("--encoder", "dinov2_tiny", "--policy", "expert")


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder the example plug-in is installed into (with its entry points), offline."""
    target = tmp_path_factory.mktemp("plugins")
    install = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps"]
    install += ["--no-build-isolation", "--no-index", "--target", str(target), str(EXAMPLE)]
    done = subprocess.run(install, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return target


def twin(*args: str, cwd: Path, path: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(path), *sys.path])}
    command = [sys.executable, "-m", "lab.cli", *args]
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_a_plugin_is_listed_run_and_studied(
    plugin_path: Path, tiny_monitored: Path, tmp_path: Path
) -> None:
    listed = twin("list", cwd=tmp_path, path=plugin_path)
    assert listed.returncode == 0, listed.stderr[-2000:]
    assert "long_release" in listed.stdout.split("needle_pickup: ")[1].splitlines()[0]
    assert "interventions: none, pause, hold, retract, handoff, freeze" in listed.stdout
    assert "plug-ins: example" in listed.stdout

    shutil.copytree(tiny_monitored, tmp_path, dirs_exist_ok=True)
    scenario = ("--scenario", "needle_pickup/long_release", "--intervene", "freeze")
    run = twin("run", *scenario, *TINY, "--out", "run", "--json", cwd=tmp_path, path=plugin_path)
    assert run.returncode == 0, run.stderr[-2000:]
    metrics = json.loads(run.stdout)
    assert metrics["scenario"] == "needle_pickup/long_release"
    assert metrics["intervention"] == "freeze"

    study = ("study", "offline", "--task", "needle_pickup", *TINY, "--alpha", "0.5")
    study += ("--per-mode", "1", "--nominal", "1", "--calibration", "1", "--workers", "2")
    done = twin(*study, "--modes", "long_release", cwd=tmp_path, path=plugin_path)
    assert done.returncode == 0, done.stderr[-2000:]
    (table,) = (tmp_path / "runs" / "study").rglob("modes_long_release/table.csv")
    rows = [line.split(",")[0] for line in table.read_text().splitlines()]
    assert [row for row in rows if "release" in row or "needle_drop" in row] == [
        "long_release (1 failed of 1 run)"
    ]
    assert list((tmp_path / "runs" / "study").rglob("needle_pickup__long_release/*.npz"))


def test_a_plugin_that_fails_to_load_is_one_line(tmp_path: Path) -> None:
    info = tmp_path / "broken-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[dvrk_twin.plugins]\nbroken = no_such_module_here\n")
    result = twin("list", cwd=tmp_path, path=tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines() == [
        "twin: error: plug-in broken (no_such_module_here) failed to load: "
        "ModuleNotFoundError: No module named 'no_such_module_here'"
    ]


HANDOFF_EXAMPLE = Path(__file__).parents[1] / "examples" / "handoff_plugin"


def test_the_handoff_example_is_compared_with_the_built_ins_on_the_same_alarms(
    tiny_monitored: Path, tmp_path: Path
) -> None:
    """docs/plugins.md's example, installed offline, in a tiny online study beside the built-ins:
    its rows come from the same stored rollouts and alarms as theirs."""
    target = tmp_path / "site"
    install = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps"]
    install += ["--no-build-isolation", "--no-index", "--target", str(target), str(HANDOFF_EXAMPLE)]
    done = subprocess.run(install, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    work = tmp_path / "work"
    shutil.copytree(tiny_monitored, work)
    listed = twin("list", cwd=work, path=target)
    assert "gentle_handoff" in listed.stdout and "late_surgeon" in listed.stdout
    study = ("study", "online", "--task", "needle_pickup", *TINY, "--threshold", "episode")
    study += ("--modes", "needle_drop", "--per-mode", "1", "--nominal", "1", "--videos", "0")
    study += ("--intervene", "handoff,gentle_handoff")
    study += ("--operators", "scripted_expert,late_surgeon", "--workers", "1")
    ran = twin(*study, cwd=work, path=target)
    assert ran.returncode == 0, ran.stderr[-3000:]
    (table,) = (work / "runs" / "study_online").rglob("modes_needle_drop/table.csv")
    rows = {(r["intervention"], r["scenario"]): r for r in csv.DictReader(table.open())}
    labels = ["handoff", "handoff+late_surgeon", "gentle_handoff", "gentle_handoff+late_surgeon"]
    assert sorted({i for i, _ in rows}) == sorted(labels)
    drop = [rows[(label, "needle_drop")] for label in labels]
    assert len({r["detection rate"] for r in drop}) == 1  # the same alarms for every one
    assert len({r["median TTD s"] for r in drop}) == 1
    paired = list(csv.DictReader((table.parent / "paired.csv").open()))
    assert {r["intervention"] for r in paired} == set(labels)
