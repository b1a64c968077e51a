"""Figures: readable for 1 to 500 egos, drawn without warnings, showing the right data.

The run figures are checked through their artists' data (what is drawn where), not
only that a PNG exists.
"""

from __future__ import annotations

import json
import struct
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import LineCollection, PathCollection

from acc_ctrl.errors import ConfigError
from analysis import plots
from analysis.plots import (
    CROWD_LINES,
    LEGEND_MAX_EGOS,
    envelope,
    plot_gamma,
    plot_speed_gap,
    plot_string,
    plot_string_amplification,
    plot_time_space,
    string_series,
    write_run_figures,
)
from analysis.string_stability import string_stability_from_arrays

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: The lead's gap (to background traffic) in the synthetic tables: no ego has it.
LEAD_GAP_M = 987.0
LENGTH_M = 5.0


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC
    return struct.unpack(">II", head[16:24])  # IHDR width, height


def _tidy(n_egos: int, duration_s: float = 30.0, dt_s: float = 0.1,
          n_background: int = 3) -> pd.DataFrame:
    """A string behind a sinusoidal lead, in the layout the writer produces (samples
    in time order, lead then egos at each sample, background rows last)."""
    t = np.round(np.arange(0.0, duration_s + dt_s / 2, dt_s), 6)
    n = n_egos + 1
    k = np.arange(n)
    lag = np.clip(t[:, None] - 0.5 * k, 0.0, None)  # the wave reaches vehicle k at 0.5 k s
    v = 15.0 + (3.0 + 0.01 * k) * np.sin(2 * np.pi * lag / 20.0)
    pos = 2000.0 - 22.0 * k + np.cumsum(v, axis=0) * dt_s
    gap = np.full_like(pos, LEAD_GAP_M)
    gap[:, 1:] = pos[:, :-1] - pos[:, 1:] - LENGTH_M
    desired = np.full_like(pos, np.nan)
    desired[:, 1:] = 2.0 + 1.0 * v[:, 1:]
    ids = np.array(["lead"] + [f"ego{i}" for i in range(n_egos)], dtype=object)
    bg_t = np.repeat(t[::10], n_background)
    bg_ids = np.tile(np.array([f"bg{i}" for i in range(n_background)], dtype=object),
                     t[::10].size)
    m = n * t.size
    return pd.DataFrame({
        "time_s": np.concatenate([np.repeat(t, n), bg_t]),
        "vehicle": pd.Series(np.concatenate([np.tile(ids, t.size), bg_ids])).astype("string"),
        "role": pd.Categorical.from_codes(
            np.concatenate([np.tile([0] + [1] * n_egos, t.size), np.full(bg_t.size, 2)]),
            categories=["lead", "ego", "background"]),
        "pos_m": np.concatenate([pos.ravel(), np.full(bg_t.size, 50.0)]),
        "speed_mps": np.concatenate([v.ravel(), np.full(bg_t.size, 30.0)]),
        "gap_m": np.concatenate([gap.ravel(), np.full(bg_t.size, np.nan)]),
        "desired_gap_m": np.concatenate([desired.ravel(), np.full(bg_t.size, np.nan)]),
    }, index=np.arange(m + bg_t.size))


def _drawn_y(ax) -> np.ndarray:
    """Every y value drawn by the axes' lines and line collections."""
    ys = [np.asarray(ln.get_ydata(), dtype=float) for ln in ax.lines]
    ys += [np.concatenate([seg[:, 1] for seg in c.get_segments()])
           for c in ax.collections if isinstance(c, LineCollection)]
    return np.concatenate(ys) if ys else np.array([])


def _inside_figure(fig) -> None:
    """Nothing drawn (tick labels, axis labels, titles, legends, colour bar) is cut off."""
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        e = ax.get_tightbbox(renderer)
        assert (e.x0 >= -0.5 and e.y0 >= -0.5 and e.x1 <= fig.bbox.x1 + 0.5
                and e.y1 <= fig.bbox.y1 + 0.5), (ax.get_ylabel(), e)


# --- the pivot and the thinning ---------------------------------------------------------

def test_string_series_is_the_same_for_any_row_order() -> None:
    df = _tidy(12, duration_s=5.0)
    regular = string_series(df)
    assert regular.vehicles == ("lead", *(f"ego{i}" for i in range(12)))
    assert regular.n_lead == 1 and regular.egos[-1] == "ego11"
    # by vehicle name ("ego10" before "ego2") and background first: the scatter path
    shuffled = string_series(df.sort_values(["role", "vehicle", "time_s"],
                                            ascending=[False, True, False]))
    assert shuffled.vehicles == regular.vehicles
    for name in ("time_s", "speed_mps", "pos_m", "gap_m", "desired_gap_m"):
        np.testing.assert_array_equal(getattr(shuffled, name), getattr(regular, name))
    lead = df[df["vehicle"] == "lead"]
    np.testing.assert_array_equal(regular.speed_mps[:, 0], lead["speed_mps"])
    ego10 = df[df["vehicle"] == "ego10"]
    np.testing.assert_array_equal(regular.gap_m[:, 11], ego10["gap_m"])


