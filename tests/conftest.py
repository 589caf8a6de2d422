"""Suite-wide scheduling.

End-to-end tests (``@pytest.mark.e2e``) fly real processes — vehicle-sim, the
coordinator, agents — whose sampled control loops need the CPU when they ask
for it. On a 2-core machine two of them at once starve each other, so every
e2e test goes into one xdist group: ``pytest -n 2 --dist loadgroup`` (the
Makefile's command) runs them one after another on one worker while the unit
tests fill the other.
"""

from __future__ import annotations

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("e2e") is not None:
            item.add_marker(pytest.mark.xdist_group("e2e"))
