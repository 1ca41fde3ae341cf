"""Shared fixtures: a fresh seeded world per test."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from twin import World


@pytest.fixture
def world() -> Iterator[World]:
    with World(seed=0) as w:
        yield w


@pytest.fixture(scope="session")
def one_demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dataset of one recorded needle-pickup expert episode (60 frames), shared read-only."""
    from twin.recording import record

    root = tmp_path_factory.mktemp("one_demo") / "needle"
    record("needle_pickup", root, 1, seed=0)
    return root


@pytest.fixture(scope="session")
def tiny_encoder():  # type: ignore[no-untyped-def]
    """The test-size encoder (same ViT family, 32 channels), seeded initialisation."""
    import warnings

    from twin.encoder import Encoder

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Encoder("dinov2_tiny")
