"""Who may be on the bus, as the mission says it: validation, credentials and their secrecy.

No zenoh session is opened here except where a credential is refused before one could be;
the sessions themselves, and a rogue peer, are in tests/e2e/test_bus_security_e2e.py.
"""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import yaml

from gcs_bearing.bus.security import (
    BusSecurityError,
    access_control,
    audit_links,
    load_credentials,
    security_config,
)
from gcs_bearing.bus.session import BusError, open_session, zenoh_config
from gcs_bearing.mission import BusSecurity, MissionError, parse_mission
from gcs_bearing.mission.bus import is_loopback_endpoint

CASE3 = Path(__file__).resolve().parents[2] / "configs" / "case3.yaml"
SECRET = "hunter2-never-shown"


def case3(bus: dict) -> dict:
    data = yaml.safe_load(CASE3.read_text())
    data["bus"] = bus
    return data


def refused(data: dict) -> MissionError:
    with pytest.raises(MissionError) as exc:
        parse_mission(data, "m.yaml")
    return exc.value


def usrpwd(tmp_path: Path, **over) -> dict:
    creds = tmp_path / "coord.cred"
    creds.write_text(f"coord:{SECRET}\n")
    dictionary = tmp_path / "users"
    dictionary.write_text(f"coord:{SECRET}\nagent3:pw3\nagent4:pw4\nreader:pwr\n")
    sec = {
        "mode": "usrpwd",
        "coordinator": "coord",
        "agents": {"agent3": "3", "agent4": "4-6"},
        "credentials_file": str(creds),
        "dictionary_file": str(dictionary),
    }
    sec.update(over)
    return sec


# ------------------------------------------------------------------ the mission


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/10.0.0.2:7447", "tcp/0.0.0.0:7447", "udp/192.168.1.4:7447", "tcp/[fe80::1]:7447"],
)
def test_an_endpoint_off_this_machine_without_security_is_refused_naming_the_field_and_the_fix(
    endpoint,
):
    err = refused(case3({"zenoh": {"listen": [endpoint]}}))
    assert err.field.startswith("bus.zenoh")
    assert endpoint in err.reason
    assert "bus.zenoh.security.mode" in err.reason and "usrpwd or tls" in err.reason


@pytest.mark.parametrize(
    "endpoint", ["tcp/127.0.0.1:7447", "tcp/127.3.4.5:1", "tcp/[::1]:7447", "tcp/localhost:7447"]
)
def test_loopback_endpoints_need_no_security(endpoint):
    assert is_loopback_endpoint(endpoint)
    m = parse_mission(case3({"zenoh": {"listen": [endpoint], "connect": [endpoint]}}))
    assert m.bus.zenoh.security.mode == "none"


def test_multicast_scouting_without_security_is_refused():
    err = refused(case3({"zenoh": {"listen": [], "multicast_scouting": True}}))
    assert "multicast_scouting" in err.reason and "bus.zenoh.security.mode" in err.reason


def test_an_endpoint_elsewhere_is_accepted_once_secured(tmp_path):
    m = parse_mission(
        case3({"zenoh": {"listen": ["tcp/10.0.0.2:7447"], "security": usrpwd(tmp_path)}})
    )
    assert m.bus.zenoh.security.mode == "usrpwd"
    assert m.bus.zenoh.security.agents == {"agent3": "3", "agent4": "4-6"}


def test_overriding_endpoints_from_the_command_line_is_held_to_the_same_rule():
    m = parse_mission(case3({"zenoh": {"listen": ["tcp/127.0.0.1:7447"]}}))
    with pytest.raises(ValueError, match=r"bus\.zenoh\.security\.mode"):
        m.with_endpoints(listen=[], connect=["tcp/10.1.2.3:7447"])


@pytest.mark.parametrize(
    ("over", "why"),
    [
        ({"coordinator": None}, "needs `coordinator`"),
        ({"credentials_file": None}, "exactly one of credentials_file and credentials_env"),
        ({"credentials_env": "GCS_BUS_IDENTITY"}, "exactly one of"),
        ({"agents": {"coord": "3"}}, "both coordinator and an agent"),
        ({"agents": {"a:b": "3"}}, "hold no ':'"),
        ({"agents": {"agent3": "5-3"}}, "runs backwards"),
    ],
)
def test_an_incomplete_security_section_is_refused(tmp_path, over, why):
    err = refused(case3({"zenoh": {"listen": [], "security": usrpwd(tmp_path, **over)}}))
    assert err.field.startswith("bus.zenoh.security")
    assert why in err.reason


