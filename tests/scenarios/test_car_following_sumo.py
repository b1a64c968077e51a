"""SUMO's own models in numpy (`acc_ctrl.car_following`) against SUMO itself, and the
per-ego vType parameters of a scenario (``[ego.per_ego] vtype``).

The SUMO side is an ordinary replay: the bundled excerpt's 60-120 s, the lead on one
car's measured speed and one follower (`scenarios.replay.build.replay_scenario`) with
parameters away from the defaults, run by the co-simulation.  The numpy side gets
SUMO's lead positions and speeds and the follower's start; SUMO is deterministic here
(no dawdling, speed factor exactly 1), so both agree to the last bit: the tolerance
below (1e-9 m/s, 1e-9 m) only leaves room for a libm that rounds ``pow`` otherwise.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import io
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from acc_ctrl.car_following import FOLLOWER_MODELS
from scenarios import cli
from scenarios.config.schema import apply_overrides, load_scenario
from scenarios.replay.build import replay_scenario
from scenarios.replay.data import Platoon, read_platoon

EXCERPT = (Path(__file__).resolve().parents[2] / "scenarios" / "data" / "openacc"
           / "ASta_040719_platoon8_excerpt.csv")
TOL = 1e-9
#: A CACC behind the measured (non-CACC) car: its ACC law at tauCACCToACC; a short tau
#: and a hard decel keep the safe-speed override (SUMO's Krauss-like bound behind a
#: lead of 9 m/s^2) out of the way, so that the ACC law is what is compared.
CACC_ACC_VTYPE = {"tau": 0.6, "minGap": 2.0, "accel": 1.8, "decel": 7.5, "tauCACCToACC": 1.1,
                  "gapClosingControlGainSpace": 0.11, "gapClosingControlGainSpeed": 0.55,
                  "collisionAvoidanceGainSpace": 0.45, "collisionAvoidanceGainSpeed": 0.35}
#: One follower per model, parameters away from SUMO's defaults (inside the bounds); the
#: second IDM brakes softer than the excerpt's drop asks, where SUMO's IDM allows 1.5 m/s^2.
ROWS = [
    ("sumo-acc", {"tau": 1.15, "minGap": 3.2, "accel": 1.8, "decel": 3.1,
                  "gapClosingControlGainSpace": 0.11, "gapClosingControlGainSpeed": 0.55,
                  "collisionAvoidanceGainSpace": 0.45, "collisionAvoidanceGainSpeed": 0.35}),
    ("idm", {"tau": 1.1, "minGap": 2.4, "accel": 1.6, "decel": 2.2, "delta": 3.0}),
    ("idm", {"tau": 0.7, "minGap": 1.5, "accel": 0.9, "decel": 0.8, "delta": 6.0}),
    ("krauss", {"tau": 0.9, "minGap": 3.5, "accel": 1.9, "decel": 3.8}),
    ("sumo-cacc", CACC_ACC_VTYPE),
]
#: The second car of a CACC string (behind a CACC car: its CACC law), gains off SUMO's.
CACC_VTYPE = {"tau": 0.7, "minGap": 2.5, "accel": 2.2, "decel": 7.0,
              "gapControlGainGap": 0.4, "gapControlGainGapDot": 0.03,
              "gapClosingControlGainGap": 0.01, "gapClosingControlGainGapDot": 0.08,
              "collisionAvoidanceGainGap": 0.5, "collisionAvoidanceGainGapDot": 0.07}


def _window(p: Platoon, t0: float, t1: float) -> Platoon:
    keep = (p.time_s >= t0 - 1e-9) & (p.time_s <= t1 + 1e-9)
    return dataclasses.replace(
        p, time_s=p.time_s[keep] - p.time_s[keep][0], speed_mps=p.speed_mps[keep],
        spacing_m=p.spacing_m[keep],
        position_m=None if p.position_m is None else p.position_m[keep])


def _sumo_equals_numpy(model, vt: dict, sc, tmp: Path):  # type: ignore[no-untyped-def]
    """One follower of ``model`` with the vType ``vt`` behind the lead of ``sc``: SUMO's
    run and the numpy model agree to `TOL`; SUMO's speeds and gaps."""
    sc = apply_overrides(sc, {"ego.per_ego.vtype": [vt], "ego.radar_range_m": 500.0})
    pos, v, gap = _run(sc, tmp)
    speed, g = model.simulate(model.row_from_vtype(vt)[None], pos[:, 0], v[:, 0], 4.5,
                              gap[0, 1], v[0, 1], 0.1, speed_limit_mps=sc.road.speed_limit_mps)
    np.testing.assert_allclose(speed[0], v[:, 1], rtol=0, atol=TOL)
    np.testing.assert_allclose(g[0], gap[:, 1], rtol=0, atol=TOL)
    return v, gap


