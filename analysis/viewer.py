"""Showing a run's recording: Rerun's native viewer, or Rerun's web viewer in a browser.

`view_main` starts ``rerun`` as a child process in a process group of its own, waits
until its servers accept connections, reports where they are, and waits for the child.
However it ends (the child exits, Ctrl-C, SIGTERM, SIGHUP, an error), the whole group is
stopped and waited for before `view_main` returns or raises: no ``rerun`` process is
left behind.  On Linux the child also gets SIGTERM should the parent die without
cleaning up (``SIGKILL``), through the kernel's parent-death signal.

Servers listen on ``127.0.0.1`` unless ``bind`` says otherwise (Rerun's own default,
``0.0.0.0``, shows the recording to the whole network).

The web viewer (``rerun --serve-web``) serves the viewer's page on port P and the
recording on a gRPC server on port P + 1; the page's URL names the second (``?url=
rerun+http://HOST:P+1/proxy``).  Measured with Rerun 0.41: its gRPC server spins a
CPU core at 100 % from the moment the input it serves has ended (rerun-io/rerun pull
request 10944 describes a loop that yields instead of waiting), which a file named on
its command line does at once.  So the recording goes to ``rerun`` on its standard
input, which stays open until the viewer is stopped: the server then idles at ~0 %.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import ipaddress
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any
from urllib.parse import quote

from acc_ctrl.errors import ConfigError, one_line

__all__ = [
    "DEFAULT_BIND",
    "DEFAULT_NATIVE_PORT",
    "DEFAULT_WEB_PORT",
    "ViewerError",
    "ViewerProcess",
    "check_bind",
    "display_available",
    "recording_path",
    "rerun_binary",
    "view_main",
    "web_viewer_url",
]

DEFAULT_BIND = "127.0.0.1"
#: Rerun's defaults: the web viewer's page, and the native viewer's own server.
DEFAULT_WEB_PORT = 9090
DEFAULT_NATIVE_PORT = 9876
#: How long the child may take to accept connections, s (the web viewer starts its
#: servers once the recording's first message has come in on its standard input).
READY_TIMEOUT_S = 60.0
#: How long the child may take to exit after SIGTERM before it gets SIGKILL, s.
STOP_TIMEOUT_S = 5.0
#: The web viewer's gRPC server keeps what it serves in memory, dropping the oldest
#: data beyond ``--server-memory-limit`` (default 1 GiB): a browser would get a
#: truncated recording.  It holds about 1.5 bytes per byte of file (measured), so the
#: limit is set to this many times the file's size, never below Rerun's default.
SERVER_MEMORY_PER_FILE_BYTE = 4
_MIN_SERVER_MEMORY_BYTES = 1 << 30

_DISPLAY_VARIABLES = ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")
_STOP_SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM",
                                                                      "SIGHUP")) if s)
_KILL = getattr(signal, "SIGKILL", signal.SIGTERM)
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
#: ``2026-01-01T00:00:00.000000Z  WARN target::path: message`` (Rerun's log lines)
_LOG_LINE = re.compile(r"^\S+Z\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s+\S+?: (.*)$")


class ViewerError(RuntimeError):
    """The ``rerun`` child failed: exited with an error, or never accepted connections."""


# ----------------------------------------------------------------------------- checks
def recording_path(run_dir: str | os.PathLike[str]) -> Path:
    """``run_dir/recording.rrd``; `ConfigError` naming ``dir`` if there is none."""
    rrd = Path(run_dir) / "recording.rrd"
    if not rrd.is_file():
        raise ConfigError("dir", str(run_dir), "has no recording.rrd (run without --no-recording)")
    return rrd


def display_available(env: Mapping[str, str] | None = None) -> bool:
    """Whether a native window can open: on Linux, DISPLAY or a Wayland variable is set.

    Other platforms always have a display.
    """
    if not sys.platform.startswith("linux"):
        return True
    env = os.environ if env is None else env
    return any(env.get(name) for name in _DISPLAY_VARIABLES)


def check_bind(bind: str) -> str:
    """``bind`` if it is an IP address this machine can listen on; else `ConfigError`."""
    try:
        addr = ipaddress.ip_address(bind)
    except ValueError:
        raise ConfigError("--bind", bind, "must be an IP address: 127.0.0.1 (this machine "
                          "only), 0.0.0.0 or :: (every interface), or one of this "
                          "machine's addresses") from None
    try:
        with socket.socket(_family(str(addr))) as s:
            s.bind((str(addr), 0))
    except OSError as exc:
        raise ConfigError("--bind", bind, "not an address of this machine"
                          if exc.errno == errno.EADDRNOTAVAIL else os.strerror(exc.errno or 0)
                          ) from None
    return str(addr)


def _check_port(port: int, highest: int, what: str) -> int:
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= highest:
        raise ConfigError("--port", port, f"must be an integer in 0..{highest} ({what}; "
                          "0 picks a free port)")
    return port


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in host else socket.AF_INET


def _is_wildcard(bind: str) -> bool:
    return ipaddress.ip_address(bind).is_unspecified


def _connect_host(bind: str) -> str:
    """Where this machine reaches a server bound to ``bind``."""
    if _is_wildcard(bind):
        return "::1" if ":" in bind else "127.0.0.1"
    return bind


def _primary_address() -> str:
    """This machine's address on its default route (no packet is sent), else 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: a route lookup only
            return str(s.getsockname()[0])
        except OSError:
            return "127.0.0.1"


