"""The zenoh bus: payload schemas validated at the edge, real sessions, prefix isolation."""

from __future__ import annotations

import asyncio
import socket
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_bearing.bus.payloads import (
    BearingSample,
    BusPayloadError,
    CommandSample,
    Inbox,
    Keys,
    StatusSample,
    open_session,
)
from gcs_bearing.mission import Bus, ZenohConfig


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_bearing_round_trips_and_is_checked_for_unit_norm():
    b = BearingSample(3, 1, (0.6, 0.8), t=1.5, wall=100.0)
    assert BearingSample.decode(b.encode()) == b
    with pytest.raises(BusPayloadError, match="unit vector"):
        BearingSample.decode(BearingSample(3, 1, (0.6, 0.9), 1.5, 100.0).encode())


def test_command_round_trips_with_its_basis_time():
    c = CommandSample(4, (1.0, -2.0, 0.5), t=2.0, wall=5.0, basis_t=1.98)
    assert CommandSample.decode(c.encode()) == c


def test_status_round_trips_and_rejects_foreign_json():
    s = StatusSample(5, "ready", 0.0, 10.0, seq=3, note="hello")
    assert StatusSample.decode(s.encode()) == s
    with pytest.raises(BusPayloadError):
        StatusSample.decode(b'{"agent": 5}')


def test_payload_of_another_kind_is_refused():
    with pytest.raises(BusPayloadError, match="kind"):
        BearingSample.decode(CommandSample(4, (1.0, 2.0), 0.0, 0.0, 0.0).encode())


def test_nan_in_a_bearing_is_refused():
    raw = BearingSample(3, 1, (1.0, 0.0), 0.0, 0.0).encode()
    nan = bytearray(raw)
    nan[-8:] = b"\x00\x00\x00\x00\x00\x00\xf8\x7f"
    with pytest.raises(BusPayloadError):
        BearingSample.decode(bytes(nan))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_only_ever_raise_payload_errors(data):
    for decode in (BearingSample.decode, CommandSample.decode, StatusSample.decode):
        try:
            decode(data)
        except BusPayloadError:
            pass


def bus(prefix: str, listen: list[str], connect: list[str]) -> Bus:
    return Bus(prefix=prefix, zenoh=ZenohConfig(mode="peer", listen=listen, connect=connect))


def test_inbox_delivers_zenoh_samples_to_the_loop_latest_wins():
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys("test/inbox")

    async def scenario() -> dict:
        loop = asyncio.get_running_loop()
        woke = asyncio.Event()
        inbox = Inbox(loop, woke.set)
        a = open_session(bus(keys.prefix, [endpoint], []))
        b = open_session(bus(keys.prefix, [], [endpoint]))
        try:
            sub = b.declare_subscriber(keys.bearings_of(3), inbox.on_sample)
            deadline = time.monotonic() + 10
            got: dict = {}
            k = 0
            while time.monotonic() < deadline and keys.bearing(3, 2) not in got:
                k += 1
                a.put(keys.bearing(3, 1), BearingSample(3, 1, (1.0, 0.0), k, time.time()).encode())
                a.put(keys.bearing(3, 2), BearingSample(3, 2, (0.0, 1.0), k, time.time()).encode())
                a.put(keys.bearing(4, 1), BearingSample(4, 1, (0.0, 1.0), k, time.time()).encode())
                try:
                    await asyncio.wait_for(woke.wait(), 0.2)
                except TimeoutError:
                    continue
                woke.clear()
                got.update(inbox.drain())
            sub.undeclare()
            return got
        finally:
            a.close()
            b.close()

    got = asyncio.run(scenario())
    assert keys.bearing(3, 2) in got
    assert all(k.startswith("test/inbox/bearing/3/") for k in got), "subscription is follower 3's only"
    assert BearingSample.decode(got[keys.bearing(3, 2)][0]).beta == (0.0, 1.0)


def test_two_prefixes_on_one_network_do_not_see_each_other():
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    seen: dict[str, list[str]] = {"m1": [], "m2": []}
    hub = open_session(bus("m1", [endpoint], []))
    other = open_session(bus("m2", [], [endpoint]))
    try:
        subs = [
            hub.declare_subscriber(f"{p}/**", lambda s, p=p: seen[p].append(str(s.key_expr)))
            for p in ("m1", "m2")
        ]
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (seen["m1"] and seen["m2"]):
            other.put(Keys("m1").cmd(3), CommandSample(3, (0.0, 0.0), 0, 0, 0).encode())
            other.put(Keys("m2").cmd(3), CommandSample(3, (0.0, 0.0), 0, 0, 0).encode())
            time.sleep(0.05)
        for s in subs:
            s.undeclare()
    finally:
        hub.close()
        other.close()
    assert seen["m1"] and seen["m2"]
    assert all(k.startswith("m1/") for k in seen["m1"])
    assert all(k.startswith("m2/") for k in seen["m2"])


def test_bad_endpoint_is_a_clear_error():
    with pytest.raises(RuntimeError, match="cannot open zenoh session"):
        open_session(bus("x", ["nonsense/1.2.3.4"], []))