@pytest.mark.parametrize(
    ("agents", "why"),
    [
        ({"agent3": "3", "agent4": "1"}, "agent 1 is not a follower"),
        ({"agent3": "3-4", "agent4": "4"}, "follower 4 is already agent3's"),
        ({"agent3": "9"}, "agent 9 is not a follower"),
    ],
)
def test_each_follower_is_commanded_by_at_most_one_listed_identity(tmp_path, agents, why):
    err = refused(case3({"zenoh": {"listen": [], "security": usrpwd(tmp_path, agents=agents)}}))
    assert err.field.startswith("bus.zenoh.security.agents.")
    assert why in err.reason


def test_tls_refuses_plain_tcp_endpoints(tmp_path):
    sec = {
        "mode": "tls",
        "coordinator": "coord",
        "root_ca": "ca.pem",
        "certificate": "c.pem",
        "private_key": "c.key",
    }
    err = refused(case3({"zenoh": {"listen": ["tcp/10.0.0.2:7447"], "security": sec}}))
    assert "not tls/" in err.reason


def test_shipped_missions_still_validate():
    from gcs_bearing.mission import load_mission

    for path in sorted((CASE3.parent).glob("*.yaml")):
        load_mission(path)


# ------------------------------------------------------------------ credentials


def sec_of(tmp_path: Path, **over) -> BusSecurity:
    return BusSecurity.model_validate(usrpwd(tmp_path, **over))


def test_a_missing_credential_file_is_named_and_nothing_opens(tmp_path):
    missing = tmp_path / "nope.cred"
    m = parse_mission(
        case3(
            {"zenoh": {"listen": [], "security": usrpwd(tmp_path, credentials_file=str(missing))}}
        )
    )
    with pytest.raises(BusError) as exc:
        open_session(m.bus, role="coordinator")
    assert f"bus.zenoh.security.credentials_file: no file {missing}" in str(exc.value)


def test_an_unreadable_credential_file_is_named(tmp_path):
    where = tmp_path / "creds.d"
    where.mkdir()  # a directory: unreadable as a file, whoever runs this
    sec = sec_of(tmp_path, credentials_file=str(where))
    with pytest.raises(BusSecurityError, match=r"credentials_file: cannot read .*creds\.d: "):
        load_credentials(sec)


@pytest.mark.parametrize("content", [f"coord {SECRET}\n", f":{SECRET}\n", "coord:\n", "a:b\nc:d\n"])
def test_a_malformed_credential_file_is_named_and_its_content_never_quoted(tmp_path, content):
    sec = sec_of(tmp_path)
    Path(sec.credentials_file or "").write_text(content)
    with pytest.raises(BusSecurityError) as exc:
        load_credentials(sec)
    assert "coord.cred" in str(exc.value)
    assert SECRET not in str(exc.value)


def test_a_credential_variable_unset_or_malformed_is_named_never_its_value(tmp_path):
    sec = sec_of(tmp_path, credentials_file=None, credentials_env="GCS_BUS_IDENTITY")
    with pytest.raises(BusSecurityError, match=r"credentials_env: \$GCS_BUS_IDENTITY is not set"):
        load_credentials(sec, env={})
    with pytest.raises(BusSecurityError) as exc:
        load_credentials(sec, env={"GCS_BUS_IDENTITY": f"coord{SECRET}"})
    assert "$GCS_BUS_IDENTITY" in str(exc.value) and SECRET not in str(exc.value)
    assert load_credentials(sec, env={"GCS_BUS_IDENTITY": f"coord:{SECRET}"}).user == "coord"


def test_a_dictionary_without_the_coordinator_or_with_a_bad_line_is_refused(tmp_path):
    sec = sec_of(tmp_path)
    dictionary = Path(sec.dictionary_file or "")
    dictionary.write_text("agent3:pw3\n")
    with pytest.raises(BusSecurityError, match="no line for the coordinator 'coord'"):
        security_config(sec, prefix="p", listens=True, followers=[3], role="coordinator")
    dictionary.write_text(f"coord:{SECRET}\nagent3 pw3\n")
    with pytest.raises(BusSecurityError, match="line 2 is not `user:password`") as exc:
        security_config(sec, prefix="p", listens=True, followers=[3], role="coordinator")
    assert SECRET not in str(exc.value) and "pw3" not in str(exc.value)