def test_string_series_rejects_a_table_without_the_string() -> None:
    df = _tidy(2, duration_s=2.0)
    with pytest.raises(ConfigError, match="tidy.role"):
        string_series(df[df["role"] == "background"])
    with pytest.raises(ConfigError, match="speed_mps"):
        string_series(df.drop(columns="speed_mps"))


def test_envelope_keeps_every_extreme_in_time_order() -> None:
    t = np.arange(4001) * 0.1
    y = np.stack([np.sin(t / 7.0), t.copy()], axis=1)
    y[1234, 0], y[2345, 0] = 5.0, -4.0  # one-sample spike and dip
    y[100:200, 0] = np.nan  # no data for 10 s
    tt, yy = envelope(t, y, buckets=500)
    assert tt.shape == (yy.shape[0],) and yy.shape[0] <= 2 * 500 + 2
    assert np.nanmax(yy[:, 0]) == 5.0 and np.nanmin(yy[:, 0]) == -4.0
    for value, k in ((5.0, 1234), (-4.0, 2345)):  # at most one run away in time
        assert abs(tt[np.flatnonzero(yy[:, 0] == value)[0]] - t[k]) <= 9 * 0.1
    assert np.isnan(yy[(tt > 11.0) & (tt < 19.0), 0]).all()  # the gap stays a gap
    assert np.all(np.diff(tt) >= 0) and np.all(np.diff(yy[:, 1]) >= 0)  # a ramp stays one
    assert yy[0, 1] == 0.0 and yy[-1, 1] == t[-1]
    short = np.arange(20.0)[:, None]
    t_short, y_short = envelope(np.arange(20.0), short, buckets=10)
    assert y_short is short and t_short.size == 20  # nothing to thin


# --- the figures, for any N -------------------------------------------------------------

@pytest.mark.parametrize("n_egos", [1, 2, 50, 500])
def test_run_figures_for_any_number_of_egos(tmp_path: Path, n_egos: int) -> None:
    df = _tidy(n_egos, duration_s=60.0)
    s = string_series(df)
    ss = string_stability_from_arrays(s.time_s, s.speed_mps, s.gap_m - s.desired_gap_m,
                                      s.vehicles)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no layout or legend warning, at any N
        written = write_run_figures(df, tmp_path, ss)
        figs = [plot_speed_gap(s, tmp_path / "a.png"), plot_time_space(s, tmp_path / "b.png"),
                plot_string_amplification(ss, tmp_path / "c.png")]
    assert [p.name for p in written] == ["speed_gap.png", "time_space.png",
                                         "string_amplification.png"]
    assert [_png_size(p) for p in written] == [(1000, 600), (1000, 600), (1000, 450)]
    for fig in figs:
        _inside_figure(fig)
    sg, ts, amp = figs
    ax_v, ax_g = sg.axes[:2]
    assert ax_v.get_ylabel() == "speed (m/s)" and ax_g.get_xlabel() == "time (s)"
    legend = [t.get_text() for t in ax_v.get_legend().get_texts()]
    assert len(legend) <= LEGEND_MAX_EGOS + 1
    if n_egos <= LEGEND_MAX_EGOS:
        assert legend == ["lead", *(f"ego{i}" for i in range(n_egos))]
        assert len(sg.axes) == 2 and ax_g.get_ylabel() == "gap (m)"
    else:
        assert legend == ["lead", f"range of all {n_egos} egos", "ego0 (first)",
                          f"ego{n_egos - 1} (last)"]
        assert len(sg.axes) == 3 and "string index" in sg.axes[2].get_ylabel()
        assert ax_g.get_ylabel() == "gap − desired gap (m)"
    assert ts.axes[0].get_ylabel() == "position along the road (m)"
    assert ts.axes[1].get_ylabel() == "speed (m/s)"  # the colour bar
    assert f"lead and {n_egos} ego{'s' if n_egos > 1 else ''}," in ts.axes[0].get_title()
    assert amp.axes[0].get_ylabel() == "speed-error amplification (1)"


