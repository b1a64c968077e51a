"""Networks built by netconvert keep the road's 3-D geometry, lanes and speed; cached."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from acc_ctrl.errors import ConfigError
from sumo_nets import netbuild
from sumo_nets.netbuild import (
    NetBuildError,
    build_network,
    netconvert_path,
    route_edges,
    verify_network,
)
from sumo_nets.road import RoadProfile, bundled_road, write_road_csv

pytestmark = pytest.mark.sumo


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("HEV_ACC_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache" / "nets"


def test_bundled_network_keeps_3d_geometry_lanes_and_speed(cache: Path) -> None:
    import sumolib

    road = bundled_road()
    path = build_network(road, lanes=2, speed_limit_mps=25.0, reserved_lanes={0: ["custom1"]})
    assert path.parent == cache and path.name.endswith(".net.xml")
    net = sumolib.net.readNet(str(path), withInternal=False)
    pts = road.points_xyz_m()
    np.testing.assert_allclose(net.getNode("start").getCoord3D(), pts[0], atol=1e-2)
    np.testing.assert_allclose(net.getNode("end").getCoord3D(), pts[-1], atol=1e-2)
    edge = net.getEdge("road")
    np.testing.assert_allclose(edge.getRawShape3D(), pts, atol=1e-2)
    lanes = edge.getLanes()
    assert len(lanes) == 2 and all(ln.getSpeed() == pytest.approx(25.0) for ln in lanes)
    assert not lanes[0].allows("passenger") and lanes[0].allows("custom1")
    assert lanes[1].allows("passenger")
    assert all(ln.getWidth() == pytest.approx(3.5) for ln in lanes)
    assert route_edges(path) == ["road"]
    info = verify_network(path, road, lanes=2, speed_limit_mps=25.0)
    assert info.length_m == pytest.approx(road.length3d_m, abs=1e-2)


def test_sumo_lane_length_is_3d(cache: Path) -> None:
    road = RoadProfile.constant_grade(1000.0, 10.0, step_m=100.0)
    info = verify_network(build_network(road, lanes=1), road)
    assert info.length_m == pytest.approx(1000.0 * math.hypot(1.0, 0.1), abs=1e-3)
    assert road.sumo_pos_to_dist_m(info.length_m) == pytest.approx(1000.0)


@pytest.mark.parametrize("kind", ["plain", "lane drop", "on-ramp"])
def test_network_info_reads_what_sumolib_reads(cache: Path, kind: str) -> None:
    """`network_info` reads the file itself: the route's edges in order, the lanes, each
    edge's length and the speed as sumolib's reader gives them."""
    import sumolib

    road = bundled_road()
    extra = {"plain": {}, "lane drop": {"lane_drop": (1500.0, 2)},
             "on-ramp": {"on_ramp": RAMP}}[kind]
    path = build_network(road, lanes=3, speed_limit_mps=27.5, **extra)
    info = netbuild.network_info(path)
    net = sumolib.net.readNet(str(path), withInternal=False)
    expected = {"plain": ["road"], "lane drop": ["road", "road.1500"],
                "on-ramp": ["road", "road.accel", "road.after"]}[kind]
    assert list(info.edge_ids) == expected
    edges = [net.getEdge(e) for e in expected]
    assert info.edge_lengths_m == tuple(e.getLength() for e in edges)
    assert info.length_m == sum(e.getLength() for e in edges)
    assert info.lanes == edges[0].getLaneNumber() == 3
    assert info.speed_limit_mps == edges[0].getSpeed() == pytest.approx(27.5)


def test_network_info_of_a_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="network file not found"):
        netbuild.network_info(tmp_path / "none.net.xml")


def test_second_build_uses_cache(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    road = RoadProfile.flat(500.0)
    first = build_network(road, lanes=3)
    mtime = first.stat().st_mtime_ns

    def fail(*args: object, **kwargs: object) -> None:
        raise AssertionError("netconvert ran again")

    monkeypatch.setattr(netbuild, "_run_netconvert", fail)
    assert build_network(road, lanes=3) == first
    assert first.stat().st_mtime_ns == mtime
    with pytest.raises(AssertionError):  # other options: a new build
        build_network(road, lanes=2)


def test_netconvert_failure_raises_one_line_error(cache: Path) -> None:
    with pytest.raises(NetBuildError) as info:
        build_network(RoadProfile.flat(200.0), reserved_lanes={0: ["no_such_vclass"]})
    msg = str(info.value)
    assert "no_such_vclass" in msg and "\n" not in msg
    assert not list(cache.glob("*.net.xml"))  # no half-written network left
    with pytest.raises(NetBuildError, match="bogus"):
        netbuild._run_netconvert(["--bogus-option"], cwd=cache)


def test_verify_network_rejects_other_road(cache: Path) -> None:
    road = RoadProfile.constant_grade(400.0, 3.0)
    path = build_network(road, lanes=1)
    other = RoadProfile.from_points(road.x_m, road.y_m, road.z_m + 0.5)
    with pytest.raises(ConfigError, match="differs"):
        verify_network(path, other)


def test_bad_options_are_config_errors(cache: Path) -> None:
    road = RoadProfile.flat(100.0)
    for kwargs in ({"lanes": 0}, {"speed_limit_mps": -1.0}, {"reserved_lanes": {3: ["bus"]}}):
        with pytest.raises(ConfigError):
            build_network(road, **kwargs)  # type: ignore[arg-type]


def test_net_command_writes_a_checked_network(cache: Path, tmp_path: Path) -> None:
    from scenarios import cli

    assert netconvert_path().is_file()
    csv = write_road_csv(RoadProfile.constant_grade(600.0, -2.0), tmp_path / "r.csv")
    out = tmp_path / "b.net.xml"
    assert cli.main(["net", str(csv), "--out", str(out), "--lanes", "1"]) == 0
    assert route_edges(out) == ["road"]
    verify_network(out, RoadProfile.constant_grade(600.0, -2.0), lanes=1)
    missing = tmp_path / "missing.csv"
    assert cli.main(["net", str(missing), "--out", str(tmp_path / "c.net.xml")]) == 2
    assert not (tmp_path / "c.net.xml").exists()


# ------------------------------------------------------------------------ lane drop
def test_lane_drop_ends_the_leftmost_lanes_and_keeps_the_route_length(cache: Path) -> None:
    import sumolib

    road = RoadProfile.constant_grade(3000.0, 2.0, step_m=100.0)
    path = build_network(road, lanes=3, lane_drop=(1500.0, 2))
    assert route_edges(path) == ["road", "road.1500"]
    net = sumolib.net.readNet(str(path), withInternal=True)
    before, after = net.getEdge("road"), net.getEdge("road.1500")
    assert (before.getLaneNumber(), after.getLaneNumber()) == (3, 2)
    # the two right lanes carry on, the left one ends at the junction
    outgoing = {ln.getIndex(): [c.getToLane().getID() for c in ln.getOutgoing()]
                for ln in before.getLanes()}
    assert outgoing == {0: ["road.1500_0"], 1: ["road.1500_1"], 2: []}
    # the split is where it was asked (the junction's internal lane straddles it)
    assert before.getLength() == pytest.approx(1500.0 * math.hypot(1.0, 0.02), abs=10.0)
    assert before.getLength() < 1500.0 * math.hypot(1.0, 0.02)
    # both edges and the junction: the road's 3-D length (SUMO's own lengths)
    assert netbuild.sumolib_route_length_m(path) == pytest.approx(road.length3d_m, abs=1.0)
    np.testing.assert_allclose(net.getNode("end").getCoord3D(), road.points_xyz_m()[-1],
                               atol=1e-2)


def test_lane_drop_is_part_of_the_key_only_when_given(cache: Path) -> None:
    road = RoadProfile.flat(2000.0)
    plain = netbuild.network_key(road, lanes=3)
    assert netbuild.network_key(road, lanes=3, lane_drop=None) == plain
    dropped = netbuild.network_key(road, lanes=3, lane_drop=(1000.0, 2))
    assert dropped != plain
    assert netbuild.network_key(road, lanes=3, lane_drop=(1000.0, 1)) != dropped


@pytest.mark.parametrize(("drop", "match"), [
    ((1000.0, 3), "lanes after the drop"), ((1000.0, 0), "lanes after the drop"),
    ((1000.0, True), "lanes after the drop"), ((10.0, 2), "from either end"),
    ((1990.0, 2), "from either end"), ((-5.0, 2), "lane_drop"),
])
def test_bad_lane_drop_is_a_config_error(cache: Path, drop: tuple[float, int],
                                         match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        build_network(RoadProfile.flat(2000.0), lanes=3, lane_drop=drop)
    assert not list(cache.glob("*.net.xml"))


# -------------------------------------------------------------------------- on-ramp
#: (at_m, accel_lane_m, ramp_length_m, ramp_speed_mps) of the tests' ramp.
RAMP = (1000.0, 200.0, 250.0, 20.0)


def test_on_ramp_joins_an_acceleration_lane_beside_lane_0(cache: Path) -> None:
    import sumolib

    road = RoadProfile.constant_grade(3000.0, 2.0, step_m=100.0)
    path = build_network(road, lanes=2, on_ramp=RAMP)
    assert route_edges(path) == ["road", "road.accel", "road.after"]
    net = sumolib.net.readNet(str(path), withInternal=True)
    road_e, accel, after = (net.getEdge(e) for e in ("road", "road.accel", "road.after"))
    ramp = net.getEdge("ramp")
    assert [e.getLaneNumber() for e in (road_e, accel, after, ramp)] == [2, 3, 2, 1]

    def onwards(edge: object) -> dict[int, list[str]]:
        return {ln.getIndex(): [c.getToLane().getID() for c in ln.getOutgoing()]
                for ln in edge.getLanes()}  # type: ignore[attr-defined]

    # the road's lanes carry on one index up beside the acceleration lane, and back
    assert onwards(road_e) == {0: ["road.accel_1"], 1: ["road.accel_2"]}
    assert onwards(accel) == {0: [], 1: ["road.after_0"], 2: ["road.after_1"]}
    assert onwards(ramp) == {0: ["road.accel_0"]}
    # the acceleration lane: as long as asked, less the junctions' cuts, at the place asked
    lane0 = accel.getLane(0)
    assert 200.0 - 2 * netbuild.RAMP_JUNCTION_CUT_M <= lane0.getLength() <= 200.0
    grade = math.hypot(1.0, 0.02)
    assert road_e.getLength() == pytest.approx(1000.0 * grade, abs=netbuild.RAMP_JUNCTION_CUT_M)
    # beside it, lane 1 lies on the road's lane 0 (same lateral place), lane 0 one lane right
    y_road0 = road_e.getLane(0).getShape()[-1][1]
    assert accel.getLane(1).getShape()[0][1] == pytest.approx(y_road0, abs=1e-2)
    assert accel.getLane(0).getShape()[0][1] == pytest.approx(y_road0 - 3.5, abs=1e-2)
    assert ramp.getLength() == pytest.approx(250.0, rel=0.1)
    # the three edges and their junctions: the road's 3-D length
    assert netbuild.sumolib_route_length_m(path) == pytest.approx(road.length3d_m, abs=1.0)
    np.testing.assert_allclose(net.getNode("end").getCoord3D(), road.points_xyz_m()[-1],
                               atol=1e-2)


def test_verify_on_ramp_rejects_another_ramp(cache: Path) -> None:
    road = RoadProfile.flat(3000.0)
    path = build_network(road, lanes=2, on_ramp=RAMP)
    netbuild.verify_on_ramp(path, road, 2, RAMP)
    with pytest.raises(ConfigError, match="acceleration lane length"):
        netbuild.verify_on_ramp(path, road, 2, (1000.0, 400.0, 250.0, 20.0))
    with pytest.raises(ConfigError, match="lanes"):
        netbuild.verify_on_ramp(path, road, 3, RAMP)
    with pytest.raises(ConfigError, match="expected the route"):
        netbuild.verify_on_ramp(build_network(road, lanes=2), road, 2, RAMP)


def test_on_ramp_is_part_of_the_key_only_when_given(cache: Path) -> None:
    road = RoadProfile.flat(3000.0)
    plain = netbuild.network_key(road, lanes=2)
    assert netbuild.network_key(road, lanes=2, on_ramp=None) == plain
    ramp = netbuild.network_key(road, lanes=2, on_ramp=RAMP)
    assert ramp != plain
    assert netbuild.network_key(road, lanes=2, on_ramp=(1000.0, 250.0, 250.0, 20.0)) != ramp


@pytest.mark.parametrize(("ramp", "match"), [
    ((2900.0, 200.0, 250.0, 20.0), "road.on_ramp.at_m: 2900.0: .*inside the 3000 m road"),
    ((200.0, 200.0, 250.0, 20.0), "road.on_ramp.at_m: 200.0: .*after the road's start"),
    ((1000.0, 20.0, 250.0, 20.0), "road.on_ramp.accel_lane_m: 20.0: too short"),
    ((1000.0, 200.0, -5.0, 20.0), "road.on_ramp.ramp_length_m"),
])
def test_bad_on_ramp_is_a_config_error(cache: Path, ramp: tuple[float, ...], match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        build_network(RoadProfile.flat(3000.0), lanes=2, on_ramp=ramp)  # type: ignore[arg-type]
    assert "\n" not in str(info.value)
    assert not list(cache.glob("*.net.xml"))


def test_netconvert_version_is_asked_once_per_binary(
        cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        request: pytest.FixtureRequest) -> None:
    """The version is remembered in the cache for the binary it came from: asked again
    when the binary changes or the record is unreadable, never otherwise."""
    import os
    import subprocess

    request.addfinalizer(netbuild.netconvert_version.cache_clear)  # the real one after

    fake = tmp_path / "netconvert"
    fake.write_text("#!/bin/sh\necho 'Eclipse SUMO netconvert 9.9.9'\necho '(c) nobody'\n")
    fake.chmod(0o755)
    monkeypatch.setattr(netbuild, "netconvert_path", lambda: fake)
    calls: list[list[str]] = []
    real_run = subprocess.run

    def counting_run(args, *a, **k):
        calls.append(list(args))
        return real_run(args, *a, **k)

    monkeypatch.setattr(netbuild.subprocess, "run", counting_run)

    def version() -> str:
        netbuild.netconvert_version.cache_clear()  # a new process
        return netbuild.netconvert_version()

    assert version() == "Eclipse SUMO netconvert 9.9.9" and len(calls) == 1
    record = netbuild.cache_root() / netbuild._VERSION_FILE
    assert record.is_file()
    assert version() == "Eclipse SUMO netconvert 9.9.9" and len(calls) == 1  # remembered
    # Another binary (an upgrade): asked again.
    fake.write_text("#!/bin/sh\necho 'Eclipse SUMO netconvert 9.9.10'\n")
    st = fake.stat()
    os.utime(fake, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert version() == "Eclipse SUMO netconvert 9.9.10" and len(calls) == 2
    assert version() == "Eclipse SUMO netconvert 9.9.10" and len(calls) == 2
    record.write_text("{not json")  # damaged: asked again, and written anew
    assert version() == "Eclipse SUMO netconvert 9.9.10" and len(calls) == 3
    assert version() == "Eclipse SUMO netconvert 9.9.10" and len(calls) == 3
    assert not list(record.parent.glob(".*.tmp"))
