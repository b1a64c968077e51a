"""Platoon manoeuvres (``[[manoeuvre]]``): the file, the measures, a leave in real SUMO."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from analysis.manoeuvres import (
    GAP_TOLERANCE_FRAC,
    SETTLE_HOLD_S,
    manoeuvre_events,
    settle_index,
)
from scenarios.config.schema import (
    apply_overrides,
    bundled_scenario_path,
    load_scenario,
    scenario_from_dict,
)
from scenarios.cosim.manoeuvres import target_lane


def leave_scenario(**overrides: object):
    return apply_overrides(load_scenario(bundled_scenario_path("platoon_leave")), overrides)


# ------------------------------------------------------------------------ the file
def test_scenarios_without_manoeuvres_keep_their_files() -> None:
    for name in ("highway", "cut_in", "platoon_step", "mixed_traffic"):
        assert "manoeuvre" not in load_scenario(bundled_scenario_path(name)).to_dict()


def test_manoeuvres_round_trip_and_reach_the_written_form() -> None:
    from scenarios.config.resolve import resolved

    sc = leave_scenario()
    (m,) = sc.manoeuvre
    assert (m.kind, m.ego_index, m.time_s) == ("leave", 1, 20.0)
    d = sc.to_dict()
    assert d["manoeuvre"] == [{"kind": "leave", "ego_index": 1, "time_s": 20.0}]
    assert scenario_from_dict(d, base_dir=sc.base_dir) == sc
    assert resolved(sc).to_dict()["manoeuvre"] == d["manoeuvre"]


def test_the_leaver_goes_to_the_next_lane_or_back_from_the_last() -> None:
    assert target_lane(leave_scenario()) == 1
    assert target_lane(leave_scenario(**{"road.lanes": 3, "lead.lane": 2})) == 1
    assert target_lane(leave_scenario(**{"road.lanes": 3, "lead.lane": 1})) == 2


# ------------------------------------------------------------------------ the measures
def test_settle_index_needs_the_whole_hold() -> None:
    w = np.array([0, 1, 1, 0, 1, 1, 1, 1, 0], bool)
    assert settle_index(w, 0, 2) == 4   # 1..2 breaks at 3; 4..6 holds
    assert settle_index(w, 5, 2) == 5
    assert settle_index(w, 0, 4) is None  # no stretch of 5
    assert settle_index(w, 6, 2) is None  # 6..8 breaks at 8
    assert settle_index(w, 9, 0) is None


def _synthetic() -> tuple[np.ndarray, dict[str, np.ndarray], list[dict[str, Any]]]:
    """A lead and three egos at 20 m/s; ego1 leaves at 10 s; ego2's gap error decays
    as 30 exp(-(t - 10.5) / 4) m from its leader change at 10.5 s."""
    dt = 0.1
    t = np.round(np.arange(0.0, 60.0 + dt / 2, dt), 9)
    n_t = t.size
    v = np.full((n_t, 4), 20.0)
    des = np.full((n_t, 4), 35.0)
    gap = des.copy()
    err = np.where(t >= 10.5, 30.0 * np.exp(-(t - 10.5) / 4.0), 0.0)
    gap[:, 3] += err            # ego2 (column 3; the lead is column 0)
    gap[t >= 10.5, 2] = np.inf  # the leaver ego1: nobody ahead in its new lane
    gap[t < 10.5, 2] = 33.0     # its closest approach while still in the string
    sig = {"gap_m": gap, "desired_gap_m": des, "speed_mps": v,
           "accel_mps2": np.zeros((n_t, 4)), "leader_speed_mps": v.copy(),
           "gap_mode": np.ones((n_t, 4)), "control_u": np.zeros((n_t, 4))}
    base = {"kind": "leave", "vehicle": "ego1", "follower": "ego2", "ahead": "ego0"}
    events = [{**base, "time_s": 10.0, "event": "manoeuvre_commanded"},
              {**base, "time_s": 10.2, "event": "manoeuvre_lane_changed"},
              {**base, "time_s": 10.5, "event": "manoeuvre_leader_changed"}]
    return t, sig, events


def test_the_event_against_the_analytic_decay() -> None:
    t, sig, events = _synthetic()
    (ev,) = manoeuvre_events(t, sig, ["lead", "ego0", "ego1", "ego2"], events, 1.5)
    # |e| = 30 exp(-s / 4) <= 0.05 * 35  at  s = 4 ln(30 / 1.75)
    s_settle = 4.0 * np.log(30.0 / (GAP_TOLERANCE_FRAC * 35.0))
    expect = np.ceil(round((10.5 + s_settle) / 0.1, 6)) * 0.1 - 10.0
    assert ev["duration_s"] == pytest.approx(expect, abs=1e-6)
    assert ev["settled"] and ev["gap_tolerance_m"] == pytest.approx(1.75)
    assert (ev["lane_change_s"], ev["leader_change_s"]) == (pytest.approx(0.2),
                                                           pytest.approx(0.5))
    assert ev["vehicles"] == ["ego1", "ego2"] and ev["new_leader"] == "ego0"
    assert ev["max_gap_error_m"] == pytest.approx(30.0)
    assert ev["min_gap_m"] == pytest.approx(33.0)
    assert ev["min_time_gap_s"] == pytest.approx(33.0 / 20.0)
    assert ev["iso15622_compliant"] is True
    # an error that never settles before the run ends: no duration
    sig["gap_m"][:, 3] = sig["desired_gap_m"][:, 3] + np.where(t >= 10.5, 5.0, 0.0)
    (ev,) = manoeuvre_events(t, sig, ["lead", "ego0", "ego1", "ego2"], events, 1.5)
    assert ev["duration_s"] is None and not ev["settled"]


def test_a_hard_brake_in_the_window_is_not_compliant() -> None:
    t, sig, events = _synthetic()
    sig["accel_mps2"][(t > 12.0) & (t < 13.0), 3] = -6.0  # beyond 3.5 m/s^2 at 20 m/s
    (ev,) = manoeuvre_events(t, sig, ["lead", "ego0", "ego1", "ego2"], events, 1.5)
    assert ev["iso15622_compliant"] is False
    assert ev["iso15622"]["pass"]["decel"] is False
    sig["accel_mps2"][:] = 0.0
    sig["accel_mps2"][t > 50.0, 3] = -6.0  # after the gap closed: outside the window
    (ev,) = manoeuvre_events(t, sig, ["lead", "ego0", "ego1", "ego2"], events, 1.5)
    assert ev["iso15622_compliant"] is True


# ------------------------------------------------------------------------ in SUMO
def _run(tmp: Path, hook: Any = None) -> Any:
    from scenarios.cosim.loop import run_cosim

    sc = leave_scenario(**{"output.plots": False, "output.recording": False})
    tmp.mkdir()
    return run_cosim(sc, tmp, progress=False, step_hook=hook)


@pytest.mark.sumo
def test_a_leave_in_sumo(tmp_path: Path) -> None:
    from scenarios.outputs.writer import run_metrics_of

    lanes: list[int] = []
    leaders: list[str] = []

    def hook(k: int, conn: Any) -> None:  # after SUMO's step k -> k + 1
        lanes.append(conn.vehicle.getLaneIndex("ego1"))
        leaders.append((conn.vehicle.getLeader("ego2", 300.0) or ("", -1.0))[0])

    run = _run(tmp_path / "a", hook)
    assert run.complete and run.collisions == []
    m = run_metrics_of(run, None, string_stability=None)
    assert m["overall"]["collisions"] == 0 and "string_stability" not in m
    (ev,) = m["manoeuvres"]
    t = np.round(run.time_s, 9)  # row k: time k * dt (no warm-up)
    t_after = t[1:]              # the hook's samples
    # the leaver ends in the other lane, and got there when the event says
    assert lanes[-1] == 1 and set(lanes[: int(np.searchsorted(t_after, 20.0))]) == {0}
    first = t_after[lanes.index(1)]
    assert first - ev["time_s"] == pytest.approx(ev["lane_change_s"], abs=1e-6)
    assert 0.0 < ev["lane_change_s"] <= 1.0  # an empty lane: SUMO moves it at once
    # the follower's leader becomes the car ahead of the leaver, and stays so
    i_lead = leaders.index("ego0")
    assert t_after[i_lead] - ev["time_s"] == pytest.approx(ev["leader_change_s"], abs=1e-6)
    assert set(leaders[:i_lead]) == {"ego1"} and set(leaders[i_lead:]) == {"ego0"}
    assert ev["vehicles"] == ["ego1", "ego2"] and ev["new_leader"] == "ego0"
    # the gap opens by the leaver's length and its gap, then closes
    gap, des = run.signals["gap_m"][:, 3], run.signals["desired_gap_m"][:, 3]
    err = gap - des
    i0 = int(np.searchsorted(t, ev["time_s"]))
    lengths = run.lengths_m
    jump = gap[i0 + 2] - gap[i0]
    assert jump == pytest.approx(lengths[2] + run.signals["gap_m"][i0, 2], abs=0.5)
    assert ev["max_gap_error_m"] == pytest.approx(np.max(np.abs(err[i0:])), rel=1e-9)
    assert abs(err[-1]) < GAP_TOLERANCE_FRAC * des[-1]
    # duration: inside the band from there for the hold, outside just before
    i_s = int(np.searchsorted(t, ev["time_s"] + ev["duration_s"] - 1e-9))
    hold = int(round(SETTLE_HOLD_S / 0.1))
    band = GAP_TOLERANCE_FRAC * des
    assert np.all(np.abs(err[i_s:i_s + hold + 1]) <= band[i_s:i_s + hold + 1])
    assert abs(err[i_s - 1]) > band[i_s - 1]
    assert 10.0 < ev["duration_s"] < 45.0 and ev["settled"]
    # the minima over the leaver and the follower in the window
    w = slice(i0, i_s + 1)
    g2 = run.signals["gap_m"][w][:, [2, 3]]
    v2 = run.signals["speed_mps"][w][:, [2, 3]]
    assert ev["min_gap_m"] == pytest.approx(np.min(g2[np.isfinite(g2)]), rel=1e-12)
    tg = g2 / v2
    assert ev["min_time_gap_s"] == pytest.approx(np.min(tg[np.isfinite(tg)]), rel=1e-12)
    assert ev["min_time_gap_s"] >= 0.8  # ISO 15622's shortest time gap
    a = run.signals["accel_mps2"][w][:, 3]
    assert ev["iso15622_compliant"] is True and 0.2 < np.max(a) <= 2.0
    # the leaver drives on at its set speed in the other lane, nobody ahead
    assert np.all(np.isinf(run.signals["gap_m"][i0 + 2:, 2]))
    assert run.signals["speed_mps"][-1, 2] == pytest.approx(27.0, abs=0.3)
    # determinism: the same scenario and seed, the same numbers
    again = _run(tmp_path / "b")
    for name, arr in run.signals.items():
        np.testing.assert_array_equal(arr, again.signals[name], err_msg=name)
    assert again.events == run.events


# ------------------------------------------------------------------ figure, recording
def _series_and_events() -> tuple[Any, list[dict[str, Any]]]:
    from analysis.plots import StringSeries

    t = np.round(np.arange(0.0, 30.01, 0.1), 9)
    v = np.full((t.size, 3), 25.0)
    pos = 25.0 * t[:, None] + np.array([300.0, 250.0, 200.0])
    series = StringSeries(time_s=t, vehicles=("lead", "ego0", "ego1"), n_lead=1,
                          speed_mps=v, pos_m=pos, gap_m=None, desired_gap_m=None)
    base = {"kind": "leave", "vehicle": "ego0", "follower": "ego1", "ahead": "lead"}
    events = [{**base, "time_s": 10.0, "event": "manoeuvre_commanded", "to_lane": 1},
              {**base, "time_s": 10.1, "event": "manoeuvre_lane_changed", "to_lane": 1},
              {**base, "time_s": 10.1, "event": "manoeuvre_leader_changed", "leader": "lead"},
              {"time_s": 5.0, "event": "cut_in_added"}]
    return series, events


def test_the_time_space_diagram_marks_the_manoeuvre(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    from analysis.plots import plot_time_space

    series, events = _series_and_events()
    fig = plot_time_space(series, tmp_path / "ts.png", events)
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.texts] == ["ego0 leaves to lane 1"]
    marks = {ln.get_marker(): (ln.get_xdata()[0], ln.get_ydata()[0]) for ln in ax.lines
             if ln.get_marker() in ("o", "v")}
    assert marks["o"] == pytest.approx((10.0, 250.0 + 25.0 * 10.0))   # where ego0 was
    assert marks["v"] == pytest.approx((10.1, 250.0 + 25.0 * 10.1))
    plain = plot_time_space(series, tmp_path / "plain.png")
    assert not plain.axes[0].texts
    plt.close("all")


def test_the_recording_notes_the_manoeuvre(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    from analysis.recording import (
        MANOEUVRE_ENTITY,
        StringSignals,
        read_blueprint,
        read_recording_summary,
        write_recording_arrays,
    )

    series, events = _series_and_events()
    t = series.time_s
    blocks = [StringSignals("lead", t, ["lead"], {"speed_mps": series.speed_mps[:, :1]}),
              StringSignals("ego", t, ["ego0", "ego1"], {"speed_mps": series.speed_mps[:, 1:]})]
    path = write_recording_arrays(tmp_path / "m.rrd", blocks, None, None, events=events)
    info = read_recording_summary(path)["entities"][MANOEUVRE_ENTITY]
    assert info["rows"] == 3 and info["timelines"] == ["sim_time"]
    reader = RrdReader(path)
    texts = []
    for chunk in reader.stream(store=reader.recordings()[0]).to_chunks():
        if chunk.entity_path.lstrip("/") == MANOEUVRE_ENTITY:
            batch = chunk.to_record_batch()
            col = [f.name for f in batch.schema if f.name.endswith("text")][0]
            texts += [str(x[0]) for x in batch.column(col).to_pylist()]
    assert texts == ["ego0: leave commanded, to lane 1 (ego1 will follow lead)",
                     "ego0: in lane 1 (SUMO's lane change)", "ego1: follows lead (ego0 has left)"]
    views = [v for v in read_blueprint(path).values()
             if v.get("ViewBlueprint:class_identifier") == ["TextLog"]]
    assert len(views) == 1
    # without manoeuvres: neither the log nor its view
    plain = write_recording_arrays(tmp_path / "p.rrd", blocks, None, None)
    assert MANOEUVRE_ENTITY not in read_recording_summary(plain)["entities"]
    assert not [v for v in read_blueprint(plain).values()
                if v.get("ViewBlueprint:class_identifier") == ["TextLog"]]


@pytest.mark.sumo
def test_a_leave_run_writes_its_event_figure_and_recording(tmp_path: Path) -> None:
    import json

    from analysis.recording import MANOEUVRE_ENTITY, read_recording_summary
    from scenarios.outputs.writer import run_scenario

    sc = leave_scenario(**{"simulation.duration_s": 30.0})  # the gap has not closed yet
    res = run_scenario(sc, tmp_path / "run", progress=False, recording=True)
    d = tmp_path / "run"
    m = json.loads((d / "metrics.json").read_text())
    (ev,) = m["manoeuvres"]
    assert ev["vehicles"] == ["ego1", "ego2"] and ev["settled"] is False
    assert ev["duration_s"] is None and ev["min_gap_m"] > 0.0
    assert m["overall"]["collisions"] == 0 and "string_stability" not in m
    assert [e["event"] for e in m["events"]] == [
        "manoeuvre_commanded", "manoeuvre_lane_changed", "manoeuvre_leader_changed"]
    assert res.metrics["manoeuvres"][0]["max_gap_error_m"] == ev["max_gap_error_m"]
    assert load_scenario(d / "scenario.toml").manoeuvre == sc.manoeuvre
    assert (d / "time_space.png").is_file()
    assert read_recording_summary(d / "recording.rrd")["entities"][MANOEUVRE_ENTITY][
        "rows"] == 3


@pytest.mark.sumo
def test_the_leaver_waits_for_a_safe_gap_in_the_other_lane(tmp_path: Path) -> None:
    """A car comes up fast in lane 1 beside the leaver (29 m/s against its 25 m/s, its
    own speed forced, so it neither brakes nor swerves): SUMO's lane-change model holds
    the request until the car has passed; asked with lane-change mode 0 instead (the
    request ignores the others' gaps), the leaver moves at once and is run into."""
    from scenarios.cosim.loop import run_cosim
    from scenarios.cosim.routes import ROUTE_ID

    sc = leave_scenario(**{"simulation.duration_s": 30.0, "output.plots": False,
                           "output.recording": False})
    ahead_m: dict[float, float] = {}

    def hook(k: int, conn: Any) -> None:
        v = conn.vehicle
        if k == 189:  # SUMO at 19.0 s: the car 20 m behind the leaver, in lane 1
            p = v.getLanePosition("ego1")
            v.add("blocker", ROUTE_ID, typeID="DEFAULT_VEHTYPE", departLane="1",
                  departPos=f"{p - 20.0:.2f}", departSpeed="29")
            v.setLaneChangeMode("blocker", 0)
            v.setSpeedMode("blocker", 0)
        if k >= 190 and "blocker" in v.getIDList():
            v.setSpeed("blocker", 29.0)
            ahead_m[round((k + 1) * 0.1, 6)] = (v.getLanePosition("blocker")
                                                - v.getLanePosition("ego1"))

    (tmp_path / "run").mkdir()
    run = run_cosim(sc, tmp_path / "run", progress=False, step_hook=hook)
    assert run.complete and run.collisions == []
    changed = [e["time_s"] for e in run.events if e["event"] == "manoeuvre_lane_changed"]
    assert len(changed) == 1 and changed[0] - 20.0 > 3.0  # it waited
    # it changed only once the car was past it and clear ahead (its length and more)
    assert ahead_m[changed[0]] > 5.0
    assert all(d < 5.0 for t, d in ahead_m.items() if t < 20.5)  # blocked at the command