def test_few_egos_show_each_gap_and_its_desired_gap_but_never_the_leads(tmp_path) -> None:
    df = _tidy(3)
    s = string_series(df)
    fig = plot_speed_gap(df, tmp_path / "speed_gap.png")
    ax_v, ax_g = fig.axes
    assert [ln.get_label() for ln in ax_v.lines] == ["lead", "ego0", "ego1", "ego2"]
    np.testing.assert_array_equal(ax_v.lines[0].get_ydata(), s.speed_mps[:, 0])
    labels = [ln.get_label() for ln in ax_g.lines]
    assert labels == ["ego0", "ego0 desired", "ego1", "ego1 desired", "ego2", "ego2 desired"]
    for j in range(3):
        np.testing.assert_array_equal(ax_g.lines[2 * j].get_ydata(), s.gap_m[:, 1 + j])
        np.testing.assert_array_equal(ax_g.lines[2 * j + 1].get_ydata(),
                                      s.desired_gap_m[:, 1 + j])
        assert ax_g.lines[2 * j + 1].get_linestyle() == "--"
    assert LEAD_GAP_M not in _drawn_y(ax_g)
    assert ax_g.get_ylim()[1] < LEAD_GAP_M


def test_many_egos_highlight_first_and_last_over_a_band_of_all(tmp_path) -> None:
    n = 500
    df = _tidy(n, duration_s=40.0)
    s = string_series(df)
    fig = plot_speed_gap(s, tmp_path / "speed_gap.png")
    ax_v, ax_g, cax = fig.axes
    err = s.gap_m[:, 1:] - s.desired_gap_m[:, 1:]
    for ax, data in ((ax_v, s.speed_mps[:, 1:]), (ax_g, err)):
        named = {ln.get_label(): ln for ln in ax.lines}
        for j, label in ((0, "ego0 (first)"), (n - 1, f"ego{n - 1} (last)")):
            np.testing.assert_array_equal(named[label].get_ydata(), data[:, j])
            assert named[label].get_linewidth() > 1.5
        (crowd,) = [c for c in ax.collections if isinstance(c, LineCollection)]
        segs = crowd.get_segments()
        assert len(segs) <= CROWD_LINES + 1
        np.testing.assert_array_equal(crowd.get_array(), [*range(0, n, 5), n - 1])
        np.testing.assert_array_equal(segs[1][:, 1], data[:, 5])  # line k is ego 5k
        (band,) = [c for c in ax.collections if not isinstance(c, LineCollection)]
        y = band.get_paths()[0].vertices[:, 1]
        assert y.min() == pytest.approx(data.min()) and y.max() == pytest.approx(data.max())
    assert LEAD_GAP_M not in _drawn_y(ax_g)
    assert np.abs(_drawn_y(ax_g)).max() < 20.0  # spacing errors, not gaps
    assert cax.get_ylim() == (0.0, n - 1)


