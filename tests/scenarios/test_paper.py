"""Outcome tests of the paper's experiments (`scenarios.experiments.paper`), no SUMO."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from acc_ctrl.linear import EQ18_DEN, EQ18_NUM
from scenarios.cli import main
from scenarios.config.profiles import PAPER_DURATION_S, sample_profile
from scenarios.experiments.paper import PAPER_PROFILE, step_windows

# Decimals Eq. 18 prints for each coefficient (num -74.3, 743; den 150, 1653, 1532, 28.8).
EQ18_NUM_DECIMALS = (1, 0)
EQ18_DEN_DECIMALS = (0, 0, 0, 1)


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
    for ours, printed, dec in zip(tf["num"] + tf["den"], EQ18_NUM + EQ18_DEN,
                                  EQ18_NUM_DECIMALS + EQ18_DEN_DECIMALS, strict=True):
        assert round(ours, dec) == pytest.approx(printed, abs=1e-9)
    assert tf["paper_num"] == list(EQ18_NUM) and tf["paper_den"] == list(EQ18_DEN)
    # MODEL.md's sanity check: ~2.3 % overshoot, slow pole near -0.039 rad/s.
    si = tf["paper_gains_step_info"]
    assert si["ideal_pid_overshoot_pct"] == pytest.approx(2.37, abs=0.05)
    assert si["slow_closed_loop_pole_rad_s"] == pytest.approx(-0.0394, abs=0.001)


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


def test_linear_pid_overshoot_per_step(paper_out: tuple[Path, dict[str, Any]]) -> None:
    lin = paper_out[1]["linear_pid"]
    n = _n_steps()
    assert n == 6
    assert len(lin["overshoot_pct"]) == n and len(lin["step_mps"]) == n
    assert lin["step_mps"] == [1.0, 2.0, 3.0, -5.0, -10.0, 10.0]
    smallest = int(np.argmin(np.abs(lin["step_mps"])))
    # Unit step: 2.3 %; the 2 s reference filter can only lower it; an unstable or
    # badly wired loop would be far outside.
    assert 0.2 < lin["overshoot_pct"][smallest] < 5.0
    # Pade and the exact delay agree on this slow loop.
    exact = paper_out[1]["linear_pid_exact_delay"]["overshoot_pct"]
    assert np.allclose(lin["overshoot_pct"], exact, atol=0.3)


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
    assert pso["reference_cost"] == pytest.approx(pso["cost"], rel=1e-3)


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


def test_tune_full_defaults_is_fast_and_beats_paper_gains(tmp_path: Path) -> None:
    g = _tune(tmp_path / "full")
    assert g["settings"]["n_particles"] == 30 and g["settings"]["n_iterations"] == 100
    assert g["elapsed_s"] < 2.0
    assert g["cost"] < g["paper_gains_cost"]
    assert g["reference_cost"] == pytest.approx(g["cost"], rel=1e-3)
    assert (tmp_path / "full" / "convergence.png").stat().st_size > 0
