"""What a run leaves behind: a ``.tlog`` of all MAVLink traffic and a run record.

``--log DIR`` writes three files:

``DIR/mavlink.tlog``
    pymavlink's telemetry-log format (what ``mavlogdump.py``, MAVProxy and
    QGroundControl read): each record is an 8-byte big-endian unsigned
    timestamp in microseconds since the UNIX epoch (wall clock), followed by
    one raw MAVLink packet as it went over the wire. Both directions, every
    vehicle, in the order they were sent or received.

``DIR/run.npz`` (numpy ``savez``; K ticks of the forming/paused phases)
    ==================  ==============  ==========================================
    ``t``               ``(K,)``        mission time, s (0 when forming began)
    ``now``             ``(K,)``        coordinator clock, s
    ``paused``          ``(K,)`` bool   the fleet was holding at that tick
    ``positions``       ``(K, N, d)``   telemetry positions, mission ENU m (NaN unknown)
    ``link_age``        ``(K, N)``      age of each position at the tick, s
    ``bearings``        ``(K, E, d)``   measured β_ij of the follower edges (NaN undefined)
    ``commands``        ``(K, N_f, d)`` velocity sent to each follower, m/s (0 holding)
    ``command_age``     ``(K, N_f)``    s from the bearings each follower's command was
                                        computed from to the tick (inf: none yet; NaN: a
                                        follower another coordinator flies)
    ``xi``              ``(K, N_f)``    ‖ξ_i‖ = ‖p_i − p*_i‖, m
    ``xi_norm``         ``(K,)``        ‖ξ‖ over the followers, m
    ``ids``             ``(N,)``        agent ids (leaders first)
    ``n_leaders``       ``()``
    ``p_star``          ``(N, d)``      targets
    ``edges``           ``(M, 2)``      sensing graph, zero-based
    ``pairs``           ``(E, 2)``      the follower edges (i, j) of ``bearings``
    ==================  ==============  ==========================================

``DIR/summary.json``
    the ``--json`` summary (docs/operations.md, The flight sequence) plus ``exit_code``
    and ``reason``.
"""

from __future__ import annotations

import json
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from gcs_bearing.fleet.report import Summary, TickReport
from gcs_bearing.fleet.states import Phase
from gcs_bearing.mission import Mission

__all__ = [
    "RECORD_NAME",
    "SUMMARY_NAME",
    "TLOG_NAME",
    "RecordError",
    "RunRecord",
    "RunRecorder",
    "TlogWriter",
    "load_run",
    "split_frames",
]

TLOG_NAME = "mavlink.tlog"
RECORD_NAME = "run.npz"
SUMMARY_NAME = "summary.json"

_STAMP = struct.Struct(">Q")


class RecordError(ValueError):
    """A log directory that does not hold a readable run record."""


def split_frames(data: bytes) -> list[bytes]:
    """The whole MAVLink 1/2 frames in ``data``, by their length fields (no CRC check)."""
    out: list[bytes] = []
    k, n = 0, len(data)
    while k + 1 < n:
        magic = data[k]
        if magic == 0xFD and k + 2 < n:  # v2: 10-byte header, 2 CRC, 13 signature if flagged
            size = 12 + data[k + 1] + (13 if data[k + 2] & 0x01 else 0)
        elif magic == 0xFE:  # v1: 6-byte header, 2 CRC
            size = 8 + data[k + 1]
        else:
            k += 1
            continue
        if k + size > n:
            break
        out.append(data[k : k + size])
        k += size
    return out