def _run(sc, tmp: Path):  # type: ignore[no-untyped-def]
    from scenarios.cosim.loop import run_cosim

    rd = run_cosim(sc, tmp, progress=False)
    assert rd.complete, rd.error
    return rd.signals["pos_m"], rd.signals["speed_mps"], rd.signals["gap_m"]


def test_every_sumo_controller_has_its_numpy_model() -> None:
    from scenarios.config.controllers import CONTROLLERS

    sumo_driven = {k for k, c in CONTROLLERS.items() if not c.plant_driven}
    assert set(FOLLOWER_MODELS) == sumo_driven


@pytest.mark.sumo
@pytest.mark.parametrize("name, vtype", ROWS)
def test_numpy_follower_is_sumos_to_the_last_bit(name: str, vtype: dict,
                                                tmp_path: Path) -> None:
    model = FOLLOWER_MODELS[name]
    p = _window(read_platoon(EXCERPT), 60.0, 120.0)
    j = 2  # data vehicle 3 (BMW X5) behind vehicle 2
    sc = replay_scenario(p, name, leader=j - 1, followers=[j], recording=False)
    sc = apply_overrides(sc, {"ego.per_ego.vtype": [vtype], "ego.radar_range_m": 500.0})
    pos, v, gap = _run(sc, tmp_path)
    assert v.shape[0] == 601
    row = model.row_from_vtype(vtype)
    length = float(p.lengths_m[j - 1])
    speed, g = model.simulate(row[None], pos[:, 0], v[:, 0], length, gap[0, 1], v[0, 1], 0.1,
                              speed_limit_mps=sc.road.speed_limit_mps)
    np.testing.assert_allclose(speed[0], v[:, 1], rtol=0, atol=TOL)
    np.testing.assert_allclose(g[0], gap[:, 1], rtol=0, atol=TOL)
    # The row is not SUMO's default: the default model differs by far more.
    other, _ = model.simulate(model.default[None], pos[:, 0], v[:, 0], length, gap[0, 1],
                              v[0, 1], 0.1, speed_limit_mps=sc.road.speed_limit_mps)
    assert np.max(np.abs(other[0] - v[:, 1])) > 0.05
    # SUMO reports the gap bumper to bumper with the ego's own minGap added back.
    np.testing.assert_allclose(gap[:, 1], pos[:, 0] - length - pos[:, 1], atol=1e-9)


def _synthetic(lead_mps: float, follower_mps: float, gap_m: float, n: int = 300) -> Platoon:
    """A two-car 'platoon' at constant speeds (the spacing only sets the start)."""
    t = np.arange(n) * 0.1
    speed = np.column_stack([np.full(n, lead_mps), np.full(n, follower_mps)])
    return Platoon(path="synthetic.csv", layout="raw", time_s=t, time0_s=0.0,
                   speed_mps=speed, spacing_m=np.full((n, 1), gap_m), position_m=None,
                   lengths_m=np.array([4.5, 4.5]), type_ids=None, labels="default")


