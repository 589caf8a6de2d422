"""vehicle-sim over real UDP, driven by the real MAVSDK 4.1 (ctypes binding, mavsdk.asyncio)."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import pytest

from vehicle_sim.testing import SimProcess, mission_dict, write_mission

pytestmark = pytest.mark.timeout(90)

SPEED = 2.0  # simulation seconds per real second


def _mission(tmp_path: Path) -> Path:
    # No nonlinearity/fault: the vehicle flies exactly what it is told (after the lag).
    data = mission_dict(
        [
            ("leader", (0.0, 0.0, 3.0), None),
            ("leader", (6.0, 0.0, 3.0), None),
            ("follower", (3.0, 4.0, 3.0), (3.0, 3.0, 3.0)),
        ],
        [(1, 3), (2, 3)],
    )
    return write_mission(tmp_path / "mission.yaml", data)


async def _until(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if await predicate():
            return True
        await asyncio.sleep(0.05)
    return bool(await predicate())


def test_mavsdk_connects_flies_offboard_velocity_climbs_holds_and_lands(tmp_path: Path) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    from gcs_bearing.mission import load_mission

    path = _mission(tmp_path)
    mission = load_mission(path)
    _, host, port, _ = mission.endpoint(3)

    async def scenario() -> None:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://{host}:{port}")
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            assert await system.get_system_id() == 3
            telemetry, action, offboard = (
                TelemetryAsync(system),
                ActionAsync(system),
                OffboardAsync(system),
            )

            async def have_position() -> bool:
                pv = await telemetry.position_velocity_ned()
                pos = await telemetry.position()
                return not math.isnan(pv.position.down_m) and not math.isnan(
                    pos.relative_altitude_m
                )

            assert await _until(have_position, 5.0)
            pv = await telemetry.position_velocity_ned()
            # Spawned at ENU (3, 3, 3): NED north 3, east 3, down -3.
            assert abs(pv.position.north_m - 3.0) < 0.05 and abs(pv.position.east_m - 3.0) < 0.05
            assert abs(pv.position.down_m + 3.0) < 0.05
            pos = await telemetry.position()
            assert abs(pos.relative_altitude_m - 3.0) < 0.05
            assert 47.39 < pos.latitude_deg < 47.41 and 8.54 < pos.longitude_deg < 8.56

            await action.arm()
            assert await _until(telemetry.armed, 3.0)

            # MAVSDK refuses to start before a setpoint is set; set_velocity_ned sends one at
            # once and then streams it at 20 Hz, and PX4 takes OFFBOARD with a setpoint
            # younger than COM_OF_LOSS_T.
            with pytest.raises(OffboardError):
                await offboard.start()
            await offboard.set_velocity_ned(VelocityNedYaw(1.5, -1.0, 0.0, 0.0))
            await offboard.start()

            async def in_offboard() -> bool:
                return await telemetry.flight_mode() == FlightMode.OFFBOARD

            assert await _until(in_offboard, 3.0)
            await asyncio.sleep(1.0 / SPEED)  # the inner loop settles (velocity_tau 0.1 s)
            a = await telemetry.position_velocity_ned()
            t_a = time.monotonic()
            await asyncio.sleep(2.0 / SPEED)
            b = await telemetry.position_velocity_ned()
            t_b = time.monotonic()
            sim_dt = (t_b - t_a) * SPEED
            dn = (b.position.north_m - a.position.north_m) / sim_dt
            de = (b.position.east_m - a.position.east_m) / sim_dt
            assert abs(dn - 1.5) < 0.15 and abs(de + 1.0) < 0.1, (dn, de)
            assert abs(b.velocity.north_m_s - 1.5) < 0.15 and abs(b.velocity.east_m_s + 1.0) < 0.1
            assert abs(b.position.down_m - a.position.down_m) < 0.05  # level

            # Climb: negative down velocity raises the z-up altitude.
            alt0 = (await telemetry.position()).relative_altitude_m
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.0, 0.0))
            await asyncio.sleep(1.5 / SPEED)
            pos = await telemetry.position()
            pv = await telemetry.position_velocity_ned()
            assert pos.relative_altitude_m > alt0 + 0.8
            assert abs(pv.velocity.down_m_s + 1.0) < 0.1

            await offboard.stop()

            async def holding() -> bool:
                return await telemetry.flight_mode() == FlightMode.HOLD

            assert await _until(holding, 3.0)
            await asyncio.sleep(1.0 / SPEED)
            h1 = await telemetry.position_velocity_ned()
            await asyncio.sleep(1.0 / SPEED)
            h2 = await telemetry.position_velocity_ned()
            moved = math.dist(
                (h1.position.north_m, h1.position.east_m, h1.position.down_m),
                (h2.position.north_m, h2.position.east_m, h2.position.down_m),
            )
            assert moved < 0.1, moved

            await action.land()

            async def disarmed() -> bool:
                return not await telemetry.armed()

            assert await _until(disarmed, 20.0 / SPEED + 5.0)
            assert not await telemetry.in_air()
            assert abs((await telemetry.position()).relative_altitude_m) < 0.05

    # Spawned in the air at its initial point, hovering armed in Hold, its local frame the
    # mission frame (vehicle-sim's fast option; PX4 boots on the ground, see test_px4_sitl).
    with SimProcess(path, "--speed", str(SPEED), "--spawn", "air") as sim:
        asyncio.run(asyncio.wait_for(scenario(), 70.0))
        assert sim.proc is not None and sim.proc.poll() is None
