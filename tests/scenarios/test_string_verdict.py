"""One string-stability criterion: run, sweep and study verdicts against the analysis.

The verdicts come from `analysis.string_stability.string_verdict` (through
`scenarios.experiments.string_model.run_verdict`, which metrics.json's
``string_stability`` is); these tests run real SUMO strings.
"""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path

import numpy as np
import pytest

from analysis.string_freq import gamma_frequency_response
from scenarios import cli
from scenarios.config.catalog import sweep_path
from scenarios.config.controllers import controller_params, loop_kwargs
from scenarios.config.schema import apply_overrides, bundled_scenario_path, load_scenario
from scenarios.experiments import sweep as sw


def _analytic_at(sc, freq_hz: float) -> float:
    g = gamma_frequency_response(controller_params(sc), 2 * math.pi * freq_hz,
                                 time_gap_s=sc.ego.time_gap_s,
                                 sample_time_s=sc.simulation.step_length_s, **loop_kwargs(sc))
    return float(np.abs(g[0]))


#: The bundled sweep's verdicts at 1.0 and 2.0 s behind each sensor.  Behind the
#: default radar the SMC at 2.0 s sits at |Gamma(j w0)| = 0.998 (its peak, 1.045 near
#: 0.128 Hz, is unstable): within the radar's spread of 1, so the run can only say
#: marginal.  The ideal rows are those measured with the oracle sensor.
SWEEP_EXPECTED = {
    "radar": {("pid", 1.0): "amplified", ("pid", 2.0): "not_amplified_at_f0",
              ("smc", 1.0): "amplified", ("smc", 2.0): "marginal"},
    "ideal": {("pid", 1.0): "amplified", ("pid", 2.0): "not_amplified_at_f0",
              ("smc", 1.0): "amplified", ("smc", 2.0): "not_amplified_at_f0"},
}


@pytest.mark.sumo
@pytest.mark.parametrize("sensor", ["radar", "ideal"])
def test_bundled_sweep_verdicts_agree_with_the_analysis_at_its_excitation(
        tmp_path: Path, sensor: str) -> None:
    """Four runs of ``sweeps/time_gap.toml`` (PID and SMC at 1.0 and 2.0 s), as the sweep
    runs them (`_run_here`, the summary's flat metrics), behind the default radar and,
    with ``ego.sensor.kind = "ideal"`` set explicitly, behind the oracle sensor.

    The case of issue 13: the PID at 2.0 s was called unstable (L2 gain 1.007 over the
    whole record against 1 + 0.001) where |Gamma(j w0)| = 0.897 (ideal; 0.926 behind
    the radar).  Behind the oracle the SMC at 1.0 s sits at |Gamma(j w0)| = 1.0075,
    outside its spread (0.0036 for 37.5 s: the SMC knows the road's grade): amplified.
    Every verdict agrees with the analysis at the sweep's excitation, with the spread
    of the run's sensor.
    """
    from scenarios.config.schema import scenario_from_dict

    spec = sw.load_sweep(sweep_path("time_gap"))
    runs = [r for r in sw.expand_runs(spec) if r.params["ego.time_gap_s"] in (1.0, 2.0)]
    assert len(runs) == 4
    expected = SWEEP_EXPECTED[sensor]
    for run in runs:
        assert run.scenario is not None
        scen = dict(run.scenario)
        if sensor == "ideal":  # the oracle, set explicitly (the default is the radar)
            scen["ego"] = {**scen["ego"], "sensor": {**scen["ego"]["sensor"], "kind": "ideal"}}
        out = sw._run_here({"scenario": scen, "run_dir": str(tmp_path / run.key)})
        assert out["ok"] and out["complete"], out
        m = out["metrics"]
        sc = scenario_from_dict(scen, base_dir=scen.get("base_dir", "."))
        assert sc.ego.sensor.kind == sensor
        f0 = sc.lead.profile.frequency_hz
        analytic = _analytic_at(sc, f0)
        key = (run.params["ego.controller"], run.params["ego.time_gap_s"])
        assert m["string_stability.method"] == "sine_fit"
        assert m["string_stability.analytic_gain"] == pytest.approx(analytic, rel=1e-9)
        assert m["string_stability.verdict"] == expected[key], (key, m)
        assert m["string_stability.agrees_with_analysis"] is True
        # the agreement, checked here by hand against the spread of the run's sensor
        gain, spread = m["string_stability.gain_max"], m["string_stability.spread"]
        if m["string_stability.verdict"] == "amplified":
            assert gain > 1 + spread and analytic > 1
        elif m["string_stability.verdict"] == "marginal":
            assert abs(gain - 1) <= spread and abs(analytic - 1) <= 2 * spread
        else:
            assert gain < 1 - spread and analytic < 1
        assert m["string_stability.string_stable"] is (
            False if m["string_stability.verdict"] == "amplified" else None)
    ideal_pid = apply_overrides(load_scenario(spec.base_path), {
        "ego.controller": "pid", "ego.time_gap_s": 2.0, "ego.sensor.kind": "ideal"})
    assert _analytic_at(ideal_pid, 0.08) == pytest.approx(0.897, abs=1e-3)


