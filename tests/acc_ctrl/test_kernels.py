"""The compiled steps (acc_ctrl._kernels) against the numpy code they stand in for, to the
last bit.

CI sets ``HEV_ACC_REQUIRE_KERNELS=1``: there the extension must have been built (a
missing compiler would otherwise only make the runs slower, silently).
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from acc_ctrl import kernels as kernels_mod
from acc_ctrl.params import PAPER_VEHICLE
from acc_ctrl.plant import HevPlant

KERNELS = kernels_mod.kernels_module()
needs_kernels = pytest.mark.skipif(KERNELS is None and not os.environ.get(
    "HEV_ACC_REQUIRE_KERNELS"), reason="acc_ctrl._kernels is not built")

#: The plant's state after a step: what the co-simulation and the tests read.
STATE = ("speed_mps", "position_m", "traction_force_n", "accel_mps2", "saturated",
         "u_delayed", "force_cmd_n")


def test_kernels_are_built_where_required() -> None:
    if os.environ.get("HEV_ACC_REQUIRE_KERNELS"):
        assert KERNELS is not None, ("acc_ctrl._kernels did not build (a C compiler?) or "
                                     "is older than acc_ctrl/kernels.py (pip install -e .)")


def test_a_build_of_another_version_is_not_used(monkeypatch: pytest.MonkeyPatch) -> None:
    """A compiled module left from another source (its VERSION differs) is not called:
    the numpy code runs instead of a kernel with other arguments."""
    import types

    import acc_ctrl

    stale = types.ModuleType("acc_ctrl._kernels")
    stale.VERSION = kernels_mod.KERNELS_VERSION - 1
    monkeypatch.setitem(__import__("sys").modules, "acc_ctrl._kernels", stale)
    monkeypatch.setattr(acc_ctrl, "_kernels", stale, raising=False)
    assert kernels_mod.kernels_module() is None
    stale.VERSION = kernels_mod.KERNELS_VERSION
    assert kernels_mod.kernels_module() is stale


def _pair(params, n, substep_s, monkeypatch):  # the compiled plant and the numpy one
    compiled = HevPlant(params, n, substep_s=substep_s)
    with monkeypatch.context() as m:
        m.setenv(kernels_mod.KERNELS_ENV_VAR, "0")
        reference = HevPlant(params, n, substep_s=substep_s)
    assert compiled._kernel is not None and reference._kernel is None
    return compiled, reference


def _same(a: HevPlant, b: HevPlant, where: str) -> None:
    for name in STATE:
        x, y = getattr(a, name), getattr(b, name)
        assert np.array_equal(x, y), f"{name} differs {where}: {x} != {y}"


@needs_kernels
@pytest.mark.parametrize("wind", [0.0, 1])
@pytest.mark.parametrize("substep_s", [0.1, 0.02])
def test_plant_substep_is_the_numpy_substep_to_the_last_bit(
        monkeypatch: pytest.MonkeyPatch, wind: float, substep_s: float) -> None:
    """Per-vehicle parameters, delays of several lengths, hard braking to a stop inside a
    sub-step (and held there), the power, traction and brake limits clipping, grades
    both ways, a headwind: every state array equal after every step."""
    rng = np.random.default_rng(7)
    n = 9
    params = PAPER_VEHICLE.replace(
        mass_kg=rng.uniform(1200.0, 2200.0, n), equivalent_mass_kg=rng.uniform(1250.0, 2300.0, n),
        actuator_lag_s=rng.uniform(0.2, 1.5, n),
        actuator_delay_s=substep_s * rng.integers(0, 4, n),
        max_power_w=rng.uniform(30e3, 90e3, n),
        headwind_mps=wind * rng.uniform(-4.0, 4.0, n))
    compiled, reference = _pair(params, n, substep_s, monkeypatch)
    v0 = rng.uniform(0.0, 30.0, n)
    grade0 = rng.uniform(-0.06, 0.06, n)
    compiled.reset(v0, grade0)
    reference.reset(v0, grade0)
    clipped = stopped = 0
    for k in range(300):
        u = rng.normal(0.0, 8.0, n)  # |C1 u| beyond the limits now and then
        u[k % n] = -40.0  # full braking for one car at a time: stops inside sub-steps
        grade = rng.uniform(-0.08, 0.08, n)
        compiled.step(u, grade, 0.1)
        reference.step(u, grade, 0.1)
        _same(compiled, reference, f"at step {k}")
        clipped += int(compiled.saturated.sum())
        stopped += int(np.count_nonzero(compiled.speed_mps == 0.0))
    assert clipped > 50 and stopped > 20  # both branches were taken


@needs_kernels
def test_plant_substep_follows_a_grade_function(monkeypatch: pytest.MonkeyPatch) -> None:
    """``grade_fn`` (the grade under the car at every sub-step) and a scalar ``u``."""
    compiled, reference = _pair(PAPER_VEHICLE, 3, 0.01, monkeypatch)

    def road(x):
        return 0.05 * np.sin(x / 40.0)

    for p in (compiled, reference):
        p.reset(np.array([5.0, 15.0, 25.0]), road(np.zeros(3)))
    for k in range(200):
        u = 3.0 * np.sin(k / 9.0)
        compiled.step(u, None, 0.1, grade_fn=road)
        reference.step(u, None, 0.1, grade_fn=road)
        _same(compiled, reference, f"at step {k}")


@needs_kernels
def test_plant_kernel_refuses_arrays_it_cannot_bind() -> None:
    good = {name: np.zeros(3) for name in (
        "speed_mps", "position_m", "traction_force_n", "force_cmd_n", "static_n", "gain",
        "inv_meq", "drag_per_meq", "headwind_mps", "lag_decay", "lag_decay_half", "brake_u",
        "max_power_w", "max_traction_force_n")}
    good["saturated"] = np.zeros(3, bool)
    KERNELS.PlantKernel(good, 3, False, 0.1, 0.1, 0.05, 0.1 / 6)
    for name, bad in (("gain", np.zeros(4)), ("saturated", np.zeros(3)),
                      ("speed_mps", np.zeros(6)[::2]), ("inv_meq", np.zeros(3, np.float32))):
        with pytest.raises(ValueError, match=name):
            KERNELS.PlantKernel({**good, name: bad}, 3, False, 0.1, 0.1, 0.05, 0.1 / 6)
    with pytest.raises(KeyError, match="lag_decay"):
        KERNELS.PlantKernel({k: v for k, v in good.items() if k != "lag_decay"}, 3, False,
                            0.1, 0.1, 0.05, 0.1 / 6)
    kernel = KERNELS.PlantKernel(good, 3, False, 0.1, 0.1, 0.05, 0.1 / 6)
    with pytest.raises(ValueError, match="u_delayed"):
        kernel.substep(np.zeros(2), True)


def _step_both(controllers, states, obs, k: int, fields) -> list:
    """One sample of the compiled and the numpy controller; their u and the named
    fields of their states must be equal.  Returns the two new states."""
    (u1, s1), (u2, s2) = (ctl.step(obs, st, 0.1)
                          for ctl, st in zip(controllers, states, strict=True))
    assert np.array_equal(u1, u2), f"u at sample {k}"
    for name in fields:
        assert np.array_equal(getattr(s1, name), getattr(s2, name)), f"{name} at {k}"
    return [s1, s2]


def _pid_pair(params, monkeypatch):  # the compiled PID and the numpy one
    from acc_ctrl.pid import PidController

    compiled = PidController(params)
    with monkeypatch.context() as m:
        m.setenv(kernels_mod.KERNELS_ENV_VAR, "0")
        reference = PidController(params)
    assert compiled._kernel is not None and reference._kernel is None
    return compiled, reference


@needs_kernels
@pytest.mark.parametrize("anti_windup", ["clamping", "none"])
@pytest.mark.parametrize("derivative_on", ["measurement", "error"])
@pytest.mark.parametrize("per_vehicle", [False, True])
def test_pid_sample_is_the_numpy_sample_to_the_last_bit(
        monkeypatch: pytest.MonkeyPatch, anti_windup: str, derivative_on: str,
        per_vehicle: bool) -> None:
    """Scalar and per-vehicle gains and limits, the output clipped both ways with the
    integral clamped (or not): u and every state array equal after every sample."""
    from acc_ctrl.controller import Observation
    from acc_ctrl.pid import PAPER_PID

    rng = np.random.default_rng(5)
    n = 7

    def gain(x: float):
        return rng.uniform(0.5, 1.5, n) * x if per_vehicle else x

    params = dataclasses.replace(
        PAPER_PID,
        kp=gain(PAPER_PID.kp), ki=gain(PAPER_PID.ki), kd=gain(PAPER_PID.kd + 0.3),
        derivative_filter_s=gain(0.05), u_min=-rng.uniform(2.0, 6.0, n),
        u_max=rng.uniform(2.0, 6.0, n) if per_vehicle else 4.0,
        derivative_on=derivative_on, anti_windup=anti_windup)
    compiled, reference = _pid_pair(params, monkeypatch)
    v = rng.uniform(5.0, 25.0, n)
    obs = Observation.simple(v, v + 1.0)
    states = [pid.reset(n, obs) for pid in (compiled, reference)]
    clipped = 0
    for k in range(400):
        v = v + rng.normal(0.0, 0.3, n)
        obs = Observation.simple(v, v + rng.normal(0.0, 3.0, n))
        states = _step_both((compiled, reference), states, obs, k, (
            "integral", "derivative", "prev_input", "has_prev", "saturated"))
        clipped += int(states[0].saturated.sum())
    assert clipped > 100


@needs_kernels
@pytest.mark.parametrize("per_ego", [False, True])
@pytest.mark.parametrize("feedforward", [False, True])
def test_acc_law_is_the_numpy_law_to_the_last_bit(per_ego: bool, feedforward: bool) -> None:
    """Leaders near, far, beyond the radar's range and none (an infinite gap), speeds at
    standstill, the step's set speed binding, the comfort limits clipping, V2V held or
    not: the three outputs equal to `acc_law`'s."""
    from acc_ctrl.spacing import AccParams, SpacingPolicy
    from scenarios.cosim.control import AccLaw, acc_law

    rng = np.random.default_rng(9)
    n = 11

    def per(x: float, spread: float):
        return x * rng.uniform(1.0 - spread, 1.0 + spread, n) if per_ego else x

    policy = SpacingPolicy(standstill_gap_m=per(2.0, 0.3), time_gap_s=per(1.4, 0.3))
    params = AccParams(set_speed_mps=1e6, radar_range_m=150.0,
                       gap_gain_per_s=per(0.25, 0.4), speed_gain=per(0.9, 0.1),
                       v2v_accel_gain_s=per(0.6, 0.2) if feedforward else 0.0,
                       accel_min_mps2=-3.0, accel_max_mps2=2.0)
    law = AccLaw((policy, params), n)
    assert law._kernel is not None
    modes = set()
    for k in range(300):
        gap = rng.uniform(-2.0, 200.0, n)
        gap[k % n] = np.inf
        lead = rng.random(n) > 0.1
        v = np.maximum(rng.normal(15.0, 10.0, n), 0.0)
        v[(k + 3) % n] = 0.0
        args = (gap, v + rng.normal(0.0, 4.0, n), rng.normal(0.0, 2.0, n), lead, v,
                rng.normal(0.0, 1.5, n), float(rng.uniform(10.0, 35.0)),
                float(rng.normal(0.0, 0.3)))
        ff = rng.random(n) > 0.4 if feedforward else None
        got = law(*args, feedforward_on=ff)
        want = acc_law((policy, params), *args, feedforward_on=ff)
        for name, x, y in zip(("v_ref", "a_ref", "mode"), got, want, strict=True):
            assert x.dtype == y.dtype and np.array_equal(x, y), f"{name} at {k}: {x} != {y}"
        modes.update(got[2].tolist())
        assert got[1].min() >= -3.0 and got[1].max() <= 2.0
    assert modes == {True, False}


