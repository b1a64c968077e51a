"""``hev-acc calibrate`` and what it stands on: per-ego parameters in a scenario, the
numpy follower bank against SUMO, the speed gain in Gamma, the multi-swarm PSO, the
recovery of planted parameters, and ``replay --calibration``'s mapping by car.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from acc_ctrl.errors import ConfigError
from acc_ctrl.pso import PsoConfig, swarm_minimise, swarms_minimise
from scenarios import cli
from scenarios.config.schema import apply_overrides, scenario_from_dict, vehicle_params
from scenarios.replay.bank import HEV_PARAMS, run_bank
from scenarios.replay.build import replay_scenario
from scenarios.replay.calibrate import load_calibration, params_for
from scenarios.replay.data import Platoon, read_platoon

DATA = Path(__file__).resolve().parents[2] / "scenarios" / "data" / "openacc"
EXCERPT = DATA / "ASta_040719_platoon8_excerpt.csv"


def _default_row(sc) -> list[float]:
    veh = vehicle_params(sc)
    return [sc.ego.time_gap_s, sc.ego.standstill_gap_m, sc.ego.gap_gain_per_s, 1.0,
            float(veh.actuator_lag_s), float(veh.actuator_delay_s),
            sc.ego.iso15622.accel_max_mps2]


#: A follower unlike the defaults in every parameter.
ROW = [1.1, 3.0, 0.4, 0.7, 0.6, 0.4, 1.2]


# ------------------------------------------------------------------- per-ego parameters
def _with_per_ego(**per_ego: list) -> dict:
    return {"name": "t", "ego": {"count": 2, "controller": "pid", "per_ego": per_ego}}


def test_per_ego_values_reach_the_law_and_the_plant() -> None:
    from scenarios.cosim.control import make_acc
    from scenarios.cosim.routes import ego_vehicle_params

    sc = scenario_from_dict(_with_per_ego(time_gap_s=[1.1, 1.9], speed_gain=[0.5, 1.0],
                                          actuator_delay_s=[0.3, 0.6]))
    policy, acc = make_acc(sc)
    assert np.allclose(policy.desired_gap_m(np.array([10.0, 10.0])), [5 + 11, 5 + 19])
    assert np.allclose(acc.speed_gain, [0.5, 1.0])
    assert float(acc.gap_gain_per_s) == sc.ego.gap_gain_per_s  # not given: the scalar
    veh = ego_vehicle_params(sc, np.random.default_rng(0))
    assert np.allclose(veh.actuator_delay_s, [0.3, 0.6])
    # the file reloads to the same scenario, and without the table nothing is written
    again = scenario_from_dict(sc.to_dict())
    assert again.ego.per_ego == sc.ego.per_ego
    plain = scenario_from_dict({"name": "t"})
    assert "per_ego" not in plain.to_dict()["ego"]


@pytest.mark.parametrize(("per_ego", "controller", "expected"), [
    ({"time_gap_s": [1.2]}, "pid",
     "ego.per_ego.time_gap_s: [1.2]: needs one entry per ego (2), has 1"),
    ({"speed_gain": [0.5, 3.0]}, "pid", "ego.per_ego.speed_gain[1]: 3.0"),
    ({"actuator_delay_s": [0.2, 0.25]}, "pid",
     "ego.per_ego.actuator_delay_s[1]: 0.25: must be a whole multiple of "
     "simulation.plant_substep_s"),
    ({"time_gap_s": [1.2, 1.3]}, "idm", "is a parameter of the HEV plant's egos"),
    ({"accel_max_mps2": [1.0, 2.5]}, "pid",
     "ego.per_ego.accel_max_mps2: [1.0, 2.5]: must be at most ego.iso15622.accel_max_mps2"),
])
def test_per_ego_bad_values_name_the_field(per_ego: dict, controller: str,
                                            expected: str) -> None:
    d = _with_per_ego(**per_ego)
    d["ego"]["controller"] = controller
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(d)
    assert expected in str(exc.value), str(exc.value)


def test_a_string_of_different_laws_has_no_single_gamma() -> None:
    from scenarios.experiments.string_model import analytic_gamma

    same = scenario_from_dict(_with_per_ego(time_gap_s=[1.9, 1.9]))
    other = scenario_from_dict(_with_per_ego(time_gap_s=[1.9, 2.0]))
    ref = scenario_from_dict({"name": "t", "ego": {"count": 2, "controller": "pid",
                                                   "time_gap_s": 1.9}})
    assert analytic_gamma(other) is None
    assert analytic_gamma(same)[1] == pytest.approx(analytic_gamma(ref)[1], rel=1e-12)


# --------------------------------------------------------------------- speed gain in Gamma
def test_speed_gain_in_gamma_matches_the_block_diagram() -> None:
    """The speed gain enters `_gamma` by hand; python-control's interconnection of the
    law's blocks is the independent construction."""
    from analysis.string_freq import gamma_frequency_response, gamma_interconnect

    w = np.logspace(-2, 1, 40)
    for ctl in ("pid", "smc"):
        for kv in (0.0, 0.6, 1.3):
            ours = gamma_frequency_response(ctl, w, time_gap_s=1.4, speed_gain=kv)
            ref = gamma_interconnect(ctl, time_gap_s=1.4, speed_gain=kv)(w)
            assert np.max(np.abs(ours - ref)) < 1e-9, (ctl, kv)
    assert not np.allclose(gamma_frequency_response("pid", w, time_gap_s=1.4, speed_gain=0.6),
                           gamma_frequency_response("pid", w, time_gap_s=1.4))


