"""Platoon features in SUMO, short runs: cooperative V2V mode, heterogeneous strings, SUMO's
IDM/Krauss egos, a string of 50 egos, and the "not excited" string-stability verdict.

Runs are ``platoon_sine`` / ``platoon_step`` / ``cut_in`` shortened, without background
traffic (each well under 2 s of wall time).  Measured numbers are in the test docstrings.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from acc_ctrl.errors import ConfigError
from analysis.string_freq import gamma_frequency_response
from analysis.string_stability import time_domain_string_stability
from scenarios.config.controllers import controller_params, loop_kwargs
from scenarios.config.schema import (
    apply_overrides,
    bundled_scenario_path,
    load_scenario,
    vehicle_params,
)
from scenarios.cosim.loop import run_cosim
from scenarios.cosim.routes import ego_vehicle_params
from scenarios.experiments.string_study import empirical_gains, settled_start_s
from scenarios.outputs.writer import run_to_dir

N_EGOS = 5
QUIET = {"background.count": 0, "background.vehicles_per_hour": 0.0,
         "output.recording": False, "output.plots": False}
HETERO = {"ego.heterogeneity.mass_rel_std": 0.1, "ego.heterogeneity.lag_rel_std": 0.1,
          "ego.heterogeneity.delay_min_s": 0.1, "ego.heterogeneity.delay_max_s": 0.3}


def _scenario(name: str, **overrides: object):
    # the string's linear behaviour is judged with the ISO 15622 envelope on (the
    # default): inside its limits it passes the law's demand, noise included
    return apply_overrides(load_scenario(bundled_scenario_path(name)),
                           {**QUIET, **overrides})


def _sine(controller: str, h: float, **overrides: object):
    return _scenario("platoon_sine", **{
        "ego.controller": controller, "ego.count": N_EGOS, "ego.time_gap_s": h,
        "simulation.duration_s": 120.0, "lead.profile.frequency_hz": 0.08, **overrides})


def _run(sc, out: Path) -> tuple[dict, pd.DataFrame]:
    m = run_to_dir(sc, out, progress=False, recording=False)
    assert m["complete"], m["error"]
    assert not m["collision_events"]
    return m, pd.read_parquet(out / "timeseries.parquet")


def _analytic_gain(sc) -> float:
    f_hz = sc.lead.profile.frequency_hz
    g = gamma_frequency_response(controller_params(sc), 2 * np.pi * f_hz,
                                 time_gap_s=sc.ego.time_gap_s,
                                 sample_time_s=sc.simulation.step_length_s, **loop_kwargs(sc))
    return float(np.abs(g[0]))


def _string_signals(df: pd.DataFrame) -> pd.DataFrame:
    cols = ["time_s", "vehicle", "speed_mps", "accel_mps2", "gap_m", "control_u"]
    return df[df["role"] != "background"][cols].reset_index(drop=True)


# ------------------------------------------------------------------ cooperative (V2V)
@pytest.mark.sumo
@pytest.mark.parametrize(("controller", "h", "amplitude_mps", "extra", "coop_better"), [
    ("pid", 1.0, 2.0, {}, True),
    ("smc", 1.0, 1.0, {"ego.feedforward_gain_s": 0.0}, True),
    ("smc", 0.8, 1.0, {"ego.sensor.kind": "ideal"}, False),
], ids=["pid-radar", "smc-radar-ka0", "smc-ideal"])
def test_cooperative_gain_moves_as_the_analysis_predicts(
    tmp_path: Path, controller: str, h: float, amplitude_mps: float, extra: dict,
    coop_better: bool
) -> None:
    """Lead 25 m/s +- ``amplitude_mps`` at 0.08 Hz, V2V 0.1 s period and latency, k_a = 1 s
    unless said.

    Measured (time-domain L2 gain max of the run / analytic |Gamma(j w0)|), behind the
    default radar: PID, h = 1.0 s, +- 2 m/s: radar-only 1.157 / 1.152, cooperative
    1.057 / 1.047 (V2V helps: the PID has no acceleration feed-forward of its own).
    SMC, h = 1.0 s, +- 1 m/s, k_a = 0: radar-only 1.213 / 1.215, cooperative 1.050 /
    1.047: the V2V message is the leader's true acceleration, which replaces the radar's
    estimate (0.1 s late and filtered with 0.8 s); with k_a = 1 s the extra k_a a_l in
    v_ref over-anticipates: 1.204 / 1.200 (the peak of |Gamma| 1.55).
    With the ideal sensor (the oracle), SMC, h = 0.8 s, +- 1 m/s: radar-only 1.049 /
    1.053, cooperative 1.243 / 1.246 (V2V hurts: the oracle already gave the leader's
    true acceleration at once, V2V gives it 0.1 s late, and the k_a a_l in v_ref is
    phase lead that amplifies).
    With every packet lost the cooperative run is the radar-only run, sample for sample.

    The PID at +- 1 m/s agreed with |Gamma| only to 2.6-3.4 %, against a 4 % tolerance:
    the road's grade, which the PID does not know, moves its egos by 0.09-0.47 m/s rms
    with the lead held at +- 1 mm/s (the SMC's by under 0.01 m/s).  At +- 2 m/s that
    disturbance weighs half as much.  The tolerance is 2 %; coop vs radar differences
    must be 0.03 or more.

    The ISO 15622 envelope is off: these strings are string unstable by design, so the
    demand grows down the string (and the V2V feed-forward adds to it) until the
    envelope's limits bind, a saturation outside the linear analysis compared here
    (measured with it on, ideal sensor: cooperative PID 1.253 against 1.113
    radar-only, SMC 1.372 against the analytic 1.246).
    """
    kw = {"lead.profile.amplitude_mps": amplitude_mps, "ego.iso15622.enabled": False,
          **extra}
    radar_sc = _sine(controller, h, **kw)
    coop_sc = _sine(controller, h, **kw, **{"ego.cooperative": True})
    lost_sc = _sine(controller, h, **kw, **{"ego.cooperative": True, "v2v.packet_loss": 1.0})
    radar, df_radar = _run(radar_sc, tmp_path / "radar")
    coop, _ = _run(coop_sc, tmp_path / "coop")
    _, df_lost = _run(lost_sc, tmp_path / "lost")
    g_radar = radar["string_stability"]["l2_gain_max"]
    g_coop = coop["string_stability"]["l2_gain_max"]
    assert g_radar > 1.02 and not radar["string_stability"]["string_stable"]
    assert not coop["string_stability"]["string_stable"]
    a_radar, a_coop = _analytic_gain(radar_sc), _analytic_gain(coop_sc)
    assert a_radar > 1.02
    if coop_better:
        assert g_coop < g_radar - 0.03 and a_coop < a_radar - 0.03
    else:
        assert g_coop > g_radar + 0.03 and a_coop > a_radar + 0.03
    # the time-domain gains agree with the analysis within 2 %
    assert g_radar == pytest.approx(a_radar, rel=0.02)
    assert g_coop == pytest.approx(a_coop, rel=0.02)
    pd.testing.assert_frame_equal(_string_signals(df_lost), _string_signals(df_radar))


@pytest.mark.sumo
def test_v2v_feedforward_is_the_predecessors_accel_and_outsiders_stay_on_radar(
    tmp_path: Path,
) -> None:
    """Cooperative with zero latency and zero feed-forward gain is radar-only, exactly.

    At zero latency the V2V value must be the string predecessor's acceleration of the
    same step (what the radar path uses), and a leader from outside the string (the
    cut-in car, no V2V) must keep its radar acceleration: any index or timing slip, or
    zeroing the outsider's acceleration, makes the SMC (which uses a_l in a_ref) differ.
    With a 0.3 s latency the runs differ (the delay is really applied).  The ideal
    sensor: the identity holds for the oracle's true acceleration (the radar estimates
    it, and V2V then replaces the estimate: not the same numbers).
    """
    base = {"simulation.duration_s": 60.0, "ego.feedforward_gain_s": 0.0, "v2v.latency_s": 0.0,
            "ego.sensor.kind": "ideal"}
    radar = run_cosim(_scenario("cut_in", **base), tmp_path, progress=False)
    coop = run_cosim(_scenario("cut_in", **base, **{"ego.cooperative": True}), tmp_path,
                     progress=False)
    late = run_cosim(_scenario("cut_in", **{**base, "v2v.latency_s": 0.3},
                               **{"ego.cooperative": True}), tmp_path, progress=False)
    assert radar.complete and coop.complete and late.complete
    assert [e["event"] for e in radar.events][:1] == ["cut_in_added"]
    for name in ("speed_mps", "accel_mps2", "control_u", "gap_m"):
        np.testing.assert_array_equal(coop.signals[name], radar.signals[name])
    assert np.max(np.abs(late.signals["speed_mps"] - radar.signals["speed_mps"])) > 1e-3


# ------------------------------------------------------------------ heterogeneous strings
def test_heterogeneous_parameters_are_seeded_spread_and_bounded() -> None:
    sc = _scenario("platoon_step", **{"ego.count": 20, **HETERO})
    nom = vehicle_params(sc)
    a = ego_vehicle_params(sc, np.random.default_rng(3))
    b = ego_vehicle_params(sc, np.random.default_rng(3))
    c = ego_vehicle_params(sc, np.random.default_rng(4))
    h = sc.simulation.plant_substep_s
    for name, rel in (("mass_kg", 0.1), ("actuator_lag_s", 0.1)):
        x, x0 = np.asarray(getattr(a, name)), float(getattr(nom, name))
        np.testing.assert_array_equal(x, getattr(b, name))  # deterministic for a seed
        assert not np.array_equal(x, getattr(c, name))
        assert x.shape == (20,) and np.unique(x).size == 20  # every ego its own value
        assert np.all(np.abs(x / x0 - 1.0) <= 3 * rel + 1e-12)
        assert 0.03 < np.std(x / x0) < 0.2  # a spread of the asked size (10 %)
    d = np.asarray(a.actuator_delay_s)
    np.testing.assert_array_equal(d, b.actuator_delay_s)
    assert np.all((d >= 0.1 - 1e-12) & (d <= 0.3 + 1e-12))
    np.testing.assert_allclose(d / h, np.round(d / h), atol=1e-9)  # on the sub-step grid
    assert np.unique(np.round(d / h)).size == 3  # 0.1, 0.2 and 0.3 s all drawn
    ratio = np.asarray(a.equivalent_mass_kg) / np.asarray(a.mass_kg)
    np.testing.assert_allclose(ratio, float(nom.equivalent_mass_kg) / float(nom.mass_kg))


def test_delay_bounds_between_grid_points_stay_inside() -> None:
    """Bounds off the sub-step grid: only the multiples inside them are drawn."""
    sc = _scenario("platoon_step", **{"ego.count": 50, "ego.heterogeneity.delay_min_s": 0.14,
                                      "ego.heterogeneity.delay_max_s": 0.36})
    d = np.asarray(ego_vehicle_params(sc, np.random.default_rng(0)).actuator_delay_s)
    assert set(np.round(d, 9).tolist()) == {0.2, 0.3}
    # no multiple of the sub-step inside the bounds: rejected, naming the field
    sc = _scenario("platoon_step", **{"ego.heterogeneity.delay_min_s": 0.12,
                                      "ego.heterogeneity.delay_max_s": 0.18})
    with pytest.raises(ConfigError, match="ego.heterogeneity.delay_max_s"):
        ego_vehicle_params(sc, np.random.default_rng(0))


@pytest.mark.sumo
def test_heterogeneous_string_responds_per_ego(tmp_path: Path) -> None:
    """Pair gains at the excitation frequency: identical egos all give the same amplitude
    ratio (measured 0.9091-0.9099, spread 0.0009), heterogeneous ones do not (masses
    1420-1596 kg, lags 0.87-1.13 s, delays 0.1-0.3 s: gains 0.893-0.923, spread 0.030;
    the run is seeded, so the margin to 0.02 is fixed).  The radar without noise: its
    noise alone spreads identical egos' gains by about 0.01."""
    order = ["lead"] + [f"ego{i}" for i in range(N_EGOS)]
    spreads = {}
    quiet = {"ego.sensor.range_noise_m": 0.0, "ego.sensor.range_rate_noise_mps": 0.0}
    for label, extra in (("homogeneous", quiet), ("heterogeneous", {**HETERO, **quiet})):
        sc = _sine("smc", 1.5, **extra)
        m, df = _run(sc, tmp_path / label)
        gains = [p["gain"] for p in empirical_gains(
            df, order, sc.lead.profile.frequency_hz, settled_start_s(sc))["pairs"]]
        spreads[label] = max(gains) - min(gains)
        params = m["ego_parameters"]
        assert list(params) == order[1:]
        drawn = ego_vehicle_params(sc, np.random.default_rng(sc.simulation.seed))
        for i, vid in enumerate(order[1:]):
            for name in ("mass_kg", "actuator_lag_s", "actuator_delay_s"):
                want = np.broadcast_to(np.asarray(getattr(drawn, name), float), (N_EGOS,))[i]
                assert params[vid][name] == pytest.approx(want, rel=1e-12)
        masses = {p["mass_kg"] for p in params.values()}
        assert len(masses) == (1 if label == "homogeneous" else N_EGOS)
    assert spreads["homogeneous"] < 0.005
    assert spreads["heterogeneous"] > 0.02


