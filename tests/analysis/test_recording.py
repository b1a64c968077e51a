"""Write Rerun recordings of synthetic runs and read them back with Rerun's own reader."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from acc_ctrl.errors import ConfigError
from analysis import recording
from analysis.recording import (
    SUMO_CAR_SIZE_M,
    RoadLayout,
    StringSignals,
    read_blueprint,
    read_recording_summary,
    read_scalar_series,
    rerun_cli,
    verify_recording,
    write_recording,
    write_recording_arrays,
)

N_STEPS = 500
DT_S = 0.1


def _tidy(*, smc: bool = True) -> pd.DataFrame:
    t = np.arange(N_STEPS) * DT_S
    frames = []
    cars = [("lead", "lead"), ("ego_1", "ego"), ("ego_2", "ego"), ("ego_3", "ego"),
            ("bg_0", "background")]
    for k, (vid, role) in enumerate(cars):
        x = 200.0 - 30.0 * k + 20.0 * t
        leader = k > 0
        ego = role == "ego"
        frames.append(pd.DataFrame({
            "time_s": t, "vehicle": vid, "role": role,
            "x_m": x, "y_m": 0.0, "z_m": 0.01 * x, "pos_m": x,
            # each vehicle's speed swings more than its predecessor's (a string gain)
            "speed_mps": 20.0 + k + (1.0 + 0.2 * k) * np.sin(t - 0.3 * k),
            "desired_speed_mps": 22.0,
            "gap_m": 25.0 + np.cos(t) if leader else np.nan,
            "desired_gap_m": 30.0 if leader else np.nan,
            "accel_mps2": np.cos(t),
            "control_u": 0.1 * t if ego else np.nan,
            "traction_force_n": 500.0 * np.sin(t) + 100.0 * k if ego else np.nan,
            "s1_mps": np.sin(t) if ego and smc else np.nan,
            "s2_n": np.nan,
            "grade_pct": 1.0,
            "soc": 0.6,
        }))
    return pd.concat(frames, ignore_index=True)


def _l2_speed_gains(tidy: pd.DataFrame, order: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Per-link and from-the-lead L2 gains of the speed error v - v(0), by hand."""
    norms = []
    for vid in order:
        car = tidy[tidy["vehicle"] == vid].sort_values("time_s")
        e = car["speed_mps"].to_numpy() - car["speed_mps"].iloc[0]
        t = car["time_s"].to_numpy()
        norms.append(math.sqrt(float(np.sum(0.5 * (e[1:] ** 2 + e[:-1] ** 2) * np.diff(t)))))
    norms_a = np.array(norms)
    return norms_a[1:] / norms_a[:-1], norms_a[1:] / norms_a[0]


def _string_stability(tidy: pd.DataFrame) -> dict[str, Any]:
    from analysis.string_stability import time_domain_string_stability

    return time_domain_string_stability(tidy, ["lead", "ego_1", "ego_2", "ego_3"])


@pytest.fixture(scope="module")
def rrd(tmp_path_factory) -> tuple[Path, pd.DataFrame]:
    tidy = _tidy()
    road = np.column_stack([np.linspace(0, 2000, 101), np.zeros(101), np.linspace(0, 20, 101)])
    path = tmp_path_factory.mktemp("rec") / "recording.rrd"
    out = write_recording(path, tidy, road, recording_name="synthetic",
                          layout=RoadLayout(lanes=3, lane_width_m=3.5, string_lane=0),
                          string_stability=_string_stability(tidy))
    return out, tidy


def _entity(path: Path, entity: str) -> dict[str, Any]:
    """Static components and temporal rows (sorted by time) of one entity."""
    from rerun.chunk import RrdReader

    static: dict[str, Any] = {}
    rows: list[tuple[float, dict[str, Any]]] = []
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path != "/" + entity:
            continue
        batch = chunk.to_record_batch()
        comps = [f.name for f in batch.schema if (f.metadata or {}).get(b"rerun:kind") == b"data"]
        if chunk.is_static:
            static.update({c: batch.column(c).to_pylist()[-1] for c in comps})
            continue
        times = batch.column("sim_time").cast("int64").to_numpy() * 1e-9
        values = {c: batch.column(c).to_pylist() for c in comps}
        rows += [(float(t), {c: values[c][i] for c in comps}) for i, t in enumerate(times)]
    rows.sort(key=lambda r: r[0])
    return {"static": static, "time_s": np.array([r[0] for r in rows]),
            "rows": [r[1] for r in rows]}