def _platoon(time_s: np.ndarray, lead_mps: np.ndarray, follower_mps: float,
             gap_m: float) -> Platoon:
    n = time_s.size
    speed = np.column_stack([lead_mps, np.full(n, follower_mps)])
    return Platoon(path="synthetic.csv", layout="processed", time_s=time_s, time0_s=0.0,
                   speed_mps=speed, spacing_m=np.full((n, 1), gap_m), position_m=None,
                   lengths_m=np.array([4.5, 4.5]), type_ids=None, labels="default")


def test_bank_follows_the_sampled_gamma_with_a_speed_gain() -> None:
    """A sinusoidal leader: the bank's steady-state speed amplitude against
    ``|Gamma|`` of `analysis.string_freq` (sampled, ideal sensor) at kv = 0.6."""
    from analysis.string_freq import gamma_frequency_response

    f_hz, amp, v0, dt = 0.05, 0.5, 20.0, 0.1
    t = np.arange(0.0, 400.0 + dt / 2, dt)
    lead = v0 + amp * np.sin(2 * np.pi * f_hz * t)
    row = [1.4, 5.0, 0.25, 0.6, 1.0, 0.2, 2.0]
    pl = _platoon(t, lead, v0, 5.0 + 1.4 * v0)
    sc = replay_scenario(pl, "pid", leader=0, followers=[0 + 1], recording=False)
    d = sc.to_dict()
    d["ego"]["sensor"] = {"kind": "ideal"}  # (the envelope never binds on this sine)
    d["lead"]["profile"]["csv"] = sc.lead.profile.csv
    sc = scenario_from_dict(d, base_dir=sc.base_dir)
    run = run_bank([(sc, np.array([row]))])
    keep = run.time_s >= 200.0  # ten periods settled
    v = run.speed_mps[keep, 0]
    tt = run.time_s[keep]
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * tt), np.cos(2 * np.pi * f_hz * tt),
                             np.ones_like(tt)])
    coef = np.linalg.lstsq(basis, v, rcond=None)[0]
    measured = float(np.hypot(coef[0], coef[1])) / amp
    veh = dataclasses.replace(vehicle_params(sc), actuator_lag_s=1.0, actuator_delay_s=0.2)
    g = gamma_frequency_response("pid", np.array([2 * np.pi * f_hz]), time_gap_s=1.4,
                                 vehicle=veh, v0_mps=v0, gap_gain_per_s=0.25,
                                 speed_gain=0.6, sample_time_s=dt)
    assert measured == pytest.approx(float(np.abs(g[0])), rel=2e-3)
    g1 = gamma_frequency_response("pid", np.array([2 * np.pi * f_hz]), time_gap_s=1.4,
                                  vehicle=veh, v0_mps=v0, gap_gain_per_s=0.25,
                                  sample_time_s=dt)
    assert abs(float(np.abs(g1[0])) - measured) > 1e-2  # kv = 1 would be told apart


