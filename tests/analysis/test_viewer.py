"""``hev-acc view``: Rerun's web viewer in a real browser, binding, signals, bad input.

Every test runs the real ``rerun`` binary.  The browser test starts ``hev-acc view DIR
--web`` as a user would and opens the printed URL in headless Chromium (Debian's
``chromium``, driven by playwright).  Rerun 0.41's web viewer draws everything into one
canvas with egui: the page's DOM holds the canvas and a hidden text input only (its aria
snapshot is ``- textbox``).  What the viewer shows is read from the viewer itself: its
``WebHandle`` answers egui's inspection protocol (``inspect``: MessagePack requests and
replies, as the ``egui_inspection`` crate defines them), and ``GetTree`` returns the
AccessKit tree of the live UI: every label of the streams panel, and each view's pane
with its name and its bounds on the screen.

Processes are found through ``/proc`` (Linux): the ``rerun`` child of ``hev-acc``, its
process group, and the sockets listening on a port.
"""

from __future__ import annotations

import ipaddress
import os
import re
import selectors
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlsplit

import numpy as np
import pandas as pd
import pytest
from rerun.blueprint.components import ContainerKind

from analysis.recording import read_recording_summary, write_recording
from scenarios import cli

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="processes and sockets are read from /proc")

REPO = Path(__file__).resolve().parents[2]
#: The browser test's screenshot is kept here (git-ignored), for a person or CI to look at.
ARTIFACTS = REPO / "test-artifacts"
#: Headless Chromium renders WebGL with SwiftShader (no GPU here).
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
                 "--disable-background-networking"]
#: Before the page's scripts run: keep the viewer's WebHandle where the test can call it.
#: ``wasm_bindgen`` is the global that the viewer's ``re_viewer.js`` defines; the page
#: makes its one handle and calls ``start`` on it.
KEEP_HANDLE = """
(() => {
  const poll = setInterval(() => {
    if (typeof wasm_bindgen !== "undefined" && wasm_bindgen.WebHandle) {
      clearInterval(poll);
      const start = wasm_bindgen.WebHandle.prototype.start;
      wasm_bindgen.WebHandle.prototype.start = function (canvas) {
        window.__rerunHandle = this;
        return start.call(this, canvas);
      };
    }
  }, 1);
})();
"""
STEPS, DT_S = 300, 0.1


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run directory whose recording holds a lead and two egos on a 2 km road."""
    t = np.arange(STEPS) * DT_S
    frames = []
    for k, (vid, role) in enumerate([("lead", "lead"), ("ego0", "ego"), ("ego1", "ego")]):
        x = 300.0 - 35.0 * k + 20.0 * t
        frames.append(pd.DataFrame({
            "time_s": t, "vehicle": vid, "role": role, "x_m": x, "y_m": 0.0, "z_m": 0.01 * x,
            "speed_mps": 20.0 + np.sin(t + k), "desired_speed_mps": 22.0,
            "gap_m": 30.0 + np.cos(t) if k else np.nan,
            "desired_gap_m": 32.0 if k else np.nan,
            "accel_mps2": np.cos(t + k), "control_u": 0.1 * np.sin(t) if k else np.nan,
        }))
    road = np.column_stack([np.linspace(0, 2000, 41), np.zeros(41), np.linspace(0, 20, 41)])
    out = tmp_path_factory.mktemp("view")
    write_recording(out / "recording.rrd", pd.concat(frames, ignore_index=True), road,
                    recording_name="view-test")
    return out


# ----------------------------------------------------------------------------- helpers
def _env(drop: tuple[str, ...] = ()) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "HEV_ACC_VERBOSITY" and k not in drop}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _start(*argv: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    """``hev-acc ARGV`` as its own process."""
    return subprocess.Popen([sys.executable, "-m", "scenarios.cli", *argv], cwd=REPO,
                            env=env or _env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _first_line(proc: subprocess.Popen[str], timeout_s: float = 60.0) -> str:
    """The first line ``proc`` prints on stdout (fails with its stderr if none comes)."""
    assert proc.stdout is not None
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        ready = sel.select(timeout_s)
    line = proc.stdout.readline() if ready else ""
    if not line:
        proc.kill()
        _, err = proc.communicate()
        pytest.fail(f"no line on stdout within {timeout_s} s (exit {proc.returncode}): {err}")
    return line.rstrip("\n")


def _children(pid: int) -> list[int]:
    """Pids of the processes whose parent is ``pid``."""
    kids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            kids.append(int(entry.name))
    return kids


def _rerun_child(pid: int) -> int:
    """The one ``rerun`` child of ``hev-acc`` (started before the URL is printed)."""
    kids = []
    for kid in _children(pid):
        try:
            if Path(f"/proc/{kid}/comm").read_text().strip() == "rerun":
                kids.append(kid)
        except OSError:
            continue
    assert len(kids) == 1, f"rerun children of {pid}: {kids}"
    return kids[0]


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _listening(port: int) -> set[str]:
    """Addresses with a socket listening on TCP ``port`` (``/proc/net/tcp`` and ``tcp6``)."""
    found = set()
    for table in ("tcp", "tcp6"):
        path = Path("/proc/net") / table
        if not path.exists():
            continue
        for row in path.read_text().splitlines()[1:]:
            local, state = row.split()[1], row.split()[3]
            addr_hex, port_hex = local.split(":")
            if state != "0A" or int(port_hex, 16) != port:  # 0A: LISTEN
                continue
            raw = bytes.fromhex(addr_hex)  # 32-bit words in host (little-endian) order
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            found.add(str(ipaddress.ip_address(raw)))
    return found


def _ports(url: str) -> tuple[str, int, int]:
    """Host, web port and gRPC port of the web viewer's URL."""
    page = urlsplit(url)
    source = urlsplit(unquote(parse_qs(page.query)["url"][0]))
    assert source.scheme == "rerun+http" and source.path == "/proxy", url
    assert source.hostname == page.hostname, url
    assert page.hostname is not None and page.port and source.port
    return page.hostname, page.port, source.port


