"""Flying a mission: the controllers bus, the daemon and the run's log, set up and torn down.

:func:`fly` is what ``gcs-bearing run`` and ``demo`` do once the mission is checked; it
returns the run's :class:`~gcs_bearing.fleet.report.Summary` (the exit code is inside)
and raises :class:`FlightRefused` when something stops it before anything moves.
"""

from __future__ import annotations

import asyncio
from collections.abc import Collection
from pathlib import Path

from gcs_bearing.bus.controllers import AgentNotReady, BusControllers
from gcs_bearing.bus.session import BusError
from gcs_bearing.exit_codes import EXIT_BAD_INPUT, EXIT_LOST
from gcs_bearing.fleet.daemon import Daemon
from gcs_bearing.fleet.live import make_view
from gcs_bearing.fleet.report import Summary
from gcs_bearing.mavlink.transport import TransportError, run_event_loop
from gcs_bearing.mission import Mission
from gcs_bearing.records.run import TLOG_NAME, RunRecorder, TlogWriter

__all__ = ["FlightRefused", "fly", "open_controllers"]

#: Distributed runs wait this long (wall s) for every follower's agent before anything moves.
AGENTS_TIMEOUT = 10.0


class FlightRefused(Exception):
    """The run could not start; ``code`` is the exit code (2 bad input, 3 a vehicle or agent
    missing)."""

    def __init__(self, message: str, code: int = EXIT_BAD_INPUT) -> None:
        super().__init__(message)
        self.code = code


def open_controllers(
    mission: Mission, *, distributed: bool = False, owned: Collection[int] | None = None
) -> BusControllers:
    """The zenoh bus between the tick loop and the followers' controllers.

    Embedded (the default) evaluates every owned follower's controller in this process and
    puts every bearing and command on the bus for observers; distributed waits for each
    follower's ``gcs-bearing agent`` first.
    """
    followers = None if owned is None else set(owned)
    try:
        bus = BusControllers(mission, distributed=distributed, followers=followers)
    except BusError as exc:
        raise FlightRefused(f"bus: {exc}") from None
    if distributed:
        try:
            asyncio.run(bus.wait_for_agents(timeout=AGENTS_TIMEOUT))
        except AgentNotReady as exc:
            bus.close()
            raise FlightRefused(f"{exc}; nothing was armed or moved", EXIT_LOST) from None
    return bus


def fly(
    mission: Mission,
    *,
    until: float | None,
    speed: float = 1.0,
    log_dir: Path | None = None,
    quiet: bool = True,
    distributed: bool = False,
    owned: Collection[int] | None = None,
) -> Summary:
    """Fly the mission's vehicles once; with ``log_dir`` the tlog, run record and summary go
    there."""
    bus = open_controllers(mission, distributed=distributed, owned=owned)
    tlog = recorder = None
    try:
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
            tlog = TlogWriter(log_dir / TLOG_NAME)
            recorder = RunRecorder(mission)
        try:  # a bad signing key or state directory (SigningError, LinkConfigError) is bad input
            daemon = Daemon(
                mission,
                until=until,
                speed=speed,
                bus=bus,
                view=make_view(False if quiet else None),
                tlog=tlog,
                recorder=recorder,
                owned=owned,
                session=bus.session,
            )
        except ValueError as exc:
            raise FlightRefused(str(exc)) from None
        try:
            summary = run_event_loop(daemon.run())  # uvloop when installed
        except TransportError as exc:
            raise FlightRefused(str(exc)) from None
    finally:
        if tlog is not None:
            tlog.close()
        bus.close()
    if recorder is not None and log_dir is not None:
        recorder.save(log_dir, summary)
    return summary