def _views(path: Path) -> list[dict[str, Any]]:
    """The blueprint's views: name, kind, origin, contents, properties and overrides."""
    bp = read_blueprint(path)
    views = []
    for key, comps in bp.items():
        if key.count("/") != 1 or not key.startswith("view/"):
            continue
        props = {k[len(key) + 1:]: v for k, v in bp.items()
                 if k.startswith(key + "/") and "/ViewContents" not in k}
        prefix = key + "/ViewContents/overrides/"
        overrides: dict[str, dict[str, Any]] = {}
        for k, v in bp.items():
            if k.startswith(prefix) and "/visualizers/" in k:
                overrides.setdefault(k[len(prefix):k.index("/visualizers/")], {}).update(v)
        views.append({
            "name": comps["ViewBlueprint:display_name"][0],
            "kind": comps["ViewBlueprint:class_identifier"][0],
            "origin": comps["ViewBlueprint:space_origin"][0],
            "contents": bp[key + "/ViewContents"]["ViewContents:query"],
            "properties": props, "overrides": overrides,
        })
    return views


def _rgb(packed: int) -> tuple[int, int, int]:
    return (packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255


# ----------------------------------------------------------------------------- the file
def test_file_complete_and_no_temp_left(rrd) -> None:
    path, _ = rrd
    assert path.is_file() and path.stat().st_size > 0
    assert [p.name for p in path.parent.iterdir()] == ["recording.rrd"]
    verify_recording(path)  # rerun rrd verify exits 0
    proc = subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True)
    assert proc.returncode == 0


def test_entity_paths_and_rows(rrd) -> None:
    path, _ = rrd
    s = read_recording_summary(path)
    ents = s["entities"]
    assert s["application_id"] == "hev-acc"
    ego = "vehicles/ego/"  # one entity per signal, one instance per ego
    for sig in ("speed", "desired_speed", "gap", "desired_gap", "accel", "control", "force",
                "smc/s1", "grade", "soc"):
        assert ents[ego + sig]["rows"] == N_STEPS, sig
        assert ents[ego + sig]["timelines"] == ["sim_time"]
        assert "SeriesLines:names" in ents[ego + sig]["components"]
    assert ego + "smc/s2" not in ents  # all NaN: not written
    lead = "vehicles/lead/"
    assert lead + "speed" in ents and lead + "gap" not in ents and lead + "control" not in ents
    # background: boxes only (speeds stay in the tidy table)
    assert not [e for e in ents if e.startswith("vehicles/background")]
    for role in ("ego", "background"):
        assert ents[f"world/vehicles/{role}"]["rows"] == N_STEPS  # 10 Hz: every sample
        assert "Boxes3D:centers" in ents[f"world/vehicles/{role}"]["components"]
    assert ents["world/vehicles/lead"]["rows"] == N_STEPS
    assert "Transform3D:translation" in ents["world/vehicles/lead"]["components"]
    road = ents["world/road"]
    assert road["static"] and road["rows"] == 0
    assert "Mesh3D:vertex_positions" in road["components"]
    assert "LineStrips3D:strips" in ents["world/road/lanes"]["components"]
    assert ents["string/l2_gain"]["static"] and ents["string/amplification"]["static"]
    assert s["time_range_s"] == pytest.approx((0.0, (N_STEPS - 1) * DT_S))
    assert s["has_blueprint"] and s["blueprint_entities"] > 3


def test_series_values_round_trip(rrd) -> None:
    path, tidy = rrd
    t, v = read_scalar_series(path, "vehicles/ego/speed")
    assert t.size == N_STEPS and v.shape == (N_STEPS, 3)
    assert t[[0, -1]] == pytest.approx([0.0, (N_STEPS - 1) * DT_S], abs=1e-9)
    for col, vid in enumerate(("ego_1", "ego_2", "ego_3")):  # instances in string order
        ref = tidy[tidy["vehicle"] == vid]
        np.testing.assert_allclose(v[:, col], ref["speed_mps"].to_numpy(), rtol=1e-12)
    _, gap = read_scalar_series(path, "/vehicles/ego/gap")
    ref = tidy[tidy["vehicle"] == "ego_1"]
    assert gap[:, 0] == pytest.approx(ref["gap_m"].to_numpy())
    _, force = read_scalar_series(path, "vehicles/ego/force")
    np.testing.assert_allclose(force[:, 2], tidy.loc[tidy["vehicle"] == "ego_3",
                                                     "traction_force_n"].to_numpy())
    _, lead = read_scalar_series(path, "vehicles/lead/speed")
    assert lead.shape == (N_STEPS,)


