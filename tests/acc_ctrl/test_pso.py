"""PSO tuner: determinism, beats random search, batch vs python-control.

The batch (modal) cost and python-control's `reference_cost` agree to 5e-13 relative on
every candidate measured (paper gains 3e-13, 105 random stable gains 5e-13, the tuned
gains 2e-13); tolerance 1e-9.  How long a tune takes is `benchmarks/bench_pso.py`'s
question, not a test's.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from acc_ctrl.errors import ConfigError
from acc_ctrl.pso import (
    FitnessConfig,
    PsoConfig,
    batch_cost,
    default_plant_coefficients,
    default_plant_tf,
    exact_cost,
    expm_taylor,
    random_search,
    reference_cost,
    tune_pid,
)

PAPER_GAINS = np.array([2.14, 0.08, 1.81])


def test_default_plant_is_eq_18():
    h = default_plant_tf()
    s = control.tf("s")
    factored = 743 * (1 - 0.1 * s) / ((s + 1) * (0.1 * s + 1) * (1500 * s + 28.8))
    printed = control.tf([-74.3, 743.0], [150.0, 1653.0, 1532.0, 28.8])  # rounded in the paper
    w = np.logspace(-3, 2, 50)
    np.testing.assert_allclose(h(1j * w), factored(1j * w), rtol=1e-12)
    np.testing.assert_allclose(h(1j * w), printed(1j * w), rtol=1e-3)


def test_paper_gains_batch_equals_reference_and_step_info():
    fit = FitnessConfig()
    b = batch_cost(PAPER_GAINS[None, :], fit)[0]
    r = reference_cost(PAPER_GAINS, fit)
    assert b == pytest.approx(r, rel=1e-9)  # measured 3e-13
    # the settling term agrees with python-control's step_info (MODEL.md: ~5.6 s)
    kp, ki, kd = PAPER_GAINS
    c = control.tf([kp * 0.01 + kd, kp + ki * 0.01, ki], [0.01, 1.0, 0.0])
    info = control.step_info(control.feedback(c * fit.plant_tf(), 1), T=fit.time_grid_s)
    fit_ts = FitnessConfig(w1=0.0, w2=1.0)
    assert batch_cost(PAPER_GAINS[None, :], fit_ts)[0] == pytest.approx(
        info["SettlingTime"], abs=fit.dt_s
    )
    assert info["Overshoot"] == pytest.approx(2.3, abs=0.1)


@pytest.mark.parametrize("derivative_on, tf_s", [("error", 0.01), ("error", 0.0),
                                                 ("measurement", 0.01)])
def test_batch_equals_reference_random_stable_gains(derivative_on, tf_s):
    fit = FitnessConfig(derivative_on=derivative_on, derivative_filter_s=tf_s)
    rng = np.random.default_rng(7)
    gains = rng.random((40, 3)) * [10.0, 2.0, 10.0]
    b = batch_cost(gains, fit)
    ref = np.array([reference_cost(g, fit) for g in gains])
    ok = ref < fit.penalty_cost
    assert ok.sum() >= 10  # enough stable, settling candidates
    np.testing.assert_allclose(b[ok], ref[ok], rtol=1e-9)  # measured 5e-13
    np.testing.assert_array_equal(b[~ok], ref[~ok])  # same penalties


def test_grid_cost_converged_in_dt():
    """The default grid resolves the continuous cost: a 10x finer grid moves it < 0.1 %."""
    for g in (PAPER_GAINS, np.array([4.71, 0.089, 5.21])):
        coarse = batch_cost(g[None], FitnessConfig())[0]
        fine = batch_cost(g[None], FitnessConfig(dt_s=0.002))[0]
        assert abs(coarse - fine) < 1e-3 * fine


def test_unstable_gets_finite_penalty():
    fit = FitnessConfig()
    c = batch_cost(np.array([[10.0, 2.0, 0.0], [0.0, 0.0, 0.0]]), fit)
    assert np.all(c == fit.penalty_cost) and np.all(np.isfinite(c))


def test_deterministic_for_seed():
    cfg = PsoConfig(n_iterations=20, seed=3)
    a, b = tune_pid(cfg), tune_pid(cfg)
    np.testing.assert_array_equal(a.gains, b.gains)
    np.testing.assert_array_equal(a.history, b.history)
    assert np.all(np.diff(a.history) <= 0.0)  # best-so-far never gets worse
    assert a.n_evaluations == 30 + 20 * (30 + cfg.n_chaos)


def test_beats_random_search_on_equal_budget():
    pso_costs, rs_costs = [], []
    for seed in range(5):
        cfg = PsoConfig(n_iterations=40, seed=seed)
        res = tune_pid(cfg)
        pso_costs.append(res.cost)
        rs_costs.append(random_search(res.n_evaluations, cfg).cost)
    assert np.median(pso_costs) < np.median(rs_costs)


def test_full_default_tune_matches_reference():
    res = tune_pid()
    assert res.n_evaluations == 30 + 100 * 40
    assert len(res.history) == 101 and res.elapsed_s > 0.0
    ref = reference_cost(res.gains)
    assert res.cost == pytest.approx(ref, rel=1e-9)  # measured 2e-13
    assert res.cost < reference_cost(PAPER_GAINS)  # the paper's gains are feasible points


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(chaos_z0=(0.25, 0.3, 0.6)), "chaos_z0[0]"),
        (dict(upper=(10.0, 0.0, 10.0)), "upper[1]"),
        (dict(n_particles=1), "n_particles"),
        (dict(v_max_frac=0.0), "v_max_frac"),
    ],
)
def test_bad_config(kwargs, field):
    with pytest.raises(ConfigError) as info:
        PsoConfig(**kwargs)
    assert info.value.field == field


def test_bad_fitness():
    with pytest.raises(ConfigError) as info:
        FitnessConfig(plant=control.tf([1.0, 0.0], [1.0, 1.0]))
    assert info.value.field == "plant"
    with pytest.raises(ConfigError) as info:
        FitnessConfig(derivative_filter_s=-1.0)
    assert info.value.field == "derivative_filter_s"


@pytest.mark.parametrize("derivative_on", ["error", "measurement"])
def test_exact_cost_equals_batch_cost_and_flags_unstable(derivative_on):
    """The state-space check (`exact_cost`) against the modal batch cost."""
    fit = FitnessConfig(derivative_on=derivative_on)
    rng = np.random.default_rng(11)
    gains = rng.random((12, 3)) * [10.0, 2.0, 10.0]
    batch = batch_cost(gains, fit)
    exact = np.array([exact_cost(g, fit) for g in gains])
    np.testing.assert_allclose(exact, batch, rtol=1e-9)
    assert exact_cost([-5.0, 0.1, 0.0], fit) == fit.penalty_cost  # negative Kp: unstable


def test_plant_given_as_coefficients_or_transfer_function():
    num, den = default_plant_coefficients()
    a = FitnessConfig(plant=(num, den))
    b = FitnessConfig(plant=default_plant_tf())
    c = FitnessConfig()
    for f in (a, b):
        np.testing.assert_allclose(f.plant_coefficients()[1], c.plant_coefficients()[1])
        assert batch_cost(PAPER_GAINS[None, :], f)[0] == batch_cost(PAPER_GAINS[None, :], c)[0]
    with pytest.raises(ConfigError, match="strictly proper"):
        FitnessConfig(plant=([1.0, 2.0], [1.0, 3.0]))
    with pytest.raises(ConfigError, match="plant"):
        FitnessConfig(plant="H")


def test_expm_taylor_equals_scipy():
    import scipy.linalg

    rng = np.random.default_rng(3)
    # norms from 1e-3 to ~40: the tuner's A dt (poles to -100 rad/s, dt 0.02 s) is ~2-10
    for scale in (1e-3, 0.3, 5.0, 10.0):
        a = rng.normal(size=(4, 4)) * scale
        a -= np.eye(4) * 2.0 * scale  # mostly stable, as the loops it serves
        want = scipy.linalg.expm(a)
        np.testing.assert_allclose(expm_taylor(a), want, rtol=1e-10,
                                   atol=1e-12 * np.abs(want).max())
    # the tuner's own matrix: the closed loop of the paper's gains, one grid step
    fit = FitnessConfig()
    assert exact_cost(PAPER_GAINS, fit) == pytest.approx(reference_cost(PAPER_GAINS, fit),
                                                         rel=1e-9)


def test_batch_cost_reuses_its_buffers_without_changing_a_value():
    # The batch reuses its large arrays between calls and costs every row of the modal
    # grid, then keeps the usable ones.  Its costs must be, bit for bit, those of the
    # usable rows costed alone from a fresh grid (the way before the buffers), whatever
    # the shapes of the calls before; and each candidate's cost the one it has alone in
    # a batch (to rounding: batched eigenvalues and products round per batch size).
    from acc_ctrl import pso

    rng = np.random.default_rng(7)
    gains = rng.uniform([-2.0, -1.0, -2.0], [20.0, 5.0, 20.0], (60, 3))
    gains[5] = [1.0, 0.5, -3.0]  # unstable
    gains[9] = [np.nan, 0.1, 1.0]  # not finite
    fit = FitnessConfig()
    alone = np.array([batch_cost(g[None, :])[0] for g in gains])
    assert alone[5] == fit.penalty_cost and alone[9] == fit.penalty_cost
    assert (alone < fit.penalty_cost).sum() > 20  # most of them are costed
    first = {n: batch_cost(gains[:n]) for n in (60, 17, 3)}
    for n in (3, 60, 17, 60, 3):
        np.testing.assert_array_equal(batch_cost(gains[:n]), first[n])
        np.testing.assert_allclose(first[n], alone[:n], rtol=1e-12)
    polys = pso._closed_loop_polys(fit)
    g = gains[np.isfinite(gains).all(axis=1)]
    p = polys.p0[None, :] + g @ polys.p_gain
    q = polys.q0[None, :] + g[:, 2:3] * polys.q_kd[None, :]
    err, ill, poles = pso._modal_errors(p, q, fit.time_grid_s)
    use = np.all(poles.real < 0.0, axis=1) & ~ill
    fresh = pso._grid_cost(fit.time_grid_s, np.array(err[use]), fit)
    np.testing.assert_array_equal(batch_cost(g)[use], fresh)
