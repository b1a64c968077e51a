"""The string's state during a run: preallocated per-vehicle arrays, mutated in place.

Index 0 is the lead, 1..n the egos in string order.  Every step the sensor fills the
measured part (what SUMO and the plant hold at the step's time), the controller the
decided part; the recorder copies both into its buffers.  Nothing here talks to SUMO.
"""

from __future__ import annotations

import numpy as np


class StringState:
    """Arrays of shape ``(n,)`` for the ``n = 1 + n_egos`` vehicles of the string.

    Measured (at the step's time ``t_k``)
        ``pos_m`` (SUMO lane position, m), ``dist_m`` (road chainage, m), ``speed_mps``,
        ``accel_mps2``, ``gap_m`` (inf: no leader in radar range), ``has_leader``,
        ``leader_speed_mps``, ``leader_accel_mps2`` (0 without a leader),
        ``leader_index`` (the radar leader's string index, -1: none or not of the
        string),
        ``grade_rad`` (under the car),
        ``grade_ahead_rad`` (ahead by one step of travel, the grade rate, or by the SMC's
        grade-filter preview).
    Sensed (what the ACC law reads of the leader)
        ``sensed_gap_m`` and ``sensed_leader``: with the ideal sensor the very arrays
        ``gap_m`` and ``has_leader``; with the radar (`scenarios.cosim.radar`) arrays
        of their own holding its reports, while ``leader_speed_mps`` and
        ``leader_accel_mps2`` then hold its estimates.
    Decided (for the step ``t_k -> t_(k+1)``; NaN where nothing decides)
        ``desired_speed_mps``, ``desired_gap_m``, ``gap_mode``, ``control_u``,
        ``traction_force_n`` (at ``t_k``), ``s1_mps``, ``s2_n`` (the SMC's surfaces),
        ``saturated``.
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self.pos_m = np.zeros(n)
        self.dist_m = np.zeros(n)
        self.speed_mps = np.zeros(n)
        self.accel_mps2 = np.zeros(n)
        self.gap_m = np.full(n, np.inf)
        self.has_leader = np.zeros(n, dtype=bool)
        self.leader_speed_mps = np.zeros(n)
        self.leader_accel_mps2 = np.zeros(n)
        self.leader_index = np.full(n, -1)
        self.sensed_gap_m = self.gap_m  # the ideal sensor; the radar stage replaces them
        self.sensed_leader = self.has_leader
        self.grade_rad = np.zeros(n)
        self.grade_ahead_rad = np.zeros(n)
        self.desired_speed_mps = np.full(n, np.nan)
        self.desired_gap_m = np.full(n, np.nan)
        self.gap_mode = np.full(n, np.nan)
        self.control_u = np.full(n, np.nan)
        self.traction_force_n = np.full(n, np.nan)
        self.s1_mps = np.full(n, np.nan)
        self.s2_n = np.full(n, np.nan)
        self.saturated = np.full(n, np.nan)
