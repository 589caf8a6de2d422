"""The coordinator reads each vehicle's PX4 velocity limits and never sends above them.

vehicle-sim boots its vehicles with ``MPC_XY_VEL_MAX`` lowered (``--param``, as a ``param
set`` in PX4's startup); the mission's ``max_speed`` is above it, so the law asks for more
than the vehicle will fly. The coordinator must read the limit (PARAM_REQUEST_READ), say so,
and clip what it sends per axis as PX4's position controller would.
"""

from __future__ import annotations

import numpy as np
from support.processes import SPEED, finish, mission_copy, tlog_messages

from gcs_bearing.mavlink.setpoints import TYPE_MASK_VELOCITY_XY_Z

XY_LIMIT = 1.5  # m/s, below the mission's max_speed of 5


def test_velocities_are_clipped_to_the_vehicles_own_horizontal_limit(tmp_path, children):
    mission, data = mission_copy(tmp_path, "case3-mavlink.yaml")
    assert data["control"]["max_speed"] > XY_LIMIT
    logdir = tmp_path / "log"
    children.sim(mission, SPEED, "--param", f"MPC_XY_VEL_MAX={XY_LIMIT}", log=tmp_path / "sim.err")
    err = tmp_path / "run.err"
    run = children.run(mission, SPEED, "--until", "15", "--json", "--log", logdir, log=err)
    finish(run, 120)
    text = err.read_text()
    for agent in (1, 2, 3, 4, 5, 6):
        assert f"agent {agent}: velocity limits {XY_LIMIT:g} m/s horizontal, 3 up, 1.5 down" in text
    msgs = tlog_messages(logdir / "mavlink.tlog")
    velocity = [
        m
        for m in msgs
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
        and m.type_mask == TYPE_MASK_VELOCITY_XY_Z
    ]
    assert len(velocity) > 4 * 50 * 5, len(velocity)
    speeds = np.hypot([m.vx for m in velocity], [m.vy for m in velocity])
    assert speeds.max() <= XY_LIMIT + 1e-4, speeds.max()
    # The law asked for more from the start (every follower starts metres off target): the
    # clip was at work, not merely unneeded.
    assert (speeds > XY_LIMIT - 1e-3).sum() > 4 * 10, (speeds > XY_LIMIT - 1e-3).sum()
