"""Large missions for benchmarks: N − 2 followers on a grid, two leaders below it.

The followers stand on a square grid of pitch 4 m (rows of up to 20) above the
x axis; the two leaders stand on the axis below the grid's two ends. Every
follower senses both leaders and the follower before it: three bearings each
(about 3 × N bearing keys on the bus), and since no follower is collinear with
the leaders, the two leader bearings alone pin it, so B_ff is non-singular
(Lemma 1) with λ_min bounded away from zero however large N is. Followers
start 0.5 m off target. Agents beyond id 255 reuse MAVLink sysids
((id − 1) mod 255 + 1), each on its own endpoint: a mission tells agents that share a
sysid apart by endpoint (docs/missions.md, Numbering and endpoints).

    python benchmarks/swarm.py 300 > /tmp/swarm-300.yaml
"""

from __future__ import annotations

import math
import sys
from typing import Any

import yaml


def swarm_mission(
    n: int,
    *,
    rate_hz: float = 50.0,
    ports: dict[str, int] | None = None,
    prefix: str | None = None,
    bus_listen: list[str] | None = None,
    faults: bool = True,
    epsilon: float = 0.1,
) -> dict[str, Any]:
    """The mission dict of an ``n``-agent strip (``n >= 3``)."""
    if n < 3:
        raise ValueError("a strip needs at least 3 agents")
    width = min(n - 2, 20)
    span = 4.0 * (width - 1)
    agents: list[dict[str, Any]] = [
        {"id": 1, "role": "leader", "target": [-4.0, 0.0]},
        {"id": 2, "role": "leader", "target": [span + 4.0, 0.0]},
    ]
    for k in range(n - 2):
        target = [4.0 * (k % width), 4.0 * (1 + k // width)]
        angle = 0.7 * k
        agents.append(
            {
                "id": k + 3,
                "role": "follower",
                "target": target,
                "initial": [target[0] + 0.5 * math.cos(angle), target[1] + 0.5 * math.sin(angle)],
            }
        )
    edges = [[i, 1] for i in range(3, n + 1)] + [[i, 2] for i in range(3, n + 1)]
    edges += [[i, i - 1] for i in range(4, n + 1)]
    entries = [{"id": i, "sysid": (i - 1) % 255 + 1} for i in range(256, n + 1)]
    mission: dict[str, Any] = {
        "name": f"swarm-{n}",
        "dimension": 2,
        "altitude": 10.0,
        "agents": agents,
        "edges": edges,
        "protocol": {"law": "continuous", "gain": 10.0, "epsilon": epsilon, "bound": "1 + t/(t+1)"},
        "control": {"rate_hz": rate_hz, "max_speed": 5.0, "tolerance": 0.5},
        # ``ports``: the vehicles' port fields (vehicle_sim.testing.free_port_block).
        "vehicles": {**(ports or {}), "entries": entries},
        "bus": {
            "prefix": prefix or f"gcs_bearing/swarm{n}",
            "zenoh": {"mode": "peer", "listen": bus_listen or [], "connect": []},
        },
    }
    if faults:
        mission["simulation"] = {
            "nonlinearity": ["t*sin(i*px*pi/8)/(3*(t+1))", "t*cos(i*py*pi/8)/(3*(t+1))"],
            "fault": ["(t+2)*cos(t+(i-1)*pi/15)/(6*(t+1))", "(t+2)*sin(t+(i-1)*pi/15)/(6*(t+1))"],
        }
    return mission


if __name__ == "__main__":
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    sys.stdout.write(yaml.safe_dump(swarm_mission(count), sort_keys=False))
