"""MAVLink 2 signing: where the key comes from, and timestamps that never go backwards.

Both sides of every link (the coordinator's :class:`gcs_bearing.mavlink.link.VehicleLink` and
vehicle_sim's :class:`vehicle_sim.px4.vehicle.Px4Vehicle`) sign with pymavlink's own signing
(``MAVLink.signing``: ``secret_key``, ``sign_outgoing``, ``timestamp``, ``link_id``,
``allow_unsigned_callback``). This module adds what pymavlink leaves to its user:

- **The key** (:func:`load_key`) comes from the file named by the mission's
  ``vehicles.signing_key_file`` (64 hex digits, or exactly 32 raw bytes) or from the
  environment variable named by ``vehicles.signing_key_env`` (64 hex digits), never
  from the YAML itself. A missing or malformed key is a :class:`SigningError` naming
  the field and the file or variable; no message, repr or log line ever holds key
  material (:class:`SigningKey` shows only a one-way fingerprint).
- **Timestamps** (:class:`SignatureClock`): MAVLink 2 signature timestamps are 10 µs
  units since 2015-01-01 00:00 UTC and must grow on every link, or receivers drop
  the packets as replays. pymavlink adds one per packet and jumps to the largest
  timestamp it accepted; the clock also keeps it abreast of the time (a receiver
  that restarts accepts a new stream only if it is less than a minute behind) and
  **reserves** ahead in a small state file per (key fingerprint, stream): every
  timestamp ever used is below the reservation on disk, so a restart, even after a
  crash, starts above everything sent before, whatever the wall clock says.
- **A correct signature check** (:func:`harden`): pymavlink 2.4.50's
  ``check_signature`` records a stream's timestamp *before* it verifies the
  signature, so one forged frame with a huge timestamp makes every later genuine
  frame of that stream "old" (a denial of service by anyone who can send a
  datagram). :func:`harden` replaces it, on one ``MAVLink`` object, by a check that
  verifies first and remembers only authenticated timestamps.

Nothing here opens a socket; the only I/O is the key file and the state files.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import math
import os
import re
import struct
import tempfile
import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

__all__ = [
    "DEFAULT_RESERVE",
    "SIGNING_EPOCH",
    "UNITS_PER_SECOND",
    "ClockGroup",
    "MissionSigning",
    "SignatureClock",
    "SigningError",
    "SigningKey",
    "SigningStateError",
    "TimestampStore",
    "coordinator_stream",
    "default_state_dir",
    "harden",
    "link_signing",
    "load_key",
    "mission_signing",
    "parse_key",
    "rejection_kind",
    "signing_timestamp",
    "vehicle_stream",
]

#: 2015-01-01 00:00:00 UTC as a UNIX time: the origin of MAVLink 2 signature timestamps.
SIGNING_EPOCH: Final = 1420070400.0
#: Signature timestamps count 10 µs units.
UNITS_PER_SECOND: Final = 100_000
#: How far ahead (s of timestamp) a clock reserves on disk; a restart within this
#: long of the last reservation starts at most this far ahead of the wall clock.
DEFAULT_RESERVE: Final = 10.0

_KEY_LEN: Final = 32
_HEX: Final = re.compile(rb"[0-9a-fA-F]+")
_MAX_KEY_FILE: Final = 4096  # bytes; a key file is tiny, anything bigger is a wrong path
_MAX_TIMESTAMP: Final = (1 << 48) - 1  # the signature carries 48 bits
_STREAM_NAME: Final = re.compile(r"[A-Za-z0-9_.-]{1,80}")
_SIGNED: Final = 0x01  # MAVLINK_IFLAG_SIGNED
_NEW_STREAM_WINDOW: Final = 6000 * 1000  # pymavlink's (and the C library's) one minute


class SigningError(ValueError):
    """A signing key that cannot be used: names the mission field and the file or variable."""


class SigningStateError(SigningError):
    """A timestamp state file that cannot be read or written (names the file)."""


# --------------------------------------------------------------------------- the key


@dataclass(frozen=True, slots=True, repr=False)
class SigningKey:
    """A 32-byte MAVLink 2 secret and where it came from.

    ``repr``/``str`` show the fingerprint and the source, never the secret.
    """

    secret: bytes = field(repr=False)
    source: str  # e.g. "file /etc/gcs-bearing/fleet.key" or "environment variable FLEET_KEY"

    def __post_init__(self) -> None:
        if len(self.secret) != _KEY_LEN:
            raise SigningError(
                f"signing key from {self.source}: a MAVLink 2 key has {_KEY_LEN} bytes, "
                f"got {len(self.secret)}"
            )

    @property
    def fingerprint(self) -> str:
        """16 hex digits of a domain-separated SHA-256 of the key: safe to log and to name files."""
        return hashlib.sha256(b"gcs-bearing signing key id\x00" + self.secret).hexdigest()[:16]

    def __repr__(self) -> str:
        return f"SigningKey(fingerprint={self.fingerprint}, source={self.source!r})"

    __str__ = __repr__


def parse_key(raw: bytes, where: str) -> bytes:
    """The 32-byte secret held in ``raw`` (64 hex digits, whitespace ignored, or 32 raw bytes).

    ``where`` names the field and the file or variable in the :class:`SigningError`;
    the message never quotes the content.
    """
    text = b"".join(raw.split())
    if text.lower().startswith(b"0x"):
        text = text[2:]
    if text and _HEX.fullmatch(text):
        if len(text) != 2 * _KEY_LEN:
            raise SigningError(
                f"{where}: a hex key needs {2 * _KEY_LEN} hex digits (32 bytes), found {len(text)}"
            )
        secret = bytes.fromhex(text.decode("ascii"))
    elif len(raw) == _KEY_LEN:
        secret = bytes(raw)
    else:
        raise SigningError(
            f"{where}: expected {2 * _KEY_LEN} hex digits or exactly {_KEY_LEN} raw bytes, "
            f"found {len(raw)} bytes that are neither"
        )
    if secret == bytes(_KEY_LEN):
        raise SigningError(
            f"{where}: the all-zero key means 'signing disabled' in MAVLink; use a random key"
        )
    return secret


def load_key(
    vehicles: Any, *, environ: Mapping[str, str] | None = None, base_dir: Path | None = None
) -> SigningKey | None:
    """The mission's signing key, or None when the mission names none.

    ``vehicles`` is the mission's ``vehicles`` section (``signing_key_file``,
    ``signing_key_env``). A relative key file is resolved against ``base_dir``
    (default: the current directory); ``~`` is expanded.
    """
    env = os.environ if environ is None else environ
    key_file: str | None = getattr(vehicles, "signing_key_file", None)
    key_env: str | None = getattr(vehicles, "signing_key_env", None)
    if key_file is not None and key_env is not None:
        raise SigningError(
            "vehicles.signing_key_file and vehicles.signing_key_env: name one key source, not both"
        )
    if key_file is not None:
        path = Path(key_file).expanduser()
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        where = f"vehicles.signing_key_file: key file {path}"
        try:
            with path.open("rb") as fh:
                raw = fh.read(_MAX_KEY_FILE + 1)
        except FileNotFoundError:
            raise SigningError(f"{where} not found") from None
        except IsADirectoryError:
            raise SigningError(f"{where} is a directory") from None
        except OSError as exc:
            raise SigningError(f"{where} cannot be read: {exc.strerror}") from None
        if len(raw) > _MAX_KEY_FILE:
            raise SigningError(f"{where}: more than {_MAX_KEY_FILE} bytes, not a key file")
        return SigningKey(parse_key(raw, where), f"file {path}")
    if key_env is not None:
        where = f"vehicles.signing_key_env: environment variable {key_env}"
        value = env.get(key_env)
        if value is None or not value.strip():
            raise SigningError(f"{where} is not set")
        try:
            raw = value.encode("ascii")
        except UnicodeEncodeError:
            raise SigningError(f"{where}: expected {2 * _KEY_LEN} hex digits") from None
        if not _HEX.fullmatch(b"".join(raw.split()).removeprefix(b"0x")):
            raise SigningError(f"{where}: expected {2 * _KEY_LEN} hex digits")
        return SigningKey(parse_key(raw, where), f"environment variable {key_env}")
    return None


# --------------------------------------------------------------------------- timestamps


def signing_timestamp(unix_time: float) -> int:
    """The MAVLink 2 signature timestamp of a UNIX time (10 µs units since 2015-01-01)."""
    return max(0, int((unix_time - SIGNING_EPOCH) * UNITS_PER_SECOND))


def default_state_dir(environ: Mapping[str, str] | None = None) -> Path:
    """``$XDG_STATE_HOME/gcs-bearing/signing``, else ``~/.local/state/gcs-bearing/signing``."""
    env = os.environ if environ is None else environ
    base = env.get("XDG_STATE_HOME")
    root = Path(base) if base else Path.home() / ".local" / "state"
    return root / "gcs-bearing" / "signing"


class TimestampStore:
    """One small file holding an integer: a bound above every timestamp a stream has used.

    The file is ``<directory>/<key fingerprint>-<stream>.timestamp``; writes are atomic
    (temporary file, fsync, rename), so a crash leaves the old or the new value.
    """

    def __init__(self, directory: Path, key: SigningKey, stream: str) -> None:
        if not _STREAM_NAME.fullmatch(stream):
            raise SigningStateError(
                f"signing stream name {stream!r}: use 1-80 of A-Z a-z 0-9 _ . -"
            )
        self.directory = Path(directory)
        self.path = self.directory / f"{key.fingerprint}-{stream}.timestamp"

    def __repr__(self) -> str:
        return f"TimestampStore({str(self.path)!r})"

    def load(self) -> int | None:
        """The stored bound, or None if the stream never ran here."""
        try:
            text = self.path.read_text(encoding="ascii")
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as exc:
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else "not ASCII text"
            raise SigningStateError(
                f"signing timestamp file {self.path} cannot be read: {why}"
            ) from None
        try:
            value = int(text.strip())
        except ValueError:
            value = -1
        if not 0 <= value <= _MAX_TIMESTAMP:
            raise SigningStateError(
                f"signing timestamp file {self.path} does not hold a timestamp; "
                "remove it only if the system clock is known to be right"
            )
        return value

    def save(self, value: int) -> None:
        """Store ``value`` atomically (creating the directory, mode 0700, if needed)."""
        try:
            self.directory.mkdir(parents=True, exist_ok=True, mode=0o700)
            fd, tmp = tempfile.mkstemp(prefix=".ts-", dir=self.directory)
            try:
                with os.fdopen(fd, "w", encoding="ascii") as fh:
                    fh.write(f"{int(value)}\n")
                    fh.flush()
                    os.fsync(fh.fileno())
                os.replace(tmp, self.path)
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise
        except OSError as exc:
            raise SigningStateError(
                f"signing timestamp file {self.path} cannot be written: {exc.strerror or exc}"
            ) from None


class SignatureClock:
    """Keeps one sender's ``MAVLink.signing.timestamp`` monotonic, current and persisted.

    Parameters
    ----------
    store : TimestampStore or None
        Where the reservation lives; None keeps it in memory only (tests).
    wall_time : float
        UNIX time now (the one place the wall clock enters; pass ``time.time()``).
    reserve : float
        Seconds of timestamp reserved on disk at a time (:data:`DEFAULT_RESERVE`).

    :attr:`start` is ``max(wall clock, stored reservation)``: above every timestamp any
    earlier run of this stream used. :meth:`attach` starts a ``MAVLink`` there and
    writes the first reservation (a state directory that cannot be written fails
    here, before anything is signed). :meth:`advance` (call it before signing and
    after receiving) moves the timestamp up to ``start + (now - now at the first
    advance)`` in 10 µs units, so it keeps pace with the caller's clock, and renews the
    reservation before the timestamp can reach it. A renewal that fails later is
    counted in :attr:`failed_writes` (and :attr:`last_error`), never raised into a
    flying link.
    """

    def __init__(
        self, store: TimestampStore | None, *, wall_time: float, reserve: float = DEFAULT_RESERVE
    ) -> None:
        if not (math.isfinite(reserve) and reserve > 0):
            raise SigningError(
                f"signing timestamp reserve must be a positive number of seconds, got {reserve}"
            )
        self.store = store
        stored = store.load() if store is not None else None
        wall = signing_timestamp(wall_time)
        self.start: int = wall if stored is None else max(wall, stored)
        #: The stored reservation was ahead of the wall clock (a quick restart, or a clock
        #: step back).
        self.resumed_from_store = stored is not None and stored > wall
        self._now0: float | None = None
        self._reserve_units = int(reserve * UNITS_PER_SECOND)
        self._reserved = self.start
        self.writes = 0
        self.failed_writes = 0
        self.last_error: str | None = None

    def __repr__(self) -> str:
        return (
            f"SignatureClock(store={self.store!r}, start={self.start}, reserved={self._reserved})"
        )

    @property
    def reserved(self) -> int:
        """Every timestamp used so far is below this (it is on disk when a store is set)."""
        return self._reserved

    def attach(self, mav: Any) -> None:
        """Start ``mav``'s signing timestamp at :attr:`start` (never lowering it) and reserve.

        Raises :class:`SigningStateError` if the state file cannot be written.
        """
        mav.signing.timestamp = max(int(mav.signing.timestamp), self.start)
        bound = min(int(mav.signing.timestamp) + self._reserve_units, _MAX_TIMESTAMP)
        if self.store is not None:
            self.store.save(bound)
        self._reserved = bound
        self.writes += 1

    def advance(self, mav: Any, now: float | None) -> None:
        """Raise ``mav.signing.timestamp`` to the time and keep the reservation ahead of it.

        Cheap (a few comparisons) unless the reservation is renewed, which writes the
        state file about once per ``reserve / 2`` seconds.
        """
        signing = mav.signing
        ts = signing.timestamp
        if now is not None:
            if self._now0 is None:
                self._now0 = now
            current = self.start + int((now - self._now0) * UNITS_PER_SECOND)
            if current > ts:
                signing.timestamp = ts = current
        # Renew at half the reservation, so what is signed before the next advance()
        # (a few thousand packets at most) cannot reach the bound.
        if ts + self._reserve_units // 2 >= self._reserved:
            self._renew(min(ts + self._reserve_units, _MAX_TIMESTAMP))

    def close(self, mav: Any) -> None:
        """Store the next unused timestamp exactly (a clean stop reserves nothing ahead)."""
        ts = int(mav.signing.timestamp)
        if self.store is not None:
            try:
                self.store.save(ts)
            except SigningStateError as exc:
                self.failed_writes += 1
                self.last_error = str(exc)
                return
        self._reserved = ts

    def _renew(self, bound: int) -> None:
        if self.store is not None:
            try:
                self.store.save(bound)
            except SigningStateError as exc:
                # Keep flying on the in-memory bound; the caller reports failed_writes.
                self.failed_writes += 1
                self.last_error = str(exc)
        self._reserved = bound
        self.writes += 1


# --------------------------------------------------------------------------- the receive side


def _check_signature(self: Any, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
    """pymavlink's ``MAVLink.check_signature``, with the signature verified *first*.

    Same rules (per-stream increasing timestamps, a new stream at most a minute
    behind our timestamp), but only an authenticated frame updates the stream's
    timestamp or ours, so a forged frame cannot lock a stream out. Authenticated frames
    of a new stream refused for being behind are counted in ``signed_behind``.
    """
    signing = self.signing
    if len(msgbuf) < 10 + 2 + 13:  # header, CRC, signature block
        return False
    digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
        return False
    link_id = msgbuf[-13]
    low, high = struct.unpack_from("<IH", msgbuf, len(msgbuf) - 12)
    timestamp = low + (high << 32)
    stream = (link_id, srcSystem, srcComponent)
    last = signing.stream_timestamps.get(stream)
    if last is not None:
        if timestamp <= last:
            return False  # a replay, or a reordered duplicate
    elif timestamp + _NEW_STREAM_WINDOW < signing.timestamp:
        # A new stream more than a minute in the past: a replay, or a sender whose clock is
        # behind ours (power-cycled since its key was provisioned), which moves its own
        # timestamp up once it hears one of ours. Counted, so a receiver can tell it ours.
        self.signed_behind += 1
        return False
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


def harden(mav: Any, secret: bytes, *, link_id: int = 0, allow_unsigned: bool = False) -> None:
    """Sign everything ``mav`` sends with ``secret`` and check everything it decodes.

    ``allow_unsigned`` accepts frames without a valid signature too (pymavlink's
    ``allow_unsigned_callback``: it applies to unsigned and to wrongly signed frames).
    Without it, such frames make pymavlink's decode raise ``MAVError("Invalid
    signature")`` (``BAD_DATA`` with that reason under ``robust_parsing``); see
    :func:`rejection_kind` to count them. ``mav.signed_behind`` counts the authenticated
    frames refused because their new stream was more than a minute behind ``mav``'s
    timestamp.
    """
    if len(secret) != _KEY_LEN:
        raise SigningError(f"a MAVLink 2 signing key has {_KEY_LEN} bytes, got {len(secret)}")
    if not 0 <= link_id <= 255:
        raise SigningError(f"signing link_id {link_id} is outside 0..255")
    signing = mav.signing
    signing.secret_key = bytes(secret)
    signing.link_id = link_id
    signing.sign_outgoing = True
    accept: Callable[[Any, int], bool] | None = (
        (lambda _mav, _msgid: True) if allow_unsigned else None
    )
    signing.allow_unsigned_callback = accept
    mav.signed_behind = 0
    mav.check_signature = types.MethodType(_check_signature, mav)


def sign_session(
    mav: Any,
    secret: bytes,
    *,
    link_id: int = 0,
    allow_unsigned: bool = False,
    clock: SignatureClock | None = None,
) -> SignatureClock:
    """Make ``mav`` a signed session (:func:`harden`) whose signature timestamps come from
    ``clock``: kept monotonic, and with a store across restarts; without one, a clock
    starting at the wall time. Returns the clock attached."""
    import time

    harden(mav, secret, link_id=link_id, allow_unsigned=allow_unsigned)
    attached = clock if clock is not None else SignatureClock(None, wall_time=time.time())
    attached.attach(mav)
    return attached


def codec(
    sysid: int, compid: int, key: bytes | None = None, *, wall_time: float | None = None
) -> Any:
    """A pymavlink MAVLink 2 codec for (sysid, compid), hardened and signing with ``key`` if given.

    The signature timestamp starts at ``wall_time`` (default: now); long-lived links use
    :func:`link_signing`, which also keeps it monotonic across restarts.
    """
    import time

    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    if key is not None:
        harden(mav, key)
        mav.signing.timestamp = signing_timestamp(time.time() if wall_time is None else wall_time)
    return mav


def rejection_kind(
    frame: bytes | bytearray, reason: str
) -> Literal["unsigned", "bad_signature"] | None:
    """Why pymavlink refused ``frame``: ``"unsigned"``, ``"bad_signature"`` (wrong key, replay,
    stale timestamp) or None when ``reason`` is not a signature refusal (CRC, length, ...)."""
    if reason != "Invalid signature":
        return None
    if len(frame) > 2 and frame[0] == 0xFD and frame[2] & _SIGNED:
        return "bad_signature"
    return "unsigned"


# --------------------------------------------------------------------------- a mission's signing


@dataclass(frozen=True, slots=True)
class MissionSigning:
    """The key and the timestamp state directory of a mission (``vehicles`` section)."""

    key: SigningKey
    state_dir: Path

    def clock(self, stream: str, *, wall_time: float) -> SignatureClock:
        """A persisted :class:`SignatureClock` for one sender (``stream`` names it)."""
        return SignatureClock(TimestampStore(self.state_dir, self.key, stream), wall_time=wall_time)


def mission_signing(
    mission: Any, *, environ: Mapping[str, str] | None = None, base_dir: Path | None = None
) -> MissionSigning | None:
    """The mission's signing setup, or None when it names no key (:class:`SigningError` if bad)."""
    vehicles = mission.vehicles
    key = load_key(vehicles, environ=environ, base_dir=base_dir)
    if key is None:
        if getattr(vehicles, "signing_state_dir", None) is not None:
            raise SigningError(
                "vehicles.signing_state_dir is set but no key is named "
                "(vehicles.signing_key_file or vehicles.signing_key_env)"
            )
        return None
    state = getattr(vehicles, "signing_state_dir", None)
    directory = default_state_dir(environ) if state is None else Path(state).expanduser()
    if not directory.is_absolute() and base_dir is not None:
        directory = base_dir / directory
    return MissionSigning(key, directory)


