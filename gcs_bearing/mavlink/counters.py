"""What one vehicle link counts: frames in by kind, datagrams out."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["LinkCounters"]


@dataclass(slots=True)
class LinkCounters:
    """Traffic statistics of one link (mutable, read freely)."""

    received: int = 0  # valid messages from this vehicle (sysid, component)
    sent: int = 0  # datagrams queued for sending
    bad_packets: int = 0  # CRC failures, garbage, truncated frames
    foreign_packets: int = 0  # valid messages from another sysid or component
    unknown_packets: int = 0  # valid framing but a message id outside the dialect
    unsigned_packets: int = 0  # signing on: a frame without a signature, dropped
    bad_signatures: int = 0  # signing on: wrong key, replayed or stale timestamp, dropped
    #: Genuine frames with values no vehicle means (a NaN or infinite position), dropped.
    invalid_values: int = 0
    setpoints_sent: int = 0
    positions: int = 0  # LOCAL_POSITION_NED taken (finite, not older than the latest)
    commands_sent: int = 0  # COMMAND_LONG datagrams, retries included

    @property
    def refused(self) -> int:
        """Frames that changed nothing because they were not valid MAVLink from a key holder."""
        return (
            self.bad_packets
            + self.unknown_packets
            + self.unsigned_packets
            + self.bad_signatures
            + self.invalid_values
        )
