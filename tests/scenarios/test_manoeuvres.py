"""Platoon manoeuvres (``[[manoeuvre]]``): the file, the measures, a leave in real SUMO."""

from __future__ import annotations

import dataclasses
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


def _steady_string() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """60 s at 0.1 s of a lead and three egos at 20 m/s, each at its desired 35 m:
    time, speeds, desired gaps and gaps (columns: the lead, ego0, ego1, ego2)."""
    dt = 0.1
    t = np.round(np.arange(0.0, 60.0 + dt / 2, dt), 9)
    v = np.full((t.size, 4), 20.0)
    des = np.full((t.size, 4), 35.0)
    return t, v, des, des.copy()


def _signals(v: np.ndarray, des: np.ndarray, gap: np.ndarray) -> dict[str, np.ndarray]:
    """The run's signals the event measures read, for speeds, desired gaps and gaps."""
    shape = v.shape
    return {"gap_m": gap, "desired_gap_m": des, "speed_mps": v,
            "accel_mps2": np.zeros(shape), "leader_speed_mps": v.copy(),
            "gap_mode": np.ones(shape), "control_u": np.zeros(shape)}


def _synthetic() -> tuple[np.ndarray, dict[str, np.ndarray], list[dict[str, Any]]]:
    """A lead and three egos at 20 m/s; ego1 leaves at 10 s; ego2's gap error decays
    as 30 exp(-(t - 10.5) / 4) m from its leader change at 10.5 s."""
    t, v, des, gap = _steady_string()
    err = np.where(t >= 10.5, 30.0 * np.exp(-(t - 10.5) / 4.0), 0.0)
    gap[:, 3] += err            # ego2 (column 3; the lead is column 0)
    gap[t >= 10.5, 2] = np.inf  # the leaver ego1: nobody ahead in its new lane
    gap[t < 10.5, 2] = 33.0     # its closest approach while still in the string
    sig = _signals(v, des, gap)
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


# ------------------------------------------------------------- the string's lane change
def lane_change_scenario(**overrides: object):
    return apply_overrides(load_scenario(bundled_scenario_path("platoon_lane_change")),
                           overrides)


def test_a_lane_change_round_trips_without_an_ego_index() -> None:
    sc = lane_change_scenario()
    (m,) = sc.manoeuvre
    assert (m.kind, m.ego_index, m.time_s, m.to_lane) == ("lane_change", None, 15.0, 1)
    d = sc.to_dict()
    assert d["manoeuvre"] == [{"kind": "lane_change", "time_s": 15.0, "to_lane": 1}]
    assert scenario_from_dict(d, base_dir=sc.base_dir) == sc
    assert target_lane(sc, m) == 1
    three = lane_change_scenario(**{"road.lanes": 3, "lead.lane": 1, "manoeuvre": []})
    assert target_lane(three, dataclasses.replace(m, to_lane=0)) == 0
    assert target_lane(three, dataclasses.replace(m, to_lane=None)) == 2


def _lane_change_synthetic() -> tuple[np.ndarray, dict[str, np.ndarray], list[dict[str, Any]]]:
    """A lead and three egos at 20 m/s change lane from 10 s: ego2 across at 10.1 s,
    ego1 waits for a gap until 12.0 s, ego0 and the lead follow at once; re-formed at
    12.5 s.  From there ego0's gap error decays as 20 exp(-s / 3) m and ego1's as
    -12 exp(-s / 5) m (s from 12.5 s); ego2's is 0."""
    t, v, des, gap = _steady_string()
    s = np.clip(t - 12.5, 0.0, None)
    after = t >= 12.5
    gap[:, 1] += np.where(after, 20.0 * np.exp(-s / 3.0), 0.0)
    gap[:, 2] += np.where(after, -12.0 * np.exp(-s / 5.0), 0.0)
    gap[(t >= 10.1) & (t < 12.0), 3] = np.inf  # ego2 across, nobody ahead in lane 1
    gap[(t >= 11.0) & (t < 11.5), 2] = 20.0    # ego1's closest approach
    sig = _signals(v, des, gap)
    base = {"kind": "lane_change", "to_lane": 1}
    events: list[dict[str, Any]] = []
    for i, (vid, asked, moved) in enumerate([("ego2", 10.0, 10.1), ("ego1", 10.1, 12.0),
                                             ("ego0", 12.0, 12.1), ("lead", 12.1, 12.2)]):
        events += [{**base, "time_s": asked, "event": "manoeuvre_commanded", "vehicle": vid,
                    "order": i},
                   {**base, "time_s": moved, "event": "manoeuvre_lane_changed",
                    "vehicle": vid, "order": i}]
    events.append({**base, "time_s": 12.5, "event": "manoeuvre_string_reformed",
                   "vehicle": None})
    return t, sig, events