@pytest.mark.sumo
@pytest.mark.parametrize("lead_mps, follower_mps, gap_m", [
    (27.0, 20.0, 2.0 + 99.95),   # gap control chosen below 100 m, kept in 100-120 m
    (24.0, 24.0, 2.0 + 105.0),   # starts in 100-120 m: speed control until a choice
    (15.0, 24.0, 2.0 + 130.0),   # speed control beyond 120 m, then down through the band
    (10.0, 14.0, 30.0),          # the low-speed margin of 75 / v - 5 m
])
def test_acc_mode_switching_and_low_speed_margin_are_sumos(
        lead_mps: float, follower_mps: float, gap_m: float, tmp_path: Path) -> None:
    model = FOLLOWER_MODELS["sumo-acc"]
    vt = {"minGap": 2.0, "accel": 5.0, "tau": 1.2}
    sc = replay_scenario(_synthetic(lead_mps, follower_mps, gap_m), "sumo-acc",
                         recording=False)
    _sumo_equals_numpy(model, vt, sc, tmp_path)


# ------------------------------------------------------------------ the CACC
def _cacc_laws(vtype: dict, speed: np.ndarray, gap: np.ndarray,
               leader_is_cacc: bool) -> collections.Counter:
    """Which of its laws SUMO's CACC applied at each step of a run (from the run's own
    speeds and gaps, by the thresholds of ``MSCFModel_CACC``): to show that a run
    goes through the modes it is meant to compare, not to compute them."""
    model = FOLLOWER_MODELS["sumo-cacc"]
    row = model.row_from_vtype(vtype)
    tau, min_gap, tau_acc = (float(row[model.params.index(model.spec(a))])
                             for a in ("tau", "minGap", "tauCACCToACC"))
    laws: collections.Counter = collections.Counter()
    gap_mode = False
    for v, g in zip(speed[:-1], gap[:-1] - min_gap, strict=True):
        t_g, err = g / max(v, 1e-3), g - tau * v
        kept = not (t_g > 2.0 and err > 1.66) and t_g >= 1.5
        gap_mode = gap_mode if kept else t_g < 1.5
        if not gap_mode:
            law = "speed"
        elif leader_is_cacc:
            law = "gap" if 0.0 < err < 0.2 else "collision_avoidance" if err < 0 else "closing"
        elif 100.0 <= g <= 120.0:
            law = "acc_speed"  # the ACC law's speed control (its choice never stored)
        else:
            d0 = min(max(75.0 / v - 5.0, 0.0), 2.0) if v > 0 else 2.0
            law = "acc_closing" if g - tau_acc * v - d0 >= 0 else "acc_collision_avoidance"
        laws[law + (" (kept)" if kept else "")] += 1
    return laws


@pytest.mark.sumo
def test_cacc_string_behind_the_measured_lead_is_sumos(tmp_path: Path) -> None:
    """String mode: two CACC cars behind the excerpt's measured lead.  The first
    follows a non-CACC car (its ACC law at tauCACCToACC), the second a CACC car (its
    CACC law on its own last acceleration) and plans with the first's decel."""
    model = FOLLOWER_MODELS["sumo-cacc"]
    p = _window(read_platoon(EXCERPT), 60.0, 120.0)
    rows = [CACC_ACC_VTYPE, CACC_VTYPE]
    sc = replay_scenario(p, "sumo-cacc", leader=0, followers=[1, 2], recording=False)
    sc = apply_overrides(sc, {"ego.per_ego.vtype": rows, "ego.radar_range_m": 500.0})
    pos, v, gap = _run(sc, tmp_path)
    assert v.shape == (601, 3)
    for i, (vt, lead_decel) in enumerate(zip(rows, (9.0, CACC_ACC_VTYPE["decel"]),
                                             strict=True)):
        args = (model.row_from_vtype(vt)[None], pos[:, i], v[:, i], float(p.lengths_m[i]),
                gap[0, i + 1], v[0, i + 1], 0.1)
        kw = dict(speed_limit_mps=sc.road.speed_limit_mps, leader_decel_mps2=lead_decel)
        speed, g = model.simulate(*args, **kw, leader_is_cacc=i == 1)
        np.testing.assert_allclose(speed[0], v[:, i + 1], rtol=0, atol=TOL)
        np.testing.assert_allclose(g[0], gap[:, i + 1], rtol=0, atol=TOL)
        # the other law (CACC for ACC, or back) is far off: the leader's kind matters
        other, _ = model.simulate(*args, **kw, leader_is_cacc=i == 0)
        assert np.max(np.abs(other[0] - v[:, i + 1])) > 0.05
    first = _cacc_laws(CACC_ACC_VTYPE, v[:, 1], gap[:, 1], False)
    second = _cacc_laws(CACC_VTYPE, v[:, 2], gap[:, 2], True)
    assert min(first["acc_closing"], first["acc_collision_avoidance"]) > 100, first
    assert min(second["gap"], second["closing"], second["collision_avoidance"]) > 50, second


