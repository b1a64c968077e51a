"""Constant time-gap spacing policy and the ACC reference law, vectorised over vehicles.

Desired gap (bumper to bumper)::

    d_des(v) = d0 + h v                      (standstill gap d0 in m, time gap h in s)

ACC law.  Gap mode, with ``dd = gap - d_des(v)``::

    v_ref  = v + k_v (v_l - v) + k_g dd + k_a a_l
    a_ref  = a + k_v (a_l - a) + k_g (v_l - v - h a)      (exact d v_ref / dt for k_a = 0)

With the defaults ``k_v = 1`` and ``k_a = 0`` this is ``v_ref = v_l + k_g dd`` and
``a_ref = a_l + k_g (v_l - v - h a)``: linear in the gap, the speeds and the
accelerations, the law whose string stability is analysed later.  ``k_a`` is a V2V
feed-forward of the leader's acceleration (the speed the leader will have ``k_a`` s
ahead); its derivative needs the leader's jerk, which is not measured, so ``a_ref``
leaves it out.

Mode logic: speed mode (``v_ref = set speed``, ``a_ref = 0``) when there is no leader,
the leader is beyond the radar range, or the gap law asks for at least the set speed;
gap mode otherwise.  In gap mode ``v_ref`` is clipped to ``[0, set speed]`` (``a_ref``
is zeroed at the lower clip), and ``a_ref`` is clipped to the comfort limits
``[accel_min, accel_max]``; where a clip is active ``a_ref`` is no longer the exact
derivative of ``v_ref``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from acc_ctrl.errors import ConfigError
from acc_ctrl.kernels import is_kernel_vector, kernel_vector, kernels_module
from acc_ctrl.params import FloatOrArray, _validate, any_finite, nonneg, positive

__all__ = ["AccParams", "DemandShaper", "IsoEnvelope", "SpacingPolicy", "acc_reference"]

#: The averaging window of the envelope's jerk limit, s (the standards' 1 s).
JERK_WINDOW_S = 1.0


@dataclass(frozen=True)
class SpacingPolicy:
    """Constant time-gap policy ``d_des = standstill_gap_m + time_gap_s * v``.

    Parameters
    ----------
    standstill_gap_m : float or ndarray
        Gap d0 in m kept at standstill (>= 0).
    time_gap_s : float or ndarray
        Time gap h in s (>= 0).
    """

    standstill_gap_m: FloatOrArray = nonneg(2.0)
    time_gap_s: FloatOrArray = nonneg(1.5)

    def __post_init__(self) -> None:
        _validate(self)

    def desired_gap_m(self, speed_mps: np.ndarray | float) -> np.ndarray:
        """Desired bumper-to-bumper gap in m at the ego speed ``speed_mps`` (m/s)."""
        v = np.asarray(speed_mps, float)
        return self.standstill_gap_m + self.time_gap_s * np.maximum(v, 0.0)


@dataclass(frozen=True)
class AccParams:
    """ACC law parameters.

    Parameters
    ----------
    set_speed_mps : float or ndarray
        Driver's set speed in m/s (> 0).
    radar_range_m : float or ndarray
        Leaders farther than this (m) are not seen.
    gap_gain_per_s : float or ndarray
        k_g: speed correction in m/s per m of gap error (1/s, > 0).
    speed_gain : float or ndarray
        k_v: weight of the relative speed (dimensionless, >= 0; 1 tracks the leader).
    v2v_accel_gain_s : float or ndarray
        k_a: leader-acceleration feed-forward in s (>= 0; 0 = radar only).
    accel_min_mps2, accel_max_mps2 : float or ndarray
        Comfort limits of the desired acceleration in m/s^2 (min < 0 < max).
    """

    set_speed_mps: FloatOrArray = positive(30.0)
    radar_range_m: FloatOrArray = positive(150.0)
    gap_gain_per_s: FloatOrArray = positive(0.2)
    speed_gain: FloatOrArray = nonneg(1.0)
    v2v_accel_gain_s: FloatOrArray = nonneg(0.0)
    accel_min_mps2: FloatOrArray = any_finite(-3.0)
    accel_max_mps2: FloatOrArray = any_finite(2.0)

    def __post_init__(self) -> None:
        _validate(self)
        if np.any(np.asarray(self.accel_min_mps2) >= 0.0):
            raise ConfigError("accel_min_mps2", self.accel_min_mps2, "must be < 0")
        if np.any(np.asarray(self.accel_max_mps2) <= 0.0):
            raise ConfigError("accel_max_mps2", self.accel_max_mps2, "must be > 0")


def acc_reference(
    gap_m: np.ndarray,
    leader_speed_mps: np.ndarray,
    leader_accel_mps2: np.ndarray,
    has_leader: np.ndarray,
    ego_speed_mps: np.ndarray,
    ego_accel_mps2: np.ndarray,
    policy: SpacingPolicy,
    acc: AccParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired speed and acceleration of the ACC law (see the module docstring).

    Parameters
    ----------
    gap_m : ndarray (n,)
        Bumper-to-bumper gap to the leader in m (ignored where ``has_leader`` is False).
    leader_speed_mps, leader_accel_mps2 : ndarray (n,)
        Leader speed (m/s) and acceleration (m/s^2).
    has_leader : ndarray of bool (n,)
        Whether a leader exists in the lane.
    ego_speed_mps, ego_accel_mps2 : ndarray (n,)
        Ego speed (m/s) and acceleration (m/s^2).
    policy : SpacingPolicy
        Desired-gap policy.
    acc : AccParams
        Gains and limits.

    Returns
    -------
    desired_speed_mps : ndarray (n,)
    desired_accel_mps2 : ndarray (n,)
        ``d desired_speed / dt`` (SMC feed-forward), comfort-clipped.
    gap_mode : ndarray of bool (n,)
    """
    gap = np.asarray(gap_m, float)
    vl = np.asarray(leader_speed_mps, float)
    al = np.asarray(leader_accel_mps2, float)
    v = np.asarray(ego_speed_mps, float)
    a = np.asarray(ego_accel_mps2, float)
    lead = np.asarray(has_leader, bool)
    gap_err = gap - policy.desired_gap_m(v)
    kv, kg = acc.speed_gain, acc.gap_gain_per_s
    v_gap = v + kv * (vl - v) + kg * gap_err + acc.v2v_accel_gain_s * al
    a_gap = a + kv * (al - a) + kg * (vl - v - policy.time_gap_s * a)
    seen = lead & np.isfinite(gap) & (gap <= acc.radar_range_m)
    gap_mode = seen & (v_gap < acc.set_speed_mps)
    v_ref = np.where(gap_mode, np.maximum(v_gap, 0.0), acc.set_speed_mps)
    a_ref = np.where(gap_mode & (v_gap > 0.0), a_gap, 0.0)
    a_ref = np.clip(a_ref, acc.accel_min_mps2, acc.accel_max_mps2)
    shape = np.broadcast(gap, vl, al, lead, v, a).shape
    if v_ref.shape == shape and a_ref.shape == shape and gap_mode.shape == shape:
        return v_ref, a_ref, gap_mode  # fresh arrays already (the co-simulation's case)
    return (
        np.broadcast_to(v_ref, shape).astype(float),
        np.broadcast_to(a_ref, shape).astype(float),
        np.broadcast_to(gap_mode, shape).copy(),
    )


