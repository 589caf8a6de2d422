"""The zenoh bus: payload schemas validated at the edge, real sessions, prefix isolation."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_bearing.bus.payloads import (
    SCHEMA_VERSION,
    Bearings,
    BearingsEncoder,
    BusPayloadError,
    CommandEncoder,
    CommandSample,
    StatusSample,
)
from gcs_bearing.bus.session import BusError, Inbox, Keys, open_session
from gcs_bearing.control.follower import FollowerLayout
from gcs_bearing.mission import Bus, ZenohConfig


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_followers_bearings_round_trip_and_each_is_checked_for_unit_norm():
    b = Bearings(3, (1, 2), np.array([[0.6, 0.8], [0.0, -1.0]]), t=1.5, wall=100.0)
    got = Bearings.decode(b.encode())
    assert (got.i, got.neighbours, got.t, got.wall) == (3, (1, 2), 1.5, 100.0)
    np.testing.assert_array_equal(got.beta, b.beta)
    with pytest.raises(BusPayloadError, match="bearing 3->2 is not a unit vector"):
        Bearings.decode(
            Bearings(3, (1, 2), np.array([[0.6, 0.8], [0.0, -0.9]]), 1.5, 100.0).encode()
        )


def test_one_tick_of_bearings_encodes_at_once_exactly_as_each_payload_alone():
    layout = FollowerLayout((3, 4, 5), ((1, 2), (1, 3, 5), (2,)))
    rng = np.random.default_rng(0)
    for d in (2, 3):
        encoder = BearingsEncoder(layout, d)
        for t in (0.5, 7.25):
            beta = rng.normal(size=(layout.n_rows, d))
            beta /= np.linalg.norm(beta, axis=1, keepdims=True)
            payloads = encoder.encode(beta, t, 1.7e9 + t)
            for k, (f, nb) in enumerate(zip(layout.followers, layout.neighbours, strict=True)):
                assert (
                    payloads[k] == Bearings(f, nb, beta[layout.rows_of(k)], t, 1.7e9 + t).encode()
                )


def test_a_command_round_trips_and_names_the_tick_it_answers():
    c = CommandSample(4, (1.0, -2.0, 0.5), t=2.0, wall=5.0)
    assert CommandSample.decode(c.encode()) == c
    encoded = CommandEncoder([4, 7], 3).encode(
        np.array([[1.0, -2.0, 0.5], [0.0, 0.0, 1.0]]), 2.0, 5.0
    )
    assert encoded == [c.encode(), CommandSample(7, (0.0, 0.0, 1.0), 2.0, 5.0).encode()]


def test_status_round_trips_and_rejects_foreign_json():
    s = StatusSample(5, "ready", 0.0, 10.0, seq=3, note="hello")
    assert StatusSample.decode(s.encode()) == s
    with pytest.raises(BusPayloadError):
        StatusSample.decode(b'{"agent": 5}')


def test_a_payload_of_another_kind_or_version_is_refused():
    with pytest.raises(BusPayloadError, match="kind"):
        Bearings.decode(CommandSample(4, (1.0, 2.0), 0.0, 0.0).encode() + bytes(8))
    with pytest.raises(BusPayloadError, match="kind"):
        CommandSample.decode(Bearings(3, (1,), np.array([[1.0, 0.0]]), 0.0, 0.0).encode())
    old = bytearray(Bearings(3, (1,), np.array([[1.0, 0.0]]), 0.0, 0.0).encode())
    old[0] = SCHEMA_VERSION - 1
    with pytest.raises(BusPayloadError, match="schema version"):
        Bearings.decode(bytes(old))


def test_nan_in_a_bearing_or_a_command_is_refused():
    raw = bytearray(Bearings(3, (1,), np.array([[1.0, 0.0]]), 0.0, 0.0).encode())
    raw[32:40] = b"\x00\x00\x00\x00\x00\x00\xf8\x7f"
    with pytest.raises(BusPayloadError):
        Bearings.decode(bytes(raw))
    with pytest.raises(BusPayloadError, match="non-finite"):
        CommandSample.decode(CommandSample(3, (float("nan"), 0.0), 0.0, 0.0).encode())


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_only_ever_raise_payload_errors(data):
    for decode in (Bearings.decode, CommandSample.decode, StatusSample.decode):
        with contextlib.suppress(BusPayloadError):
            decode(data)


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
            sub = b.declare_subscriber(keys.bearings(3), inbox.on_sample)
            deadline = time.monotonic() + 10
            got: dict = {}
            k = 0
            while time.monotonic() < deadline and keys.bearings(3) not in got:
                k += 1
                a.put(keys.cmd(3), CommandSample(3, (1.0, 0.0), k, time.time()).encode())
                a.put(
                    keys.bearings(3),
                    Bearings(3, (1,), np.array([[0.0, 1.0]]), k, time.time()).encode(),
                )
                a.put(
                    keys.bearings(4),
                    Bearings(4, (1,), np.array([[1.0, 0.0]]), k, time.time()).encode(),
                )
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
    assert list(got) == [keys.bearings(3)], "the subscription is follower 3's bearings only"
    np.testing.assert_array_equal(Bearings.decode(got[keys.bearings(3)][0]).beta, [[0.0, 1.0]])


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
            other.put(Keys("m1").cmd(3), CommandSample(3, (0.0, 0.0), 0, 0).encode())
            other.put(Keys("m2").cmd(3), CommandSample(3, (0.0, 0.0), 0, 0).encode())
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
    with pytest.raises(BusError, match="cannot open zenoh session"):
        open_session(bus("x", ["nonsense/127.0.0.1:1"], []))
