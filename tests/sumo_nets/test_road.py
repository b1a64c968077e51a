"""Road profiles: CSV layouts, validation, geometry, the bundled road."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from acc_ctrl.errors import ConfigError
from sumo_nets import make_bundled_road
from sumo_nets.road import (
    RoadProfile,
    bundled_road,
    read_road_csv,
    table1_road,
    write_road_csv,
)

METRES_CSV = """\
# a comment line
x_m,y_m,z_m
0,0,10
30,40,11
60,80,10
"""


def _write(tmp_path: Path, text: str, name: str = "road.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_table1_read_in_km_and_converted_to_m() -> None:
    road = table1_road()
    np.testing.assert_allclose(road.dist_m, [8.5, 18.8, 29.1, 38.6, 48.8])
    np.testing.assert_allclose(road.x_m, [9687603, 9687599, 9687596, 9687592, 9687588])
    np.testing.assert_allclose(road.y_m, [4421904, 4421895, 4421885, 4421876, 4421867])
    np.testing.assert_allclose(road.z_m, [15.5, 15.8, 16.2, 16.4, 16.7])
    assert road.length_m == pytest.approx(40.3)
    # (15.8 - 15.5) m over (18.8 - 8.5) m
    assert road.grade_pct(10.0) == pytest.approx(100 * 0.3 / 10.3)


def test_metres_layout_without_dist_uses_horizontal_length(tmp_path: Path) -> None:
    road = read_road_csv(_write(tmp_path, METRES_CSV))
    np.testing.assert_allclose(road.dist_m, [0.0, 50.0, 100.0])
    assert road.name == "road"
    assert road.length3d_m == pytest.approx(2 * math.hypot(50.0, 1.0))
    assert road.grade_pct(25.0) == pytest.approx(2.0)
    assert road.grade_pct(75.0) == pytest.approx(-2.0)
    x, y, z = road.xyz_at(np.array([25.0, 100.0, 500.0]))
    np.testing.assert_allclose([x, y, z], [[15, 60, 60], [20, 80, 80], [10.5, 10, 10]])
    assert road.heading_rad(10.0) == pytest.approx(math.atan2(4, 3))
    assert road.grade_pct(-5.0) == 0.0  # level beyond the ends


def test_metres_layout_with_dist(tmp_path: Path) -> None:
    road = read_road_csv(_write(tmp_path, "dist_m,x_m,y_m,z_m,note\n100,0,0,0,a\n200,99,0,1,b\n"))
    np.testing.assert_allclose(road.dist_m, [100.0, 200.0])
    assert road.elevation_m(150.0) == pytest.approx(0.5)


# (file text, line named in the error, value shown in the message)
BAD_FILES = {
    "nan": ("x_m,y_m,z_m\n0,0,0\n10,0,nan\n20,0,0\n", 3, "'nan'"),
    "non_numeric": ("x_m,y_m,z_m\n0,0,0\n10,abc,0\n", 3, "'abc'"),
    "repeated_point": ("x_m,y_m,z_m\n0,0,0\n10,0,0\n10,0,0\n20,0,0\n", 4, "(10.0, 0.0, 0.0)"),
    "decreasing_dist": (
        "# c\ndist_m,x_m,y_m,z_m\n0,0,0,0\n10,10,0,0\n5,20,0,0\n", 5, "5.0"),
    "table1_decreasing_dist": (
        "location,dist_km,east_km,north_km,alt_km\nA,0.010,1,1,0\nB,0.009,1.01,1,0\n", 3, "9.0"),
    "too_steep": ("x_m,y_m,z_m\n0,0,0\n100,0,1\n200,0,40\n", 4, "39.0"),
    "missing_column": ("x_m,y_m,alt\n0,0,0\n1,0,0\n", 1, "'x_m,y_m,alt'"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_rows_raise_config_error_naming_row_and_value(tmp_path: Path, case: str) -> None:
    text, line, value = BAD_FILES[case]
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        read_road_csv(path)
    msg = str(info.value)
    assert info.value.field == f"{path} row {line}"
    assert value in msg, msg


def test_too_few_points_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="at least 2"):
        read_road_csv(_write(tmp_path, "x_m,y_m,z_m\n0,0,0\n"))
    missing = tmp_path / "nope.csv"
    with pytest.raises(ConfigError, match="not found") as info:
        read_road_csv(missing)
    assert str(missing) in str(info.value)


def test_grade_limit_is_a_parameter(tmp_path: Path) -> None:
    path = _write(tmp_path, "x_m,y_m,z_m\n0,0,0\n100,0,10\n")  # 10 %
    assert read_road_csv(path).grade_pct(50.0) == pytest.approx(10.0)
    with pytest.raises(ConfigError, match="row 3"):
        read_road_csv(path, max_grade_pct=8.0)


@st.composite
def profiles(draw: st.DrawFn) -> RoadProfile:
    n = draw(st.integers(2, 25))
    step = np.array(draw(st.lists(st.floats(1.0, 100.0), min_size=n - 1, max_size=n - 1)))
    head = np.array(draw(st.lists(st.floats(-math.pi, math.pi), min_size=n - 1, max_size=n - 1)))
    grade = np.array(draw(st.lists(st.floats(-0.2, 0.2), min_size=n - 1, max_size=n - 1)))
    x = np.concatenate(([0.0], np.cumsum(step * np.cos(head))))
    y = np.concatenate(([0.0], np.cumsum(step * np.sin(head))))
    z = np.concatenate(([5.0], 5.0 + np.cumsum(step * grade)))
    return RoadProfile.from_points(x, y, z)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(road=profiles(), data=st.data())
def test_random_profiles_round_trip_and_corruptions_are_named(
    tmp_path: Path, road: RoadProfile, data: st.DataObject
) -> None:
    path = write_road_csv(road, tmp_path / "r.csv", decimals=6)
    back = read_road_csv(path)
    for a, b in ((back.x_m, road.x_m), (back.y_m, road.y_m), (back.z_m, road.z_m),
                 (back.dist_m, road.dist_m)):
        np.testing.assert_allclose(a, b, atol=2e-6)

    k = data.draw(st.integers(1, road.n_points - 1))
    kind = data.draw(st.sampled_from(["nan", "repeat", "decrease", "steep"]))
    d, x, y, z = (np.array(a) for a in (road.dist_m, road.x_m, road.y_m, road.z_m))
    if kind == "nan":
        z[k] = np.nan
    elif kind == "repeat":
        d[k], x[k], y[k], z[k] = d[k - 1] + 1.0, x[k - 1], y[k - 1], z[k - 1]
    elif kind == "decrease":
        d[k] = d[k - 1] - 1.0
    else:
        z[k] = z[k - 1] + 0.5 * (d[k] - d[k - 1])  # 50 %
    rows = np.column_stack((d, x, y, z)).tolist()  # python floats: repr round-trips
    lines = ["dist_m,x_m,y_m,z_m"] + [",".join(repr(v) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as info:
        read_road_csv(path)
    assert info.value.field == f"{path} row {k + 2}"  # header is line 1, point 0 line 2


def test_smoothed_grade_of_constant_grade_road_is_the_grade() -> None:
    road = RoadProfile.constant_grade(2000.0, 4.5, heading_rad=0.7, step_m=37.0)
    s = np.linspace(100.0, 1900.0, 50)
    for window in (0.0, 10.0, 150.0):
        np.testing.assert_allclose(road.grade_pct(s, smoothing_m=window), 4.5, rtol=1e-9)
    np.testing.assert_allclose(road.grade_rad(s), math.atan(0.045))
    np.testing.assert_allclose(road.heading_rad(s), 0.7)
    # SUMO lane positions are 3-D arc length: 1 + 0.045**2 longer than the chainage.
    pos = road.dist_to_sumo_pos_m(s)
    np.testing.assert_allclose(pos, s * math.hypot(1.0, 0.045))
    np.testing.assert_allclose(road.sumo_pos_to_dist_m(pos), s)
    assert RoadProfile.flat(300.0).grade_pct(150.0) == 0.0


def test_smoothing_window_averages_a_sine_profile() -> None:
    amp_m, wavelength_m, window_m = 10.0, 1000.0, 300.0
    d = np.arange(0.0, 5001.0, 1.0)
    z = amp_m * np.sin(2 * np.pi * d / wavelength_m)
    road = RoadProfile.from_points(d, np.zeros_like(d), z)
    s = np.linspace(500.0, 4500.0, 101)
    # mean of dz/ds over [s - L/2, s + L/2] = (2A/L) sin(pi L / lambda) cos(2 pi s / lambda)
    expected = 100 * (2 * amp_m / window_m) * np.sin(np.pi * window_m / wavelength_m) \
        * np.cos(2 * np.pi * s / wavelength_m)
    np.testing.assert_allclose(road.grade_pct(s, smoothing_m=window_m), expected, atol=1e-4)
    # unsmoothed: the local slope (2 pi A / lambda) cos(...), within the 1 m pieces
    local = 100 * 2 * np.pi * amp_m / wavelength_m * np.cos(2 * np.pi * (s + 0.5) / wavelength_m)
    np.testing.assert_allclose(road.grade_pct(s), local, atol=1e-3)


def test_bundled_road() -> None:
    road = bundled_road()
    assert road.length_m == pytest.approx(10_000.0, rel=0.01)
    t1 = table1_road()
    for got, want in ((road.x_m, t1.x_m), (road.y_m, t1.y_m), (road.z_m, t1.z_m),
                      (road.dist_m, t1.dist_m)):
        np.testing.assert_array_equal(got[:5], want)
    grade = 100 * np.diff(road.z_m) / np.diff(road.dist_m)
    assert np.max(np.abs(grade)) <= 8.0
    assert 0.0 <= road.z_m.min() < 10.0 and 80.0 < road.z_m.max() <= 110.0
    assert 20.0 <= np.diff(road.dist_m[4:]).min() and np.diff(road.dist_m).max() <= 50.0
    # plan view: radius > 500 m on the synthetic part (heading change per piece)
    heading = np.unwrap(np.arctan2(np.diff(road.y_m), np.diff(road.x_m)))
    radius = np.diff(road.dist_m)[5:] / np.maximum(np.abs(np.diff(heading))[4:], 1e-12)
    assert radius.min() > 500.0


def test_bundled_road_is_regenerated_byte_for_byte(tmp_path: Path) -> None:
    out = tmp_path / "b.csv"
    assert make_bundled_road.main(["--out", str(out)]) == 0
    shipped = Path(make_bundled_road.__file__).parent / "data" / "nowra_batemans_bay_10km.csv"
    assert out.read_bytes() == shipped.read_bytes()