def test_the_lane_change_event_against_the_analytic_decays() -> None:
    t, sig, events = _lane_change_synthetic()
    (ev,) = manoeuvre_events(t, sig, ["lead", "ego0", "ego1", "ego2"], events, 1.5)
    assert ev["kind"] == "lane_change" and ev["time_s"] == 10.0 and ev["to_lane"] == 1
    assert ev["vehicles"] == ["ego2", "ego1", "ego0", "lead"]
    assert ev["lane_change_s"] == pytest.approx({"ego2": 0.1, "ego1": 2.0, "ego0": 2.1,
                                                 "lead": 2.2})
    assert ev["wait_s"] == pytest.approx({"ego2": 0.1, "ego1": 1.9, "ego0": 0.1, "lead": 0.1})
    assert ev["commanded_s"]["ego1"] == pytest.approx(0.1)
    assert ev["leader_change_s"] == pytest.approx(2.5)
    # every ego within 5 % of 35 m: the later of 3 ln(20 / 1.75) and 5 ln(12 / 1.75)
    tol = GAP_TOLERANCE_FRAC * 35.0
    s_settle = max(3.0 * np.log(20.0 / tol), 5.0 * np.log(12.0 / tol))
    assert s_settle == pytest.approx(5.0 * np.log(12.0 / tol))  # ego1's is the later
    expect = np.ceil(round((12.5 + s_settle) / 0.1, 6)) * 0.1 - 10.0
    assert ev["duration_s"] == pytest.approx(expect, abs=1e-6) and ev["settled"]
    assert ev["max_gap_error_m"] == pytest.approx(20.0)
    assert ev["min_gap_m"] == pytest.approx(20.0)
    assert ev["min_time_gap_s"] == pytest.approx(20.0 / 20.0)
    assert ev["iso15622_compliant"] is True
    # a hard brake of ego2 (the first across) in the window is not compliant
    sig["accel_mps2"][(t > 11.0) & (t < 11.5), 3] = -6.0
    (ev,) = manoeuvre_events(t, sig, ["lead", "ego0", "ego1", "ego2"], events, 1.5)
    assert ev["iso15622_compliant"] is False
    # not re-formed before the run ends: no duration
    (ev,) = manoeuvre_events(t, sig, ["lead", "ego0", "ego1", "ego2"], events[:-1], 1.5)
    assert ev["leader_change_s"] is None and ev["duration_s"] is None and not ev["settled"]


def test_the_ego_across_follows_its_predecessor_in_the_old_lane() -> None:
    """`Manoeuvres.sense`: ego2 is across, ego1 (its predecessor) still in the old lane;
    ego2's law reads ego1 as if ahead in its lane unless its own leader is nearer."""
    from scenarios.cosim.manoeuvres import LaneChangePhase, Manoeuvres
    from scenarios.cosim.state import StringState

    sc = lane_change_scenario(**{"ego.count": 3})
    ids = ["lead", "ego0", "ego1", "ego2"]
    lengths = np.array([4.5, 4.0, 4.2, 4.4])
    man = Manoeuvres(sc, ids, [], 60.0, lengths)
    lc = man._lane_change
    assert lc is not None and lc.order == ["ego2", "ego1", "ego0", "lead"]
    assert not man.guiding  # before its time
    lc.phase, lc.asked = LaneChangePhase.CHANGING, 1
    assert man.guiding
    state = StringState(4)
    state.sensed_gap_m = np.full(4, np.inf)
    state.sensed_leader = np.zeros(4, dtype=bool)
    state.pos_m[:] = [300.0, 260.0, 220.0, 180.0]
    state.speed_mps[:] = [25.0, 24.0, 23.0, 22.0]
    state.accel_mps2[:] = [0.0, 0.1, -0.3, 0.2]
    state.gap_m[:] = [np.inf, 35.5, 35.8, np.inf]  # ego2: nobody ahead in lane 1
    state.has_leader[:] = [False, True, True, False]
    man.sense(state, copy_truth=True)
    assert state.sensed_gap_m[3] == pytest.approx(220.0 - 4.2 - 180.0)
    assert state.sensed_leader[3]
    assert (state.leader_speed_mps[3], state.leader_accel_mps2[3]) == (23.0, -0.3)
    assert state.gap_m[3] == np.inf  # the record keeps the truth
    np.testing.assert_array_equal(state.sensed_gap_m[:3], state.gap_m[:3])
    # a background car 20 m ahead of ego2 in lane 1 is nearer: it stays the leader
    state.gap_m[3], state.has_leader[3] = 20.0, True
    state.leader_speed_mps[3] = 30.0
    man.sense(state, copy_truth=True)
    assert (state.sensed_gap_m[3], state.leader_speed_mps[3]) == (20.0, 30.0)
    lc.phase = LaneChangePhase.REFORMING
    assert not man.guiding and man.senses
    # not guiding: the ideal sensor's view is still the truth, every step
    state.gap_m[:] = [np.inf, 30.0, 31.0, 32.0]
    man.sense(state, copy_truth=True)
    np.testing.assert_array_equal(state.sensed_gap_m, state.gap_m)
    assert not Manoeuvres(lane_change_scenario(**{"manoeuvre": []}), ids, [], 60.0,
                          lengths).senses


@pytest.mark.sumo
def test_a_lane_change_behind_the_ideal_sensor(tmp_path: Path) -> None:
    """The ideal sensor (no radar stage): the ACC law still sees its leader before,
    during and after the change (its view apart from the record's truth)."""
    sc = lane_change_scenario(**{"ego.sensor.kind": "ideal", "simulation.duration_s": 40.0,
                                 "output.plots": False, "output.recording": False})
    (tmp_path / "a").mkdir()
    run = run_cosim_(sc, tmp_path / "a")
    assert run.complete and run.collisions == []
    t = np.round(run.time_s, 9)
    err = run.signals["gap_m"][:, 1:] - run.signals["desired_gap_m"][:, 1:]
    assert np.all(np.abs(err[(t > 5.0) & (t < 15.0)]) < 1.0)  # following, not free
    assert [e["event"] for e in run.events][-1] == "manoeuvre_string_reformed"
    # at 40 s the front three are back in the band; ego3, held up behind a background
    # car, closes its gap (SUMO's leader is again its predecessor: the law sees it)
    assert np.all(np.abs(err[-1, :3]) <= GAP_TOLERANCE_FRAC * run.signals["desired_gap_m"][-1, 1:4])
    assert 0.0 < err[-1, 3] < err[-50, 3] - 2.0


