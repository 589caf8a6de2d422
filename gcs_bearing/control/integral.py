"""The bearing-only integral term (``control.integral``, our addition to the paper's laws).

Each follower flies its controller's command plus k_I times the running integral of
the commands it flew: the integral of a bearing-only quantity, so the loop stays
bearing-only, and it takes out the steady error a wide boundary layer leaves.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_bearing.control.laws import saturate

__all__ = ["IntegralTerm"]


class IntegralTerm:
    """k_I ∫ u for ``n`` followers in ``d`` axes, sampled every ``period`` s.

    ``k_i`` is one gain for all or one per follower ``(n,)`` (0: that follower flies no
    integral term and accumulates none; :attr:`k_i` may be changed between periods).
    Anti-windup: the integral term never asks more than half of ``max_speed``; the sum is
    saturated to ``max_speed``. :meth:`reset` when the fleet holds (nothing accumulates
    across a pause).
    """

    def __init__(
        self, n: int, d: int, k_i: float | NDArray[np.float64], period: float, max_speed: float
    ) -> None:
        gains = np.broadcast_to(np.asarray(k_i, dtype=float), (n,)).copy()
        if not (gains >= 0).all():
            raise ValueError(f"the integral gain must not be negative, got {k_i}")
        self.k_i: NDArray[np.float64] = gains
        self.period = float(period)
        self.max_speed = float(max_speed)
        self.value = np.zeros((n, d))  # (n, d) ∫ u dt, m

    def apply(self, sent: NDArray[np.float64]) -> NDArray[np.float64]:
        """Commands ``(n, d)`` m/s flown this period: the integral advances; returns them plus
        k_I ∫."""
        k = self.k_i[:, None]
        self.value += np.where(k > 0, sent * self.period, 0.0)
        term = saturate(k * self.value, 0.5 * self.max_speed)
        # Anti-windup: the integral is held where its term is at the limit.
        with np.errstate(divide="ignore", invalid="ignore"):
            self.value = np.where(k > 0, term / k, 0.0)
        return saturate(sent + term, self.max_speed)

    def reset(self) -> None:
        self.value[:] = 0.0
