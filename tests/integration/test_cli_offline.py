"""The offline commands, `gcs-bearing check` and `gcs-bearing simulate`, as a user runs them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from gcs_bearing.cli import app

ROOT = Path(__file__).resolve().parents[2]
CASE3 = ROOT / "configs" / "case3.yaml"


def run(*args: str):
    return CliRunner().invoke(app, [str(a) for a in args])


def variant(tmp_path: Path, edit, name: str = "m.yaml") -> Path:
    data = yaml.safe_load(CASE3.read_text())
    edit(data)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def check_json(path: Path, *extra: str) -> dict:
    result = run("check", path, "--json", *extra)
    assert result.exit_code == 0, result.stderr
    return json.loads(result.stdout)


# --------------------------------------------------------------------------- check


def test_check_json_reports_case3_conditions():
    data = check_json(CASE3)
    assert {"n", "n_followers", "m", "lambda_min", "kappa", "c", "s0", "bounds", "warnings"} <= set(
        data
    )
    assert (data["n"], data["n_followers"], data["m"]) == (6, 4, 10)
    assert data["lambda_min"] == pytest.approx(0.1972, abs=1e-4)
    assert data["kappa"] == pytest.approx(6.0)
    assert data["c"] == pytest.approx(1.2)
    gamma = data["bounds"]["gamma_40"]
    assert gamma["required"] == pytest.approx(9.007, abs=1e-3)
    assert gamma["gain"] == 10.0 and gamma["applies"] and gamma["holds"]
    assert data["bounds"]["collision_free_39"]["holds"]
    # Ω's radius is about 142 m for case 3 at ε = 1e-3: true, and far too loose to use.
    assert data["bounds"]["theorem_4"]["omega_radius"] > 100


@pytest.mark.parametrize(
    "case, n, m, lam",
    [
        ("case1", 10, 18, 0.0563),
        ("case2", 10, 18, 0.0563),
        ("case3", 6, 10, 0.1972),
        ("case3-sweep", 6, 10, 0.1972),
        ("case4", 6, 10, 0.1972),
    ],
)
def test_every_shipped_config_passes_check(case, n, m, lam):
    data = check_json(ROOT / "configs" / f"{case}.yaml")
    assert (data["n"], data["m"]) == (n, m)
    assert data["lambda_min"] == pytest.approx(lam, abs=1e-4)
    assert data["refusals"] == [] and data["bound"]["min"] >= 0


def test_check_prints_every_quantity_for_a_person():
    result = run("check", CASE3)
    assert result.exit_code == 0
    out = result.stdout
    for text in (
        "N = 6, N_f = 4, M = 10",
        "lambda_min(B_ff) = 0.1972",
        "kappa = 6 m",
        "c = 1.2 m",
        "S_0 = 5.477 m",
        "(23) k_f >",
        "(40) Gamma >= 2 sqrt(N_f/lambda_min) = 9.007: holds for 10",
        "(39) ||xi(0)|| <= (kappa - c)/sqrt(N_f) = 2.4: holds",
        "psi(epsilon) =",
        "radius of Omega =",
        "sampled loop at 50 Hz",
        "TOO STIFF",
    ):
        assert text in out, text
    assert "too thin" in result.stderr  # the warning goes to stderr


def test_check_gain_below_40_is_a_warning_not_a_refusal():
    result = run("check", CASE3, "--json", "--gain", "5")
    assert result.exit_code == 0
    data = json.loads(result.stdout)
    assert not data["bounds"]["gamma_40"]["holds"]
    assert any("(40)" in w for w in data["warnings"])


def test_check_warns_that_the_papers_epsilon_is_too_thin_for_50_hz():
    data = check_json(CASE3)  # epsilon 1e-3 at 50 Hz
    assert data["sampled_loop"]["rate_hz"] == 50 and not data["sampled_loop"]["ok"]
    assert any(w.startswith("protocol.epsilon") and "too thin" in w for w in data["warnings"])


def test_check_rule_accepts_epsilon_0_1_at_50_hz_but_the_prediction_needs_a_lead(tmp_path):
    path = variant(
        tmp_path,
        lambda d: (d["protocol"].update(epsilon=0.1), d["control"].update(tuning="off")),
    )
    # The linear rule accepts the layer...
    data = check_json(path, "--force")
    assert data["sampled_loop"]["ok"]
    assert not any("protocol.epsilon" in w for w in data["warnings"])
    # ...but the rule's model lacks the saturation and the lead, and with the tuning off
    # nothing leads the loop: a note, and the flown prediction refuses it, even for a fast
    # vehicle (vehicle-sim's model (3) limit-cycles there at full speed).
    assert any("control.lead" in n for n in data["notes"])
    refused = run("check", path, "--lag", "0.1")
    assert refused.exit_code == 2
    assert "limit-cycles at max_speed" in refused.stderr
    assert "set control.tuning: auto" in refused.stderr
    auto = variant(tmp_path, lambda d: d["protocol"].update(epsilon=0.1), "auto.yaml")
    assert check_json(auto)["notes"] == []  # tuning auto chooses a lead
    with_lead = variant(
        tmp_path,
        lambda d: (d["protocol"].update(epsilon=0.1), d["control"].update(lead=0.1)),
        "lead.yaml",
    )
    assert check_json(with_lead)["notes"] == []


def test_check_start_breaking_39_exits_2_unless_forced(tmp_path):
    path = variant(tmp_path, lambda d: d["agents"][2].update(initial=[10.0, 6.0]))
    result = run("check", path)
    assert result.exit_code == 2
    assert f"{path}: agents.2.initial:" in result.stderr and "(39)" in result.stderr
    assert "follower 3 starts farthest off target" in result.stderr
    assert result.stdout == ""
    forced = run("check", path, "--force", "--json")
    assert forced.exit_code == 0
    data = json.loads(forced.stdout)
    assert not data["bounds"]["collision_free_39"]["holds"]
    assert any("(39)" in w for w in data["warnings"])


def test_check_39_does_not_apply_to_law_9(tmp_path):
    path = variant(tmp_path, lambda d: d["agents"][2].update(initial=[10.0, 6.0]))
    assert run("check", path, "--law", "fault_tolerant").exit_code == 0


def test_check_refuses_the_papers_negative_bound_for_67(tmp_path):
    path = variant(
        tmp_path, lambda d: d["protocol"].update(bound="1 + sin(t/10)")
    )  # sin(t/10) < -1? no
    assert run("check", path).exit_code == 0  # 1 + sin(t/10) >= 0: fine
    path = variant(tmp_path, lambda d: d["protocol"].update(bound="sin(t/10)"), "neg.yaml")
    result = run("check", path, "--until", "60")
    assert result.exit_code == 2
    assert "protocol.bound" in result.stderr and "negative" in result.stderr
    # The run must reach t > 10 pi for the bound to go negative.
    assert run("check", path, "--until", "30").exit_code == 0


def test_check_says_loudly_that_literal_9_is_ill_posed():
    result = run("check", CASE3, "--law", "fault_tolerant_literal", "--json")
    assert result.exit_code == 0
    assert "ILL-POSED" in result.stderr
    assert any("ILL-POSED" in w for w in json.loads(result.stdout)["warnings"])


def test_check_unknown_law_exits_2():
    result = run("check", CASE3, "--law", "pid")
    assert result.exit_code == 2 and "unknown law 'pid'" in result.stderr


# --------------------------------------------------------------------------- simulate


def test_simulate_plot_writes_the_paper_figures(tmp_path):
    result = run("simulate", CASE3, "--until", "2", "--plot", tmp_path / "figs")
    assert result.exit_code == 0, result.stderr
    names = {"trajectories.png", "errors.png", "inputs.png", "snapshots.png"}
    assert names <= {p.name for p in (tmp_path / "figs").iterdir()}
    for name in names:
        data = (tmp_path / "figs" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert f"figures in {tmp_path / 'figs'}" in result.stdout


def test_simulate_runs_report_each_run_and_the_statistics(tmp_path):
    result = run(
        "simulate",
        ROOT / "configs" / "case4.yaml",
        "--until",
        "2",
        "--runs",
        "3",
        "--seed",
        "1",
        "--json",
        "--compare",
        "baseline",
        "--plot",
        tmp_path,
    )
    assert result.exit_code == 0, result.stderr
    data = json.loads(result.stdout)
    assert len(data["runs"]) == 3
    errors = [r["formation_error"] for r in data["runs"]]
    assert data["formation_error_mean"] == pytest.approx(sum(errors) / 3)
    assert data["formation_error_max"] == pytest.approx(max(errors))
    assert data["compare"]["law"] == "baseline" and len(data["compare"]["runs"]) == 3
    assert data["compare"]["gain"] == 1.0  # (51) without its compensation term: u = sum zeta
    # Fig. 11: the baseline stalls where the proposed law converges.
    assert data["compare"]["formation_error_mean"] > 10 * data["formation_error_mean"]
    assert (tmp_path / "montecarlo.png").stat().st_size > 5000


def test_simulate_same_seed_same_runs_other_seed_other_runs():
    fixed = ("--until", "0.3", "--method", "euler", "--dt", "1e-3", "--runs", "2", "--json")
    a = json.loads(run("simulate", CASE3, *fixed, "--seed", "7").stdout)
    b = json.loads(run("simulate", CASE3, *fixed, "--seed", "7").stdout)
    c = json.loads(run("simulate", CASE3, *fixed, "--seed", "8").stdout)
    assert a["runs"] == b["runs"]
    assert a["runs"] != c["runs"]


def test_simulate_gain_override_changes_the_outcome():
    weak = json.loads(run("simulate", CASE3, "--until", "2", "--gain", "0.01", "--json").stdout)
    assert weak["formation_error"] > 0.5  # Fig. 10(c): Γ = 0.01 cannot beat the drift


def test_simulate_bad_method_exits_2():
    result = run("simulate", CASE3, "--method", "rk4")
    assert result.exit_code == 2 and "--method" in result.stderr


def test_simulate_literal_law_warns_on_stderr_only_with_json():
    result = run(
        "simulate",
        CASE3,
        "--until",
        "0.05",
        "--method",
        "euler",
        "--dt",
        "1e-3",
        "--law",
        "fault_tolerant_literal",
        "--json",
    )
    assert "ILL-POSED" in result.stderr
    assert "ILL-POSED" not in result.stdout.split('"warnings"')[0]
    json.loads(result.stdout)


def test_simulate_several_delays_fly_one_run_each_from_the_same_start(tmp_path):
    case2 = ROOT / "configs" / "case2.yaml"
    result = run(
        "simulate",
        case2,
        "--until",
        "0.4",
        "--delay",
        "0.1",
        "--delay",
        "0.3",
        "--json",
        "--plot",
        tmp_path,
    )
    assert result.exit_code == 0, result.stderr
    data = json.loads(result.stdout)
    assert [r["delay"] for r in data["runs"]] == [0.1, 0.3]
    assert data["delay"] == [0.1, 0.3]
    assert (tmp_path / "errors_by_delay.png").stat().st_size > 5000  # Fig. 6
    refused = run("simulate", case2, "--runs", "2", "--delay", "0.1", "--delay", "0.3")
    assert refused.exit_code == 2 and "--runs and several --delay" in refused.stderr