def test_lines_named_and_desired_values_drawn_apart(rrd) -> None:
    path, _ = rrd
    speed = _entity(path, "vehicles/ego/speed")["static"]
    desired = _entity(path, "vehicles/ego/desired_speed")["static"]
    assert speed["SeriesLines:names"] == ["ego_1 speed", "ego_2 speed", "ego_3 speed"]
    assert desired["SeriesLines:names"] == [f"ego_{i} desired_speed" for i in (1, 2, 3)]
    # every desired line has another colour than its vehicle's measured line, and is
    # thinner; the egos' lines differ from one another and from the lead's
    for a, b in zip(speed["SeriesLines:colors"], desired["SeriesLines:colors"], strict=True):
        assert a != b
    assert max(desired["SeriesLines:widths"]) < min(speed["SeriesLines:widths"])
    assert len(set(speed["SeriesLines:colors"])) == 3
    lead = _entity(path, "vehicles/lead/speed")["static"]["SeriesLines:colors"][0]
    assert lead not in speed["SeriesLines:colors"]
    r, g, b = _rgb(lead)
    assert r > g and r > b  # the lead is red, as in the 3-D view


# ----------------------------------------------------------------------------- blueprint
def test_blueprint_has_the_controls_views(rrd) -> None:
    path, _ = rrd
    views = _views(path)
    by_name = {v["name"]: v for v in views}
    assert len(by_name) == len(views)
    series = [v for v in views if v["kind"] == "TimeSeries"]

    def having(*entities: str) -> list[dict[str, Any]]:
        return [v for v in series if all(f"+ /{e}" in v["contents"] for e in entities)]

    # speeds with the desired speeds (lead and egos), gaps with the desired gaps, in
    # the opening tab and in "All egos"; control, force, the SMC surface s1
    assert len(having("vehicles/lead/speed", "vehicles/lead/desired_speed",
                      "vehicles/ego/speed", "vehicles/ego/desired_speed")) == 2
    assert len(having("vehicles/ego/gap", "vehicles/ego/desired_gap")) == 2
    for ent in ("vehicles/ego/control", "vehicles/ego/force", "vehicles/ego/smc/s1"):
        assert len(having(ent)) == 2, ent
    assert not having("vehicles/ego/smc/s2")  # all NaN: no view
    assert having("vehicles/ego/accel") and having("vehicles/ego/soc")
    assert having("vehicles/ego/grade")
    # the opening tab shows the lead, the first and the last ego of the three
    opening = [v for v in series if v["overrides"]]
    assert len(opening) == 5  # speeds, gaps, control, force, s1
    for v in opening:
        for ent, comps in v["overrides"].items():
            assert ent.startswith("vehicles/ego/")
            assert comps["SeriesLines:visible_series"] == [True, False, True]
    bp = read_blueprint(path)
    tabs = [c for k, c in bp.items() if k.startswith("container/")
            and c.get("ContainerBlueprint:active_tab")]
    assert len(tabs) == 1
    names = {c.get("ContainerBlueprint:display_name", [None])[0] for k, c in bp.items()
             if k.startswith("container/")}
    assert {"String: lead, first and last ego", "All egos", "Accel, SoC, grade"} <= names
    # the 3-D view follows the lead, the bar charts show the string gains
    scene = [v for v in views if v["kind"] == "3D"]
    assert len(scene) == 1 and scene[0]["origin"] == "/world"
    eye = scene[0]["properties"]["EyeControls3D"]
    assert eye["EyeControls3D:tracking_entity"] == ["/world/vehicles/lead"]
    bars = {v["contents"][0] for v in views if v["kind"] == "BarChart"}
    assert bars == {"+ /string/l2_gain", "+ /string/amplification"}


def test_no_smc_views_without_sliding_surfaces(tmp_path) -> None:
    out = write_recording(tmp_path / "pid.rrd", _tidy(smc=False), None)
    ents = read_recording_summary(out)["entities"]
    assert not [e for e in ents if "smc" in e]
    views = _views(out)
    assert not [v for v in views if any("smc" in c for c in v["contents"])]
    assert not [v for v in views if "SMC" in v["name"]]
    assert [v for v in views if "+ /vehicles/ego/force" in v["contents"]]
    # no string-stability result: no bars, no bar views
    assert not [e for e in ents if e.startswith("string/")]
    assert not [v for v in views if v["kind"] == "BarChart"]


def test_two_egos_need_no_hidden_lines(tmp_path) -> None:
    tidy = _tidy()
    out = write_recording(tmp_path / "two.rrd", tidy[tidy["vehicle"] != "ego_3"], None)
    views = _views(out)
    assert not [v for v in views if v["overrides"]]
    bp = read_blueprint(out)
    names = {c.get("ContainerBlueprint:display_name", [None])[0] for k, c in bp.items()
             if k.startswith("container/")}
    assert "All egos" not in names and "String" in names


