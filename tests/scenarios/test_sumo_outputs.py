"""A run directory is a SUMO configuration of its own, and holds SUMO's own outputs on
request: ``network.net.xml`` and ``run.sumocfg`` always (the real ``sumo -c`` runs them),
``fcd.xml``, ``emission.xml``, ``tripinfo.xml``, ``summary.xml`` only when asked
(``--sumo-output``, ``output.sumo``), read back and checked against the run's own table.
"""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from acc_ctrl.errors import ConfigError
from scenarios import cli, run
from scenarios.config.errors import error_list
from scenarios.config.jsonschema import scenario_json_schema
from scenarios.config.resolve import resolved
from scenarios.config.schema import (
    apply_overrides,
    bundled_scenario_path,
    load_scenario,
    scenario_from_dict,
)
from scenarios.cosim import sumo_io
from scenarios.cosim.roads import load_road, network_for
from scenarios.outputs.files import MARKER
from scenarios.outputs.provenance import scenario_hash
from sumo_nets.road import RoadProfile, write_road_csv

OUTPUT_FILES = ("fcd.xml", "emission.xml", "tripinfo.xml", "summary.xml")


def call(*argv: str) -> tuple[int, str, str]:
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = cli.main(list(argv))
    return code, so.getvalue(), se.getvalue()


