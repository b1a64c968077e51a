"""SUMO and numerical faults: a clear report, and the data up to the fault kept, marked.

Faults are injected into real SUMO runs: a real binary that is not netconvert, a route
over an edge the network lacks, a vehicle removed mid-run, a car dropped in front of
an ego (a real collision), SUMO raising inside a step, and a controller that returns
NaN.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scenarios import cli
from scenarios.config.schema import apply_overrides, bundled_scenario_path, load_scenario
from scenarios.cosim.loop import run_cosim
from scenarios.outputs.writer import run_to_dir

pytestmark = pytest.mark.sumo


def short(**over: object):
    base = {"simulation.duration_s": 20.0, "ego.count": 3, "background.count": 5,
            "background.vehicles_per_hour": 0.0}
    base.update(over)
    return apply_overrides(load_scenario(bundled_scenario_path("highway")), base)


def one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    err = [e for e in err if "pyarrow" not in e.lower() and "uninstall" not in e.lower()]
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


def test_netconvert_failure_is_reported_and_nothing_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sumo_nets.netbuild as nb
    from scenarios.cosim import sumo_io

    monkeypatch.setenv("HEV_ACC_CACHE", str(tmp_path / "cache"))  # force a fresh build
    # A real SUMO binary that is not netconvert: it rejects netconvert's options.
    monkeypatch.setattr(nb, "netconvert_path", lambda: Path(sumo_io.sumo_binary()))
    out = tmp_path / "run"
    code = cli.main(["run", "--out", str(out), "--duration", "5", "--no-progress"])
    assert code == 1
    line = one_line_error(capsys)
    assert line.startswith("hev-acc: failed: ")
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".run")]


def test_network_without_route_edges(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import dataclasses

    import scenarios.cosim.setup as setup

    real = setup.network_for

    def wrong_edges(sc, road):  # the route names an edge the network does not have
        return dataclasses.replace(real(sc, road), edge_ids=["no_such_edge"])

    monkeypatch.setattr(setup, "network_for", wrong_edges)
    out = tmp_path / "run"
    code = cli.main(["run", "--out", str(out), "--duration", "5", "--no-progress"])
    assert code == 1
    line = one_line_error(capsys)
    assert "SUMO failed to start" in line and "no_such_edge" in line
    assert not out.exists()


def test_vehicle_removed_mid_run_keeps_data_marked_incomplete(tmp_path: Path) -> None:
    def remove_lead(k: int, conn) -> None:
        if k == 99:
            conn.vehicle.remove("lead")

    import scenarios.outputs.writer as runner

    sc = short()
    orig = runner.run_cosim
    out = tmp_path / "run"
    runner.run_cosim = lambda *a, **kw: orig(*a, **{**kw, "step_hook": remove_lead})
    try:
        m = run_to_dir(sc, out, progress=False, recording=True)
    finally:
        runner.run_cosim = orig
    assert m["complete"] is False
    assert "lead" in m["error"] and "t=10.00 s" in m["error"]
    meta = json.loads((out / "metrics.json").read_text())
    assert meta["complete"] is False and meta["error"] == m["error"]
    df = pd.read_parquet(out / "timeseries.parquet")
    lead = df[df["vehicle"] == "lead"]
    # Every complete step before the fault is kept (the removal happened at t = 10 s).
    assert lead["time_s"].max() == pytest.approx(9.9)
    assert (out / "recording.rrd").is_file()


def test_sumo_raising_mid_step(tmp_path: Path) -> None:
    import libsumo

    def boom(k: int, conn) -> None:
        if k == 49:
            raise libsumo.TraCIException("injected failure")

    run = run_cosim(short(), tmp_path, progress=False, step_hook=boom)
    assert not run.complete
    assert "injected failure" in run.error and "t=5.00" in run.error
    assert run.n_steps_done == 50
    assert np.isfinite(run.signals["speed_mps"]).all()


def test_collision_is_a_counted_result(tmp_path: Path) -> None:
    """A car is inserted in the free next lane 15 m ahead of ego0's front, then thrown into
    the string's lane standing still (its speed and lane-change safety off), 8 m ahead
    of ego0: at ~20 m/s ego0 cannot stop in 8 m and runs into it.  SUMO only warns; the
    run goes on and the contact is one event, with ego0 as the collider and the intruder
    as the victim."""
    steps: dict[str, float] = {}

    def drop_car_in_front(k: int, conn) -> None:
        v = conn.vehicle
        if k == 50:
            pos = v.getLanePosition("ego0")
            v.add("intruder", "road", typeID="cutter", depart="now", departLane="1",
                  departPos=f"{pos + 15.0:.2f}", departSpeed=f"{v.getSpeed('ego0'):.2f}")
        if k == 51:
            assert "intruder" in v.getIDList(), "inserted at once in the free lane"
            ahead = v.getLanePosition("intruder") - v.getLength("intruder") - \
                v.getLanePosition("ego0")
            steps["gap_at_drop_m"] = ahead
            v.setSpeedMode("intruder", 0)
            v.setLaneChangeMode("intruder", 0)
            v.setSpeed("intruder", 0.0)
            v.changeLane("intruder", 0, 1.0)
            steps["dropped"] = k

    sc = short(**{"ego.count": 2, "background.count": 0})
    run = run_cosim(sc, tmp_path, progress=False, step_hook=drop_car_in_front)
    assert run.complete, run.error  # a collision is a result, not a failure
    assert steps.get("dropped") == 51  # the stopping branch really ran
    assert 7.0 < steps["gap_at_drop_m"] < 9.0
    assert run.collisions, "ego0 must have hit the stopped car"
    first = run.collisions[0]
    assert (first["collider"], first["victim"]) == ("ego0", "intruder"), run.collisions[:3]
    assert first["type"] == "collision"  # a rear-end collision in the string's lane
    assert 5.2 < first["time_s"] < 7.0
    # One event per contact, not one per step while the cars overlap.
    pairs = [(c["collider"], c["victim"]) for c in run.collisions]
    assert len(pairs) == len(set(pairs))


def test_numerical_fault_names_vehicle_time_and_signal(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import scenarios.cosim.control as ctl

    real_step = ctl.PlantController.step
    calls = {"n": 0}

    def nan_after_3s(self, *a, **kw):
        u, s1, s2 = real_step(self, *a, **kw)
        calls["n"] += 1
        if calls["n"] > 30:
            u = u.copy()
            u[1] = np.nan
        return u, s1, s2

    monkeypatch.setattr(ctl.PlantController, "step", nan_after_3s)
    run = run_cosim(short(), tmp_path, progress=False)
    assert not run.complete
    assert run.error.startswith("numerical fault: ego1 at t=3.00 s")
    assert "u[1]" in run.error and "nan" in run.error
    assert np.isfinite(run.signals["speed_mps"]).all()  # no NaN reached the outputs