@dataclass(frozen=True)
class IsoEnvelope:
    """Operational limits of an ACC after ISO 15622:2018 (clause 6.4, "Operational
    limits") and ISO 22179:2009 (full speed range ACC), as this project reads them.

    Acceleration at most ``accel_max_mps2``; deceleration at most
    ``decel_high_speed_mps2`` above ``high_speed_mps`` and ``decel_low_speed_mps2``
    below ``low_speed_mps``, linear in the speed between; the rate of change of the
    acceleration (averaged over 1 s) at most ``jerk_high_speed_mps3`` above
    ``high_speed_mps`` and ``jerk_low_speed_mps3`` below ``low_speed_mps``, linear
    between; the shortest selectable time gap ``min_time_gap_s``.  The defaults are
    the standards' values.

    Parameters
    ----------
    accel_max_mps2 : float
        Largest acceleration, m/s^2 (> 0).
    decel_high_speed_mps2, decel_low_speed_mps2 : float
        Largest deceleration (a positive number), m/s^2, above ``high_speed_mps`` and
        below ``low_speed_mps``.
    jerk_high_speed_mps3, jerk_low_speed_mps3 : float
        Largest rate of change of the acceleration, m/s^3, above and below.
    low_speed_mps, high_speed_mps : float
        Ends of the linear blend of the speed-dependent limits, m/s (low < high).
    min_time_gap_s : float
        Shortest selectable time gap, s.
    """

    accel_max_mps2: float = positive(2.0)
    decel_high_speed_mps2: float = positive(3.5)
    decel_low_speed_mps2: float = positive(5.0)
    jerk_high_speed_mps3: float = positive(2.5)
    jerk_low_speed_mps3: float = positive(5.0)
    low_speed_mps: float = nonneg(5.0)
    high_speed_mps: float = positive(20.0)
    min_time_gap_s: float = positive(0.8)

    def __post_init__(self) -> None:
        _validate(self)
        if not self.low_speed_mps < self.high_speed_mps:
            raise ConfigError("low_speed_mps", self.low_speed_mps, "must be below high_speed_mps")

    def _blend(self, speed_mps: np.ndarray | float, low: float, high: float) -> np.ndarray:
        v = np.abs(np.asarray(speed_mps, float))
        return np.interp(v, [self.low_speed_mps, self.high_speed_mps], [low, high])

    def decel_limit_mps2(self, speed_mps: np.ndarray | float) -> np.ndarray:
        """Largest deceleration (positive, m/s^2) at the speed ``speed_mps`` (m/s)."""
        return self._blend(speed_mps, self.decel_low_speed_mps2, self.decel_high_speed_mps2)

    def jerk_limit_mps3(self, speed_mps: np.ndarray | float) -> np.ndarray:
        """Largest rate of change of the acceleration (m/s^3) at ``speed_mps`` (m/s)."""
        return self._blend(speed_mps, self.jerk_low_speed_mps3, self.jerk_high_speed_mps3)


