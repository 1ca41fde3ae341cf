"""Shared fixtures: a fresh seeded world per test."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from twin import World


@pytest.fixture
def world() -> Iterator[World]:
    with World(seed=0) as w:
        yield w
