"""The offline commands, `gcs-bearing check` and `gcs-bearing simulate`, as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from support.processes import CONFIGS, SUMMARY_KEYS

CASE3 = CONFIGS / "case3.yaml"


def test_simulate_json_prints_exactly_one_object_with_every_design_key():
    exe = Path(sys.executable).parent / "gcs-bearing"
    proc = subprocess.run(
        [str(exe), "simulate", str(CASE3), "--until", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    data = json.loads(lines[0])
    assert set(data) >= SUMMARY_KEYS
    assert data["mission"] == "case3" and data["law"] == "continuous" and data["t_end"] == 2.0
    assert data["formation_error"] < 0.05  # offline, case 3 converges in about 0.15 s
    assert data["converged_at"] is not None and data["min_distance"] > 1.0