def _primary_address() -> str | None:
    """This machine's address on its default route, None without one."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))
        except OSError:
            return None
        addr = str(s.getsockname()[0])
    return None if ipaddress.ip_address(addr).is_loopback else addr


def _stop(proc: subprocess.Popen[str], sig: signal.Signals, rerun: int, ports: list[int]) -> None:
    """Signal ``hev-acc``: it exits 128 + N with one line, its rerun and ports gone."""
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    word = "interrupted" if sig == signal.SIGINT else "terminated"
    assert proc.returncode == 128 + sig, err
    assert err.splitlines() == [f"hev-acc: {word} ({sig.name})"]
    assert not _group_alive(rerun), "a rerun process outlived hev-acc"
    for port in ports:
        assert not _listening(port), f"port {port} still open"


class _Started:
    """The ``hev-acc`` processes a test starts and their ``rerun`` children."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[str]] = []
        self.reruns: list[int] = []

    def __call__(self, *argv: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
        proc = _start(*argv, env=env)
        self.procs.append(proc)
        return proc

    def rerun(self, proc: subprocess.Popen[str]) -> int:
        """The one ``rerun`` child of ``proc``."""
        pid = _rerun_child(proc.pid)
        self.reruns.append(pid)
        return pid

    def close(self) -> None:
        """However the test ended, nothing of it keeps running."""
        for proc in self.procs:
            if proc.poll() is None:
                self.reruns += _children(proc.pid)
                proc.kill()
                proc.communicate()
        for pid in self.reruns:
            if _group_alive(pid):
                os.killpg(pid, signal.SIGKILL)


@pytest.fixture
def hev_acc() -> Iterator[_Started]:
    """Starts ``hev-acc ARGV`` (``hev_acc("view", dir)``); stops all of it afterwards."""
    started = _Started()
    yield started
    started.close()


# ----------------------------------------------------------------------------- the browser
def _ui_tree(page: object) -> tuple[float, list[tuple[str, dict]]]:
    """``(pixels_per_point, [(role, properties)])`` of the viewer's AccessKit tree."""
    import msgpack

    raw = page.evaluate(  # type: ignore[attr-defined]
        "async (req) => Array.from(await window.__rerunHandle.inspect(new Uint8Array(req)))",
        list(msgpack.packb("GetTree")))
    # Response::Tree {step, pixels_per_point, accesskit: Option<TreeUpdate>}, as arrays;
    # TreeUpdate's first field: [(NodeId, Node)], a Node: [role, ..., {properties}]
    _step, ppp, update = msgpack.unpackb(bytes(raw), strict_map_key=False)["Tree"]
    nodes = update[0] if update else []
    return float(ppp), [(str(node[0]), node[-1]) for _, node in nodes
                        if isinstance(node, list) and isinstance(node[-1], dict)]


#: Rerun's container kind of a tab container (``rerun.blueprint.components.ContainerKind``).
TABS = int(ContainerKind.Tabs.value)


def _blueprint_views(rrd: Path) -> set[str]:
    """The names of the views the recording's blueprint puts on screen.

    From the viewport's root container down; of a tab container only its active tab
    (the first where none is set), as the viewer shows it.
    """
    import uuid

    from analysis.recording import read_blueprint

    bp = read_blueprint(rrd)
    root = bp.get("viewport", {}).get("ViewportBlueprint:root_container")
    if not root:
        return set()
    names: set[str] = set()
    if isinstance(root[0], list):  # one instance of 16 bytes
        root = root[0]
    todo = [f"container/{uuid.UUID(bytes=bytes(root))}"]
    while todo:
        node = bp.get(todo.pop(), {})
        if "ViewBlueprint:display_name" in node:
            names.update(node["ViewBlueprint:display_name"] or [])
            continue
        contents = list(node.get("ContainerBlueprint:contents") or [])
        if node.get("ContainerBlueprint:container_kind") == [TABS] and contents:
            contents = list(node.get("ContainerBlueprint:active_tab") or contents[:1])
        todo += contents
    return names


def _offline(host: str) -> Callable[[object], None]:
    """Answer requests to any other host with an empty 204.

    The viewer's page asks the internet for a web font, Rerun's analytics, its latest
    release and its list of examples; offline (as tests run) each would fail with a
    console error that says nothing about hev-acc.  Answered empty, they fail quietly,
    and the test neither needs the network nor reports to anybody.
    """
    def route(r: object) -> None:
        if urlsplit(r.request.url).hostname == host:  # type: ignore[attr-defined]
            r.continue_()  # type: ignore[attr-defined]
        else:
            r.fulfill(status=204, body="")  # type: ignore[attr-defined]
    return route


def test_web_viewer_shows_the_recording_in_a_real_browser(
        run_dir: Path, tmp_path: Path, hev_acc: _Started,
        require_or_skip: Callable[[str, str], str]) -> None:
    """``view --web``: the page loads the recording with its blueprint; SIGTERM ends all.

    Checked: the streams panel lists ``vehicles/`` (``ego/``, ``lead/``) and ``world/``;
    each view of the blueprint is a pane that draws data (coloured pixels in its bounds
    on the screenshot); the viewer holds every row of the file; no console error;
    SIGTERM stops hev-acc and its rerun.
    """
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    chromium = require_or_skip("chromium", "the browser test of hev-acc view --web")
    rrd = run_dir / "recording.rrd"
    views = _blueprint_views(rrd)
    assert views, "the recording has no blueprint views"
    proc = hev_acc("view", str(run_dir), "--web", "--port", "0")
    url = _first_line(proc)
    host, web_port, grpc_port = _ports(url)
    assert host == "127.0.0.1"
    rerun = hev_acc.rerun(proc)
    errors: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
            page.route("**/*", _offline(host))
            page.add_init_script(KEEP_HANDLE)
            page.goto(url)
            page.wait_for_selector("#the_canvas_id.visible", state="attached",
                                   timeout=60_000)
            want = {"vehicles/", "ego/", "lead/", "world/"}
            deadline = time.monotonic() + 60
            while True:
                try:
                    ppp, nodes = _ui_tree(page)
                except PlaywrightError:  # between frames the viewer may not answer yet
                    ppp, nodes = 1.0, []
                labels = {p.get("label") for _, p in nodes}
                panes = {p.get("label"): p["bounds"] for role, p in nodes
                         if role == "pane" and "bounds" in p}
                if (want <= labels and views <= set(panes)) or time.monotonic() > deadline:
                    break
                time.sleep(0.5)
            ARTIFACTS.mkdir(exist_ok=True)
            shot_path = ARTIFACTS / "view_web.png"
            page.screenshot(path=str(shot_path))
            assert not errors, errors
            assert want <= labels, f"streams panel: {sorted(map(str, labels))}"
            assert views <= set(panes), f"views {sorted(views)}, panes {sorted(panes)}"
            saved = bytes(page.evaluate("Array.from(window.__rerunHandle.save_recording())"))
        finally:
            browser.close()

    import matplotlib.image

    shot = matplotlib.image.imread(shot_path)[..., :3]  # floats in [0, 1]
    for name in sorted(views):  # each view draws its data: series lines, vehicles
        x0, y0, x1, y1 = (int(round(v * ppp)) for v in panes[name])
        pane = shot[y0:y1, x0:x1].reshape(-1, 3)
        # the viewer's own chrome is grey; what a view draws of the data is coloured
        coloured = int(((pane.max(axis=1) - pane.min(axis=1)) > 0.25).sum())
        assert coloured > 50, (f"view {name!r} at {panes[name]} shows no data: "
                               f"{coloured} coloured pixels (screenshot {shot_path})")

    (tmp_path / "seen.rrd").write_bytes(saved)  # what the viewer holds, as a file
    seen = read_recording_summary(tmp_path / "seen.rrd")["entities"]
    held = read_recording_summary(rrd)["entities"]
    assert {e: seen.get(e, {}).get("rows") for e in held} == \
        {e: held[e]["rows"] for e in held}

    _stop(proc, signal.SIGTERM, rerun, [web_port, grpc_port])


# ----------------------------------------------------------------------------- processes
@pytest.mark.parametrize(("bind", "sig"), [(None, signal.SIGINT), ("0.0.0.0", signal.SIGHUP)],
                         ids=["default-SIGINT", "0.0.0.0-SIGHUP"])
def test_web_listens_on_loopback_unless_bind_says_otherwise(
        run_dir: Path, bind: str | None, sig: signal.Signals, hev_acc: _Started) -> None:
    """127.0.0.1 only by default; ``--bind 0.0.0.0`` every interface, with a URL and a
    CORS answer that work from another machine.  Ctrl-C and SIGHUP stop everything."""
    proc = hev_acc("view", str(run_dir), "--web", "--port", "0",
                   *(["--bind", bind] if bind else []))
    url = _first_line(proc)
    host, web_port, grpc_port = _ports(url)
    rerun = hev_acc.rerun(proc)
    outside = _primary_address()
    for port in (web_port, grpc_port):
        assert _listening(port) == {bind or "127.0.0.1"}, port
    if bind is None:
        assert host == "127.0.0.1"
        if outside:  # the machine's own network address does not answer
            with pytest.raises(OSError), socket.create_connection((outside, web_port), 2):
                pass
    elif outside:
        assert host == outside  # a URL another machine can open
        with urllib.request.urlopen(f"http://{outside}:{web_port}/", timeout=10) as page:
            assert b"Rerun" in page.read()
        # the page's origin may fetch the recording from the gRPC server (CORS)
        preflight = urllib.request.Request(
            f"http://{outside}:{grpc_port}/rerun.sdk_comms.v1alpha1.MessageProxyService"
            "/ReadMessages", method="OPTIONS",
            headers={"Origin": f"http://{host}:{web_port}",
                     "Access-Control-Request-Method": "POST"})
        with urllib.request.urlopen(preflight, timeout=10) as answer:
            allowed = answer.headers.get("Access-Control-Allow-Origin")
        assert allowed == f"http://{host}:{web_port}"
    _stop(proc, sig, rerun, [web_port, grpc_port])


def _cpu_seconds(pid: int) -> float:
    """CPU time (user + system) that process ``pid`` has used, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_an_idle_server_and_a_killed_hev_acc(run_dir: Path, hev_acc: _Started) -> None:
    """The idle server uses no CPU; SIGKILL leaves no time to clean up, and the kernel's
    parent-death signal stops rerun all the same."""
    proc = hev_acc("view", str(run_dir), "--web", "--port", "0")
    _, web_port, grpc_port = _ports(_first_line(proc))
    rerun = hev_acc.rerun(proc)
    # idle, the server sleeps (given the file as an argument it would spin a core)
    time.sleep(0.5)
    busy = _cpu_seconds(rerun)
    time.sleep(2.0)
    assert _cpu_seconds(rerun) - busy < 0.5, "the idle rerun server keeps a core busy"
    proc.kill()
    proc.communicate()
    deadline = time.monotonic() + 10
    while _group_alive(rerun) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _group_alive(rerun), "rerun outlived a SIGKILLed hev-acc"
    assert not _listening(web_port) and not _listening(grpc_port)


def test_a_failing_rerun_is_one_line_and_exit_1(tmp_path: Path, hev_acc: _Started) -> None:
    """rerun refuses a file that is no recording: its reason in one line, exit 1."""
    (tmp_path / "recording.rrd").write_bytes(b"RRF2" + bytes(60))
    proc = hev_acc("view", str(tmp_path), "--web", "--port", "0")
    out, err = proc.communicate(timeout=60)
    assert (proc.returncode, out) == (1, "")
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"hev-acc: failed: rerun exited with status 1: "
                          f"{tmp_path / 'recording.rrd'}: "), err


def test_without_a_display_the_native_viewer_is_refused(
        run_dir: Path, hev_acc: _Started) -> None:
    """No DISPLAY, WAYLAND_DISPLAY nor WAYLAND_SOCKET: one line suggesting --web, exit 2,
    and no rerun started (it would fail with a winit error after saying it started)."""
    proc = hev_acc("view", str(run_dir),
                   env=_env(drop=("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")))
    out, err = proc.communicate(timeout=60)
    assert (proc.returncode, out) == (2, "")
    assert len(err.splitlines()) == 1 and err.startswith("hev-acc: error: DISPLAY: ")
    assert "no display" in err and "use --web" in err
    started = [p for p in Path("/proc").glob("[0-9]*")
               if str(run_dir).encode() in _read(p / "cmdline")]
    assert not started


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError:
        return b""


def test_the_native_viewer_listens_on_loopback(
        run_dir: Path, hev_acc: _Started, require_or_skip: Callable[[str, str], str]) -> None:
    """Under an X server, ``-v`` shows rerun's own log: its server on 127.0.0.1.

    Whether the window then opens depends on the graphics (Xvfb's software GL lacks a
    texture format the 0.41 viewer needs): it either runs until SIGTERM, or fails with
    its reason in one line, exit 1.  Both are checked.
    """
    xvfb = require_or_skip("Xvfb", "the native viewer needs an X server")
    read_fd, write_fd = os.pipe()
    server = subprocess.Popen([xvfb, "-displayfd", str(write_fd), "-nolisten", "tcp"],
                              pass_fds=[write_fd], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    os.close(write_fd)
    try:
        with os.fdopen(read_fd) as display:
            number = display.readline().strip()
        assert number.isdigit(), "Xvfb did not report its display"
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        env = _env(drop=("WAYLAND_DISPLAY", "WAYLAND_SOCKET"))
        env["DISPLAY"] = f":{number}"
        proc = hev_acc("-v", "view", str(run_dir), "--port", str(port), env=env)
        assert proc.stderr is not None
        lines: list[str] = []
        with selectors.DefaultSelector() as sel:  # rerun's log, up to its server's address
            sel.register(proc.stderr, selectors.EVENT_READ)
            deadline = time.monotonic() + 60
            while not any("Listening for gRPC connections on" in ln for ln in lines):
                left = deadline - time.monotonic()
                line = proc.stderr.readline() if left > 0 and sel.select(left) else ""
                if not line:
                    break
                lines.append(line.rstrip("\n"))
        listening = [ln for ln in lines if "Listening for gRPC connections on" in ln]
        assert listening, "\n".join(lines)
        assert re.search(rf"Listening for gRPC connections on 127\.0\.0\.1:{port}\b",
                         listening[0]), listening[0]
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:  # the viewer runs: its server is loopback only
            assert _listening(port) == {"127.0.0.1"}
            proc.send_signal(signal.SIGTERM)
        _, rest = proc.communicate(timeout=30)
        if proc.returncode == 1:  # the window could not open: why, in one line
            last = (lines + rest.splitlines())[-1]
            assert last.startswith("hev-acc: failed: rerun exited with status 1: "), last
        else:
            assert proc.returncode == 128 + signal.SIGTERM, rest
        assert not _listening(port)
    finally:
        server.terminate()
        server.wait(timeout=10)


# ----------------------------------------------------------------------------- bad input
def _call(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(("args", "start"), [
    (["--bind", "nonsense"], "hev-acc: error: --bind: 'nonsense': must be an IP address"),
    (["--bind", "203.0.113.7"], "hev-acc: error: --bind: '203.0.113.7': not an address of"),
    (["--port", "70000"], "hev-acc: error: --port: 70000: must be an integer in 0..65534"),
    (["--port", "65535"], "hev-acc: error: --port: 65535: must be an integer in 0..65534"),
    (["--port", "-1"], "hev-acc: error: --port: -1: must be an integer in 0..65534"),
    (["--port", "abc"], "hev-acc: error: argument --port: invalid int value: 'abc'"),
])
def test_bad_bind_or_port_is_one_line_naming_the_flag(
        run_dir: Path, args: list[str], start: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _call(["view", str(run_dir), "--web", *args], capsys)
    assert (code, out) == (2, "")
    assert len(err.splitlines()) == 1 and err.startswith(start), err
    assert not [k for k in _children(os.getpid()) if _read(Path(f"/proc/{k}/comm")) == b"rerun\n"]


def _listener(free_neighbour: int) -> tuple[socket.socket, int]:
    """A socket listening on a port of 127.0.0.1 whose port + ``free_neighbour`` is free."""
    for _ in range(50):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with socket.socket() as probe:
            try:
                probe.bind(("127.0.0.1", port + free_neighbour))
            except OSError:
                s.close()
                continue
        s.listen(1)
        return s, port
    pytest.fail("no port with a free neighbour")


@pytest.mark.parametrize("taken", [0, 1], ids=["page", "grpc"])
def test_a_port_in_use_is_one_line_naming_port(
        run_dir: Path, taken: int, capsys: pytest.CaptureFixture[str]) -> None:
    """The page's port P or the gRPC server's P + 1 already taken: exit 2, nothing started."""
    other, busy = _listener(free_neighbour=1 if taken == 0 else -1)
    with other:
        port = busy - taken
        code, out, err = _call(["view", str(run_dir), "--web", "--port", str(port)], capsys)
    what = "the web viewer's page" if taken == 0 else "the recording's gRPC server: --port + 1"
    assert (code, out) == (2, "")
    assert err == f"hev-acc: error: --port: {port}: port {busy} ({what}) is in use\n"


@pytest.mark.parametrize("web", [[], ["--web"]], ids=["native", "web"])
def test_without_recording_is_a_one_line_error(
        tmp_path: Path, web: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _call(["view", str(tmp_path), *web], capsys)
    assert (code, out) == (2, "")
    assert len(err.splitlines()) == 1 and err.startswith("hev-acc: error: dir: "), err