class DemandShaper:
    """The ACC law's demand kept inside an envelope: a rate- and jerk-limited copy of
    the desired speed, vectorised over vehicles, the identity while the law's demand
    is inside.

    Each step the law gives its desired speed ``v_raw`` and that speed's rate
    ``a_raw`` (the law's own acceleration, computed from the measured accelerations
    and speeds, not differenced from ``v_raw``).  The shaped demand ``(v_cmd, a_cmd)``
    is the law's, ``v_cmd = v_raw`` and ``a_cmd = a_raw``, wherever

    * ``a_raw`` is within ``[-d(v), a_max]``,
    * ``a_raw`` differs from ``a_cmd`` of one second ago by at most ``j x 1 s`` (the
      jerk averaged over 1 s, as the standards define it), and
    * ``v_raw`` continues ``v_cmd``: ``|v_raw - (v_cmd + a_raw dt)| <= band_mps + j
      dt^2``, i.e. the law's speed moved as its own rate says, up to what the sensor's
      noise explains (``band_mps``; behind a noisy radar every sample moves ``v_raw``
      by a random amount that is not a manoeuvre) and the discretisation.

    Elsewhere (a step of the demand at a mode switch or a cut-in, a rate or a jerk
    beyond the limits, and the return afterwards) ``v_cmd`` integrates
    ``a_cmd = a_raw + (v_raw - v_cmd) / return_time_s``, the law's rate plus a gentle
    pull back to the law's speed (about exponential in ``return_time_s``, so that
    after a limit bound each follower of a string is not handed a harder transient
    than its leader; a pull of ``|err| / dt`` would differentiate the sensor noise),
    limited to ``j x 1 s`` of change over the last second and then to
    ``[-d(v), a_max]``, until the three conditions hold again and the law's demand
    is taken over (a step of at most ``band_mps``).  ``d`` and ``j`` are the envelope's
    limits at the ego speed ``v`` times ``fraction`` and ``jerk_fraction``, ``a_max``
    the acceleration limit times ``accel_fraction`` (< 1 leaves room for the speed
    controller and the actuator lag, which realise the demand with some overshoot,
    and, behind a radar, for the noise wobble riding on it).  Inside the limits the
    small-signal behaviour (string stability) is the law's, noise included.

    Parameters
    ----------
    envelope : IsoEnvelope
        The limits.
    fraction : float
        Share of the acceleration and deceleration limits the demand may use
        (0 < fraction <= 1).
    jerk_fraction : float
        Share of the jerk limits the demand may use (0 < jerk_fraction <= 1).
    accel_fraction : float or None
        Share of the acceleration limit the demand may use (0 < accel_fraction <= 1;
        None: ``fraction``, the same share as the deceleration).
    return_time_s : float
        Time constant of the return to the law's demand after a limit bound, s (> 0).
    band_mps : float or ndarray
        Largest departure of ``v_raw`` from its own rate in one step that is taken as
        the law's (the sensor noise's share of the demand), m/s (>= 0; 0 for a
        noise-free sensor).
    catch_up_gain_per_s : float or None
        The speed controller's acceleration per m/s of speed error, 1/s (> 0; None:
        no tube).  ``v_cmd`` is kept within ``(1 - accel_fraction) a_lim / k`` above
        and ``(1 - fraction) d_lim(v) / k`` below the ego's speed (``a_lim``, ``d_lim``
        the envelope's full limits): where the car lags its demand (the actuator's lag
        and delay after a hard brake), the controller's catch-up on that speed error
        then adds at most the margin the fractions leave, instead of carrying the
        realised motion beyond the limits; the demand waits for the car.
    accel_max_mps2 : float or ndarray, optional
        Each vehicle's own acceleration limit ``a_lim`` (m/s^2, at most the
        envelope's, which it replaces; a calibrated car's ACC).  None: the envelope's.
    """

    def __init__(self, envelope: IsoEnvelope, fraction: float = 1.0,
                 jerk_fraction: float = 1.0, return_time_s: float = 2.0,
                 accel_fraction: float | None = None,
                 band_mps: float | np.ndarray = 0.0,
                 catch_up_gain_per_s: float | None = None,
                 accel_max_mps2: float | np.ndarray | None = None) -> None:
        if not return_time_s > 0.0:
            raise ConfigError("return_time_s", return_time_s, "must be > 0")
        band = np.asarray(band_mps, float)
        if not np.all(band >= 0.0):
            raise ConfigError("band_mps", band_mps, "must be >= 0")
        self.return_time_s = float(return_time_s)
        self.band_mps = float(band) if band.ndim == 0 else band
        if catch_up_gain_per_s is not None and not catch_up_gain_per_s > 0.0:
            raise ConfigError("catch_up_gain_per_s", catch_up_gain_per_s, "must be > 0")
        self.catch_up_gain_per_s = catch_up_gain_per_s
        if accel_fraction is None:
            accel_fraction = fraction
        for name, f in (("fraction", fraction), ("jerk_fraction", jerk_fraction),
                        ("accel_fraction", accel_fraction)):
            if not 0.0 < f <= 1.0:
                raise ConfigError(name, f, "must be in (0, 1]")
        self.envelope = envelope
        self.fraction = float(fraction)
        self.jerk_fraction = float(jerk_fraction)
        self.accel_fraction = float(accel_fraction)
        e, f, fj, fa = envelope, self.fraction, self.jerk_fraction, self.accel_fraction
        if accel_max_mps2 is None:
            a_lim: float | np.ndarray = e.accel_max_mps2
        else:
            a_lim = np.asarray(accel_max_mps2, float)
            if not np.all((a_lim > 0.0) & (a_lim <= e.accel_max_mps2)):
                raise ConfigError("accel_max_mps2", accel_max_mps2,
                                  f"must be in (0, {e.accel_max_mps2:g}] (the envelope's)")
        # high speed, 1 / blend width, a_max, d_high, d slope, j_high, j slope
        self._const = (
            e.high_speed_mps, 1.0 / (e.high_speed_mps - e.low_speed_mps),
            fa * a_lim, f * e.decel_high_speed_mps2,
            f * (e.decel_low_speed_mps2 - e.decel_high_speed_mps2),
            fj * e.jerk_high_speed_mps3, fj * (e.jerk_low_speed_mps3 - e.jerk_high_speed_mps3))
        # the tube's half-widths: above (m/s), below at high speed and its slope
        k = catch_up_gain_per_s
        self._tube = None if k is None else (
            (1.0 - fa) * a_lim / k, (1.0 - f) * e.decel_high_speed_mps2 / k,
            (1.0 - f) * (e.decel_low_speed_mps2 - e.decel_high_speed_mps2) / k)
        self._v: np.ndarray | None = None
        self._a: np.ndarray | None = None
        self._past: np.ndarray | None = None  # a_cmd of the last second, a ring
        self._k = 0
        # The compiled step (`acc_ctrl.kernels`: the same operations as `shape` below)
        # and its constants as vectors (one value, or one per vehicle); None: numpy.
        kernels = kernels_module()
        self._kernel = None if kernels is None else kernels.shaper_step
        self._kernel_consts = tuple(kernel_vector(x) for x in (*self._const, self.band_mps))
        self._kernel_tube = (None, None, None) if self._tube is None else tuple(
            kernel_vector(x) for x in self._tube)
        #: Per vehicle, whether the last step passed the law's demand unchanged.
        self.passed: np.ndarray | None = None

    def shape(self, desired_speed_mps: np.ndarray, desired_accel_mps2: np.ndarray,
              speed_mps: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The shaped desired speed (m/s), its rate (m/s^2) and the rate's change (m/s^3)."""
        v_raw = np.asarray(desired_speed_mps, float)
        a_raw = np.asarray(desired_accel_mps2, float)
        c = self._const
        # the speed-dependent limits, blended by hand (np.interp and np.clip cost
        # microseconds each per call; this runs every step)
        w = np.minimum(np.maximum((c[0] - np.abs(speed_mps)) * c[1], 0.0), 1.0)
        a_max = c[2]
        d_max = c[3] + c[4] * w
        jd = (c[5] + c[6] * w) * dt_s
        if self._v is None or self._a is None:  # the first step: the law's demand, clipped
            self._v = v_raw.copy()
            self._a = np.minimum(np.maximum(a_raw, -d_max), a_max)
            n_win = max(1, int(round(JERK_WINDOW_S / dt_s)))
            self._past = np.repeat(self._a[None, :] if self._a.ndim else self._a[None],
                                   n_win, axis=0)
            self.passed = self._a == a_raw
            return self._v.copy(), self._a.copy(), np.zeros_like(v_raw)
        assert self._past is not None
        if self._kernel is not None:
            out = self._compiled_shape(v_raw, a_raw, speed_mps, dt_s)
            if out is not None:
                return out
        old = self._past[self._k]
        span = jd * self._past.shape[0]
        err = v_raw - self._v
        # the law's demand, where it is inside the limits and continues v_cmd
        passed = ((a_raw <= a_max) & (a_raw >= -d_max) & (np.abs(a_raw - old) <= span)
                  & (np.abs(err - a_raw * dt_s) <= self.band_mps + jd * dt_s))
        # elsewhere the law's rate, pulled gently back to the law's speed, limited
        a = a_raw + err * (1.0 / self.return_time_s)
        a = np.minimum(np.maximum(a, old - span), old + span)
        a = np.minimum(np.maximum(a, -d_max), a_max)
        a = np.where(passed, a_raw, a)
        v = np.where(passed, v_raw, self._v + a * dt_s)
        if self._tube is not None:  # the demand waits for a car that lags it
            up, down, slope = self._tube
            hi = speed_mps + up
            lo = speed_mps - (down + slope * w)
            held = (v > hi) | (v < lo)
            if held.any():
                v = np.minimum(np.maximum(v, lo), hi)
                passed = passed & ~held
        self._past[self._k] = a
        self._k = (self._k + 1) % self._past.shape[0]
        jerk = (a - self._a) / dt_s
        self._v = v
        self._a = a
        self.passed = passed
        return v.copy(), a.copy(), jerk

    def _compiled_shape(self, v_raw: np.ndarray, a_raw: np.ndarray, speed_mps: Any,
                        dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """`shape` after the first step by the compiled kernel, for ``(n,)`` vectors;
        None where it does not apply (the numpy code then runs)."""
        past, v_prev, a_prev = self._past, self._v, self._a
        assert past is not None and v_prev is not None and a_prev is not None
        n = v_raw.shape
        if v_raw.ndim != 1 or past.ndim != 2 or not all(
                is_kernel_vector(x, n) for x in (a_raw, speed_mps, v_prev, a_prev)) \
                or not v_raw.flags.c_contiguous \
                or any(c.size not in (1, n[0]) for c in self._kernel_consts) \
                or any(t is not None and t.size not in (1, n[0]) for t in self._kernel_tube):
            return None
        v, a, jerk = np.empty(n), np.empty(n), np.empty(n)
        passed = np.empty(n, bool)
        self._kernel(v, a, jerk, passed, v_raw, a_raw, speed_mps, v_prev, a_prev,
                     past[self._k], *self._kernel_consts, *self._kernel_tube, dt_s,
                     float(past.shape[0]), 1.0 / self.return_time_s)
        self._k = (self._k + 1) % past.shape[0]
        self._v = v
        self._a = a
        self.passed = passed
        return v.copy(), a.copy(), jerk
