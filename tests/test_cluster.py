"""Studies on Ray (`--cluster`): the same rollouts as in one process, an actor that dies has its
items rerun, and a cluster name that is not one is refused in one line. One local Ray with 2 CPUs
serves the tests of this file (started once, stopped after them)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lab.cluster import RayPool, parse_cluster
from lab.pool import use_cluster


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, log_to_driver=False, include_dashboard=False)
    yield
    ray.shutdown()


@pytest.fixture
def on_ray(local_ray: None) -> Iterator[None]:
    """This process's rollout pools on the session's Ray, for one test."""
    use_cluster("")
    yield
    use_cluster(None)


def test_rollouts_on_ray_equal_rollouts_in_one_process(  # type: ignore[no-untyped-def]
    tmp_path: Path, expert_setup, on_ray: None
) -> None:
    setup = expert_setup
    with replace(setup, root=tmp_path / "here", workers=1) as one:
        here, _ = one.collect("needle_drop", 5, 2, False, 2)
    with replace(setup, root=tmp_path / "ray", workers=2) as two:
        on_cluster, _ = two.collect("needle_drop", 5, 2, False, 2)
    assert [r.seed for r in on_cluster] == [r.seed for r in here] == [5, 6]
    for a, b in zip(here, on_cluster, strict=True):
        assert (a.success, a.failure_onset) == (b.success, b.failure_onset)
        np.testing.assert_array_equal(a.actions, b.actions)
        for scorer in a.scores:
            for view in a.scores[scorer]:
                np.testing.assert_array_equal(a.scores[scorer][view], b.scores[scorer][view])


def test_an_actor_that_dies_has_its_items_rerun(tmp_path: Path, local_ray: None) -> None:
    marker = tmp_path / "died once"

    def build() -> str:
        return "state"

    def task(item: int) -> tuple[int, int]:
        if item == 1 and not marker.exists():
            marker.touch()
            os._exit(1)  # the actor's process dies in the middle of item 1
        return item, os.getpid()

    with RayPool(2, build, (), 1) as pool:
        futures = [pool.submit(task, item) for item in range(4)]
        results = [f.result(timeout=120) for f in futures]
    assert marker.exists() and [item for item, _ in results] == [0, 1, 2, 3]


def test_a_state_that_cannot_be_built_is_its_own_error(local_ray: None) -> None:
    def build() -> str:
        raise ValueError("monitor.json is truncated; delete it to train again")

    with RayPool(1, build, (), 1) as pool, pytest.raises(ValueError, match="truncated"):
        pool.submit(str, 0).result(timeout=120)


def test_a_cluster_that_is_not_ray_is_refused_in_one_line() -> None:
    assert parse_cluster("ray") == "" and parse_cluster("ray:10.0.0.1:6379") == "10.0.0.1:6379"
    with pytest.raises(ValueError, match="unknown cluster 'slurm'; valid: ray, ray:ADDRESS"):
        parse_cluster("slurm")
    result = subprocess.run(
        [sys.executable, "-m", "lab.cli", "calibrate", "--task", "needle_pickup", "--cluster", "x"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "unknown cluster 'x'" in result.stderr