def _url_host(bind: str) -> str:
    """The host part of a URL that reaches a server bound to ``bind``."""
    host = _primary_address() if _is_wildcard(bind) else bind
    return f"[{host}]" if ":" in host else host


def web_viewer_url(host: str, web_port: int, grpc_port: int) -> str:
    """The page of Rerun's web viewer that opens the recording served on ``grpc_port``.

    ``host`` as it goes into a URL (an IPv6 address in brackets).
    """
    source = quote(f"rerun+http://{host}:{grpc_port}/proxy", safe="")
    return f"http://{host}:{web_port}/?url={source}"


def _port_error(exc: OSError, port: int, taken: int, what: str) -> ConfigError:
    if exc.errno == errno.EADDRINUSE:
        return ConfigError("--port", port, f"port {taken} ({what}) is in use")
    if exc.errno == errno.EACCES:
        return ConfigError("--port", port, f"port {taken} ({what}): permission denied "
                           "(ports below 1024 need privileges)")
    return ConfigError("--port", port, f"port {taken} ({what}): {os.strerror(exc.errno or 0)}")


def _web_ports(bind: str, port: int) -> tuple[int, int]:
    """The web page's port and the gRPC server's (the next one), both free on ``bind``.

    ``port`` 0 picks two free ports.  Both are only checked here; a port taken in
    between is reported by ``rerun`` itself.
    """
    _check_port(port, 65534, "the web page's port; the recording's gRPC server takes the next")
    family = _family(bind)
    if port == 0:
        with socket.socket(family) as a, socket.socket(family) as b:
            a.bind((bind, 0))
            b.bind((bind, 0))
            return int(a.getsockname()[1]), int(b.getsockname()[1])
    for taken, what in ((port, "the web viewer's page"),
                        (port + 1, "the recording's gRPC server: --port + 1")):
        with socket.socket(family) as s:
            # as the server will: an old connection's TIME_WAIT does not block the port
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((bind, taken))
                s.listen(1)
            except OSError as exc:
                raise _port_error(exc, port, taken, what) from None
    return port, port + 1


def _free_port(bind: str) -> int:
    with socket.socket(_family(bind)) as s:
        s.bind((bind, 0))
        return int(s.getsockname()[1])


