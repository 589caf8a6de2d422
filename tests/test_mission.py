"""The mission file: loading, derived views, and one test per refusal."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs_bearing.mission import MissionError, load_mission

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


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
    assert m.endpoint(3) == ("udpin", "127.0.0.1", 14543)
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