# ------------------------------------------------------------------------------- bank
def test_bank_columns_are_independent_followers() -> None:
    """One bank of three rows of two followers = each row run alone."""
    pl = read_platoon(EXCERPT)
    scs = [replay_scenario(pl, "pid", duration_s=40.0, leader=j - 1, followers=[j],
                           recording=False) for j in (1, 3)]
    rows = np.array([ROW, _default_row(scs[0]), [1.6, 6.0, 0.2, 1.0, 1.5, 0.0, 0.8]])
    both = run_bank([(scs[0], rows), (scs[1], rows[:2])])
    assert both.gap_m.shape == (401, 5)
    for col, (sc, row) in enumerate([(scs[0], rows[0]), (scs[0], rows[1]), (scs[0], rows[2]),
                                     (scs[1], rows[0]), (scs[1], rows[1])]):
        alone = run_bank([(sc, row[None, :])])
        assert np.allclose(both.gap_m[:, col], alone.gap_m[:, 0], atol=1e-9), col
        assert np.allclose(both.speed_mps[:, col], alone.speed_mps[:, 0], atol=1e-9), col
    assert np.ptp(both.gap_m[-1, :3]) > 1.0  # the parameters matter


@pytest.mark.sumo
@pytest.mark.parametrize("controller", ["pid", "smc"])
def test_bank_is_the_sumo_replay_of_a_follower(tmp_path: Path, controller: str) -> None:
    """A bank of one particle against the real co-simulation (SUMO, the radar, the
    shaper), with per-ego parameters unlike the defaults: the same numbers."""
    from scenarios.outputs.writer import run_scenario
    from scenarios.replay.run import per_ego_table

    pl = read_platoon(EXCERPT)
    params = dict(zip(HEV_PARAMS, ROW, strict=True))
    sc = replay_scenario(pl, controller, duration_s=60.0, leader=1, followers=[2],
                         recording=False, per_ego=per_ego_table(controller, [params]))
    # a start SUMO rounds (the route file's 3 and 4 decimals): the bank must round alike
    sc = apply_overrides(sc, {"ego.initial_gaps_m": [sc.ego.initial_gaps_m[0] + 3.7e-4],
                              "lead.initial_speed_mps": sc.lead.initial_speed_mps + 4.3e-5})
    bank = run_bank([(sc, np.array([ROW]))])
    res = run_scenario(sc, tmp_path / "o", progress=False)
    ego = res.timeseries[res.timeseries["vehicle"] == "ego0"]
    assert bank.complete and len(ego) == bank.gap_m.shape[0]
    assert np.max(np.abs(ego["gap_m"].to_numpy() - bank.gap_m[:, 0])) < 1e-6
    assert np.max(np.abs(ego["speed_mps"].to_numpy() - bank.speed_mps[:, 0])) < 1e-6


# -------------------------------------------------------------------------------- PSO
def test_swarms_find_their_own_minima_and_one_swarm_is_the_paper_pso() -> None:
    centres = np.array([[0.2, -1.0, 3.0], [2.5, 0.5, -2.0]])

    def cost(x: np.ndarray) -> np.ndarray:  # (S, m, d) -> (S, m)
        return np.sum((x - centres[:, None, :]) ** 2, axis=2)

    lo, hi = np.full((2, 3), -4.0), np.full((2, 3), 4.0)
    res = swarms_minimise(cost, lo, hi, PsoConfig(n_particles=15, n_iterations=60, seed=3))
    for r, c in zip(res, centres, strict=True):
        assert np.allclose(r.gains, c, atol=2e-2) and r.cost < 1e-3
        assert np.all(np.diff(r.history) <= 0.0)
    one = swarm_minimise(lambda x: np.sum((x - centres[0]) ** 2, axis=1), lo[0], hi[0],
                         PsoConfig(n_particles=15, n_iterations=60, seed=3))
    assert np.allclose(one.gains, centres[0], atol=2e-2)
    with pytest.raises(ConfigError):
        swarms_minimise(cost, hi, lo)


