"""Who may join the bus and what each identity may publish: zenoh's authentication and ACL.

From the mission's ``bus.zenoh.security`` (see :class:`~gcs_bearing.mission.BusSecurity`):

- ``usrpwd``: every process presents ``user:password`` (from ``credentials_file`` or
  ``credentials_env``) to the processes it connects to; a process that listens checks
  them against ``dictionary_file`` (zenoh's ``transport.auth.usrpwd``). A connection
  that does not authenticate is refused by zenoh before any message passes.
- ``tls``: mutual TLS on ``tls/`` endpoints (``transport.link.tls``): both sides present a
  certificate signed by ``root_ca``; identities are the certificates' common names.

On top of either, zenoh's ``access_control`` filters what arrives: under the mission's
prefix, the coordinator identity may put anything, an agent identity only ``cmd/<i>`` and
``status/<i>`` of the followers the mission lists for it, and any other authenticated
identity nothing. With TLS every process applies it (both ends of a connection know the
other's certificate). With usrpwd zenoh 1.x tells the side that *opened* a connection
nothing about who accepted it, so only a listening process applies it, to the identities
it accepted; a process trusts the endpoints its mission names (gossip is off, so it
connects to no others). A zenoh client applies none: its router must (zenohd's config).

Secrets are shown nowhere: :class:`Credentials` and :class:`SessionSecurity` show no
password, it enters zenoh's config only as the session opens, and no error quotes it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from gcs_bearing.mission import BusSecurity
from gcs_bearing.mission.bus import id_spec

__all__ = [
    "BusSecurityError",
    "Credentials",
    "LinkAudit",
    "Role",
    "SessionSecurity",
    "access_control",
    "audit_links",
    "dictionary_users",
    "load_credentials",
    "security_config",
]

#: What a process is on the bus: the coordinator, an agent host of these followers, or an
#: observer (a test, a tool) that only reads.
Role = Literal["coordinator", "agent", "observer"]

FIELD = "bus.zenoh.security"

#: Every message kind zenoh 1.x's ACL knows that is not a publication.
_DECLARATIONS = [
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


class BusSecurityError(ValueError):
    """A credential or certificate is missing, unreadable or malformed (names the field and
    the file or variable, never its content)."""


@dataclass(frozen=True, slots=True)
class Credentials:
    """This process's own zenoh user and password (the password is never shown)."""

    user: str
    password: str = field(repr=False)

    def __str__(self) -> str:
        return f"user {self.user!r}"


def _expand(path: str) -> Path:
    return Path(os.path.expandvars(path)).expanduser()


def _read(path: str, where: str) -> str:
    p = _expand(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BusSecurityError(f"{FIELD}.{where}: no file {p}") from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else "not text"
        raise BusSecurityError(f"{FIELD}.{where}: cannot read {p}: {reason}") from None


def _user_password(line: str, where: str) -> Credentials:
    user, sep, password = line.strip().partition(":")
    if not sep or not user or not password:
        raise BusSecurityError(
            f"{where}: expected one `user:password` line (user and password non-empty)"
        )
    return Credentials(user, password)


def load_credentials(sec: BusSecurity, env: dict[str, str] | None = None) -> Credentials:
    """This process's ``user:password`` from ``credentials_file`` or ``credentials_env``."""
    environ = os.environ if env is None else env
    if sec.credentials_env is not None:
        var = sec.credentials_env
        value = environ.get(var)
        if not value:
            raise BusSecurityError(f"{FIELD}.credentials_env: ${var} is not set")
        return _user_password(value, f"{FIELD}.credentials_env: ${var}")
    assert sec.credentials_file is not None  # the mission's validator demands one of the two
    text = _read(sec.credentials_file, "credentials_file")
    lines = [ln for ln in text.splitlines() if ln.strip()]
    where = f"{FIELD}.credentials_file: {_expand(sec.credentials_file)}"
    if len(lines) != 1:
        raise BusSecurityError(f"{where}: expected one `user:password` line, found {len(lines)}")
    return _user_password(lines[0], where)


def dictionary_users(sec: BusSecurity) -> list[str]:
    """The users of ``dictionary_file`` (its ``user:password`` lines), checked."""
    assert sec.dictionary_file is not None
    text = _read(sec.dictionary_file, "dictionary_file")
    where = f"{FIELD}.dictionary_file: {_expand(sec.dictionary_file)}"
    users: list[str] = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            users.append(_user_password(line, f"{where}: line {n}").user)
        except BusSecurityError:
            raise BusSecurityError(f"{where}: line {n} is not `user:password`") from None
    if not users:
        raise BusSecurityError(f"{where}: holds no `user:password` line")
    if sec.coordinator not in users:
        raise BusSecurityError(f"{where}: has no line for the coordinator {sec.coordinator!r}")
    return users


def _check_file(path: str, where: str) -> str:
    _read(path, where)  # exists and readable (PEM is text)
    return str(_expand(path))


def _rule(
    rule_id: str, permission: str, flows: list[str], messages: list[str], keys: list[str]
) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": permission,
        "flows": flows,
        "messages": messages,
        "key_exprs": keys,
    }


