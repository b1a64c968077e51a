"""The egos' forward radar: range and range-rate with noise, bias, cycle, latency and beam.

What an ACC car knows of its leader comes from a radar, not from the simulator.  Per
ego and per measurement cycle (``update_period_s``, a whole number ``N`` of steps
``dt``) the radar measures, of the leader in its lane,

    r_m  = gap + b_r + sigma_r n_1                 (range, m)
    rr_m = (v_l - v) + b_rr + sigma_rr n_2         (range-rate, m/s)

with ``n_1, n_2`` independent standard normal draws from the scenario's seeded
generator, and reports it ``latency_s`` (``L`` steps) later; between two cycles the
last report is held.  A leader is detected when it is within the detection range
(``ego.radar_range_m``, applied by the caller) and inside the azimuth field of view,
``|bearing| <= field_of_view_deg / 2``, the bearing measured from the ego's heading
(on a curve a far leader leaves the beam: no leader, speed mode).

What the ACC law gets at step ``k``, from the report of the cycle
``m = N floor((k - L) / N)``, with ``estimator = "derivative"`` (the tracker below
replaces the three lines)::

    gap_hat    = r_m[m]
    v_l_hat    = v[k] + rr_m[m]                    (own speed from the wheels, exact)
    a_l_hat[k] = c a_l_hat[k-1] + (v_l_hat[k] - v_l_hat[k-1]) / (T_a + dt),
                 c = T_a / (T_a + dt)

The leader's acceleration is *estimated*, never measured: ``a_l_hat`` is the leader
speed estimate differentiated through a first-order low-pass of time constant
``T_a = accel_filter_s``, i.e. ``s / (T_a s + 1)`` discretised by backward Euler,
``(1 - z^-1) / (T_a + dt - T_a z^-1)`` (the PID's filtered derivative has the same
form).  It is linear and time-invariant, so the string-stability analysis
(`analysis.string_freq`) contains it exactly; it has one parameter whose trade-off is
explicit; and for white range-rate noise of standard deviation ``sigma_rr`` its
output noise is, exactly,

    std(a_l_hat) = sigma_rr sqrt(2 / (1 + c)) / (T_a + dt)

(the sum of the squared impulse response), while its phase lag at ``w`` is
``atan(w T_a)`` (continuous form).  The time constant ``T_a = 0.8 s`` is chosen on the
SMC's string (the PID does not read the leader's acceleration): its minimum
string-stable time gap with the default radar at dt = 0.1 s is 2.44 / 2.27 / 2.22 /
2.20 / 2.21 / 2.23 / 2.28 s for T_a = 0.3 / 0.4 / 0.5 / 0.6 / 0.8 / 1.0 / 1.5 s
(a shorter filter passes more of the differentiator's high-frequency gain into the
loop, a longer one more lag): flat near its minimum, where 0.8 s costs 0.4 % of time gap
against the best and gives 0.14 m/s^2 of noise (0.18 at 0.6 s) for the LRR3's
0.12 m/s at dt = 0.1 s; its lag at the bundled 0.08 Hz excitation is 22 degrees.  This
is ``estimator = "derivative"``, the default.

The object tracker (``estimator = "tracker"``)
---------------------------------------------
The usual alternative in radar target tracking: one Kalman filter per object
over both measurements.  Its model is the textbook constant-acceleration (continuous
Wiener-process acceleration) model of Bar-Shalom, Li & Kirubarajan (2001),
*Estimation with Applications to Tracking and Navigation*, Wiley, ch. 6: the state
``x = (p_l, v_l, a_l)`` of the *leader* (position, speed, acceleration) moves with
constant acceleration over a cycle ``T_u`` and its jerk is white with spectral density
``q``, so the transition and the process-noise covariance over one cycle are::

    Phi = [[1, T, T^2/2], [0, 1, T], [0, 0, 1]]
    Q   = q [[T^5/20, T^4/8, T^3/6], [T^4/8, T^3/3, T^2/2], [T^3/6, T^2/2, T]]

It is tracked in the frame of the ego's own odometer ``d_e`` (the integral of the
wheel speed, SUMO's Euler position ``d_e[k] = d_e[k-1] + dt v[k]``), in which the
radar measures ``y = (r + d_e, rr + v_e)`` (the ego's values at the measurement's
time) with the noise covariance ``R = diag(sigma_r^2, sigma_rr^2)``: the ego's own
motion is known exactly and leaves the filter, what is left to estimate is only the
leader's manoeuvre.  The gain is the steady-state one (``tracker_gains``: the
discrete algebraic Riccati equation for the predicted covariance, ``K = P H' (H P H' +
R)^-1``), so the tracker is the fixed-gain alpha-beta-gamma filter of that model
generalised to two measurements, ``x[m] = A x[m-1] + K y[m]`` with ``A = (I - K H)
Phi``, once per new measurement; linear and time-invariant, so `analysis.string_freq`
contains it exactly (``S Phi_i`` of the leader speed, module docstring there).  The ACC
reads ``gap_hat = x_p - d_e``, ``v_l_hat = x_v`` and ``a_l_hat = x_a`` (all of the
measurement's time, like the derivative estimate; ``x_v`` and not ``v + x_v - v_e``:
adding the ego's own speed change over the latency feeds it back, measured: SMC
boundary 2.48 s instead of 2.19 s).  A new track starts at ``(r + d_e, rr + v_e, 0)``.
The design uses the radar's stated accuracies (floored at 1 mm and 1 mm/s: a noise-free
radar would make the design singular).

The process noise ``q`` *(ours)*: Bar-Shalom et al.'s rule for this model is that the
acceleration changes over a cycle by about ``sqrt(q T)``, which should be half to all
of the largest change the target makes, ``j_max T`` for a jerk ``j_max``; with the
2.5 m/s^3 that ISO 15622 lets an ACC car's own jerk reach above 20 m/s (the leader of
an ACC string is itself one; a human's steady driving jerks less) and ``T = 0.1 s``,
``q`` lies in 0.16-0.63 m^2/s^5: ``TRACKER_JERK_PSD = 0.3``.  Its estimates' noise for
the LRR3 (`tracker_noise_std`): 0.033 m, 0.068 m/s and 0.16 m/s^2 (the derivative:
0.1 m raw, 0.12 m/s raw and 0.14 m/s^2, but white up to the Nyquist frequency, where
the tracker's rolls off).  Measured on the bundled ``highway`` (400 s, envelope off)
and in the analysis (README, "The sensor"): the SMC's string-stable boundary 2.19 s
(derivative: 2.21 s), its force noise 6 % lower, its steady reversals 4.9 /s (6.6),
its rms gap error 0.86 m (1.16 m); the PID's boundary 1.72 s (1.67 s: its gap and
leader speed lag now) and its force noise halved.  ``q`` trades noise for lag: 0.03
gives the SMC 0.33 of ``u`` noise (0.83 at 0.3) and a 2.60 s boundary, 3 gives 1.92 and
1.73 s.  Not the default: the PID's boundary moves and the bundled measurements behind
the radar (the string verdicts' spread, the sweeps) were made with the derivative.

A new track starts (estimate reset: ``a_l_hat = 0``, no derivative across it) when the
report goes from "no target" to "target", or when the range jumps by more than
`TRACK_GATE_M` plus the range-rate's travel over a cycle (a cut-in: another car).

In the linear analysis the sensor is three operators: the report
``S = z^-L (1 - z^-N) / (N (1 - z^-1))`` (latency and the cycle's hold; the hold is a
periodic operation and this is its component at the input frequency, exact for the
sensor alone, an approximation in the loop that leaves out the aliased components
near ``2 pi / T_u``, filtered by the car), ``gap_hat = S G``, ``v_l_hat = v + S (v_l -
v)`` and ``a_l_hat = F v_l_hat``; with the tracker, ``gap_hat = S Phi_p v_l - S Int
v``, ``v_l_hat = S Phi_v v_l``, ``a_l_hat = S Phi_a v_l`` (``Phi_i`` the tracker's
responses at its cycle, `analysis.string_freq`).  Noise and a constant bias do not enter a linear
gain (the bias moves the equilibrium gap, the noise adds a response at every
frequency that a fit at one frequency averages out).

Defaults: the Bosch LRR3 long-range radar (77 GHz) as tabulated by F. de Ponte Mueller
(2017), *Survey on ranging sensors and cooperative techniques for relative positioning
of vehicles*, Sensors 17(2):271, table of automotive radars: range 250 m, azimuth
+-15 degrees, accuracy 0.1 m in range and 0.12 m/s in range-rate, cycle time 80 ms
(Bosch Engineering's LRR3 data sheet gives the same 0.5-250 m span).  The accuracies
are taken as the standard deviations of the noise and the bias as zero (a calibrated
sensor: a data sheet gives no bias); the latency, which the table does not give, as
one cycle (a cycle's object list leaves the sensor when the cycle ends).  The
co-simulation rounds the 80 ms up to a whole number of steps
(`scenarios.config.resolve`).

Numpy (scipy for the tracker's Riccati equation), vectorised over the string; no SUMO.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from acc_ctrl.errors import ConfigError
from acc_ctrl.kernels import kernels_module

__all__ = ["ESTIMATORS", "LRR3_CYCLE_S", "TRACKER_JERK_PSD", "TRACK_GATE_M", "Radar",
           "RadarParams", "TrackerGains", "accel_noise_std_mps2", "tracker_gains",
           "tracker_noise_std", "whole_steps"]

#: Bosch LRR3 (de Ponte Mueller 2017): cycle time, s.
LRR3_CYCLE_S = 0.08
#: Bosch LRR3: standard deviation of the range noise (its range accuracy), m.
LRR3_RANGE_NOISE_M = 0.1
#: Bosch LRR3: standard deviation of the range-rate noise (its velocity accuracy), m/s.
LRR3_RANGE_RATE_NOISE_MPS = 0.12
#: Bosch LRR3: azimuth field of view, +-15 degrees, degrees in all.
LRR3_FIELD_OF_VIEW_DEG = 30.0
#: Time constant of the leader-acceleration filter, s (ours; see the module docstring).
ACCEL_FILTER_S = 0.8
#: White relative-jerk spectral density q of the tracker's model, m^2/s^5 (ours; see
#: the module docstring, "The object tracker").
TRACKER_JERK_PSD = 0.3
#: How the leader's speed and acceleration are estimated: the object tracker (default)
#: or the former differentiating filter of the leader-speed estimate.
ESTIMATORS = ("tracker", "derivative")
#: Floor on the accuracies the tracker is designed for (a noise-free radar would make
#: the Kalman design singular): 1 mm, 1 mm/s.
_DESIGN_FLOOR = 1e-3
#: A range jump larger than this (plus the range-rate's travel over a cycle) starts a new
#: track, m: shorter than a car, larger than many standard deviations of the noise.
TRACK_GATE_M = 2.5


@dataclass(frozen=True)
class RadarParams:
    """One radar (the same for every ego).

    Parameters
    ----------
    range_noise_m : float
        Standard deviation of the range noise, m (>= 0).
    range_rate_noise_mps : float
        Standard deviation of the range-rate noise, m/s (>= 0).
    range_bias_m : float
        Constant range error, m.
    range_rate_bias_mps : float
        Constant range-rate error, m/s.
    update_period_s : float
        Measurement cycle, s (> 0; a whole number of steps in a run).
    latency_s : float
        Delay from measurement to report, s (>= 0; a whole number of steps in a run).
    field_of_view_deg : float
        Azimuth field of view, degrees in all, in (0, 180]; centred on the heading.
    accel_filter_s : float
        Time constant T_a of the leader-acceleration filter, s (>= 0; 0: a plain
        backward difference); used by ``estimator = "derivative"`` only.
    estimator : {"tracker", "derivative"}
        ``tracker`` (default): the steady-state Kalman tracker of range, range-rate and
        relative acceleration (`tracker_gains`).  ``derivative``: the former estimate,
        the raw report and ``a_l_hat = F v_l_hat`` (reproduces earlier numbers).
    tracker_jerk_psd_m2ps5 : float
        Spectral density q of the tracker's white relative jerk, m^2/s^5 (> 0).
    """

    range_noise_m: float = LRR3_RANGE_NOISE_M
    range_rate_noise_mps: float = LRR3_RANGE_RATE_NOISE_MPS
    range_bias_m: float = 0.0
    range_rate_bias_mps: float = 0.0
    update_period_s: float = 0.1
    latency_s: float = 0.1
    field_of_view_deg: float = LRR3_FIELD_OF_VIEW_DEG
    accel_filter_s: float = ACCEL_FILTER_S
    estimator: str = "derivative"
    tracker_jerk_psd_m2ps5: float = TRACKER_JERK_PSD

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATORS:
            raise ConfigError("estimator", self.estimator, "must be tracker or derivative")
        q = float(self.tracker_jerk_psd_m2ps5)
        if not (math.isfinite(q) and q > 0.0):
            raise ConfigError("tracker_jerk_psd_m2ps5", self.tracker_jerk_psd_m2ps5,
                              "must be finite and > 0")
        for name in ("range_noise_m", "range_rate_noise_mps", "latency_s", "accel_filter_s"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(name, getattr(self, name), "must be finite and >= 0")
        for name in ("range_bias_m", "range_rate_bias_mps"):
            if not math.isfinite(float(getattr(self, name))):
                raise ConfigError(name, getattr(self, name), "must be finite")
        if not (math.isfinite(self.update_period_s) and self.update_period_s > 0.0):
            raise ConfigError("update_period_s", self.update_period_s, "must be finite and > 0")
        fov = float(self.field_of_view_deg)
        if not (math.isfinite(fov) and 0.0 < fov <= 180.0):
            raise ConfigError("field_of_view_deg", self.field_of_view_deg, "must be in (0, 180]")


def whole_steps(field: str, value_s: float, step_s: float, minimum: int) -> int:
    """``value_s / step_s`` as a whole number of steps (at least ``minimum``), else
    `ConfigError` naming ``field``."""
    ratio = value_s / step_s
    n = int(round(ratio))
    if abs(ratio - n) > 1e-6 or n < minimum:
        raise ConfigError(field, value_s, f"must be a whole multiple of the {step_s:g} s step")
    return n


def accel_noise_std_mps2(params: RadarParams, step_s: float) -> float:
    """Standard deviation (m/s^2) of the acceleration estimate for white range-rate noise
    at every step (``update_period_s = step_s``), ``sigma_rr sqrt(2/(1+c)) / (T_a + dt)``."""
    t_a = float(params.accel_filter_s)
    c = t_a / (t_a + step_s)
    return float(params.range_rate_noise_mps) * math.sqrt(2.0 / (1.0 + c)) / (t_a + step_s)


@dataclass(frozen=True)
class TrackerGains:
    """The steady-state tracker of one radar cycle ``T_u`` (see `tracker_gains`).

    Attributes
    ----------
    transition : ndarray (3, 3)
        ``Phi``: constant relative acceleration over ``T_u``.
    gain : ndarray (3, 2)
        Steady-state Kalman gain ``K`` (state from the innovations of range, m, and
        range-rate, m/s).
    closed : ndarray (3, 3)
        ``(I - K H) Phi``: ``x[m] = closed x[m-1] + K y[m]``.
    """

    transition: np.ndarray
    gain: np.ndarray
    closed: np.ndarray


def tracker_gains(params: RadarParams, cycle_s: float) -> TrackerGains:
    """The steady-state Kalman tracker for range and range-rate measured every
    ``cycle_s`` (module docstring, "The object tracker").

    State ``x = (r, dr/dt, d2r/dt2)`` (m, m/s, m/s^2), constant relative acceleration
    driven by white jerk of density ``q`` (the discretised continuous Wiener-process
    acceleration model), measurement ``y = (r, dr/dt) + noise`` with the radar's
    accuracies (floored at 1 mm, 1 mm/s).  The gain solves the discrete algebraic
    Riccati equation for the predicted covariance ``P``: ``K = P H' (H P H' + R)^-1``.
    """
    import scipy.linalg  # acc_ctrl may use scipy; imported here to keep radar light

    t = float(cycle_s)
    q = float(params.tracker_jerk_psd_m2ps5)
    phi = np.array([[1.0, t, 0.5 * t * t], [0.0, 1.0, t], [0.0, 0.0, 1.0]])
    qm = q * np.array([[t**5 / 20.0, t**4 / 8.0, t**3 / 6.0],
                       [t**4 / 8.0, t**3 / 3.0, t**2 / 2.0],
                       [t**3 / 6.0, t**2 / 2.0, t]])
    h = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    sr = max(float(params.range_noise_m), _DESIGN_FLOOR)
    srr = max(float(params.range_rate_noise_mps), _DESIGN_FLOOR)
    rm = np.diag([sr * sr, srr * srr])
    p = scipy.linalg.solve_discrete_are(phi.T, h.T, qm, rm)
    k = p @ h.T @ np.linalg.inv(h @ p @ h.T + rm)
    return TrackerGains(phi, k, (np.eye(3) - k @ h) @ phi)


def tracker_noise_std(params: RadarParams, cycle_s: float,
                      n_cycles: int = 5000) -> np.ndarray:
    """Standard deviations of the tracker's range, range-rate and relative-acceleration
    estimates (m, m/s, m/s^2) for the radar's white measurement noise (the actual
    noise, not the design floor): the root sum of squares of the impulse responses."""
    g = tracker_gains(params, cycle_s)
    sig = np.array([float(params.range_noise_m), float(params.range_rate_noise_mps)])
    x = g.gain * sig
    total = np.zeros(3)
    for _ in range(n_cycles):
        total += np.sum(x * x, axis=1)
        x = g.closed @ x
    return np.sqrt(total)


class Radar:
    """The radars of a string of ``n`` egos, stepped once per simulation step.

    Parameters
    ----------
    params : RadarParams
    n : int
        Egos.
    step_s : float
        Simulation step dt, s.
    rng : numpy.random.Generator
        Source of the noise (seeded by the scenario).

    After `step`, the attributes ``gap_m`` (inf: no target), ``seen``,
    ``range_rate_mps`` (views of the report ring: valid until the next step),
    ``leader_speed_mps`` and ``leader_accel_mps2`` (0 without a target) hold what the
    ACC law reads (see the module docstring); ``new_tracks`` counts the tracks started.
    """

    def __init__(self, params: RadarParams, n: int, step_s: float,
                 rng: np.random.Generator) -> None:
        self.params = params
        self.n = n
        self.step_s = float(step_s)
        self.update_steps = whole_steps("update_period_s", params.update_period_s, step_s, 1)
        self.latency_steps = whole_steps("latency_s", params.latency_s, step_s, 0)
        self._rng = rng
        self._half_fov = 0.5 * math.radians(float(params.field_of_view_deg))
        self._depth = self.latency_steps + 1
        # What the sensor holds (its last measurement) at each of the last L + 1 steps.
        self._ring_r = np.full((self._depth, n), np.inf)
        self._ring_rr = np.zeros((self._depth, n))
        self._ring_seen = np.zeros((self._depth, n), dtype=bool)
        # The ego's own odometer and speed at each measurement (the tracker's frame).
        self._ring_de = np.zeros((self._depth, n))
        self._ring_ve = np.zeros((self._depth, n))
        self._odometer_m = np.zeros(n)
        self._ring_k = np.zeros(self._depth, dtype=np.int64)  # the measurement's step
        self._tracked_k = -1  # the step of the last measurement the tracker took in
        t_a = float(params.accel_filter_s)
        self._c = t_a / (t_a + self.step_s)
        self._g = 1.0 / (t_a + self.step_s)
        self._gate_m = TRACK_GATE_M
        self._travel_s = self.update_steps * self.step_s
        self._noisy = params.range_noise_m > 0.0 or params.range_rate_noise_mps > 0.0
        self._started = False
        self._prev_v_hat = np.zeros(n)
        self._prev_r = np.zeros(n)  # the last reported range of a seen target (finite)
        self._prev_seen = np.zeros(n, dtype=bool)
        self._tracker = None if params.estimator != "tracker" else tracker_gains(
            params, self.update_steps * self.step_s)
        self._x = np.zeros((3, n))  # tracker state (r, dr/dt, d2r/dt2) per ego
        self._prev_v = np.zeros(n)
        self.gap_hat_m = np.full(n, np.inf)
        # The report of the current step (views into the ring: valid until the next step).
        self.gap_m: np.ndarray = self._ring_r[0]
        self.seen: np.ndarray = self._ring_seen[0]
        self.range_rate_mps: np.ndarray = self._ring_rr[0]
        self.leader_speed_mps = np.zeros(n)
        self.leader_accel_mps2 = np.zeros(n)
        self.new_tracks = 0
        # The compiled measurement and filtered report (`acc_ctrl.kernels`: the same
        # operations as `_measure` and `step` below); None: numpy.
        self._kernels = kernels_module()

    def _measure(self, slot: int, gap_m: np.ndarray, rel_speed_mps: np.ndarray,
                 bearing_rad: np.ndarray) -> None:
        """One cycle into the ring's ``slot``: detect, add bias and noise."""
        p = self.params
        kernels = self._kernels
        if kernels is not None:
            noise = self._rng.standard_normal((2, self.n)) if self._noisy else (None, None)
            kernels.radar_measure(
                self._ring_r[slot], self._ring_rr[slot], self._ring_seen[slot], gap_m,
                rel_speed_mps, bearing_rad, noise[0], noise[1], self._half_fov,
                float(p.range_bias_m), float(p.range_rate_bias_mps), float(p.range_noise_m),
                float(p.range_rate_noise_mps))
            return
        seen = self._ring_seen[slot]
        np.less_equal(np.abs(bearing_rad), self._half_fov, out=seen)
        seen &= np.isfinite(gap_m)
        r = gap_m + p.range_bias_m
        rr = rel_speed_mps + p.range_rate_bias_mps
        if self._noisy:
            noise = self._rng.standard_normal((2, self.n))
            r += p.range_noise_m * noise[0]
            rr += p.range_rate_noise_mps * noise[1]
        np.copyto(self._ring_r[slot], np.where(seen, r, np.inf))
        np.copyto(self._ring_rr[slot], np.where(seen, rr, 0.0))

    def step(self, k: int, gap_m: np.ndarray, rel_speed_mps: np.ndarray,
             bearing_rad: np.ndarray, ego_speed_mps: np.ndarray) -> None:
        """Step ``k``: the true gap (m, inf: none within range), the true relative speed
        ``v_l - v`` (m/s), the leader's bearing from the ego's heading (rad) and the ego's
        own speed (m/s), to the ACC's estimates (the attributes)."""
        depth = self._depth
        slot = k % depth
        if self._started:  # SUMO's Euler position update: x[k] = x[k-1] + dt v[k]
            self._odometer_m += self.step_s * ego_speed_mps
        rings = (self._ring_r, self._ring_rr, self._ring_seen, self._ring_de, self._ring_ve)
        if not self._started or k % self.update_steps == 0:
            self._measure(slot, gap_m, rel_speed_mps, bearing_rad)
            np.copyto(self._ring_de[slot], self._odometer_m)
            np.copyto(self._ring_ve[slot], ego_speed_mps)
            self._ring_k[slot] = k
            if not self._started:  # the radar has tracked before the run: every slot
                for ring in rings:  # holds the first report
                    ring[:] = ring[slot]
                self._ring_k[:] = k
        elif depth > 1:  # hold the last measurement
            last = (k - 1) % depth
            for ring in rings:
                ring[slot] = ring[last]
            self._ring_k[slot] = self._ring_k[last]
        out = (k - self.latency_steps) % depth
        r, rr, seen = self._ring_r[out], self._ring_rr[out], self._ring_seen[out]
        if self._started and self._tracker is None and self._kernels is not None:
            self.new_tracks += self._kernels.radar_filter(
                self.leader_speed_mps, self.leader_accel_mps2, self._prev_v_hat,
                self._prev_r, self._prev_seen, r, rr, seen, ego_speed_mps, self._c,
                self._g, self._gate_m, self._travel_s)
            self.gap_m, self.seen, self.range_rate_mps = r, seen, rr
            return
        v_hat = ego_speed_mps + rr
        if self._started:
            jump = np.abs(r - self._prev_r) > self._gate_m + np.abs(rr) * self._travel_s
            new = seen & (~self._prev_seen | jump)
        else:
            new = seen.copy()
            self._started = True
        self.new_tracks += int(np.count_nonzero(new))
        if self._tracker is None:
            a = self.leader_accel_mps2
            a *= self._c
            a += self._g * (v_hat - self._prev_v_hat)
            a[new | ~seen] = 0.0
            np.copyto(self.leader_speed_mps, np.where(seen, v_hat, 0.0))
            self.gap_m = r
        else:
            self._track(k, r, rr, seen, new, ego_speed_mps, out)
        self.seen, self.range_rate_mps = seen, rr
        self._prev_v_hat = v_hat
        np.copyto(self._prev_r, r, where=seen)
        np.copyto(self._prev_seen, seen)

    def _track(self, k: int, r: np.ndarray, rr: np.ndarray, seen: np.ndarray,
               new: np.ndarray, ego_speed_mps: np.ndarray, out: int) -> None:
        """The tracker's step (module docstring, "The object tracker").  In the frame
        of the ego's odometer ``d_e`` the leader's position and speed are measured as
        ``r + d_e`` and ``dr/dt + v_e`` (the ego's values at the measurement); on a new
        measurement ``x = A x + K y``; a new track starts at ``(r + d_e, dr/dt + v_e,
        0)``.  The ACC reads ``gap_hat = x_r - d_e``, ``v_l_hat = x_v``, ``a_l_hat =
        x_a`` (all of the measurement's time)."""
        g = self._tracker
        assert g is not None
        d_e, v_e = self._ring_de[out], self._ring_ve[out]
        x = self._x
        if self._ring_k[out] != self._tracked_k:  # a new measurement (not a held copy)
            self._tracked_k = int(self._ring_k[out])
            y = np.vstack([np.where(seen, r, 0.0) + d_e, rr + v_e])
            x[:] = g.closed @ x + g.gain @ y
        if np.any(new):
            x[0, new], x[1, new], x[2, new] = r[new] + d_e[new], rr[new] + v_e[new], 0.0
        np.copyto(self.gap_hat_m, np.where(seen, x[0] - d_e, np.inf))
        self.gap_m = self.gap_hat_m
        np.copyto(self.leader_speed_mps, np.where(seen, x[1], 0.0))
        np.copyto(self.leader_accel_mps2, np.where(seen, x[2], 0.0))