def sumo(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """The real ``sumo`` binary of the eclipse-sumo package."""
    return subprocess.run([sumo_io.sumo_binary(), *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


def fcd_rows(path: Path, vid: str) -> pd.DataFrame:
    """``vid``'s rows of an FCD file (sumolib-free: SUMO's XML read with xml.etree)."""
    rows = [(float(ts.get("time")), float(v.get("pos")), float(v.get("speed")))
            for ts in ET.parse(path).getroot().iter("timestep")
            for v in ts.iter("vehicle") if v.get("id") == vid]
    return pd.DataFrame(rows, columns=["time_s", "pos_m", "speed_mps"])


# ----------------------------------------------------------------------------- schema, CLI
def test_output_sumo_is_checked_with_the_rest_of_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[simulation]\nduration_s = -1\n[output]\nsumo = ["fcd", "fdc"]\n')
    with pytest.raises(ConfigError) as info:
        load_scenario(bad)
    lines = sorted(str(e) for e in error_list(info.value))
    assert lines == ["output.sumo[1]: 'fdc': must be one of fcd, emission, tripinfo, summary "
                     "(did you mean fcd?)", "simulation.duration_s: -1.0: must be > 0"]
    for text, want in (('sumo = "fcd"', "output.sumo: 'fcd': must be a list"),
                       ('sumo = ["fcd", "summary", "fcd"]',
                        "output.sumo: ['fcd', 'summary', 'fcd']: fcd given more than once")):
        bad.write_text(f"[output]\n{text}\n")
        with pytest.raises(ConfigError) as info:
            load_scenario(bad)
        assert [str(e) for e in error_list(info.value)] == [want]


def test_output_sumo_round_trips_and_leaves_old_hashes_alone() -> None:
    sc = load_scenario(bundled_scenario_path("highway"))
    assert sc.output.sumo == () and "sumo" not in sc.to_dict()["output"]
    same = apply_overrides(sc, {"output.sumo": []})
    assert scenario_hash(resolved(same).to_dict()) == scenario_hash(resolved(sc).to_dict())
    asked = apply_overrides(sc, {"output.sumo": ["summary", "fcd"]})
    assert asked.to_dict()["output"]["sumo"] == ["summary", "fcd"]
    assert scenario_from_dict(asked.to_dict(), base_dir=sc.base_dir) == asked
    assert scenario_hash(resolved(asked).to_dict()) != scenario_hash(resolved(sc).to_dict())
    prop = scenario_json_schema()["properties"]["output"]["properties"]["sumo"]
    assert prop["type"] == "array" and prop["items"]["enum"] == list(sumo_io.SUMO_OUTPUTS)


@pytest.mark.parametrize("value, want", [
    ("fcd,fdc", "hev-acc: error: --sumo-output: 'fcd,fdc': not a SUMO output: 'fdc' (did you "
                "mean fcd?); choose from fcd, emission, tripinfo, summary"),
    ("tripinfo,", "hev-acc: error: --sumo-output: 'tripinfo,': not a SUMO output: ''; choose "
                  "from fcd, emission, tripinfo, summary"),
    ("fcd,fcd", "hev-acc: error: --sumo-output: 'fcd,fcd': fcd given more than once"),
])
def test_bad_sumo_output_flag_is_one_line(tmp_path: Path, value: str, want: str) -> None:
    code, out, err = call("run", "--out", str(tmp_path / "run"), "--sumo-output", value)
    assert code == 2 and out == "" and err.strip() == want
    assert list(tmp_path.iterdir()) == []


def test_sumo_output_flag_sets_the_field() -> None:
    code, out, err = call("run", "--dry-run", "--sumo-output", "summary, fcd")
    assert code == 0, err
    assert tomllib.loads(out)["output"]["sumo"] == ["summary", "fcd"]


def test_sumo_outputs_need_a_run_directory() -> None:
    with pytest.raises(ConfigError, match=r"^output\.sumo: \['fcd'\]: .*run directory"):
        run("highway", {"output.sumo": ["fcd"], "simulation.duration_s": 2.0})


# ----------------------------------------------------------------------------- SUMO
@pytest.mark.sumo
def test_run_directory_is_a_sumo_configuration(tmp_path: Path) -> None:
    out = tmp_path / "run"
    code, _, err = call("run", "--out", str(out), "--duration", "6", "--vehicles", "2",
                        "--seed", "7", "--no-progress", "--no-recording")
    assert code == 0, err
    names = {p.name for p in out.iterdir()}
    assert {"run.sumocfg", "network.net.xml", "routes.rou.xml"} <= names
    assert not names & set(OUTPUT_FILES)  # SUMO's outputs only when asked
    assert set(json.loads((out / MARKER).read_text())["files"]) == names - {MARKER}
    # the configuration: the run's files by relative path, the run's options
    opts = {el.tag: el.get("value") for el in ET.parse(out / "run.sumocfg").getroot().iter()
            if el.get("value") is not None}
    assert opts["net-file"] == "network.net.xml" and opts["route-files"] == "routes.rou.xml"
    assert opts["step-length"] == "0.1" and opts["seed"] == "7" and opts["end"] == "6.1"
    assert opts["collision.action"] == "warn" and opts["time-to-teleport"] == "-1"
    assert opts["step-method.ballistic"] == "false"
    sc = load_scenario(out / "scenario.toml")
    cached = network_for(sc, load_road(sc)).path
    assert (out / "network.net.xml").read_bytes() == cached.read_bytes()
    # the real sumo reads it, here and from elsewhere (paths relative to the file) ...
    done = sumo("-c", "run.sumocfg", "--end", "5", cwd=out)
    assert done.returncode == 0, done.stderr
    replay = tmp_path / "replay.xml"
    done = sumo("-c", str(out / "run.sumocfg"), "--end", "1", "--fcd-output", str(replay),
                cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    # ... and sets up the run's traffic: the string where the run inserted it
    df = pd.read_parquet(out / "timeseries.parquet")
    for vid in ("lead", "ego0", "ego1"):
        row0 = df[(df["vehicle"] == vid) & (df["step"] == 0)].iloc[0]
        first = fcd_rows(replay, vid).iloc[0]
        assert first["time_s"] == 0.0
        assert first["pos_m"] == pytest.approx(row0["pos_m"], abs=0.006)
    # a replay writes nothing into the run directory
    assert {p.name for p in out.iterdir()} == names


@pytest.mark.sumo
def test_result_save_writes_the_sumo_configuration(tmp_path: Path) -> None:
    res = run("highway", {"simulation.duration_s": 3.0, "background.count": 2})
    out = res.save(tmp_path / "saved", recording=False, plots=False)
    assert (out / "network.net.xml").read_text() == res.network_xml != ""
    assert (out / "run.sumocfg").read_text() == res.sumocfg_xml != ""
    assert not {p.name for p in out.iterdir()} & set(OUTPUT_FILES)
    done = sumo("-c", "run.sumocfg", "--end", "1", cwd=out)
    assert done.returncode == 0, done.stderr


@pytest.mark.sumo
def test_sumo_outputs_are_written_into_the_run_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """All four outputs of a run in which background cars reach the road's end, read back:
    fcd against the run's table, tripinfo against the arrivals SUMO reported, emission and
    summary at every step."""
    import scenarios.outputs.writer as writer

    write_road_csv(RoadProfile.constant_grade(3000.0, 1.0, step_m=50.0, name="flat3k"),
                   tmp_path / "flat3k.csv")
    # background cars up to 50 m short of the 3 km road's end: some arrive within 20 s
    scenario = tmp_path / "arrivals.toml"
    scenario.write_text('name = "arrivals"\n[road]\ncsv = "flat3k.csv"\n'
                        "[simulation]\nduration_s = 20.0\n[ego]\ncount = 3\n"
                        "[background]\ncount = 40\nspread_m = 5000.0\nvehicles_per_hour = 0.0\n")
    arrived: list[str] = []
    real = writer.run_cosim

    def with_probe(*a: Any, **kw: Any) -> Any:
        def probe(k: int, conn: Any) -> None:
            arrived.extend(conn.simulation.getArrivedIDList())
        return real(*a, **{**kw, "step_hook": probe})

    monkeypatch.setattr(writer, "run_cosim", with_probe)
    out = tmp_path / "run"
    code, _, err = call("run", str(scenario), "--out", str(out),
                        "--sumo-output", "fcd,emission,tripinfo,summary",
                        "--no-progress", "--no-recording")
    assert code == 0, err
    marker = json.loads((out / MARKER).read_text())
    assert set(OUTPUT_FILES) <= set(marker["files"])
    metrics = json.loads((out / "metrics.json").read_text())
    steps = metrics["steps"]
    df = pd.read_parquet(out / "timeseries.parquet")
    times = np.sort(df["time_s"].unique())
    assert steps == times.size == 201

    # fcd: every step of the string's cars, where (lane position) and as fast as the
    # run's table says (SUMO writes two decimals)
    for vid in ("lead", "ego0", "ego2"):
        fcd = fcd_rows(out / "fcd.xml", vid)
        ours = df[df["vehicle"] == vid].sort_values("step")
        assert len(fcd) == steps
        np.testing.assert_allclose(fcd["time_s"], ours["time_s"], atol=1e-9)
        np.testing.assert_allclose(fcd["pos_m"], ours["pos_m"], atol=0.006)
        np.testing.assert_allclose(fcd["speed_mps"], ours["speed_mps"], atol=0.006)

    # tripinfo: one per car that arrived (background cars at the road's end), nothing else
    trips = [t.get("id") for t in ET.parse(out / "tripinfo.xml").getroot().iter("tripinfo")]
    assert arrived and sorted(trips) == sorted(arrived)
    assert all(t.startswith("bg") for t in trips)

    # emission: CO2 of every car at every step; the egos emit
    co2: dict[str, list[float]] = {}
    for ts in ET.parse(out / "emission.xml").getroot().iter("timestep"):
        for v in ts.iter("vehicle"):
            co2.setdefault(v.get("id"), []).append(float(v.get("CO2")))
    for vid in ("lead", "ego0", "ego1", "ego2"):
        assert len(co2[vid]) == steps and min(co2[vid]) >= 0.0 and sum(co2[vid]) > 0.0

    # summary: one row per step, with the insertions and the arrivals
    rows = list(ET.parse(out / "summary.xml").getroot().iter("step"))
    np.testing.assert_allclose([float(r.get("time")) for r in rows], times, atol=1e-9)
    n_cars = len(ET.parse(out / "routes.rou.xml").getroot().findall("vehicle"))
    assert int(rows[0].get("inserted")) == n_cars
    assert int(rows[-1].get("arrived")) == len(trips)
