"""The mission file: loading, derived views, and one test per refusal."""

from __future__ import annotations

from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from simpleeval import SimpleEval
from support.expressions import simpleeval_value, simpleeval_vector

from gcs_bearing.mission import Expression, MissionError, VectorExpression, load_mission
from gcs_bearing.mission.expressions import AGENT_NAMES

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def write(tmp_path: Path, data: dict, name: str = "m.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def case3() -> dict:
    return yaml.safe_load((CONFIGS / "case3.yaml").read_text())


def test_case3_loads_with_its_geometry():
    m = load_mission(CONFIGS / "case3.yaml")
    g = m.geometry()
    assert (g.n, g.n_leaders, g.m, g.d) == (6, 2, 10, 2)
    # PX4 SITL's numbering: agent 3 is instance 2, heard on 14540 + 2, sysid 3.
    assert m.endpoint(3)[:3] == ("udpin", "127.0.0.1", 14542) and m.sysid(3) == 3
    assert m.sysid(3) == 3


def test_agent_expressions_evaluate_for_all_agents_at_once():
    m = load_mission(CONFIGS / "case3.yaml")
    g = m.geometry()
    phi = m.simulation.drift()(2.0, g.ids[2:], g.p0[2:])
    assert phi.shape == (4, 2)
    i, px = g.ids[2], g.p0[2, 0]
    assert phi[0, 0] == pytest.approx(2.0 * np.sin(i * px * np.pi / 8) / 9.0)


def test_unknown_key_names_its_path(tmp_path):
    data = case3()
    data["control"]["rate"] = 50
    with pytest.raises(MissionError) as exc:
        load_mission(write(tmp_path, data))
    assert exc.value.field == "control.rate"
    assert "unknown key" in str(exc.value)
    assert "m.yaml" in str(exc.value)


# --------------------------------------------------------------------------- one test per refusal


def refused(tmp_path: Path, data: dict) -> MissionError:
    with pytest.raises(MissionError) as exc:
        load_mission(write(tmp_path, data))
    assert str(exc.value).startswith(str(tmp_path / "m.yaml"))
    return exc.value


def test_unknown_key_inside_an_agent_names_the_agent_path(tmp_path):
    data = case3()
    data["agents"][2]["colour"] = "red"
    err = refused(tmp_path, data)
    assert (err.field, err.reason) == ("agents.2.colour", "unknown key")


def test_target_with_the_wrong_dimension_is_refused(tmp_path):
    data = case3()
    data["agents"][2]["target"] = [1.0, 2.0, 3.0]
    err = refused(tmp_path, data)
    assert err.field == "agents.2.target"
    assert "agent 3: expected 2 coordinates, got 3" in err.reason


def test_duplicate_agent_id_is_refused(tmp_path):
    data = case3()
    data["agents"][3]["id"] = 3
    err = refused(tmp_path, data)
    assert err.field == "agents.3.id"
    assert "duplicate agent id 3" in err.reason


def test_edge_to_an_unknown_agent_is_refused(tmp_path):
    data = case3()
    data["edges"].append([3, 9])
    err = refused(tmp_path, data)
    assert err.field == "edges.10"
    assert "unknown agent 9" in err.reason


def test_self_loop_is_refused(tmp_path):
    data = case3()
    data["edges"].append([4, 4])
    err = refused(tmp_path, data)
    assert err.field == "edges.10"
    assert "self-loop" in err.reason


def test_leader_listed_after_a_follower_is_refused(tmp_path):
    data = case3()
    data["agents"].insert(3, data["agents"].pop(1))  # leader 2 after follower 3
    err = refused(tmp_path, data)
    assert err.field == "agents.3.role"
    assert "leader 2 is listed after follower 3" in err.reason


def test_coincident_targets_are_refused(tmp_path):
    data = case3()
    data["agents"][4]["target"] = list(data["agents"][3]["target"])
    err = refused(tmp_path, data)
    assert err.field == "agents.4.target"
    assert "agents 4 and 5 have coincident targets" in err.reason


def test_non_unique_target_formation_names_the_unpinned_followers(tmp_path):
    data = case3()
    # Follower 3 keeps a single bearing (to leader 1): it can slide along it.
    data["edges"] = [e for e in data["edges"] if 3 not in e] + [[3, 1]]
    err = refused(tmp_path, data)
    assert err.field == "edges"
    assert "not unique" in err.reason and "B_ff singular" in err.reason
    assert "follower(s) 3 are not pinned" in err.reason


def test_expression_that_does_not_parse_is_refused(tmp_path):
    data = case3()
    data["protocol"]["bound"] = "1 + (t"
    err = refused(tmp_path, data)
    assert err.field == "protocol.bound"
    assert "does not parse" in err.reason


def test_expression_with_an_unknown_name_is_refused(tmp_path):
    data = case3()
    data["simulation"]["nonlinearity"] = ["sin(q)", "t"]
    err = refused(tmp_path, data)
    assert err.field == "simulation.nonlinearity"
    assert "component 0: unknown name 'q'" in err.reason


@pytest.mark.parametrize("gain", [0, -1.5])
def test_non_positive_gain_is_refused(tmp_path, gain):
    data = case3()
    data["protocol"]["gain"] = gain
    err = refused(tmp_path, data)
    assert err.field == "protocol.gain"
    assert "greater than 0" in err.reason


def test_non_positive_control_rate_is_refused(tmp_path):
    data = case3()
    data["control"]["rate_hz"] = 0
    err = refused(tmp_path, data)
    assert err.field == "control.rate_hz"
    assert "greater than 0" in err.reason


def test_malformed_yaml_is_refused_with_its_line(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("name: x\nagents: [\n  {id: 1, role: leader\n")
    with pytest.raises(MissionError) as exc:
        load_mission(path)
    assert exc.value.field == ""
    assert "malformed YAML" in exc.value.reason and "line" in exc.value.reason


def test_nan_in_a_target_is_refused(tmp_path):
    data = case3()
    data["agents"][2]["target"] = [float("nan"), 6.0]
    err = refused(tmp_path, data)
    assert err.field == "agents.2.target.0"
    assert "finite" in err.reason


def test_agent_id_above_255_without_explicit_sysid_is_refused(tmp_path):
    data = case3()
    data["agents"][5]["id"] = 300
    data["edges"] = [[300 if a == 6 else a for a in e] for e in data["edges"]]
    data["vehicles"]["base_port"] = 10000
    err = refused(tmp_path, data)
    assert err.field == "agents.5.id"
    assert "sysid" in err.reason and "1..255" in err.reason
    # ...and accepted once the vehicle entry gives a sysid.
    data["vehicles"]["entries"] = [{"id": 300, "sysid": 6}]
    assert load_mission(write(tmp_path, data)).sysid(300) == 6


def test_cli_check_exits_2_with_the_refusal_on_stderr(tmp_path):
    from typer.testing import CliRunner

    from gcs_bearing.cli import app

    data = case3()
    data["edges"].append([4, 4])
    path = write(tmp_path, data, "bad.yaml")
    result = CliRunner().invoke(app, ["check", str(path)])
    assert result.exit_code == 2
    assert f"{path}: edges.10: edge [4, 4] is a self-loop" in result.stderr
    assert result.stdout == ""


def _config_vectors():
    out = []
    for path in sorted(CONFIGS.glob("*.yaml")):
        sim = load_mission(path).simulation
        for name, vec in (("drift", sim.drift()), ("fault", sim.actuator_fault())):
            if vec is not None:
                out.append(pytest.param(vec, id=f"{path.stem}-{name}"))
    return out


@pytest.mark.parametrize("vec", _config_vectors())
def test_the_missions_expressions_agree_with_the_reference_evaluator(vec):
    rng = np.random.default_rng(3)
    ids = np.array([3.0, 4.0, 7.0])
    for t in (0.0, 0.37, 12.5):
        p = rng.uniform(-5, 5, size=(2, 3, vec.dimension))  # a batch of two runs
        np.testing.assert_allclose(
            vec(t, ids, p), simpleeval_vector(vec, t, ids, p), rtol=1e-13, atol=1e-13
        )
        np.testing.assert_array_equal(vec(t, ids, p), simpleeval_vector(vec, t, ids, p))


def test_expressions_cover_every_operator_and_function():
    texts = [
        "-px + 2*py - pz/3 % 2",
        "sqrt(abs(px*py)) + max(px, 1) - min(py, 0)",
        "atan2(py, px) + exp(-t**2)",
        "sin(i)*cos(t) + tan(0.1) + asin(0.5) + acos(0.5) + atan(px)"
        " + sinh(0.1) + cosh(0.2) + tanh(py)",
        "log(1 + abs(px)) + sign(py) + e + pi + (+t)",
    ]
    vec = VectorExpression(tuple(Expression.parse(c, AGENT_NAMES) for c in texts))
    ids = np.arange(4.0)
    for d in (3, 2):  # in 2D, pz is zero
        p = np.random.default_rng(0).uniform(-3, 3, size=(4, d))
        reference = simpleeval_vector(vec, 1.7, ids, p)
        np.testing.assert_allclose(vec(1.7, ids, p), reference, rtol=1e-13, atol=1e-13)
        np.testing.assert_array_equal(vec(1.7, ids, p), reference)


def test_a_vector_expression_broadcasts_times_against_runs_and_knows_what_it_reads():
    drift = VectorExpression(tuple(Expression.parse(c, AGENT_NAMES) for c in ["t*px", "i + 0*t"]))
    fault = VectorExpression(tuple(Expression.parse(c, AGENT_NAMES) for c in ["cos(t)", "sin(t)"]))
    assert drift.uses_position and not fault.uses_position
    assert drift.dimension == 2
    ids = np.array([3.0, 4.0])
    p = np.arange(12.0).reshape(3, 2, 2)  # three runs of two agents
    times = np.array([0.0, 1.0, 2.0])[:, None]
    out = drift(times, ids, p)
    assert out.shape == (3, 2, 2)
    np.testing.assert_array_equal(out[..., 0], times * p[..., 0])
    np.testing.assert_array_equal(out[..., 1], np.broadcast_to(ids, (3, 2)))
    np.testing.assert_array_equal(out, simpleeval_vector(drift, times, ids, p))
    np.testing.assert_array_equal(fault(0.5, ids, p)[..., 0], np.full((3, 2), np.cos(0.5)))


def test_a_bound_at_one_time_is_a_number_and_over_times_an_array():
    bound = Expression.parse("1 + t/(t+1)")
    assert bound(1.0).shape == () and float(bound(1.0)) == 1.5
    assert float(bound(1)) == 1.5  # an integer time computes in floating point too
    times = np.linspace(0, 9, 4)
    np.testing.assert_array_equal(bound(times), simpleeval_value(bound, times))
    constant = Expression.parse(2)
    assert constant.text == "2.0" and constant.variables == frozenset()
    np.testing.assert_array_equal(constant(times), np.full(4, 2.0))


# ----------------------------------------------------------------- the evaluator against simpleeval

_LEAVES = st.one_of(
    st.sampled_from(["t", "i", "px", "py", "pz", "pi", "e"]),
    st.integers(0, 12).map(str),
    st.floats(-20, 20, allow_nan=False).map(repr),
)
_UNARY = [
    "sin",
    "cos",
    "tan",
    "asin",
    "acos",
    "atan",
    "sinh",
    "cosh",
    "tanh",
    "exp",
    "log",
    "sqrt",
    "abs",
    "sign",
]


def _expressions() -> st.SearchStrategy[str]:
    return st.recursive(
        _LEAVES,
        lambda inner: st.one_of(
            st.tuples(inner, st.sampled_from(["+", "-", "*", "/", "**", "%"]), inner).map(
                lambda x: f"({x[0]} {x[1]} {x[2]})"
            ),
            st.tuples(st.sampled_from(["-", "+"]), inner).map(lambda x: f"{x[0]}{x[1]}"),
            st.tuples(st.sampled_from(_UNARY), inner).map(lambda x: f"{x[0]}({x[1]})"),
            st.tuples(st.sampled_from(["atan2", "min", "max"]), inner, inner).map(
                lambda x: f"{x[0]}({x[1]}, {x[2]})"
            ),
        ),
        max_leaves=8,
    )


@settings(max_examples=200, deadline=None)
@given(text=_expressions(), t=st.floats(0, 100))
def test_an_expression_computes_exactly_what_simpleeval_does(text, t):
    try:
        expr = Expression.parse(text, AGENT_NAMES)
    except ValueError:
        return  # refused (e.g. it cannot be evaluated): nothing is built then either
    agents = {
        "i": np.array([1.0, 2.0, 7.0]),
        "px": np.array([0.5, -3.0, 40.0]),
        "py": np.array([1.0, 0.0, -1.0]),
        "pz": np.array([10.0, 10.0, 0.0]),
    }
    with mock.patch.object(
        SimpleEval, "_eval", side_effect=AssertionError("simpleeval walked the tree")
    ):
        value = expr(t, **agents)  # the closures alone: simpleeval only validated it
    walked = simpleeval_value(expr, t, **agents)
    np.testing.assert_array_equal(value, walked)  # NaN where NaN, equal elsewhere...
    np.testing.assert_array_equal(
        np.ascontiguousarray(value).view(np.uint64), np.ascontiguousarray(walked).view(np.uint64)
    )  # ...bit for bit


def test_calls_with_keywords_or_unpacking_and_attributes_are_refused():
    with pytest.raises(ValueError, match="keyword arguments are not allowed"):
        Expression.parse("sin(px, out=px)", AGENT_NAMES)
    with pytest.raises(ValueError, match="keyword arguments are not allowed"):
        Expression.parse("sin(t, out=t)")
    with pytest.raises(ValueError, match=r"cannot be evaluated: .*Starred"):
        Expression.parse("sin(*t)")
    with pytest.raises(ValueError, match=r"attribute access 't\.real' is not allowed"):
        Expression.parse("t.real")
    assert float(Expression.parse("1 + t/(t+1)")(1.0)) == 1.5


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("sin", "function 'sin' is not called"),  # a function is not a value
        ("sin + 1", "function 'sin' is not called"),
        (
            "f'{t}'",
            "cannot be evaluated: Sorry, JoinedStr is not available",
        ),  # no strings, even formatted
        ("atan2(t)", "cannot be evaluated: arctan2() takes from 2 to 3 positional arguments"),
        (
            "atan2(t) * q",
            "unknown name 'q'",
        ),  # a refusal naming the culprit wins over "cannot be evaluated"
        ("-" * 900 + "t", "cannot be evaluated: maximum recursion depth"),
    ],
)
def test_what_simpleeval_refuses_is_refused_with_a_reason(text, reason):
    with pytest.raises(ValueError) as exc:
        Expression.parse(text)
    assert reason in str(exc.value)