@pytest.mark.sumo
def test_a_lane_change_in_sumo(tmp_path: Path) -> None:
    from scenarios.outputs.writer import run_metrics_of

    string = ["lead", "ego0", "ego1", "ego2", "ego3"]
    lanes: list[list[int]] = []
    leaders: list[list[str]] = []
    # the nearest background car behind ego2 in lane 1: (how far behind, m; its speed)
    behind2: list[tuple[float, float]] = []

    def hook(k: int, conn: Any) -> None:  # after SUMO's step k -> k + 1
        v = conn.vehicle
        lanes.append([v.getLaneIndex(x) for x in string])
        leaders.append([(v.getLeader(x, 300.0) or ("", -1.0))[0] for x in string[1:]])
        x2 = v.getLanePosition("ego2")
        back = [(x2 - v.getLanePosition(b), v.getSpeed(b)) for b in v.getIDList()
                if b.startswith("bg") and v.getLaneIndex(b) == 1 and v.getLanePosition(b) < x2]
        behind2.append(min(back, default=(np.inf, np.nan)))

    sc = lane_change_scenario(**{"output.plots": False, "output.recording": False})
    (tmp_path / "a").mkdir()
    run = run_cosim_(sc, tmp_path / "a", hook)
    assert run.complete and run.collisions == []
    assert run.position_mismatch_m == 0.0  # the lane change moves nobody along the road
    m = run_metrics_of(run, None, string_stability=None)
    assert m["overall"]["collisions"] == 0 and "string_stability" not in m
    (ev,) = m["manoeuvres"]
    assert ev["vehicles"] == ["ego3", "ego2", "ego1", "ego0", "lead"] and ev["to_lane"] == 1
    t_after = np.round(run.time_s, 9)[1:]  # the hook's samples
    lane = np.array(lanes)
    # SUMO's lane indices: all in lane 0 before the command, all in lane 1 at the end,
    # nobody ever back; each first in lane 1 when the event says, back to front
    assert np.all(lane[t_after <= 15.0] == 0) and np.all(lane[-1] == 1)
    assert np.all(np.diff(lane, axis=0) >= 0)
    first = {vid: float(t_after[np.argmax(lane[:, j] == 1)]) for j, vid in enumerate(string)}
    order = sorted(string, key=lambda x: first[x])
    assert order == ev["vehicles"]
    assert all(first[a] < first[b] for a, b in zip(order[:-1], order[1:], strict=True))
    for vid in string:
        assert first[vid] - ev["time_s"] == pytest.approx(ev["lane_change_s"][vid], abs=1e-6)
    # each asked in the step the one behind it was across, not before
    for behind, ahead in zip(order[:-1], order[1:], strict=True):
        assert ev["commanded_s"][ahead] == pytest.approx(ev["lane_change_s"][behind])
    # the gaps matter: when asked, ego2 had a faster car close behind it in lane 1;
    # SUMO held the change until that car (cooperating, by SUMO's model) had slowed
    # below ego2's speed, then let ego2 in ahead of it
    assert ev["wait_s"]["ego2"] > 1.0
    v2 = run.signals["speed_mps"][1:, 3]
    i_ask = int(np.searchsorted(t_after, ev["time_s"] + ev["commanded_s"]["ego2"] - 1e-9))
    i_in = int(np.searchsorted(t_after, first["ego2"] - 1e-9))
    assert behind2[i_ask][0] < 15.0 and behind2[i_ask][1] > v2[i_ask] + 5.0
    assert behind2[i_in - 1][1] < v2[i_in - 1]
    # the string re-formed: every ego behind its predecessor, from then on
    # (SUMO's getLeader, in the new lane) and from then on
    lead_ok = np.array([ld == string[:-1] for ld in leaders]) & np.all(lane == 1, axis=1)
    i_ref = int(np.argmax(lead_ok))
    assert t_after[i_ref] - ev["time_s"] == pytest.approx(ev["leader_change_s"], abs=1e-6)
    assert lead_ok[i_ref:].all() and ev["leader_change_s"] > ev["lane_change_s"]["lead"]
    # duration: every ego inside the band from there for the hold, not just before
    t = np.round(run.time_s, 9)
    gap, des = run.signals["gap_m"][:, 1:], run.signals["desired_gap_m"][:, 1:]
    err = gap - des
    band = GAP_TOLERANCE_FRAC * des
    i0 = int(np.searchsorted(t, ev["time_s"]))
    i_s = int(np.searchsorted(t, ev["time_s"] + ev["duration_s"] - 1e-9))
    hold = int(round(SETTLE_HOLD_S / 0.1))
    assert ev["settled"] and 10.0 < ev["duration_s"] < 75.0 - 15.0 - SETTLE_HOLD_S
    assert np.all(np.abs(err[i_s:i_s + hold + 1]) <= band[i_s:i_s + hold + 1])
    assert not np.all(np.abs(err[i_s - 1]) <= band[i_s - 1])
    assert np.all(np.abs(err[-1]) <= band[-1])
    # the minima over every ego in the window, and determinism
    _window_minima_and_rerun(ev, run, sc, tmp_path, slice(i0, i_s + 1), slice(1, None))


