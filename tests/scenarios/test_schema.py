"""Scenario files: typed loading, unknown keys and bad values rejected by name (no SUMO)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from acc_ctrl.errors import ConfigError
from scenarios.config.schema import (
    PROFILE_FIELDS,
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
    from scenarios.config.resolve import resolved as resolve_all

    again = scenario_from_dict(sc.to_dict(), base_dir=sc.base_dir)
    assert again == sc
    resolved = scenario_from_dict(resolve_all(sc).to_dict(), base_dir=sc.base_dir)
    assert resolved == resolve_all(sc) == resolve_all(resolved)  # idempotent


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[ego\ncount = 3\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_scenario(bad)


# ------------------------------------------------------------------ resolved values
AUTO = ("lead.start_pos_m", "lead.initial_speed_mps", "ego.initial_gap_m")


def _get(d: dict, dotted: str):
    for k in dotted.split("."):
        d = d[k]
    return d


def _leaves(d: dict, prefix: str = ""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _leaves(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


@pytest.mark.parametrize("name", BUNDLED)
def test_written_form_holds_the_values_used_and_no_sentinel(name: str) -> None:
    """`resolved(sc).to_dict()` (what a run writes to scenario.toml) has the resolved
    values, no -1.0."""
    from scenarios.config import resolve

    sc = load_scenario(bundled_scenario_path(name))
    d = resolve.resolved(sc).to_dict()
    assert _get(d, "lead.start_pos_m") == resolve.lead_start_pos_m(sc)
    assert _get(d, "lead.initial_speed_mps") == resolve.initial_lead_speed_mps(sc)
    assert _get(d, "ego.initial_gap_m") == resolve.initial_gap_m(sc)
    assert not [(k, v) for k, v in _leaves(d) if v is None or (
        isinstance(v, float) and v < 0 and k != "ego.vehicle.headwind_mps")]
    assert "grade_smoothing_m" not in d["road"]  # left out: each car's own length
    again = scenario_from_dict(d, base_dir=sc.base_dir)
    for f in AUTO:  # a reloaded resolved scenario resolves to the same values
        assert _get(resolve.resolved(again).to_dict(), f) == _get(d, f)
    assert (resolve.grade_smoothing_m(again), resolve.delay_bounds_s(again)) == (
        resolve.grade_smoothing_m(sc), resolve.delay_bounds_s(sc))


def test_overrides_move_automatic_values() -> None:
    """Overrides apply to the scenario as given: an automatic gap follows the time gap."""
    from scenarios.config import resolve

    sc = load_scenario(bundled_scenario_path("highway"))
    assert sc.ego.initial_gap_m is None and sc.lead.start_pos_m is None
    v0 = resolve.initial_lead_speed_mps(sc)
    for h in (1.0, 2.0):
        sc_h = apply_overrides(sc, {"ego.time_gap_s": h})
        assert resolve.resolved(sc_h).ego.initial_gap_m == pytest.approx(5.0 + h * v0)
    fixed = apply_overrides(sc, {"ego.initial_gap_m": 12.0, "ego.count": 40})
    assert resolve.initial_gap_m(fixed) == 12.0
    assert resolve.lead_start_pos_m(fixed) == pytest.approx(40 * (12.0 + 4.54) + 100.0)


def test_old_sentinels_are_refused_with_a_hint() -> None:
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict({"lead": {"start_pos_m": -1.0}, "ego": {"initial_gap_m": -1.0}})
    hint = "must be >= 0 (leave it out for the automatic value)"
    assert str(exc.value).splitlines() == [f"lead.start_pos_m: -1.0: {hint}",
                                           f"ego.initial_gap_m: -1.0: {hint}"]


def test_delay_bounds_both_or_neither() -> None:
    from scenarios.config.resolve import delay_bounds_s

    with pytest.raises(ConfigError, match=r"^ego\.heterogeneity\.delay_min_s: 0\.1: give both"):
        scenario_from_dict({"ego": {"heterogeneity": {"delay_min_s": 0.1}}})
    with pytest.raises(ConfigError, match=r"delay_max_s: 0\.1: must be >= delay_min_s"):
        scenario_from_dict({"ego": {"heterogeneity": {"delay_min_s": 0.2, "delay_max_s": 0.1}}})
    sc = scenario_from_dict({"ego": {"heterogeneity": {"delay_min_s": 0.1, "delay_max_s": 0.3}}})
    assert delay_bounds_s(sc) == (0.1, 0.3)
    assert delay_bounds_s(scenario_from_dict({})) is None


# ------------------------------------------------------------------ every error at once
def test_every_error_at_once_one_line_each() -> None:
    from scenarios.config.errors import ConfigErrors

    with pytest.raises(ConfigErrors) as exc:
        scenario_from_dict({
            "ego": {"controler": "pid", "time_gap_s": 0.0, "count": -3},
            "road": {"lanes": 0, "grade_smoothing_m": -2.0},
            "simulation": {"seed": -1},
        })
    fields = [e.field for e in exc.value.errors]
    assert sorted(fields) == sorted(["ego.controler", "ego.time_gap_s", "ego.count", "road.lanes",
                                     "road.grade_smoothing_m", "simulation.seed"])
    assert str(exc.value).splitlines() == [str(e) for e in exc.value.errors]


def test_one_defect_gives_no_follow_up_errors() -> None:
    """A broken field's dependent checks are skipped (no cascade)."""
    with pytest.raises(ConfigError) as exc:  # would also fail 'must divide step_length_s'
        scenario_from_dict({"simulation": {"step_length_s": "fast", "plant_substep_s": 0.03}})
    assert str(exc.value) == "simulation.step_length_s: 'fast': must be a number"
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict({"lead": {"profile": {"kind": 3, "amplitude_mps": 1.0}}})
    assert str(exc.value).startswith("lead.profile.kind: 3: must be one of paper, ")
    with pytest.raises(ConfigError) as exc:  # a table (unhashable) as the kind
        scenario_from_dict({"lead": {"profile": {"kind": {}, "scale": 1.0}}})
    assert str(exc.value).startswith("lead.profile.kind: {}: must be one of paper, ")


