"""Speed profiles: the lead's (or a lone ego's set speed) reference over time.

Pure numpy; no SUMO.  A profile is sampled once on the run's time grid into arrays of
speed, acceleration and jerk, so nothing is evaluated per step.

The paper's profile (``kind = "paper"``) is our documented reconstruction of the
Figs. 7-9 experiment, whose exact profile is not published (MODEL.md Sec. 8): steps
from small to large, up and down, and ramps, all through a first-order filter.

====  ===========  =========================================
t, s  speed, m/s   event
====  ===========  =========================================
0     20           cruise
20    21           step +1
60    23           step +2
100   26           step +3
140   21           step -5
180   21 -> 28     ramp +0.2 m/s^2 (35 s)
250   18           step -10
300   18 -> 14     ramp -0.2 m/s^2 (20 s)
340   24           step +10
====  ===========  =========================================
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenarios.config.multisine import multisine_components
from scenarios.config.schema import ProfileConfig

#: (time_s, speed_mps, kind) breakpoints of the paper profile; "ramp" ramps linearly
#: from the previous value to the next breakpoint's value.
PAPER_BREAKPOINTS: tuple[tuple[float, float, str], ...] = (
    (0.0, 20.0, "hold"),
    (20.0, 21.0, "step"),
    (60.0, 23.0, "step"),
    (100.0, 26.0, "step"),
    (140.0, 21.0, "step"),
    (180.0, 21.0, "ramp"),
    (215.0, 28.0, "hold"),
    (250.0, 18.0, "step"),
    (300.0, 18.0, "ramp"),
    (320.0, 14.0, "hold"),
    (340.0, 24.0, "step"),
)
PAPER_DURATION_S = 400.0


@dataclass(frozen=True)
class SampledProfile:
    """A profile on a time grid: speed, its derivative and second derivative."""

    time_s: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    jerk_mps3: np.ndarray
    raw_speed_mps: np.ndarray
    #: A measured trace: continuous, no steps to judge overshoot against.
    continuous: bool = False

    def steps(self) -> list[tuple[float, float, float]]:
        """Change points of the raw (unfiltered) profile: (t_s, v_from, v_to) of each step
        (none for a trace)."""
        if self.continuous:
            return []
        raw = self.raw_speed_mps
        jumps = np.flatnonzero(np.abs(np.diff(raw)) > 0.05)
        return [(float(self.time_s[i + 1]), float(raw[i]), float(raw[i + 1])) for i in jumps]

    def step_windows(self) -> list[tuple[float, float, float, float]]:
        """Each step as ``(t_start_s, t_end_s, v_from, v_to)``.

        A window ends where the raw profile next changes (another step, or the start of
        a ramp), so a response is judged against its own step only.
        """
        raw = self.raw_speed_mps
        t = self.time_s
        d = np.diff(raw)
        jump = np.abs(d) > 0.05
        # Slope changes (ramp starts/ends) that are not jumps.
        slope = np.where(jump, 0.0, d)
        bend = np.abs(np.diff(slope)) > 1e-9
        change_t = np.union1d(t[1:][jump], t[1:-1][bend])
        out = []
        for t0, v0, v1 in self.steps():
            later = change_t[change_t > t0 + 1e-9]
            t1 = float(later[0]) if later.size else float(t[-1]) + 1e-9
            out.append((t0, t1, v0, v1))
        return out


def paper_raw(time_s: np.ndarray, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Unfiltered paper profile and its slope at ``time_s`` (scale stretches deviations)."""
    t = np.asarray(time_s, dtype=float)
    v = np.full_like(t, PAPER_BREAKPOINTS[0][1])
    slope = np.zeros_like(t)
    bps = PAPER_BREAKPOINTS
    for i, (t0, v0, kind) in enumerate(bps):
        after = t >= t0
        if kind == "ramp" and i + 1 < len(bps):
            t1, v1, _ = bps[i + 1]
            m = (v1 - v0) / (t1 - t0)
            seg = after & (t < t1)
            v[seg] = v0 + m * (t[seg] - t0)
            slope[seg] = m
        else:
            nxt = bps[i + 1][0] if i + 1 < len(bps) else np.inf
            seg = after & (t < nxt)
            v[seg] = v0
            slope[seg] = 0.0
    base = bps[0][1]
    return base + scale * (v - base), scale * slope


