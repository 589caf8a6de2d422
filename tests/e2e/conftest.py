"""Fixtures of the end-to-end tests: child processes, always killed by pid."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from support.processes import Children


@pytest.fixture
def children() -> Iterator[Children]:
    c = Children()
    try:
        yield c
    finally:
        c.kill_all()
