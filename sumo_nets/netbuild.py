"""Build a SUMO network from a `RoadProfile` with netconvert, cached and verified.

The network is one edge ``road`` from node ``start`` to node ``end``; its shape is the
road's full 3-D polyline, its lanes spread about it (``spreadType="center"``), so the
polyline is the carriageway's centre line. Lane 0 is SUMO's rightmost lane.

netconvert runs with ``--offset.disable-normalization true`` (coordinates kept as given),
``--no-turnarounds true`` and ``--geometry.max-grade.fix false`` (otherwise netconvert
inserts points to flatten grades above 10 %; we validate grades ourselves). Elevation is
kept from the shape's z. Output precision is 4 decimals (0.1 mm).

Lane positions are 3-D arc length: see `sumo_nets.road` and
`RoadProfile.sumo_pos_to_dist_m`.

Nothing here imports SUMO at module import time.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import re
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acc_ctrl.errors import ConfigError, check_positive
from sumo_nets.road import RoadProfile

__all__ = [
    "EDGE_ID",
    "START_NODE_ID",
    "END_NODE_ID",
    "NetBuildError",
    "NetworkInfo",
    "netconvert_path",
    "netconvert_version",
    "cache_root",
    "network_key",
    "build_network",
    "verify_network",
    "network_info",
    "route_edges",
]

EDGE_ID = "road"
START_NODE_ID = "start"
END_NODE_ID = "end"
#: A lane drop (``lane_drop``): the node of the split, and the id of the edge after it
#: (netconvert names it ``road.<position>``).
DROP_NODE_ID = "drop"
DROP_EDGE_PREFIX = "road."
#: The split must leave this much road on either side of it, m.
DROP_MARGIN_M = 50.0
#: An on-ramp (``on_ramp``): the edges of the road's three sections (before the
#: acceleration lane, beside it, after it), the ramp's edge, the nodes where the ramp
#: joins and where the acceleration lane ends, the ramp's start node.
ACCEL_EDGE_ID = "road.accel"
AFTER_EDGE_ID = "road.after"
RAMP_EDGE_ID = "ramp"
MERGE_NODE_ID = "merge"
ACCEL_END_NODE_ID = "accel_end"
RAMP_START_NODE_ID = "ramp_start"
#: The ramp starts this far to the right of the road's centre line, m.
RAMP_LATERAL_OFFSET_M = 40.0
#: The shortest acceleration lane accepted, m.
RAMP_MIN_ACCEL_LANE_M = 50.0
#: netconvert cuts each edge back at a junction by up to this much, m (the built
#: acceleration lane may be that much shorter than asked for, at each end).
RAMP_JUNCTION_CUT_M = 5.0
_FORMAT_VERSION = 1  # bump when the XML written or the options change
_PRECISION = 4
_CACHE_ENV = "HEV_ACC_CACHE"


class NetBuildError(RuntimeError):
    """netconvert is missing or failed; the message is one line.

    Attributes
    ----------
    stderr : str
        netconvert's full standard error, when it ran.
    """

    def __init__(self, message: str, stderr: str = "") -> None:
        super().__init__(message)
        self.stderr = stderr


@dataclass(frozen=True)
class NetworkInfo:
    """What a built network contains.

    Attributes
    ----------
    path : Path
        The ``.net.xml`` file.
    edge_ids : tuple of str
        Edges in driving order (a route).
    lanes : int
        Lanes per edge.
    speed_limit_mps : float
        Speed limit of the first edge, m/s.
    edge_lengths_m : tuple of float
        Length of each edge of `edge_ids` as SUMO reports it (its first lane's, 3-D), m.
    length_m : float
        Their sum, m.
    """

    path: Path
    edge_ids: tuple[str, ...]
    lanes: int
    speed_limit_mps: float
    edge_lengths_m: tuple[float, ...]

    @property
    def length_m(self) -> float:
        return float(sum(self.edge_lengths_m))


# ------------------------------------------------------------------------ netconvert
def _sumo_home() -> Path:
    try:
        import sumo  # the eclipse-sumo wheel
    except ImportError:
        raise NetBuildError("eclipse-sumo is not installed: pip install eclipse-sumo") from None
    return Path(sumo.SUMO_HOME)


def netconvert_path() -> Path:
    """The netconvert binary of the installed ``eclipse-sumo`` package (not from PATH)."""
    home = _sumo_home()
    exe = "netconvert.exe" if os.name == "nt" else "netconvert"
    path = home / "bin" / exe
    if not path.is_file():
        raise NetBuildError(f"netconvert not found at {path}")
    return path


def _sumo_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("SUMO_HOME", str(_sumo_home()))
    return env


#: File in the cache root that remembers netconvert's version for its binary.
_VERSION_FILE = "netconvert-version.json"


@functools.lru_cache(maxsize=1)
def netconvert_version() -> str:
    """First line of ``netconvert --version``, e.g. ``Eclipse SUMO netconvert 1.28.0``.

    Asking netconvert takes about 0.3 s (it loads its libraries), every run: the answer
    is remembered in the cache root for the binary it came from (its path, size and
    modification time), and asked again when any of them changes.
    """
    path = netconvert_path()
    st = path.stat()
    binary = {"path": str(path), "size": st.st_size, "mtime_ns": st.st_mtime_ns}
    record = cache_root() / _VERSION_FILE
    try:
        known = json.loads(record.read_text(encoding="utf-8"))
        if isinstance(known, dict) and known.get("binary") == binary \
                and isinstance(known.get("version"), str) and known["version"]:
            return known["version"]
    except (OSError, ValueError):
        pass  # not written yet, unreadable or not ours: ask netconvert
    proc = subprocess.run([str(path), "--version"], capture_output=True,
                          text=True, env=_sumo_env(), check=False)
    lines = [ln.strip() for ln in proc.stdout.splitlines() if ln.strip()]
    if proc.returncode != 0 or not lines:
        raise NetBuildError(f"netconvert --version failed: {_summarise(proc.stderr)}",
                            proc.stderr)
    tmp = record.with_name(f".{record.name}.{os.getpid()}.tmp")
    try:  # a read-only cache only costs the 0.3 s again
        record.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps({"binary": binary, "version": lines[0]}), encoding="utf-8")
        os.replace(tmp, record)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
    return lines[0]


def _summarise(stderr: str, limit: int = 300) -> str:
    """netconvert's errors on one line (warnings only if there is no error)."""
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip()]
    picked: list[str] = []
    for i, ln in enumerate(lines):
        if ln.startswith("Error"):
            picked.append(ln)
            # The detail of an option error is on the next line.
            if i + 1 < len(lines) and not re.match(r"(Error|Warning|Quitting)", lines[i + 1]):
                picked.append(lines[i + 1])
    if not picked:
        picked = lines[-2:] or ["(no output)"]
    text = " ".join(picked)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _run_netconvert(args: Sequence[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    cmd = [str(netconvert_path()), *args]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, env=_sumo_env(),
                              check=False)
    except OSError as exc:
        raise NetBuildError(f"cannot run netconvert: {exc}") from None
    if proc.returncode != 0:
        raise NetBuildError(f"netconvert failed (exit {proc.returncode}): "
                            f"{_summarise(proc.stderr)}", proc.stderr)
    return proc


# ---------------------------------------------------------------------------- inputs
def _check_options(
    lanes: int,
    speed_limit_mps: float,
    lane_width_m: float,
    reserved_lanes: Mapping[int, Sequence[str]] | None,
) -> dict[int, tuple[str, ...]]:
    if isinstance(lanes, bool) or not isinstance(lanes, (int, np.integer)) or lanes < 1:
        raise ConfigError("lanes", lanes, "must be an integer >= 1")
    check_positive("speed_limit_mps", speed_limit_mps)
    check_positive("lane_width_m", lane_width_m)
    reserved: dict[int, tuple[str, ...]] = {}
    for idx, classes in (reserved_lanes or {}).items():
        if isinstance(idx, bool) or not isinstance(idx, (int, np.integer)) \
                or not 0 <= idx < lanes:
            raise ConfigError("reserved_lanes", idx, f"lane index must be in 0..{lanes - 1}")
        names = (classes,) if isinstance(classes, str) else tuple(classes)
        if not names or any(not isinstance(c, str) or not c or " " in c for c in names):
            raise ConfigError(f"reserved_lanes[{idx}]", classes,
                              "must be a non-empty list of SUMO vClass names")
        reserved[int(idx)] = names
    return dict(sorted(reserved.items()))


def _fmt(v: float) -> str:
    return f"{v:.{_PRECISION + 2}f}".rstrip("0").rstrip(".")


def _write_inputs(
    road: RoadProfile,
    folder: Path,
    lanes: int,
    speed_limit_mps: float,
    lane_width_m: float,
    reserved: Mapping[int, tuple[str, ...]],
    drop: tuple[float, int] | None = None,
) -> tuple[Path, Path]:
    pts = road.points_xyz_m()
    nodes = ET.Element("nodes")
    for node_id, (x, y, z) in ((START_NODE_ID, pts[0]), (END_NODE_ID, pts[-1])):
        ET.SubElement(nodes, "node", id=node_id, x=_fmt(x), y=_fmt(y), z=_fmt(z),
                      type="dead_end")
    edges = ET.Element("edges")
    edge = ET.SubElement(edges, "edge", {
        "id": EDGE_ID, "from": START_NODE_ID, "to": END_NODE_ID, "numLanes": str(lanes),
        "speed": _fmt(speed_limit_mps), "width": _fmt(lane_width_m), "spreadType": "center",
        "shape": " ".join(",".join(_fmt(c) for c in p) for p in pts),
    })
    for idx, classes in reserved.items():
        ET.SubElement(edge, "lane", index=str(idx), allow=" ".join(classes))
    if drop is not None:
        ET.SubElement(edge, "split", pos=_fmt(drop[0]), id=DROP_NODE_ID,
                      lanes=" ".join(str(i) for i in range(drop[1])))
    nod, edg = folder / "road.nod.xml", folder / "road.edg.xml"
    ET.ElementTree(nodes).write(nod, encoding="utf-8", xml_declaration=True)
    ET.ElementTree(edges).write(edg, encoding="utf-8", xml_declaration=True)
    return nod, edg


def network_key(
    road: RoadProfile,
    lanes: int = 3,
    speed_limit_mps: float = 27.78,
    lane_width_m: float = 3.5,
    reserved_lanes: Mapping[int, Sequence[str]] | None = None,
    lane_drop: tuple[float, int] | None = None,
    on_ramp: tuple[float, float, float, float] | None = None,
) -> str:
    """SHA-256 (hex) of everything the network depends on.

    The road's arrays (float64 bytes), the options, netconvert's version and this module's
    format version. The road's name and description are not part of it.
    """
    reserved = _check_options(lanes, speed_limit_mps, lane_width_m, reserved_lanes)
    drop = _check_lane_drop(lane_drop, lanes, road)
    h = hashlib.sha256()
    for arr in (road.x_m, road.y_m, road.z_m, road.dist_m):
        h.update(np.ascontiguousarray(arr, dtype="<f8").tobytes())
    opts = {"lanes": int(lanes), "speed_limit_mps": float(speed_limit_mps),
            "lane_width_m": float(lane_width_m),
            "reserved_lanes": {str(k): list(v) for k, v in reserved.items()},
            "netconvert": netconvert_version(), "format": _FORMAT_VERSION}
    if drop is not None:  # only then: the networks without a drop keep their keys
        opts["lane_drop"] = [drop[0], drop[1]]
    ramp = _check_on_ramp(on_ramp, road)
    if ramp is not None:  # only then: the networks without a ramp keep their keys
        if drop is not None:
            raise ConfigError("on_ramp", list(ramp), "not with a lane drop")
        opts["on_ramp"] = list(ramp)
    h.update(json.dumps(opts, sort_keys=True).encode())
    return h.hexdigest()


def cache_root() -> Path:
    """Directory for cached networks: ``$HEV_ACC_CACHE/nets`` or ``~/.cache/hev-acc/nets``."""
    base = os.environ.get(_CACHE_ENV)
    root = Path(base).expanduser() if base else Path.home() / ".cache" / "hev-acc"
    return root / "nets"


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "road"


# ---------------------------------------------------------------------------- build
def build_network(
    road: RoadProfile,
    lanes: int = 3,
    speed_limit_mps: float = 27.78,
    lane_width_m: float = 3.5,
    reserved_lanes: Mapping[int, Sequence[str]] | None = None,
    cache_dir: str | Path | None = None,
    name: str | None = None,
    lane_drop: tuple[float, int] | None = None,
    on_ramp: tuple[float, float, float, float] | None = None,
) -> Path:
    """Build (or reuse from the cache) the SUMO network of ``road``.

    Parameters
    ----------
    road : RoadProfile
        The road; its polyline becomes the edge's centre line.
    lanes : int
        Number of lanes.
    speed_limit_mps : float
        Speed limit of every lane, m/s.
    lane_width_m : float
        Lane width, m.
    reserved_lanes : mapping of int to list of str, optional
        Lane index (0 = rightmost) -> SUMO vClasses allowed on it, e.g. ``{0: ["custom1"]}``
        for a dedicated platoon lane. Other lanes allow all classes.
    cache_dir : str or Path, optional
        Where networks are kept; default `cache_root()`.
    name : str, optional
        File name prefix; default ``road.name``.
    lane_drop : (float, int), optional
        ``(position_m, lanes_after)``: the edge is split at ``position_m`` (along the
        road's 3-D length) into ``road`` with ``lanes`` lanes and `DROP_EDGE_PREFIX`
        ``+ position`` with the ``lanes_after`` rightmost ones (the leftmost lanes end
        there; netconvert's ``<split>``).  The route is then both edges.
    on_ramp : (float, float, float, float), optional
        ``(at_m, accel_lane_m, ramp_length_m, ramp_speed_mps)``: the road is three
        edges, `EDGE_ID` up to ``at_m``, `ACCEL_EDGE_ID` with one more lane (lane 0,
        the acceleration lane, ``accel_lane_m`` long, to the right of the road's
        lanes, which go on as lanes 1..), `AFTER_EDGE_ID` to the end; a one-lane edge
        `RAMP_EDGE_ID` about ``ramp_length_m`` long joins the acceleration lane at
        ``at_m`` (`write_on_ramp_inputs`).  The route is the three road edges.

    Returns
    -------
    Path
        ``<cache_dir>/<name>_<key16>.net.xml``, with ``key16`` the first 16 hex digits of
        `network_key`. An existing file with that name is reused without running
        netconvert.

    Raises
    ------
    ConfigError
        For bad options.
    NetBuildError
        When netconvert is missing or fails, or its output does not match the road.
    """
    reserved = _check_options(lanes, speed_limit_mps, lane_width_m, reserved_lanes)
    key = network_key(road, lanes, speed_limit_mps, lane_width_m, reserved, lane_drop=lane_drop,
                      on_ramp=on_ramp)
    drop = _check_lane_drop(lane_drop, lanes, road)
    ramp = _check_on_ramp(on_ramp, road)
    folder = Path(cache_dir).expanduser() if cache_dir is not None else cache_root()
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / f"{_safe_name(name or road.name)}_{key[:16]}.net.xml"
    if target.is_file():
        return target
    with tempfile.TemporaryDirectory(prefix=".build-", dir=folder) as tmp:
        work = Path(tmp)
        extra: list[str] = []
        if ramp is None:
            nod, edg = _write_inputs(road, work, int(lanes), float(speed_limit_mps),
                                     float(lane_width_m), reserved, drop)
        else:
            nod, edg, con = write_on_ramp_inputs(road, work, int(lanes), float(speed_limit_mps),
                                                 float(lane_width_m), reserved, ramp)
            extra = ["--connection-files", con.name]
        out = work / "out.net.xml"
        _run_netconvert([
            "--node-files", nod.name, "--edge-files", edg.name, *extra,
            "--output-file", out.name,
            "--offset.disable-normalization", "true",
            "--no-turnarounds", "true",
            "--geometry.max-grade.fix", "false",
            "--precision", str(_PRECISION),
        ], cwd=work)
        try:
            if ramp is not None:
                verify_on_ramp(out, road, int(lanes), ramp)
            elif drop is None:
                verify_network(out, road, lanes=int(lanes),
                               speed_limit_mps=float(speed_limit_mps))
            else:
                verify_lane_drop(out, road, int(lanes), drop)
        except ConfigError as exc:
            raise NetBuildError(f"netconvert output does not match the road: {exc}") from None
        os.replace(out, target)  # atomic: readers see no file or a whole one
    return target


# ---------------------------------------------------------------------------- reading
def _net_file(net_path: str | Path) -> Path:
    """``net_path`` as a path, a `ConfigError` if no such file."""
    p = Path(net_path)
    if not p.is_file():
        raise ConfigError(str(p), str(p), "network file not found")
    return p


def _read_net(net_path: str | Path):  # -> sumolib.net.Net
    import sumolib

    return sumolib.net.readNet(str(_net_file(net_path)), withInternal=False)


@dataclass
class _Edge:
    """A normal (not internal) edge of a network file, as `network_info` needs it."""

    id: str
    lanes: list[tuple[float, float]]  # (length_m, speed_mps) of each lane, by index
    outgoing: dict[str, None]  # ids of the edges its connections lead to, in file order


def _net_edges(net_path: str | Path) -> list[_Edge]:
    """The normal edges of a ``.net.xml`` with their lanes and where their connections
    lead, read with the standard library's XML parser (sumolib's full reader and its
    import took ~0.1 s of every run's set-up for these few numbers)."""
    edges: dict[str, _Edge] = {}
    current: _Edge | None = None
    depth = 0  # of the element being read: <net> 1, its edges and connections 2, lanes 3
    for event, el in ET.iterparse(_net_file(net_path), events=("start", "end")):
        if event == "end":
            depth -= 1
            if depth <= 1:
                if depth == 1:
                    current = None
                el.clear()
            continue
        depth += 1
        a = el.attrib
        if depth == 2 and el.tag == "edge":
            current = None
            if a.get("function", "") == "":
                current = edges[a["id"]] = _Edge(a["id"], [], {})
        elif depth == 3 and el.tag == "lane" and current is not None:
            current.lanes.append((float(a["length"]), float(a["speed"])))
        elif depth == 2 and el.tag == "connection":  # from a normal edge to a normal one
            src = edges.get(a["from"])
            if src is not None and a["to"] in edges:
                src.outgoing[a["to"]] = None
    return list(edges.values())


def _edges_in_order(edges: list[_Edge]) -> list[_Edge]:
    """The edges along the route: from the road's first edge, each to the next one its
    connections lead to."""
    if not edges:
        return []
    by_id = {e.id: e for e in edges}
    incoming = dict.fromkeys(by_id, 0)
    for e in edges:
        for nxt in e.outgoing:
            incoming[nxt] += 1
    first = [e for e in edges if incoming[e.id] == 0] or edges[:1]
    # an on-ramp's edge has no incoming edge either: the road's first edge starts the route
    first.sort(key=lambda e: e.id != EDGE_ID)
    order: list[_Edge] = []
    seen: set[str] = set()
    cur: _Edge | None = first[0]
    while cur is not None and cur.id not in seen:
        order.append(cur)
        seen.add(cur.id)
        cur = next((by_id[i] for i in cur.outgoing if i not in seen), None)
    return order


def network_info(net_path: str | Path) -> NetworkInfo:
    """Read a network's route, lane count, length and speed limit (see `NetworkInfo`).

    An edge's length and speed are its lanes' as SUMO's tools report them (sumolib: the
    length of its first lane, the speed of its last)."""
    edges = _edges_in_order(_net_edges(net_path))
    if not edges or not edges[0].lanes:
        raise ConfigError(str(net_path), 0, "network has no edges")
    return NetworkInfo(
        path=Path(net_path),
        edge_ids=tuple(e.id for e in edges),
        lanes=len(edges[0].lanes),
        speed_limit_mps=edges[0].lanes[-1][1],
        edge_lengths_m=tuple(e.lanes[0][0] for e in edges),
    )


def route_edges(net_path: str | Path) -> list[str]:
    """Edge ids of the network in driving order."""
    return list(network_info(net_path).edge_ids)


def verify_network(
    net_path: str | Path,
    road: RoadProfile,
    tol_m: float = 0.01,
    *,
    lanes: int | None = None,
    speed_limit_mps: float | None = None,
) -> NetworkInfo:
    """Check that a network reproduces ``road``'s 3-D geometry.

    Checks, each to ``tol_m``: the start and end nodes' ``getCoord3D()`` equal the road's
    end points; the edge's own shape (``getRawShape3D()``, the polyline given to
    netconvert) equals the road's points one to one; the mean of the lanes' 3-D shapes
    (lanes are spread symmetrically about the edge shape) equals the road's points; the
    lane length equals the road's 3-D length. Optionally the lane count and speed limit.

    Parameters
    ----------
    net_path : str or Path
        The ``.net.xml``.
    road : RoadProfile
        The expected road.
    tol_m : float
        Largest coordinate difference accepted, m (netconvert rounds to its precision).
    lanes : int, optional
        Expected lane count.
    speed_limit_mps : float, optional
        Expected speed limit, m/s.

    Returns
    -------
    NetworkInfo

    Raises
    ------
    ConfigError
        Naming what differs, with the largest difference.
    """
    net = _read_net(net_path)
    where = f"{net_path}"
    pts = road.points_xyz_m()
    for node_id, expected in ((START_NODE_ID, pts[0]), (END_NODE_ID, pts[-1])):
        if not net.hasNode(node_id):
            raise ConfigError(where, node_id, "node missing")
        got = np.asarray(net.getNode(node_id).getCoord3D(), dtype=float)
        err = float(np.max(np.abs(got - expected)))
        if err > tol_m:
            raise ConfigError(f"{where} node {node_id}", tuple(got.round(4)),
                              f"differs from the road's point {tuple(expected)} by {err:.4g} m")
    if not net.hasEdge(EDGE_ID):
        raise ConfigError(where, EDGE_ID, "edge missing")
    edge = net.getEdge(EDGE_ID)
    shapes = {"edge shape": np.asarray(edge.getRawShape3D(), dtype=float),
              "mean lane shape": np.mean([np.asarray(ln.getShape3D(), dtype=float)
                                          for ln in edge.getLanes()], axis=0)}
    for what, shape in shapes.items():
        if shape.shape != pts.shape:
            raise ConfigError(f"{where} edge {EDGE_ID} {what}", shape.shape,
                              f"expected {pts.shape[0]} 3-D points like the road")
        dev = np.max(np.abs(shape - pts), axis=1)
        worst = int(np.argmax(dev))
        if dev[worst] > tol_m:
            raise ConfigError(f"{where} edge {EDGE_ID} {what} point {worst}",
                              tuple(shape[worst].round(4)),
                              f"differs from the road by {dev[worst]:.4g} m")
    info = network_info(net_path)
    for ln in edge.getLanes():
        if abs(ln.getLength() - road.length3d_m) > tol_m:
            raise ConfigError(f"{where} lane {ln.getID()} length", ln.getLength(),
                              f"expected the road's 3-D length {road.length3d_m:.4f} m")
    if lanes is not None and info.lanes != lanes:
        raise ConfigError(f"{where} lanes", info.lanes, f"expected {lanes}")
    if speed_limit_mps is not None and abs(info.speed_limit_mps - speed_limit_mps) > 1e-3:
        raise ConfigError(f"{where} speed", info.speed_limit_mps, f"expected {speed_limit_mps}")
    return info


def _check_lane_drop(lane_drop: tuple[float, int] | None, lanes: int,
                     road: RoadProfile) -> tuple[float, int] | None:
    """A valid ``(position_m, lanes_after)`` (rounded as netconvert gets it), or None."""
    if lane_drop is None:
        return None
    pos, after = lane_drop
    if isinstance(after, bool) or not isinstance(after, (int, np.integer)) \
            or not 1 <= after < lanes:
        raise ConfigError("lane_drop", after, f"lanes after the drop must be in 1..{lanes - 1}")
    check_positive("lane_drop", pos)
    length = float(road.length3d_m)
    if not DROP_MARGIN_M <= pos <= length - DROP_MARGIN_M:
        raise ConfigError("lane_drop", pos,
                          f"must be within the {length:.0f} m road, {DROP_MARGIN_M:g} m from "
                          "either end")
    return float(_fmt(float(pos))), int(after)


def _check_lanes_and_ends(net, where: str, edges: list[str],  # noqa: ANN001 - sumolib's Net
                          lanes: list[int], road: RoadProfile, tol_m: float) -> None:
    """The route's edges have ``lanes`` lanes each, and its end nodes are at the road's
    end points (within ``tol_m``); a one-line `ConfigError` naming ``where`` if not."""
    counts = [net.getEdge(e).getLaneNumber() for e in edges]
    if counts != lanes:
        raise ConfigError(f"{where} lanes", counts, f"expected {lanes}")
    pts = road.points_xyz_m()
    for node_id, expected in ((START_NODE_ID, pts[0]), (END_NODE_ID, pts[-1])):
        got = np.asarray(net.getNode(node_id).getCoord3D(), dtype=float)
        if float(np.max(np.abs(got - expected))) > tol_m:
            raise ConfigError(f"{where} node {node_id}", tuple(got.round(4)),
                              "differs from the road's end point")


def verify_lane_drop(net_path: str | Path, road: RoadProfile, lanes: int,
                     drop: tuple[float, int], tol_m: float = 0.01) -> NetworkInfo:
    """Check a lane-drop network: two edges in a row, ``lanes`` then ``drop[1]`` lanes,
    the end nodes at the road's ends, and the route (both edges and the junction's
    internal lane) as long as the road's 3-D length."""
    net = _read_net(net_path)
    where = f"{net_path}"
    info = network_info(net_path)
    if len(info.edge_ids) != 2:
        raise ConfigError(where, list(info.edge_ids), "expected two edges (a lane drop)")
    _check_lanes_and_ends(net, where, list(info.edge_ids), [lanes, drop[1]], road, tol_m)
    full = sumolib_route_length_m(net_path)
    if abs(full - road.length3d_m) > 1.0:
        raise ConfigError(f"{where} route length", round(full, 3),
                          f"expected the road's 3-D length {road.length3d_m:.3f} m")
    return info


def sumolib_route_length_m(net_path: str | Path) -> float:
    """The route's length with the junctions' internal lanes, m."""
    import sumolib

    net = sumolib.net.readNet(str(net_path), withInternal=True)
    edges = [net.getEdge(e) for e in network_info(net_path).edge_ids]
    total = sum(e.getLength() for e in edges)
    for a, b in zip(edges, edges[1:], strict=False):
        conns = a.getConnections(b)
        via = conns[0].getViaLaneID() if conns else ""
        if via:
            total += net.getLane(via).getLength()
    return float(total)


# --------------------------------------------------------------------------- on-ramp
def _check_on_ramp(on_ramp: tuple[float, float, float, float] | None, road: RoadProfile
                   ) -> tuple[float, float, float, float] | None:
    """A valid ``(at_m, accel_lane_m, ramp_length_m, ramp_speed_mps)`` (rounded as
    netconvert gets it), or None.  The fields are named as in ``[road.on_ramp]``."""
    if on_ramp is None:
        return None
    at, accel, ramp_len, speed = (float(v) for v in on_ramp)
    for name, v in (("road.on_ramp.at_m", at), ("road.on_ramp.accel_lane_m", accel),
                    ("road.on_ramp.ramp_length_m", ramp_len),
                    ("road.on_ramp.speed_limit_mps", speed)):
        check_positive(name, v)
    check_on_ramp_position(at, accel, ramp_len, float(road.length3d_m))
    return float(_fmt(at)), float(_fmt(accel)), float(_fmt(ramp_len)), float(_fmt(speed))


def check_on_ramp_position(at: float, accel: float, ramp_len: float, length: float) -> None:
    """`ConfigError` unless the acceleration lane is at least `RAMP_MIN_ACCEL_LANE_M`
    long and the ramp and the acceleration lane lie `DROP_MARGIN_M` inside a road of
    ``length`` m."""
    if accel < RAMP_MIN_ACCEL_LANE_M:
        raise ConfigError("road.on_ramp.accel_lane_m", accel,
                          f"too short: an acceleration lane needs >= {RAMP_MIN_ACCEL_LANE_M:g} m")
    if at - ramp_len < DROP_MARGIN_M:
        raise ConfigError("road.on_ramp.at_m", at,
                          f"the {ramp_len:g} m ramp must start {DROP_MARGIN_M:g} m after the "
                          "road's start")
    if at + accel > length - DROP_MARGIN_M:
        raise ConfigError("road.on_ramp.at_m", at,
                          f"the ramp and its {accel:g} m acceleration lane must end "
                          f"{DROP_MARGIN_M:g} m inside the {length:.0f} m road")


def _cut_polyline(pts: np.ndarray, cum_m: np.ndarray, a_m: float, b_m: float) -> np.ndarray:
    """The part of the polyline ``pts`` (3-D, ``cum_m`` its 3-D arc length at each
    point) from ``a_m`` to ``b_m``: the interpolated end points and the points between."""
    inner = pts[(cum_m > a_m) & (cum_m < b_m)]
    ends = [np.array([np.interp(d, cum_m, pts[:, k]) for k in range(3)]) for d in (a_m, b_m)]
    return np.vstack([ends[0], inner, ends[1]])


def _right_normals(shape: np.ndarray) -> np.ndarray:
    """Unit normals (x, y) pointing to the right of a polyline at each point (the mean
    of the adjacent segments' normals)."""
    d = np.diff(shape[:, :2], axis=0)
    seg = np.stack([d[:, 1], -d[:, 0]], axis=1) / np.hypot(d[:, 0], d[:, 1])[:, None]
    n = np.vstack([seg[:1], 0.5 * (seg[:-1] + seg[1:]), seg[-1:]])
    return n / np.hypot(n[:, 0], n[:, 1])[:, None]


def on_ramp_shapes(road: RoadProfile, lanes: int, lane_width_m: float,
                   ramp: tuple[float, float, float, float]) -> dict[str, np.ndarray]:
    """The 3-D shapes (edge centre lines) of an on-ramp network's edges.

    The road's polyline is cut at ``at_m`` and ``at_m + accel_lane_m`` (3-D arc
    length).  The section beside the acceleration lane has ``lanes + 1`` lanes spread
    about its centre line, which is the road's moved half a lane to the right, so that
    its lanes 1.. lie on the road's lanes 0.. .  The ramp runs straight from
    `RAMP_LATERAL_OFFSET_M` right of the road at ``at_m - ramp_length_m`` to the
    acceleration lane's centre at ``at_m``."""
    at, accel, ramp_len, _ = ramp
    pts = road.points_xyz_m()
    seg = np.sqrt(np.sum(np.diff(pts, axis=0) ** 2, axis=1))
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    before = _cut_polyline(pts, cum, 0.0, at)
    beside = _cut_polyline(pts, cum, at, at + accel)
    after = _cut_polyline(pts, cum, at + accel, float(cum[-1]))
    beside_c = beside.copy()
    beside_c[:, :2] += 0.5 * lane_width_m * _right_normals(beside)
    accel_lane = 0.5 * (lanes + 1) * lane_width_m  # the accel lane's centre, right of the road
    start = _cut_polyline(pts, cum, at - ramp_len, at - ramp_len + 1.0)
    join = beside[:1].copy()
    join[:, :2] += accel_lane * _right_normals(beside)[:1]
    ramp_start = start[:1].copy()
    ramp_start[:, :2] += RAMP_LATERAL_OFFSET_M * _right_normals(start)[:1]
    return {EDGE_ID: before, ACCEL_EDGE_ID: beside_c, AFTER_EDGE_ID: after,
            RAMP_EDGE_ID: np.vstack([ramp_start, join])}


def write_on_ramp_inputs(
    road: RoadProfile,
    folder: Path,
    lanes: int,
    speed_limit_mps: float,
    lane_width_m: float,
    reserved: Mapping[int, tuple[str, ...]],
    ramp: tuple[float, float, float, float],
) -> tuple[Path, Path, Path]:
    """netconvert's node, edge and connection files of an on-ramp network (see
    `build_network`).  The connections are explicit: the road's lane ``i`` goes on as
    lane ``i + 1`` beside the acceleration lane and as lane ``i`` after it; the ramp's
    lane enters the acceleration lane, which leads nowhere (its cars must change to
    lane 1)."""
    shapes = on_ramp_shapes(road, lanes, lane_width_m, ramp)
    pts = road.points_xyz_m()
    node_xyz = {START_NODE_ID: pts[0], MERGE_NODE_ID: shapes[EDGE_ID][-1],
                ACCEL_END_NODE_ID: shapes[AFTER_EDGE_ID][0], END_NODE_ID: pts[-1],
                RAMP_START_NODE_ID: shapes[RAMP_EDGE_ID][0]}
    nodes = ET.Element("nodes")
    for node_id, (x, y, z) in node_xyz.items():
        kind = "dead_end" if node_id in (START_NODE_ID, END_NODE_ID, RAMP_START_NODE_ID) \
            else "priority"
        ET.SubElement(nodes, "node", id=node_id, x=_fmt(x), y=_fmt(y), z=_fmt(z), type=kind)
    edges = ET.Element("edges")
    spec = ((EDGE_ID, START_NODE_ID, MERGE_NODE_ID, lanes, speed_limit_mps, 0),
            (ACCEL_EDGE_ID, MERGE_NODE_ID, ACCEL_END_NODE_ID, lanes + 1, speed_limit_mps, 1),
            (AFTER_EDGE_ID, ACCEL_END_NODE_ID, END_NODE_ID, lanes, speed_limit_mps, 0),
            (RAMP_EDGE_ID, RAMP_START_NODE_ID, MERGE_NODE_ID, 1, ramp[3], None))
    for eid, a, b, n, speed, shift in spec:
        edge = ET.SubElement(edges, "edge", {
            "id": eid, "from": a, "to": b, "numLanes": str(n), "speed": _fmt(speed),
            "width": _fmt(lane_width_m), "spreadType": "center",
            "shape": " ".join(",".join(_fmt(c) for c in p) for p in shapes[eid]),
        })
        if shift is not None:
            for idx, classes in reserved.items():
                ET.SubElement(edge, "lane", index=str(idx + shift), allow=" ".join(classes))
    cons = ET.Element("connections")
    for i in range(lanes):
        ET.SubElement(cons, "connection", {"from": EDGE_ID, "to": ACCEL_EDGE_ID,
                                           "fromLane": str(i), "toLane": str(i + 1)})
        ET.SubElement(cons, "connection", {"from": ACCEL_EDGE_ID, "to": AFTER_EDGE_ID,
                                           "fromLane": str(i + 1), "toLane": str(i)})
    ET.SubElement(cons, "connection", {"from": RAMP_EDGE_ID, "to": ACCEL_EDGE_ID,
                                       "fromLane": "0", "toLane": "0"})
    out = (folder / "road.nod.xml", folder / "road.edg.xml", folder / "road.con.xml")
    for root, path in zip((nodes, edges, cons), out, strict=True):
        ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return out


def verify_on_ramp(net_path: str | Path, road: RoadProfile, lanes: int,
                   ramp: tuple[float, float, float, float], tol_m: float = 0.01
                   ) -> NetworkInfo:
    """Check an on-ramp network with sumolib: the route is the three road edges with
    ``lanes``, ``lanes + 1`` and ``lanes`` lanes, as long as the road (junctions
    included, to 1 m), its end nodes at the road's ends; the ramp's edge exists, has one
    lane, is about ``ramp_length_m`` long and leads only into the acceleration lane
    (lane 0 beside it), which is ``accel_lane_m`` long (less netconvert's cuts at the
    junctions, `RAMP_JUNCTION_CUT_M` each) and leads nowhere; the road's lane ``i``
    goes on as ``i + 1`` beside it and ``i`` after it."""
    net = _read_net(net_path)
    where = f"{net_path}"
    info = network_info(net_path)
    route = [EDGE_ID, ACCEL_EDGE_ID, AFTER_EDGE_ID]
    if list(info.edge_ids) != route:
        raise ConfigError(where, list(info.edge_ids), f"expected the route {route}")
    _check_lanes_and_ends(net, where, route, [lanes, lanes + 1, lanes], road, tol_m)
    if not net.hasEdge(RAMP_EDGE_ID) or net.getEdge(RAMP_EDGE_ID).getLaneNumber() != 1:
        raise ConfigError(where, RAMP_EDGE_ID, "expected a one-lane ramp edge")
    at, accel, ramp_len, _ = ramp
    ramp_edge = net.getEdge(RAMP_EDGE_ID)
    if abs(ramp_edge.getLength() - ramp_len) > 0.1 * ramp_len + 2 * RAMP_JUNCTION_CUT_M:
        raise ConfigError(f"{where} ramp length", round(ramp_edge.getLength(), 3),
                          f"expected about {ramp_len:g} m")
    ramp_to = [(c.getFromLane().getIndex(), c.getTo().getID(), c.getToLane().getIndex())
               for c in ramp_edge.getOutgoing().get(net.getEdge(ACCEL_EDGE_ID), [])]
    if ramp_to != [(0, ACCEL_EDGE_ID, 0)] or len(ramp_edge.getOutgoing()) != 1:
        raise ConfigError(f"{where} ramp connections", ramp_to,
                          f"expected only [(0, {ACCEL_EDGE_ID!r}, 0)]")
    accel_lane = net.getEdge(ACCEL_EDGE_ID).getLane(0)
    if not accel - 2 * RAMP_JUNCTION_CUT_M <= accel_lane.getLength() <= accel + tol_m:
        raise ConfigError(f"{where} acceleration lane length", round(accel_lane.getLength(), 3),
                          f"expected {accel:g} m (less the junctions' cuts)")
    if accel_lane.getOutgoing():
        raise ConfigError(f"{where} acceleration lane", accel_lane.getID(),
                          "must end (no connection onwards)")
    for a, b, shift in ((EDGE_ID, ACCEL_EDGE_ID, 1), (ACCEL_EDGE_ID, AFTER_EDGE_ID, -1)):
        got = sorted((c.getFromLane().getIndex(), c.getToLane().getIndex())
                     for c in net.getEdge(a).getOutgoing().get(net.getEdge(b), []))
        first = 0 if shift == 1 else 1
        want = [(i, i + shift) for i in range(first, first + lanes)]
        if got != want:
            raise ConfigError(f"{where} connections {a} -> {b}", got, f"expected {want}")
    full = sumolib_route_length_m(net_path)
    if abs(full - road.length3d_m) > 1.0:
        raise ConfigError(f"{where} route length", round(full, 3),
                          f"expected the road's 3-D length {road.length3d_m:.3f} m")
    return info


# ------------------------------------------------------------------------------- CLI
