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

            def accepted() -> list[str]:
                return [e.name for e in events.of(CommandAccepted)]

            await stream(up * 0.0, 1.2)  # setpoints flowing before OFFBOARD is asked for
            link.set_mode_offboard(fleet.now())
            fleet.flush(3)
            for _ in range(10):  # the ACK, within 3 s of fleet time on a busy host
                await stream(up * 0.0, 0.3)
                if "MAV_CMD_DO_SET_MODE" in accepted():
                    break
            assert "MAV_CMD_DO_SET_MODE" in accepted(), events.events
            t0, z0 = server.fleet.t, server.fleet.position_enu(3)[2]
            await stream(up, 2.0)
            assert link.status is not None and link.status.mode == "OFFBOARD"
            # ~1 m/s for the simulated time that passed (2 s, less on a host too busy for real
            # time: the simulation then runs slower), less the velocity lag.
            flown, climbed = server.fleet.t - t0, server.fleet.position_enu(3)[2] - z0
            assert flown > 1.0
            assert flown - 0.8 < climbed < flown + 0.3, (flown, climbed)
            assert link.position is not None and link.position.position_ned[2] < -(10.0 + 1.0)
        finally:
            fleet.close()
            server.close()

    run(scenario, timeout=8.0)