@pytest.mark.parametrize(
    ("data", "line"),
    [
        ({"ego": {"controler": "pid"}},
         "ego.controler: 'pid': unknown field (did you mean ego.controller?)"),
        ({"ego": {"step_length_s": 0.1}},
         "ego.step_length_s: 0.1: unknown field (did you mean simulation.step_length_s?)"),
        ({"ego": {"controller": "sumo-ac"}},
         "ego.controller: 'sumo-ac': must be one of pid, smc, sumo-acc, sumo-cacc, idm, krauss "
         "(did you mean sumo-acc?)"),
        ({"ego": {"vehicle": {"mas_kg": 1.0}}},
         "ego.vehicle.mas_kg: 1.0: unknown field (did you mean ego.vehicle.mass_kg?)"),
        ({"lead": {"profile": {"kind": "sin"}}},
         "lead.profile.kind: 'sin': must be one of paper, constant, steps, sine, brake, "
         "stop_and_go, trace, multisine (did you mean sine?)"),
        ({"zzz": 1}, "zzz: 1: unknown field"),
    ],
)
def test_did_you_mean(data: dict, line: str) -> None:
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(data)
    assert str(exc.value) == line


def test_overrides_report_every_unknown_field_with_a_suggestion() -> None:
    sc = load_scenario(bundled_scenario_path("highway"))
    with pytest.raises(ConfigError) as exc:
        apply_overrides(sc, {"ego.controler": "pid", "egg.count": 2, "ego.count": 3})
    assert str(exc.value).splitlines() == [
        "ego.controler: 'pid': unknown field (did you mean ego.controller?)",
        "egg.count: 2: unknown field (did you mean ego?)",
    ]


