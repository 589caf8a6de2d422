"""The seam between the tick loop and the followers' controllers.

The coordinator's flight sequence talks to the controllers only through a
:class:`ControllerBus`: each forming tick it publishes the tick's
:class:`~gcs_bearing.control.follower.BearingRows` and reads back the latest
:class:`~gcs_bearing.control.follower.CommandRows`, both in the bus's declared
:attr:`ControllerBus.layout`. :class:`EmbeddedControllers` evaluates them in this
process at once; the zenoh bus (:mod:`gcs_bearing.bus.controllers`) carries the same
rows to controllers anywhere and answers asynchronously: the daemon awaits
:meth:`ControllerBus.wait` (which never blocks the event loop) before it reads the
commands, and a command that has not arrived by the tick's deadline is stale.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from gcs_bearing.control.follower import (
    BatchedControllers,
    BearingRows,
    CommandRows,
    FollowerController,
    FollowerLayout,
)

__all__ = ["ControllerBus", "EmbeddedControllers"]


class ControllerBus(Protocol):
    """Bearing rows out, command rows back, for the followers of :attr:`layout`."""

    @property
    def layout(self) -> FollowerLayout:
        """The followers served and their rows, in the order :meth:`publish` takes them."""
        ...

    def publish(self, rows: BearingRows) -> None:
        """Hand this tick's bearings to the controllers (each sees only its own rows)."""
        ...

    def commands(self) -> CommandRows:
        """The latest command of every follower of :attr:`layout` (never waits)."""
        ...

    async def wait(self, timeout: float) -> None:
        """Return once every follower answered the last :meth:`publish`, or after
        ``timeout`` s of wall time, whichever is first; other tasks run meanwhile."""
        ...


class EmbeddedControllers:
    """Every follower's controller in this process, evaluated at :meth:`publish` in one batch."""

    def __init__(self, controllers: Sequence[FollowerController]) -> None:
        """No ``controllers`` is a valid bus (a coordinator that flies only leaders)."""
        self.batch = BatchedControllers(controllers) if controllers else None
        self._layout = self.batch.layout if self.batch is not None else FollowerLayout((), ())
        n = len(controllers)
        d = self.batch.beta_star.shape[1] if self.batch is not None else 0
        self._latest = CommandRows(np.zeros((n, d)), np.full(n, -np.inf))

    @property
    def layout(self) -> FollowerLayout:
        return self._layout

    def publish(self, rows: BearingRows) -> None:
        if self.batch is not None:
            self._latest = CommandRows(
                self.batch.rows(rows.beta, rows.t), self._layout.oldest(rows.stamp)
            )

    def commands(self) -> CommandRows:
        return self._latest

    async def wait(self, timeout: float) -> None:
        return None