def raw_profile(cfg: ProfileConfig, time_s: np.ndarray,
                base_dir: str | Path = ".") -> tuple[np.ndarray, np.ndarray]:
    """The unfiltered profile r(t) and its slope dr/dt (steps contribute no slope).

    ``base_dir``: the scenario file's directory, where a ``trace``'s relative ``csv`` is.
    """
    t = np.asarray(time_s, dtype=float)
    zero = np.zeros_like(t)
    if cfg.kind == "paper":
        return paper_raw(t, cfg.scale)
    if cfg.kind == "constant":
        return np.full_like(t, cfg.speed_mps), zero
    if cfg.kind == "steps":
        times = np.asarray(cfg.times_s, dtype=float)
        speeds = np.asarray(cfg.speeds_mps, dtype=float)
        idx = np.searchsorted(times, t, side="right") - 1
        v = np.where(idx < 0, cfg.speed_mps, speeds[np.clip(idx, 0, None)])
        return v, zero
    if cfg.kind == "sine":
        w = 2.0 * np.pi * cfg.frequency_hz
        tau = np.clip(t - cfg.start_s, 0.0, None)
        on = t >= cfg.start_s
        v = cfg.speed_mps + cfg.amplitude_mps * np.sin(w * tau) * on
        dv = cfg.amplitude_mps * w * np.cos(w * tau) * on
        return v, dv
    if cfg.kind == "multisine":
        return _multisine(cfg, t)
    if cfg.kind == "brake":
        return _brake(cfg, t)
    if cfg.kind == "stop_and_go":
        return _stop_and_go(cfg, t)
    if cfg.kind == "trace":
        return _trace(cfg, t, base_dir)
    raise ValueError(cfg.kind)  # unreachable: the schema checks kind


