"""``metrics.json``'s ``manoeuvres``: one event per scripted platoon manoeuvre, measured
from the run's time series (numpy only, and `analysis.iso15622`).

A ``leave`` (`scenarios.cosim.manoeuvres`) is found by its three run events
(``manoeuvre_commanded``, ``manoeuvre_lane_changed``, ``manoeuvre_leader_changed``) and
measured on the string's signals, ``(T, n)`` arrays of the lead and the egos:

``time_s``              when it was commanded, s.
``vehicles``            ``[leaver, follower]`` (the follower: the next ego behind the
                        leaver; absent for the last ego), with ``new_leader``, the vehicle
                        ahead of the leaver that the follower follows afterwards.
``lane_change_s``       from the command to SUMO's lane change, s (None: never).
``leader_change_s``     from the command to the follower's leader being ``new_leader``.
``duration_s``          from the command until the follower's gap error ``gap - desired
                        gap`` is back within the tolerance ``GAP_TOLERANCE_FRAC`` of its
                        desired gap (5 %), and stays within it for ``SETTLE_HOLD_S``
                        (5 s): the first sample after the leader change that starts such
                        a stretch.  For a leaver without follower: until the lane change.
                        None (and ``settled`` false) if the run ends first.
``max_gap_error_m``     the follower's largest gap error in the window, m.
``min_gap_m``           the smallest gap of the leaver and the follower from the command
                        to the end of ``duration_s`` (to the run's end if unsettled), m.
``min_time_gap_s``      the smallest ``gap / speed`` of the two in that window (above
                        `MIN_SPEED_MPS`), s.
``iso15622_compliant``  the two egos' motion in that window passes every clause of
                        `analysis.iso15622` (``iso15622`` holds the worst case).

A ``lane_change`` of the whole string is one event, from its run events (one
``manoeuvre_commanded`` and one ``manoeuvre_lane_changed`` per vehicle, back to front,
and ``manoeuvre_string_reformed``), measured the same way over every ego:

``time_s``              when the last ego was asked, s.
``vehicles``            the string in the order it was asked (the last ego first, the
                        lead last); ``to_lane`` the lane it went to.
``commanded_s``         per vehicle, from ``time_s`` to its request, s.
``lane_change_s``       per vehicle, from ``time_s`` to SUMO's lane change, s (None:
                        never); ``wait_s`` from its own request to it (the time SUMO's
                        model waited for a safe gap).
``leader_change_s``     from ``time_s`` until the string is re-formed (every ego's
                        leader its string predecessor), s.
``duration_s``          from ``time_s`` until every ego's gap error is within the
                        tolerance (as for a leave) at once, held for ``SETTLE_HOLD_S``:
                        the first sample from the re-forming that starts such a stretch.
``max_gap_error_m``, ``min_gap_m``, ``min_time_gap_s``, ``iso15622_compliant``
                        as for a leave, over every ego in that window.

A ``join`` is one event, from its run events (``manoeuvre_commanded``,
``manoeuvre_gap_opened``, ``manoeuvre_lane_changed``, ``manoeuvre_string_reformed``),
measured on the joiner and the follower (the ego behind its place):

``time_s``              when the follower started opening the gap, s.
``vehicles``            ``[joiner, follower]`` (no follower: the joiner joins at the
                        back), with ``predecessor`` (the joiner's, in the string),
                        ``from_lane`` and ``to_lane``.
``gap_open_s``          from the command until both gaps were open (the request), s;
``lane_change_s``       until SUMO's lane change; ``leader_change_s`` until the string
                        was re-formed (None: never).
``gap_opened_m``        how much the follower's gap to the vehicle ahead of it in its
                        lane grew from the command to the last sample before the lane
                        change, m (about the joiner's length plus its desired gap).
``duration_s``          from the command until the joiner's and the follower's gap
                        errors are both within the tolerance, held ``SETTLE_HOLD_S``:
                        the first sample from the re-forming that starts such a stretch.
``max_gap_error_m``     the larger gap error of the two from the re-forming to the end
                        of ``duration_s``, m (the error the string settles).
``min_gap_m``, ``min_time_gap_s``, ``iso15622_compliant``
                        as for a leave, over the two from the command (the joiner's
                        gap before the change: to whatever drives ahead in its lane).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from analysis.iso15622 import iso15622_blocks, overall_block

__all__ = ["GAP_TOLERANCE_FRAC", "MIN_SPEED_MPS", "SETTLE_HOLD_S", "manoeuvre_events",
           "settle_index"]

#: The follower's gap is closed when its error is within this fraction of its desired gap
#: (the 5 % band of a settling time) ...
GAP_TOLERANCE_FRAC = 0.05
#: ... for at least this long, s.
SETTLE_HOLD_S = 5.0
#: Below this speed no time gap is measured (gap / v diverges at standstill), m/s.
MIN_SPEED_MPS = 1.0


def settle_index(within: np.ndarray, start: int, hold: int) -> int | None:
    """The first index ``i >= start`` with ``within[i : i + hold + 1]`` all true (a
    stretch of ``hold`` steps that the record still holds), or None."""
    w = np.asarray(within, bool)
    n = w.size
    if start >= n or hold < 0 or start + hold >= n:
        return None
    c = np.concatenate([[0], np.cumsum(w)])
    i = np.arange(start, n - hold)
    full = (c[i + hold + 1] - c[i]) == hold + 1
    hit = np.flatnonzero(full)
    return int(i[hit[0]]) if hit.size else None


def _find(events: Sequence[Mapping[str, Any]], name: str, vehicle: str) -> float | None:
    for e in events:
        if e.get("event") == name and e.get("vehicle") == vehicle:
            return float(e["time_s"])
    return None


def manoeuvre_events(time_s: np.ndarray, signals: Mapping[str, np.ndarray],
                     vehicle_ids: Sequence[str], events: Sequence[Mapping[str, Any]],
                     time_gap_setting_s: float) -> list[dict[str, Any]]:
    """The ``manoeuvres`` list of ``metrics.json`` (see the module docstring).

    Parameters
    ----------
    time_s : ndarray (T,)
        The rows' times, s (uniform).
    signals : mapping
        ``gap_m``, ``desired_gap_m``, ``speed_mps``, ``accel_mps2``,
        ``leader_speed_mps``, ``gap_mode``, ``control_u``: ``(T, n)`` arrays, column
        ``j`` the vehicle ``vehicle_ids[j]`` (the lead first).
    vehicle_ids : sequence of str
    events : sequence of dict
        The run's events (``metrics.json``'s ``events``).
    time_gap_setting_s : float
        The scenario's time gap, s (ISO 15622's setting clause).
    """
    t = np.asarray(time_s, float)
    col = {v: j for j, v in enumerate(vehicle_ids)}
    out: list[dict[str, Any]] = []
    if t.size < 2:
        return out
    dt = float((t[-1] - t[0]) / (t.size - 1))
    hold = int(round(SETTLE_HOLD_S / dt))
    lane_change_done = False
    for ev in events:
        if ev.get("event") != "manoeuvre_commanded":
            continue
        if ev.get("kind") == "join":
            out.append(_join_event(t, signals, col, events, ev, hold, time_gap_setting_s))
            continue
        if ev.get("kind") == "lane_change":
            if not lane_change_done:
                out.append(_lane_change_event(t, signals, col, events, hold,
                                              time_gap_setting_s))
                lane_change_done = True
            continue
        leaver, follower, ahead = ev["vehicle"], ev.get("follower"), ev.get("ahead")
        t0 = float(ev["time_s"])
        t_lc = _find(events, "manoeuvre_lane_changed", leaver)
        t_lead = _find(events, "manoeuvre_leader_changed", leaver)
        i0 = int(np.searchsorted(t, t0 - 1e-9))
        cols = [col[leaver]] + ([col[follower]] if follower is not None else [])
        i_end: int | None = None
        tol_m = None
        max_err = None
        if follower is None:
            if t_lc is not None:
                i_end = min(int(np.searchsorted(t, t_lc - 1e-9)), t.size - 1)
        else:
            f = col[follower]
            err = signals["gap_m"][:, f] - signals["desired_gap_m"][:, f]
            tol = GAP_TOLERANCE_FRAC * signals["desired_gap_m"][:, f]
            with np.errstate(invalid="ignore"):
                within = np.abs(err) <= tol
            if t_lead is not None:
                i_end = settle_index(within, int(np.searchsorted(t, t_lead - 1e-9)), hold)
            last = t.size - 1 if i_end is None else i_end
            seg = err[i0:last + 1]
            seg = seg[np.isfinite(seg)]
            max_err = float(np.max(np.abs(seg))) if seg.size else None
            if i_end is not None:
                tol_m = float(tol[i_end])
        last = t.size - 1 if i_end is None else i_end
        w = slice(i0, last + 1)
        window = _window(t, signals, w, cols, time_gap_setting_s)
        rec: dict[str, Any] = {
            "kind": ev.get("kind", "leave"),
            "time_s": t0,
            "vehicles": [leaver] + ([follower] if follower is not None else []),
            "new_leader": ahead if follower is not None else None,
            "lane_change_s": None if t_lc is None else round(t_lc - t0, 6),
            "leader_change_s": None if t_lead is None else round(t_lead - t0, 6),
            "duration_s": None if i_end is None else round(float(t[i_end]) - t0, 6),
            "settled": i_end is not None,
            "gap_tolerance_frac": GAP_TOLERANCE_FRAC,
            "gap_tolerance_m": tol_m,
            "settle_hold_s": SETTLE_HOLD_S,
            "max_gap_error_m": max_err,
            **window,
        }
        out.append(rec)
    return out


def _lane_change_event(t: np.ndarray, signals: Mapping[str, np.ndarray],
                       col: Mapping[str, int], events: Sequence[Mapping[str, Any]],
                       hold: int, time_gap_setting_s: float) -> dict[str, Any]:
    """The one event of the string's lane change (see the module docstring)."""
    mine = [e for e in events if e.get("kind") == "lane_change"]
    asked = {str(e["vehicle"]): float(e["time_s"]) for e in mine
             if e.get("event") == "manoeuvre_commanded"}
    moved = {str(e["vehicle"]): float(e["time_s"]) for e in mine
             if e.get("event") == "manoeuvre_lane_changed"}
    order = list(asked)  # the run's events are in time order: as asked
    t0 = min(asked.values())
    t_ref = next((float(e["time_s"]) for e in mine
                  if e.get("event") == "manoeuvre_string_reformed"), None)
    egos = sorted(col[v] for v in asked if col.get(v, 0) > 0)  # the egos' columns
    i0 = int(np.searchsorted(t, t0 - 1e-9))
    err = signals["gap_m"][:, egos] - signals["desired_gap_m"][:, egos]
    tol = GAP_TOLERANCE_FRAC * signals["desired_gap_m"][:, egos]
    with np.errstate(invalid="ignore"):
        within = np.all(np.abs(err) <= tol, axis=1)
    i_end = None
    if t_ref is not None:
        i_end = settle_index(within, int(np.searchsorted(t, t_ref - 1e-9)), hold)
    last = t.size - 1 if i_end is None else i_end
    w = slice(i0, last + 1)
    seg = err[w]
    seg = seg[np.isfinite(seg)]
    window = _window(t, signals, w, egos, time_gap_setting_s)

    def since(x: float | None) -> float | None:
        return None if x is None else round(x - t0, 6)

    return {
        "kind": "lane_change",
        "time_s": t0,
        "vehicles": order,
        "to_lane": next((e.get("to_lane") for e in mine), None),
        "commanded_s": {vid: since(asked[vid]) for vid in order},
        "lane_change_s": {vid: since(moved.get(vid)) for vid in order},
        "wait_s": {vid: (None if vid not in moved else round(moved[vid] - asked[vid], 6))
                   for vid in order},
        "leader_change_s": since(t_ref),
        "duration_s": None if i_end is None else round(float(t[i_end]) - t0, 6),
        "settled": i_end is not None,
        "gap_tolerance_frac": GAP_TOLERANCE_FRAC,
        "settle_hold_s": SETTLE_HOLD_S,
        "max_gap_error_m": float(np.max(np.abs(seg))) if seg.size else None,
        **window,
    }