def test_string_gain_bars_equal_the_gains(rrd) -> None:
    path, tidy = rrd
    per_link, from_lead = _l2_speed_gains(tidy, ["lead", "ego_1", "ego_2", "ego_3"])
    assert per_link.min() > 1.05  # the synthetic string amplifies, unevenly
    for name, ref in (("l2_gain", per_link), ("amplification", from_lead)):
        chart = _entity(path, f"string/{name}")["static"]
        np.testing.assert_allclose(chart["BarChart:values"][0]["buffer"], ref, rtol=1e-9)
        assert chart["BarChart:abscissa"][0]["buffer"] == [1.0, 2.0, 3.0]  # follower position


def test_string_gains_from_the_json_form() -> None:
    # metrics.json keeps NaN as null and infinities as "inf"
    ss = {"pairs": [{"l2_gain": 0.9, "follower_l2": 0.9, "predecessor_l2": 1.0},
                    {"l2_gain": None, "follower_l2": None, "predecessor_l2": 0.9},
                    {"l2_gain": "inf", "follower_l2": 2.0, "predecessor_l2": None}]}
    g = recording.string_gains(ss)
    assert g is not None
    np.testing.assert_array_equal(g["position"], [1, 2, 3])
    np.testing.assert_array_equal(g["l2_gain"], [0.9, np.nan, np.inf])
    np.testing.assert_array_equal(g["amplification"], [0.9, np.nan, 2.0])
    assert recording.string_gains({"error": "boom"}) is None
    assert recording.string_gains(None) is None


# ----------------------------------------------------------------------------- 3-D
RADIUS_M = 300.0
GRADE = 0.04  # rise per horizontal metre
ORIGIN_M = np.array([9_687_000.0, 4_421_000.0])  # projected coordinates, like the bundled road
LAYOUT = RoadLayout(lanes=3, lane_width_m=3.25, string_lane=0)
STRING_LENGTHS_M = np.array([4.0, 4.5, 5.0, 12.0])


def _arc(s_h: np.ndarray) -> np.ndarray:
    """A left-hand arc of ``RADIUS_M`` starting east at ``ORIGIN_M``, climbing at
    ``GRADE``, at horizontal chainage ``s_h`` (m): ``(..., 3)``."""
    a = s_h / RADIUS_M
    return np.stack([ORIGIN_M[0] + RADIUS_M * np.sin(a),
                     ORIGIN_M[1] + RADIUS_M * (1 - np.cos(a)), 50.0 + GRADE * s_h], axis=-1)