# ------------------------------------------------------------------ profile kinds
_CYCLES = Path(__file__).resolve().parents[2] / "scenarios" / "data" / "cycles"
KIND_BASE = {"csv": str(_CYCLES / "hwfet.csv"), "trace_filter_s": 0.0,
             "kind": "paper", "speed_mps": 25.0, "times_s": (20.0, 80.0),
             "speeds_mps": (26.0, 22.0), "amplitude_mps": 2.0, "frequency_hz": 0.05,
             "start_s": 20.0, "decel_mps2": 4.0, "low_speed_mps": 0.0, "hold_s": 10.0,
             "period_s": 60.0, "accel_mps2": 1.5, "filter_time_s": 2.0, "scale": 1.0,
             "frequencies_hz": (0.02, 0.05, 0.1)}
PERTURBED = {"csv": str(_CYCLES / "udds.csv"), "trace_filter_s": 1.0,
             "speed_mps": 22.0, "times_s": (30.0, 80.0), "speeds_mps": (27.0, 22.0),
             "amplitude_mps": 1.0, "frequency_hz": 0.07, "start_s": 25.0, "decel_mps2": 3.0,
             "low_speed_mps": 5.0, "hold_s": 12.0, "period_s": 50.0, "accel_mps2": 1.0,
             "filter_time_s": 1.0, "scale": 1.5, "frequencies_hz": (0.03, 0.05, 0.1)}


@pytest.mark.parametrize("kind", list(PROFILE_FIELDS))
def test_profile_fields_per_kind_are_those_the_profile_reads(kind: str) -> None:
    """`PROFILE_FIELDS` agrees with `scenarios.config.profiles`: a field applies to a kind
    exactly when changing it changes the sampled profile (the filter applies to every
    kind, though a constant profile does not show it; a trace has its own,
    ``trace_filter_s``, off unless asked)."""
    import dataclasses

    import numpy as np

    from scenarios.config.profiles import sample_profile
    from scenarios.config.schema import ProfileConfig

    assert set(PERTURBED) == set(KIND_BASE) - {"kind"}
    t = np.arange(0.0, 400.0, 0.5)
    base = ProfileConfig(**{**KIND_BASE, "kind": kind})
    ref = sample_profile(base, t).speed_mps
    reads = {f for f, v in PERTURBED.items()
             if not np.array_equal(
                 sample_profile(dataclasses.replace(base, **{f: v}), t).speed_mps, ref)}
    filt = "trace_filter_s" if kind == "trace" else "filter_time_s"
    assert reads | {filt} == set(PROFILE_FIELDS[kind])
    assert filt in PROFILE_FIELDS[kind]


@pytest.mark.parametrize("kind", list(PROFILE_FIELDS))
def test_fields_a_kind_does_not_read_are_rejected(kind: str) -> None:
    extra = sorted(set(PERTURBED) - set(PROFILE_FIELDS[kind]))
    good = {f: list(v) if isinstance(v, tuple) else v
            for f, v in KIND_BASE.items() if f in PROFILE_FIELDS[kind]}
    sc = scenario_from_dict({"lead": {"profile": {"kind": kind, **good}}})
    assert sorted(sc.to_dict()["lead"]["profile"]) == sorted(["kind", *PROFILE_FIELDS[kind]])
    bad = {f: list(KIND_BASE[f]) if isinstance(KIND_BASE[f], tuple) else KIND_BASE[f]
           for f in extra}
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict({"lead": {"profile": {"kind": kind, **good, **bad}}})
    assert sorted(e.field for e in exc.value.errors) == [f"lead.profile.{f}" for f in extra]
    assert all(f"does not apply to kind {kind!r}" in e.reason for e in exc.value.errors)


def test_a_missing_kind_is_paper() -> None:
    with pytest.raises(ConfigError, match=r"^lead\.profile\.speed_mps: 20\.0: does not apply"):
        scenario_from_dict({"lead": {"profile": {"speed_mps": 20.0}}})


