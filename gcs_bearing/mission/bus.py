"""The mission's ``bus`` section: the zenoh bus the distributed controllers talk over."""

from __future__ import annotations

import ipaddress
from typing import Literal

from pydantic import BaseModel, Field, field_validator, model_validator

from gcs_bearing.mission.fields import STRICT

__all__ = [
    "Bus",
    "BusSecurity",
    "ZenohConfig",
    "endpoint_host",
    "id_spec",
    "is_loopback_endpoint",
]


def id_spec(spec: str) -> frozenset[int]:
    """``"3,5-7"`` -> {3, 5, 6, 7}; ValueError naming the part that is neither an id nor a range."""
    out: set[int] = set()
    for raw in str(spec).split(","):
        part = raw.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            first, last = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ValueError(f"{part!r} is not an agent id or a range a-b") from None
        if last < first:
            raise ValueError(f"range {part!r} runs backwards")
        out.update(range(first, last + 1))
    if not out:
        raise ValueError(f"{spec!r} names no agent")
    return frozenset(out)


def endpoint_host(endpoint: str) -> str:
    """The host part of a zenoh endpoint (``tcp/10.0.0.2:7447#iface=eth0`` -> ``10.0.0.2``)."""
    locator = endpoint.split("?", 1)[0].split("#", 1)[0]
    _, _, address = locator.partition("/")
    host, _, _ = address.rpartition(":")
    host = host or address
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def is_loopback_endpoint(endpoint: str) -> bool:
    """Whether a zenoh endpoint stays on this machine (127.0.0.0/8, ::1, localhost)."""
    host = endpoint_host(endpoint)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class BusSecurity(BaseModel):
    """Who may join the bus and what each identity may publish (zenoh's own means).

    ``usrpwd``: zenoh user/password authentication; ``tls``: mutual TLS, identities by
    certificate common name. Either way zenoh's access control lets only the
    ``coordinator`` identity put bearings and vehicle states, and each ``agents`` identity
    only the commands and status of the followers listed for it. No secret is ever in the
    mission itself: it names the files (or the variable) that hold them.
    """

    model_config = STRICT
    mode: Literal["none", "usrpwd", "tls"] = Field(
        default="none", description="none (loopback only), usrpwd or tls (mutual)"
    )
    coordinator: str | None = Field(
        default=None,
        description="the coordinators' identity: zenoh user name (usrpwd) or certificate CN (tls)",
    )
    agents: dict[str, str] = Field(
        default_factory=dict,
        description='identity -> followers its agents may command, e.g. {cc3: "3", s: "4-40"}',
    )
    credentials_file: str | None = Field(
        default=None, description="usrpwd: file holding this process's own `user:password` line"
    )
    credentials_env: str | None = Field(
        default=None, description="usrpwd: environment variable holding `user:password`"
    )
    dictionary_file: str | None = Field(
        default=None,
        description="usrpwd, where a process listens: `user:password` lines of every identity",
    )
    root_ca: str | None = Field(default=None, description="tls: CA certificate file (PEM)")
    certificate: str | None = Field(
        default=None, description="tls: this process's certificate file (PEM, signed by root_ca)"
    )
    private_key: str | None = Field(default=None, description="tls: this process's key file (PEM)")

    @field_validator("agents")
    @classmethod
    def _check_agents(cls, v: dict[str, str]) -> dict[str, str]:
        for name, spec in v.items():
            if not name or ":" in name:
                raise ValueError(f"identity {name!r} must be non-empty and hold no ':'")
            try:
                id_spec(spec)
            except ValueError as exc:
                raise ValueError(f"agents.{name}: {exc}") from None
        return v

    @model_validator(mode="after")
    def _check_mode(self) -> BusSecurity:
        if self.mode == "none":
            return self
        if self.coordinator is None:
            raise ValueError(f"mode {self.mode} needs `coordinator`, the coordinators' identity")
        if self.coordinator in self.agents:
            raise ValueError(f"identity {self.coordinator!r} is both coordinator and an agent")
        if self.mode == "usrpwd":
            if (self.credentials_file is None) == (self.credentials_env is None):
                raise ValueError(
                    "mode usrpwd needs exactly one of credentials_file and credentials_env "
                    "(this process's own user:password, never in the mission itself)"
                )
        else:
            missing = [
                f for f in ("root_ca", "certificate", "private_key") if getattr(self, f) is None
            ]
            if missing:
                raise ValueError(f"mode tls needs {', '.join(missing)} (PEM file paths)")
        return self


class ZenohConfig(BaseModel):
    """The zenoh session of the bus: peer or client, the endpoints, scouting, security."""

    model_config = STRICT
    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = Field(
        default_factory=list, description="zenoh endpoints, e.g. tcp/127.0.0.1:7447"
    )
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = Field(
        default=False, description="off: nothing leaves the machine unless listed"
    )
    connect_timeout: float = Field(
        default=10.0,
        gt=0,
        allow_inf_nan=False,
        description="client, or secured peer: s to reach (and be accepted at) a connect endpoint",
    )
    security: BusSecurity = Field(
        default_factory=BusSecurity,
        description="who may join the bus and what each may put (file paths expand $VARS and ~)",
    )

    @model_validator(mode="after")
    def _check_security(self) -> ZenohConfig:
        endpoints = [*self.listen, *self.connect]
        mode = self.security.mode
        if mode == "none":
            outside = [e for e in endpoints if not is_loopback_endpoint(e)]
            if outside:
                raise ValueError(
                    f"endpoint(s) {', '.join(outside)} leave this machine: set "
                    "bus.zenoh.security.mode (usrpwd or tls); mode none is for loopback only"
                )
            if self.multicast_scouting:
                raise ValueError(
                    "multicast_scouting reaches the whole network: set bus.zenoh.security.mode "
                    "(usrpwd or tls); mode none is for loopback only"
                )
        elif mode == "tls":
            plain = [e for e in endpoints if not e.startswith("tls/")]
            if plain:
                raise ValueError(
                    f"bus.zenoh.security.mode tls: endpoint(s) {', '.join(plain)} are not tls/"
                )
        return self


class Bus(BaseModel):
    """The zenoh bus the distributed controllers talk over."""

    model_config = STRICT
    prefix: str = Field(default="gcs_bearing", description="key prefix of this mission's traffic")
    zenoh: ZenohConfig = Field(default_factory=ZenohConfig)

    @field_validator("prefix")
    @classmethod
    def _check_prefix(cls, v: str) -> str:
        if (
            not v
            or any(c in v for c in "*$?#")
            or v.startswith("/")
            or v.endswith("/")
            or "//" in v
        ):
            raise ValueError(
                f"prefix {v!r} must be a plain zenoh key (no wildcards, no leading/trailing '/')"
            )
        return v
