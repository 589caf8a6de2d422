"""Link impairments without sockets: loss, latency, jitter, duplication, reproducibility."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mission import parse_mission
from vehicle_sim.fleet import SimFleet
from vehicle_sim.impair import ImpairmentSettings, LinkImpairment
from vehicle_sim.testing import mission_dict


def test_loss_drops_the_configured_fraction() -> None:
    link = LinkImpairment(ImpairmentSettings(loss=0.2), seed="s:1:up")
    delivered = sum(len(link.process(b"x", k * 0.01)) for k in range(10_000))
    assert 0.19 <= 1.0 - delivered / 10_000 <= 0.21
    assert link.dropped + link.passed == 10_000


def test_latency_jitter_and_duplication() -> None:
    link = LinkImpairment(ImpairmentSettings(latency=0.1, jitter=0.05, duplicate=0.5), seed=3)
    out = [link.process(b"x", 1.0) for _ in range(2000)]
    times = [t for batch in out for t, _ in batch]
    assert all(1.1 <= t <= 1.15 for t in times)
    assert 0.45 <= sum(len(b) == 2 for b in out) / 2000 <= 0.55
    assert max(times) - min(times) > 0.045  # jitter spreads them


def test_same_seed_same_fate() -> None:
    a = LinkImpairment(ImpairmentSettings(loss=0.3, jitter=0.01), seed="7:3:down")
    b = LinkImpairment(ImpairmentSettings(loss=0.3, jitter=0.01), seed="7:3:down")
    assert [a.process(b"x", 0.0) for _ in range(200)] == [b.process(b"x", 0.0) for _ in range(200)]


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="loss"):
        ImpairmentSettings(loss=1.5)
    with pytest.raises(ValueError, match="latency"):
        ImpairmentSettings(latency=-1.0)


def test_fleet_delays_commands_and_telemetry_by_the_latency() -> None:
    mission = parse_mission(
        mission_dict(
            [
                ("leader", (0.0, 0.0, 3.0), None),
                ("leader", (6.0, 0.0, 3.0), None),
                ("follower", (3.0, 4.0, 3.0), (3.0, 3.0, 3.0)),
            ],
            [(1, 3), (2, 3)],
        )
    )
    fleet = SimFleet(mission, impairments=ImpairmentSettings(latency=0.25))
    gcs = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    fleet.receive(3, gcs.ping_encode(42, 1, 0, 0).pack(gcs), 1.0)
    pongs = []
    t = 1.0
    while t < 2.0 and not pongs:
        t = round(t + 0.01, 6)
        for agent, data in fleet.datagrams_to_send(t):
            pongs += [
                (t, m)
                for m in gcs.parse_buffer(data) or []
                if m.get_type() == "PING" and agent == 3
            ]
    assert pongs and abs(pongs[0][0] - 1.5) <= 0.011  # 0.25 s each way
    assert fleet.next_timer() < float("inf")