_CACC = {"tau": 0.6, "minGap": 2.0, "decel": 7.5}


@pytest.mark.sumo
@pytest.mark.parametrize("lead_mps, follower_mps, gap_m, vtype, laws", [
    # speed control (realised, below accel) closes in; kept in 1.5-2 s; then the ACC law
    (30.0, 30.0, 2.0 + 100.0, {"tauCACCToACC": 1.0},
     {"speed", "speed (kept)", "acc_closing"}),
    # the lead drives away from a weak car: ACC law, kept, speed control, kept
    (34.0, 26.0, 2.0 + 36.0, {"accel": 0.5, "tauCACCToACC": 1.4},
     {"acc_closing", "acc_closing (kept)", "speed", "speed (kept)"}),
    # gap control at 55 m/s settles beyond 100 m: the ACC law's speed control there
    (55.0, 55.0, 2.0 + 80.0, {"accel": 3.0, "tauCACCToACC": 1.9},
     {"acc_collision_avoidance", "acc_collision_avoidance (kept)", "acc_speed (kept)"}),
    # starting in 1.5-2 s: speed control until a choice
    (20.0, 20.0, 2.0 + 35.0, {"tauCACCToACC": 1.2}, {"speed (kept)", "acc_closing"}),
    # inserted inside its minGap: emergency braking out of it
    (20.0, 20.0, 1.5, {"tauCACCToACC": 1.0}, {"acc_collision_avoidance"}),
])
def test_cacc_mode_switching_is_sumos(lead_mps: float, follower_mps: float, gap_m: float,
                                      vtype: dict, laws: set, tmp_path: Path) -> None:
    model = FOLLOWER_MODELS["sumo-cacc"]
    vt = {**_CACC, **vtype}
    sc = replay_scenario(_synthetic(lead_mps, follower_mps, gap_m, n=400), "sumo-cacc",
                         recording=False)
    v, gap = _sumo_equals_numpy(model, vt, sc, tmp_path)
    assert laws <= set(_cacc_laws(vt, v[:, 1], gap[:, 1], False)), laws


def _two_cacc_behind(lead_mps: np.ndarray, gaps_m: tuple[float, float], tmp: Path,
                     base: dict | None = None, **overrides: float) -> tuple[np.ndarray, ...]:
    """Two CACC cars (``base``, default `_CACC`; the first at tauCACCToACC 1 s) at the
    lead's first speed behind a lead on ``lead_mps`` (10 Hz), ``simulation.*``
    ``overrides``: each simulated here on SUMO's leader and compared; SUMO's speeds
    and gaps."""
    base = base or _CACC
    model = FOLLOWER_MODELS["sumo-cacc"]
    n = lead_mps.size
    p = Platoon(path="synthetic.csv", layout="raw", time_s=np.arange(n) * 0.1, time0_s=0.0,
                speed_mps=np.column_stack([lead_mps, np.full((n, 2), lead_mps[0])]),
                spacing_m=np.tile(gaps_m, (n, 1)), position_m=None, lengths_m=np.full(3, 4.5),
                type_ids=None, labels="default")
    rows = [{**base, "tauCACCToACC": 1.0}, base]
    sc = replay_scenario(p, "sumo-cacc", leader=0, followers=[1, 2], recording=False)
    sc = apply_overrides(sc, {"ego.per_ego.vtype": rows, "ego.radar_range_m": 500.0,
                              **{f"simulation.{k}": x for k, x in overrides.items()}})
    pos, v, gap = _run(sc, tmp)
    dt = sc.simulation.step_length_s
    assert v.shape[0] == round((n - 1) * 0.1 / dt) + 1
    for i, vt in enumerate(rows):
        speed, g = model.simulate(model.row_from_vtype(vt)[None], pos[:, i], v[:, i], 4.5,
                                  gap[0, i + 1], v[0, i + 1], dt,
                                  speed_limit_mps=sc.road.speed_limit_mps,
                                  leader_decel_mps2=(9.0, base["decel"])[i],
                                  leader_is_cacc=i == 1)
        np.testing.assert_allclose(speed[0], v[:, i + 1], rtol=0, atol=TOL)
        np.testing.assert_allclose(g[0], gap[:, i + 1], rtol=0, atol=TOL)
    return v, gap