def test_changing_the_kind_by_override_drops_the_old_kinds_fields() -> None:
    sc = load_scenario(bundled_scenario_path("platoon_sine"))  # sine: amplitude, frequency
    const = apply_overrides(sc, {"lead.profile.kind": "constant"})
    assert const.to_dict()["lead"]["profile"] == {"kind": "constant", "speed_mps": 25.0,
                                                  "filter_time_s": 0.0}
    with pytest.raises(ConfigError, match="frequency_hz: 0.1: does not apply"):
        apply_overrides(sc, {"lead.profile.kind": "constant", "lead.profile.frequency_hz": 0.1})
    with pytest.raises(ConfigError, match="frequency_hz: 0.1: does not apply to kind 'paper'"):
        apply_overrides(load_scenario(bundled_scenario_path("highway")),
                        {"lead.profile.frequency_hz": 0.1})


# ------------------------------------------------------------------ JSON Schema
def _validate(instance, schema, path="") -> list[str]:
    """The subset of JSON Schema that `scenario_json_schema` uses, checked by hand."""
    errs = []
    t = schema.get("type")
    types = {"object": dict, "array": list, "string": str, "boolean": bool}
    if t in types and not isinstance(instance, types[t]):
        return [f"{path}: not {t}"]
    if t in ("number", "integer"):
        if isinstance(instance, bool) or not isinstance(instance, int if t == "integer" else (
                int, float)):
            return [f"{path}: not {t}"]
        if "minimum" in schema and instance < schema["minimum"]:
            errs.append(f"{path}: < minimum")
        if "exclusiveMinimum" in schema and instance <= schema["exclusiveMinimum"]:
            errs.append(f"{path}: <= exclusiveMinimum")
        if "maximum" in schema and instance > schema["maximum"]:
            errs.append(f"{path}: > maximum")
    if "enum" in schema and instance not in schema["enum"]:
        errs.append(f"{path}: not in enum")
    if "const" in schema and instance != schema["const"]:
        errs.append(f"{path}: not const")
    if t == "array":
        for i, v in enumerate(instance):
            errs += _validate(v, schema.get("items", {}), f"{path}[{i}]")
    if isinstance(instance, dict):
        props = schema.get("properties", {})
        for k, v in instance.items():
            if k in props:
                errs += _validate(v, props[k], f"{path}.{k}")
            elif schema.get("additionalProperties") is False:
                errs.append(f"{path}.{k}: not allowed")
        for k in schema.get("required", []):
            if k not in instance:
                errs.append(f"{path}.{k}: required")
        if "propertyNames" in schema:
            for k in instance:
                errs += _validate(k, schema["propertyNames"], f"{path}.{k}")
        for rule in schema.get("allOf", []):
            if "if" in rule and not _validate(instance, rule["if"], path):
                errs += _validate(instance, rule["then"], path)
    return errs


def _walk_schema(schema, path=""):
    yield path, schema
    for k, v in schema.get("properties", {}).items():
        yield from _walk_schema(v, f"{path}.{k}" if path else k)


def test_json_schema_documents_every_field() -> None:
    import json

    from scenarios.config.controllers import CONTROLLERS
    from scenarios.config.jsonschema import scenario_json_schema

    schema = scenario_json_schema()
    json.dumps(schema)  # JSON-serialisable
    props = dict(_walk_schema(schema))
    for path, prop in props.items():
        if path:
            assert prop.get("description"), f"{path} has no description"
            assert "type" in prop, path
    assert props["ego.controller"]["enum"] == list(CONTROLLERS)
    assert props["ego.controller"]["default"] == "smc"
    tg = props["ego.time_gap_s"]
    assert (tg["type"], tg["unit"], tg["minimum"], tg["maximum"], tg["default"]) == (
        "number", "s", 0.001, 10.0, 1.5)
    assert props["ego.count"]["type"] == "integer"
    assert props["lead.start_pos_m"]["unit"] == "m" and "default" not in props["lead.start_pos_m"]
    assert "Left out" in props["lead.start_pos_m"]["description"]
    assert props["ego.vehicle.mass_kg"]["exclusiveMinimum"] == 0.0
    assert props["ego.vehicle.mass_kg"]["unit"] == "kg"


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_scenarios_and_their_written_form_satisfy_the_json_schema(name: str) -> None:
    import tomllib

    from scenarios.config.jsonschema import scenario_json_schema

    schema = scenario_json_schema()
    path = bundled_scenario_path(name)
    assert _validate(tomllib.loads(path.read_text()), schema) == []
    from scenarios.config.resolve import resolved

    written = resolved(load_scenario(path)).to_dict()
    written.pop("base_dir")
    assert _validate(written, schema) == []