def _multisine(cfg: ProfileConfig, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    f, amp, phase = multisine_components(cfg)
    w = 2.0 * np.pi * f
    tau = np.clip(t - cfg.start_s, 0.0, None)
    on = (t >= cfg.start_s).astype(float)
    arg = np.outer(tau, w) + phase
    # each component starts from zero at start_s (sin(w tau + phi) - sin(phi)): no jump
    v = cfg.speed_mps + on * ((np.sin(arg) - np.sin(phase)) @ amp)
    dv = on * (np.cos(arg) @ (amp * w))
    return v, dv


def _brake(cfg: ProfileConfig, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cruise, brake at decel to low speed, hold, accelerate back at accel."""
    dv = cfg.speed_mps - cfg.low_speed_mps
    t_brake = dv / cfg.decel_mps2
    t_acc = dv / cfg.accel_mps2
    t1 = cfg.start_s + t_brake
    t2 = t1 + cfg.hold_s
    t3 = t2 + t_acc
    v = np.full_like(t, cfg.speed_mps)
    s = np.zeros_like(t)
    m = (t >= cfg.start_s) & (t < t1)
    v[m] = cfg.speed_mps - cfg.decel_mps2 * (t[m] - cfg.start_s)
    s[m] = -cfg.decel_mps2
    m = (t >= t1) & (t < t2)
    v[m] = cfg.low_speed_mps
    m = (t >= t2) & (t < t3)
    v[m] = cfg.low_speed_mps + cfg.accel_mps2 * (t[m] - t2)
    s[m] = cfg.accel_mps2
    return v, s


def _stop_and_go(cfg: ProfileConfig, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Repeated brake-hold-accelerate cycles of period ``period_s`` after ``start_s``."""
    dv = cfg.speed_mps - cfg.low_speed_mps
    t_b = dv / cfg.decel_mps2
    t_a = dv / cfg.accel_mps2
    phase = np.mod(np.clip(t - cfg.start_s, 0.0, None), cfg.period_s)
    on = t >= cfg.start_s
    v = np.full_like(t, cfg.speed_mps)
    s = np.zeros_like(t)
    m = on & (phase < t_b)
    v[m] = cfg.speed_mps - cfg.decel_mps2 * phase[m]
    s[m] = -cfg.decel_mps2
    m = on & (phase >= t_b) & (phase < t_b + cfg.hold_s)
    v[m] = cfg.low_speed_mps
    m = on & (phase >= t_b + cfg.hold_s) & (phase < t_b + cfg.hold_s + t_a)
    v[m] = cfg.low_speed_mps + cfg.accel_mps2 * (phase[m] - t_b - cfg.hold_s)
    s[m] = cfg.accel_mps2
    return v, s


def _trace(cfg: ProfileConfig, t: np.ndarray, base_dir: str | Path
           ) -> tuple[np.ndarray, np.ndarray]:
    """A measured trace, linear between its rows (held beyond its ends); the slope of
    the segment each time falls in (the later one at a row)."""
    from scenarios.config.traces import read_trace_csv, trace_path

    tr = read_trace_csv(trace_path(cfg.csv, base_dir))
    v = np.interp(t, tr.time_s, tr.speed_mps)
    seg = np.clip(np.searchsorted(tr.time_s, t, side="right") - 1, 0, tr.time_s.size - 2)
    slope = np.diff(tr.speed_mps)[seg] / np.diff(tr.time_s)[seg]
    inside = (t >= tr.time_s[0]) & (t < tr.time_s[-1])
    return v, np.where(inside, slope, 0.0)


def sample_profile(cfg: ProfileConfig, time_s: np.ndarray,
                   base_dir: str | Path = ".") -> SampledProfile:
    """Sample the profile on ``time_s`` (uniform) and pass it through the filter.

    The first-order filter ``tau_f dv/dt = r - v`` is discretised exactly for a
    piecewise-linear input (ramps included), so the returned derivative ``(r - v) /
    tau_f`` and second derivative ``(dr/dt - dv/dt) / tau_f`` are consistent with the
    speed.  With ``filter_time_s = 0`` the raw profile is returned and its derivatives
    are the slope and zero.  A ``trace`` is filtered only with ``trace_filter_s`` > 0.
    """
    t = np.asarray(time_s, dtype=float)
    r, dr = raw_profile(cfg, t, base_dir)
    trace = cfg.kind == "trace"
    tau = cfg.trace_filter_s if trace else cfg.filter_time_s
    if tau <= 0.0 or t.size < 2:
        jerk = np.gradient(dr, t) if t.size > 1 else np.zeros_like(t)
        return SampledProfile(t, r, dr, jerk, r, continuous=trace)
    dt = float(t[1] - t[0])
    a = np.exp(-dt / tau)
    v = np.empty_like(r)
    v[0] = r[0]
    # y_{k+1} = a y_k + (1 - a) r_k + slope term of the ramp (exact for linear input)
    ramp_term = dr * (dt - tau * (1.0 - a))
    for k in range(t.size - 1):
        v[k + 1] = a * v[k] + (1.0 - a) * r[k] + ramp_term[k]
    acc = (r - v) / tau
    jerk = (dr - acc) / tau
    return SampledProfile(t, v, acc, jerk, r, continuous=trace)


def profile_max_speed(cfg: ProfileConfig, duration_s: float,
                      base_dir: str | Path = ".") -> float:
    """Largest raw speed of the profile over the run (for checks against the road)."""
    t = np.arange(0.0, duration_s + 1.0, 0.5)
    return float(np.max(raw_profile(cfg, t, base_dir)[0]))


def profile_distance_m(cfg: ProfileConfig, duration_s: float,
                       base_dir: str | Path = ".") -> float:
    """Distance the profile covers in ``duration_s`` (trapezoid on a 0.5 s grid)."""
    t = np.arange(0.0, duration_s + 0.5, 0.5)
    v = raw_profile(cfg, t, base_dir)[0]
    return float(np.trapezoid(v, t))