@pytest.mark.sumo
def test_cacc_string_on_a_shorter_step_is_sumos(tmp_path: Path) -> None:
    """At 0.05 s SUMO scales the CACC's speed change (ACC law, CACC law) by dt / 0.1."""
    lead = np.concatenate([np.full(100, 30.0), np.linspace(30.0, 24.0, 100), np.full(200, 24.0)])
    _two_cacc_behind(lead, (2.0 + 60.0, 2.0 + 25.0), tmp_path, step_length_s=0.05,
                     plant_substep_s=0.05)


@pytest.mark.sumo
def test_cacc_string_behind_a_hard_braking_lead_is_sumos(tmp_path: Path) -> None:
    """The lead brakes at 8 m/s^2, the CACCs' decel is 4.5: the safe-speed override
    binds (SUMO's safe speed there without its emergency correction)."""
    t = np.arange(300) * 0.1
    lead = np.clip(25.0 - 8.0 * np.clip(t - 3.0, 0.0, None), 5.0, None)
    _two_cacc_behind(lead, (2.0 + 30.0, 2.0 + 15.0), tmp_path,
                     base={**_CACC, "decel": 4.5})


@pytest.mark.sumo
def test_cacc_string_through_a_stop_is_sumos(tmp_path: Path) -> None:
    """The lead brakes to a standstill for 10 s and drives off: the low-speed margin of
    the ACC law, the CACC creeping up to its leader (the override at gaps below
    2 m, SUMO's snap of speeds below 1e-5 m/s to 0) and the start."""
    t = np.arange(500) * 0.1
    lead = np.clip(20.0 - 2.0 * np.clip(t - 2.0, 0.0, None), 0.0, None)
    lead = np.where(t > 22.0, np.minimum(1.5 * (t - 22.0), 15.0), lead)
    v, gap = _two_cacc_behind(lead, (2.0 + 22.0, 2.0 + 14.0), tmp_path)
    assert np.sum(v[:, 2] == 0.0) > 20 and np.min(gap[:, 2] - _CACC["minGap"]) < 1e-4


@pytest.mark.sumo
def test_each_ego_of_a_string_gets_its_own_vtype(tmp_path: Path) -> None:
    """Two Krauss followers with different parameters in one string: each follows its
    own, and the second plans with the first's decel (its apparent deceleration)."""
    model = FOLLOWER_MODELS["krauss"]
    p = _window(read_platoon(EXCERPT), 60.0, 100.0)
    rows = [{"tau": 0.8, "minGap": 2.0, "decel": 3.0}, {"tau": 1.4, "minGap": 4.0,
                                                        "accel": 1.2, "decel": 5.5}]
    sc = replay_scenario(p, "krauss", leader=0, followers=[1, 2], recording=False)
    sc = apply_overrides(sc, {"ego.per_ego.vtype": rows, "ego.radar_range_m": 500.0})
    pos, v, gap = _run(sc, tmp_path)
    lengths = p.lengths_m
    for i, (row, lead_decel) in enumerate(zip(rows, (9.0, rows[0]["decel"]), strict=True)):
        r = model.row_from_vtype(row)
        speed, g = model.simulate(r[None], pos[:, i], v[:, i], float(lengths[i]), gap[0, i + 1],
                                  v[0, i + 1], 0.1, speed_limit_mps=sc.road.speed_limit_mps,
                                  leader_decel_mps2=lead_decel)
        np.testing.assert_allclose(speed[0], v[:, i + 1], rtol=0, atol=TOL)
        np.testing.assert_allclose(g[0], gap[:, i + 1], rtol=0, atol=TOL)


