"""``hev-acc replay``: the OpenACC readers, the scenario built from a platoon, the
validation numbers, bad data files, and short replays in SUMO.

The bundled excerpt (``scenarios/data/openacc/``) is run 8 of 4 July 2019, 280-460 s:
its first row is ``Time = 280.0``, so a replay that forgot the time offset, took a
follower's spacing from the wrong column or a car's length from its neighbour shows
here.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.replay_validation import amplification, compare, largest_disturbance
from scenarios import cli
from scenarios.replay.build import replay_scenario
from scenarios.replay.data import on_grid, read_platoon

DATA = Path(__file__).resolve().parents[2] / "scenarios" / "data" / "openacc"
EXCERPT = DATA / "ASta_040719_platoon8_excerpt.csv"
FULL_RAW = Path(__file__).resolve().parents[3] / "shared" / "data" / "openacc" / \
    "ASta_050719_platoon1_raw.csv"
#: Labels.csv, row ASta_040719_platoon8: lengths of vehicles 1..5 (m).
LENGTHS_RUN8 = [5.196, 4.706, 4.957, 4.957, 4.464]


def _excerpt() -> pd.DataFrame:
    return pd.read_csv(EXCERPT)


def _as_raw(df: pd.DataFrame) -> pd.DataFrame:
    """The processed excerpt in the raw layout: Speed_i, and IVS_i in front of i + 1."""
    raw = pd.DataFrame({"Time": df["Time"]})
    for i in range(1, 6):
        raw[f"Speed{i}"] = df[f"SpeedDoppler{i}"]
    for i in range(1, 5):
        raw[f"IVS{i}"] = df[f"Spacing{i + 1}"]
    return raw


def _copy_with_labels(tmp: Path, df: pd.DataFrame, name: str = EXCERPT.name) -> Path:
    shutil.copyfile(DATA / "Labels.csv", tmp / "Labels.csv")
    p = tmp / name
    df.to_csv(p, index=False)
    return p


# ----------------------------------------------------------------------------- readers
def test_processed_excerpt_reads_with_offset_time_and_labels() -> None:
    p = read_platoon(EXCERPT)
    df = _excerpt()
    assert p.layout == "processed" and p.n_vehicles == 5
    assert p.time0_s == 280.0 and p.time_s[0] == 0.0
    np.testing.assert_allclose(p.time_s, df["Time"] - 280.0, atol=1e-9)
    np.testing.assert_array_equal(p.speed_mps[:, 1], df["SpeedDoppler2"])
    np.testing.assert_array_equal(p.spacing_m[:, 0], df["Spacing2"])  # in front of car 2
    np.testing.assert_array_equal(p.spacing_m[:, 3], df["Spacing5"])
    assert p.labels == "Labels.csv row 6" and p.type_ids == (1, 2, 3, 4, 5)
    np.testing.assert_array_equal(p.lengths_m, LENGTHS_RUN8)
    # The spacing is bumper to bumper: the front positions less the *leader's* length
    # (the excerpt rounds positions to 1 cm and spacings to 1 mm).
    x = p.position_m
    assert x is not None
    np.testing.assert_allclose(x[:, :-1] - x[:, 1:] - p.lengths_m[:-1], p.spacing_m,
                               atol=0.012)
    with pytest.raises(AssertionError):  # the follower's own length does not fit
        np.testing.assert_allclose(x[:, :-1] - x[:, 1:] - p.lengths_m[1:], p.spacing_m,
                                   atol=0.012)


def test_raw_layout_reads_to_the_same_platoon(tmp_path: Path) -> None:
    proc = read_platoon(EXCERPT)
    raw = read_platoon(_copy_with_labels(tmp_path, _as_raw(_excerpt())))
    assert raw.layout == "raw" and raw.position_m is None
    np.testing.assert_array_equal(raw.speed_mps, proc.speed_mps)
    np.testing.assert_array_equal(raw.spacing_m, proc.spacing_m)  # IVS1 is car 2's
    np.testing.assert_array_equal(raw.lengths_m, proc.lengths_m)
    # Both layouts build the same scenario.
    a = replay_scenario(proc, "idm", duration_s=30).to_dict()
    b = replay_scenario(raw, "idm", duration_s=30).to_dict()
    for d in (a, b):
        d.pop("name"), d.pop("description")
    assert a == b


def test_full_raw_run_of_5_july_has_its_own_labels() -> None:
    if not FULL_RAW.is_file():
        pytest.skip(f"{FULL_RAW} not here (only the bundled excerpt ships)")
    p = read_platoon(FULL_RAW)
    assert p.layout == "raw" and p.n_vehicles == 5 and p.labels == "Labels.csv row 8"
    assert p.type_ids == (1, 5, 3, 2, 4)  # the other order of that day
    np.testing.assert_array_equal(p.lengths_m, [5.196, 4.464, 4.957, 4.706, 4.957])


def test_without_labels_every_car_gets_the_default_length(tmp_path: Path) -> None:
    p = tmp_path / "mine.csv"
    _excerpt().to_csv(p, index=False)
    pl = read_platoon(p)
    assert pl.labels == "default" and pl.type_ids is None
    np.testing.assert_array_equal(pl.lengths_m, np.full(5, 4.54))


# ------------------------------------------------------------------- the scenario
def test_scenario_inserts_each_follower_as_measured() -> None:
    p = read_platoon(EXCERPT)
    df = _excerpt()
    sc = replay_scenario(p, "pid", duration_s=60)
    assert sc.ego.count == 4 and sc.simulation.duration_s == 60.0
    assert sc.ego.initial_gaps_m == tuple(df.loc[0, [f"Spacing{i}" for i in range(2, 6)]])
    assert sc.ego.initial_speeds_mps == tuple(
        df.loc[0, [f"SpeedDoppler{i}" for i in range(2, 6)]])
    assert sc.ego.lengths_per_ego_m == tuple(LENGTHS_RUN8[1:])
    assert sc.lead.length_m == LENGTHS_RUN8[0]
    assert sc.lead.initial_speed_mps == df.loc[0, "SpeedDoppler1"]
    assert sc.lead.profile.kind == "trace" and sc.road.lanes == 1
    assert sc.background.count == 0
    # The lead's trace starts at the record's first row (time 0 = Time 280.0).
    tr = pd.read_csv(sc.lead.profile.csv)
    assert tr["time_s"].iloc[0] == 0.0
    np.testing.assert_allclose(tr["speed_mps"], df["SpeedDoppler1"], atol=1e-6)
    # Link mode, follower 4 (data index 3) behind its measured leader 3 (index 2).
    link = replay_scenario(p, "pid", leader=2, followers=[3])
    assert link.ego.count == 1 and link.ego.initial_gaps_m == (df.loc[0, "Spacing4"],)
    assert link.lead.length_m == LENGTHS_RUN8[2]
    assert link.ego.lengths_per_ego_m == (LENGTHS_RUN8[3],)
    np.testing.assert_allclose(pd.read_csv(link.lead.profile.csv)["speed_mps"],
                               df["SpeedDoppler3"], atol=1e-6)


def test_route_file_places_each_follower_behind_its_leaders_back() -> None:
    from scenarios.cosim.routes import departure_positions_m, ego_vehicle_params

    p = read_platoon(EXCERPT)
    sc = replay_scenario(p, "smc", duration_s=60)
    params = ego_vehicle_params(sc, np.random.default_rng(0))
    ids, pos = departure_positions_m(sc, params, float(sc.lead.initial_speed_mps))
    assert ids == ["lead", "ego0", "ego1", "ego2", "ego3"]
    # front of car k = front of car k-1 - length of car k-1 - spacing in front of k
    gaps = -np.diff(pos) - np.asarray(LENGTHS_RUN8[:-1])
    np.testing.assert_allclose(gaps, p.spacing_m[0], atol=1e-9)


def test_schema_rejects_per_ego_lists_of_the_wrong_length() -> None:
    from acc_ctrl.errors import ConfigError
    from scenarios import load

    with pytest.raises(ConfigError,
                       match=r"ego.lengths_per_ego_m: \[4.0\]: needs one entry per ego"):
        load("platoon_sine", {"ego.count": 2, "ego.lengths_per_ego_m": [4.0]})
    with pytest.raises(ConfigError, match=r"ego.initial_gaps_m\[0\]: 0.0: must be > 0"):
        load("platoon_sine", {"ego.count": 1, "ego.initial_gaps_m": [0.0]})
    # Scenarios without them keep their files (and hashes): the fields are left out.
    assert "lengths_per_ego_m" not in load("platoon_sine").to_dict()["ego"]


# -------------------------------------------------------------------- the numbers
def test_validation_numbers_on_known_signals() -> None:
    t = np.arange(0.0, 100.0, 0.1)
    # The lead drops 20 -> 10 m/s between 30 and 40 s; the follower undershoots to 8.
    lead = np.interp(t, [0, 30, 40, 100], [20, 20, 10, 10])
    foll = np.interp(t, [0, 31, 42, 50, 100], [20, 20, 8, 10, 10])
    d = largest_disturbance(t, lead)
    assert d["drop_mps"] == pytest.approx(10.0)
    # peak and trough: where 5 % of the drop is done / left (1 m/s per s here)
    assert d["peak_s"] == pytest.approx(30.5) and d["trough_s"] == pytest.approx(39.5)
    assert d["start_s"] == pytest.approx(25.5) and d["end_s"] == pytest.approx(69.5)
    a = amplification(t, np.column_stack([lead, foll]), d["start_s"], d["end_s"])
    assert a["per_link"] == pytest.approx([1.2]) and a["overall"] == pytest.approx(1.2)
    # RMSEs: a constant 2 m spacing offset and a 0.5 m/s speed offset of the follower.
    v_m = np.column_stack([lead, foll])
    s_m = np.full((t.size, 1), 30.0)
    cmp = compare(t, v_m, s_m, v_m + [0.0, 0.5], s_m + 2.0)
    f = cmp["followers"][0]
    assert f["rmse_spacing_m"] == pytest.approx(2.0) and f["rmse_speed_mps"] == pytest.approx(0.5)
    assert f["min_spacing_simulated_m"] == 32.0 and f["min_spacing_measured_m"] == 30.0
    # A stop at the end is no disturbance: the drop to 10 m/s stays the largest.
    t2 = np.arange(0.0, 170.0, 0.1)
    stop = np.interp(t2, [0, 30, 40, 150, 155], [20, 20, 10, 10, 0])
    d2 = largest_disturbance(t2, stop)
    assert d2["peak_s"] == pytest.approx(30.5) and d2["drop_mps"] == pytest.approx(10.0)
    # ... nor the braking into it, from 20 m/s: its troughs above 5 m/s are too close.
    stop20 = np.interp(t2, [0, 30, 40, 100, 140, 150], [20, 20, 10, 20, 20, 0])
    assert largest_disturbance(t2, stop20)["peak_s"] == pytest.approx(30.5)


def test_measured_amplification_of_the_excerpt() -> None:
    p = read_platoon(EXCERPT)
    v, _ = on_grid(p, p.time_s)
    d = largest_disturbance(p.time_s, v[:, 0])
    a = amplification(p.time_s, v, d["start_s"], d["end_s"])
    # The lead's drop by 14.4 m/s at Time 354-369 s of run 8; the string amplifies it
    # (the issue: 1.07-1.30 per link, up to 1.5-1.8 over the four followers).
    assert 13.5 < d["drop_mps"] < 15.0 and 70.0 < d["peak_s"] < 80.0
    assert all(1.0 < g < 1.3 for g in a["per_link"])
    assert 1.5 < a["overall"] < 1.8


# ------------------------------------------------------------------------ bad input
def _replay_cli(tmp: Path, data: Path, *flags: str) -> tuple[int, str, str, Path]:
    out = tmp / "out"
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = cli.main(["replay", str(data), "--out", str(out), "--no-recording",
                         "--no-progress", *flags])
    return code, so.getvalue(), se.getvalue(), out


def _bad(df: pd.DataFrame) -> pd.DataFrame:
    return df.head(50).copy()


BAD = {
    "missing column": (lambda d: _bad(d).drop(columns=["Spacing3"]),
                       "row 1: 'Spacing3': missing column (the processed layout of 5"),
    "time not increasing": (lambda d: _bad(d).assign(Time=lambda x: x["Time"].where(
        x.index != 20, x["Time"][19])), "row 22: '281.9': column Time: must increase"),
    "nan stretch": (lambda d: _bad(d).assign(SpeedDoppler3=lambda x: x["SpeedDoppler3"].where(
        ~x.index.isin(range(10, 15)))), "rows 12-16: 'NaN': column SpeedDoppler3: no value"),
    "spacing <= 0": (lambda d: _bad(d).assign(Spacing4=lambda x: x["Spacing4"].where(
        x.index != 7, -0.2)), "row 9: '-0.2': column Spacing4: must be > 0"),
    "not a number": (lambda d: _bad(d).astype({"X2": object}).assign(
        X2=lambda x: x["X2"].where(x.index != 3, "abc")), "row 5: 'abc': column X2: not a number"),
    "count vs labels": (lambda d: _bad(d).drop(columns=["X5", "SpeedDoppler5", "Accel5",
                                                        "Spacing5"]),
                        "Labels.csv row 6: '5 lengths': the labels name 5 vehicles, the "
                        "data file ASta_040719_platoon8_excerpt.csv has 4"),
    "neither layout": (lambda d: _bad(d).rename(columns=lambda c: c.lower()
                                                if c != "Time" else c),
                       "row 1: 'Time,x1,x2,x3...': neither OpenACC layout"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_data_is_one_line_naming_row_and_column_exit_2_nothing_written(
        tmp_path: Path, case: str) -> None:
    make, expected = BAD[case]
    data = _copy_with_labels(tmp_path, make(_excerpt()))
    code, out, err, out_dir = _replay_cli(tmp_path, data)
    assert code == cli.EXIT_BAD_INPUT, (code, err)
    assert "Traceback" not in err and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hev-acc: error: "), err
    assert expected in lines[0], lines[0]
    assert not out_dir.exists() and not list(tmp_path.glob(".out.tmp-*"))


def test_bad_flags_and_missing_file(tmp_path: Path) -> None:
    code, _, err, out = _replay_cli(tmp_path, tmp_path / "nope.csv")
    assert code == 2 and "DATA: '" in err and "no such file" in err and not out.exists()
    code, _, err, out = _replay_cli(tmp_path, EXCERPT, "--duration", "500")
    assert code == 2 and "--duration: 500.0: longer than the record (180 s)" in err
    code, _, err, _ = _replay_cli(tmp_path, EXCERPT, "--controller", "pdi")
    assert code == 2 and "--controller" in err


# --------------------------------------------------------------------- SUMO replays
def _read(out: Path, run: str = "run") -> tuple[dict, pd.DataFrame]:
    rep = json.loads((out / "validation.json").read_text())
    return rep, pd.read_parquet(out / run / "timeseries.parquet")


@pytest.mark.sumo
def test_string_replay_starts_as_measured_and_reports_its_errors(tmp_path: Path) -> None:
    code, stdout, err, out = _replay_cli(tmp_path, EXCERPT, "--controller", "sumo-acc",
                                         "--duration", "60")
    assert code == 0, err
    assert "largest disturbance" in stdout
    rep, ts = _read(out)
    assert rep["complete"] and rep["mode"] == "string" and rep["collisions"] == 0
    assert rep["replayed_s"] == pytest.approx(60.0)
    assert (out / "replay_overlay.png").stat().st_size > 10_000
    p = read_platoon(EXCERPT)
    ids = ["lead", "ego0", "ego1", "ego2", "ego3"]
    first = ts[ts["time_s"] == 0.0].set_index("vehicle")
    # Row 0 is the file's first row (Time 280.0): speeds and bumper-to-bumper gaps.
    np.testing.assert_allclose(first.loc[ids, "speed_mps"], p.speed_mps[0], atol=1e-3)
    np.testing.assert_allclose(first.loc[ids[1:], "gap_m"], p.spacing_m[0], atol=1e-3)
    # The lead drives the measured speed of vehicle 1 on the same clock.
    lead = ts[ts["vehicle"] == "lead"]
    v_meas, s_meas = on_grid(p, lead["time_s"].to_numpy())
    assert np.max(np.abs(lead["speed_mps"].to_numpy() - v_meas[:, 0])) < 0.01
    # validation.json recomputed from the table and the data file.
    for j, f in enumerate(rep["followers"]):
        e = ts[ts["vehicle"] == f"ego{j}"]
        assert f["vehicle"] == j + 2 and f["ego"] == f"ego{j}" and f["type_id"] == j + 2
        assert f["length_m"] == LENGTHS_RUN8[j + 1]
        rmse_s = np.sqrt(np.mean((e["gap_m"].to_numpy() - s_meas[:, j]) ** 2))
        rmse_v = np.sqrt(np.mean((e["speed_mps"].to_numpy() - v_meas[:, j + 1]) ** 2))
        assert f["rmse_spacing_m"] == pytest.approx(rmse_s, rel=1e-9)
        assert f["rmse_speed_mps"] == pytest.approx(rmse_v, rel=1e-9)
        assert f["min_spacing_measured_m"] == pytest.approx(s_meas[:, j].min())
    # The run's scenario.toml reloads to the same replay (its inputs live in the cache).
    from scenarios.config.schema import load_scenario

    again = load_scenario(out / "run" / "scenario.toml")
    assert again.ego.initial_gaps_m == tuple(round(float(x), 6) for x in p.spacing_m[0])
    assert again.lead.profile.kind == "trace" and Path(again.lead.profile.csv).is_file()
    # SUMO holds each car's own length (per-ego vTypes).
    routes = (out / "run" / "routes.rou.xml").read_text()
    for i, length in enumerate(LENGTHS_RUN8[1:]):
        assert f'id="ego{i}"' in routes and f'length="{length:g}"' in routes


@pytest.mark.sumo
def test_plant_replay_behind_the_radar_and_the_link_mode(tmp_path: Path) -> None:
    code, _, err, out = _replay_cli(tmp_path, EXCERPT, "--controller", "smc",
                                    "--duration", "60")
    assert code == 0, err
    rep, ts = _read(out)
    assert rep["complete"] and rep["collisions"] == 0
    first = ts[ts["time_s"] == 0.0].set_index("vehicle")
    p = read_platoon(EXCERPT)
    np.testing.assert_allclose(first.loc[["ego0", "ego3"], "speed_mps"],
                               p.speed_mps[0, [1, 4]], atol=1e-9)
    # --link: one run per follower, each behind its measured leader.
    (tmp_path / "l").mkdir()
    code, _, err, out_l = _replay_cli(tmp_path / "l", EXCERPT, "--controller", "sumo-acc",
                                      "--duration", "30", "--link")
    assert code == 0, err
    rep = json.loads((out_l / "validation.json").read_text())
    assert rep["mode"] == "link" and rep["runs"] == ["link_v2", "link_v3", "link_v4", "link_v5"]
    ts3 = pd.read_parquet(out_l / "link_v4" / "timeseries.parquet")
    lead3 = ts3[ts3["vehicle"] == "lead"]
    v_meas, s_meas = on_grid(p, lead3["time_s"].to_numpy())
    assert np.max(np.abs(lead3["speed_mps"].to_numpy() - v_meas[:, 2])) < 0.01  # car 3
    ego = ts3[ts3["vehicle"] == "ego0"]
    assert ego["gap_m"].iloc[0] == pytest.approx(p.spacing_m[0, 2], abs=1e-3)  # Spacing4
    f4 = rep["followers"][2]
    assert f4["vehicle"] == 4 and f4["run"] == "link_v4" and f4["ego"] == "ego0"
    rmse_v = np.sqrt(np.mean((ego["speed_mps"].to_numpy() - v_meas[:, 3]) ** 2))
    rmse_s = np.sqrt(np.mean((ego["gap_m"].to_numpy() - s_meas[:, 2]) ** 2))
    assert f4["rmse_speed_mps"] == pytest.approx(rmse_v, rel=1e-9)
    assert f4["rmse_spacing_m"] == pytest.approx(rmse_s, rel=1e-9)
    # Per link: the simulated car 4 over its measured leader, car 3, in the window.
    d = rep["disturbance"]
    inside = (lead3["time_s"] >= d["start_s"] - 1e-9).to_numpy() & \
        (lead3["time_s"] <= d["end_s"] + 1e-9).to_numpy()
    v4 = ego["speed_mps"].to_numpy()[inside]
    v3 = v_meas[inside, 2]
    assert d["simulated"]["per_link"][2] == pytest.approx(np.ptp(v4) / np.ptp(v3), rel=1e-9)
    assert d["simulated"]["overall"] == pytest.approx(np.prod(d["simulated"]["per_link"]))


@pytest.mark.sumo
def test_a_run_that_ends_early_is_one_line_exit_1_and_kept(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import scenarios.outputs.writer as writer

    def remove_ego2(k: int, conn: object) -> None:
        if k == 99:
            conn.vehicle.remove("ego2")  # type: ignore[attr-defined]

    orig = writer.run_cosim
    monkeypatch.setattr(writer, "run_cosim",
                        lambda *a, **kw: orig(*a, **{**kw, "step_hook": remove_ego2}))
    code, out, err, out_dir = _replay_cli(tmp_path, EXCERPT, "--controller", "idm",
                                          "--duration", "30")
    assert code == cli.EXIT_FAILED and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hev-acc: replay incomplete: run: "), err
    rep = json.loads((out_dir / "validation.json").read_text())
    assert rep["complete"] is False and rep["errors"] and len(rep["followers"]) == 4
    assert rep["replayed_s"] < 30.0  # compared over the rows the run has