def coordinator_stream(agent_id: int, gcs_sysid: int = 255, gcs_compid: int = 190) -> str:
    """The state-file stream name of the coordinator's link to agent ``agent_id``."""
    return f"gcs{gcs_sysid}.{gcs_compid}-agent{agent_id}"


def vehicle_stream(agent_id: int, sysid: int) -> str:
    """The state-file stream name of vehicle-sim's vehicle for agent ``agent_id``."""
    return f"vehicle{sysid}.1-agent{agent_id}"


def link_signing(
    signing: MissionSigning | None, agent_id: int, *, wall_time: float
) -> dict[str, Any]:
    """``VehicleLink`` keyword arguments for the coordinator's link to ``agent_id`` ({}
    unsigned)."""
    if signing is None:
        return {}
    return {
        "signing_key": signing.key,
        "signing_clock": signing.clock(coordinator_stream(agent_id), wall_time=wall_time),
    }


class ClockGroup:
    """Signature clocks of several senders (vehicle-sim's vehicles), advanced together.

    ``mavs`` maps a stream name to its pymavlink ``MAVLink``. :meth:`tick` advances
    every clock at most once per ``period`` s of the caller's clock: with
    :data:`DEFAULT_RESERVE` that is far inside the margin a reservation leaves.
    """

    def __init__(
        self,
        signing: MissionSigning,
        mavs: Mapping[str, Any],
        *,
        wall_time: float,
        period: float = 0.1,
    ) -> None:
        self.period = period
        self.clocks = [
            (signing.clock(stream, wall_time=wall_time), mav) for stream, mav in mavs.items()
        ]
        for clock, mav in self.clocks:
            clock.attach(mav)
        self._due = -math.inf

    def tick(self, now: float) -> None:
        if now < self._due:
            return
        self._due = now + self.period
        for clock, mav in self.clocks:
            clock.advance(mav, now)

    def close(self) -> None:
        for clock, mav in self.clocks:
            clock.close(mav)

    @property
    def failed_writes(self) -> int:
        return sum(clock.failed_writes for clock, _ in self.clocks)
