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

    Anti-windup: the integral term never asks more than half of ``max_speed``; the sum is
    saturated to ``max_speed``. :meth:`reset` when the fleet holds (nothing accumulates
    across a pause).
    """

    def __init__(self, n: int, d: int, k_i: float, period: float, max_speed: float) -> None:
        if not k_i > 0:
            raise ValueError(f"the integral gain must be positive, got {k_i}")
        self.k_i = float(k_i)
        self.period = float(period)
        self.max_speed = float(max_speed)
        self.value = np.zeros((n, d))  # (n, d) ∫ u dt, m

    def apply(self, sent: NDArray[np.float64]) -> NDArray[np.float64]:
        """Commands ``(n, d)`` m/s flown this period: the integral advances; returns them plus
        k_I ∫."""
        self.value += sent * self.period
        self.value = saturate(self.value, 0.5 * self.max_speed / self.k_i)
        return saturate(sent + self.k_i * self.value, self.max_speed)

    def reset(self) -> None:
        self.value[:] = 0.0
