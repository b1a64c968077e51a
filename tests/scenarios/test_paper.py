"""Outcome tests of the paper's experiments (`scenarios.experiments.paper`), no SUMO.

Expected values come from references built here, not from the code's output: Eq. 18 from
MODEL.md's coefficients, and python-control (`step_info`, `poles`, `forced_response`) on
that transfer function with a PID written out in this file.  Tolerances sit a little
above the measured agreement, which is given next to each.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import control
import numpy as np
import pytest

from acc_ctrl.linear import EQ18_DEN, EQ18_NUM
from acc_ctrl.pso import reference_cost
from scenarios.cli import main
from scenarios.config.profiles import PAPER_DURATION_S, sample_profile
from scenarios.experiments.paper import PAPER_PROFILE, step_windows

# MODEL.md Sec. 5, Eq. 18 at 20 m/s: 743 (1 - 0.1 s) / ((s + 1)(0.1 s + 1)(1500 s + 28.8))
# multiplied out, and as the paper prints it (rounded), with the decimals it prints.
EQ18_NUM_EXACT = (-74.3, 743.0)
EQ18_DEN_EXACT = (150.0, 1652.88, 1531.68, 28.8)
EQ18_NUM_PRINTED = (-74.3, 743.0)
EQ18_DEN_PRINTED = (150.0, 1653.0, 1532.0, 28.8)
EQ18_NUM_DECIMALS = (1, 0)
EQ18_DEN_DECIMALS = (0, 0, 0, 1)
# The paper's PSO optimum (MODEL.md Sec. 6) and the experiment's derivative filter.
KP, KI, KD = 2.14, 0.08, 1.81
TF_S = 0.01


def _h_eq18() -> control.TransferFunction:
    return control.tf(list(EQ18_NUM_EXACT), list(EQ18_DEN_EXACT))


def _pid_filtered() -> control.TransferFunction:
    """Kp + Ki/s + Kd s/(Tf s + 1), derivative on the error (the paper's Fig. 5)."""
    return control.tf([KP, KI], [1.0, 0.0]) + control.tf([KD, 0.0], [TF_S, 1.0])


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("paper") / "out"
    assert main(["paper", "--out", str(out), "--quick"]) == 0
    return out, json.loads((out / "paper.json").read_text())


def _n_steps() -> int:
    t = np.arange(0.0, PAPER_DURATION_S + 0.005, 0.01)
    return len(step_windows(sample_profile(PAPER_PROFILE, t), PAPER_DURATION_S))


def test_transfer_function_equals_eq18(paper_out: tuple[Path, dict[str, Any]]) -> None:
    tf = paper_out[1]["transfer_function_20mps"]
    assert len(tf["num"]) == 2 and len(tf["den"]) == 4
    # ours vs MODEL.md multiplied out: measured 1.1e-16 relative (28.799999999999997)
    np.testing.assert_allclose(tf["num"], EQ18_NUM_EXACT, rtol=1e-12)
    np.testing.assert_allclose(tf["den"], EQ18_DEN_EXACT, rtol=1e-12)
    for ours, printed, dec in zip(tf["num"] + tf["den"], EQ18_NUM_PRINTED + EQ18_DEN_PRINTED,
                                  EQ18_NUM_DECIMALS + EQ18_DEN_DECIMALS, strict=True):
        assert round(ours, dec) == pytest.approx(printed, abs=1e-9)
    assert tf["matches_printed_rounding"] is True
    assert tuple(EQ18_NUM) == EQ18_NUM_PRINTED and tuple(EQ18_DEN) == EQ18_DEN_PRINTED
    assert tf["paper_num"] == list(EQ18_NUM_PRINTED)
    assert tf["paper_den"] == list(EQ18_DEN_PRINTED)
    # plant poles -1/T, -2/tau (Pade), -2 c_d v0 / M = -0.0192 rad/s: measured 1e-15
    np.testing.assert_allclose(tf["plant_poles_rad_s"], np.sort(_h_eq18().poles().real),
                               rtol=1e-12)


def test_paper_gains_step_info_equals_python_control_on_eq18(
    paper_out: tuple[Path, dict[str, Any]],
) -> None:
    """Paper gains on Eq. 18: step_info and the slowest closed-loop pole from python-control
    on MODEL.md's coefficients.  Measured agreement: identical (0 difference); 1e-9 allows
    for rounding in another order of operations."""
    si = paper_out[1]["transfer_function_20mps"]["paper_gains_step_info"]
    h = _h_eq18()
    ideal = control.feedback(control.tf([KD, KP, KI], [1.0, 0.0]) * h, 1)
    filt = control.feedback(_pid_filtered() * h, 1)
    ref_ideal, ref_filt = control.step_info(ideal), control.step_info(filt)
    poles = ideal.poles()
    slow = poles[np.argmin(np.abs(poles))]
    assert abs(slow.imag) == 0.0
    assert si["ideal_pid_overshoot_pct"] == pytest.approx(ref_ideal["Overshoot"], rel=1e-9)
    assert si["filtered_pid_overshoot_pct"] == pytest.approx(ref_filt["Overshoot"], rel=1e-9)
    assert si["ideal_pid_settling_time_s"] == pytest.approx(ref_ideal["SettlingTime"], rel=1e-9)
    assert si["slow_closed_loop_pole_rad_s"] == pytest.approx(slow.real, rel=1e-9)
    # MODEL.md's own sanity numbers ("about 2.3 %", "near -0.039 rad/s"), to its precision
    assert ref_ideal["Overshoot"] == pytest.approx(2.3, abs=0.1)
    assert slow.real == pytest.approx(-0.039, abs=0.001)


def test_smc_has_no_overshoot_and_beats_pid(paper_out: tuple[Path, dict[str, Any]]) -> None:
    res = paper_out[1]
    smc = res["nonlinear_smc"]
    pid = res["nonlinear_pid"]
    assert smc["overshoot_pct"] < 1.0
    assert pid["overshoot_pct"] > smc["overshoot_pct"]
    assert pid["overshoot_pct"] == pytest.approx(max(pid["overshoot_pct_per_step"]))
    assert len(pid["overshoot_pct_per_step"]) == len(smc["overshoot_pct_per_step"]) == _n_steps()
    # The cars drove the road, started at 20 m/s, and the road has real hills.
    assert 8000.0 < pid["distance_m"] < 10000.0
    assert pid["max_abs_grade_pct"] > 3.0


def _overshoot_per_step(t: np.ndarray, y: np.ndarray, steps: list[dict[str, Any]]) -> list[float]:
    """``max((y - v_from) / (v_to - v_from)) - 1`` in % over each step's window, >= 0."""
    out = []
    for st in steps:
        m = (t >= st["t_s"] - 1e-9) & (t < st["window_end_s"] - 1e-9)
        z = (y[m] - st["v_from_mps"]) / (st["v_to_mps"] - st["v_from_mps"])
        out.append(max(float(z.max()) - 1.0, 0.0) * 100.0)
    return out


def test_linear_pid_overshoot_per_step(paper_out: tuple[Path, dict[str, Any]]) -> None:
    """Fig. 7's per-step overshoot equals python-control's response, built here, to the same
    filtered profile, with the overshoot over each step's window computed here.

    * Pade model: Eq. 18 (MODEL.md coefficients) with the filtered PID.  Measured
      agreement: identical (0 difference); tolerance 1e-9 relative.
    * Exact-delay cross-check: MODEL.md's linearised plant (M = 1500 kg, 2 c_d v0 = 28.8
      N s/m, T = 1 s, C1 = 743 N) by ZOH at 0.01 s, a 20-sample delay, the PID by Tustin.
      Measured agreement 7.4e-7 relative (the 23-state loop's realisation: the same loop
      as a product of ``ss`` instead of ``tf`` blocks moves it by 1.6e-6); tolerance 3e-6.
      One delay sample fewer moves the overshoot by 1.8e-4 relative.
    """
    res = paper_out[1]
    lin = res["linear_pid"]
    n = _n_steps()
    assert n == 6
    assert len(lin["overshoot_pct"]) == n and len(lin["step_mps"]) == n
    assert lin["step_mps"] == [1.0, 2.0, 3.0, -5.0, -10.0, 10.0]
    dt = res["settings"]["linear_dt_s"]
    assert dt == 0.01
    t = np.arange(int(round(PAPER_DURATION_S / dt)) + 1) * dt
    r_dev = sample_profile(PAPER_PROFILE, t).speed_mps - 20.0

    def response(loop: Any) -> np.ndarray:
        return 20.0 + np.asarray(control.forced_response(loop, T=t, U=r_dev).outputs).ravel()

    pade = response(control.feedback(_pid_filtered() * _h_eq18(), 1))
    np.testing.assert_allclose(lin["overshoot_pct"], _overshoot_per_step(t, pade, lin["steps"]),
                               rtol=1e-9)
    body = control.ss([[-28.8 / 1500.0, 1.0 / 1500.0], [0.0, -1.0]], [[0.0], [743.0]],
                      [[1.0, 0.0]], [[0.0]])
    delay = control.tf([1.0], [1.0] + [0.0] * 20, dt)
    pid = control.c2d(_pid_filtered(), dt, "tustin")
    exact = response(control.feedback(pid * delay * control.c2d(body, dt, "zoh"), 1))
    exact_ov = res["linear_pid_exact_delay"]["overshoot_pct"]
    np.testing.assert_allclose(exact_ov, _overshoot_per_step(t, exact, lin["steps"]), rtol=3e-6)
    # Pade-1 and the exact 0.2 s delay agree on this slow loop: measured 1.3e-4 percentage
    # points at most.
    np.testing.assert_allclose(lin["overshoot_pct"], exact_ov, rtol=0.0, atol=5e-4)


def test_outputs_and_table(paper_out: tuple[Path, dict[str, Any]]) -> None:
    out, res = paper_out
    for name in ("paper.json", "paper_vs_hevacc.md", "gains.json", "convergence.csv",
                 "fig6_convergence.png", "fig7_linear_pid.png", "fig8_nonlinear_pid.png",
                 "fig9_nonlinear_smc.png"):
        assert (out / name).stat().st_size > 0, name
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no staging left
    table = (out / "paper_vs_hevacc.md").read_text()
    assert "| experiment | paper | hev-acc | agree? | why they differ |" in table
    for row in ("Eq. 18", "PSO tuning", "Linear model + PID, Fig. 7",
                "Nonlinear plant on the road + PID, Fig. 8",
                "Nonlinear plant on the road + SMC, Fig. 9", "225 %"):
        assert row in table, row
    assert res["settings"]["quick"] is True and res["pso"]["n_iterations"] == 15
    assert "quick" in table
    pso = res["pso"]
    assert pso["cost"] <= pso["paper_gains_cost"]
    # batch cost vs python-control's forced_response: measured 6e-14 relative
    assert pso["reference_cost"] == pytest.approx(pso["cost"], rel=1e-9)


def _tune(out: Path, *args: str) -> dict[str, Any]:
    assert main(["tune", "--out", str(out), *args]) == 0
    return json.loads((out / "gains.json").read_text())


def test_tune_is_deterministic(tmp_path: Path) -> None:
    a = _tune(tmp_path / "a", "--iterations", "10", "--seed", "3")
    b = _tune(tmp_path / "b", "--iterations", "10", "--seed", "3")
    assert [a[k] for k in ("kp", "ki", "kd", "cost")] == [b[k] for k in ("kp", "ki", "kd", "cost")]
    rows = (tmp_path / "a" / "convergence.csv").read_text().splitlines()
    assert rows[0] == "iteration,best_cost" and len(rows) == 1 + 11
    costs = [float(r.split(",")[1]) for r in rows[1:]]
    assert costs == sorted(costs, reverse=True)  # best cost never increases


def test_tune_full_defaults_beats_paper_gains(tmp_path: Path) -> None:
    """Full default tune (its time is `benchmarks/bench_pso.py`'s, not a test's)."""
    g = _tune(tmp_path / "full")
    assert g["settings"]["n_particles"] == 30 and g["settings"]["n_iterations"] == 100
    assert g["n_evaluations"] == 30 + 100 * 40
    assert g["elapsed_s"] > 0.0
    assert g["cost"] < g["paper_gains_cost"]
    # batch cost vs exact state-space propagation (the command's own check) and vs
    # python-control's forced_response (the independent one): both about 1e-13 relative
    assert "state-space" in g["reference_cost_note"]
    assert g["reference_cost"] == pytest.approx(g["cost"], rel=1e-9)
    gains = np.array([g["kp"], g["ki"], g["kd"]])
    assert reference_cost(gains) == pytest.approx(g["cost"], rel=1e-9)
    assert (tmp_path / "full" / "convergence.png").stat().st_size > 0


def test_tune_command_does_not_import_python_control(tmp_path: Path) -> None:
    """`hev-acc tune` stays fast: python-control and scipy (about 1 s of imports) are not
    loaded, nor, with its output worker (two CPUs), matplotlib: the worker draws."""
    code = ("import os, sys; os.sched_getaffinity = lambda _pid: {0, 1}; "
            "from scenarios.cli import main; "
            f"rc = main(['tune', '--out', {str(tmp_path / 't')!r}, '--iterations', '2', '-q']); "
            "print(rc, sorted(m for m in ('control', 'scipy', 'matplotlib', 'pandas', "
            "'libsumo', 'scenarios.experiments.paper') if m in sys.modules))")
    env = {**os.environ, "HEV_ACC_OUTPUT_WORKER": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env).stdout.split()
    assert out == ["0", "[]"]
    assert (tmp_path / "t" / "convergence.png").read_bytes()[:4] == b"\x89PNG"
