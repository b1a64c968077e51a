"""Generate ``sumo_nets/data/nowra_batemans_bay_10km.csv`` (deterministic, seeded).

The paper's road (10 km of the Nowra-Batemans Bay highway) is published only as the five
rows of its Table 1, 8.5 m to 48.8 m. This script keeps those rows exactly (converted
from km to m) and continues with a **synthetic** road to 10 km of chainage:

* plan view: tangents and circular arcs (radius 700-2500 m) joined by linear curvature
  ramps (clothoid-like, from a 150 m moving average of the curvature), heading kept
  roughly south-south-west like the real coast road;
* elevation: a designed sequence of climbs and descents between sea level and ~100 m
  (waypoints below), plus seeded gentle undulations of the grade; the grade is smoothed
  with a 250 m moving average (parabolic vertical curves) and starts at Table 1's last
  grade;
* points every ~25 m; chainage is the horizontal polyline length.

Run ``python -m sumo_nets.make_bundled_road`` to rewrite the CSV; the output is the same
bytes on every run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sumo_nets.road import RoadProfile, table1_road, write_road_csv

SEED = 20130785  # from the paper's doi, 10.1016/j.eswa.2013.07.085
END_CHAINAGE_M = 10_008.5  # 10 km beyond Table 1's first point (8.5 m)
POINT_SPACING_M = 25.0
FINE_STEP_M = 1.0

# (chainage m, altitude m): the designed profile the grade follows between Table 1's end
# and the end of the road. Mean grades between waypoints stay within about +-5 %.
ELEVATION_WAYPOINTS_M = (
    (48.8, 16.7),
    (700.0, 30.0),
    (2100.0, 95.0),   # long climb, ~4.6 %
    (2800.0, 88.0),
    (3600.0, 44.0),   # descent, ~5 %
    (4400.0, 1.0),    # creek crossing near sea level
    (5250.0, 44.0),
    (6100.0, 70.0),
    (6900.0, 101.0),  # second summit
    (7700.0, 62.0),
    (8650.0, 12.0),   # descent to the coast, ~5.3 %
    (9350.0, 24.0),
    (END_CHAINAGE_M, 18.0),
)


def _moving_average(a: np.ndarray, window: int, left_fill: float | None = None) -> np.ndarray:
    """Centred moving average over ``window`` samples, padded with the edge values."""
    half = window // 2
    left = np.full(half, a[0] if left_fill is None else left_fill)
    right = np.full(half, a[-1])
    padded = np.concatenate((left, a, right))
    kernel = np.ones(2 * half + 1) / (2 * half + 1)
    return np.convolve(padded, kernel, mode="valid")


def _curvature(u_m: np.ndarray, start_heading_rad: float, rng: np.random.Generator) -> np.ndarray:
    """Curvature (1/m) on the fine grid: tangents and arcs, steering back to the heading."""
    kappa = np.zeros_like(u_m)
    pos, heading_dev = 0.0, 0.0
    total = float(u_m[-1])
    while pos < total:
        pos += rng.uniform(300.0, 1100.0)  # tangent
        if pos >= total:
            break
        arc_m = rng.uniform(250.0, 900.0)
        radius_m = rng.uniform(700.0, 2500.0)
        # Turn back towards the mean direction when drifted more than ~15 degrees.
        if abs(heading_dev) > np.radians(15.0):
            sign = -np.sign(heading_dev)
        else:
            sign = rng.choice([-1.0, 1.0])
        sel = (u_m >= pos) & (u_m < pos + arc_m)
        kappa[sel] = sign / radius_m
        heading_dev += sign * arc_m / radius_m
        pos += arc_m
    return _moving_average(kappa, int(150.0 / FINE_STEP_M))


def _grade(u_m: np.ndarray, start_grade: float, rng: np.random.Generator) -> np.ndarray:
    """Grade (rise per metre) on the fine grid."""
    s0 = ELEVATION_WAYPOINTS_M[0][0]
    way_s = np.array([s for s, _ in ELEVATION_WAYPOINTS_M]) - s0
    way_z = np.array([z for _, z in ELEVATION_WAYPOINTS_M])
    piece = np.clip(np.searchsorted(way_s, u_m, side="right") - 1, 0, way_s.size - 2)
    base = (np.diff(way_z) / np.diff(way_s))[piece]
    undulation = np.zeros_like(u_m)
    for _ in range(3):
        wavelength_m = rng.uniform(400.0, 1200.0)
        amplitude = rng.uniform(0.003, 0.006)
        phase = rng.uniform(0.0, 2.0 * np.pi)
        undulation += amplitude * np.sin(2.0 * np.pi * u_m / wavelength_m + phase)
    return _moving_average(base + undulation, int(250.0 / FINE_STEP_M), left_fill=start_grade)


def make_road() -> tuple[RoadProfile, list[str]]:
    """Build the bundled road; return it and the per-point source labels."""
    rng = np.random.default_rng(SEED)
    t1 = table1_road()
    # Direction of Table 1 as a whole (its 1 m rounding makes single steps noisy).
    start_heading = float(np.arctan2(t1.y_m[-1] - t1.y_m[0], t1.x_m[-1] - t1.x_m[0]))
    start_grade = float((t1.z_m[-1] - t1.z_m[-2]) / (t1.dist_m[-1] - t1.dist_m[-2]))

    span_m = END_CHAINAGE_M - t1.end_m
    n_fine = int(np.ceil(span_m / FINE_STEP_M))
    u = np.linspace(0.0, span_m, n_fine + 1)
    du = np.diff(u)
    kappa = _curvature(u, start_heading, rng)
    turn = np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * du)
    heading = start_heading + np.concatenate(([0.0], turn))
    x = t1.x_m[-1] + np.concatenate(([0.0], np.cumsum(np.cos(heading[:-1]) * du)))
    y = t1.y_m[-1] + np.concatenate(([0.0], np.cumsum(np.sin(heading[:-1]) * du)))
    g = _grade(u, start_grade, rng)
    z = t1.z_m[-1] + np.concatenate(([0.0], np.cumsum(0.5 * (g[1:] + g[:-1]) * du)))

    n_pts = int(round(span_m / POINT_SPACING_M))
    u_pts = np.linspace(0.0, span_m, n_pts + 1)[1:]
    xs = np.round(np.interp(u_pts, u, x), 3)
    ys = np.round(np.interp(u_pts, u, y), 3)
    zs = np.round(np.interp(u_pts, u, z), 3)
    all_x = np.concatenate((t1.x_m, xs))
    all_y = np.concatenate((t1.y_m, ys))
    all_z = np.concatenate((t1.z_m, zs))
    # Synthetic chainage: horizontal polyline length, continuing Table 1's DIST.
    steps = np.hypot(np.diff(all_x[t1.n_points - 1:]), np.diff(all_y[t1.n_points - 1:]))
    dist = np.concatenate((t1.dist_m, t1.end_m + np.round(np.cumsum(steps), 3)))
    road = RoadProfile.from_points(
        all_x, all_y, all_z, dist, name="nowra_batemans_bay_10km",
        description="Table 1 (measured, 5 rows) + synthetic continuation to 10 km",
    )
    sources = ["table1"] * t1.n_points + ["synthetic"] * n_pts
    return road, sources


HEADER = """\
Bundled road for hev-acc: 10 km of hilly coastal highway (one carriageway).
Rows 1-5 of the data (chainage 8.5-48.8 m) are MEASURED: the paper's Table 1
(Ganji et al. 2013, Nowra-Batemans Bay highway, doi 10.1016/j.eswa.2013.07.085),
converted exactly from km to m. Every later row (source=synthetic) is MADE UP by
sumo_nets/make_bundled_road.py (seed {seed}): tangents and arcs of radius 700-2500 m,
designed climbs and descents between sea level and ~100 m with seeded undulations,
grades smoothed over 250 m. It is not the real road. Units: metres; dist_m is the
horizontal chainage; x_m east, y_m north, z_m altitude."""


def main(argv: list[str] | None = None) -> int:
    """Write the CSV (default: the package data file)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_out = Path(__file__).resolve().parent / "data" / "nowra_batemans_bay_10km.csv"
    parser.add_argument("--out", type=Path, default=default_out)
    args = parser.parse_args(argv)
    road, sources = make_road()
    write_road_csv(road, args.out, comments=HEADER.format(seed=SEED).splitlines(),
                   extra_columns={"source": sources}, decimals=3)
    grade = np.abs(np.diff(road.z_m) / np.diff(road.dist_m)) * 100.0
    print(f"wrote {args.out}: {road.n_points} points, {road.length_m:.1f} m, "
          f"z {road.z_m.min():.1f}..{road.z_m.max():.1f} m, max |grade| {grade.max():.2f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