@needs_kernels
def test_pid_gains_from_a_table_column_take_the_compiled_sample(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Gains given as columns of a (candidates, 3) table (not contiguous, as the paper's
    tuner passes them) and a scalar limit: the compiled sample runs and equals numpy's."""
    from acc_ctrl.controller import Observation
    from acc_ctrl.pid import PAPER_PID

    table = np.array([[0.9, 0.05, 0.1], [1.4, 0.2, 0.0], [2.0, 0.1, 0.4]])
    params = dataclasses.replace(PAPER_PID, kp=table[:, 0], ki=table[:, 1], kd=table[:, 2])
    compiled, reference = _pid_pair(params, monkeypatch)
    calls = []
    kernel = compiled._kernel
    monkeypatch.setattr(compiled, "_kernel", lambda *a: calls.append(1) or kernel(*a))
    v = np.array([10.0, 20.0, 30.0])
    obs = Observation.simple(v, v + np.array([2.0, -3.0, 0.5]))
    s1, s2 = compiled.reset(3, obs), reference.reset(3, obs)
    for _ in range(50):
        (u1, s1), (u2, s2) = compiled.step(obs, s1, 0.1), reference.step(obs, s2, 0.1)
        assert np.array_equal(u1, u2) and np.array_equal(s1.integral, s2.integral)
    assert len(calls) == 50


@needs_kernels
@pytest.mark.parametrize(("update_s", "latency_s", "bias"), [
    (0.1, 0.1, 0.0), (0.2, 0.0, 0.0), (0.3, 0.3, 0.4)])
@pytest.mark.parametrize("noisy", [True, False])
def test_radar_report_is_the_numpy_report_to_the_last_bit(
        monkeypatch: pytest.MonkeyPatch, update_s: float, latency_s: float, bias: float,
        noisy: bool) -> None:
    """Cycles longer than a step (held reports), latency, bias, noise from the same
    seed, leaders lost (an infinite gap, out of the beam), found again and jumping (a
    cut-in: a new track): every report and the track count equal after every step."""
    from acc_ctrl.radar import Radar, RadarParams

    params = RadarParams(range_noise_m=0.1 if noisy else 0.0,
                         range_rate_noise_mps=0.05 if noisy else 0.0, range_bias_m=bias,
                         range_rate_bias_mps=-0.5 * bias, update_period_s=update_s,
                         latency_s=latency_s, field_of_view_deg=20.0)
    n = 8
    compiled = Radar(params, n, 0.1, np.random.default_rng(3))
    with monkeypatch.context() as m:
        m.setenv(kernels_mod.KERNELS_ENV_VAR, "0")
        reference = Radar(params, n, 0.1, np.random.default_rng(3))
    assert compiled._kernels is not None and reference._kernels is None
    rng = np.random.default_rng(4)
    gap = rng.uniform(10.0, 80.0, n)
    for k in range(400):
        gap = gap + rng.normal(0.0, 0.5, n)
        gap[rng.random(n) < 0.03] *= 0.4  # a cut-in: the range jumps
        shown = gap.copy()
        shown[rng.random(n) < 0.05] = np.inf  # lost for a step
        bearing = rng.normal(0.0, 0.12, n)  # out of the beam now and then
        v = rng.uniform(5.0, 30.0, n)
        rel = rng.normal(0.0, 2.0, n)
        for radar in (compiled, reference):
            radar.step(k, shown, rel, bearing, v)
        for name in ("gap_m", "seen", "range_rate_mps", "leader_speed_mps",
                     "leader_accel_mps2"):
            x, y = getattr(compiled, name), getattr(reference, name)
            assert np.array_equal(x, y), f"{name} at step {k}: {x} != {y}"
        assert compiled.new_tracks == reference.new_tracks
    assert compiled.new_tracks > n + 10  # tracks were lost and started again


@needs_kernels
@pytest.mark.parametrize("accel_source", ["model", "measured"])
@pytest.mark.parametrize("grade_filter_s", [0.0, 0.7])
@pytest.mark.parametrize("per_vehicle", [False, True])
def test_smc_sample_is_the_numpy_sample_to_the_last_bit(
        monkeypatch: pytest.MonkeyPatch, accel_source: str, grade_filter_s: float,
        per_vehicle: bool) -> None:
    """The law with the model's or the measured acceleration, the grade filter on a
    preview (or the grade as observed), per-vehicle masses and lags, the switching term
    inside and outside its boundary layer, u clipped both ways: u and the state equal."""
    from acc_ctrl.controller import Observation
    from acc_ctrl.smc import SmcController, SmcParams

    rng = np.random.default_rng(8)
    n = 9
    veh = PAPER_VEHICLE.replace(
        mass_kg=rng.uniform(1300.0, 2000.0, n), equivalent_mass_kg=rng.uniform(1350.0, 2100.0, n),
        actuator_lag_s=rng.uniform(0.3, 1.2, n)) if per_vehicle else PAPER_VEHICLE
    params = SmcParams(eta_n_per_s=300.0, grade_filter_s=grade_filter_s,
                       accel_source=accel_source, u_min=-4.0, u_max=4.0)
    compiled = SmcController(params, veh)
    with monkeypatch.context() as m:
        m.setenv(kernels_mod.KERNELS_ENV_VAR, "0")
        reference = SmcController(params, veh)
    assert compiled._kernel is not None and reference._kernel is None
    states = [ctl.reset(n) for ctl in (compiled, reference)]
    clipped = 0
    for k in range(300):
        v = rng.uniform(0.0, 30.0, n)
        grade = rng.uniform(-0.07, 0.07, n)
        obs = Observation(
            speed_mps=v, desired_speed_mps=v + rng.normal(0.0, 2.0, n),
            desired_accel_mps2=rng.normal(0.0, 1.0, n), desired_jerk_mps3=rng.normal(0.0, 1.0, n),
            traction_force_n=rng.normal(0.0, 2500.0, n), accel_mps2=rng.normal(0.0, 1.0, n),
            grade_rad=grade, grade_rate_radps=rng.normal(0.0, 0.01, n),
            grade_preview_rad=grade + rng.normal(0.0, 0.005, n))
        states = _step_both((compiled, reference), states, obs, k, (
            "s1_mps", "s2_n", "x2d_n", "saturated", "grade_rad"))
        clipped += int(states[0].saturated.sum())
    assert clipped > 50


@needs_kernels
@pytest.mark.parametrize("tube", [False, True])
@pytest.mark.parametrize("per_ego", [False, True])
def test_shaper_step_is_the_numpy_step_to_the_last_bit(
        monkeypatch: pytest.MonkeyPatch, tube: bool, per_ego: bool) -> None:
    """Demands inside and outside the envelope (acceleration, deceleration, jerk over
    the window), noisy demands inside the band, the catch-up tube holding the demand
    for cars that lag it, per-ego acceleration limits and bands: every output and the
    passed flags equal after every step."""
    from acc_ctrl.spacing import DemandShaper, IsoEnvelope

    rng = np.random.default_rng(12)
    n = 10
    kw = dict(fraction=0.75, jerk_fraction=0.6, accel_fraction=0.8,
              band_mps=rng.uniform(0.0, 0.3, n) if per_ego else 0.1,
              catch_up_gain_per_s=0.5 if tube else None,
              accel_max_mps2=rng.uniform(1.0, 2.0, n) if per_ego else None)
    compiled = DemandShaper(IsoEnvelope(), **kw)
    with monkeypatch.context() as m:
        m.setenv(kernels_mod.KERNELS_ENV_VAR, "0")
        reference = DemandShaper(IsoEnvelope(), **kw)
    assert compiled._kernel is not None and reference._kernel is None
    v_law = rng.uniform(5.0, 30.0, n)
    speed = v_law.copy()
    shaped = 0
    for k in range(400):
        a_law = rng.normal(0.0, 1.5, n) + (4.0 if k % 97 == 5 else 0.0)
        v_law = np.maximum(v_law + a_law * 0.1 + rng.normal(0.0, 0.05, n), 0.0)
        speed = np.maximum(speed + rng.normal(0.0, 0.3, n), 0.0)
        got = compiled.shape(v_law, a_law, speed, 0.1)
        want = reference.shape(v_law, a_law, speed, 0.1)
        for name, x, y in zip(("v", "a", "jerk"), got, want, strict=True):
            assert np.array_equal(x, y), f"{name} at step {k}"
        assert np.array_equal(compiled.passed, reference.passed)
        shaped += int(np.count_nonzero(~compiled.passed))
    assert shaped > 200  # the envelope and the band were at work


@needs_kernels
def test_swing_reversal_scan_is_the_numpy_scan(monkeypatch: pytest.MonkeyPatch) -> None:
    """ISO 15622's reversals with a swing (`analysis.iso15622`), compiled and numpy, on
    signals with NaNs, masks with breaks, a strided (non-contiguous) input: the same
    rates, to the last bit."""
    from analysis.iso15622 import control_swing_reversals_per_s

    rng = np.random.default_rng(21)
    t = np.arange(600) * 0.1
    for trial in range(6):
        u = np.cumsum(rng.normal(0.0, 0.08, (600, 14)), axis=0)
        u[rng.random(u.shape) < 0.01] = np.nan
        mask = rng.random(u.shape) > 0.02 if trial % 2 else None
        view = np.repeat(u, 2, axis=1)[:, ::2]  # the same values, strided
        got = control_swing_reversals_per_s(t, view, mask, swing_u=0.1 + 0.05 * trial)
        with monkeypatch.context() as m:
            m.setenv(kernels_mod.KERNELS_ENV_VAR, "0")
            want = control_swing_reversals_per_s(t, u, mask, swing_u=0.1 + 0.05 * trial)
        assert np.array_equal(got, want, equal_nan=True), trial
        assert np.nansum(got) > 0