def test_time_space_colours_each_stretch_by_its_speed(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(plots, "TIME_SPACE_SAMPLES", 201)  # 401 samples: every 2nd drawn
    t = np.round(np.arange(0.0, 40.05, 0.1), 6)
    v = np.select([t < 20.05, t < 29.95], [2.0, 21.0], 6.0)  # slow, fast from 20.1 s, 6 m/s
    pos = 100.0 + np.concatenate([[0.0], np.cumsum(v[:-1]) * 0.1])
    df = pd.DataFrame({"time_s": np.repeat(t, 2), "vehicle": np.tile(["lead", "ego0"], t.size),
                       "role": np.tile(["lead", "ego"], t.size),
                       "pos_m": np.stack([pos + 30.0, pos], axis=1).ravel(),
                       "speed_mps": np.repeat(v, 2)})
    fig = plot_time_space(df, tmp_path / "time_space.png")
    ax, cax = fig.axes
    (lines,) = [c for c in ax.collections if isinstance(c, PathCollection)]
    bounds = plots._speed_bounds(21.0)
    assert cax.get_ylim() == (0.0, bounds[-1]) and bounds[-1] >= 21.0
    # a segment's colour is the mean speed of the samples it spans: the one from 20.0
    # to 20.2 s has 2 and 21 m/s (11.5)
    speeds = [2.0, 11.5, 21.0, 6.0]
    colours = plots._SPEED_CMAP(plots.BoundaryNorm(bounds, plots._SPEED_CMAP.N)(speeds))
    times = {}
    for path, colour in zip(lines.get_paths(), lines.get_edgecolor(), strict=True):
        (k,) = [i for i in range(len(speeds)) if np.allclose(colour, colours[i])]
        times[speeds[k]] = path.vertices[:, 0]
        if k == 0:  # slow: the lead's highest position
            assert path.vertices[:, 1].max() == pytest.approx(pos[200] + 30.0)
    assert sorted(times) == sorted(speeds)
    for speed, (t0, t1) in {2.0: (0.0, 20.0), 11.5: (20.0, 20.2), 21.0: (20.2, 30.0),
                            6.0: (30.0, 40.0)}.items():
        assert times[speed].min() == pytest.approx(t0) and times[speed].max() == pytest.approx(t1)
    assert np.all(np.round(times[2.0] / 0.2, 6) % 1 == 0)  # every 2nd sample
    assert ax.get_ylim()[0] < 100.0 and ax.get_ylim()[1] > pos[-1] + 30.0
    assert ax.get_xlim() == (0.0, 40.0)


def test_time_space_thins_long_runs_but_keeps_the_ends(tmp_path) -> None:
    df = _tidy(4, duration_s=400.0)  # 4001 samples
    s = string_series(df)
    fig = plot_time_space(s, tmp_path / "time_space.png")
    (lines,) = [c for c in fig.axes[0].collections if isinstance(c, PathCollection)]
    verts = np.concatenate([p.vertices for p in lines.get_paths()])
    assert len(np.unique(verts[:, 0])) <= plots.TIME_SPACE_SAMPLES + 1
    assert verts[:, 0].min() == 0.0 and verts[:, 0].max() == 400.0
    assert verts[:, 1].max() == pytest.approx(s.pos_m[-1, 0])  # the lead's last position
    assert verts[:, 1].min() == pytest.approx(s.pos_m[0, -1])  # the last ego's first


def _metrics(scale: list[float]) -> dict:
    """string_stability of a string whose speed errors are the lead's times ``scale``,
    as metrics.json holds it (NaN as null)."""
    t = np.arange(0.0, 20.0, 0.1)
    e = np.sin(t)[:, None] * np.asarray(scale)[None, :]
    ss = string_stability_from_arrays(t, 20.0 + e, None,
                                      ["lead", *(f"ego{i}" for i in range(len(scale) - 1))])
    return json.loads(json.dumps(ss).replace("NaN", "null"))


def test_string_amplification_shows_the_metrics_norms(tmp_path) -> None:
    ss = _metrics([1.0, 2.0, 4.0])
    fig = plot_string_amplification(ss, tmp_path / "string_amplification.png")
    (ax,) = fig.axes
    l2, linf, link, one = ax.lines
    np.testing.assert_allclose(l2.get_ydata(), [1.0, 2.0, 4.0])
    np.testing.assert_allclose(linf.get_ydata(), [1.0, 2.0, 4.0])
    np.testing.assert_array_equal(link.get_xdata(), [1, 2])
    np.testing.assert_allclose(link.get_ydata(), [2.0, 2.0])
    assert one.get_ydata()[0] == 1.0
    assert "e_lead" in l2.get_label()
    assert ax.get_title().startswith("not string stable: max per-link l2 gain 2")
    assert ax.get_yscale() == "linear"


def test_string_amplification_of_a_quiet_lead_and_a_growing_string(tmp_path) -> None:
    ss = _metrics([0.0, 1.0, 0.5, 0.25])  # a cut-in excites ego0, not the lead
    (ax,) = plot_string_amplification(ss, tmp_path / "a.png").axes
    assert "e_ego0" in ax.lines[0].get_label()
    np.testing.assert_allclose(ax.lines[0].get_ydata(), [np.nan, 1.0, 0.5, 0.25])
    assert ax.get_title().startswith("string stable")
    grow = _metrics([1.3 ** k for k in range(30)])
    (ax,) = plot_string_amplification(grow, tmp_path / "b.png").axes
    assert ax.get_yscale() == "log"  # 1.3^29 ~ 2000
    with pytest.raises(ConfigError, match="string_stability.pairs"):
        plot_string_amplification({"error": "boom"}, tmp_path / "c.png")


def test_labels_fit_for_long_roads_and_no_egos(tmp_path) -> None:
    df = _tidy(0)
    df["pos_m"] += 120_000.0  # six-digit positions
    written = write_run_figures(df, tmp_path, None)
    assert [p.name for p in written] == ["speed_gap.png", "time_space.png"]
    for fig in (plot_speed_gap(df, tmp_path / "a.png"), plot_time_space(df, tmp_path / "b.png")):
        _inside_figure(fig)


# --- other figures ----------------------------------------------------------------------

def test_plot_string(tmp_path) -> None:
    out = tmp_path / "string.png"
    fig = plot_string(_tidy(2), ["lead", "ego0", "ego1"], out)
    w, h = _png_size(out)
    assert w == 1000 and 200 <= h <= 2000
    assert len(fig.axes) == 3 and all(len(ax.lines) == 1 for ax in fig.axes)


def test_plot_gamma(tmp_path) -> None:
    out = tmp_path / "sub" / "gamma.png"
    w = np.logspace(-2, 1, 200)
    fig = plot_gamma(w, 1 / np.sqrt(1 + w**2), out)
    assert _png_size(out) == (700, 450)
    (ax,) = fig.axes
    assert len(ax.lines) == 2  # |Gamma| and the limit 1
    assert ax.lines[1].get_ydata()[0] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        plot_gamma(w, w[:-1], out)