# ----------------------------------------------------------------------------- the child
def rerun_binary() -> str:
    """The ``rerun`` executable itself: the rerun-cli package's binary.

    The ``rerun`` script on PATH is a Python wrapper that starts this binary as its own
    child; starting the binary directly makes the child the server itself (one process
    to signal and to wait for).  Falls back to `analysis.recording.rerun_cli`.
    """
    try:
        import rerun_cli
    except ImportError:
        rerun_cli = None
    if rerun_cli is not None and rerun_cli.__file__ is not None:
        exe = Path(rerun_cli.__file__).with_name("rerun.exe" if os.name == "nt" else "rerun")
        if exe.is_file() and os.access(exe, os.X_OK):
            return str(exe)
    from analysis.recording import rerun_cli as wrapper

    return wrapper()


def _die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` that makes the kernel send SIGTERM to the child when we die.

    Linux only (``prctl(PR_SET_PDEATHSIG)``); None elsewhere.  Without it a parent
    killed with SIGKILL would leave the server running (and, its input closed,
    spinning a core).  Python runs it in the child between fork and exec, which is
    unsafe while other threads hold locks: `ViewerProcess` starts its own threads only
    after the child.
    """
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()
    pr_set_pdeathsig = 1

    def preexec() -> None:
        prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the call: nobody to wait for us
            os._exit(1)

    return preexec


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP for a block, then deliver the first one held.

    Stopping the child is not cut short by a second Ctrl-C.  Main thread only (where
    Python runs signal handlers); elsewhere a plain block.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    old: dict[int, Any] = {}
    for sig in _STOP_SIGNALS:
        current = signal.getsignal(sig)
        if current not in (signal.SIG_IGN, None):
            old[sig] = signal.signal(sig, lambda signum, _frame: held.append(signum))
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        if held:
            signal.raise_signal(held[0])


class ViewerProcess:
    """A ``rerun`` child in a process group of its own, stopped with its whole group.

    Parameters
    ----------
    argv : sequence of str
        The command line.
    feed : path-like, optional
        A file copied to the child's standard input, which then stays open until
        `stop` (see the module's note on Rerun's gRPC server); without it the child's
        input is ``/dev/null``.
    log : callable, optional
        Called with each line the child prints (stdout and stderr, colour codes
        removed); the last lines are kept for `failure` either way.

    Use it as a context manager: leaving the block stops the child.
    """

    def __init__(self, argv: Sequence[str], *, feed: str | os.PathLike[str] | None = None,
                 log: Callable[[str], None] | None = None) -> None:
        self._lines: collections.deque[str] = collections.deque(maxlen=200)
        self._log = log
        self._feed_path = None if feed is None else Path(feed)
        self.argv = list(argv)
        self.proc = subprocess.Popen(
            self.argv, stdin=subprocess.PIPE if feed is not None else subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
            preexec_fn=_die_with_parent())
        self._reader = threading.Thread(target=self._read, name="rerun-output", daemon=True)
        self._reader.start()
        self._feeder: threading.Thread | None = None
        if feed is not None:
            self._feeder = threading.Thread(target=self._feed, args=(self._feed_path,),
                                            name="rerun-input", daemon=True)
            self._feeder.start()

    @property
    def pid(self) -> int:
        """The child's pid, also its process group's id."""
        return int(self.proc.pid)

    def _read(self) -> None:
        out = self.proc.stdout
        assert out is not None
        for raw in iter(out.readline, b""):
            line = _ANSI.sub("", raw.decode(errors="replace")).rstrip()
            if not line:
                continue
            self._lines.append(line)
            if self._log is not None:
                self._log(line)

    def _feed(self, path: Path) -> None:
        stdin: IO[bytes] | None = self.proc.stdin
        assert stdin is not None
        try:
            with path.open("rb") as f:
                shutil.copyfileobj(f, stdin, 1 << 20)
            stdin.flush()
        except (OSError, ValueError):  # the child ended or was stopped: its exit says why
            pass

    def __enter__(self) -> ViewerProcess:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def wait_listening(self, host: str, ports: Sequence[int], timeout_s: float) -> None:
        """Return once ``host`` accepts connections on every port of ``ports``.

        Raises `ViewerError` if the child exits first (with its last words) or the
        time runs out.
        """
        deadline = time.monotonic() + timeout_s
        waiting = list(ports)
        while waiting:
            if self._exited(0.0):
                raise ViewerError(self.failure(self.wait()))
            try:
                with socket.create_connection((host, waiting[0]), timeout=0.5):
                    waiting.pop(0)
                    continue
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise ViewerError(f"rerun did not accept connections on {host} port "
                                  f"{waiting[0]} within {timeout_s:g} s")
            time.sleep(0.05)

    def _exited(self, timeout_s: float | None) -> bool:
        """Whether the child has exited, waiting up to ``timeout_s`` (None: until it has).

        The child is left unreaped (``waitid`` with ``WNOWAIT``): until `wait` reaps
        it, its pid and its group's id cannot pass to another process, so signalling
        the group reaches nobody else.
        """
        if self.proc.returncode is not None:
            return True
        if not hasattr(os, "waitid"):  # no waitid (Windows): Popen's own wait, which reaps
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                return False
            return True
        flags = os.WEXITED | os.WNOWAIT
        try:
            if timeout_s is None:
                os.waitid(os.P_PID, self.pid, flags)
                return True
            deadline = time.monotonic() + timeout_s
            while os.waitid(os.P_PID, self.pid, flags | os.WNOHANG) is None:
                if time.monotonic() >= deadline:
                    return False
                time.sleep(0.02)
        except ChildProcessError:  # reaped already
            pass
        return True

    def wait(self) -> int:
        """Wait for the child to exit, then stop what it left in its group; its exit
        status (negative: ended by that signal)."""
        self._exited(None)
        if self.proc.returncode is None:
            self._signal_group(_KILL)
        return int(self.proc.wait())

    def failure(self, status: int) -> str:
        """One line: how the child ended and the gist of what it printed last."""
        self._reader.join(timeout=2.0)
        if status < 0:
            try:
                how = f"rerun ended by {signal.Signals(-status).name}"
            except ValueError:
                how = f"rerun ended by signal {-status}"
        else:
            how = f"rerun exited with status {status}"
        gist = _gist(list(self._lines))
        if self._feed_path is not None and gist.startswith("stdin: "):
            gist = f"{self._feed_path}: {gist[len('stdin: '):]}"  # what rerun read there
        return one_line(f"{how}: {gist}" if gist else how)

    def stop(self) -> None:
        """SIGTERM to the child's group, SIGKILL after `STOP_TIMEOUT_S`; waits for it.

        Returns once the child is reaped and nothing is left in its group.  Safe to
        call twice.
        """
        with _signals_held():
            if not self._exited(0.0):
                self._signal_group(signal.SIGTERM)
                if not self._exited(STOP_TIMEOUT_S):
                    self._signal_group(_KILL)
            self.wait()  # reaps it, after stopping what it left in its group
            if self.proc.stdin is not None:
                with contextlib.suppress(OSError, ValueError):
                    self.proc.stdin.close()
            if self._feeder is not None:
                self._feeder.join(timeout=2.0)
            self._reader.join(timeout=2.0)
            if self.proc.stdout is not None:
                self.proc.stdout.close()

    def _signal_group(self, sig: int) -> None:
        if not hasattr(os, "killpg"):  # no process groups (Windows): the child alone
            if self.proc.poll() is None:
                self.proc.kill()
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, sig)


def _gist(lines: Sequence[str]) -> str:
    """What matters in a failed child's output: its ``Error:`` line, else its last
    warning or error message, else its last line."""
    for line in reversed(lines):
        if line.lower().startswith("error:"):
            return line.split(":", 1)[1].strip()
    for line in reversed(lines):
        m = _LOG_LINE.match(line)
        if m and m.group(1) in ("WARN", "ERROR"):
            return m.group(2)
    return lines[-1] if lines else ""


# ----------------------------------------------------------------------------- commands
def _web_command(rrd: Path, bind: str, web_port: int, grpc_port: int) -> list[str]:
    argv = [rerun_binary(), "--serve-web", "--bind", bind,
            "--web-viewer-port", str(web_port), "--port", str(grpc_port),
            "--server-memory-limit",
            f"{max(_MIN_SERVER_MEMORY_BYTES, SERVER_MEMORY_PER_FILE_BYTE * rrd.stat().st_size)}B"]
    # The gRPC server answers pages from localhost and 127.0.0.1 only (CORS); a page
    # reached under another address needs its origin allowed.
    if bind != "127.0.0.1":
        host = "*" if _is_wildcard(bind) else _url_host(bind)
        argv += ["--cors-allow-origin", f"http://{host}:{web_port}"]
    return [*argv, "-"]  # the recording comes on standard input


def view_main(
    run_dir: str | os.PathLike[str],
    *,
    web: bool = False,
    port: int | None = None,
    bind: str = DEFAULT_BIND,
    log: Callable[[str], None] | None = None,
    on_ready: Callable[[str], None] | None = None,
    env: Mapping[str, str] | None = None,
) -> int:
    """Show ``run_dir/recording.rrd`` in the Rerun viewer until it ends (blocking).

    Parameters
    ----------
    run_dir : path-like
        An output directory of ``hev-acc run``.
    web : bool
        Serve Rerun's web viewer (``rerun --serve-web``) instead of opening the native
        viewer; runs until stopped (a signal, or the process ending).
    port : int, optional
        With ``web``: the web page's port P; the recording's gRPC server takes P + 1;
        0 picks two free ports (default `DEFAULT_WEB_PORT`).  Native: the viewer's
        own server (default `DEFAULT_NATIVE_PORT`; if a Rerun viewer already listens
        there, Rerun hands it the recording and exits).
    bind : str
        IP address the servers listen on (``0.0.0.0`` or ``::``: every interface).
    log : callable, optional
        Called with each line ``rerun`` prints (default: kept for error reports only).
    on_ready : callable, optional
        Called once the servers accept connections, with the web viewer's URL
        (``web``) or a line naming the native viewer.
    env : mapping, optional
        The environment whose display variables decide whether a native viewer can
        open (default: ``os.environ``).

    Returns
    -------
    int
        0 when ``rerun`` ended by itself without error (the native window closed).

    Raises
    ------
    ConfigError
        No recording, a bad ``bind`` or ``port``, a port in use; natively, no display
        (Linux without DISPLAY, WAYLAND_DISPLAY or WAYLAND_SOCKET).  Nothing started.
    ViewerError
        ``rerun`` failed or did not start listening (one line, its own words).
    KeyboardInterrupt, BaseException
        A signal handler's exception, after the child's whole group has been stopped.
    """
    rrd = recording_path(run_dir)
    if not web and not display_available(env):
        raise ConfigError("DISPLAY", "", "no display for the native viewer (DISPLAY, "
                          "WAYLAND_DISPLAY and WAYLAND_SOCKET are unset); use --web to "
                          "serve it to a browser")
    bind = check_bind(bind)
    if web:
        web_port, grpc_port = _web_ports(bind, DEFAULT_WEB_PORT if port is None else port)
        argv, feed, ports = _web_command(rrd, bind, web_port, grpc_port), rrd, [web_port,
                                                                                grpc_port]
    else:
        own = DEFAULT_NATIVE_PORT if port is None else _check_port(port, 65535,
                                                                   "the viewer's server")
        own = own or _free_port(bind)
        argv, feed, ports = [rerun_binary(), "--bind", bind, "--port", str(own), str(rrd)], \
            None, [own]
    with ViewerProcess(argv, feed=feed, log=log) as viewer:
        viewer.wait_listening(_connect_host(bind), ports, READY_TIMEOUT_S)
        if on_ready is not None:
            on_ready(web_viewer_url(_url_host(bind), *ports) if web else
                     f"Rerun viewer (pid {viewer.pid}) on {rrd}, its server on "
                     f"{_url_host(bind)}:{ports[0]}")
        status = viewer.wait()
        if status != 0:
            raise ViewerError(viewer.failure(status))
    return 0
