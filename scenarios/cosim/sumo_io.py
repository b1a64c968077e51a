"""The one adapter between hev-acc and SUMO.

Chooses libsumo (in-process, headless, the default) or traci (a socket to ``sumo`` or
``sumo-gui``) in one place, builds the SUMO command line in one function, and
normalises the few calls whose results differ between the two (``getLeader``).
Nothing is imported at module import time, so physics code and its tests never need
SUMO.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from acc_ctrl.errors import one_line
from scenarios.config import settings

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


def sumo_command(
    net_file: Path,
    route_file: Path,
    step_length_s: float,
    seed: int,
    gui: bool = False,
    extra: list[str] | None = None,
) -> list[str]:
    """The SUMO command line shared by libsumo and traci runs.

    Collisions are only warned about (``--collision.action warn``) so that they are
    reported by `getCollisions` and the vehicles stay, never teleported away;
    teleporting of jammed vehicles is off for the same reason.  SUMO's own warnings
    are shown from ``-v`` on, its step log from ``-vv`` (`scenarios.config.settings`).
    """
    cmd = [
        sumo_binary(gui),
        "--net-file", str(net_file),
        "--route-files", str(route_file),
        "--step-length", repr(float(step_length_s)),
        "--seed", str(int(seed)),
        "--collision.action", "warn",
        "--collision.check-junctions", "true",
        "--time-to-teleport", "-1",
        "--no-step-log", "false" if settings.verbosity() >= settings.DEBUG else "true",
        "--no-warnings", "false" if settings.sumo_warnings() else "true",
        "--duration-log.disable", "true",
        "--default.speeddev", "0",
    ]
    if gui:
        cmd += ["--start", "true", "--quit-on-end", "true"]
    if extra:
        cmd += extra
    return cmd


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
