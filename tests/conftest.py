"""Suite-wide scheduling.

End-to-end tests (``@pytest.mark.e2e``) fly real processes — vehicle-sim, the
coordinator, agents — whose sampled control loops need the CPU when they ask
for it. On a 2-core machine two of them at once starve each other, so those
e2e tests go into one xdist group: ``pytest -n 2 --dist loadgroup`` (the
Makefile's command) runs them one after another on one worker while the unit
tests fill the other.

The e2e tests of ``LIGHT_MODULES`` run a vehicle-sim of a few vehicles against a
client or a daemon for a second or two and assert behaviour (locks, signing,
exit codes, counted losses), not a formation's error: they need little CPU
and no timing from it, so they run beside the unit tests instead of adding
~40 s to the serial lane.
"""

from __future__ import annotations

import pytest

LIGHT_MODULES = frozenset({"test_vehicle_e2e_udp", "test_foreign_traffic", "test_signing",
                           "test_transport", "test_agent"})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("e2e") is not None and item.module.__name__ not in LIGHT_MODULES:
            item.add_marker(pytest.mark.xdist_group("e2e"))
