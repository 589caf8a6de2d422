"""What the operator sees while the coordinator flies.

On a terminal: a rich ``Live`` table, one row per vehicle (role, mode, armed,
link age, ‖ξ_i‖, command), with the phase, the fleet's ‖ξ‖ and the mission
time in the title, redrawn a few times a second. Off a terminal (CI, a pipe,
a service): quiet structured log lines on stderr through :mod:`logging`, one
line per state change (phase, mode, armed, link lost/restored, refused
command), nothing per tick.
"""

from __future__ import annotations

import logging
import math
import sys
from collections.abc import Mapping
from typing import TYPE_CHECKING
from typing import Protocol as TypingProtocol

import numpy as np

from gcs_bearing.fleet.sequence import Coordinator
from gcs_bearing.fleet.views import VehicleView

if TYPE_CHECKING:
    from rich.live import Live
    from rich.table import Table

__all__ = ["LiveView", "LogView", "View", "logger", "make_view"]

logger = logging.getLogger("gcs_bearing.fleet")


class View(TypingProtocol):
    def start(self) -> None: ...
    def event(self, text: str) -> None: ...
    def update(self, coord: Coordinator, views: Mapping[int, VehicleView], now: float) -> None: ...
    def stop(self) -> None: ...


def _configure_logging() -> None:
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
        logger.propagate = False


class LogView:
    """One log line per state change; per-vehicle mode/armed/link transitions included."""

    def __init__(self) -> None:
        self._last: dict[int, tuple[str | None, bool | None, bool]] = {}

    def start(self) -> None:
        _configure_logging()

    def event(self, text: str) -> None:
        level = (
            logging.WARNING
            if ("refused" in text or "lost" in text or "holds" in text or "warning" in text)
            else logging.INFO
        )
        logger.log(level, text)

    def update(self, coord: Coordinator, views: Mapping[int, VehicleView], now: float) -> None:
        for agent, w in views.items():
            key = (w.mode, w.armed, w.connected)
            old = self._last.get(agent)
            if old != key:
                self._last[agent] = key
                logger.info(
                    "vehicle %d: mode=%s armed=%s link=%s",
                    agent,
                    w.mode,
                    w.armed,
                    "up" if w.connected else "down",
                )

    def stop(self) -> None:
        pass


class LiveView:
    """A rich Live table on stderr (a terminal); state changes scroll above it."""

    def __init__(self, refresh_hz: float = 4.0) -> None:
        from rich.console import Console

        self.console = Console(stderr=True)
        self.refresh_hz = refresh_hz
        self._live: Live | None = None
        self._last_draw = -math.inf

    def start(self) -> None:
        from rich.live import Live

        self._live = Live(console=self.console, refresh_per_second=self.refresh_hz, transient=False)
        self._live.start()

    def event(self, text: str) -> None:
        self.console.log(text)

    def update(self, coord: Coordinator, views: Mapping[int, VehicleView], now: float) -> None:
        if self._live is None or now - self._last_draw < 1.0 / self.refresh_hz:
            return
        self._last_draw = now
        self._live.update(self.table(coord, views, now))

    def table(self, coord: Coordinator, views: Mapping[int, VehicleView], now: float) -> Table:
        from rich.table import Table

        report = coord.last_report
        xi_norm = f"{report.xi_norm:.3f} m" if report is not None else "-"
        title = (
            f"{coord.mission.name}  phase {coord.phase.value}  "
            f"t = {coord.mission_time(now):6.2f} s  "
            f"‖ξ‖ = {xi_norm}"
        )
        table = Table(title=title)
        for col in ("agent", "role", "mode", "armed", "link age", "‖ξ_i‖", "command"):
            table.add_column(col, justify="right" if col not in ("role", "mode") else "left")
        nl = coord.geometry.n_leaders
        for v in coord.vehicles:
            w = views.get(v.agent, VehicleView())
            age = "-" if w.received_at is None else f"{now - w.received_at:.3f} s"
            xi = cmd = "-"
            if report is not None and v.index >= nl:
                k = v.index - nl
                xi = f"{report.xi[k]:.3f}"
                cmd = f"{float(np.linalg.norm(report.commands[k])):.2f} m/s"
            table.add_row(
                str(v.agent),
                v.role,
                str(w.mode or "-"),
                str(w.armed if w.armed is not None else "-"),
                age,
                xi,
                cmd,
            )
        return table

    def stop(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None


def make_view(tty: bool | None = None) -> View:
    """:class:`LiveView` on a terminal (stderr), :class:`LogView` otherwise."""
    if tty is None:
        tty = sys.stderr.isatty()
    return LiveView() if tty else LogView()
