"""Suite-wide: the marker of each test comes from its folder, and heavy flights run in one lane.

- ``tests/unit/``: one part, no sockets and no processes (in-memory pairs are fine);
- ``tests/integration/``: several parts together in this process, over real sockets or a
  real zenoh session;
- ``tests/e2e/``: the product's own processes (vehicle-sim, ``gcs-bearing run``, agents,
  the demo) and the reference clients against each other.

Shared helpers live in ``tests/support/`` (on the path through ``pythonpath``); no test
module imports another.

End-to-end tests that fly a formation need the CPU when their sampled loops ask for it,
and on a 2-core machine two of them at once starve each other: they go into one xdist
group, so ``pytest -n 2 --dist loadgroup`` (the Makefile's command) runs them one after
another on one worker while the rest fill the other. Those in ``LIGHT_MODULES`` run a few
vehicles for a second or two and assert behaviour (locks, signing, exit codes, counted
losses), not a formation's error, so they run beside the rest.
"""

from __future__ import annotations

from pathlib import Path

import pytest

FOLDERS = ("unit", "integration", "e2e")
LIGHT_MODULES = frozenset(
    {
        "test_vehicle_sim_udp",
        "test_foreign_traffic_e2e",
        "test_signing_e2e",
        "test_transport_e2e",
        "test_agent_e2e",
        "test_bad_missions_e2e",
        "test_cli_e2e",
    }
)
_HERE = Path(__file__).resolve().parent


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        folder = Path(item.path).resolve().relative_to(_HERE).parts[0]
        if folder not in FOLDERS:
            raise pytest.UsageError(
                f"{item.nodeid}: tests live in tests/unit, tests/integration or tests/e2e"
            )
        item.add_marker(getattr(pytest.mark, folder))
        if folder == "e2e" and item.module.__name__ not in LIGHT_MODULES:
            item.add_marker(pytest.mark.xdist_group("e2e"))
