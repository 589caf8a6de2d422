"""Per-link impairments: loss, latency, jitter, duplication — without I/O.

One :class:`LinkImpairment` per direction of a link. :meth:`LinkImpairment.process` takes a
datagram and the time and says when (and how many times) it arrives; whoever owns the
sockets (or the in-memory fleet) holds it until then. A seeded RNG per link makes a run
reproducible: the same seed, link and traffic give the same drops and delays.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

__all__ = ["ImpairmentSettings", "LinkImpairment"]


@dataclass(frozen=True, slots=True)
class ImpairmentSettings:
    """What a link does to datagrams (mission ``simulation.impairments`` or the command line).

    Parameters
    ----------
    loss : float
        Probability that a datagram is dropped, 0..1.
    latency : float
        One-way delay added to every datagram, s.
    jitter : float
        Extra delay drawn uniformly from ``[0, jitter]`` per copy, s (copies may reorder).
    duplicate : float
        Probability that a delivered datagram arrives twice, 0..1.
    """

    loss: float = 0.0
    latency: float = 0.0
    jitter: float = 0.0
    duplicate: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"impairment {name} must be within 0..1, got {v}")
        for name in ("latency", "jitter"):
            v = getattr(self, name)
            if not v >= 0.0:
                raise ValueError(f"impairment {name} must be >= 0 s, got {v}")

    @property
    def active(self) -> bool:
        return bool(self.loss or self.latency or self.jitter or self.duplicate)


class LinkImpairment:
    """One direction of one link.

    Parameters
    ----------
    settings : ImpairmentSettings
        Loss, latency, jitter, duplication.
    seed : str or int or None
        Seed of this link's RNG (e.g. ``f"{seed}:{agent}:up"``).
    """

    __slots__ = ("_rng", "dropped", "duplicated", "passed", "settings")

    def __init__(self, settings: ImpairmentSettings, seed: str | int | None = None) -> None:
        self.settings = settings
        self._rng = random.Random(seed)
        self.dropped = 0
        self.duplicated = 0
        self.passed = 0

    def process(self, datagram: bytes, now: float) -> list[tuple[float, bytes]]:
        """``[(deliver_at, datagram), …]``: empty if lost, two entries if duplicated."""
        s = self.settings
        rng = self._rng
        if s.loss and rng.random() < s.loss:
            self.dropped += 1
            return []
        self.passed += 1
        out = [(now + s.latency + (rng.uniform(0.0, s.jitter) if s.jitter else 0.0), datagram)]
        if s.duplicate and rng.random() < s.duplicate:
            self.duplicated += 1
            out.append(
                (now + s.latency + (rng.uniform(0.0, s.jitter) if s.jitter else 0.0), datagram)
            )
        return out
