"""The mission's ``vehicles`` section: where each vehicle is reached, numbered as PX4
multi-vehicle SITL numbers them, and the MAVLink identity and signing of the coordinator."""

from __future__ import annotations

from typing import Annotated, Literal, NamedTuple

from pydantic import BaseModel, Field, field_validator

from gcs_bearing.mission.fields import STRICT, Port, Positive, SysId

__all__ = ["Endpoint", "VehicleEntry", "Vehicles", "parse_connection"]


class VehicleEntry(BaseModel):
    """Per-agent overrides of the PX4 SITL numbering."""

    model_config = STRICT
    id: Annotated[int, Field(ge=1)]
    instance: Annotated[int, Field(ge=0, le=254)] | None = Field(
        default=None, description="the PX4 instance flying this agent (default: id - 1)"
    )
    sysid: SysId | None = Field(
        default=None, description="MAVLink system id (default: instance + 1, as PX4 SITL)"
    )
    connection: str | None = Field(
        default=None,
        description='"udpin://HOST:PORT" (coordinator listens) or '
        '"udpout://HOST:PORT" (coordinator sends first)',
    )
    local_port: Port | None = Field(
        default=None,
        description="udpout: the local port the coordinator sends from (default: "
        "local_base_port + instance), fixed so a restarted coordinator is answered again",
    )

    @field_validator("connection")
    @classmethod
    def _check_connection(cls, v: str | None) -> str | None:
        if v is not None:
            parse_connection(v)
        return v


def parse_connection(text: str) -> tuple[Literal["udpin", "udpout"], str, int]:
    """``"udpin://127.0.0.1:14541"`` -> ``("udpin", "127.0.0.1", 14541)``."""
    scheme, sep, rest = text.partition("://")
    if not sep or scheme not in ("udpin", "udpout"):
        raise ValueError(f"connection {text!r}: expected udpin://HOST:PORT or udpout://HOST:PORT")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise ValueError(f"connection {text!r}: expected HOST:PORT after {scheme}://")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"connection {text!r}: port {port_text!r} is not a number") from None
    if not 1 <= port <= 65535:
        raise ValueError(f"connection {text!r}: port {port} out of range 1..65535")
    return scheme, host, port  # type: ignore[return-value]


class Vehicles(BaseModel):
    """Where each vehicle is reached and how, numbered as PX4 multi-vehicle SITL numbers them.

    Agent a is PX4 instance a - 1 (``entries`` may say otherwise), with sysid instance + 1.
    PX4 SITL instance i binds ``px4_base_port + i`` and sends to ``base_port + i`` for
    i <= 9 (to ``base_port + 9`` for every larger i); so the coordinator listens on
    ``base_port + i`` for instances 0-9 and reaches larger ones at ``px4_base_port + i``
    (udpout) from ``local_base_port + i``.
    """

    model_config = STRICT
    host: str = Field(default="127.0.0.1", description="address the coordinator listens on")
    base_port: Port = Field(
        default=14540, description="instance i <= 9 is heard on base_port + i (udpin)"
    )
    px4_base_port: Port = Field(default=14580, description="PX4 instance i binds px4_base_port + i")
    px4_host: str = Field(
        default="127.0.0.1", description="where instances 10 and above are reached (udpout)"
    )
    local_base_port: Port = Field(
        default=15540,
        description="instances 10 and above: the coordinator sends from local_base_port + i",
    )
    frame: Literal["own_origin", "shared"] = Field(
        default="own_origin",
        description="own_origin: each vehicle's local positions are about its own "
        "GPS_GLOBAL_ORIGIN (PX4's EKF origin, its spawn point); shared: every vehicle's local "
        "frame is the mission frame (motion capture, one simulated home)",
    )
    gcs_sysid: SysId = Field(
        default=240, description="the coordinator's MAVLink system id (QGroundControl is 255)"
    )
    gcs_compid: Annotated[int, Field(ge=0, le=255)] = Field(
        default=190, description="the coordinator's MAVLink component id"
    )
    health_timeout: Positive = Field(
        default=30.0,
        description="how long a vehicle may refuse arming while its estimator gets ready, s",
    )
    entries: list[VehicleEntry] = Field(default_factory=list, description="per-agent overrides")
    signing_key_file: str | None = Field(
        default=None, description="file with the 32-byte MAVLink 2 signing key (hex or raw)"
    )
    signing_key_env: str | None = Field(
        default=None, description="environment variable holding the signing key (hex)"
    )
    signing_state_dir: str | None = Field(
        default=None,
        description="directory of the signature timestamp state files (default "
        "$XDG_STATE_HOME/gcs-bearing/signing or ~/.local/state/gcs-bearing/signing)",
    )


class Endpoint(NamedTuple):
    """How the coordinator reaches one vehicle."""

    scheme: Literal["udpin", "udpout"]
    host: str
    port: int
    local_port: int | None = None  # udpout: the port it sends from (None: any)