# ------------------------------------------------------------------ SUMO's IDM and Krauss
@pytest.mark.sumo
def test_idm_and_krauss_egos_follow_the_lead_step(tmp_path: Path) -> None:
    """platoon_step (22 -> 26 m/s at 20 s), 60 s, 5 egos under SUMO's IDM / Krauss."""
    finals = {}
    for ctrl in ("idm", "krauss"):
        sc = _scenario("platoon_step", **{"ego.controller": ctrl, "ego.count": N_EGOS,
                                          "simulation.duration_s": 60.0})
        m, df = _run(sc, tmp_path / ctrl)
        assert m["overall"]["collisions"] == 0
        assert m["overall"]["min_gap_m"] > sc.ego.standstill_gap_m
        assert "ego_parameters" not in m  # SUMO drives these, not our plant
        egos = df[df["role"] == "ego"]
        last = egos[egos["time_s"] == egos["time_s"].max()]
        np.testing.assert_allclose(last["speed_mps"], 26.0, atol=0.5)
        # Before the step they drive about the lead's 22 m/s (IDM's free-road term makes
        # it open the gap a little: measured 21.6-22.0 m/s), after it they all speed up.
        before = egos[egos["time_s"] == 19.0]
        np.testing.assert_allclose(before["speed_mps"], 22.0, atol=0.6)
        assert np.all(last["speed_mps"].to_numpy() - before["speed_mps"].to_numpy() > 3.5)
        finals[ctrl] = egos.pivot(index="time_s", columns="vehicle", values="speed_mps")
    # two different car-following models really ran
    assert np.max(np.abs(finals["idm"].to_numpy() - finals["krauss"].to_numpy())) > 0.2


