"""A table of bad mission files (case name, builder, field named, word in the reason).

Every row is a distinct way a mission can be wrong; the unit tests check the library
error, the end-to-end tests the command line (exit 2, nothing sent).
"""

from __future__ import annotations

import copy
from pathlib import Path

import yaml

CASE3 = yaml.safe_load((Path(__file__).resolve().parents[2] / "configs" / "case3.yaml").read_text())


def mutate(fn):
    def build():
        data = copy.deepcopy(CASE3)
        fn(data)
        return yaml.safe_dump(data)

    return build


def raw(text):
    return lambda: text


def _set(path, value):
    def fn(d):
        node = d
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = value

    return mutate(fn)


# (case id, mission text builder, expected field path, a word the reason must contain)
def _del(path):
    def fn(d):
        node = d
        for p in path[:-1]:
            node = node[p]
        del node[path[-1]]

    return mutate(fn)


BAD = [
    ("malformed-yaml", raw("name: x\nagents: [\n  - {id: 1"), "", "malformed YAML"),
    ("not-a-mapping", raw("- 1\n- 2\n"), "", "mapping"),
    ("unknown-top-key", _set(("colour",), "red"), "colour", "unknown key"),
    ("unknown-nested-key", _set(("protocol", "gains"), 3), "protocol.gains", "unknown key"),
    ("missing-name", _del(("name",)), "name", "required"),
    ("dimension-4", _set(("dimension",), 4), "dimension", "2"),
    ("dimension-string", _set(("dimension",), "two"), "dimension", ""),
    (
        "target-wrong-length",
        mutate(lambda d: d["agents"][3].update(target=[1.0, 2.0, 3.0])),
        "agents.3.target",
        "expected 2 coordinates",
    ),
    (
        "target-nan",
        mutate(lambda d: d["agents"][2].update(target=[float("nan"), 1.0])),
        "agents.2.target.0",
        "finite",
    ),
    (
        "initial-inf",
        mutate(lambda d: d["agents"][2].update(initial=[float("inf"), 1.0])),
        "agents.2.initial.0",
        "finite",
    ),
    (
        "target-string",
        mutate(lambda d: d["agents"][2].update(target=["a", 1.0])),
        "agents.2.target.0",
        "number",
    ),
    ("duplicate-id", mutate(lambda d: d["agents"][3].update(id=3)), "agents.3.id", "duplicate"),
    (
        "edge-unknown-agent",
        mutate(lambda d: d["edges"].append([3, 42])),
        "edges.10",
        "unknown agent 42",
    ),
    ("self-loop", mutate(lambda d: d["edges"].append([4, 4])), "edges.10", "self-loop"),
    ("edge-twice", mutate(lambda d: d["edges"].append([1, 3])), "edges.10", "twice"),
    (
        "leader-after-follower",
        mutate(lambda d: d["agents"].insert(3, d["agents"].pop(1))),
        "agents.3.role",
        "leaders first",
    ),
    (
        "coincident-targets",
        mutate(lambda d: d["agents"][5].update(target=d["agents"][4]["target"])),
        "agents.5.target",
        "coincident",
    ),
    (
        "not-unique-formation",
        mutate(lambda d: d.update(edges=[[3, 1], [1, 4], [4, 5], [5, 6], [6, 2], [2, 3]])),
        "edges",
        "not pinned",
    ),
    (
        "expression-does-not-parse",
        _set(("protocol", "bound"), "1 + (t"),
        "protocol.bound",
        "does not parse",
    ),
    (
        "expression-unknown-name",
        _set(("simulation", "fault"), ["q*t", "0"]),
        "simulation.fault",
        "unknown name 'q'",
    ),
    (
        "expression-dunder-import",
        _set(("protocol", "bound"), "__import__('os').getcwd()"),
        "protocol.bound",
        "__import__",
    ),
    (
        "expression-attribute",
        _set(("simulation", "nonlinearity"), ["t.real", "0"]),
        "simulation.nonlinearity",
        "attribute",
    ),
    (
        "expression-wrong-components",
        _set(("simulation", "fault"), ["t"]),
        "simulation.fault",
        "expected 2 components",
    ),
    ("gain-zero", _set(("protocol", "gain"), 0), "protocol.gain", "greater than 0"),
    ("gain-negative", _set(("protocol", "gain"), -3.0), "protocol.gain", "greater than 0"),
    ("epsilon-zero", _set(("protocol", "epsilon"), 0.0), "protocol.epsilon", "greater than 0"),
    ("rate-zero", _set(("control", "rate_hz"), 0), "control.rate_hz", "greater than 0"),
    ("max-speed-nan", _set(("control", "max_speed"), float("nan")), "control.max_speed", "finite"),
    ("unknown-law", _set(("protocol", "law"), "magic"), "protocol.law", "continuous"),
    ("port-out-of-range", _set(("vehicles", "base_port"), 70000), "vehicles.base_port", "65535"),
    (
        "port-sum-out-of-range",
        _set(("vehicles", "base_port"), 65533),
        "vehicles.base_port",
        "out of range",
    ),
    (
        "sysid-zero",
        _set(("vehicles", "entries"), [{"id": 3, "sysid": 0}]),
        "vehicles.entries.0.sysid",
        "greater than or equal to 1",
    ),
    (
        "sysid-256",
        _set(("vehicles", "entries"), [{"id": 3, "sysid": 256}]),
        "vehicles.entries.0.sysid",
        "255",
    ),
    (
        "sysid-defaulted-from-id-300",
        mutate(
            lambda d: (
                d["agents"][5].update(id=300),
                d.update(edges=[[a if a != 6 else 300 for a in e] for e in d["edges"]]),
            )
        ),
        "agents.5.id",
        "1..255",
    ),
    (
        "bad-connection",
        _set(("vehicles", "entries"), [{"id": 3, "connection": "tcp://x:1"}]),
        "vehicles.entries.0.connection",
        "udpin://",
    ),
    (
        "shared-endpoint",
        _set(("vehicles", "entries"), [{"id": 3, "connection": "udpin://127.0.0.1:14544"}]),
        "vehicles",
        "share port 14544",
    ),
    ("wildcard-prefix", _set(("bus", "prefix"), "a/*/b"), "bus.prefix", "wildcards"),
    ("altitude-missing-2d", _del(("altitude",)), "altitude", "altitude"),
    (
        "follower-without-initial",
        mutate(lambda d: d["agents"][4].pop("initial")),
        "agents.4.initial",
        "initial",
    ),
    (
        "loss-above-one",
        _set(("simulation", "impairments"), {"loss": 1.5}),
        "simulation.impairments.loss",
        "1",
    ),
    (
        "initial-box-reversed",
        _set(("simulation", "initial_box"), [5.0, -5.0]),
        "simulation.initial_box",
        "low < high",
    ),
    (
        "ceiling-below-floor",
        _set(("safety",), {"floor": 20.0, "ceiling": 5.0}),
        "safety.ceiling",
        "above floor",
    ),
    (
        "fence-target-outside",
        _set(("safety",), {"max_distance": 15.0}),
        "agents.2.target",
        "outside the geofence",
    ),
    (
        "fence-initial-outside",
        mutate(
            lambda d: (
                d["agents"][3].update(initial=[3.0, 16.0]),
                d.update(safety={"max_distance": 16.0}),
            )
        ),
        "agents.3.initial",
        "outside the geofence",
    ),
    ("altitude-below-floor", _set(("safety",), {"floor": 12.0}), "altitude", "below safety.floor"),
    (
        "altitude-above-ceiling",
        _set(("safety",), {"ceiling": 8.0}),
        "altitude",
        "above safety.ceiling",
    ),
    (
        "min-separation-beyond-targets",
        _set(("safety",), {"min_separation": 6.5}),
        "safety.min_separation",
        "can never hold",
    ),
    (
        "fence-horizon-zero",
        _set(("safety",), {"fence_horizon": 0.0}),
        "safety.fence_horizon",
        "greater than 0",
    ),
    (
        "min-link-quality-above-one",
        _set(("control", "min_link_quality"), 1.5),
        "control.min_link_quality",
        "1",
    ),
]
