"""Followers' controllers on the bus: the sans-IO core, and real zenoh sessions."""

from __future__ import annotations

import socket
from pathlib import Path

import yaml

from gcs_bearing.mission import parse_mission

CASE3 = Path(__file__).resolve().parents[2] / "configs" / "case3.yaml"


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def mission_on_port(port: int, prefix: str):
    data = yaml.safe_load(CASE3.read_text())
    data["bus"] = {
        "prefix": prefix,
        "zenoh": {"mode": "peer", "listen": [f"tcp/127.0.0.1:{port}"], "connect": []},
    }
    return parse_mission(data, "case3-test")