# ------------------------------------------------------------------ 50 egos
@pytest.mark.sumo
@pytest.mark.parametrize(("controller", "duration_s"), [("smc", 30.0), ("pid", 80.0)])
def test_string_of_50_egos_carries_a_lead_step_to_the_end(
    tmp_path: Path, controller: str, duration_s: float
) -> None:
    """Lead 22 -> 26 m/s at 1 s.  The 50th ego's speed, minus that of the same run without
    the step (the bundled road's grade moves every ego a little), changes: measured 0.18
    m/s for the SMC by 30 s, 2.3 m/s for the PID by 80 s (its wave needs ~1.2 s per car,
    so it reaches ego 49 after ~60 s).  The ideal sensor: this is the string's plumbing
    (50 pairs, the last ego reached), not the sensor.  Behind the default radar the SMC
    at this 1.5 s gap is string unstable (from 2.21 s), and 50 egos amplify the radar's
    noise alone into waves: ego 49 between 5.8 and 28 m/s around 50-60 s, with and
    without the lead's step."""
    n = 50
    common = {"ego.controller": controller, "ego.count": n, "simulation.duration_s": duration_s,
              "ego.sensor.kind": "ideal"}
    sc = _scenario("platoon_step", **common, **{"lead.profile.times_s": [1.0, 200.0]})
    ref = _scenario("platoon_step", **common, **{"lead.profile.times_s": [300.0, 400.0]})
    m, df = _run(sc, tmp_path / "step")
    assert m["overall"]["collisions"] == 0
    pairs = m["string_stability"]["pairs"]
    assert len(pairs) == n  # lead -> ego0, then 49 ego -> ego pairs
    assert sum(p["predecessor"] != "lead" for p in pairs) == n - 1
    base = run_cosim(ref, tmp_path, progress=False)
    assert base.complete and not base.collisions
    last = df[df["vehicle"] == f"ego{n - 1}"]["speed_mps"].to_numpy()
    dv = np.abs(last - base.signals["speed_mps"][:, n])
    assert dv.max() > 0.1
    assert dv[:20].max() < 1e-9  # and not before the step could have reached it