def _join_event(t: np.ndarray, signals: Mapping[str, np.ndarray], col: Mapping[str, int],
                events: Sequence[Mapping[str, Any]], ev: Mapping[str, Any], hold: int,
                time_gap_setting_s: float) -> dict[str, Any]:
    """The one event of a join (see the module docstring)."""
    joiner, follower = str(ev["vehicle"]), ev.get("follower")
    t0 = float(ev["time_s"])
    mine = [e for e in events if e.get("kind") == "join" and e.get("vehicle") == joiner]

    def when(name: str) -> float | None:
        return next((float(e["time_s"]) for e in mine if e.get("event") == name), None)

    def since(x: float | None) -> float | None:
        return None if x is None else round(x - t0, 6)

    t_open, t_lc = when("manoeuvre_gap_opened"), when("manoeuvre_lane_changed")
    t_ref = when("manoeuvre_string_reformed")
    cols = [col[joiner]] + ([col[follower]] if follower is not None else [])
    i0 = int(np.searchsorted(t, t0 - 1e-9))
    err = signals["gap_m"][:, cols] - signals["desired_gap_m"][:, cols]
    tol = GAP_TOLERANCE_FRAC * signals["desired_gap_m"][:, cols]
    with np.errstate(invalid="ignore"):
        within = np.all(np.abs(err) <= tol, axis=1)
    i_end = i_ref = None
    if t_ref is not None:
        i_ref = int(np.searchsorted(t, t_ref - 1e-9))
        i_end = settle_index(within, i_ref, hold)
    last = t.size - 1 if i_end is None else i_end
    seg = err[i_ref:last + 1] if i_ref is not None else err[:0]
    seg = seg[np.isfinite(seg)]
    opened = None
    if follower is not None and t_lc is not None:
        i_lc = int(np.searchsorted(t, t_lc - 1e-9))
        g = signals["gap_m"][:, col[follower]]
        if i_lc > i0 and np.isfinite(g[i_lc - 1]) and np.isfinite(g[i0]):
            opened = float(g[i_lc - 1] - g[i0])
    return {
        "kind": "join",
        "time_s": t0,
        "vehicles": [joiner] + ([follower] if follower is not None else []),
        "predecessor": ev.get("ahead"),
        "from_lane": ev.get("from_lane"),
        "to_lane": ev.get("to_lane"),
        "gap_open_s": since(t_open),
        "lane_change_s": since(t_lc),
        "leader_change_s": since(t_ref),
        "gap_opened_m": opened,
        "duration_s": None if i_end is None else round(float(t[i_end]) - t0, 6),
        "settled": i_end is not None,
        "gap_tolerance_frac": GAP_TOLERANCE_FRAC,
        "settle_hold_s": SETTLE_HOLD_S,
        "max_gap_error_m": float(np.max(np.abs(seg))) if seg.size else None,
        **_window(t, signals, slice(i0, last + 1), cols, time_gap_setting_s),
    }


