"""The in-memory flight harness: `gcs-bearing run`'s daemon paired with vehicle_sim's
SimFleet on explicit time. It lives in ``benchmarks/memflight.py`` (benchmarks/family.py
flies it too); this module puts that folder on the path and re-exports it."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from memflight import EXCHANGE_HZ, MemoryFlight

__all__ = ["EXCHANGE_HZ", "MemoryFlight"]