# ------------------------------------------------------------------ no excitation
def _flat_string(t: np.ndarray, speeds: list[np.ndarray]) -> tuple[pd.DataFrame, list[str]]:
    ids = [f"v{k}" for k in range(len(speeds))]
    df = pd.concat([pd.DataFrame({"time_s": t, "vehicle": vid, "speed_mps": v})
                    for vid, v in zip(ids, speeds, strict=True)], ignore_index=True)
    return df, ids


def test_unexcited_pairs_have_no_gain_and_no_verdict() -> None:
    t = np.arange(0.0, 60.0, 0.1)
    flat = np.full_like(t, 25.0)
    bump = 25.0 - 2.0 * np.exp(-((t - 20.0) / 3.0) ** 2)
    # Nothing excited at all: no gains, verdict "not assessed".
    df, ids = _flat_string(t, [flat, flat, flat])
    res = time_domain_string_stability(df, ids)
    assert all(math.isnan(p["l2_gain"]) and math.isnan(p["linf_gain"]) for p in res["pairs"])
    assert math.isnan(res["l2_gain_max"]) and res["string_stable"] is None
    # Constant lead, a disturbance at the first follower that the next one halves: the
    # first pair has no gain (not inf), the verdict comes from the excited pair.
    df, ids = _flat_string(t, [flat, bump, 25.0 + 0.5 * (bump - 25.0)])
    res = time_domain_string_stability(df, ids, criterion="both")
    assert math.isnan(res["pairs"][0]["l2_gain"])
    assert res["l2_gain_max"] == pytest.approx(0.5, rel=1e-9)
    assert res["linf_gain_max"] == pytest.approx(0.5, rel=1e-9)
    assert res["string_stable"] is True
    # ... and amplified instead: unstable.
    df, ids = _flat_string(t, [flat, bump, 25.0 + 1.5 * (bump - 25.0)])
    res = time_domain_string_stability(df, ids)
    assert res["l2_gain_max"] == pytest.approx(1.5, rel=1e-9) and res["string_stable"] is False