def _window(t: np.ndarray, signals: Mapping[str, np.ndarray], w: slice, cols: list[int],
            time_gap_setting_s: float) -> dict[str, Any]:
    """The smallest gap (m) and time gap (s) of the vehicles ``cols`` in the rows ``w``
    (a time gap only where the car moves faster than `MIN_SPEED_MPS`) and their ISO
    15622 compliance there."""
    gap = signals["gap_m"][w][:, cols]
    v = signals["speed_mps"][w][:, cols]
    fin = np.isfinite(gap)
    with np.errstate(invalid="ignore", divide="ignore"):
        tg = np.where(fin & (v > MIN_SPEED_MPS), gap / v, np.inf)
    iso = _iso(t[w], signals, w, cols, time_gap_setting_s)
    return {"min_gap_m": float(np.min(gap[fin])) if fin.any() else float("inf"),
            "min_time_gap_s": float(np.min(tg)) if np.isfinite(tg).any() else None,
            "iso15622_compliant": iso.get("compliant"), "iso15622": iso}


def _iso(t: np.ndarray, signals: Mapping[str, np.ndarray], w: slice, cols: list[int],
         time_gap_setting_s: float) -> dict[str, Any]:
    """`analysis.iso15622`'s worst case over ``cols`` in the rows ``w``."""
    if t.size < 2:
        return {"compliant": None}

    def get(name: str) -> np.ndarray:
        if name not in signals:
            return np.full((t.size, len(cols)), np.nan)
        return np.asarray(signals[name], float)[w][:, cols]

    mode = get("gap_mode")
    blocks = iso15622_blocks(t, get("speed_mps"), get("accel_mps2"), get("gap_m"),
                             get("leader_speed_mps"), np.nan_to_num(mode, nan=0.0) > 0.5,
                             get("control_u"), float(time_gap_setting_s),
                             desired_gap_m=get("desired_gap_m"))
    block = overall_block(blocks)
    return {k: block[k] for k in ("compliant", "pass", "max_accel_mps2", "max_decel_ratio",
                                  "max_jerk_ratio", "min_steady_time_gap_s") if k in block}
