"""``metrics.json``'s ``manoeuvres`` of an on-ramp run: one event per merge
(`scenarios.cosim.ramp`), measured from the run's time series with
`analysis.manoeuvres`' window measures (numpy only).

A merge is found by its run event ``manoeuvre_ramp_merge`` (the first step at which a
ramp car is an ego's leader by SUMO's ``getLeader``) and measured on that ego's
column of the string's ``(T, n)`` signals:

``time_s``              when the ramp car entered the string's lane ahead of the ego, s.
``vehicles``            ``[ramp car, ego]``.
``gap_at_entry_m``      the ego's gap to it then, m; ``time_gap_at_entry_s`` that over
                        the ego's speed, s.
``duration_s``          from the merge until the ego's gap error ``gap - desired gap``
                        is within `analysis.manoeuvres.GAP_TOLERANCE_FRAC` (5 %) of its
                        desired gap and stays there for ``SETTLE_HOLD_S`` (5 s): the
                        first sample that starts such a stretch.  None (``settled``
                        false) if the run ends first, or if another car merges ahead of
                        the same ego before (the window then ends there).
``max_gap_error_m``     the ego's largest gap error in the window, m.
``min_gap_m``, ``min_time_gap_s``, ``iso15622_compliant``
                        the ego's smallest gap and time gap in the window and whether
                        its motion there passes ISO 15622 (as for the other manoeuvres).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from analysis.manoeuvres import GAP_TOLERANCE_FRAC, SETTLE_HOLD_S, _window, settle_index

__all__ = ["MERGE_EVENT", "merge_events"]

#: The run event of a merge (`scenarios.cosim.ramp.MERGE_EVENT`).
MERGE_EVENT = "manoeuvre_ramp_merge"


def merge_events(time_s: np.ndarray, signals: Mapping[str, np.ndarray],
                 vehicle_ids: Sequence[str], events: Sequence[Mapping[str, Any]],
                 time_gap_setting_s: float) -> list[dict[str, Any]]:
    """One record per merge of the run (the module docstring); arguments as
    `analysis.manoeuvres.manoeuvre_events`'."""
    t = np.asarray(time_s, float)
    col = {v: j for j, v in enumerate(vehicle_ids)}
    merges = [e for e in events if e.get("event") == MERGE_EVENT and e.get("vehicle") in col]
    if t.size < 2 or not merges:
        return []
    dt = float((t[-1] - t[0]) / (t.size - 1))
    hold = int(round(SETTLE_HOLD_S / dt))
    out: list[dict[str, Any]] = []
    for n, ev in enumerate(merges):
        ego = str(ev["vehicle"])
        j = col[ego]
        t0 = float(ev["time_s"])
        i0 = min(int(np.searchsorted(t, t0 - 1e-9)), t.size - 1)
        # the next merge ahead of the same ego ends this one's window
        nxt = next((float(e["time_s"]) for e in merges[n + 1:] if e["vehicle"] == ego), None)
        stop = t.size if nxt is None else int(np.searchsorted(t, nxt - 1e-9))
        gap = signals["gap_m"][:, j]
        desired = signals["desired_gap_m"][:, j]
        err = gap - desired
        with np.errstate(invalid="ignore"):
            within = np.abs(err) <= GAP_TOLERANCE_FRAC * desired
        i_end = settle_index(within[:stop], i0, hold)
        last = (stop - 1) if i_end is None else i_end
        seg = err[i0:last + 1]
        seg = seg[np.isfinite(seg)]
        v0 = float(signals["speed_mps"][i0, j])
        g0 = float(ev.get("gap_m", gap[i0]))
        out.append({
            "kind": ev.get("kind", "on_ramp_merge"),
            "time_s": t0,
            "vehicles": [ev.get("merging"), ego],
            "gap_at_entry_m": g0,
            "time_gap_at_entry_s": g0 / v0 if v0 > 0 else None,
            "duration_s": None if i_end is None else round(float(t[i_end]) - t0, 6),
            "settled": i_end is not None,
            "gap_tolerance_frac": GAP_TOLERANCE_FRAC,
            "settle_hold_s": SETTLE_HOLD_S,
            "max_gap_error_m": float(np.max(np.abs(seg))) if seg.size else None,
            **_window(t, signals, slice(i0, last + 1), [j], time_gap_setting_s),
        })
    return out