@pytest.mark.sumo
@pytest.mark.parametrize(("sensor", "h", "duration_s", "verdict"), [
    ("ideal", 1.0, 200.0, "amplified"),
    ("ideal", 2.0, 200.0, "string_stable"),
    ("radar", 1.5, 200.0, "amplified"),
    ("radar", 3.0, 300.0, "string_stable"),
])
def test_a_multisine_run_can_prove_string_stability(sensor: str, h: float, duration_s: float,
                                                    verdict: str) -> None:
    """SMC, 3 egos behind the bundled multisine (0.02-0.25 Hz), 200 s (a 110 s window)
    or 300 s (210 s).

    Behind the oracle sensor (``ego.sensor.kind = "ideal"``, set explicitly; boundary
    1.47 s): at 2.0 s the analytic peak is the neutral |Gamma(0)| = 1 and every
    component is attenuated (0.82-0.91): string stable.  At 1.0 s the peak, 1.108 near
    0.19 Hz, lies between the components 0.16 and 0.2 Hz, which show it.  Behind the
    default radar (boundary 2.21 s; its spread for the multisine is 0.047 for 110 s
    and 0.026 for 210 s, several times the oracle's): at 1.5 s the peak, 1.17 near
    0.136 Hz, lies between the components; at 3.0 s every component is attenuated
    (0.75-0.86), which 200 s cannot tell from 1 at the rolled-off 0.25 Hz component
    (its spread scaled by 0.3 m/s over its amplitude) and 300 s can: string stable.
    """
    from scenarios import run

    res = run("platoon_multisine", overrides={"ego.count": 3, "ego.time_gap_s": h,
                                               "simulation.duration_s": duration_s,
                                               "background.count": 0,
                                               "background.vehicles_per_hour": 0.0,
                                               "ego.sensor.kind": sensor})
    ss = res.metrics["string_stability"]
    assert ss["sensor"] == sensor
    assert ss["method"] == "multisine_fit" and ss["verdict"] == verdict
    assert ss["agrees_with_analysis"] is True
    assert ss["string_stable"] is (verdict == "string_stable")
    analytic = np.array(ss["analytic"]["gain_at_excitation"])
    for row, spreads in zip(ss["pair_gains"], ss["pair_spreads"], strict=True):
        assert np.all(np.abs(np.array(row) - analytic) <= np.array(spreads))
    if verdict == "string_stable":
        assert ss["analytic"]["peak"] <= 1.0 + 1e-9
    else:
        f = np.array(ss["excitation_hz"])
        assert f.min() <= ss["analytic"]["peak_hz"] <= f.max()