def _window_minima_and_rerun(ev: dict[str, Any], run: Any, sc: Any, tmp_path: Path,
                             window: slice, cols: slice) -> None:
    """The event's smallest gap and time gap are those of the columns ``cols`` of the
    record over ``window`` (never below ISO 15622's shortest time gap, compliant);
    the same scenario and seed give the same numbers and events again."""
    g = run.signals["gap_m"][window, cols]
    v = run.signals["speed_mps"][window, cols]
    assert ev["min_gap_m"] == pytest.approx(np.min(g[np.isfinite(g)]), rel=1e-12)
    tg = g / v
    assert ev["min_time_gap_s"] == pytest.approx(np.min(tg[np.isfinite(tg)]), rel=1e-12)
    assert ev["min_time_gap_s"] >= 0.8 and ev["iso15622_compliant"] is True
    (tmp_path / "b").mkdir()
    again = run_cosim_(sc, tmp_path / "b")
    for name, arr in run.signals.items():
        np.testing.assert_array_equal(arr, again.signals[name], err_msg=name)
    assert again.events == run.events


def run_cosim_(sc: Any, work: Path, hook: Any = None) -> Any:
    from scenarios.cosim.loop import run_cosim

    return run_cosim(sc, work, progress=False, step_hook=hook)


def test_the_time_space_diagram_labels_a_lane_change_once(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    from analysis.plots import plot_time_space

    series, _ = _series_and_events()
    base = {"kind": "lane_change", "to_lane": 1}
    events = [{**base, "time_s": 10.0, "event": "manoeuvre_commanded", "vehicle": "ego1",
               "order": 0},
              {**base, "time_s": 10.1, "event": "manoeuvre_lane_changed", "vehicle": "ego1",
               "order": 0},
              {**base, "time_s": 10.1, "event": "manoeuvre_commanded", "vehicle": "ego0",
               "order": 1},
              {**base, "time_s": 12.0, "event": "manoeuvre_string_reformed", "vehicle": None}]
    ax = plot_time_space(series, tmp_path / "ts.png", events).axes[0]
    assert [t.get_text() for t in ax.texts] == ["string to lane 1, back to front (from ego1)"]
    circles = [ln for ln in ax.lines if ln.get_marker() == "o"]
    assert len(circles) == 2
    plt.close("all")


@pytest.mark.sumo
def test_a_lane_change_run_writes_its_event_figure_and_recording(tmp_path: Path) -> None:
    import json

    from analysis.recording import MANOEUVRE_ENTITY, manoeuvre_text, read_recording_summary
    from scenarios.outputs.writer import run_scenario

    sc = lane_change_scenario(**{"simulation.duration_s": 30.0})  # not yet settled
    run_scenario(sc, tmp_path / "run", progress=False, recording=True)
    d = tmp_path / "run"
    m = json.loads((d / "metrics.json").read_text())
    (ev,) = m["manoeuvres"]
    assert ev["kind"] == "lane_change" and ev["settled"] is False
    assert m["overall"]["collisions"] == 0
    names = [e["event"] for e in m["events"]]
    assert names == ["manoeuvre_commanded", "manoeuvre_lane_changed"] * 5 + [
        "manoeuvre_string_reformed"]
    assert load_scenario(d / "scenario.toml").manoeuvre == sc.manoeuvre
    assert (d / "time_space.png").is_file()
    assert read_recording_summary(d / "recording.rrd")["entities"][MANOEUVRE_ENTITY][
        "rows"] == 11
    assert manoeuvre_text(m["events"][-1]) == (
        "string re-formed in lane 1 (every ego behind its predecessor)")


@pytest.mark.sumo
def test_after_a_leave_v2v_comes_from_the_new_leader(tmp_path: Path) -> None:
    # Cooperative string, ideal sensor, a lossless link (0.1 s period, 0.1 s latency):
    # what the follower's ACC law reads of its leader's acceleration is the V2V
    # message, its sender's acceleration one step earlier: ego1's before the leave,
    # ego0's once ego0 is its leader (not the radar's current value: radar-only).
    from scenarios.cosim.loop import run_cosim

    sc = leave_scenario(**{"output.plots": False, "output.recording": False,
                           "simulation.duration_s": 35.0, "ego.cooperative": True,
                           "ego.sensor.kind": "ideal", "v2v.packet_loss": 0.0,
                           "v2v.period_s": 0.1, "v2v.latency_s": 0.1})
    (tmp_path / "a").mkdir()
    run = run_cosim(sc, tmp_path / "a", progress=False)
    assert run.complete and run.collisions == []
    changed = next(e for e in run.events if e["event"] == "manoeuvre_leader_changed")
    t = np.round(run.time_s, 9)
    k0 = int(np.searchsorted(t, changed["time_s"] - 1e-9))
    la, acc = run.signals["leader_accel_mps2"], run.signals["accel_mps2"]
    before = slice(5, int(np.searchsorted(t, 19.0)))
    np.testing.assert_array_equal(la[before, 3], acc[before.start - 1:before.stop - 1, 2])
    after = slice(k0 + 2, len(t) - 1)  # the last row has no control (NaN)
    assert after.stop - after.start > 100
    np.testing.assert_array_equal(la[after, 3], acc[after.start - 1:after.stop - 1, 1])
    assert np.abs(np.diff(acc[after, 1])).max() > 0  # ego0 does accelerate


# ------------------------------------------------------------------------ the join
def join_scenario(**overrides: object):
    return apply_overrides(load_scenario(bundled_scenario_path("platoon_join")), overrides)


def test_a_join_round_trips_and_departs_beside_its_place() -> None:
    from scenarios.cosim.routes import departure_positions_m, ego_vehicle_params, joiner

    sc = join_scenario()
    (m,) = sc.manoeuvre
    assert (m.kind, m.ego_index, m.time_s, m.from_lane, m.to_lane) == ("join", 2, 15.0,
                                                                        None, None)
    d = sc.to_dict()
    assert d["manoeuvre"] == [{"kind": "join", "ego_index": 2, "time_s": 15.0}]
    assert scenario_from_dict(d, base_dir=sc.base_dir) == sc
    assert joiner(sc) == (2, 1) and target_lane(sc, m) == 0
    three = join_scenario(**{"road.lanes": 3, "lead.lane": 1})
    assert joiner(three) == (2, 2)
    assert joiner(dataclasses.replace(three, manoeuvre=(dataclasses.replace(
        m, from_lane=0),))) == (2, 0)
    assert joiner(leave_scenario()) is None
    # the string closes up without the joiner; the joiner departs at its own gap behind
    # ego1, beside ego3 (the same gaps and lengths: level with it)
    params = ego_vehicle_params(sc, np.random.default_rng(0))
    ids, pos = departure_positions_m(sc, params, 25.0)
    gap = 2.0 + 1.5 * 25.0 + 3.0  # standstill + time gap x speed + the departure slack
    length = float(np.asarray(params.length_m).reshape(-1)[0])
    assert ids == ["lead", "ego0", "ego1", "ego2", "ego3"]
    back = np.array(pos) - np.array([sc.lead.length_m, length, length, length, length])
    string = [0, 1, 2, 4]  # lead, ego0, ego1, ego3 in lane 0
    np.testing.assert_allclose(back[string[:-1]] - np.array(pos)[string[1:]], gap)
    assert pos[3] == pytest.approx(pos[4]) and pos[3] == pytest.approx(back[2] - gap)


def test_the_joiner_and_the_follower_read_each_other_across_the_lanes() -> None:
    """`Manoeuvres.sense` for a join: before the command the joiner (ego1 here) follows
    its predecessor ego0 from the other lane; from the command the follower ego2 follows
    the joiner; once it is in the lane nobody is guided."""
    from scenarios.cosim.manoeuvres import JoinPhase, Manoeuvres
    from scenarios.cosim.state import StringState

    sc = join_scenario(**{"ego.count": 3, "manoeuvre": [{"kind": "join", "ego_index": 1,
                                                         "time_s": 15.0}]})
    ids = ["lead", "ego0", "ego1", "ego2"]
    lengths = np.array([4.5, 4.0, 4.2, 4.4])
    man = Manoeuvres(sc, ids, [], 60.0, lengths)
    jn = man._join
    assert man.senses and jn is not None and jn.phase is JoinPhase.PENDING
    assert (jn.joiner, jn.follower, jn.ahead, jn.lane, jn.from_lane) == (
        "ego1", "ego2", "ego0", 0, 1)
    state = StringState(4)
    state.sensed_gap_m = np.full(4, np.inf)
    state.sensed_leader = np.zeros(4, dtype=bool)
    state.pos_m[:] = [300.0, 260.0, 220.0, 221.0]  # ego1 in lane 1 beside ego2
    state.speed_mps[:] = [25.0, 24.0, 23.0, 22.0]
    state.accel_mps2[:] = [0.0, 0.1, -0.3, 0.2]
    state.gap_m[:] = [np.inf, 35.5, np.inf, 34.5]  # ego2's true leader: ego0
    state.has_leader[:] = [False, True, False, True]
    man.sense(state, copy_truth=True)
    assert state.sensed_gap_m[2] == pytest.approx(260.0 - 4.0 - 220.0) and state.sensed_leader[2]
    assert (state.leader_speed_mps[2], state.leader_accel_mps2[2]) == (24.0, 0.1)
    assert state.sensed_gap_m[3] == 34.5  # not yet: ego2 follows ego0
    assert state.gap_m[2] == np.inf  # the record keeps the truth
    jn.phase = JoinPhase.OPENING
    man.sense(state, copy_truth=True)
    assert state.sensed_gap_m[3] == pytest.approx(220.0 - 4.2 - 221.0)  # behind: < 0
    assert (state.leader_speed_mps[3], state.leader_accel_mps2[3]) == (23.0, -0.3)
    # ... and for the V2V link the vehicle each follows is its leader
    assert state.leader_index[2] == 1 and state.leader_index[3] == 2
    assert man.join_gaps_m == pytest.approx((36.0, -5.2))
    assert state.gap_m[3] == 34.5
    # a car nearer ahead of the joiner in its own lane stays its leader
    state.gap_m[2], state.has_leader[2], state.leader_speed_mps[2] = 20.0, True, 30.0
    man.sense(state, copy_truth=True)
    assert (state.sensed_gap_m[2], state.leader_speed_mps[2]) == (20.0, 30.0)
    jn.phase = JoinPhase.REFORMING
    state.gap_m[:] = [np.inf, 30.0, 31.0, 32.0]
    man.sense(state, copy_truth=True)
    np.testing.assert_array_equal(state.sensed_gap_m, state.gap_m)


def _join_synthetic() -> tuple[np.ndarray, dict[str, np.ndarray], list[dict[str, Any]]]:
    """A lead and three egos at 20 m/s; ego1 joins between ego0 and ego2, commanded at
    10 s: ego2's gap to ego0 grows by 39.5 m (4.5 m + 35 m) until the gap is open at
    20 s, SUMO moves ego1 at 20.1 s, the string re-forms at 20.1 s; from there ego1's
    gap error decays as 6 exp(-s / 2) m and ego2's as -4 exp(-s / 3) m (s from 20.1 s)."""
    t, v, des, gap = _steady_string()
    ramp = np.clip((t - 10.0) / 10.0, 0.0, 1.0)
    before = t < 20.1
    gap[:, 3] = np.where(before, 35.0 + 39.5 * ramp, gap[:, 3])
    gap[before, 2] = np.inf  # the joiner: nobody ahead in lane 1
    s = np.clip(t - 20.1, 0.0, None)
    gap[~before, 2] += 6.0 * np.exp(-s[~before] / 2.0)
    gap[~before, 3] -= 4.0 * np.exp(-s[~before] / 3.0)
    sig = _signals(v, des, gap)
    base = {"kind": "join", "vehicle": "ego1", "follower": "ego2", "ahead": "ego0",
            "to_lane": 0, "from_lane": 1}
    events = [{**base, "time_s": 10.0, "event": "manoeuvre_commanded"},
              {**base, "time_s": 20.0, "event": "manoeuvre_gap_opened"},
              {**base, "time_s": 20.1, "event": "manoeuvre_lane_changed"},
              {**base, "time_s": 20.1, "event": "manoeuvre_string_reformed"}]
    return t, sig, events


def test_the_join_event_against_the_analytic_decays() -> None:
    t, sig, events = _join_synthetic()
    (ev,) = manoeuvre_events(t, sig, ["lead", "ego0", "ego1", "ego2"], events, 1.5)
    assert ev["kind"] == "join" and ev["time_s"] == 10.0
    assert ev["vehicles"] == ["ego1", "ego2"] and ev["predecessor"] == "ego0"
    assert (ev["from_lane"], ev["to_lane"]) == (1, 0)
    assert (ev["gap_open_s"], ev["lane_change_s"], ev["leader_change_s"]) == (
        pytest.approx(10.0), pytest.approx(10.1), pytest.approx(10.1))
    assert ev["gap_opened_m"] == pytest.approx(39.5)
    tol = GAP_TOLERANCE_FRAC * 35.0
    s_settle = max(2.0 * np.log(6.0 / tol), 3.0 * np.log(4.0 / tol))
    expect = np.ceil(round((20.1 + s_settle) / 0.1, 6)) * 0.1 - 10.0
    assert ev["duration_s"] == pytest.approx(expect, abs=1e-6) and ev["settled"]
    assert ev["max_gap_error_m"] == pytest.approx(6.0)
    assert ev["min_gap_m"] == pytest.approx(31.0, abs=1e-9)  # ego2's at the re-forming
    assert ev["min_time_gap_s"] == pytest.approx(31.0 / 20.0)
    assert ev["iso15622_compliant"] is True
    # a hard brake of the follower while it opens the gap is in the window
    sig["accel_mps2"][(t > 12.0) & (t < 13.0), 3] = -6.0
    (ev,) = manoeuvre_events(t, sig, ["lead", "ego0", "ego1", "ego2"], events, 1.5)
    assert ev["iso15622_compliant"] is False
    # never in the lane: no lane change, no re-forming, no duration
    (ev,) = manoeuvre_events(t, sig, ["lead", "ego0", "ego1", "ego2"], events[:2], 1.5)
    assert ev["lane_change_s"] is None and ev["leader_change_s"] is None
    assert ev["gap_opened_m"] is None and ev["duration_s"] is None and not ev["settled"]


@pytest.mark.sumo
def test_a_join_in_sumo(tmp_path: Path) -> None:
    from acc_ctrl.spacing import JERK_WINDOW_S, IsoEnvelope
    from scenarios.cosim.routes import EGO_MIN_GAP_M
    from scenarios.outputs.writer import run_metrics_of

    lanes: list[int] = []
    leaders: list[tuple[str, str]] = []
    dist3: list[float] = []  # SUMO's getLeader distance of ego3, m
    taus: list[list[float]] = []  # the headway SUMO's models read for ego1..ego3, s

    def hook(k: int, conn: Any) -> None:  # after SUMO's step k -> k + 1
        v = conn.vehicle
        lanes.append(v.getLaneIndex("ego2"))
        l2 = v.getLeader("ego2", 300.0) or ("", -1.0)
        l3 = v.getLeader("ego3", 300.0) or ("", -1.0)
        leaders.append((l2[0], l3[0]))
        dist3.append(l3[1])
        taus.append([v.getTau(x) for x in ("ego1", "ego2", "ego3")])

    sc = join_scenario(**{"output.plots": False, "output.recording": False})
    (tmp_path / "a").mkdir()
    run = run_cosim_(sc, tmp_path / "a", hook)
    assert run.complete and run.collisions == []
    assert run.position_mismatch_m == 0.0
    m = run_metrics_of(run, None, string_stability=None)
    assert m["overall"]["collisions"] == 0
    (ev,) = m["manoeuvres"]
    assert ev["vehicles"] == ["ego2", "ego3"] and ev["predecessor"] == "ego1"
    assert [e["event"] for e in run.events] == [
        "manoeuvre_commanded", "manoeuvre_gap_opened", "manoeuvre_lane_changed",
        "manoeuvre_string_reformed"]
    t = np.round(run.time_s, 9)
    t_after = t[1:]  # the hook's samples
    lane = np.array(lanes)
    # SUMO's lane index: lane 1 until the change the event says, lane 0 from then on
    i_in = int(np.argmax(lane == 0))
    assert np.all(lane[:i_in] == 1) and np.all(lane[i_in:] == 0)
    assert t_after[i_in] - ev["time_s"] == pytest.approx(ev["lane_change_s"], abs=1e-6)
    # SUMO moved it in the step after the request: the gap was open by SUMO's model too
    assert ev["lane_change_s"] - ev["gap_open_s"] == pytest.approx(0.1, abs=1e-6)
    assert 5.0 < ev["gap_open_s"] < 35.0
    # while it was asked (SUMO's step i_in), the joiner, its predecessor and the
    # follower showed SUMO the ACC's time gap; their vType's step before and after
    tau = np.array(taus)
    assert np.all(tau[i_in] == 1.5)
    assert np.all(tau[:i_in] == 0.1) and np.all(tau[i_in + 1:] == 0.1)
    # SUMO's leaders: ego3 behind ego1 until the change, behind ego2 from then on, ego2
    # behind ego1 in lane 0 (nobody ahead of it in lane 1 before)
    assert {ld[1] for ld in leaders[:i_in]} == {"ego1"}
    assert {ld for ld in leaders[i_in:]} == {("ego1", "ego2")}
    assert {ld[0] for ld in leaders[:i_in]} == {""}
    assert t_after[i_in] - ev["time_s"] == pytest.approx(ev["leader_change_s"], abs=1e-6)
    # before the command nothing opens: ego3 keeps its gap to ego1, ego2 its station
    gap, des = run.signals["gap_m"], run.signals["desired_gap_m"]
    i0 = int(np.searchsorted(t, ev["time_s"]))
    assert np.all(np.abs(gap[:i0, 4] - des[:i0, 4]) < 1.5)
    # the gap opened: ego3's gap to ego1 grew by about ego2's length and its desired gap
    length2 = run.lengths_m[3]
    i_lc = int(np.searchsorted(t, ev["time_s"] + ev["lane_change_s"] - 1e-9))
    expected = length2 + des[i_lc - 1, 3]
    assert ev["gap_opened_m"] == pytest.approx(gap[i_lc - 1, 4] - gap[i0, 4])
    assert ev["gap_opened_m"] == pytest.approx(expected, abs=2 * GAP_TOLERANCE_FRAC
                                               * des[i_lc - 1, 4])
    # ... and SUMO agrees: ego3's getLeader distance (to ego1) before the change, moved
    # on by one step of the two cars' speeds, is the one to ego2 after it plus ego2's
    # length and ego2's gap to ego1
    d_before = dist3[i_in - 1] + EGO_MIN_GAP_M
    assert d_before == pytest.approx(gap[i_lc - 1, 4], abs=1e-6)
    assert dist3[i_in] + EGO_MIN_GAP_M == pytest.approx(gap[i_lc, 4], abs=1e-6)
    v = run.signals["speed_mps"]
    assert gap[i_lc, 4] + length2 + gap[i_lc, 3] == pytest.approx(
        d_before + 0.1 * (v[i_lc, 2] - v[i_lc, 4]), abs=1e-6)
    # the follower opened it within the ISO 15622 envelope: its acceleration, its
    # deceleration at its speed and its jerk averaged over 1 s within the limits
    env = IsoEnvelope()
    a3, v3 = run.signals["accel_mps2"][:, 4], run.signals["speed_mps"][:, 4]
    assert np.min(a3[i0:i_lc]) < -1.0  # it did brake to open the gap
    assert np.all(-a3 <= env.decel_limit_mps2(v3) + 1e-9)
    assert np.max(a3) <= env.accel_max_mps2
    n = int(round(JERK_WINDOW_S / 0.1))
    jerk = (a3[n:] - a3[:-n]) / JERK_WINDOW_S
    assert np.all(np.abs(jerk) <= env.jerk_limit_mps3(v3[n:]) + 1e-9)
    # settled: both gaps inside the band from there for the hold, not just before
    err = gap[:, 3:5] - des[:, 3:5]
    band = GAP_TOLERANCE_FRAC * des[:, 3:5]
    i_s = int(np.searchsorted(t, ev["time_s"] + ev["duration_s"] - 1e-9))
    hold = int(round(SETTLE_HOLD_S / 0.1))
    assert ev["settled"] and np.all(np.abs(err[i_s:i_s + hold + 1]) <= band[i_s:i_s + hold + 1])
    assert np.all(np.abs(err[-1]) <= band[-1])
    # the minima over the two in the window, and determinism
    _window_minima_and_rerun(ev, run, sc, tmp_path, slice(i0, i_s + 1), slice(3, 5))


def test_the_time_space_diagram_and_the_recording_note_a_join(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    from analysis.plots import plot_time_space
    from analysis.recording import manoeuvre_text

    series, _ = _series_and_events()
    base = {"kind": "join", "vehicle": "ego0", "follower": "ego1", "ahead": "lead",
            "to_lane": 0, "from_lane": 1}
    events = [{**base, "time_s": 10.0, "event": "manoeuvre_commanded"},
              {**base, "time_s": 20.0, "event": "manoeuvre_gap_opened"},
              {**base, "time_s": 20.1, "event": "manoeuvre_lane_changed"},
              {**base, "time_s": 20.1, "event": "manoeuvre_string_reformed",
               "leaders": {"ego0": "lead", "ego1": "ego0"}}]
    ax = plot_time_space(series, tmp_path / "ts.png", events).axes[0]
    assert [t.get_text() for t in ax.texts] == ["ego0 joins from lane 1"]
    marks = {ln.get_marker(): (ln.get_xdata()[0], ln.get_ydata()[0]) for ln in ax.lines
             if ln.get_marker() in ("o", "s", "v")}
    assert marks["o"] == pytest.approx((10.0, 250.0 + 25.0 * 10.0))   # where ego0 was
    assert marks["s"] == pytest.approx((20.0, 250.0 + 25.0 * 20.0))
    assert marks["v"] == pytest.approx((20.1, 250.0 + 25.0 * 20.1))
    plt.close("all")
    assert [manoeuvre_text(e) for e in events] == [
        "ego0: join commanded, from lane 1 behind lead (ego1 opens the gap)",
        "ego0: gap open, asked to change to lane 0",
        "ego0: in lane 0 (SUMO's lane change)",
        "string re-formed in lane 0 (every ego behind its predecessor)"]


@pytest.mark.sumo
def test_a_join_run_writes_its_event_figure_and_recording(tmp_path: Path) -> None:
    import json

    from analysis.recording import MANOEUVRE_ENTITY, read_recording_summary
    from scenarios.outputs.writer import run_scenario

    sc = join_scenario(**{"simulation.duration_s": 25.0})  # the gap not open yet
    run_scenario(sc, tmp_path / "run", progress=False, recording=True)
    d = tmp_path / "run"
    m = json.loads((d / "metrics.json").read_text())
    (ev,) = m["manoeuvres"]
    assert ev["kind"] == "join" and ev["vehicles"] == ["ego2", "ego3"]
    assert ev["gap_open_s"] is None and ev["settled"] is False and ev["min_gap_m"] > 0.0
    assert m["overall"]["collisions"] == 0 and "string_stability" not in m
    assert [e["event"] for e in m["events"]] == ["manoeuvre_commanded"]
    assert load_scenario(d / "scenario.toml").manoeuvre == sc.manoeuvre
    assert (d / "time_space.png").is_file()
    assert read_recording_summary(d / "recording.rrd")["entities"][MANOEUVRE_ENTITY][
        "rows"] == 1


@pytest.mark.sumo
@pytest.mark.parametrize("overrides", [
    {"manoeuvre": [{"kind": "join", "ego_index": 0, "time_s": 10.0}], "ego.count": 2},
    {"manoeuvre": [{"kind": "join", "ego_index": 2, "time_s": 10.0}], "ego.count": 3,
     "ego.controller": "pid", "ego.sensor.kind": "ideal"},
], ids=["behind-the-lead", "at-the-back-pid-ideal"])
def test_a_join_behind_the_lead_and_at_the_back(tmp_path: Path,
                                                overrides: dict[str, Any]) -> None:
    """The joiner right behind the lead (its predecessor SUMO's driver), and one that
    joins at the back (no follower to open a gap) under the PID behind the ideal sensor."""
    from scenarios.outputs.writer import run_metrics_of

    sc = join_scenario(**{"simulation.duration_s": 45.0, "output.plots": False,
                          "output.recording": False, **overrides})
    (tmp_path / "a").mkdir()
    run = run_cosim_(sc, tmp_path / "a")
    assert run.complete and run.collisions == []
    (ev,) = run_metrics_of(run, None, string_stability=None)["manoeuvres"]
    assert ev["settled"] and ev["iso15622_compliant"] is True
    assert ev["lane_change_s"] == pytest.approx(ev["gap_open_s"] + 0.1)
    assert ev["min_time_gap_s"] >= 0.8
    if sc.manoeuvre[0].ego_index == sc.ego.count - 1:  # at the back: nothing to open
        assert ev["vehicles"] == ["ego2"] and ev["gap_opened_m"] is None
        assert ev["gap_open_s"] == pytest.approx(0.0)
    else:
        assert ev["vehicles"] == ["ego0", "ego1"] and ev["predecessor"] == "lead"
        assert ev["gap_opened_m"] > 40.0


@pytest.mark.sumo
def test_a_cooperative_join_takes_v2v_from_the_vehicle_followed(tmp_path: Path) -> None:
    # Cooperative string, ideal sensor, a lossless 0.1 s link: while the follower
    # (ego3) opens the gap behind the joiner (ego2, still in the other lane), what its
    # ACC law reads of its leader's acceleration is the joiner's, one step earlier
    # (ego2's message), not that of ego1 ahead of it in its own lane.
    from scenarios.cosim.loop import run_cosim

    sc = join_scenario(**{"output.plots": False, "output.recording": False,
                          "ego.cooperative": True, "ego.sensor.kind": "ideal",
                          "v2v.packet_loss": 0.0, "v2v.period_s": 0.1, "v2v.latency_s": 0.1})
    (tmp_path / "a").mkdir()
    run = run_cosim(sc, tmp_path / "a", progress=False)
    assert run.complete and run.collisions == []
    ev = {e["event"]: e["time_s"] for e in run.events}
    t = np.round(run.time_s, 9)
    k0 = int(np.searchsorted(t, ev["manoeuvre_commanded"] - 1e-9)) + 2
    k1 = int(np.searchsorted(t, ev["manoeuvre_gap_opened"] - 1e-9))
    assert k1 - k0 > 50
    la, acc = run.signals["leader_accel_mps2"], run.signals["accel_mps2"]
    np.testing.assert_array_equal(la[k0:k1, 4], acc[k0 - 1:k1 - 1, 3])
    assert np.abs(acc[k0:k1, 3] - acc[k0:k1, 2]).max() > 0.01  # ego1 and ego2 differ