# ---------------------------------------------------------------------- calibration
def _synthetic_platoon(tmp: Path, truth: list[list[float]], model: str = "pid") -> Path:
    """The excerpt's lead (vehicle 1) with two followers simulated with ``truth``, each
    behind the *simulated* car ahead, as a processed OpenACC file: the HEV models by
    the bank, SUMO's models by their numpy replica (`acc_ctrl.car_following`)."""
    import pandas as pd

    from acc_ctrl.car_following import FOLLOWER_MODELS, leader_positions_m
    from scenarios.replay.data import DEFAULT_LENGTH_M

    pl = read_platoon(EXCERPT)
    dur = 120.0
    lead = pl.speed_mps[:, 0]
    t = np.round(np.arange(0.0, dur + 0.05, 0.1), 6)
    v = [np.interp(t, pl.time_s, lead)]
    gaps = []
    for row, v0, g0 in zip(truth, (pl.speed_mps[0, 1], pl.speed_mps[0, 2]),
                           (pl.spacing_m[0, 0], pl.spacing_m[0, 1]), strict=True):
        if model in ("pid", "smc"):
            fake = _platoon(t, v[-1], float(v0), float(g0))
            sc = replay_scenario(fake, model, recording=False)
            run = run_bank([(sc, np.array([row]))])
            v.append(run.speed_mps[:, 0])
            gaps.append(run.gap_m[:, 0])
        else:
            speed, gap = FOLLOWER_MODELS[model].simulate(
                np.array([row]), leader_positions_m(v[-1], 0.1), v[-1], DEFAULT_LENGTH_M,
                float(g0), float(v0), 0.1, speed_limit_mps=float(np.max(lead)) + 6.0)
            v.append(speed[0])
            gaps.append(gap[0])
    x = [np.concatenate([[0.0], np.cumsum(vi[1:]) * 0.1]) for vi in v]
    df = pd.DataFrame({"Time": t + 1000.0})
    for i in range(3):
        df[f"X{i + 1}"] = x[i]
    for i in range(3):
        df[f"SpeedDoppler{i + 1}"] = v[i]
    for i in range(3):
        df[f"Accel{i + 1}"] = np.gradient(v[i], t)
    for i in range(2):
        df[f"Spacing{i + 2}"] = gaps[i]
    p = tmp / "synthetic.csv"
    df.to_csv(p, index=False)
    return p


def _calibrate_cli(*args: str) -> tuple[int, str, str]:
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = cli.main(["calibrate", *args, "--no-progress"])
    return code, so.getvalue(), se.getvalue()


@pytest.mark.sumo
def test_calibration_recovers_planted_followers(tmp_path: Path) -> None:
    """Two followers simulated with known parameters: the calibration fits them to
    well under the measured cars' errors, checks them in SUMO, and replaying the
    calibration reproduces the data."""
    truth = [[1.2, 4.0, 0.3, 0.8, 0.8, 0.4, 1.0], [0.9, 6.0, 0.5, 1.1, 1.4, 0.2, 1.6]]
    data = _synthetic_platoon(tmp_path, truth)
    out = tmp_path / "cal"
    code, stdout, err = _calibrate_cli(str(data), "--model", "pid", "--out", str(out),
                                       "--particles", "14", "--iterations", "20")
    assert code == 0, err
    cal = json.loads((out / "calibration.json").read_text())
    assert [f["vehicle"] for f in cal["followers"]] == [2, 3]
    for f in cal["followers"]:
        assert f["rmse_spacing_numpy_m"] < 0.5, f
        # the check in SUMO agrees with the numpy fit
        assert f["rmse_spacing_m"] == pytest.approx(f["rmse_spacing_numpy_m"], abs=0.05)
        ss = f["string_stability"]
        assert ss["peak_gain"] > 0.0 and ss["freq_hz"] > 0.0
    # the uncalibrated default is far worse on the same data
    code, _, err = _replay_cli_quiet(data, tmp_path / "default", "--controller", "pid")
    assert code == 0, err
    default = json.loads((tmp_path / "default" / "validation.json").read_text())
    assert min(f["rmse_spacing_m"] for f in default["followers"]) > 3.0
    # replaying the calibration in string mode reproduces the planted platoon
    code, _, err = _replay_cli_quiet(data, tmp_path / "again", "--calibration",
                                     str(out / "calibration.json"))
    assert code == 0, err
    rep = json.loads((tmp_path / "again" / "validation.json").read_text())
    assert rep["controller"] == "pid" and rep["calibration"]["model"] == "pid"
    assert all(f["rmse_spacing_m"] < 1.0 for f in rep["followers"]), rep["followers"]


def _lead_of(data: Path) -> tuple:
    """Vehicle 1 of a synthetic file as the numpy models take it: positions, speeds,
    length, and vehicle 2's start (gap, speed)."""
    from acc_ctrl.car_following import leader_positions_m
    from scenarios.replay.data import DEFAULT_LENGTH_M

    pl = read_platoon(data)
    v = pl.speed_mps[:, 0]
    return (leader_positions_m(v, 0.1), v, DEFAULT_LENGTH_M, float(pl.spacing_m[0, 0]),
            float(pl.speed_mps[0, 1]))