@pytest.mark.parametrize(
    "data",
    [
        {"ego": {"controler": "pid"}},
        {"ego": {"time_gap_s": 0.0}},
        {"ego": {"count": 2.5}},
        {"lead": {"profile": {"amplitude_mps": 1.0}}},  # paper by default
        {"lead": {"profile": {"kind": "constant", "scale": 1.0}}},
        {"ego": {"vehicle": {"wings": 2.0}}},
        {"simulation": {"step_length_s": 2.0}},
    ],
)
def test_json_schema_refuses_what_the_tool_refuses(data: dict) -> None:
    from scenarios.config.jsonschema import scenario_json_schema

    with pytest.raises(ConfigError):
        scenario_from_dict(data)
    assert _validate(data, scenario_json_schema()) != []


# ------------------------------------------------------------------ [ego.sensor]
@pytest.mark.parametrize(
    ("sensor", "simulation", "line"),
    [
        ({"range_noise_m": -0.1}, {}, "ego.sensor.range_noise_m: -0.1: must be >= 0"),
        ({"range_rate_noise_mps": -1.0}, {},
         "ego.sensor.range_rate_noise_mps: -1.0: must be >= 0"),
        ({"field_of_view_deg": 0.0}, {}, "ego.sensor.field_of_view_deg: 0.0: must be > 0"),
        ({"field_of_view_deg": 200.0}, {},
         "ego.sensor.field_of_view_deg: 200.0: must be in (0, 180]"),
        ({"update_period_s": 0.15}, {}, "ego.sensor.update_period_s: 0.15: must be a whole "
                                        "multiple of simulation.step_length_s (0.1 s)"),
        ({"update_period_s": 0.1}, {"step_length_s": 0.2, "plant_substep_s": 0.1},
         "ego.sensor.update_period_s: 0.1: must be a whole multiple of "
         "simulation.step_length_s (0.2 s)"),
        ({"latency_s": 0.05}, {}, "ego.sensor.latency_s: 0.05: must be a whole multiple of "
                                  "simulation.step_length_s (0.1 s)"),
        ({"latency_s": -0.1}, {}, "ego.sensor.latency_s: -0.1: must be in [0.0, 10.0] "
                                  "(leave it out for the automatic value)"),
        ({"accel_filter_s": -0.5}, {}, "ego.sensor.accel_filter_s: -0.5: must be in "
                                       "[0.0, 100.0]"),
        ({"kind": "lidar"}, {},
         "ego.sensor.kind: 'lidar': must be one of radar, ideal (did you mean radar?)"),
        ({"estimator": "kalman"}, {},
         "ego.sensor.estimator: 'kalman': must be one of tracker, derivative"),
        ({"tracker_jerk_psd_m2ps5": 0.0}, {},
         "ego.sensor.tracker_jerk_psd_m2ps5: 0.0: must be in [1e-06, 10000.0]"),
    ],
    ids=["range-noise", "rate-noise", "fov-zero", "fov-wide", "cycle", "cycle-vs-step",
         "latency", "latency-negative", "filter", "kind", "estimator", "tracker-q"],
)
def test_bad_sensor_values_are_one_line_each(sensor: dict, simulation: dict, line: str) -> None:
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict({"ego": {"sensor": sensor}, "simulation": simulation})
    assert str(exc.value).splitlines() == [line]


def test_the_estimator_reaches_the_radar() -> None:
    """``[ego.sensor] estimator`` and the tracker's q go into the run's `RadarParams`;
    left out, the derivative filter (the numbers measured before the tracker)."""
    from scenarios.config.sensors import radar_params

    assert radar_params(scenario_from_dict({})).estimator == "derivative"
    rp = radar_params(scenario_from_dict({"ego": {"sensor": {
        "estimator": "tracker", "tracker_jerk_psd_m2ps5": 2.0}}}))
    assert rp.estimator == "tracker" and rp.tracker_jerk_psd_m2ps5 == 2.0


