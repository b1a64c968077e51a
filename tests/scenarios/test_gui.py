"""``--gui``: real sumo-gui on a virtual X server (Xvfb), driven over traci.

What can be checked robustly is checked: the run equals the libsumo run, number for
number; the window's view exists, tracks the first ego to the end and is zoomed so that
the lead and the next egos are in it (its boundary, against `gui_view`'s rule); a
screenshot taken inside the run is written and shows the string's colours; the
colours SUMO gives the cars are those of `routes.EGO_COLOURS`; ``--gui-delay`` slows
the steps; without a display ``--gui`` is refused before anything starts.

The X server is Xvfb, started here on a free display (``-displayfd``, as ``xvfb-run
-a`` does).  Without Xvfb these tests skip, unless ``HEV_ACC_REQUIRE_DISPLAY_TESTS=1``
(CI sets it): then they fail.
"""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from conftest import require_or_skip

from scenarios import cli
from scenarios.config.controllers import CONTROLLERS
from scenarios.config.schema import (
    apply_overrides,
    bundled_scenario_path,
    load_scenario,
    vehicle_params,
)
from scenarios.cosim import routes, sumo_io
from scenarios.cosim.loop import run_cosim
from scenarios.cosim.setup import gui_view
from scenarios.outputs.writer import tidy_frame
from sumo_nets.netbuild import cache_root

#: The virtual screen: large enough for sumo-gui's default window.
SCREEN = "1280x800x24"


