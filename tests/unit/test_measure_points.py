"""Where a forming tick measures its bearings: each sample advanced over its own age."""

from __future__ import annotations

import numpy as np
from support.fakefleet import case3

from gcs_bearing.fleet.forming import MeasurePoints
from gcs_bearing.fleet.views import FleetViews


def _views(mission, age: float, now: float) -> FleetViews:
    n = len(mission.agents)
    ids = [a.id for a in mission.agents]
    position = np.zeros((n, 3))
    position[:, 0] = np.arange(n, dtype=float)
    velocity = np.zeros((n, 3))
    velocity[:, 0] = 1.0  # 1 m/s east
    return FleetViews(
        ids,
        connected=np.ones(n, dtype=bool),
        position=position,
        velocity=velocity,
        received_at=np.full(n, now - age),
        mode=["OFFBOARD"] * n,
        armed=[True] * n,
        landed=[False] * n,
        link_quality=np.ones(n),
        round_trip=np.full(n, np.nan),
    )


def _points(mission) -> MeasurePoints:
    return MeasurePoints(mission, [a.id for a in mission.agents], 2)


def test_a_sample_older_than_two_control_periods_is_extrapolated_only_that_far():
    m = case3(lead=0.0001)  # 50 Hz: two periods are 40 ms
    got = _points(m)(_views(m, 0.060, 10.0), 10.0)
    advanced = got.ahead[:, 0] - got.p[:, 0]
    np.testing.assert_allclose(advanced, 0.040 + 0.0001, atol=1e-9)
    np.testing.assert_allclose(got.stamp, 10.0 - 0.020, atol=1e-9)


def test_a_vehicle_delivering_slower_than_the_loop_is_extrapolated_over_its_own_period():
    # Agent 4's positions arrive at 20 Hz under a 50 Hz loop: a tick may reuse a sample up to
    # 50 ms old, and twice that delivery period is compensated, not left as loop delay.
    m = case3(lead=0.0001)
    points = _points(m)
    points.plan_delivery({4: 20.0, 5: 50.0, 6: float("nan")})
    got = points(_views(m, 0.060, 10.0), 10.0)
    advanced = got.ahead[:, 0] - got.p[:, 0]
    ids = [a.id for a in m.agents]
    k4 = ids.index(4)
    assert abs(advanced[k4] - (0.060 + 0.0001)) < 1e-9
    assert got.stamp[k4] == 10.0
    others = [k for k in range(len(ids)) if k != k4]
    np.testing.assert_allclose(advanced[others], 0.040 + 0.0001, atol=1e-9)