@pytest.mark.sumo
def test_cut_in_behind_a_constant_lead_is_judged_on_the_excited_pairs(tmp_path: Path) -> None:
    """cut_in (constant 25 m/s lead, a car cuts in ahead of ego0 at 40 s), 70 s."""
    from scenarios.cli import summary_table

    # the oracle sensor, set explicitly: its spread (measured with it); behind the
    # radar the 30 s window's spread makes this gain marginal
    m, _ = _run(_scenario("cut_in", **{"simulation.duration_s": 70.0,
                                       "ego.sensor.kind": "ideal"}), tmp_path / "run")
    ss = m["string_stability"]
    assert ss["pairs"][0]["predecessor"] == "lead" and ss["pairs"][0]["l2_gain"] is None
    assert isinstance(ss["l2_gain_max"], float) and 0.0 < ss["l2_gain_max"] < 1.0
    # one disturbance not amplified proves nothing for the others: no string_stable
    assert ss["verdict"] == "not_amplified" and ss["string_stable"] is None
    assert ss["method"] == "l2_detrended" and ss["gain_max"] == ss["l2_gain_max"]
    text = summary_table(m)
    assert f"l2 gain max {ss['l2_gain_max']:.3f}" in text and "verdict not_amplified" in text
    # a run with no excitation anywhere prints "-" and "not assessed"
    quiet = {**m, "string_stability": {**ss, "l2_gain_max": None, "linf_gain_max": None,
                                       "string_stable": None}}
    assert "l2 gain max -, linf gain max -, stable=None" in summary_table(quiet)


@pytest.mark.parametrize("controller", ["pid", "sumo-acc", "idm"])
def test_automatic_lead_start_leaves_room_for_a_long_string(controller: str) -> None:
    """The automatic lead position holds the whole string, SUMO's insertion slack of
    SUMO-driven egos included (400 sumo-acc egos used to need 200 m more than it gave)."""
    from scenarios.config.resolve import lead_start_pos_m
    from scenarios.cosim.routes import ROAD_START_CLEARANCE_M, departure_positions_m

    sc = _scenario("highway", **{"ego.count": 400, "ego.controller": controller})
    params = ego_vehicle_params(sc, np.random.default_rng(0))
    v0 = 25.0
    _, pos = departure_positions_m(sc, params, v0)  # raises if the string left the road
    last_rear_m = pos[-1] - float(np.asarray(params.length_m).reshape(-1)[-1])
    assert ROAD_START_CLEARANCE_M <= last_rear_m <= 200.0
    assert pos[0] == lead_start_pos_m(sc, v0, float(np.mean(params.length_m)))