def access_control(
    sec: BusSecurity, prefix: str, followers: list[int], others: list[str]
) -> dict[str, Any]:
    """zenoh's ``access_control`` section of one process.

    ``tls`` (both sides of a connection know the other's certificate name): an allow list,
    nothing is put under ``prefix`` but by the coordinator's name or by an agent's name on
    its own followers' keys. ``usrpwd`` (only the accepting side knows who connected): a
    deny list for the accepted identities, agents kept to their followers' keys and
    ``others`` (the dictionary's remaining users) to reading.
    """
    ingress, put = ["ingress"], ["put", "delete"]
    key = "cert_common_names" if sec.mode == "tls" else "usernames"
    agents = sorted(sec.agents)
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def policy(rule: dict[str, Any], subject: dict[str, Any]) -> None:
        rules.append(rule)
        subjects.append(subject)
        policies.append({"rules": [rule["id"]], "subjects": [subject["id"]]})

    if sec.mode == "tls":
        default = "deny"
        # An allow list: every link is authenticated both ways, so each has a name.
        rules.append(_rule("publish", "allow", ["egress"], put, [f"{prefix}/**"]))
        rules.append(_rule("declarations", "allow", ["ingress", "egress"], _DECLARATIONS, ["**"]))
        subjects.append({"id": "everyone"})
        policies.append({"rules": ["publish", "declarations"], "subjects": ["everyone"]})
        policy(
            _rule("coordinator-keys", "allow", ingress, put, [f"{prefix}/**"]),
            {"id": "coordinator", key: [sec.coordinator]},
        )
        for k, name in enumerate(agents):
            own = sorted(id_spec(sec.agents[name]))
            keys = [f"{prefix}/{kind}/{i}" for i in own for kind in ("cmd", "status")]
            policy(
                _rule(f"agent-{k}-keys", "allow", ingress, ["put"], keys),
                {"id": f"agent-{k}", key: [name]},
            )
    else:
        # A deny list: the links this process opened carry no user name (the other end
        # does not authenticate under usrpwd), and an allow list would shut them out.
        default = "allow"
        for k, name in enumerate(agents):
            hosted = id_spec(sec.agents[name])
            keys = [f"{prefix}/bearings/**", f"{prefix}/vehicles/**"]
            keys += [
                f"{prefix}/{kind}/{i}"
                for i in followers
                if i not in hosted
                for kind in ("cmd", "status")
            ]
            policy(
                _rule(f"not-agent-{k}-keys", "deny", ingress, put, keys),
                {"id": f"agent-{k}", key: [name]},
            )
        strangers = sorted(set(others) - set(agents) - {sec.coordinator})
        if strangers:
            policy(
                _rule("readers-only", "deny", ingress, put, [f"{prefix}/**"]),
                {"id": "readers", key: strangers},
            )
    return {
        "enabled": True,
        "default_permission": default,
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


@dataclass(frozen=True, slots=True)
class SessionSecurity:
    """The zenoh config entries (``path -> value``) that secure one process's session.

    ``entries`` may be shown (paths, the user name, the access rules); ``secrets`` (the
    password) go into the config only right before :func:`zenoh.open`, because a
    :class:`zenoh.Config` shows everything it holds in its ``repr``.
    """

    entries: dict[str, Any]
    secrets: dict[str, Any] = field(repr=False)


def security_config(
    sec: BusSecurity,
    *,
    prefix: str,
    listens: bool,
    followers: list[int],
    role: Role,
    agent_ids: list[int] | None = None,
    env: dict[str, str] | None = None,
    client: bool = False,
) -> SessionSecurity:
    """The zenoh config entries securing one process's session (none for mode ``none``).

    A ``client`` (zenoh client mode) hears everything through its router, which is where
    the access rules must be applied (zenohd's own configuration): it applies none itself.

    Raises :class:`BusSecurityError` for a missing or malformed credential, certificate or
    dictionary, and for an identity the mission does not allow to be what ``role`` says.
    """
    if sec.mode == "none":
        return SessionSecurity({}, {})
    # Peers learn of one another only from the endpoints their missions name.
    out: dict[str, Any] = {"scouting/gossip/enabled": False}
    secrets: dict[str, Any] = {}
    others: list[str] = []
    if sec.mode == "usrpwd":
        creds = load_credentials(sec, env)
        out["transport/auth/usrpwd/user"] = creds.user
        secrets["transport/auth/usrpwd/password"] = creds.password
        if role == "coordinator" and creds.user != sec.coordinator:
            raise BusSecurityError(
                f"{FIELD}.coordinator: this process is {creds}, not the coordinator "
                f"{sec.coordinator!r}"
            )
        if role == "agent":
            allowed = id_spec(sec.agents[creds.user]) if creds.user in sec.agents else frozenset()
            refused = sorted(set(agent_ids or []) - allowed)
            if refused:
                granted = sec.agents.get(creds.user, "none")
                raise BusSecurityError(
                    f"{FIELD}.agents: {creds} may command followers {granted}, not "
                    f"{', '.join(map(str, refused))}"
                )
        if listens:
            if sec.dictionary_file is None:
                raise BusSecurityError(
                    f"{FIELD}.dictionary_file: a process that listens must check who connects "
                    "(user:password lines of every identity)"
                )
            others = dictionary_users(sec)
            out["transport/auth/usrpwd/dictionary_file"] = str(_expand(sec.dictionary_file))
    else:
        assert sec.root_ca and sec.certificate and sec.private_key
        ca = _check_file(sec.root_ca, "root_ca")
        cert = _check_file(sec.certificate, "certificate")
        key = _check_file(sec.private_key, "private_key")
        out["transport/link/tls/root_ca_certificate"] = ca
        out["transport/link/tls/enable_mtls"] = True
        out["transport/link/tls/listen_certificate"] = cert
        out["transport/link/tls/listen_private_key"] = key
        out["transport/link/tls/connect_certificate"] = cert
        out["transport/link/tls/connect_private_key"] = key
    if not client and (listens or sec.mode == "tls"):
        out["access_control"] = access_control(sec, prefix, followers, others)
    return SessionSecurity(out, secrets)


@dataclass(frozen=True, slots=True)
class LinkAudit:
    """Who connected to a session, by the identity zenoh names for each link.

    ``unlisted``: identities neither the coordinator nor an agent of the mission (they
    hold a certificate of the CA, and the access rules let them put nothing); ``unnamed``:
    links zenoh names no identity for. zenoh 1.10 names a link's identity under TLS only
    (the certificate's common name): under usrpwd it checks the user at the handshake
    but does not tell the program which user a link is, so every link is unnamed there.
    """

    coordinator: int
    agents: dict[str, int]
    unlisted: dict[str, int]
    unnamed: int

    def __str__(self) -> str:
        parts = [f"{self.coordinator} coordinator link(s)"]
        parts += [f"{n} of agent {name!r}" for name, n in sorted(self.agents.items())]
        parts += [
            f"{n} of unlisted {name!r} (may put nothing)"
            for name, n in sorted(self.unlisted.items())
        ]
        if self.unnamed:
            parts.append(f"{self.unnamed} unnamed")
        return ", ".join(parts)


def audit_links(sec: BusSecurity, identities: list[str | None]) -> LinkAudit:
    """Sort the links' authenticated identities (``Link.auth_identifier``) by role."""
    agents: dict[str, int] = {}
    unlisted: dict[str, int] = {}
    coordinator = unnamed = 0
    for name in identities:
        if name is None:
            unnamed += 1
        elif name == sec.coordinator:
            coordinator += 1
        elif name in sec.agents:
            agents[name] = agents.get(name, 0) + 1
        else:
            unlisted[name] = unlisted.get(name, 0) + 1
    return LinkAudit(coordinator, agents, unlisted, unnamed)
