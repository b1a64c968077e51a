"""String-stability verdicts on synthetic strings with known filters."""

from __future__ import annotations

import control
import numpy as np
import pandas as pd
import pytest

from acc_ctrl.errors import ConfigError
from analysis.string_stability import (
    DEFAULT_TOL,
    empirical_gain_at_frequency,
    gamma_magnitude,
    is_string_stable,
    time_domain_string_stability,
)

V0_MPS = 20.0
FREQ_HZ = 0.2
OMEGA = 2 * np.pi * FREQ_HZ
FIRST_ORDER = control.tf([1.0], [0.5, 1.0])  # |G(j w)| = 0.847 at 0.2 Hz
ZETA = 0.2
RESONANT = control.tf([OMEGA**2], [1.0, 2 * ZETA * OMEGA, OMEGA**2])  # |G(j w_n)| = 2.5


def _string(filter_tf: control.TransferFunction, n: int, t: np.ndarray, lead: np.ndarray):
    """Each follower's speed is its predecessor's passed through ``filter_tf``."""
    speeds = [lead]
    for _ in range(n - 1):
        dv = np.asarray(control.forced_response(filter_tf, t, speeds[-1] - V0_MPS).outputs)
        speeds.append(dv.ravel() + V0_MPS)
    ids = [f"veh_{k}" for k in range(n)]
    frames = []
    for k, (vid, v) in enumerate(zip(ids, speeds, strict=True)):
        # spacing error proportional to the speed error (constant time gap 1.5 s)
        gap = np.full_like(t, np.nan) if k == 0 else 30.0 + 1.5 * (v - V0_MPS)
        frames.append(pd.DataFrame({"time_s": t, "vehicle": vid, "speed_mps": v,
                                    "gap_m": gap, "desired_gap_m": 30.0}))
    return pd.concat(frames, ignore_index=True), ids, speeds


@pytest.fixture(scope="module")
def t_sine() -> np.ndarray:
    return np.arange(0.0, 300.0, 0.02)


def _lead_sine(t: np.ndarray) -> np.ndarray:
    return V0_MPS + 1.0 * np.sin(OMEGA * t)


@pytest.mark.parametrize("filter_tf,stable", [(FIRST_ORDER, True), (RESONANT, False)])
def test_verdict_and_gains_match_analytic(t_sine, filter_tf, stable) -> None:
    df, ids, speeds = _string(filter_tf, 4, t_sine, _lead_sine(t_sine))
    expected = float(np.abs(filter_tf(1j * OMEGA)))
    # skip the start-up transient (decay rate zeta * w_n = 0.25 1/s -> e^-25 after 100 s)
    res = time_domain_string_stability(df, ids, speed_reference="mean", t_start_s=100.0)
    assert res["string_stable"] is stable
    assert (res["l2_gain_max"] < 1.0) is stable
    assert len(res["pairs"]) == 3
    for p in res["pairs"]:
        # settled window of 200 s = 40 periods: norms of a pure sine, 1 % tolerance
        assert p["l2_gain"] == pytest.approx(expected, rel=1e-2)
        assert p["linf_gain"] == pytest.approx(expected, rel=1e-2)
    assert np.isnan(res["pairs"][0]["spacing_l2_gain"])  # the lead has no gap
    for p in res["pairs"][1:]:
        assert p["spacing_l2_gain"] == pytest.approx(expected, rel=1e-2)
    # least-squares sine fit: 0.1 % tolerance
    for k in range(1, 4):
        g = empirical_gain_at_frequency(t_sine, speeds[k - 1], speeds[k], FREQ_HZ)
        assert g == pytest.approx(expected, rel=1e-3)
    g, ph = empirical_gain_at_frequency(t_sine, speeds[0], speeds[1], FREQ_HZ,
                                        t_settled_s=150.0, return_phase=True)
    assert ph == pytest.approx(float(np.angle(filter_tf(1j * OMEGA))), abs=1e-3)


def test_analytic_gamma_agrees() -> None:
    w = np.logspace(-2, 1, 2000)
    mag, peak, w_peak = gamma_magnitude(FIRST_ORDER, w)
    assert peak == pytest.approx(1.0, abs=1e-3) and w_peak == w[0]
    assert is_string_stable(mag)
    mag, peak, w_peak = gamma_magnitude(RESONANT, w)
    assert peak == pytest.approx(1 / (2 * ZETA * np.sqrt(1 - ZETA**2)), rel=1e-3)
    assert w_peak == pytest.approx(OMEGA * np.sqrt(1 - 2 * ZETA**2), rel=5e-3)
    assert not is_string_stable(mag)
    assert mag[0] == pytest.approx(1.0, abs=1e-3)
    with pytest.raises(ConfigError):
        gamma_magnitude(FIRST_ORDER, np.array([-1.0]))


def test_delayed_copy_is_neutral_within_default_tol() -> None:
    t = np.arange(0.0, 60.0, 0.1)
    pulse = V0_MPS - 2.0 * np.exp(-0.5 * ((t - 10.0) / 2.0) ** 2)  # braking pulse
    ids = ["lead", "f1", "f2"]
    frames = [pd.DataFrame({"time_s": t, "vehicle": vid,
                            "speed_mps": np.interp(t - 1.0 * k, t, pulse)})
              for k, vid in enumerate(ids)]
    res = time_domain_string_stability(pd.concat(frames), ids)
    assert res["l2_gain_max"] == pytest.approx(1.0, abs=DEFAULT_TOL / 10)
    assert res["string_stable"]
    assert np.isnan(res["spacing_l2_gain_max"])  # no gap columns


def test_step_needs_final_reference_and_linf() -> None:
    t = np.arange(0.0, 60.0, 0.05)
    lead = np.where(t < 5.0, V0_MPS, V0_MPS + 2.0)
    df, ids, _ = _string(FIRST_ORDER, 3, t, lead)
    res = time_domain_string_stability(df, ids, speed_reference="final", criterion="linf")
    assert res["linf_gain_max"] == pytest.approx(1.0, abs=1e-6)  # no overshoot
    assert res["string_stable"]
    df, ids, _ = _string(RESONANT, 3, t, lead)
    res = time_domain_string_stability(df, ids, speed_reference="final", criterion="linf")
    # 52 % overshoot of f1 stays under the 2 m/s offset; f2 (cascade) overshoots past it
    assert res["linf_gain_max"] > 1.05
    assert not res["string_stable"]


def test_rejects_bad_input() -> None:
    df = pd.DataFrame({"time_s": [0.0, 1.0], "vehicle": ["a", "a"], "speed_mps": [1.0, 2.0]})
    with pytest.raises(ConfigError, match="order"):
        time_domain_string_stability(df, ["a"])
    with pytest.raises(ConfigError, match="not in df"):
        time_domain_string_stability(df, ["a", "b"])
    with pytest.raises(ConfigError, match="criterion"):
        time_domain_string_stability(df, ["a", "a"], criterion="h2")  # type: ignore[arg-type]