@pytest.fixture(scope="module")
def display() -> Iterator[str]:
    """A fresh Xvfb display for this module (``:N``)."""
    xvfb = require_or_skip("Xvfb", "sumo-gui needs an X server (apt-get install xvfb)")
    proc = subprocess.Popen([xvfb, "-displayfd", "1", "-screen", "0", SCREEN, "-nolisten", "tcp"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    try:
        assert proc.stdout is not None
        number = proc.stdout.readline().decode().strip()  # Xvfb writes it once ready
        assert number.isdigit(), f"Xvfb did not start (exit status {proc.poll()})"
        yield f":{number}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.fixture()
def on_display(display: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> str:
    """The Xvfb display, and a home of its own: sumo-gui keeps its settings and recent
    files there (~/.foxrc), so its window starts the same way every time and the
    user's home is left alone; the network cache stays where it was."""
    monkeypatch.setenv("HEV_ACC_CACHE", str(cache_root().parent))
    monkeypatch.setenv("HOME", str(_mkdir(tmp_path / "home")))
    monkeypatch.setenv("DISPLAY", display)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    return display


def scenario(**over: object):
    base = {"simulation.duration_s": 15.0, "ego.count": 3, "background.count": 4,
            "background.vehicles_per_hour": 0.0, "output.background_every_s": 0.5}
    return apply_overrides(load_scenario(bundled_scenario_path("highway")), {**base, **over})


def call(*argv: str) -> tuple[int, str, str]:
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        code = cli.main(list(argv))
    return code, so.getvalue(), se.getvalue()


def rgb(text: str) -> tuple[int, int, int]:
    """A vType colour ``"r,g,b"`` (0..1) as SUMO's 0..255 integers."""
    r, g, b = (round(float(c) * 255) for c in text.split(","))
    return r, g, b


# ----------------------------------------------------------------------------- no sumo-gui
def test_gui_view_spans_the_lead_and_two_egos_around_the_first() -> None:
    ids = ["lead", "ego0", "ego1", "ego2", "ego3"]
    pos = np.array([500.0, 470.0, 440.0, 410.0, 380.0])
    lengths = np.array([5.0, 4.5, 4.5, 4.0, 4.5])
    tracked, span = gui_view(ids, pos, lengths)
    assert tracked == "ego0"
    # ego2 is the farthest shown (60 m behind, 4.0 m long); ego3 is left out
    assert span == pytest.approx(2 * (60.0 + 4.0) * 1.2)
    # a lone ego 15 m behind the lead: 2 * (15 + 5) * 1.2 = 48 m, below the least span
    assert gui_view(["lead", "ego0"], np.array([500.0, 485.0]), lengths[:2]) == ("ego0", 50.0)
    assert gui_view(["lead", "ego0"], np.array([500.0, 400.0]), lengths[:2])[1] == \
        pytest.approx(2 * 105.0 * 1.2)
    assert gui_view(["lead"], pos[:1], lengths[:1]) == ("lead", 50.0)


def test_gui_options_only_with_gui(tmp_path: Path) -> None:
    cfg = tmp_path / "run.sumocfg"
    headless = sumo_io.sumo_command(cfg)
    assert not {"--delay", "--start", "--window-size"} & set(headless)
    assert Path(headless[0]).name == "sumo"
    gui = sumo_io.sumo_command(cfg, gui=True, gui_delay_ms=250)
    assert Path(gui[0]).name == "sumo-gui"
    assert gui[gui.index("--delay") + 1] == "250.0"
    assert gui[gui.index("--configuration-file") + 1] == str(cfg)


@pytest.mark.sumo  # netconvert (cached), no simulation
def test_egos_coloured_by_controller_and_role(tmp_path: Path) -> None:
    """Each controller has its own ego colour, none that of the lead, the background or
    the cut-in car; the route file gives it to the egos' vType."""
    ego = {name: rgb(routes.EGO_COLOURS[name]) for name in CONTROLLERS}
    assert len(set(ego.values())) == len(CONTROLLERS)
    others = {rgb(c) for c in routes.COLOURS.values()}
    assert len(others) == len(routes.COLOURS) and not others & set(ego.values())
    from scenarios.cosim.setup import prepare_run

    for name in ("pid", "smc", "sumo-acc"):
        run = prepare_run(scenario(**{"ego.controller": name}), _mkdir(tmp_path / name))
        vtypes = {v.get("id"): v.get("color") for v in
                  ET.parse(tmp_path / name / "routes.rou.xml").getroot().iter("vType")}
        assert vtypes["ego"] == routes.EGO_COLOURS[name]
        assert vtypes["lead"] == routes.COLOURS["lead"]
        assert vtypes["bg"] == routes.COLOURS["background"]
        assert "--delay" not in run.command


def _mkdir(p: Path) -> Path:
    p.mkdir()
    return p


def test_no_display_is_one_line_and_nothing_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "run"
    code, stdout, err = call("run", "--gui", "--out", str(out), "--duration", "5", "--no-progress")
    assert code == 2 and stdout == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hev-acc: error: --gui: ")
    assert "xvfb-run" in lines[0] and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # no run, no staging directory


@pytest.mark.parametrize("argv, want", [
    (["--gui-delay", "100"], "hev-acc: error: --gui-delay: 100.0: needs --gui"),
    (["--gui", "--gui-delay", "-5"], "hev-acc: error: --gui-delay: -5.0: must be >= 0"),
    (["--gui", "--gui-delay", "nan"], "hev-acc: error: --gui-delay: nan: must be finite"),
])
def test_gui_delay_checked(tmp_path: Path, argv: list[str], want: str) -> None:
    code, _, err = call("run", "--out", str(tmp_path / "run"), *argv)
    assert code == 2 and err.strip() == want
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- sumo-gui
#: The steps (0.1 s) within which sumo-gui's view must have come to the string.
SETTLE_FROM_STEP, SETTLE_BY_STEP = 20, 100


@pytest.mark.sumo
def test_gui_run_tracks_the_first_ego_and_equals_the_libsumo_run(
    on_display: str, tmp_path: Path
) -> None:
    sc = scenario()
    shot = tmp_path / "shot.png"
    n_steps = int(round(sc.simulation.duration_s / sc.simulation.step_length_s))
    string = ["lead", "ego0", "ego1", "ego2"]
    seen: dict[str, Any] = {}

    def probe(k: int, conn: Any) -> None:  # after SUMO's step k + 1
        view = sumo_io.GUI_VIEW
        # sumo-gui moves its view as it redraws, late on a loaded machine (measured: the
        # view still elsewhere at 2 s there): from 2 s on, the first step whose view
        # holds the string is the one checked, and it must come within 8 s
        if SETTLE_FROM_STEP <= k <= SETTLE_BY_STEP and not seen.get("settled"):
            xy = {v: conn.vehicle.getPosition(v) for v in string}
            (x0, y0), (x1, y1) = conn.gui.getBoundary(view)
            seen["settled"] = all(x0 <= x <= x1 and y0 <= y <= y1 for x, y in xy.values())
            if seen["settled"] or k == SETTLE_BY_STEP:
                seen["settled_step"] = k
                seen["has_view"] = conn.gui.hasView(view)
                seen["boundary"] = ((x0, y0), (x1, y1))
                seen["xy"] = xy
                seen["pos"] = np.array([conn.vehicle.getLanePosition(v) for v in string])
                seen["colour"] = {
                    v: tuple(conn.vehicletype.getColor(conn.vehicle.getTypeID(v)))[:3]
                    for v in ("lead", "ego0")}
                conn.gui.screenshot(view, str(shot))  # written during the next step
        if k == n_steps - 1:
            seen["tracked"] = conn.gui.getTrackedVehicle(view)
            seen["offset"] = conn.gui.getOffset(view)
            seen["ego0_end"] = conn.vehicle.getPosition("ego0")

    gui = run_cosim(sc, _mkdir(tmp_path / "gui"), gui=True, progress=False, step_hook=probe)
    assert gui.complete, gui.error
    lib = run_cosim(sc, _mkdir(tmp_path / "lib"), progress=False)
    pd.testing.assert_frame_equal(tidy_frame(gui), tidy_frame(lib))

    assert seen["has_view"] is True
    assert seen["tracked"] == "ego0"
    # zoom: the view's shorter side is the rule's span, and holds the lead, ego1, ego2
    (x0, y0), (x1, y1) = seen["boundary"]
    lengths = np.array([sc.lead.length_m] + [float(vehicle_params(sc).length_m)] * 3)
    _, span = gui_view(string, seen["pos"], lengths)
    # tracking: the view follows ego0 to the end (it drives ~250 m from step 20 on).
    # sumo-gui moves the view as it redraws, which lags on a loaded machine (12 m
    # measured there, < 2 m idle): a quarter of the view's span is the slack.
    off = np.hypot(*np.subtract(seen["offset"], seen["ego0_end"]))
    assert off < 0.25 * span, (off, span)
    assert min(x1 - x0, y1 - y0) == pytest.approx(span, rel=0.02)
    assert span < 300.0  # the string, not the 10 km road
    for vid, (x, y) in seen["xy"].items():
        assert x0 <= x <= x1 and y0 <= y <= y1, (vid, seen["settled_step"])
    assert seen["colour"]["lead"] == rgb(routes.COLOURS["lead"])
    assert seen["colour"]["ego0"] == rgb(routes.EGO_COLOURS["smc"])
    _check_screenshot(shot)


def _check_screenshot(path: Path) -> None:
    """A real image, not blank, with the egos' and the lead's colours in it (the cars are
    a few pixels only if the view were not zoomed on the string)."""
    from PIL import Image

    assert path.is_file() and path.stat().st_size > 0
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    # the view of a GUI_WINDOW_SIZE window (less the tool bars and the message pane)
    assert img.shape[0] >= 300 and img.shape[1] >= 800, img.shape
    assert len(np.unique(img.reshape(-1, 3), axis=0)) >= 3  # not blank

    def pixels(colour: tuple[int, int, int]) -> int:
        return int((np.abs(img - np.array(colour)).max(axis=2) <= 40).sum())

    # measured: ~25 pixels per ego, ~25 for the lead; zoomed out on the road, about 1
    assert pixels(rgb(routes.EGO_COLOURS["smc"])) > 30
    assert pixels(rgb(routes.COLOURS["lead"])) > 10


@pytest.mark.sumo
def test_gui_cli_run_with_delay_equals_the_libsumo_run(on_display: str, tmp_path: Path) -> None:
    common = ["--duration", "4", "--vehicles", "2", "--no-progress", "--no-recording"]
    code, _, err = call("run", "--out", str(tmp_path / "gui"), "--gui", "--gui-delay", "500",
                        *common)
    assert code == 0, err
    code, _, err = call("run", "--out", str(tmp_path / "lib"), *common)
    assert code == 0, err
    gui = pd.read_parquet(tmp_path / "gui" / "timeseries.parquet")
    pd.testing.assert_frame_equal(gui, pd.read_parquet(tmp_path / "lib" / "timeseries.parquet"))
    # sumo-gui waits 500 ms per simulated second: 4 s take at least 2 s
    metrics = json.loads((tmp_path / "gui" / "metrics.json").read_text())
    assert metrics["loop_time_s"] >= 0.9 * 2.0
