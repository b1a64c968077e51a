"""Scenario files: typed loading, unknown keys and bad values rejected by name (no SUMO)."""

from __future__ import annotations

from pathlib import Path

import pytest

from acc_ctrl.errors import ConfigError
from scenarios.config.schema import (
    Scenario,
    apply_overrides,
    bundled_scenario_path,
    load_scenario,
    scenario_from_dict,
)

BUNDLED = sorted(p.stem for p in (Path(__file__).parents[2] / "scenarios").glob("*.toml"))


@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_scenario_loads(name: str) -> None:
    sc = load_scenario(bundled_scenario_path(name))
    assert isinstance(sc, Scenario)
    assert sc.name == name


def test_defaults_are_the_highway_scenario_values() -> None:
    sc = load_scenario(bundled_scenario_path("highway"))
    assert sc.ego.controller == "smc"
    assert sc.lead.profile.kind == "paper"
    assert sc.simulation.step_length_s == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("data", "field", "value"),
    [
        ({"ego": {"time_gap": 1.0}}, "ego.time_gap", "1.0"),
        ({"bogus": 1}, "bogus", "1"),
        ({"ego": {"time_gap_s": 0.0}}, "ego.time_gap_s", "0.0"),
        ({"ego": {"time_gap_s": -1.0}}, "ego.time_gap_s", "-1.0"),
        ({"ego": {"time_gap_s": "fast"}}, "ego.time_gap_s", "'fast'"),
        ({"ego": {"count": 2.5}}, "ego.count", "2.5"),
        ({"ego": {"controller": "lqr"}}, "ego.controller", "'lqr'"),
        ({"ego": {"vehicle": {"mass_kg": -1500.0}}}, "ego.vehicle.mass_kg", "-1500.0"),
        ({"ego": {"vehicle": {"actuator_lag_s": 0.0}}}, "ego.vehicle.actuator_lag_s", "0.0"),
        ({"ego": {"vehicle": {"wings": 2.0}}}, "ego.vehicle.wings", "2.0"),
        ({"simulation": {"plant_substep_s": 0.03}}, "simulation.plant_substep_s", "0.03"),
        ({"simulation": {"duration_s": float("nan")}}, "simulation.duration_s", "nan"),
        ({"lead": {"profile": {"kind": "sine", "amplitude_mps": 30.0}}},
         "lead.profile.amplitude_mps", "30.0"),
        ({"road": {"lanes": 0}}, "road.lanes", "0"),
        ({"ego": {"cooperative": 1}}, "ego.cooperative", "1"),
        ({"ego": "many"}, "ego", "'many'"),
    ],
)
def test_bad_values_are_rejected_naming_field_and_value(data: dict, field: str, value: str) -> None:
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(data)
    msg = str(exc.value)
    assert msg.startswith(f"{field}: {value}: "), msg
    assert "\n" not in msg


def test_overrides_are_checked_like_files() -> None:
    sc = load_scenario(bundled_scenario_path("highway"))
    sc2 = apply_overrides(sc, {"ego.time_gap_s": 0.9, "ego.count": 4})
    assert sc2.ego.time_gap_s == 0.9 and sc2.ego.count == 4
    assert sc.ego.time_gap_s == 1.5  # frozen: the original is unchanged
    with pytest.raises(ConfigError, match=r"^ego\.nope: 1: unknown field"):
        apply_overrides(sc, {"ego.nope": 1})
    with pytest.raises(ConfigError, match=r"^ego\.time_gap_s: -0\.5: must be"):
        apply_overrides(sc, {"ego.time_gap_s": -0.5})


def test_round_trip_through_dict_is_identity() -> None:
    sc = apply_overrides(
        load_scenario(bundled_scenario_path("cut_in")), {"ego.vehicle.mass_kg": 1600.0}
    )
    again = scenario_from_dict(sc.to_dict(), base_dir=sc.base_dir)
    assert again == sc


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[ego\ncount = 3\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_scenario(bad)
