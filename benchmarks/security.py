"""Hostile input tried on both sides of the link: what was refused, what got through.

    .venv/bin/python benchmarks/security.py [--n 20000] [--seed 1]

Feeds the coordinator's :class:`gcs_bearing.mavlink.link.VehicleLink` and the stub's
:class:`vehicle_sim.px4.vehicle.Px4Vehicle` (in memory, unsigned and signed) ``--n`` datagrams
of each kind — random bytes, bit-flipped genuine frames, truncated genuine frames,
oversized garbage, genuine frames with absurd values, and (signed) unsigned or
wrong-key frames — and prints, per kind and side: datagrams tried, frames counted as
refused (a datagram may hold several bad frames), frames accepted (link: valid messages
of its vehicle with usable values; vehicle: commands and setpoints it acted on),
exceptions, and whether any state invariant broke (a NaN in a link's position or a
vehicle's demand). A seeded RNG, so the figures repeat.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs_bearing.mavlink.link import VehicleLink
from gcs_bearing.mavlink.signing import codec, signing_timestamp
from vehicle_sim.px4 import Demand, Kinematics, Px4Vehicle, Signing

KEY = bytes(range(7, 39))
WRONG = bytes(range(50, 82))
SYSID = 3
HOLD = (4 << 16) | (3 << 24)


def _mav(sysid: int, compid: int, key: bytes | None = None) -> Any:
    return codec(sysid, compid, key)


def _pack(mav: Any, msg: Any) -> bytes:
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) & 0xFF
    return data


def _to_link(mav: Any, rng: np.random.Generator) -> bytes:
    k = int(rng.integers(4))
    if k == 0:
        return _pack(mav, mavlink2.MAVLink_heartbeat_message(2, 12, 129, HOLD, 4, 3))
    if k == 1:
        return _pack(
            mav,
            mavlink2.MAVLink_local_position_ned_message(
                int(rng.integers(1 << 31)), *rng.normal(size=6)
            ),
        )
    if k == 2:
        return _pack(mav, mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190))
    return _pack(mav, mavlink2.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0))


def _to_vehicle(mav: Any, rng: np.random.Generator) -> bytes:
    k = int(rng.integers(3))
    if k == 0:
        return _pack(mav, mav.command_long_encode(SYSID, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0))
    if k == 1:
        return _pack(mav, mav.command_long_encode(SYSID, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0))
    return _pack(
        mav,
        mav.set_position_target_local_ned_encode(
            0, SYSID, 1, 1, 0x9C7, 0, 0, 0, *rng.normal(size=3), 0, 0, 0, 0, 0
        ),
    )


_ABSURD = np.array([math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e30, 0.0])


def _absurd_to_link(mav: Any, rng: np.random.Generator) -> bytes:
    v = rng.choice(_ABSURD, size=6)
    v[rng.integers(6)] = math.nan
    return _pack(mav, mavlink2.MAVLink_local_position_ned_message(1, *v))


def _absurd_to_vehicle(mav: Any, rng: np.random.Generator) -> bytes:
    v = rng.choice(_ABSURD, size=11)
    v[rng.integers(6)] = math.nan  # a used position/velocity component is NaN (mask 0: all used)
    return _pack(mav, mav.set_position_target_local_ned_encode(0, SYSID, 1, 1, 0, *v))


def _kinds(
    signed: bool, to_vehicle: bool
) -> dict[str, Callable[[np.random.Generator], list[bytes]]]:
    key = KEY if signed else None
    peer = _mav(255, 190, key) if to_vehicle else _mav(SYSID, 1, key)
    genuine = _to_vehicle if to_vehicle else _to_link
    absurd = _absurd_to_vehicle if to_vehicle else _absurd_to_link

    def flipped(rng: np.random.Generator) -> list[bytes]:
        f = bytearray(genuine(peer, rng))
        f[3 + int(rng.integers(len(f) - 3))] ^= 1 << int(rng.integers(8))
        return [bytes(f)]

    def truncated(rng: np.random.Generator) -> list[bytes]:
        f = genuine(peer, rng)
        return [f[: 1 + int(rng.integers(len(f) - 1))]]

    kinds: dict[str, Callable[[np.random.Generator], list[bytes]]] = {
        "random": lambda rng: [rng.bytes(1 + int(rng.integers(600)))],
        "bit-flipped": flipped,
        "truncated": truncated,
        "oversized": lambda rng: [rng.bytes(int(rng.integers(1500, 65508)))],
        "absurd values": lambda rng: [absurd(peer, rng)],
    }
    if signed:
        plain = _mav(255, 190, None) if to_vehicle else _mav(SYSID, 1, None)
        wrong = _mav(255, 190, WRONG) if to_vehicle else _mav(SYSID, 1, WRONG)
        kinds["unsigned"] = lambda rng: [genuine(plain, rng)]
        kinds["wrong key"] = lambda rng: [genuine(wrong, rng)]
    return kinds


def _link_side(
    signed: bool,
) -> tuple[Any, Callable[[bytes, float], None], Callable[[], tuple[int, int]], Callable[[], bool]]:
    link = VehicleLink(3, SYSID, signing_key=KEY if signed else None)
    vehicle = _mav(SYSID, 1, KEY if signed else None)
    link.receive_datagram(
        _pack(vehicle, mavlink2.MAVLink_local_position_ned_message(1, 1, 2, 3, 0, 0, 0)), 0.0
    )

    def counts() -> tuple[int, int]:
        c = link.counters
        return c.refused + c.foreign_packets, c.received - c.invalid_values

    def ok() -> bool:
        p = link.position
        return p is not None and all(map(math.isfinite, p.position_ned + p.velocity_ned))

    return link, lambda d, t: (link.receive_datagram(d, t), None)[1], counts, ok


def _vehicle_side(
    signed: bool,
) -> tuple[Any, Callable[[bytes, float], None], Callable[[], tuple[int, int]], Callable[[], bool]]:
    v = Px4Vehicle(
        SYSID,
        Kinematics.standalone((0.0, 0.0, 5.0)),
        Demand.standalone(),
        armed=True,
        signing=Signing(KEY, initial_timestamp=signing_timestamp(time.time())) if signed else None,
    )

    def counts() -> tuple[int, int]:
        s = v.stats
        refused = s.garbage + s.unsigned + s.bad_signature + s.other_system + s.unhandled
        return refused, s.commands + s.setpoints  # what could have changed the vehicle

    def ok() -> bool:
        d = v.demand
        return bool(np.isfinite(d.velocity).all() and np.isfinite(d.target).all())

    def feed(data: bytes, t: float) -> None:
        v.receive_datagram(data, t)
        if len(v._outbox) > 1000:
            v.datagrams_to_send(t)

    return v, feed, counts, ok


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--n", type=int, default=20000, help="datagrams per kind and side (oversized: n/20)"
    )
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    print(
        f"{'side':<28}{'kind':<15}{'datagrams':>10}{'refused':>10}{'accepted':>10}{'raised':>8}"
        "  invariants"
    )
    totals = [0, 0, 0, 0]
    for side_name, side, to_vehicle in (
        ("coordinator link", _link_side, False),
        ("stub vehicle", _vehicle_side, True),
    ):
        for signed in (False, True):
            for kind, make in _kinds(signed, to_vehicle).items():
                rng = np.random.default_rng([args.seed, len(kind), signed, to_vehicle])
                _obj, feed, counts, ok = side(signed)
                r0, a0 = counts()
                n = args.n // 20 if kind == "oversized" else args.n
                raised = 0
                t = 0.01
                for _ in range(n):
                    for d in make(rng):
                        try:
                            feed(d, t)
                        except Exception:
                            raised += 1
                    t += 0.001
                r1, a1 = counts()
                label = f"{side_name} ({'signed' if signed else 'unsigned'})"
                held = "held" if ok() else "BROKEN"
                print(f"{label:<28}{kind:<15}{n:>10}{r1 - r0:>10}{a1 - a0:>10}{raised:>8}  {held}")
                for k, x in enumerate((n, r1 - r0, a1 - a0, raised)):
                    totals[k] += x
    print(f"{'total':<43}{totals[0]:>10}{totals[1]:>10}{totals[2]:>10}{totals[3]:>8}")


if __name__ == "__main__":
    main()