# ------------------------------------------------------------------------- the mission's own limits


def test_the_closest_pair_of_targets_is_named_first_in_row_order_when_pairs_tie():
    from gcs_bearing.mission import Safety
    from gcs_bearing.mission.checks import safety_problem

    targets = np.array(
        [[0.0, 0.0], [5.0, 0.0], [5.0, 1.0], [0.0, 1.0]]
    )  # (1, 4) and (2, 3) tie at 1 m
    problem = safety_problem(
        Safety(min_separation=2.0),
        dimension=2,
        altitude=10.0,
        ids=[1, 2, 3, 4],
        targets=targets,
        initials=targets,
        initial_rows=[2, 3],
    )
    assert problem == (
        "safety.min_separation",
        "min_separation 2 m can never hold: the target formation puts agents 1 and 4 1 m apart",
    )
    assert (
        safety_problem(
            Safety(min_separation=0.9),
            dimension=2,
            altitude=10.0,
            ids=[1, 2, 3, 4],
            targets=targets,
            initials=targets,
            initial_rows=[2, 3],
        )
        is None
    )


def test_the_geofence_is_worded_alike_for_the_mission_and_the_fleet():
    from gcs_bearing.fleet.safety import Fence
    from gcs_bearing.mission import Safety, fence_text

    assert (
        fence_text(Safety(floor=2.0, max_distance=10.0))
        == "floor 2 m, max_distance 10 m from the origin"
    )
    assert fence_text(Fence(2.0, 20.0, 10.0)) == fence_text(
        Safety(floor=2.0, ceiling=20.0, max_distance=10.0)
    )


