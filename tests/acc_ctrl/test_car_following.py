"""`acc_ctrl.car_following`: SUMO's models in numpy, checked against what they must do
without SUMO (the safe-stop and brake-gap sums stepped out, the equilibria in closed
form, the linearised string gain against a simulated sine and against
`analysis.string_freq`).  The agreement with SUMO itself is
``tests/scenarios/test_car_following_sumo.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from acc_ctrl import car_following as cf
from acc_ctrl.car_following import FOLLOWER_MODELS, IDM, KRAUSS, SUMO_ACC, SUMO_CACC
from acc_ctrl.errors import ConfigError

DT = 0.1


def _constant_leader(v: float, n: int, x0: float = 1000.0) -> tuple[np.ndarray, np.ndarray]:
    speed = np.full(n, v)
    return cf.leader_positions_m(speed, DT, x0), speed


# ------------------------------------------------------------------ SUMO's helpers
@pytest.mark.parametrize("speed, decel", [(0.0, 4.5), (0.3, 4.5), (27.4, 4.5), (13.0, 9.0),
                                          (30.0, 1.2)])
def test_brake_gap_is_the_distance_of_stepping_down_to_a_stop(speed: float, decel: float) -> None:
    v, dist = speed, 0.0
    while v - decel * DT >= 0.0:  # SUMO's whole steps of speed reduction
        v -= decel * DT
        dist += v * DT
    got = float(cf._brake_gap_euler(np.array([speed]), np.array([decel]), DT)[0])
    assert got == pytest.approx(dist, abs=1e-9)


@pytest.mark.parametrize("gap, decel, headway", [(30.0, 4.5, 1.5), (5.0, 4.5, 0.1),
                                                 (80.0, 2.0, 0.8), (0.5, 7.0, 2.5)])
def test_safe_stop_speed_stops_exactly_within_the_gap(gap: float, decel: float,
                                                      headway: float) -> None:
    """From the returned speed x: ``headway`` at x, then one step less ``decel dt`` each
    step down to the last positive speed, covers the gap (less SUMO's 1 mm)."""
    x = float(cf._max_safe_stop_speed_euler(np.array([gap]), np.array([decel]),
                                            np.array([headway]), DT)[0])
    b = decel * DT
    n = math.floor(x / b)  # x = n b + r, 0 <= r < b
    r = x - n * b
    covered = x * headway + DT * sum(r + i * b for i in range(n))
    assert covered == pytest.approx(gap - cf.NUMERICAL_EPS, abs=1e-9)
    faster = float(cf._max_safe_stop_speed_euler(np.array([gap + 1.0]), np.array([decel]),
                                                 np.array([headway]), DT)[0])
    assert faster > x
    assert float(cf._max_safe_stop_speed_euler(np.array([-1.0]), np.array([decel]),
                                               np.array([headway]), DT)[0]) == 0.0


def test_leader_positions_follow_sumos_euler_update() -> None:
    v = np.array([10.0, 11.0, 12.0, 0.0])
    np.testing.assert_allclose(cf.leader_positions_m(v, DT, 5.0), [5.0, 6.1, 7.3, 7.3])


# ------------------------------------------------------------------ equilibria
def test_idm_settles_at_its_closed_form_equilibrium_gap() -> None:
    row = IDM.row_from_vtype({"tau": 1.2, "minGap": 3.0, "accel": 1.4, "decel": 2.0,
                              "delta": 4.0})
    v, limit = 22.0, 33.0
    xl, vl = _constant_leader(v, 3000)
    speed, gap = IDM.simulate(row[None], xl, vl, 4.5, 40.0, v, DT, speed_limit_mps=limit)
    want = (3.0 + v * 1.2) / math.sqrt(1.0 - (v / limit) ** 4)
    assert gap[0, -1] == pytest.approx(want, abs=1e-3)
    assert speed[0, -1] == pytest.approx(v, abs=1e-6)


def test_acc_settles_at_tau_v_plus_min_gap_in_gap_closing() -> None:
    row = SUMO_ACC.row_from_vtype({"tau": 1.1, "minGap": 2.0})
    v = 25.0  # above 15 m/s: no low-speed margin
    xl, vl = _constant_leader(v, 6000)
    speed, gap = SUMO_ACC.simulate(row[None], xl, vl, 4.5, 45.0, v, DT, speed_limit_mps=36.0)
    assert gap[0, -1] == pytest.approx(2.0 + 1.1 * v, abs=1e-3)
    # at 9 m/s the margin of Xiao et al. (2018) adds 2 m
    xl, vl = _constant_leader(9.0, 6000)
    _, gap = SUMO_ACC.simulate(row[None], xl, vl, 4.5, 25.0, 9.0, DT, speed_limit_mps=36.0)
    assert gap[0, -1] == pytest.approx(2.0 + 1.1 * 9.0 + 2.0, abs=1e-3)


def test_krauss_holds_the_gap_it_can_stop_in() -> None:
    """At a constant leader speed the Krauss follower settles where its safe speed is
    the leader's: stopping from v after tau (braking with decel) within the gap plus the
    leader's brake gap (at the leader's 9 m/s^2): in continuous time
    ``minGap + v tau + v^2 / (2 b) - v^2 / (2 b_l)``."""
    row = KRAUSS.row_from_vtype({"tau": 1.0, "minGap": 2.5, "decel": 4.0})
    v = 20.0
    xl, vl = _constant_leader(v, 4000)
    speed, gap = KRAUSS.simulate(row[None], xl, vl, 4.5, 15.0, v, DT, speed_limit_mps=36.0)
    g2p = gap[0, -1] - 2.5
    vt = KRAUSS._vt(row[None])
    safe = cf._max_safe_stop_speed_euler(
        g2p + cf._brake_gap_euler(np.array([v]), np.array([9.0]), DT), vt.decel, vt.tau, DT)
    assert speed[0, -1] == pytest.approx(v, abs=1e-9)
    assert float(safe[0]) == pytest.approx(v, abs=1e-3)
    continuous = 2.5 + v * 1.0 + v * v / 8.0 - v * v / 18.0
    assert gap[0, -1] == pytest.approx(continuous, abs=1.5)  # Euler steps of 0.1 s


def test_a_follower_stops_behind_a_braking_leader_without_touching_it() -> None:
    v = np.concatenate([np.full(50, 25.0), np.maximum(25.0 - 8.0 * DT * np.arange(1, 80), 0.0),
                        np.zeros(200)])
    xl = cf.leader_positions_m(v, DT, 2000.0)
    for model in FOLLOWER_MODELS.values():
        speed, gap = model.simulate(model.default[None], xl, v, 4.5, 45.0, 25.0, DT,
                                    speed_limit_mps=36.0)
        assert np.all(gap > 0.0), model.name
        assert np.all(speed >= 0.0)
        # the ACC creeps up to its standstill gap (gap closing at 0.04 /s^2): slowly
        assert speed[0, -1] < (0.2 if model is SUMO_ACC else 1e-3), model.name


# ------------------------------------------------------------------ vectorisation
@pytest.mark.parametrize("name", sorted(FOLLOWER_MODELS))
def test_particles_are_independent_and_each_as_run_alone(name: str) -> None:
    model = FOLLOWER_MODELS[name]
    rng = np.random.default_rng(7)
    rows = model.lower + rng.uniform(0, 1, (6, len(model.params))) * (model.upper - model.lower)
    t = np.arange(0.0, 60.0, DT)
    vl = 22.0 + 4.0 * np.sin(2 * np.pi * t / 20.0)
    xl = cf.leader_positions_m(vl, DT, 500.0)
    speed, gap = model.simulate(rows, xl, vl, 4.8, 30.0, 22.0, DT, speed_limit_mps=33.0)
    assert speed.shape == gap.shape == (6, t.size)
    assert np.all(speed <= 33.0 + 1e-12)
    for i in (0, 3, 5):
        s1, g1 = model.simulate(rows[i:i + 1], xl, vl, 4.8, 30.0, 22.0, DT,
                                speed_limit_mps=33.0)
        np.testing.assert_array_equal(s1[0], speed[i])
        np.testing.assert_array_equal(g1[0], gap[i])
    assert not np.allclose(speed[0], speed[1])  # the rows matter


def test_the_speed_limit_caps_every_model() -> None:
    xl, vl = _constant_leader(30.0, 1200)
    for model in FOLLOWER_MODELS.values():
        speed, _ = model.simulate(model.default[None], xl, vl, 4.5, 200.0, 20.0, DT,
                                  speed_limit_mps=24.0)
        assert speed.max() <= 24.0 + 1e-12 and speed[0, -1] > 23.0, model.name
        speed, _ = model.simulate(model.default[None], xl, vl, 4.5, 200.0, 20.0, DT,
                                  speed_limit_mps=40.0, max_speed_mps=22.0)
        assert speed.max() <= 22.0 + 1e-12, model.name


def test_acc_switches_to_speed_control_beyond_120_m_and_holds_the_mode_between() -> None:
    """Beyond 120 m the ACC accelerates at -0.4 (v - v_des); between 100 and 120 m it
    keeps the previous step's law (speed control before any: SUMO's start)."""
    row = SUMO_ACC.row_from_vtype({"minGap": 2.0, "accel": 5.0})
    n = 40
    vl = np.full(n, 20.0)
    for start_gap, law in ((150.0, "speed"), (95.0, "gap"), (2.0 + 105.0, "speed")):
        xl = cf.leader_positions_m(vl, DT, 1000.0)
        speed, gap = SUMO_ACC.simulate(row[None], xl, vl, 4.5, start_gap, 20.0, DT,
                                       speed_limit_mps=30.0)
        a0 = (speed[0, 1] - speed[0, 0]) / DT
        if law == "speed":
            assert a0 == pytest.approx(-0.4 * (20.0 - 30.0))
        else:
            err = (start_gap - 2.0) - 1.5 * 20.0
            assert a0 == pytest.approx(0.04 * err)
    # from below 100 m into the band: still gap control (gap closing), not speed control
    vl = np.full(n, 25.0)
    xl = cf.leader_positions_m(vl, DT, 1000.0)
    speed, gap = SUMO_ACC.simulate(row[None], xl, vl, 4.5, 2.0 + 98.0, 20.0, DT,
                                   speed_limit_mps=30.0)
    g2p = gap[0] - 2.0
    k = int(np.argmax(g2p > 100.0))
    assert k > 2 and 100.0 < g2p[k] < 120.0
    a = (speed[0, k + 1] - speed[0, k]) / DT
    err = g2p[k] - 1.5 * speed[0, k]
    assert a == pytest.approx(min(0.04 * err + 0.8 * (25.0 - speed[0, k]), 5.0))
    assert a != pytest.approx(-0.4 * (speed[0, k] - 30.0))


# ------------------------------------------------------------------ the CACC
#: A CACC whose safe-speed override stays out of the way (a short tau, a hard decel).
_CACC = {"tau": 0.6, "minGap": 2.0, "decel": 7.5}


def _cacc_row(**attrs: float) -> np.ndarray:
    return SUMO_CACC.row_from_vtype({**_CACC, **attrs})


def test_cacc_settles_at_tau_v_behind_a_cacc_car_and_at_its_acc_gap_behind_others() -> None:
    row = _cacc_row(tauCACCToACC=1.3)
    v = 25.0
    xl, vl = _constant_leader(v, 6000)
    kw = dict(speed_limit_mps=36.0, leader_decel_mps2=7.5)
    speed, gap = SUMO_CACC.simulate(row[None], xl, vl, 4.5, 30.0, v, DT, leader_is_cacc=True,
                                    **kw)
    assert gap[0, -1] == pytest.approx(2.0 + 0.6 * v, abs=1e-6)  # e = gap' - tau v = 0
    assert speed[0, -1] == pytest.approx(v, abs=1e-9)
    speed, gap = SUMO_CACC.simulate(row[None], xl, vl, 4.5, 30.0, v, DT, **kw)
    assert gap[0, -1] == pytest.approx(2.0 + 1.3 * v, abs=1e-3)  # the ACC law's gap
    # at 9 m/s the ACC law's low-speed margin adds 2 m
    xl, vl = _constant_leader(9.0, 6000)
    _, gap = SUMO_CACC.simulate(row[None], xl, vl, 4.5, 12.0, 9.0, DT, **kw)
    assert gap[0, -1] == pytest.approx(2.0 + 1.3 * 9.0 + 2.0, abs=1e-3)


@pytest.mark.parametrize("gap2p, regime", [(0.6 * 20.0 + 0.1, "gapControl"),
                                           (0.6 * 20.0 - 1.0, "collisionAvoidance"),
                                           (0.6 * 20.0 + 3.0, "gapClosingControl")])
def test_cacc_law_behind_a_cacc_car_steps_as_written(gap2p: float, regime: str) -> None:
    """``v' = v + K_g e + K_d (v_l - v - tau a)``: the gains of the spacing error's
    regime; the first step has no acceleration yet, the second the first's."""
    gains = {"gapControlGainGap": 0.3, "gapControlGainGapDot": 0.02,
             "collisionAvoidanceGainGap": 0.6, "collisionAvoidanceGainGapDot": 0.1,
             "gapClosingControlGainGap": 0.05, "gapClosingControlGainGapDot": 0.2}
    row = _cacc_row(accel=5.0, **gains)
    v0, v_l = 20.0, 20.3
    xl, vl = _constant_leader(v_l, 3)
    speed, gap = SUMO_CACC.simulate(row[None], xl, vl, 4.5, 2.0 + gap2p, v0, DT,
                                    speed_limit_mps=36.0, leader_is_cacc=True,
                                    leader_decel_mps2=7.5)
    k_g, k_d = gains[f"{regime}GainGap"], gains[f"{regime}GainGapDot"]
    e0 = gap2p - 0.6 * v0
    assert speed[0, 1] == pytest.approx(v0 + k_g * e0 + k_d * (v_l - v0), abs=1e-12)
    v1, e1 = speed[0, 1], gap[0, 1] - 2.0 - 0.6 * speed[0, 1]
    a1 = (v1 - v0) / DT
    assert (0 < e1 < 0.2) == (0 < e0 < 0.2) and (e1 < 0) == (e0 < 0)  # the same regime
    assert speed[0, 2] == pytest.approx(v1 + k_g * e1 + k_d * (v_l - v1 - 0.6 * a1), abs=1e-12)
    # behind a non-CACC car the same start is the ACC law at tauCACCToACC (gap closing)
    row[SUMO_CACC.params.index(SUMO_CACC.spec("tauCACCToACC"))] = 0.5
    speed, _ = SUMO_CACC.simulate(row[None], xl, vl, 4.5, 2.0 + gap2p, v0, DT,
                                  speed_limit_mps=36.0)
    e_acc = gap2p - 0.5 * v0
    assert speed[0, 1] == pytest.approx(v0 + DT * (0.04 * e_acc + 0.8 * (v_l - v0)), abs=1e-12)


def test_cacc_chooses_speed_control_far_behind_and_keeps_its_choice_at_1_5_to_2_s() -> None:
    """Beyond 2 s (spacing error above 1.66 m) speed control, -0.4 (v - v_des); below
    1.5 s gap control; in between the last choice, speed control before any."""
    row = _cacc_row(accel=5.0, tauCACCToACC=1.0)
    n, v0 = 60, 20.0
    vl = np.full(n, 20.0)
    xl = cf.leader_positions_m(vl, DT, 1000.0)
    for start_gap2p, law in ((2.5 * v0, "speed"), (1.4 * v0, "gap"), (1.75 * v0, "speed")):
        speed, _ = SUMO_CACC.simulate(row[None], xl, vl, 4.5, 2.0 + start_gap2p, v0, DT,
                                      speed_limit_mps=30.0)
        a0 = (speed[0, 1] - speed[0, 0]) / DT
        if law == "speed":
            assert a0 == pytest.approx(-0.4 * (v0 - 30.0))
        else:
            assert a0 == pytest.approx(0.04 * (start_gap2p - 1.0 * v0))
    # speed control closes in from 2.5 s; it is kept below 2 s and given up below 1.5 s
    speed, gap = SUMO_CACC.simulate(row[None], xl, vl, 4.5, 2.0 + 2.5 * v0, v0, DT,
                                    speed_limit_mps=30.0)
    t_g = (gap[0, :-1] - 2.0) / speed[0, :-1]
    speed_law = np.isclose(np.diff(speed[0]) / DT, np.minimum(-0.4 * (speed[0, :-1] - 30.0), 5.0))
    k = int(np.argmax(t_g < 1.5))
    band = (t_g > 1.5) & (t_g < 2.0)
    assert np.sum(band[:k]) > 5 and np.all(speed_law[:k])  # kept on the way in
    assert np.sum(band[k:]) > 5 and not np.any(speed_law[k:])  # gap control kept after


def test_cacc_leaves_gap_control_beyond_2_s_only_with_a_spacing_error_over_1_66_m() -> None:
    """Behind a CACC car driving away (weak gap-closing gains): gap closing, then speed
    control from the first step beyond 2 s.  Beyond 2 s with a spacing error below
    1.66 m (tau 2.8 s) gap control is kept."""
    row = _cacc_row(accel=5.0, gapClosingControlGainGap=0.0005,
                    gapClosingControlGainGapDot=0.005)
    vl = np.full(400, 30.0)
    xl = cf.leader_positions_m(vl, DT, 1000.0)
    kw = dict(speed_limit_mps=36.0, leader_is_cacc=True, leader_decel_mps2=7.5)
    speed, gap = SUMO_CACC.simulate(row[None], xl, vl, 4.5, 2.0 + 1.4 * 25.0, 25.0, DT, **kw)
    v, g2p = speed[0, :-1], gap[0, :-1] - 2.0
    a = np.diff(speed[0]) / DT
    k = int(np.argmax((g2p / v > 2.0) & (g2p - 0.6 * v > 1.66)))
    assert k > 10
    closing = v + 0.0005 * (g2p - 0.6 * v) + 0.005 * (30.0 - v - 0.6 * np.r_[0.0, a[:-1]])
    np.testing.assert_allclose(speed[0, 1:k + 1], closing[:k], atol=1e-12)
    assert a[k] == pytest.approx(-0.4 * (v[k] - 36.0))
    # gap control chosen at step 0 (1.4 s); then the leader is 2.3 s ahead (a jump)
    vl = np.full(3, 20.0)
    xl = cf.leader_positions_m(vl, DT, 1000.0) + np.array([0.0, 0.9 * 20.0, 0.9 * 20.0])
    for tau, law in ((2.8, "collision_avoidance"), (0.6, "speed")):
        row = _cacc_row(tau=tau, accel=5.0, collisionAvoidanceGainGap=0.02,
                        collisionAvoidanceGainGapDot=0.005)
        speed, gap = SUMO_CACC.simulate(row[None], xl, vl, 4.5, 2.0 + 1.4 * 20.0, 20.0, DT,
                                        **{**kw, "speed_limit_mps": 30.0})
        v1, g1 = speed[0, 1], gap[0, 1] - 2.0
        assert g1 / v1 > 2.0 and bool(g1 - tau * v1 > 1.66) == (law == "speed")
        want = (v1 - 0.4 * (v1 - 30.0) * DT if law == "speed" else
                v1 + 0.02 * (g1 - tau * v1) + 0.005 * (20.0 - v1 - tau * (v1 - 20.0) / DT))
        assert speed[0, 2] == pytest.approx(want, abs=1e-12), tau


def test_cacc_acc_law_is_speed_control_at_100_to_120_m_even_after_gap_control() -> None:
    """At 55 m/s the CACC is in gap control with 100-120 m ahead; the ACC law it calls
    there is speed control, as it never stores its own (gap control) choice."""
    row = _cacc_row(accel=3.0, tauCACCToACC=1.9)
    vl = np.full(400, 55.0)
    xl = cf.leader_positions_m(vl, DT, 2000.0)
    speed, gap = SUMO_CACC.simulate(row[None], xl, vl, 4.5, 2.0 + 80.0, 55.0, DT,
                                    speed_limit_mps=61.0)
    g2p = gap[0] - 2.0
    band = np.flatnonzero((g2p[:-1] > 100.0) & (g2p[:-1] < 120.0))
    assert band.size > 50
    a = np.diff(speed[0])[band] / DT
    np.testing.assert_allclose(a, np.minimum(-0.4 * (speed[0, band] - 61.0), 3.0), atol=1e-9)


def test_cacc_on_a_shorter_step_changes_its_speed_by_dt_over_0_1_of_its_law() -> None:
    row = _cacc_row(accel=5.0)
    v0, v_l, e0 = 20.0, 20.3, -1.0
    for dt in (0.1, 0.05, 0.02):
        n = 3
        vl = np.full(n, v_l)
        xl = cf.leader_positions_m(vl, dt, 1000.0)
        speed, _ = SUMO_CACC.simulate(row[None], xl, vl, 4.5, 2.0 + 0.6 * v0 + e0, v0, dt,
                                      speed_limit_mps=36.0, leader_is_cacc=True,
                                      leader_decel_mps2=7.5)
        want = v0 + (dt / 0.1) * (0.45 * e0 + 0.05 * (v_l - v0))
        assert speed[0, 1] == pytest.approx(want, abs=1e-12), dt


def test_cacc_creeping_to_a_standing_leader_snaps_to_a_halt() -> None:
    """SUMO sets next speeds below 0.1 NUMERICAL_EPS dt (1e-5 m/s) to 0."""
    v = np.concatenate([np.full(20, 10.0), np.maximum(10.0 - 2.0 * DT * np.arange(1, 60), 0.0),
                        np.zeros(300)])
    xl = cf.leader_positions_m(v, DT, 500.0)
    speed, gap = SUMO_CACC.simulate(_cacc_row()[None], xl, v, 4.5, 2.0 + 14.0, 10.0, DT,
                                    speed_limit_mps=36.0, leader_is_cacc=True,
                                    leader_decel_mps2=7.5)
    assert np.all(gap > 2.0 - 1e-9) and np.sum(speed[0] == 0.0) > 50
    assert not np.any((speed > 0.0) & (speed < 0.1 * cf.NUMERICAL_EPS * DT))


# ------------------------------------------------------------------ string gain
def test_acc_gain_is_the_per_regime_gamma_of_analysis_string_freq() -> None:
    from analysis.string_freq import SumoGains, sumo_acc_gamma

    row = SUMO_ACC.row_from_vtype({"tau": 1.2, "gapClosingControlGainSpace": 0.1,
                                   "gapClosingControlGainSpeed": 0.5,
                                   "collisionAvoidanceGainSpace": 0.6,
                                   "collisionAvoidanceGainSpeed": 0.3})
    w = np.logspace(-2, 1.4, 50)
    for regime, gains in (("gap_closing", SumoGains(0.1, 0.5)),
                          ("collision_avoidance", SumoGains(0.6, 0.3))):
        ours = SUMO_ACC.gamma(row, 25.0, w, regime=regime)
        theirs = sumo_acc_gamma(w, time_gap_s=1.2, gains=gains, sample_time_s=DT)
        np.testing.assert_allclose(ours, theirs, rtol=1e-12)
    # SUMO's default gains: gap closing string stable from 1.21 s (analysis.string_freq)
    from analysis.string_freq import min_stable_time_gap_sumo

    h_min = min_stable_time_gap_sumo("sumo-acc", "gap_closing")
    for tau, unstable in ((h_min - 0.02, True), (h_min + 0.02, False)):
        peak, f_hz = SUMO_ACC.string_gain(SUMO_ACC.row_from_vtype({"tau": tau}), 25.0)
        assert (peak > 1.0 + 1e-6) is unstable, (tau, peak)
        assert 0.0 < f_hz < 1.0 / (2 * DT)
    with pytest.raises(ConfigError, match="regime"):
        SUMO_ACC.string_gain(row, 25.0, regime="gap_control")


def test_cacc_gain_is_the_per_regime_gamma_of_analysis_string_freq() -> None:
    """Behind a CACC car: `analysis.string_freq.sumo_cacc_gamma` of each regime's gains
    (also on a 0.05 s step, where SUMO scales them); behind any other car: its ACC law
    at tauCACCToACC, `sumo_acc_gamma`."""
    from analysis.string_freq import SumoGains, sumo_acc_gamma, sumo_cacc_gamma

    gains = {"gap_control": (0.3, 0.05), "gap_closing": (0.02, 0.1),
             "collision_avoidance": (0.5, 0.04)}
    row = _cacc_row(tauCACCToACC=1.2, gapControlGainGap=0.3, gapControlGainGapDot=0.05,
                    gapClosingControlGainGap=0.02, gapClosingControlGainGapDot=0.1,
                    collisionAvoidanceGainGap=0.5, collisionAvoidanceGainGapDot=0.04,
                    gapClosingControlGainSpace=0.1, gapClosingControlGainSpeed=0.5)
    w = np.logspace(-2, 1.4, 50)
    for dt in (0.1, 0.05):
        for regime, (k_g, k_d) in gains.items():
            ours = SUMO_CACC.gamma(row, 25.0, w, regime=regime, leader_is_cacc=True, dt_s=dt)
            theirs = sumo_cacc_gamma(w, time_gap_s=0.6, gains=SumoGains(k_g, k_d),
                                     sample_time_s=dt)
            np.testing.assert_allclose(ours, theirs, rtol=1e-12)
    assert SUMO_CACC.string_gain(row, 25.0, leader_is_cacc=True) == SUMO_CACC.string_gain(
        row, 25.0, regime="gap_control", leader_is_cacc=True)
    ours = SUMO_CACC.gamma(row, 25.0, w)  # default: gap closing
    np.testing.assert_allclose(ours, sumo_acc_gamma(w, time_gap_s=1.2, gains=SumoGains(
        0.1, 0.5), sample_time_s=DT), rtol=1e-12)
    for regime, leader_is_cacc in (("gap_control", False), ("speed", True)):
        with pytest.raises(ConfigError, match="regime"):
            SUMO_CACC.string_gain(row, 25.0, regime=regime, leader_is_cacc=leader_is_cacc)


def test_cacc_has_no_string_gain_where_it_leaves_its_linear_law() -> None:
    # beyond 2 s (and tau + 1.66 m / v) the CACC switches to speed control
    with pytest.raises(ConfigError, match="tauCACCToACC: 2.5: above 2 s"):
        SUMO_CACC.string_gain(_cacc_row(tauCACCToACC=2.5), 25.0)
    SUMO_CACC.string_gain(_cacc_row(tauCACCToACC=1.9), 25.0)  # kept gap control: fine
    # a long reaction time behind a lead braking at 9 m/s^2: the safe-speed override binds
    with pytest.raises(ConfigError, match="safe speed"):
        SUMO_CACC.string_gain(_cacc_row(tau=2.5, decel=2.0, tauCACCToACC=1.0), 25.0)


def test_cacc_gain_is_refused_where_its_own_loop_is_unstable_and_it_is() -> None:
    """K_g 0.1, K_d 0.2 at tau 0.9 s: the follower's loop alone has a pole outside the
    unit circle; simulated at a constant leader speed from e = 0, rounding grows into
    a spacing error that its gap-closing regime catches near 0.2 m."""
    row = _cacc_row(tau=0.9, gapControlGainGap=0.1, gapControlGainGapDot=0.2,
                    collisionAvoidanceGainGap=0.1, collisionAvoidanceGainGapDot=0.2)
    with pytest.raises(ConfigError, match="own loop is unstable"):
        SUMO_CACC.string_gain(row, 24.0, leader_is_cacc=True)
    stable = _cacc_row(tau=0.9, gapControlGainGap=0.1, gapControlGainGapDot=0.05,
                       collisionAvoidanceGainGap=0.1, collisionAvoidanceGainGapDot=0.05)
    xl, vl = _constant_leader(24.0, 1200)
    for r, grows in ((row, True), (stable, False)):
        speed, gap = SUMO_CACC.simulate(r[None], xl, vl, 4.5, 2.0 + 0.9 * 24.0, 24.0, DT,
                                        speed_limit_mps=33.0, leader_is_cacc=True,
                                        leader_decel_mps2=7.5)
        e = gap[0] - 2.0 - 0.9 * speed[0]
        assert bool(np.max(np.abs(e)) > 0.1) == grows


@pytest.mark.parametrize("name, row, leader_is_cacc", [
    ("idm", {"tau": 1.0, "minGap": 2.0, "accel": 1.0, "decel": 1.5, "delta": 4.0}, False),
    ("idm", {"tau": 1.6, "minGap": 3.0, "accel": 2.5, "decel": 3.0, "delta": 4.0}, False),
    ("krauss", {"tau": 1.2, "minGap": 2.5, "accel": 2.6, "decel": 4.5}, False),
    ("sumo-acc", {"tau": 1.2, "minGap": 2.0}, False),
    ("sumo-cacc", {**_CACC, "tauCACCToACC": 1.2}, False),  # its ACC law
    # its CACC law, linear across e = 0 with the same gains in gap control and collision
    # avoidance (string unstable: its peak is well above 1)
    ("sumo-cacc", {**_CACC, "gapControlGainGap": 0.3, "gapControlGainGapDot": 0.05,
                   "collisionAvoidanceGainGap": 0.3, "collisionAvoidanceGainGapDot": 0.05},
     True),
    ("sumo-cacc", {**_CACC, "tau": 0.9, "gapControlGainGap": 0.1, "gapControlGainGapDot": 0.05,
                   "collisionAvoidanceGainGap": 0.1, "collisionAvoidanceGainGapDot": 0.05},
     True),
])
def test_string_gain_is_what_a_small_sine_does_in_the_simulation(
        name: str, row: dict, leader_is_cacc: bool) -> None:
    """A leader 0.05 m/s around 24 m/s at the peak frequency of ``|Gamma|``: the
    simulated follower's speed amplitude over the leader's is the peak."""
    model = FOLLOWER_MODELS[name]
    r = model.row_from_vtype(row)
    v0, limit = 24.0, 33.0
    kw = {"leader_is_cacc": True} if leader_is_cacc else {}
    peak, f_hz = model.string_gain(r, v0, speed_limit_mps=limit, **kw)
    f_hz = max(f_hz, 0.02)  # a peak at w -> 0 is 1; measure a low frequency instead
    g = abs(model.gamma(r, v0, np.array([2 * np.pi * f_hz]), speed_limit_mps=limit, **kw)[0])
    periods = 40
    t = np.arange(0.0, periods / f_hz + 200.0, DT)
    amp = 0.05
    vl = v0 + amp * np.sin(2 * np.pi * f_hz * np.clip(t - 200.0, 0.0, None))
    xl = cf.leader_positions_m(vl, DT, 5000.0)
    # start at the equilibrium: settle 200 s at v0 first (the CACC's gap closing is
    # slow: it starts at its e = 0)
    tau, min_gap = (float(r[model.params.index(model.spec(a))]) for a in ("tau", "minGap"))
    gap0 = min_gap + tau * v0 if leader_is_cacc else 60.0
    lead = {"leader_decel_mps2": float(r[model.params.index(model.spec("decel"))])}
    speed, gap = model.simulate(r[None], xl, vl, 4.5, gap0, v0, DT, speed_limit_mps=limit,
                                **kw, **(lead if leader_is_cacc else {}))
    if leader_is_cacc:  # e stays where gap control and collision avoidance hold
        assert np.all(np.abs(gap[0] - min_gap - tau * speed[0]) < 0.2)
    last = t > t[-1] - 10.0 / f_hz
    tt = t[last]
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * tt), np.cos(2 * np.pi * f_hz * tt),
                             np.ones_like(tt)])
    coef, *_ = np.linalg.lstsq(basis, speed[0, last], rcond=None)
    measured = math.hypot(coef[0], coef[1]) / amp
    assert measured == pytest.approx(g, rel=0.02), (name, measured, g, peak)
    assert g <= peak + 1e-9