def _spacing_of(data: Path) -> np.ndarray:
    return read_platoon(data).spacing_m[:, 0]


@pytest.mark.sumo
def test_calibration_of_a_sumo_model_recovers_planted_followers(tmp_path: Path) -> None:
    """Two IDM followers with known vType parameters: the calibration's numpy cost is
    SUMO's own (the check in SUMO, each follower's calibrated vType, agrees to 1e-6 m),
    the fit is close, each verdict is the linearised IDM's, and the replay writes the
    calibrated vTypes into the scenario."""
    from acc_ctrl.car_following import FOLLOWER_MODELS

    idm = FOLLOWER_MODELS["idm"]
    truth = [[1.1, 3.0, 1.2, 2.5, 4.0], [0.8, 2.0, 1.8, 3.0, 4.0]]
    assert list(idm.names) == ["time_gap_s", "min_gap_m", "accel_mps2", "decel_mps2",
                               "delta"]
    data = _synthetic_platoon(tmp_path, truth, model="idm")
    out = tmp_path / "cal"
    code, _, err = _calibrate_cli(str(data), "--model", "idm", "--out", str(out),
                                  "--particles", "14", "--iterations", "20")
    assert code == 0, err
    cal = json.loads((out / "calibration.json").read_text())
    for f in cal["followers"]:
        assert f["rmse_spacing_numpy_m"] < 0.5, f
        assert f["rmse_spacing_m"] == pytest.approx(f["rmse_spacing_numpy_m"], abs=1e-6)
        ss = f["string_stability"]
        assert ss["peak_gain"] > 0.0 and ss["freq_hz"] > 0.0 and "IDM" in ss["model"]
        fitted = np.array(list(f["params"].values()))
        assert np.all((fitted >= idm.lower) & (fitted <= idm.upper))
    # the IDM's parameters trade off (a short time gap against a longer minimum gap
    # fits as well), so the fit is judged on the spacing it reproduces, not the row:
    # SUMO's default IDM is several metres off on the same data
    speed, gap = idm.simulate(idm.default[None, :], *_lead_of(data), 0.1,
                              speed_limit_mps=40.0)
    assert np.sqrt(np.mean((gap[0] - _spacing_of(data)) ** 2)) > 2.0
    code, _, err = _replay_cli_quiet(data, tmp_path / "again", "--calibration",
                                     str(out / "calibration.json"))
    assert code == 0, err
    rep = json.loads((tmp_path / "again" / "validation.json").read_text())
    assert rep["controller"] == "idm"
    assert all(f["rmse_spacing_m"] < 1.0 for f in rep["followers"]), rep["followers"]
    written = (tmp_path / "again" / "run" / "scenario.toml").read_text()
    assert "vtype" in written and "delta" in written


def _replay_cli_quiet(data: Path, out: Path, *flags: str) -> tuple[int, str, str]:
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = cli.main(["replay", str(data), "--out", str(out), "--no-recording",
                         "--no-progress", *flags])
    return code, so.getvalue(), se.getvalue()


# ----------------------------------------------------------------- replay --calibration
def _cal(model: str = "pid", type_ids: tuple = (2, 3, 4, 5)) -> dict:
    return {"model": model, "followers": [
        {"vehicle": i + 2, "type_id": t,
         "params": dict(zip(HEV_PARAMS, [1.0 + 0.1 * i, 2.0, 0.3, 1.0, 1.0, 0.2, 1.5],
                            strict=True))}
        for i, t in enumerate(type_ids)]}


def test_calibrated_parameters_follow_the_car_not_the_position(tmp_path: Path) -> None:
    pl = read_platoon(EXCERPT)  # type ids 1..5 in order
    other = dataclasses.replace(pl, type_ids=(1, 5, 3, 2, 4))  # the order of 5 July
    m = params_for(other, _cal(), "cal.json")
    assert [x["type_id"] for x in m] == [5, 3, 2, 4]
    assert [x["from_vehicle"] for x in m] == [5, 3, 2, 4]
    assert [x["params"]["time_gap_s"] for x in m] == pytest.approx([1.3, 1.1, 1.0, 1.2])
    assert all(x["matched_by"] == "type_id" for x in m)
    unlabelled = dataclasses.replace(pl, type_ids=None)
    assert [x["from_vehicle"] for x in params_for(unlabelled, _cal(), "c")] == [2, 3, 4, 5]
    with pytest.raises(ConfigError, match="has no car of type 5"):
        params_for(other, _cal(type_ids=(2, 3, 4, 6)), "cal.json")


