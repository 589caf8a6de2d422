"""A table of bad mission files: each is refused with the field named, before anything flies.

Every row is a distinct way a mission can be wrong; the test checks both the
library error (file, field path, reason) and the command line (exit 2, the
message on stderr, nothing on stdout).
"""

from __future__ import annotations

import copy
import subprocess
import sys

import pytest
import yaml
from support.bad_missions import BAD, CASE3

from vehicle_sim.testing import free_port_block


@pytest.mark.parametrize(
    "case", ["malformed-yaml", "sysid-256", "expression-dunder-import", "not-unique-formation"]
)
def test_check_command_exits_2_with_the_message(tmp_path, case):
    build, field = {b[0]: (b[1], b[2]) for b in BAD}[case]
    path = tmp_path / f"{case}.yaml"
    path.write_text(build())
    proc = subprocess.run(
        [sys.executable, "-m", "gcs_bearing.cli", "check", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert str(path) in proc.stderr and field in proc.stderr
    assert proc.stdout == ""


@pytest.mark.parametrize(
    "case", ["expression-dunder-import", "not-unique-formation", "fence-target-outside"]
)
def test_run_on_a_bad_mission_exits_2_before_any_packet_is_sent(tmp_path, case):
    import time

    build = {b[0]: b[1] for b in BAD}[case]
    socks = _listeners(2 * len(CASE3["agents"]))
    try:
        # The bad mission's vehicles are our listening sockets (udpout: the GCS sends first).
        path = tmp_path / f"{case}.yaml"
        path.write_text(yaml.safe_dump(_udpout_to(yaml.safe_load(build()), socks)))
        proc = subprocess.run(
            [sys.executable, "-m", "gcs_bearing.cli", "run", str(path), "--until", "1"],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        time.sleep(0.2)
        assert proc.returncode == 2, proc.stderr
        assert str(path) in proc.stderr
        assert _received(socks) == 0, "a packet left before the mission was refused"

        # The same sockets do hear a run of a good mission (the check above can fail).
        good = tmp_path / "good.yaml"
        good.write_text(yaml.safe_dump(_udpout_to(CASE3, socks)))
        child = subprocess.Popen(
            [sys.executable, "-m", "gcs_bearing.cli", "run", str(good), "--until", "1", "--quiet"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            deadline = time.monotonic() + 30
            heard = 0
            while heard == 0 and time.monotonic() < deadline and child.poll() is None:
                time.sleep(0.05)
                heard = _received(socks)
            assert heard > 0
        finally:
            child.kill()
            child.wait(10)
    finally:
        for s in socks:
            s.close()


def _listeners(n: int) -> list:
    import socket

    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    return socks


def _udpout_to(data: dict, socks: list) -> dict:
    """Every agent's vehicle at one of ``socks`` (udpout: the GCS sends first, from a free
    local port of its own)."""
    data = copy.deepcopy(data)
    ids = [a["id"] for a in data["agents"]]
    data["vehicles"] = {
        **free_port_block(ids),
        "entries": [
            {"id": a["id"], "connection": f"udpout://127.0.0.1:{s.getsockname()[1]}"}
            for a, s in zip(data["agents"], socks, strict=False)
        ],
    }
    return data


def _received(socks: list) -> int:
    n = 0
    for s in socks:
        while True:
            try:
                s.recv(65536)
            except BlockingIOError:
                break
            n += 1
    return n