def test_a_process_is_only_what_its_identity_may_be(tmp_path):
    sec = sec_of(tmp_path)
    Path(sec.credentials_file or "").write_text("agent3:pw3\n")
    with pytest.raises(BusSecurityError, match="not the coordinator 'coord'"):
        security_config(sec, prefix="p", listens=True, followers=[3, 4], role="coordinator")
    with pytest.raises(BusSecurityError, match="may command followers 3, not 4"):
        security_config(
            sec, prefix="p", listens=False, followers=[3, 4], role="agent", agent_ids=[3, 4]
        )
    ok = security_config(
        sec, prefix="p", listens=False, followers=[3, 4], role="agent", agent_ids=[3]
    )
    assert ok.entries["transport/auth/usrpwd/user"] == "agent3"


def test_a_listening_process_needs_the_dictionary(tmp_path):
    sec = sec_of(tmp_path, dictionary_file=None)
    with pytest.raises(BusSecurityError, match="dictionary_file: a process that listens"):
        security_config(sec, prefix="p", listens=True, followers=[3], role="coordinator")


def test_a_missing_certificate_is_named(tmp_path):
    ca = tmp_path / "ca.pem"
    ca.write_text("-----BEGIN CERTIFICATE-----\n")
    sec = BusSecurity(
        mode="tls",
        coordinator="coord",
        root_ca=str(ca),
        certificate=str(tmp_path / "coord.pem"),
        private_key=str(tmp_path / "coord.key"),
    )
    with pytest.raises(BusSecurityError, match=r"certificate: no file .*coord\.pem"):
        security_config(sec, prefix="p", listens=True, followers=[3], role="coordinator")


# ------------------------------------------------------------------ never shown


def test_the_password_is_in_no_repr_no_config_shown_and_no_log(tmp_path, caplog):
    caplog.set_level(logging.DEBUG)
    sec = sec_of(tmp_path)
    creds = load_credentials(sec)
    assert creds.password == SECRET
    assert SECRET not in repr(creds) and SECRET not in str(creds)
    assert SECRET not in repr(sec)  # the mission holds file names only
    secured = security_config(sec, prefix="p", listens=True, followers=[3], role="coordinator")
    assert SECRET not in repr(secured)
    assert SECRET not in repr(secured.entries)
    assert secured.secrets == {"transport/auth/usrpwd/password": SECRET}
    m = parse_mission(case3({"zenoh": {"listen": [], "security": usrpwd(tmp_path)}}))
    shown = zenoh_config(m.bus, role="coordinator", followers=[3, 4, 5, 6])
    assert SECRET not in repr(shown) and SECRET not in str(shown)
    assert "coord" in shown.get_json("transport/auth/usrpwd/user")
    assert SECRET not in caplog.text


# ------------------------------------------------------------------ access rules


def test_under_usrpwd_an_agent_may_put_only_its_followers_commands_and_status(tmp_path):
    acl = access_control(sec_of(tmp_path), "p", [3, 4, 5, 6], ["coord", "agent3", "agent4", "r"])
    assert acl["default_permission"] == "allow"
    by_subject = {s["id"]: s for s in acl["subjects"]}
    denied = {
        tuple(by_subject[sid]["usernames"]): rule["key_exprs"]
        for policy in acl["policies"]
        for sid in policy["subjects"]
        for rule in acl["rules"]
        if rule["id"] in policy["rules"]
    }
    assert set(denied[("agent3",)]) == {
        "p/bearings/**",
        "p/vehicles/**",
        *(f"p/{k}/{i}" for i in (4, 5, 6) for k in ("cmd", "status")),
    }
    assert set(denied[("agent4",)]) == {"p/bearings/**", "p/vehicles/**", "p/cmd/3", "p/status/3"}
    assert denied[("r",)] == ["p/**"]
    assert ("coord",) not in denied  # the coordinator puts anything of the mission


def test_the_audit_sorts_links_by_identity(tmp_path):
    audit = audit_links(sec_of(tmp_path), ["agent3", "coord", "reader", None, "reader"])
    assert (audit.coordinator, audit.agents, audit.unlisted, audit.unnamed) == (
        1,
        {"agent3": 1},
        {"reader": 2},
        1,
    )
    assert "2 of unlisted 'reader' (may put nothing)" in str(audit)


def test_a_client_leaves_the_access_rules_to_its_router(tmp_path):
    sec = sec_of(tmp_path)
    peer = security_config(sec, prefix="p", listens=True, followers=[3], role="coordinator")
    client = security_config(
        sec, prefix="p", listens=True, followers=[3], role="coordinator", client=True
    )
    assert "access_control" in peer.entries
    assert "access_control" not in client.entries
    assert client.entries["transport/auth/usrpwd/user"] == "coord"