@pytest.mark.parametrize(("content", "flags", "expected"), [
    (None, (), "--calibration: '{p}': no such file"),
    ("{", (), "not a calibration file"),
    (json.dumps({"model": "pid", "followers": [{"params": {"time_gap_s": 1.0}}]}), (),
     "--calibration followers[0].params"),
    (json.dumps(_cal()), ("--controller", "smc"), "--controller: 'smc': the calibration"),
    (json.dumps(_cal(type_ids=(2, 3, 4, 9))), (), "has no car of type 5"),
])
def test_bad_calibration_is_one_line_exit_2_nothing_written(
        tmp_path: Path, content: str | None, flags: tuple, expected: str) -> None:
    p = tmp_path / "cal.json"
    if content is not None:
        p.write_text(content)
    out = tmp_path / "out"
    code, stdout, err = _replay_cli_quiet(EXCERPT, out, "--calibration", str(p), *flags)
    assert code == cli.EXIT_BAD_INPUT, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err and stdout == ""
    assert expected.format(p=p) in lines[0], lines[0]
    assert not out.exists()


def test_calibrate_bad_input(tmp_path: Path) -> None:
    out = tmp_path / "out"
    code, _, err = _calibrate_cli(str(EXCERPT), "--model", "pdi", "--out", str(out))
    assert code == 2 and "--model" in err
    code, _, err = _calibrate_cli(str(EXCERPT), "--model", "pid", "--out", str(out),
                                  "--particles", "1")
    assert code == 2 and "--particles: 1: must be >= 2" in err and not out.exists()
    code, _, err = _calibrate_cli(str(EXCERPT), "--model", "pid", "--out", str(out),
                                  "--iterations", "0")
    assert code == 2 and err.startswith("hev-acc: error: --iterations: 0:") \
        and len(err.strip().splitlines()) == 1 and not out.exists()
    code, _, err = _calibrate_cli(str(EXCERPT), "--model", "pid", "--out", str(out),
                                  "--duration", "900")
    assert code == 2 and "--duration: 900.0: longer than the record" in err
    shutil.copyfile(EXCERPT, tmp_path / "x.csv")
    code, _, err = _calibrate_cli(str(tmp_path / "x.csv"), "--model", "pid", "--out",
                                  str(tmp_path))
    assert code == 2 and not (tmp_path / "calibration.json").exists()


def test_load_calibration_checks_the_parameters(tmp_path: Path) -> None:
    p = tmp_path / "c.json"
    p.write_text(json.dumps(_cal()))
    assert load_calibration(p)["model"] == "pid"
    bad = _cal()
    bad["followers"][1]["params"]["speed_gain"] = float("nan")
    p.write_text(json.dumps(bad))
    with pytest.raises(ConfigError, match=r"followers\[1\]\.params"):
        load_calibration(p)


def test_a_sumo_follower_without_a_linear_regime_gets_no_verdict() -> None:
    """A calibrated CACC whose step leaves its linear law at the equilibrium (its ACC
    fallback beyond tauCACCToACC): the verdict says so instead of a number; a row
    that has one gets the model's own peak."""
    from acc_ctrl.car_following import SUMO_CACC
    from scenarios.replay.calibrate import _sumo_verdict

    base = {"tau": 0.6, "decel": 7.5}  # SUMO's default row rides its safe-speed bound
    good = SUMO_CACC.row_from_vtype({**base, "tauCACCToACC": 1.9})
    bad = SUMO_CACC.row_from_vtype({**base, "tauCACCToACC": 2.5})
    ss = _sumo_verdict(SUMO_CACC, bad, 25.0, speed_limit_mps=36.0, dt_s=0.1)
    assert ss["peak_gain"] is None and ss["string_stable"] is None and ss["why_none"]
    ss = _sumo_verdict(SUMO_CACC, good, 25.0, speed_limit_mps=36.0, dt_s=0.1)
    assert ss["peak_gain"] == pytest.approx(SUMO_CACC.string_gain(good, 25.0)[0])
    assert ss["string_stable"] == (ss["peak_gain"] <= 1.0 + 1e-9)
