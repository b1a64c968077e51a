"""Who each ego follows, from SUMO's radar answers: pure numpy, no SUMO.

SUMO's ``getLeader(veh, range)`` gives ``(leader_id, distance)`` with the distance
measured from the follower's front *minus the follower's own minGap*, ``("", -1)``
(libsumo) or ``None`` (traci) without a leader, and may return leaders beyond the
range asked for.  `radar_gaps` turns the answers into bumper-to-bumper gaps clipped to
the radar range; `match_leaders` finds which leaders belong to the string (the usual
case: the string predecessor, matched for the whole string in one comparison), and
which are foreign (a cut-in, background traffic) so that the sensor reads them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

#: libsumo's answer without a leader (traci answers None).
NO_LEADER: tuple[str, float] = ("", -1.0)


def normalise(results: Sequence[Any]) -> list[tuple[str, float]]:
    """traci's ``None`` as libsumo's ``("", -1.0)``."""
    return [r if r else NO_LEADER for r in results]


def radar_gaps(
    distance_m: Sequence[float], leader_ids: np.ndarray, min_gap_m: float, radar_range_m: float,
    out: np.ndarray,
) -> np.ndarray:
    """Gaps (m) into ``out`` from SUMO's leader distances; returns "leader seen".

    Parameters
    ----------
    distance_m : sequence of float
        SUMO's distances (gap minus the follower's minGap), m.
    leader_ids : ndarray of object
        The leaders' ids, ``""`` for none.
    min_gap_m : float
        The followers' SUMO minGap, m (added back: the gap is bumper to bumper).
    radar_range_m : float
        Leaders farther than this are not seen (gap ``inf``).
    out : ndarray
        Receives the gaps; ``inf`` where no leader is seen.
    """
    out[:] = distance_m
    out[leader_ids == ""] = np.inf
    out += min_gap_m
    seen = out <= radar_range_m
    out[~seen] = np.inf
    return seen


class LeaderMatch(NamedTuple):
    """Result of `match_leaders`, arrays over the egos.

    ``index``: the leader's string index where it belongs to the string and drives
    ahead of the ego (-1 otherwise); ``in_string``: that case; ``foreign``: a seen
    leader outside the string (read from SUMO); ``is_predecessor``: the leader is the
    ego's string predecessor.
    """

    index: np.ndarray
    in_string: np.ndarray
    foreign: np.ndarray
    is_predecessor: np.ndarray


def match_leaders(
    leader_ids: np.ndarray, seen: np.ndarray, predecessor_ids: np.ndarray,
    index_of: Mapping[str, int], rank: np.ndarray | None = None,
) -> LeaderMatch:
    """Match each ego's radar leader to the string.

    Parameters
    ----------
    leader_ids : ndarray of object, (n_egos,)
        Radar leader of each ego (``""``: none).
    seen : ndarray of bool, (n_egos,)
        Leader within radar range.
    predecessor_ids : ndarray of object, (n_egos,)
        Each ego's string predecessor (the lead for the first ego).
    index_of : mapping
        String index of every string vehicle's id (lead 0, egos 1..).
    rank : ndarray of int, optional
        ``arange(1, n_egos + 1)``, each ego's string index (given by a caller that
        matches every step, to spare the allocation).

    A leader that is in the string but not ahead of the ego in string order (possible
    after a fault) counts as foreign: its values are read from SUMO, never taken from a
    vehicle whose update comes later.
    """
    if rank is None:
        rank = np.arange(1, len(leader_ids) + 1)
    is_pred = leader_ids == predecessor_ids
    if is_pred.all():  # the usual case: every ego behind its string predecessor
        return LeaderMatch(index=np.where(seen, rank - 1, -1), in_string=seen,
                           foreign=np.zeros_like(seen), is_predecessor=seen)
    index = np.where(is_pred, rank - 1, -1)
    for j in np.flatnonzero(~is_pred & seen).tolist():
        index[j] = index_of.get(leader_ids[j], -1)
    in_string = seen & (index >= 0) & (index < rank)
    index = np.where(in_string, index, -1)
    return LeaderMatch(index=index, in_string=in_string, foreign=seen & ~in_string,
                       is_predecessor=in_string & (index == rank - 1))