@pytest.mark.sumo
def test_scenario_file_with_per_ego_vtypes_runs_and_reloads(tmp_path: Path) -> None:
    p = _window(read_platoon(EXCERPT), 0.0, 10.0)
    sc = replay_scenario(p, "idm", leader=0, followers=[1, 2], recording=False)
    vt = [{"tau": 1.1, "accel": 1.6}, {"tau": 1.2, "delta": 5.0}]
    data = apply_overrides(sc, {"ego.per_ego.vtype": vt}).to_dict()
    data.pop("base_dir")
    f = tmp_path / "idm.toml"
    f.write_text(tomli_w.dumps(data))
    assert "[ego.per_ego]" in f.read_text()
    out = tmp_path / "out"
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = cli.main(["run", str(f), "--out", str(out), "--no-progress", "--no-recording"])
    assert code == 0, se.getvalue()
    again = load_scenario(out / "scenario.toml")
    assert [dict(t.values) for t in again.ego.per_ego.vtype] == vt
    assert again.ego.per_ego == load_scenario(f).ego.per_ego  # (the rest is resolved)
    routes = (out / "routes.rou.xml").read_text()
    assert 'id="ego0"' in routes and 'tau="1.1"' in routes and 'accel="1.6"' in routes
    assert 'id="ego1"' in routes and 'tau="1.2"' in routes and 'delta="5.0"' in routes
    assert routes.count('speedDev="0"') == 2


# ------------------------------------------------------------------ bad input
def _cli_run(tmp: Path, ego: dict) -> tuple[int, str, str, Path]:
    f = tmp / "bad.toml"
    f.write_text(tomli_w.dumps({"ego": ego, "simulation": {"duration_s": 5.0}}))
    out = tmp / "out"
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = cli.main(["run", str(f), "--out", str(out), "--no-progress", "--no-recording"])
    return code, so.getvalue(), se.getvalue(), out


@pytest.mark.parametrize("ego, line", [
    ({"count": 2, "controller": "idm", "per_ego": {"vtype": [{"tau": 5.0}, {}]}},
     "ego.per_ego.vtype[0].tau: 5.0: must be in [0.3, 3] s"),
    ({"count": 2, "controller": "idm", "per_ego": {"vtype": [{}, {"tua": 1.2}]}},
     "ego.per_ego.vtype[1].tua: 1.2: not a calibrated vType attribute of idm "
     "(did you mean tau?)"),
    ({"count": 1, "controller": "krauss", "per_ego": {"vtype": [{"delta": 4.0}]}},
     "ego.per_ego.vtype[0].delta: 4.0: not a calibrated vType attribute of krauss"),
    ({"count": 1, "controller": "sumo-acc", "per_ego": {"vtype": [{"minGap": "x"}]}},
     "ego.per_ego.vtype[0].minGap: 'x': must be a number"),
    ({"count": 3, "controller": "krauss", "per_ego": {"vtype": [{}, {}]}},
     "ego.per_ego.vtype: [{}, {}]: needs one entry per ego (3), has 2"),
    ({"count": 1, "controller": "smc", "per_ego": {"vtype": [{"tau": 1.0}]}},
     "ego.per_ego.vtype: [{'tau': 1.0}]: only for SUMO-model controllers"),
    ({"count": 1, "controller": "idm", "per_ego": {"vtype": [3]}},
     "ego.per_ego.vtype[0]: 3: must be a table of vType attributes"),
])
def test_bad_per_ego_vtypes_are_one_line_exit_2_nothing_written(
        tmp_path: Path, ego: dict, line: str) -> None:
    code, stdout, stderr, out = _cli_run(tmp_path, ego)
    assert code == cli.EXIT_BAD_INPUT and stdout == "" and "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hev-acc: error: " + line), stderr
    assert not out.exists()
