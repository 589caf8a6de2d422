"""A test host in its own network namespace, joined to this one by a veth pair.

The namespace, the veth pair and their addresses are made by the test and
removed after it; the addresses live on that link only (a /30 from a block no
host route uses), so nothing the test sends leaves the machine. If the
namespace cannot be made, :func:`test_host` raises :class:`NetnsUnavailable`
with the exact command and its error, and the test fails saying so.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass


class NetnsUnavailable(RuntimeError):
    pass


@dataclass(frozen=True)
class TestHost:
    name: str  # the namespace
    host_ip: str  # our end of the veth
    ns_ip: str  # the namespace's end

    def command(self, *argv: str) -> list[str]:
        """``argv`` run inside the namespace."""
        return ["ip", "netns", "exec", self.name, *argv]


def _run(*argv: str) -> None:
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=20, check=False)
    except FileNotFoundError as exc:
        raise NetnsUnavailable(f"`{' '.join(argv)}`: {exc}") from None
    if proc.returncode != 0:
        raise NetnsUnavailable(
            f"`{' '.join(argv)}` failed ({proc.returncode}): {proc.stderr.strip()}"
            + ("" if os.geteuid() == 0 else " (not running as root)")
        )


@contextmanager
def test_host(tag: int | None = None) -> Iterator[TestHost]:
    tag = os.getpid() % 10000 if tag is None else tag
    name = f"gbns{tag}"
    host_if, ns_if = f"gbh{tag}", f"gbn{tag}"
    # 10.213.<hi>.<lo>/30 per test process: both ends are ours.
    block = (tag % 16000) * 4
    hi, lo = 200 + block // 65536 % 50, block // 256 % 256
    base = block % 256
    host_ip, ns_ip = f"10.{hi}.{lo}.{base + 1}", f"10.{hi}.{lo}.{base + 2}"
    made: list[list[str]] = []
    try:
        _run("ip", "netns", "add", name)
        made.append(["ip", "netns", "del", name])
        _run("ip", "link", "add", host_if, "type", "veth", "peer", "name", ns_if)
        made.append(["ip", "link", "del", host_if])
        _run("ip", "link", "set", ns_if, "netns", name)
        _run("ip", "addr", "add", f"{host_ip}/30", "dev", host_if)
        _run("ip", "link", "set", host_if, "up")
        _run("ip", "netns", "exec", name, "ip", "addr", "add", f"{ns_ip}/30", "dev", ns_if)
        _run("ip", "netns", "exec", name, "ip", "link", "set", ns_if, "up")
        _run("ip", "netns", "exec", name, "ip", "link", "set", "lo", "up")
        yield TestHost(name, host_ip, ns_ip)
    finally:
        for argv in reversed(made):
            subprocess.run(argv, capture_output=True, timeout=20, check=False)