def test_the_mission_imports_nothing_from_the_fleet():
    import subprocess
    import sys

    code = (
        "import sys, gcs_bearing.mission; "
        "print(sorted(m for m in sys.modules if m.startswith(("
        "'gcs_bearing.fleet', 'gcs_bearing.bus', 'gcs_bearing.mavlink', 'vehicle_sim'))))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=CONFIGS.parent
    )  # this checkout's package first
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "text",
    [
        "atan2(t, -0)",
        "1/-0 + t",
        "atan2(-0, t - 1)",
        "-0.0 * 0 + t",
        "min(-0, t) - t",
        "2**70 + t",
        "abs(-3)**-1 * t",
        "sign(-0) / 0 + t",
        "10000000000000000000000 * t",
        "-(9223372036854775808) + t",
    ],
)
def test_constants_keep_simpleevals_values_to_the_bit(text):
    # A constant sub-formula is folded as simpleeval computes it: -0 is the integer 0 (so
    # atan2(t, -0) is 0 at t = 0, not pi) and only the operators take it as a float.
    expr = Expression.parse(text, AGENT_NAMES)
    for t in (0.0, 0.5, 2.0):
        value, walked = expr(t), simpleeval_value(expr, t)
        np.testing.assert_array_equal(value, walked)
        np.testing.assert_array_equal(np.signbit(value), np.signbit(walked))
