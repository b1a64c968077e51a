"""The one adapter between hev-acc and SUMO.

Chooses libsumo (in-process, headless, the default) or traci (a socket to ``sumo`` or
``sumo-gui``) in one place, builds the SUMO command line in one function, and
normalises the few calls whose results differ between the two (``getLeader``).
A run starts SUMO from a configuration file in its directory (`write_config`:
``run.sumocfg`` naming ``network.net.xml`` and ``routes.rou.xml``), so the traffic
can be reopened in SUMO's own tools; SUMO's outputs (`SUMO_OUTPUTS`) and sumo-gui's
view (`follow_in_gui`) are set up here too.  Nothing is imported at module import
time, so physics code and its tests never need SUMO.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import signal
import sys
import textwrap
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, get_args

from acc_ctrl.errors import ConfigError, one_line
from scenarios.config import settings
from scenarios.config.schema import SumoOutput

_LABEL_COUNTER = [0]
#: Signals that end a run like Ctrl-C; held while SUMO starts and while outputs move.
DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class SumoError(RuntimeError):
    """SUMO failed: could not start, raised mid-step, or lost a vehicle."""


def sumo_home() -> Path:
    """``SUMO_HOME`` from the environment, or from the ``eclipse-sumo`` package."""
    env = os.environ.get("SUMO_HOME")
    if env and Path(env).is_dir():
        return Path(env)
    try:
        import sumo  # the eclipse-sumo wheel
    except ImportError as exc:  # pragma: no cover - install problem
        raise SumoError("eclipse-sumo is not installed (pip install eclipse-sumo)") from exc
    home = Path(sumo.SUMO_HOME)
    os.environ.setdefault("SUMO_HOME", str(home))
    return home


def sumo_binary(gui: bool = False) -> str:
    """Path of ``sumo`` or ``sumo-gui`` from the eclipse-sumo package (PATH as fallback)."""
    name = "sumo-gui" if gui else "sumo"
    cand = sumo_home() / "bin" / name
    if cand.is_file():
        return str(cand)
    found = shutil.which(name)
    if found:
        return found
    raise SumoError(f"{name} not found in {sumo_home() / 'bin'} or on PATH")


#: SUMO's own outputs a run may ask for (``output.sumo``, ``--sumo-output``): the
#: option and the file it writes in the run directory.
SUMO_OUTPUTS: dict[str, tuple[str, str]] = {
    "fcd": ("--fcd-output", "fcd.xml"),
    "emission": ("--emission-output", "emission.xml"),
    "tripinfo": ("--tripinfo-output", "tripinfo.xml"),
    "summary": ("--summary-output", "summary.xml"),
}
assert tuple(SUMO_OUTPUTS) == get_args(SumoOutput), "output.sumo's Literal: SUMO_OUTPUTS"
#: The files that make a run directory a SUMO configuration of its own.
CONFIG_FILE = "run.sumocfg"
NETWORK_FILE = "network.net.xml"
ROUTE_FILE = "routes.rou.xml"
#: The section of each option in a ``.sumocfg`` (as SUMO's ``--save-configuration``
#: groups them; SUMO reads an option by its name whatever the section).
_CONFIG_SECTIONS = {
    "net-file": "input", "route-files": "input", "additional-files": "input",
    "begin": "time", "end": "time", "step-length": "time",
    "seed": "random_number",
}
#: sumo-gui's view that a run drives.
GUI_VIEW = "View #0"
#: sumo-gui's window, pixels: its first-run default (600 x 400) leaves the view a strip
#: of 590 x 156 pixels where the cars are a few pixels long; this fits 1280 x 800.
GUI_WINDOW_SIZE = (1200, 720)


def simulation_options(step_length_s: float, seed: int, end_s: float,
                       extra: Sequence[tuple[str, str]] = ()) -> list[tuple[str, str]]:
    """The options that define a run's simulation: ``run.sumocfg`` holds them.

    Collisions are only warned about (``collision.action warn``) so that they are
    reported by `getCollisions` and the vehicles stay, never teleported away;
    teleporting of jammed vehicles is off for the same reason.  ``end_s`` only
    matters to a replay of the configuration: a run steps SUMO itself.
    """
    return [
        ("end", repr(round(float(end_s), 3))),
        ("step-length", repr(float(step_length_s))),
        ("seed", str(int(seed))),
        ("collision.action", "warn"),
        ("collision.check-junctions", "true"),
        ("time-to-teleport", "-1"),
        ("default.speeddev", "0"),
        *extra,
    ]


def write_config(path: Path, options: Sequence[tuple[str, str]], *, comment: str = "",
                 net_file: str = NETWORK_FILE, route_file: str = ROUTE_FILE) -> Path:
    """Write a SUMO configuration file (``.sumocfg``): the network and route files
    (paths relative to the file, which is how SUMO reads them) and ``options``."""
    import xml.etree.ElementTree as ET

    root = ET.Element("configuration")
    if comment:
        lines = textwrap.wrap(comment, 84, break_on_hyphens=False)
        root.append(ET.Comment("\n" + "".join(f"    {line}\n" for line in lines) + "  "))
    sections: dict[str, ET.Element] = {}
    for name, value in [("net-file", net_file), ("route-files", route_file), *options]:
        section = _CONFIG_SECTIONS.get(name, "processing")
        if section not in sections:
            sections[section] = ET.SubElement(root, section)
        ET.SubElement(sections[section], name, value=value)
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


def sumo_command(
    config_file: Path,
    *,
    gui: bool = False,
    gui_delay_ms: float | None = None,
    outputs: Sequence[str] = (),
    output_dir: Path | None = None,
) -> list[str]:
    """The SUMO command line of a run (libsumo and traci): its configuration file, then
    what is not part of the simulation.

    SUMO's own warnings are shown from ``-v`` on, its step log from ``-vv``
    (`scenarios.config.settings`).  ``gui`` starts sumo-gui running in a window of
    `GUI_WINDOW_SIZE` and closes it at the end; ``gui_delay_ms`` is sumo-gui's
    ``--delay`` (sumo-gui 1.28 waits that many ms per simulated second: 1000 is real
    time).  ``outputs`` (keys of `SUMO_OUTPUTS`) are written into ``output_dir``
    (default: the configuration's directory); they are options of the command, not of
    the configuration file, so that a replay of that file never overwrites a run's
    outputs.
    """
    cmd = [
        sumo_binary(gui),
        "--configuration-file", str(config_file),
        "--no-step-log", "false" if settings.verbosity() >= settings.DEBUG else "true",
        "--no-warnings", "false" if settings.sumo_warnings() else "true",
        "--duration-log.disable", "true",
    ]
    if gui:
        cmd += ["--start", "true", "--quit-on-end", "true",
                "--window-size", ",".join(map(str, GUI_WINDOW_SIZE))]
        if gui_delay_ms is not None:
            cmd += ["--delay", repr(float(gui_delay_ms))]
    where = Path(config_file).parent if output_dir is None else output_dir
    for name in outputs:
        option, file_name = SUMO_OUTPUTS[name]
        cmd += [option, str(where / file_name)]
    return cmd


def check_display(field: str = "--gui") -> None:
    """`ConfigError` unless a display is there for sumo-gui (``DISPLAY`` or
    ``WAYLAND_DISPLAY``): checked before anything starts."""
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return
    raise ConfigError(field, os.environ.get("DISPLAY", ""),
                      "no display for sumo-gui (DISPLAY and WAYLAND_DISPLAY are unset): run "
                      "under a virtual X server, e.g. xvfb-run -a hev-acc run ... --gui")


def follow_in_gui(conn: Any, vehicle_id: str, span_m: float) -> None:
    """sumo-gui's view tracks ``vehicle_id``, zoomed so that its shorter side spans
    ``span_m`` metres.  Called once per run, over traci: tracking needs no further
    calls, so the steps do not get slower.

    sumo-gui's zoom is relative (100: the whole network); the visible boundary scales
    with its inverse, so the zoom that gives ``span_m`` is read off the current view.
    """
    gui = conn.gui
    gui.trackVehicle(GUI_VIEW, vehicle_id)
    (x0, y0), (x1, y1) = gui.getBoundary(GUI_VIEW)
    shorter = min(x1 - x0, y1 - y0)
    if shorter > 0 and span_m > 0:
        gui.setZoom(GUI_VIEW, gui.getZoom(GUI_VIEW) * shorter / span_m)


@contextlib.contextmanager
def session(cmd: list[str], use_traci: bool = False) -> Iterator[tuple[Any, list[int]]]:
    """A SUMO connection for the length of a block: ``(conn, held_signals)``.

    SIGINT, SIGTERM and SIGHUP are held for the whole session (see
    `signals_deferred`): a loop checks ``held_signals`` between steps and raises
    `StopRequested`; SUMO is closed (in step with the stream) before the held
    signals are delivered, so a signal never leaves a SUMO process or a half-read
    socket behind.
    """
    with signals_deferred() as held:
        conn = connect(cmd, use_traci=use_traci)
        try:
            yield conn, held
        finally:
            close(conn)


def call(conn: Any, domain: str, name: str) -> Any:
    """``conn.<domain>.<name>``, bound to libsumo's C function where there is one.

    libsumo's Python methods (``libsumo.vehicle.getSpeed``) are pass-through shims
    around ``libsumo._libsumo.vehicle_getSpeed``; calling the C function directly saves
    the shim, about 0.3 us of a 1 us getter (thousands of calls a step in a long
    string).  Only for the per-step calls whose shim adds nothing (``getLeader``'s shim
    maps "no leader" to None only in traci's legacy mode, which libsumo runs never
    use).  Over traci the connection's own method.
    """
    raw = getattr(getattr(conn, "_libsumo", None), f"{domain}_{name}", None)
    return raw if raw is not None else getattr(getattr(conn, domain), name)


def connect(cmd: list[str], use_traci: bool = False) -> Any:
    """Start SUMO and return a connection object with ``.vehicle``, ``.simulation``...

    With libsumo the module itself is the connection (one simulation per process);
    with traci a labelled connection is opened so that several can coexist.
    """
    sumo_home()
    if not use_traci:
        import libsumo

        try:
            libsumo.start(cmd)
        except Exception as exc:  # libsumo raises its own TraCIException / FatalTraCIError
            raise SumoError(f"SUMO failed to start: {one_line(exc)}") from None
        return libsumo
    import traci

    _LABEL_COUNTER[0] += 1
    label = f"hev-acc-{os.getpid()}-{_LABEL_COUNTER[0]}"
    try:
        # traci prints its connection retries (sumo-gui takes a second to open) on
        # Python's stdout: keep them out of the command's own output.
        with contextlib.redirect_stdout(io.StringIO()):
            traci.start(cmd, label=label, stdout=sys.stderr if "--verbose" in cmd else None)
    except Exception as exc:
        raise SumoError(f"SUMO failed to start: {one_line(exc)}") from None
    return traci.getConnection(label)


class StopRequested(KeyboardInterrupt):
    """Raised at a step boundary when a held signal asks the run to stop."""


@contextlib.contextmanager
def signals_deferred() -> Iterator[list[int]]:
    """Hold SIGINT, SIGTERM and SIGHUP until the block ends, then deliver them.

    Yields the list of held signals: a loop checks it at safe points (between SUMO
    steps) and raises `StopRequested` to end early.  Python runs signal handlers in
    the main thread, so a handler that only records the signal holds it whatever
    thread the kernel picked; at the end of the block the original handlers are back
    and each held signal is raised again (``hev-acc`` turns SIGTERM into an exit with
    status 143, Python's default SIGINT into `KeyboardInterrupt`).  Outside the main
    thread (where handlers cannot be set) nothing is held.
    """
    held: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield held
        return

    def hold(signum: int, _frame: Any) -> None:
        held.append(signum)

    old = {}
    for sig in DEFERRED_SIGNALS:
        current = signal.getsignal(sig)
        if current not in (signal.SIG_IGN, None):
            old[sig] = signal.signal(sig, hold)
    try:
        yield held
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        for signum in dict.fromkeys(held):
            signal.raise_signal(signum)


def close(conn: Any) -> None:
    """Close a connection, ignoring errors from an already dead SUMO.

    Over traci, a run interrupted inside a call (a signal in the middle of a socket
    read) leaves the stream out of step, and the close command may fail: the SUMO
    process is then ended here, so it never outlives the run.
    """
    with signals_deferred():
        try:
            conn.close()
            return
        except Exception:  # noqa: BLE001 - closing a dead simulation must not mask the cause
            pass
        # The stream is out of step: end SUMO first (it would report the lost peer on
        # its stderr otherwise), then drop the socket.
        proc = getattr(conn, "_process", None)
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        sock = getattr(conn, "_socket", None)
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.close()


def sumo_exceptions() -> tuple[type[BaseException], ...]:
    """Exception types SUMO raises from calls (libsumo's and traci's)."""
    types: list[type[BaseException]] = []
    try:
        import libsumo

        types.append(libsumo.TraCIException)
        fatal = getattr(libsumo, "FatalTraCIError", None)
        if isinstance(fatal, type):
            types.append(fatal)
    except ImportError:  # pragma: no cover
        pass
    try:
        import traci

        types += [traci.exceptions.TraCIException, traci.exceptions.FatalTraCIError]
    except ImportError:  # pragma: no cover
        pass
    return tuple(types) or (RuntimeError,)
