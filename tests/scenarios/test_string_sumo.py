"""String stability in SUMO against the frequency-domain analysis (short runs).

Every run: 5 egos behind the sinusoidal SUMO lead of ``platoon_sine`` (25 +- 1 m/s),
no background traffic, no recording, 120 s simulated (a few seconds of wall time).
The lead's sine goes through a 1 s filter: started bare, its acceleration jumps from
0 to ``A w`` (0.94 m/s^2 at 0.15 Hz), an infinite jerk that the ISO 15622 envelope of
the ACC law (``[ego.iso15622]``, jerk limited) follows with a lag and a catch-up, a
large-signal effect outside the linear analysis that lifts the first link's
time-domain L2 gain over the whole run above 1 (measured 1.06 at h = 3 s; 0.73 with
the filter or without the envelope).  The filtered lead's jerk stays inside the
envelope, so the envelope is the identity there and the linear analysis applies.

Tolerances
----------
* Analytic vs empirical ``|Gamma(j w0)|``: 3 %.  The sampled model of
  `analysis.string_freq` is the exact linearisation of the co-simulation (ZOH plant,
  SUMO's Euler positions, backward-difference accelerations), so what is left is the
  plant's nonlinearity (quadratic drag over +-1 m/s: its slope changes by +-4 %, which
  moves |Gamma| by a fraction of that at second order), the grade of the bundled road
  (a disturbance common to all cars, small at the excitation frequency after a fit over
  several periods) and the start transient of the sine inside the fitted window.
  Measured: below 0.7 %.  The continuous form differs from the sampled one by up to 2 %
  for the SMC at 0.08 Hz, so it is not the one tested here.  Behind the radar (the
  default) the model has the radar's latency, cycle and acceleration filter; its noise
  is not in a linear gain, and the sine fit at w0 averages it out (it spreads the
  pairs' gains by about 1 %).
* Confirmation of the minimum time gap: SUMO runs at 0.75 h_min (unstable) and
  1.25 h_min (stable), with the lead excited at the controller's |Gamma| peak
  frequency; the analytic |Gamma(j w0)| there is about 1.07 and 0.91, far enough from 1
  that the 3 % model error above cannot flip the verdict.  Closer than +-25 % the
  margin shrinks with the distance to h_min (|Gamma| - 1 is linear in h - h_min), and
  at +-10 % it is about as large as the error budget.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.string_freq import gamma_frequency_response, gamma_peak, min_stable_time_gap
from scenarios.config.controllers import controller_params, loop_kwargs
from scenarios.config.schema import apply_overrides, bundled_scenario_path, load_scenario
from scenarios.experiments.string_study import empirical_gains, settled_start_s

pytestmark = pytest.mark.sumo

N_EGOS = 5
DURATION_S = 120.0


def _scenario(controller: str, h: float, freq_hz: float):
    sc = load_scenario(bundled_scenario_path("platoon_sine"))
    return apply_overrides(sc, {
        "ego.controller": controller, "ego.count": N_EGOS, "ego.time_gap_s": h,
        "background.count": 0, "background.vehicles_per_hour": 0.0,
        "simulation.duration_s": DURATION_S, "lead.profile.frequency_hz": freq_hz,
        "lead.profile.filter_time_s": 1.0,
        # The ISO 15622 envelope on (the default): inside its limits it is the
        # identity, the radar's noise included, so the law is the one analysed.
        "output.recording": False, "output.plots": False,
    })


def _run(sc, out: Path) -> tuple[dict, dict]:
    from scenarios.outputs.writer import run_to_dir

    metrics = run_to_dir(sc, out, progress=False, recording=False)
    assert metrics["complete"], metrics.get("error")
    assert not metrics["collision_events"]
    df = pd.read_parquet(out / "timeseries.parquet")
    order = ["lead"] + [f"ego{i}" for i in range(N_EGOS)]
    emp = empirical_gains(df, order, sc.lead.profile.frequency_hz, settled_start_s(sc))
    return metrics, emp


def _analytic(sc, h: float, freq_hz: float) -> float:
    g = gamma_frequency_response(controller_params(sc), 2 * np.pi * freq_hz, time_gap_s=h,
                                 sample_time_s=sc.simulation.step_length_s, **loop_kwargs(sc))
    return float(np.abs(g[0]))


SENSORS = {"radar": {}, "ideal": {"ego.sensor.kind": "ideal"},
           "slow-radar": {"ego.sensor.update_period_s": 0.3, "ego.sensor.latency_s": 0.2},
           "tracker": {"ego.sensor.estimator": "tracker"},
           "slow-tracker": {"ego.sensor.estimator": "tracker", "ego.sensor.update_period_s": 0.3,
                            "ego.sensor.latency_s": 0.2}}


@pytest.mark.parametrize(("controller", "sensor", "h"), [
    ("pid", "radar", 1.5), ("smc", "radar", 1.5), ("pid", "ideal", 1.5), ("smc", "ideal", 1.5),
    ("smc", "slow-radar", 2.5), ("smc", "tracker", 2.5), ("pid", "tracker", 1.5),
    ("smc", "slow-tracker", 2.5)])
def test_empirical_gain_matches_analysis(controller: str, sensor: str, h: float,
                                         tmp_path: Path) -> None:
    """Behind the default radar (noise on: the sine fit at w0), the ideal sensor, and a
    radar with a 0.3 s cycle (its hold in the model: its component at w0).

    Measured median pair gain / analytic: radar PID 1.034 / 1.027, SMC 1.097 / 1.097
    (pairs 1.090-1.102: the noise; without it 1.0967-1.0969); ideal PID 0.997 / 0.991,
    SMC 0.910 / 0.909; 0.3 s cycle and 0.2 s latency, SMC at h = 2.5 s: 0.958 / 0.952
    (pairs 0.946-0.971).  The object tracker (``estimator = "tracker"``): SMC at 2.5 s
    0.818 / 0.820 (pairs 0.801-0.840), PID at 1.5 s 1.030 / 1.023 (1.023-1.040); with
    the 0.3 s cycle and 0.2 s latency, SMC at 2.5 s, 0.853 / 0.844 but the pairs
    scatter 0.833-0.886 (the slow tracker's noise lies nearer w0), so there the pairs
    get 6 %.
    """
    f_hz = 0.08
    sc = apply_overrides(_scenario(controller, h, f_hz), SENSORS[sensor])
    _, emp = _run(sc, tmp_path / "run")
    analytic = _analytic(sc, h, f_hz)
    assert emp["median_gain"] == pytest.approx(analytic, rel=0.03)
    # every pair, not only the median (identical followers)
    pair_tol = 0.06 if sensor == "slow-tracker" else 0.03
    for p in emp["pairs"]:
        assert p["gain"] == pytest.approx(analytic, rel=pair_tol)


def test_time_domain_gains_on_both_sides_of_one(tmp_path: Path) -> None:
    """SMC, excited near its |Gamma| peak: h = 3 s is not amplified, h = 0.9 s is.

    (Below h ~ 0.8 s SUMO refuses to insert the string at 25 m/s: the egos' vType keeps
    SUMO's default tau = 1 s for its insertion check.)
    """
    f_hz = 0.15
    # the oracle sensor, set explicitly: behind the radar |Gamma(j w0)| at 0.9 s is 1.375
    # per vehicle, the string's tail saturates (pair gains 1.38 ... 1.01) and its last
    # pair's verdict rightly disagrees with the linear analysis
    ideal = {"ego.sensor.kind": "ideal"}
    stable, _ = _run(apply_overrides(_scenario("smc", 3.0, f_hz), ideal), tmp_path / "big")
    unstable, _ = _run(apply_overrides(_scenario("smc", 0.9, f_hz), ideal), tmp_path / "small")
    big, small = stable["string_stability"], unstable["string_stability"]
    assert big["l2_gain_max"] < 1.0 and small["l2_gain_max"] > 1.0
    # one frequency shows amplification, never string stability
    assert big["verdict"] == "not_amplified_at_f0" and big["string_stable"] is None
    assert small["verdict"] == "amplified" and small["string_stable"] is False
    assert big["method"] == small["method"] == "sine_fit"
    assert big["agrees_with_analysis"] and small["agrees_with_analysis"]


@pytest.mark.parametrize(("controller", "sensor"),
                         [("pid", "radar"), ("smc", "radar"), ("smc", "tracker")])
def test_min_stable_time_gap_confirmed_in_sumo(controller: str, sensor: str,
                                               tmp_path: Path) -> None:
    sc0 = apply_overrides(_scenario(controller, 1.5, 0.1), SENSORS[sensor])
    kw = loop_kwargs(sc0)
    params = controller_params(sc0)
    dt = sc0.simulation.step_length_s
    h_min = min_stable_time_gap(params, sample_time_s=dt, **kw)
    # excite where |Gamma| peaks just below h_min (the most sensitive frequency)
    w_peak = gamma_peak(params, time_gap_s=0.75 * h_min, sample_time_s=dt, **kw)[1]
    f_hz = round(w_peak / (2 * np.pi), 3)
    below, above = 0.75 * h_min, 1.25 * h_min
    _, emp_lo = _run(apply_overrides(_scenario(controller, below, f_hz), SENSORS[sensor]),
                     tmp_path / "below")
    _, emp_hi = _run(apply_overrides(_scenario(controller, above, f_hz), SENSORS[sensor]),
                     tmp_path / "above")
    assert _analytic(sc0, below, f_hz) > 1.03 and _analytic(sc0, above, f_hz) < 0.97
    assert emp_lo["median_gain"] > 1.0 and emp_lo["min_gain"] > 1.0
    assert emp_hi["median_gain"] < 1.0 and emp_hi["max_gain"] < 1.0
