"""FleetTransport over real UDP on 127.0.0.1 (ports picked by the OS), bounded in time."""

from __future__ import annotations

import asyncio
from typing import Any

from support.udp import Recorder, run

from gcs_bearing.mavlink.events import CommandAccepted
from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mavlink.transport import (
    FleetTransport,
)


def test_a_vehicle_sim_vehicle_commanded_up_over_udp_climbs() -> None:
    from pathlib import Path

    import yaml

    from gcs_bearing.mavlink.frames import enu_to_ned
    from gcs_bearing.mission import parse_mission
    from vehicle_sim.server import FleetServer, ServerOptions
    from vehicle_sim.testing import free_port_block

    data = yaml.safe_load(
        (Path(__file__).resolve().parents[2] / "configs" / "case3.yaml").read_text()
    )
    data["vehicles"] = free_port_block(range(1, 7))
    mission = parse_mission(data, "case3 (test copy)")
    speed = 2.0

    async def scenario() -> None:
        # Spawned in the air (armed, Hold, the mission frame as its local frame): the
        # transport's setpoints alone make it climb, from case3's 10 m.
        server = FleetServer(mission, ServerOptions(speed=speed, seed=1, spawn="air"))
        await server.start()
        events = Recorder()
        links = {
            a.id: VehicleLink(a.id, mission.sysid(a.id), link_timeout=3.0) for a in mission.agents
        }
        fleet = FleetTransport(
            links, {a.id: mission.endpoint(a.id) for a in mission.agents}, events, speed=speed
        )
        await fleet.start()
        try:
            link = links[3]
            while not (link.connected and link.position is not None):
                await asyncio.sleep(0.01)
            up = enu_to_ned([0.0, 0.0, 1.0])

            async def stream(velocity: Any, seconds: float) -> None:
                end = fleet.now() + seconds
                while fleet.now() < end:
                    link.set_velocity_ned(velocity, fleet.now())
                    fleet.flush(3)
                    await asyncio.sleep(0.05 / speed)  # 20 Hz of fleet time

            await stream(up * 0.0, 1.2)  # setpoints flowing before OFFBOARD is asked for
            link.set_mode_offboard(fleet.now())
            fleet.flush(3)
            await stream(up * 0.0, 0.6)
            assert "MAV_CMD_DO_SET_MODE" in [e.name for e in events.of(CommandAccepted)], (
                events.events
            )
            z0 = server.fleet.position_enu(3)[2]
            await stream(up, 2.0)
            assert link.status is not None and link.status.mode == "OFFBOARD"
            climbed = server.fleet.position_enu(3)[2] - z0
            assert 1.2 < climbed < 2.3  # ~1 m/s for 2 s of fleet time, less the velocity lag
            assert link.position is not None and link.position.position_ned[2] < -(10.0 + 1.0)
        finally:
            fleet.close()
            server.close()

    run(scenario, timeout=8.0)
