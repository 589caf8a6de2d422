"""The bearing sensor: the only place in gcs-bearing that turns positions into bearings.

A follower's controller never sees a position. The coordinator hands this sensor
the fleet's latest mission-frame positions with their measurement times and
gets back, for every directed edge (i, j) a follower i senses (j ∈ N_i, see
``formation.follower_edges``), the bearing

    β_ij = (p_j − p_i) / ‖p_j − p_i‖                       (section II-A)

stamped with the older of the two ends' measurement times. ``per_follower``
then cuts out follower k's own edges, with their target bearings β*_ij, which is
all a bearing-only distributed law (9), (37), (51) is allowed to use.

Shapes: N agents (leaders first), d = 2 or 3, E directed follower edges.

An edge whose ends coincide (‖η‖ below ``min_length``) or whose positions are not
finite has no bearing: it is flagged in ``Bearings.valid``, its ``beta`` row is 0
and its ``stamp`` is −inf (infinitely stale), so nothing NaN flows downstream and
a controller that checks staleness holds instead of acting on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_bearing.control import formation
from gcs_bearing.mission import Geometry

__all__ = ["BearingSensor", "Bearings", "SensorError"]


class SensorError(ValueError):
    """Positions or stamps of the wrong shape for this mission."""


@dataclass(frozen=True, slots=True)
class Bearings:
    """One measurement of every follower edge."""

    pairs: NDArray[np.int_]  # (E, 2) zero-based agent indices (i follower, j ∈ N_i)
    beta: NDArray[np.float64]  # (E, d) unit bearings β_ij; 0 where not valid
    stamp: NDArray[np.float64]  # (E,) s, the older end's measurement time; −inf where not valid
    follower_of: NDArray[np.int_]  # (E,) follower index k = i − n_leaders
    valid: NDArray[np.bool_]  # (E,) False where the ends coincide or a position is not finite

    @property
    def all_valid(self) -> bool:
        return bool(self.valid.all())


class BearingSensor:
    """Measures β_ij for the follower edges of one mission's geometry."""

    def __init__(self, geometry: Geometry, *, min_length: float = 1e-6) -> None:
        if not min_length > 0:
            raise SensorError(f"min_length must be positive, got {min_length}")
        self.geometry = geometry
        self.min_length = float(min_length)
        pairs, owner = formation.follower_edges(geometry.edges, geometry.n_leaders)
        pairs.setflags(write=False)
        owner.setflags(write=False)
        self.pairs: NDArray[np.int_] = pairs
        self.follower_of: NDArray[np.int_] = owner
        beta_star = formation.bearings(geometry.p_star, pairs)
        beta_star.setflags(write=False)
        self.beta_star: NDArray[np.float64] = beta_star  # (E, d) target bearings β*_ij
        # follower_edges groups rows by follower in index order: follower k owns one slice.
        n_f = geometry.n_followers
        starts = np.searchsorted(owner, np.arange(n_f), side="left")
        stops = np.searchsorted(owner, np.arange(n_f), side="right")
        self._slices = [slice(int(a), int(b)) for a, b in zip(starts, stops, strict=True)]
        self._i = pairs[:, 0]
        self._j = pairs[:, 1]

    @property
    def n_edges(self) -> int:
        return int(self.pairs.shape[0])

    def edges_of(self, k: int) -> NDArray[np.int_]:
        """Follower k's directed edges ``(n_k, 2)`` (agent indices)."""
        return self.pairs[self._slice(k)]

    def measure(self, positions: ArrayLike, stamps: ArrayLike) -> Bearings:
        """Bearings of every follower edge from positions ``(N, d)`` (mission ENU, m) and
        their measurement times ``stamps (N,)`` (s)."""
        g = self.geometry
        p = np.asarray(positions, dtype=float)
        t = np.asarray(stamps, dtype=float)
        if p.shape != (g.n, g.d):
            raise SensorError(
                f"positions: expected shape ({g.n}, {g.d}) for this mission, got {p.shape}"
            )
        if t.shape != (g.n,):
            raise SensorError(f"stamps: expected shape ({g.n},), got {t.shape}")
        eta = p[self._j] - p[self._i]  # (E, d), η_ij = p_j − p_i
        length = np.sqrt(np.einsum("ed,ed->e", eta, eta))
        valid = np.isfinite(length) & (length >= self.min_length)
        stamp = np.minimum(t[self._i], t[self._j])
        if valid.all():  # the common case, in fewer operations (a tick runs this cold)
            beta = eta / length[:, None]
            if np.isnan(stamp).any():
                stamp = np.where(np.isnan(stamp), -np.inf, stamp)
        else:
            safe = np.where(valid, length, 1.0)
            beta = np.where(valid[:, None], eta / safe[:, None], 0.0)
            stamp = np.where(valid & ~np.isnan(stamp), stamp, -np.inf)
        for a in (beta, stamp, valid):
            a.setflags(write=False)  # a measurement is a value: frozen all the way down
        return Bearings(
            pairs=self.pairs, beta=beta, stamp=stamp, follower_of=self.follower_of, valid=valid
        )

    def per_follower(
        self, bearings: Bearings, k: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """Follower k's own edges: ``(beta (n_k, d), beta_star (n_k, d), stamp)``.

        ``k`` is the follower's index among the followers (``follower_of``). ``stamp``
        is the oldest stamp over its edges (−inf if any edge is invalid). An invalid
        edge's row of ``beta`` is its target bearing β*, so it contributes no error
        term; check ``follower_valid`` to tell.
        """
        s = self._slice(k)
        beta = bearings.beta[s]
        valid = bearings.valid[s]
        star = self.beta_star[s]
        if not valid.all():
            beta = np.where(valid[:, None], beta, star)
        stamps = bearings.stamp[s]
        stamp = float(stamps.min()) if stamps.size else -np.inf
        return beta, star, stamp

    def follower_valid(self, bearings: Bearings, k: int) -> bool:
        """Are all of follower k's bearings defined?"""
        return bool(bearings.valid[self._slice(k)].all())

    def _slice(self, k: int) -> slice:
        if not 0 <= k < len(self._slices):
            raise SensorError(f"follower index {k} is outside 0..{len(self._slices) - 1}")
        return self._slices[k]