def _arc_frame(s_h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit direction of travel (with the grade), surface normal, right, at ``s_h``."""
    a = s_h / RADIUS_M
    c = 1 / math.sqrt(1 + GRADE**2)
    tangent = np.stack([c * np.cos(a), c * np.sin(a), np.full_like(a, c * GRADE)], axis=-1)
    right = np.stack([np.sin(a), -np.cos(a), np.zeros_like(a)], axis=-1)
    up = np.cross(right, tangent)
    return tangent, up, right


def _scene_run(tmp_path: Path, dt_s: float = 0.05, t_end_s: float = 20.0,
               events: tuple[dict[str, Any], ...] = ()) -> dict[str, Any]:
    """Lead, three egos and two background cars on a climbing curve (the string in
    lane 0 of 3, its positions on the centre line, as the co-simulation records)."""
    road_s = np.linspace(0.0, 1000.0, 401)  # 2.5 m pieces: 0.5 degree each
    road = _arc(road_s)
    t = np.arange(int(round(t_end_s / dt_s)) + 1) * dt_s
    s_h = 400.0 - np.array([0.0, 20.0, 40.0, 65.0])[None, :] + 15.0 * t[:, None]
    pos = s_h * math.sqrt(1 + GRADE**2)  # SUMO's lane position: a 3-D arc length
    xyz = _arc(s_h)
    sig = {"x_m": xyz[..., 0], "y_m": xyz[..., 1], "z_m": xyz[..., 2], "pos_m": pos,
           "speed_mps": np.full(s_h.shape, 15.0)}
    blocks = [StringSignals("lead", t, ["lead"], {k: v[:, :1] for k, v in sig.items()},
                            STRING_LENGTHS_M[:1]),
              StringSignals("ego", t, ["ego0", "ego1", "ego2"],
                            {k: v[:, 1:] for k, v in sig.items()}, STRING_LENGTHS_M[1:])]
    # two background cars in the middle lane (SUMO's positions are in their lane),
    # sampled every 1 s; the second leaves after 10 s
    bt = np.arange(0.0, t_end_s + 1e-9, 1.0)
    rows = []
    for vid, s0, t_out in (("bg0", 600.0, np.inf), ("bg1", 300.0, 10.0)):
        sb = s0 + 20.0 * bt[bt < t_out]
        p = _arc(sb)
        rows.append(pd.DataFrame({"time_s": bt[bt < t_out], "vehicle": vid, "x_m": p[:, 0],
                                  "y_m": p[:, 1], "z_m": p[:, 2],
                                  "pos_m": sb * math.sqrt(1 + GRADE**2)}))
    bg = pd.concat(rows, ignore_index=True)
    out = write_recording_arrays(tmp_path / "scene.rrd", blocks, bg, road, layout=LAYOUT,
                                 events=events)
    return {"path": out, "t": t, "s_h": s_h, "xyz": xyz, "bg": bg, "road": road,
            "road_s": road_s}


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> dict[str, Any]:
    return _scene_run(tmp_path_factory.mktemp("scene"))


def _origin(path: Path) -> np.ndarray:
    world = _entity(path, "world")["static"]
    return np.array([world["origin_x_m"][0], world["origin_y_m"][0], 0.0])


def _check_boxes(centre: np.ndarray, quat: np.ndarray, half: np.ndarray, s_h: np.ndarray,
                 front: np.ndarray, offset_m: float) -> None:
    """Each box has its front at ``front`` moved ``offset_m`` right, lies along the
    road (direction of travel and grade at the front bumper) and sits on it."""
    tangent, up, right = _arc_frame(s_h)
    rot = Rotation.from_quat(quat.reshape(-1, 4))  # scalar last, as Rerun stores them
    axis_x = rot.apply([1.0, 0.0, 0.0]).reshape(tangent.shape)
    axis_z = rot.apply([0.0, 0.0, 1.0]).reshape(tangent.shape)
    # along the road: the polyline's pieces are 0.5 degree, so within ~0.3 degree
    assert np.degrees(np.arccos(np.clip((axis_x * tangent).sum(-1), -1, 1))).max() < 0.35
    assert np.degrees(np.arccos(np.clip((axis_z * up).sum(-1), -1, 1))).max() < 0.35
    expected = (front + offset_m * right - half[..., :1] * tangent + half[..., 2:] * up)
    np.testing.assert_allclose(centre, expected, atol=0.05)
    # and the box's own front-bottom edge is at the bumper
    bumper = centre + half[..., :1] * axis_x - half[..., 2:] * axis_z
    np.testing.assert_allclose(bumper, front + offset_m * right, atol=0.05)


def test_string_boxes_in_their_lane_along_a_curved_climbing_road(scene) -> None:
    path, t, xyz, s_h = scene["path"], scene["t"], scene["xyz"], scene["s_h"]
    origin = _origin(path)
    np.testing.assert_allclose(origin[:2], ORIGIN_M)  # the road's first point
    rows3d = slice(None, None, 2)  # 0.05 s steps: the scene at 10 Hz
    offset = (LAYOUT.lanes - 1) / 2 * LAYOUT.lane_width_m  # lane 0: the rightmost
    egos = _entity(path, "world/vehicles/ego")
    np.testing.assert_allclose(egos["time_s"], t[rows3d], atol=1e-9)
    assert all(len(r["Boxes3D:centers"]) == 3 for r in egos["rows"])  # three egos each time
    centre = np.array([r["Boxes3D:centers"] for r in egos["rows"]]) + origin
    quat = np.array([r["Boxes3D:quaternions"] for r in egos["rows"]])
    half = np.array(egos["static"]["Boxes3D:half_sizes"])
    np.testing.assert_allclose(half, np.column_stack([
        STRING_LENGTHS_M[1:] / 2, np.full(3, SUMO_CAR_SIZE_M[1] / 2),
        np.full(3, SUMO_CAR_SIZE_M[2] / 2)]), rtol=1e-6)
    _check_boxes(centre, quat, np.broadcast_to(half, centre.shape), s_h[rows3d, 1:],
                 xyz[rows3d, 1:], offset)
    assert egos["static"]["Boxes3D:labels"] == ["ego0", "ego1", "ego2"]
    # the lead: its pose is the transform of its entity, its box at the origin of it
    lead = _entity(path, "world/vehicles/lead")
    np.testing.assert_allclose(lead["time_s"], t[rows3d], atol=1e-9)
    centre = np.array([r["Transform3D:translation"][0] for r in lead["rows"]]) + origin
    quat = np.array([r["Transform3D:quaternion"][0] for r in lead["rows"]])
    half = np.array(lead["static"]["Boxes3D:half_sizes"])
    assert "Boxes3D:centers" not in lead["static"]  # at the transform's origin
    np.testing.assert_allclose(half[0, 0], STRING_LENGTHS_M[0] / 2)
    _check_boxes(centre, quat, np.broadcast_to(half[0], centre.shape), s_h[rows3d, 0],
                 xyz[rows3d, 0], offset)
    assert lead["static"]["Boxes3D:labels"] == ["lead"]


def test_a_vehicle_that_changed_lane_is_drawn_in_its_new_lane(tmp_path) -> None:
    # ego1 leaves to lane 1 at 8 s; ego2 joins from lane 2 at 12 s (an event with a
    # from_lane); the lead and ego0 stay in the string's lane 0.
    events = ({"time_s": 8.0, "event": "manoeuvre_commanded", "kind": "leave",
               "vehicle": "ego1", "to_lane": 1},
              {"time_s": 8.0, "event": "manoeuvre_lane_changed", "kind": "leave",
               "vehicle": "ego1", "to_lane": 1},
              {"time_s": 12.0, "event": "manoeuvre_lane_changed", "kind": "join",
               "vehicle": "ego2", "from_lane": 2, "to_lane": 0})
    run = _scene_run(tmp_path, events=events)
    path, t, xyz, s_h = run["path"], run["t"], run["xyz"], run["s_h"]
    origin = _origin(path)
    rows3d = slice(None, None, 2)
    egos = _entity(path, "world/vehicles/ego")
    centre = np.array([r["Boxes3D:centers"] for r in egos["rows"]]) + origin
    quat = np.array([r["Boxes3D:quaternions"] for r in egos["rows"]])
    half = np.broadcast_to(np.array(egos["static"]["Boxes3D:half_sizes"]), centre.shape)
    t3 = t[rows3d]
    lane = np.zeros((t3.size, 3))
    lane[t3 >= 8.0, 1] = 1.0
    lane[t3 < 12.0, 2] = 2.0
    offset = ((LAYOUT.lanes - 1) / 2 - lane) * LAYOUT.lane_width_m
    for j in range(3):
        for before in (True, False):
            at = (t3 < (8.0, 8.0, 12.0)[j]) if before else (t3 >= (8.0, 8.0, 12.0)[j])
            (value,) = set(offset[at, j])
            _check_boxes(centre[at, j], quat[at, j], half[at, j], s_h[rows3d][at, j + 1],
                         xyz[rows3d][at, j + 1], value)
    assert offset[0, 1] - offset[-1, 1] == pytest.approx(LAYOUT.lane_width_m)
    lead = _entity(path, "world/vehicles/lead")
    lead_c = np.array([r["Transform3D:translation"][0] for r in lead["rows"]]) + origin
    lead_q = np.array([r["Transform3D:quaternion"][0] for r in lead["rows"]])
    _check_boxes(lead_c, lead_q, np.broadcast_to(np.array(lead["static"]["Boxes3D:half_sizes"])[0],
                                                 lead_c.shape),
                 s_h[rows3d, 0], xyz[rows3d, 0], offset[0, 0])


def test_background_boxes_where_sumo_put_them(scene) -> None:
    path, bg = scene["path"], scene["bg"]
    origin = _origin(path)
    boxes = _entity(path, "world/vehicles/background")
    times = np.sort(bg["time_s"].unique())
    np.testing.assert_allclose(boxes["time_s"], times)
    counts = [len(r["Boxes3D:centers"]) for r in boxes["rows"]]
    assert counts == [int((bg["time_s"] == tt).sum()) for tt in times]  # present at each time
    assert counts[0] == 2 and counts[-1] == 1  # bg1 left after 10 s
    assert "Boxes3D:labels" not in boxes["static"]
    for row, tt in zip(boxes["rows"], times, strict=True):
        cars = bg[bg["time_s"] == tt]
        front = cars[["x_m", "y_m", "z_m"]].to_numpy()
        s_h = cars["pos_m"].to_numpy() / math.sqrt(1 + GRADE**2)
        half = np.array(row["Boxes3D:half_sizes"])
        np.testing.assert_allclose(half, np.broadcast_to(np.array(SUMO_CAR_SIZE_M) / 2,
                                                         half.shape), rtol=1e-6)
        _check_boxes(np.array(row["Boxes3D:centers"]) + origin,
                     np.array(row["Boxes3D:quaternions"]), half, s_h, front, 0.0)


def test_boxes_coloured_by_role_and_solid(scene) -> None:
    path = scene["path"]
    colours = {}
    for role in ("lead", "ego", "background"):
        st = _entity(path, f"world/vehicles/{role}")["static"]
        assert st["Boxes3D:fill_mode"] == [3]  # solid
        (colours[role],) = st["Boxes3D:colors"]
    lead, ego, bg = (_rgb(colours[r]) for r in ("lead", "ego", "background"))
    assert lead[0] > 1.5 * max(lead[1:])  # red
    assert ego[2] > 1.5 * max(ego[:2])  # blue
    assert max(bg) - min(bg) < 10  # grey


def test_road_is_a_ribbon_of_its_lanes(scene) -> None:
    path, road = scene["path"], scene["road"]
    origin = _origin(path)
    mesh = _entity(path, "world/road")["static"]
    vertices = np.array(mesh["Mesh3D:vertex_positions"]) + origin
    triangles = np.array(mesh["Mesh3D:triangle_indices"])
    k = road.shape[0]
    assert vertices.shape == (2 * k, 3) and triangles.shape == (2 * (k - 1), 3)
    assert triangles.min() == 0 and triangles.max() == 2 * k - 1
    left, right = vertices[0::2], vertices[1::2]
    np.testing.assert_allclose(np.linalg.norm(left - right, axis=1),
                               LAYOUT.lanes * LAYOUT.lane_width_m, rtol=1e-5)
    np.testing.assert_allclose(0.5 * (left + right), road, atol=0.01)  # about the centre line
    np.testing.assert_allclose(left[:, 2], road[:, 2], atol=0.01)  # at the road's elevation
    # the left edge is on the left: inside of this left-hand curve
    centre_of_curve = np.array([ORIGIN_M[0], ORIGIN_M[1] + RADIUS_M])
    assert (np.linalg.norm(left[:, :2] - centre_of_curve, axis=1)
            < np.linalg.norm(right[:, :2] - centre_of_curve, axis=1)).all()
    # the triangles face up (counter-clockwise seen from above)
    a, b, c = (vertices[triangles[:, i], :2] for i in range(3))
    cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    assert (cross > 0).all()
    lanes = _entity(path, "world/road/lanes")["static"]["LineStrips3D:strips"]
    assert len(lanes) == LAYOUT.lanes + 1 and all(len(s) == k for s in lanes)
    mid = k // 2
    dist = np.linalg.norm(np.array([s[mid][:2] for s in lanes]) + origin[:2]
                          - centre_of_curve, axis=1)
    np.testing.assert_allclose(np.diff(dist), LAYOUT.lane_width_m, rtol=1e-4)  # left to right


def test_the_eye_starts_at_the_lead(scene) -> None:
    path = scene["path"]
    (view,) = [v for v in _views(path) if v["kind"] == "3D"]
    eye = view["properties"]["EyeControls3D"]
    lead0 = np.array(_entity(path, "world/vehicles/lead")["rows"][0]["Transform3D:translation"])
    np.testing.assert_allclose(eye["EyeControls3D:look_target"][0], lead0[0], atol=1e-3)
    dist = np.linalg.norm(np.array(eye["EyeControls3D:position"][0]) - lead0[0])
    assert 10.0 < dist < 100.0


def test_scene_rate_is_capped_series_keep_every_sample(tmp_path) -> None:
    run = _scene_run(tmp_path, dt_s=0.01, t_end_s=3.0)
    ents = read_recording_summary(run["path"])["entities"]
    assert ents["vehicles/ego/speed"]["rows"] == 301
    assert ents["world/vehicles/ego"]["rows"] == 31  # every 10th sample: 10 Hz
    assert ents["world/vehicles/lead"]["rows"] == 31
    assert recording.scene_stride(np.arange(5) * 0.1) == 1
    assert recording.scene_stride(np.arange(5) * 0.04) == 3  # 0.12 s: <= 10 Hz
    # a 500-ego string over 600 s: 5 Hz (3001 x 501 poses), 250 egos: 10 Hz
    assert recording.scene_stride(np.arange(6001) * 0.1, 501) == 2
    assert recording.scene_stride(np.arange(6001) * 0.1, 250) == 1


def test_a_large_string_is_drawn_less_often(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(recording, "SCENE_MAX_POSES", 500)  # 4 cars: <= 125 samples
    run = _scene_run(tmp_path)  # 401 samples of 0.05 s: 10 Hz would be every 2nd
    ents = read_recording_summary(run["path"])["entities"]
    assert ents["vehicles/ego/speed"]["rows"] == 401
    assert ents["world/vehicles/ego"]["rows"] == ents["world/vehicles/lead"]["rows"] == 101


def test_vehicles_entering_and_leaving(tmp_path) -> None:
    tidy = _tidy()
    # background car present for the first 100 steps only; ego_2 missing 200..299
    tidy = tidy[~((tidy["vehicle"] == "bg_0") & (tidy["time_s"] >= 100 * DT_S - 1e-9))]
    gone = (tidy["vehicle"] == "ego_2") & tidy["time_s"].between(200 * DT_S - 1e-9,
                                                                 300 * DT_S - 1e-9)
    tidy.loc[gone, ["x_m", "y_m", "z_m"]] = np.nan
    out = write_recording(tmp_path / "r.rrd", tidy, None)
    ents = read_recording_summary(out)["entities"]
    assert ents["world/vehicles/background"]["rows"] == 100
    assert "world/road" not in ents
    egos = _entity(out, "world/vehicles/ego")
    counts = np.array([len(r["Boxes3D:centers"]) for r in egos["rows"]])
    assert (counts[200:300] == 2).all() and (counts[:200] == 3).all() and (counts[300:] == 3).all()
    labels = egos["rows"][250]["Boxes3D:labels"]
    assert labels == ["ego_1", "ego_3"]  # the labels go with the boxes present
    # no road, no lane positions known: boxes face east (+x), their front at the point
    row = egos["rows"][0]
    np.testing.assert_allclose(np.array(row["Boxes3D:quaternions"])[:, :3], 0.0, atol=1e-7)
    front = tidy[(tidy["vehicle"] == "ego_1") & (tidy["time_s"] == 0.0)][
        ["x_m", "y_m", "z_m"]].to_numpy()[0]
    origin = _origin(out)
    l_m, _, h_m = SUMO_CAR_SIZE_M
    np.testing.assert_allclose(np.array(row["Boxes3D:centers"][0]) + origin,
                               front + [-l_m / 2, 0.0, h_m / 2], atol=1e-3)


def test_rejects_bad_input(tmp_path) -> None:
    tidy = _tidy()
    with pytest.raises(ConfigError, match="role"):
        write_recording(tmp_path / "x.rrd", tidy.assign(role="car"), None)
    with pytest.raises(ConfigError, match="road_xyz"):
        write_recording(tmp_path / "x.rrd", tidy, np.zeros((4, 2)))
    two_leads = tidy.assign(role=np.where(tidy["vehicle"] == "ego_1", "lead", tidy["role"]))
    with pytest.raises(ConfigError, match="one lead"):
        write_recording(tmp_path / "x.rrd", two_leads, None)
    with pytest.raises(ConfigError, match="string_lane"):
        RoadLayout(lanes=2, string_lane=2)
    with pytest.raises(ConfigError, match="lengths_m"):
        write_recording(tmp_path / "x.rrd", tidy, None, vehicle_lengths_m={"ego_1": -1.0})
    assert not list(tmp_path.iterdir())  # no partial or temp file left behind


# ----------------------------------------------------------------------------- a SUMO run
@pytest.mark.sumo
def test_a_run_recording_holds_the_string_and_its_gains(tmp_path) -> None:
    import json

    from scenarios import run

    res = run("platoon_sine", {"simulation.duration_s": 20.0, "ego.count": 3,
                               "background.count": 4, "output.recording": True,
                               "output.plots": False}, out=tmp_path / "run")
    rrd = tmp_path / "run" / "recording.rrd"
    verify_recording(rrd)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    gains = [p["l2_gain"] for p in metrics["string_stability"]["pairs"]]
    # the same recording from the table (Result.save) as from the run's arrays
    again = res.save(tmp_path / "saved", recording=True) / "recording.rrd"
    for path in (rrd, again):
        chart = _entity(path, "string/l2_gain")["static"]
        np.testing.assert_allclose(chart["BarChart:values"][0]["buffer"], gains, rtol=1e-12)
        egos = _entity(path, "world/vehicles/ego")
        assert egos["static"]["Boxes3D:labels"] == ["ego0", "ego1", "ego2"]
        assert all(len(r["Boxes3D:centers"]) == 3 for r in egos["rows"])
        half = np.array(_entity(path, "world/vehicles/lead")["static"]["Boxes3D:half_sizes"])
        assert half[0, 0] == pytest.approx(res.scenario.lead.length_m / 2)
        (view,) = [v for v in _views(path) if v["kind"] == "3D"]
        assert view["properties"]["EyeControls3D"]["EyeControls3D:tracking_entity"] == [
            "/world/vehicles/lead"]
        ents = read_recording_summary(path)["entities"]
        assert {"vehicles/ego/force", "vehicles/ego/smc/s1", "vehicles/ego/smc/s2",
                "world/road", "world/road/lanes", "world/vehicles/background"} <= set(ents)
    # the string drives in lane 0 of 3: its boxes 3.5 m right of the centre line,
    # where SUMO puts vehicles of lane 0 (background cars of lanes 1, 2 are at 0, -3.5 m)
    first = _entity(rrd, "world/vehicles/ego")["rows"][0]
    road = res.road_xyz - _origin(rrd)
    c = np.array(first["Boxes3D:centers"])
    nearest = np.argmin(np.linalg.norm(road[None, :, :2] - c[:, None, :2], axis=2), axis=1)
    d = road[nearest + 1, :2] - road[nearest, :2]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rel = c[:, :2] - road[nearest, :2]
    right = rel[:, 0] * d[:, 1] - rel[:, 1] * d[:, 0]
    np.testing.assert_allclose(right, 3.5, atol=0.2)