@pytest.mark.parametrize(("override", "field", "reason"), [
    ("lead.profile.frequencies_hz=[0.1, 0.05]", "lead.profile.frequencies_hz",
     "must increase strictly"),
    ("lead.profile.frequencies_hz=[]", "lead.profile.frequencies_hz",
     "needs at least one frequency"),
    ("lead.profile.amplitude_mps=10.0", "lead.profile.amplitude_mps", "no reversing"),
    ("lead.profile.frequencies_hz=[0.0, 0.1]", "lead.profile.frequencies_hz[0]",
     "must be in [0.0001, 5.0]"),
    ("lead.profile.frequency_hz=0.1", "lead.profile.frequency_hz",
     "does not apply to kind 'multisine'"),
])
def test_bad_multisine_is_one_line(tmp_path: Path, override: str, field: str,
                                   reason: str) -> None:
    key, value = override.split("=", 1)
    text = bundled_scenario_path("platoon_multisine").read_text()
    section, name = key.rsplit(".", 1)
    assert section == "lead.profile"
    lines = [ln for ln in text.splitlines() if not ln.startswith(f"{name} =")]
    at = lines.index("[lead.profile]") + 1
    lines.insert(at, f"{name} = {value}")
    path = tmp_path / "bad.toml"
    path.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = cli.main(["run", str(path), "--out", str(out)])
    assert code == cli.EXIT_BAD_INPUT and so.getvalue() == ""
    err = se.getvalue().splitlines()
    assert len(err) == 1 and err[0].startswith(f"hev-acc: error: {field}: "), err
    assert reason in err[0] and "Traceback" not in se.getvalue()
    assert not out.exists()


def test_multisine_starts_smoothly_and_stays_within_its_peak() -> None:
    from scenarios.config.multisine import multisine_components, multisine_peak_mps
    from scenarios.config.profiles import sample_profile

    sc = load_scenario(bundled_scenario_path("platoon_multisine"))
    p = sc.lead.profile
    t = np.arange(0.0, 300.0, 0.1)
    prof = sample_profile(p, t)
    assert np.all(prof.speed_mps[t <= p.start_s] == p.speed_mps)  # no jump at the start
    dev = np.abs(prof.speed_mps - p.speed_mps)
    assert dev.max() <= multisine_peak_mps(p) + 1e-9
    f, amp, phase = multisine_components(p)
    # Schroeder's phases, the 1/f roll-off above 0.1 Hz: the peak well below the sum
    k = np.arange(1, f.size + 1)
    np.testing.assert_allclose(phase, -np.pi * k * (k - 1) / f.size)
    np.testing.assert_allclose(amp, p.amplitude_mps * np.minimum(1.0, 0.1 / f))
    assert multisine_peak_mps(p) < 0.8 * 2 * amp.sum()
    # the slope is the derivative of the speed
    np.testing.assert_allclose(np.gradient(prof.speed_mps, t)[200:-1], prof.accel_mps2[200:-1],
                               atol=2e-3)


@pytest.mark.sumo
@pytest.mark.parametrize(("ctrl", "sensor", "h", "peak", "at_f0", "peak_hz"), [
    ("pid", "ideal", 1.5, 1.018, 0.991, 0.0445),
    ("smc", "radar", 2.0, 1.045, 0.998, 0.128),
])
def test_the_study_reports_the_runs_verdict_beside_the_analysis(
        ctrl: str, sensor: str, h: float, peak: float, at_f0: float, peak_hz: float) -> None:
    """``hev-acc string-stability``: a time gap where the 0.08 Hz sine sees a gain below
    1 and the peak off the excitation is unstable: the analysis says unstable, the run
    can only say marginal.  The PID at 1.5 s behind the oracle sensor (set explicitly;
    its spread for a 37.5 s window is 0.042), the SMC at 2.0 s behind the default
    radar (below its 2.21 s boundary; the radar's spread)."""
    from scenarios.experiments.string_study import format_report, string_stability_study

    sc = apply_overrides(load_scenario(bundled_scenario_path("platoon_sine")), {
        "ego.controller": ctrl, "ego.count": 3, "simulation.duration_s": 90.0,
        "background.count": 0, "background.vehicles_per_hour": 0.0,
        "ego.sensor.kind": sensor})
    report = string_stability_study(sc, None, time_gaps_s=[h])
    key = f"{h:.3f}"
    ana = report["analysis"]["time_gaps"][key]["sampled"]
    assert ana["peak"] == pytest.approx(peak, abs=1e-3) and not ana["stable"]
    assert ana["gain_at_excitation"] == pytest.approx(at_f0, abs=1e-3)
    assert ana["omega_peak_rad_s"] / (2 * math.pi) == pytest.approx(peak_hz, abs=1e-3)
    rv = report["sumo"][key]["verdict"]
    assert rv["sensor"] == sensor
    assert rv["verdict"] == "marginal" and rv["string_stable"] is None
    assert rv["agrees_with_analysis"] is True
    text = format_report(report)
    assert "UNSTABLE" in text and "marginal" in text
