"""The ``netlab`` fixture: a fresh NetLab per test, always torn down; skips with the reason."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.environment import skip_unless_ci
from tests.netns.netlab import NetLab, unavailable_reason


@pytest.fixture(scope="session")
def netns_available() -> None:
    reason = unavailable_reason()
    if reason is not None:
        skip_unless_ci(f"network-namespace tests skipped: {reason}")


@pytest.fixture()
def netlab(netns_available: None) -> Iterator[NetLab]:
    lab = NetLab()
    try:
        yield lab
    finally:
        lab.close()