def test_idm_string_verdicts_follow_the_time_gap_and_the_acceleration() -> None:
    """The IDM of a = 1, b = 1.5 m/s^2 at 10 m/s (limit 33 m/s) is string unstable at a
    short time gap and stable at a long one; a = 0.3 m/s^2 is unstable at both."""
    def peak(tau: float, accel: float) -> float:
        row = IDM.row_from_vtype({"tau": tau, "minGap": 2.0, "accel": accel, "decel": 1.5})
        return IDM.string_gain(row, 10.0, speed_limit_mps=33.0)[0]

    assert peak(0.6, 1.0) > 1.0 + 1e-3
    assert peak(2.5, 1.0) == pytest.approx(1.0, abs=1e-5)
    assert peak(0.6, 0.3) > 1.0 + 1e-3 and peak(2.5, 0.3) > 1.0 + 1e-3


# ------------------------------------------------------------------ rows and vTypes
def test_every_model_has_sumos_attributes_and_bounds_around_its_defaults() -> None:
    from scenarios.config.controllers import CONTROLLERS

    for name, model in FOLLOWER_MODELS.items():
        assert CONTROLLERS[name].sumo_model == model.sumo_model
        assert np.all(model.lower <= model.default) and np.all(model.default <= model.upper)
        attrs = [p.vtype_attr for p in model.params]
        assert attrs[:4] == ["tau", "minGap", "accel", "decel"] and len(set(attrs)) == len(attrs)
        assert all(p.source for p in model.params)
        assert model.spec("decel").upper < cf.EMERGENCY_DECEL_MPS2
    assert KRAUSS.fixed["sigma"] == "0"