class TlogWriter:
    """Append MAVLink packets to a ``.tlog`` (8-byte big-endian µs UNIX time + packet)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self.records = 0

    def write(self, datagram: bytes, unix_time: float | None = None) -> None:
        """Log one UDP datagram: one record per MAVLink frame in it (PX4 packs several).

        Bytes that are not a whole frame (garbage, a truncated tail) are not logged:
        readers take whatever follows a timestamp as one frame.
        """
        f = self._file
        if f is None:
            return
        stamp = _STAMP.pack(int((time.time() if unix_time is None else unix_time) * 1e6))
        for frame in split_frames(datagram):
            f.write(stamp)
            f.write(frame)
            self.records += 1

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class RunRecorder:
    """Collects the :class:`TickReport` of every forming/paused tick and saves the record."""

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self.reports: list[TickReport] = []

    def add(self, report: TickReport) -> None:
        self.reports.append(report)

    def save(self, directory: Path, summary: Summary) -> Path:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        geo = self.mission.geometry()
        from gcs_bearing.control.formation import follower_edges

        pairs, _ = follower_edges(geo.edges, geo.n_leaders)
        r = self.reports
        n, d, nf, e = geo.n, geo.d, geo.n_followers, pairs.shape[0]

        def stack(name: str, shape: tuple[int, ...]) -> np.ndarray:
            if not r:
                return np.zeros((0, *shape))
            return np.stack([np.asarray(getattr(x, name), dtype=float) for x in r])

        np.savez_compressed(
            directory / RECORD_NAME,
            t=np.array([x.t for x in r], dtype=float),
            now=np.array([x.now for x in r], dtype=float),
            paused=np.array([x.phase is Phase.PAUSED for x in r], dtype=bool),
            positions=stack("positions", (n, d)),
            link_age=stack("link_age", (n,)),
            bearings=stack("beta", (e, d)),
            commands=stack("commands", (nf, d)),
            command_age=stack("command_age", (nf,)),
            xi=stack("xi", (nf,)),
            xi_norm=np.array([x.xi_norm for x in r], dtype=float),
            ids=np.asarray(geo.ids),
            n_leaders=np.asarray(geo.n_leaders),
            p_star=np.asarray(geo.p_star),
            edges=np.asarray(geo.edges),
            pairs=pairs,
            mission=np.asarray(self.mission.name),
        )
        (directory / SUMMARY_NAME).write_text(json.dumps(summary.as_dict(), indent=2) + "\n")
        return directory / RECORD_NAME


@dataclass(frozen=True, slots=True)
class RunRecord:
    """A saved run record (see the module docstring for the arrays)."""

    mission: str
    t: np.ndarray
    paused: np.ndarray
    positions: np.ndarray
    link_age: np.ndarray
    bearings: np.ndarray
    commands: np.ndarray
    command_age: np.ndarray
    xi: np.ndarray
    xi_norm: np.ndarray
    ids: np.ndarray
    n_leaders: int
    p_star: np.ndarray
    edges: np.ndarray
    pairs: np.ndarray
    summary: dict[str, object]


def load_run(directory: Path) -> RunRecord:
    """Read ``DIR/run.npz`` and ``DIR/summary.json``; :class:`RecordError` names what is wrong."""
    directory = Path(directory)
    path = directory / RECORD_NAME
    if not directory.is_dir():
        raise RecordError(f"{directory}: not a directory (expected a `run --log` directory)")
    if not path.is_file():
        raise RecordError(
            f"{path}: missing (expected the run record `run --log {directory}` writes)"
        )
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise RecordError(f"{path}: not a readable run record: {exc}") from None
    try:
        summary_path = directory / SUMMARY_NAME
        summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
        return RunRecord(
            mission=str(z["mission"]),
            t=z["t"],
            paused=z["paused"],
            positions=z["positions"],
            link_age=z["link_age"],
            bearings=z["bearings"],
            commands=z["commands"],
            # Records from before command_age existed read as unknown (NaN).
            command_age=(
                z["command_age"] if "command_age" in z.files else np.full(z["xi"].shape, np.nan)
            ),
            xi=z["xi"],
            xi_norm=z["xi_norm"],
            ids=z["ids"],
            n_leaders=int(z["n_leaders"]),
            p_star=z["p_star"],
            edges=z["edges"],
            pairs=z["pairs"],
            summary=summary,
        )
    except KeyError as exc:
        raise RecordError(f"{path}: run record lacks array {exc}") from None