def test_the_ideal_sensor_reads_no_radar_field() -> None:
    """kind = ideal: the cycle is not checked against the step (it is not used)."""
    sc = scenario_from_dict({"ego": {"sensor": {"kind": "ideal", "update_period_s": 0.15}}})
    from scenarios.config.sensors import radar_params

    assert radar_params(sc) is None


@pytest.mark.parametrize(("step_s", "cycle_s"), [(0.1, 0.1), (0.05, 0.1), (0.02, 0.08),
                                                 (0.03, 0.09), (0.2, 0.2)])
def test_automatic_radar_cycle_is_the_lrr3_cycle_in_whole_steps(step_s: float,
                                                                 cycle_s: float) -> None:
    """Left out: the LRR3's 80 ms rounded up to whole steps, latency one cycle; written
    into the resolved scenario, which reloads to the same radar."""
    from scenarios.config import resolve
    from scenarios.config.sensors import radar_params

    sc = scenario_from_dict({"simulation": {"step_length_s": step_s,
                                            "plant_substep_s": step_s}})
    p = radar_params(sc)
    assert p is not None
    assert p.update_period_s == pytest.approx(cycle_s) and p.latency_s == pytest.approx(cycle_s)
    d = resolve.resolved(sc).to_dict()
    assert d["ego"]["sensor"]["update_period_s"] == pytest.approx(cycle_s)
    assert radar_params(scenario_from_dict(d)) == p


def test_iso15622_accel_fraction_reaches_the_shaper_and_is_checked() -> None:
    """``[ego.iso15622] accel_fraction``: the default 0.6 (README, measured behind the
    radar) caps the shaper's acceleration side only; out of range, one line."""
    from scenarios.cosim.control import make_shaper

    sc = load_scenario(bundled_scenario_path("highway"))
    shaper = make_shaper(sc)
    assert shaper is not None
    assert (shaper.accel_fraction, shaper.fraction) == (0.6, 0.75)
    sc2 = apply_overrides(sc, {"ego.iso15622.accel_fraction": 0.4})
    shaper2 = make_shaper(sc2)
    assert shaper2 is not None and shaper2.accel_fraction == 0.4 and shaper2.fraction == 0.75
    for bad in (0.0, 1.2):
        with pytest.raises(ConfigError) as exc:
            scenario_from_dict({"ego": {"iso15622": {"accel_fraction": bad}}})
        assert str(exc.value).splitlines() == [
            f"ego.iso15622.accel_fraction: {bad}: must be in [0.05, 1.0]"]


def test_the_shapers_noise_band_follows_the_sensor() -> None:
    """The shaper takes 3 standard deviations of the sensor noise's sample-to-sample
    change of the law's demand as the law's own: behind the default radar (0.12 m/s
    range-rate, 0.1 m range; k_v = 1, k_g = 0.25 /s) 3 sqrt(2 (0.12^2 + 0.025^2)) =
    0.520 m/s; a noisier radar widens it; the ideal sensor has none."""
    from scenarios.cosim.control import make_shaper

    sc = load_scenario(bundled_scenario_path("highway"))
    shaper = make_shaper(sc)
    assert shaper is not None
    assert shaper.band_mps == pytest.approx(3.0 * np.sqrt(2.0 * (0.12**2 + 0.025**2)), rel=1e-12)
    noisy = make_shaper(apply_overrides(sc, {"ego.sensor.range_rate_noise_mps": 0.3,
                                             "ego.gap_gain_per_s": 0.4}))
    assert noisy is not None
    assert noisy.band_mps == pytest.approx(3.0 * np.sqrt(2.0 * (0.3**2 + 0.04**2)), rel=1e-12)
    ideal = make_shaper(apply_overrides(sc, {"ego.sensor.kind": "ideal"}))
    assert ideal is not None and ideal.band_mps == 0.0