def test_vtype_attributes_read_back_as_the_same_doubles() -> None:
    row = IDM.default + np.array([0.1 / 3, 1 / 7, 0.0, 0.3, 0.123456789012345])
    attrs = IDM.vtype_attributes(row)
    assert attrs["carFollowModel"] == "IDM"
    back = [float(attrs[p.vtype_attr]) for p in IDM.params]
    assert back == list(row)
    np.testing.assert_array_equal(IDM.row_from_vtype({k: float(v) for k, v in attrs.items()
                                                      if k not in ("carFollowModel",)}), row)


def test_cacc_vtype_writes_its_fixed_attributes_and_reads_back() -> None:
    row = _cacc_row(tauCACCToACC=1.1 / 3, gapControlGainGapDot=0.1 / 7)
    attrs = SUMO_CACC.vtype_attributes(row)
    assert attrs["carFollowModel"] == "CACC"
    assert {k: attrs[k] for k in ("speedControlGainCACC", "speedControlMinGap",
                                  "collisionAvoidanceOverride", "gapControlGainSpace")} == {
        "speedControlGainCACC": "-0.4", "speedControlMinGap": "1.66",
        "collisionAvoidanceOverride": "2", "gapControlGainSpace": "0.23"}
    back = SUMO_CACC.row_from_vtype({p.vtype_attr: float(attrs[p.vtype_attr])
                                     for p in SUMO_CACC.params})
    np.testing.assert_array_equal(back, row)


def test_rows_outside_their_bounds_or_of_the_wrong_shape_are_one_line_errors() -> None:
    bad = KRAUSS.default.copy()
    bad[0] = 4.0
    with pytest.raises(ConfigError, match=r"params.time_gap_s: 4.0: must be in \[0.3, 3\] s"):
        KRAUSS.vtype_attributes(bad)
    with pytest.raises(ConfigError, match="takes 4 values"):
        KRAUSS.check_row([1.0, 2.0])
    with pytest.raises(ConfigError, match=r"must be \(P, 5\)"):
        IDM.simulate(np.ones((3, 4)), np.zeros(5), np.zeros(5), 4.5, 10.0, 0.0, DT)
    with pytest.raises(KeyError):
        KRAUSS.spec("delta")
