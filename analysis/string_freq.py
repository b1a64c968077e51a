"""Frequency-domain string stability of the ACC string: ``Gamma(jw) = V_i / V_{i-1}``.

One follower is linearised around a steady speed ``v0`` and closed with its speed
controller and the ACC spacing law of `acc_ctrl.spacing`; the predecessor's speed is
the input and the follower's speed the output.  The string is string stable iff
``|Gamma(jw)| <= 1`` at every frequency (identical followers).

Loop (deviations from the equilibrium, Laplace variable ``s``)
--------------------------------------------------------------
Plant (MODEL.md Sec. 5), with ``b = 2 c_d |v0 + v_w|`` the drag slope::

    F = C1 e^{-tau s} / (T s + 1) U,        V = F / (M_eq s + b)

ACC law in gap mode (``acc_ctrl.spacing``, ``k_v = 1``), gap ``G = (V_p - V) / s``,
own acceleration ``A = s V``, the predecessor's acceleration ``A_l = s V_p`` (radar)
or ``s V_p e^{-L s}`` (V2V with latency ``L``)::

    V_r = V_p + k_g (G - h V) + k_a A_l
    A_r = A_l + k_g (V_p - V - h A)

Speed controllers, written as ``U = K_v V + K_F F + K_r V_r + K_a A_r``:

* PID (``acc_ctrl.pid``), ``e = V_r - V``, derivative ``Kd s / (Tf s + 1)`` of ``-v``
  (on the measurement) or of ``e``::

      K_r = Kp + Ki/s (+ Kd s/(Tf s + 1) if on the error),
      K_v = -(Kp + Ki/s) - Kd s/(Tf s + 1),  K_F = K_a = 0

* SMC (``acc_ctrl.smc``), with the model acceleration ``a_hat = (F - R(v)) / M`` and
  the co-simulation's zero jerk feed-forward.  Linearising
  ``x2d = M (a_r - k1 (v - v_r)) + R(v)``, ``s2 = F - x2d``,
  ``dx2d = M (-k1 (a_hat - a_r)) + b a_hat`` and ``C1 u = T (dx2d - k2 s2) + F``::

      C1 K_F = 1 + T ((b - M k1) / M - k2)
      C1 K_v = T ((M k1 - b) b / M - k2 M k1 + k2 b)
      C1 K_a = T M (k1 + k2),       C1 K_r = T M k1 k2

  On the delay-free design model this gives ``V = ((k1 + k2) A_r + k1 k2 V_r) /
  ((s + k1)(s + k2))``: the cascade of Eq. 46-47 (a unit transfer only with the jerk).

Substituting ``V = P_v U``, ``F = P_F U`` and ``G = Int (V_p - V)`` leaves one scalar
equation per frequency::

    U [1 - K_v P_v - K_F P_F + K_r k_g (Int + h) P_v + K_a k_g (1 + h D) P_v]
        = K_r (1 + k_g Int + k_a D_l) + K_a (D_l + k_g),        Gamma = P_v U / V_p

with ``Int = 1/s``, ``D = s``, ``D_l = s e^{-L s}`` in continuous time.

Sampled form (``sample_time_s = dt``)
-------------------------------------
The co-simulation samples everything at the SUMO step ``dt``: ``z = e^{j w dt}``,
the plant is its exact zero-order-hold discretisation with the delay
``z^{-tau/dt}``, SUMO's Euler position update makes the gap ``G = dt z/(z - 1)
(V_p - V)``, the measured accelerations are backward differences
``D = (1 - z^{-1}) / dt`` (``HevPlant.accel_mps2`` and SUMO's ``getAcceleration``),
the PID integral is ``Ki dt / (z - 1)`` (forward Euler, output before the update)
and its derivative ``Kd (1 - z^{-1}) / (Tf + dt - Tf z^{-1})`` (backward Euler); the
V2V latency is ``z^{-L/dt}``.  This is the transfer between the sampled speeds the
co-simulation records, so it is what a SUMO run measures; the continuous form is
the textbook one.

The sensor (``sensor``)
----------------------
With the ideal sensor (``sensor=None``) the law reads the true gap ``G``, the true
``V_p`` and ``A_l = D V_p`` (SUMO's backward-difference acceleration).  With a radar
(`acc_ctrl.radar.RadarParams`) it reads its reports: with the report operator ``S``
(latency ``L`` and the cycle's hold of ``N`` steps) and the acceleration filter ``F``
of time constant ``T_a``::

    G_hat = S G,   V_p_hat = V + S (V_p - V),   A_l = F V_p_hat  (radar)
                                              or  D_l V_p        (V2V: ``v2v_accel``)
    sampled:    S = z^{-L/dt} (1 - z^{-N}) / (N (1 - z^{-1})),
                F = (1 - z^{-1}) / (T_a + dt - T_a z^{-1})
    continuous: S = e^{-L s} (1 - e^{-N dt s}) / (N dt s),   F = s / (T_a s + 1)

With the object tracker (``estimator = "tracker"``, `acc_ctrl.radar.tracker_gains`:
``x[m] = A x[m-1] + K y[m]`` at its cycle ``T_u = N dt``) the radar's measurements in
the ego's odometer frame are ``S Int V_p`` and ``S V_p`` (the ego's own position and
speed cancel), so with ``M(z_u) = (I - A z_u^-1)^-1 K`` and ``Phi_i = M_i0 Int +
M_i1``::

    G_hat = S Phi_p V_p - S Int V,   V_p_hat = S Phi_v V_p,   A_l = S Phi_a V_p

(``z_u = z^N``; the tracker updates on each new measurement and is held in between,
so ``S`` is again the hold's component at the input frequency).  Each input of the ACC
law is written as (coefficient of ``V_p``, coefficient of ``V``) before the scalar
equation above is solved (`_gamma`).  The hold is a periodic
operation; ``S`` is its component at the input frequency (what a sine fit at ``w0``
measures), exact at ``N = 1`` (the default at dt = 0.1 s).  The radar's noise and bias
do not enter: a linear gain has no place for a constant offset (it moves the
equilibrium gap) or for a random input (it adds a response at every frequency, which a
fit at ``w0`` averages out), so a noisy SUMO run is compared with ``Gamma`` through its
sine fit at ``w0``.

SUMO's ACC and CACC (``sumo_acc_gamma``, ``sumo_cacc_gamma``)
------------------------------------------------------------
``MSCFModel_ACC`` (Milanes & Shladover 2014; Xiao, Wang & van Arem 2017) sets
``v_{k+1} = v_k + dt a_k`` with ``a_k = k_s (gap_k - h v_k) + k_v (v_{l,k} - v_k)`` and
no actuator lag (the vehicle's "lag" is the one-step speed update).  Its defaults:
gap control ``k_s = 0.23 /s^2``, ``k_v = 0.07 /s`` (only used when ``|v - v_des| <
0.1 m/s`` with ``v_des`` the lane speed limit, i.e. never in a platoon below the
limit), gap closing ``0.04``, ``0.8`` (spacing error >= 0) and collision avoidance
``0.8``, ``0.23`` (spacing error < 0).  Behind a leader slower than the limit the
model therefore switches between the last two with the sign of the spacing error: it
is piecewise linear, and each regime has its own ``Gamma``.

``MSCFModel_CACC`` behind a CACC predecessor sets ``v_{k+1} = v_k + K_g e_k + K_d
(v_{l,k} - v_k - h a_k)`` (gains per SUMO step of 0.1 s, rescaled for shorter steps),
``e = gap - h v``; defaults gap mode ``0.45, 0.0125`` (``0 < e < 0.2 m``), collision
avoidance ``0.45, 0.05`` (``e < 0``), gap closing ``0.005, 0.05`` (``e >= 0.2 m``).
It, too, switches with the spacing error, and a sinusoid of a few tenths of a m/s
already drives ``e`` through all three regimes every period, so no single linear
``Gamma`` describes it: the per-regime ``Gamma`` are given for reference and the
verdict comes from SUMO runs.

Imports numpy, scipy, python-control and ``acc_ctrl`` only (no SUMO).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Union

import numpy as np
import scipy.linalg
import scipy.optimize

from acc_ctrl.errors import ConfigError
from acc_ctrl.linear import _scalar, drag_slope_n_per_mps, pade_unit_constant
from acc_ctrl.params import PAPER_VEHICLE, VehicleParams
from acc_ctrl.pid import PidParams
from acc_ctrl.radar import RadarParams, tracker_gains, whole_steps
from acc_ctrl.smc import SmcParams

if TYPE_CHECKING:
    import control

__all__ = [
    "DEFAULT_OMEGA_RAD_S",
    "PEAK_TOL",
    "SCENARIO_PID",
    "SUMO_ACC_REGIMES",
    "SUMO_CACC_REGIMES",
    "AccLoop",
    "SumoGains",
    "gamma_frequency_response",
    "gamma_interconnect",
    "gamma_peak",
    "min_stable_time_gap",
    "min_stable_time_gap_sumo",
    "smc_linear_gains",
    "sumo_acc_gamma",
    "sumo_cacc_gamma",
]

ControllerSpec = Union[Literal["pid", "smc"], PidParams, SmcParams]  # noqa: UP007 (alias at runtime)

#: The scenario schema's PID (``scenarios.config.schema.PidConfig``: the paper's gains, a
#: 0.1 s derivative filter, derivative on the measurement).  Output limits do not
#: enter the linear analysis.
SCENARIO_PID = PidParams(kp=2.14, ki=0.08, kd=1.81, derivative_filter_s=0.1)

#: Default frequency grid in rad/s: 1e-3 .. 30 rad/s, 4000 log-spaced points
#: (0.23 % spacing; the peak is then refined by a bounded scalar search).
DEFAULT_OMEGA_RAD_S = np.logspace(-3.0, np.log10(30.0), 4000)

#: Margin on 1 in the peak test.  |Gamma(0)| = 1 exactly for a constant time gap and
#: the evaluation is accurate to ~1e-13, so 1e-9 only absorbs rounding.
PEAK_TOL = 1e-9


@dataclass(frozen=True)
class AccLoop:
    """The ACC law around one follower (``acc_ctrl.spacing`` in gap mode).

    Parameters
    ----------
    time_gap_s : float
        Time gap h in s.
    gap_gain_per_s : float
        k_g in 1/s (scenario default 0.25 /s).
    v2v_accel_gain_s : float
        k_a in s: leader-acceleration feed-forward in ``v_ref`` (0 without V2V).
    v2v_latency_s : float
        Latency L in s of the predecessor's acceleration (V2V); 0 for the radar's
        differentiated speed.
    sample_time_s : float or None
        None: continuous time.  dt in s: the sampled co-simulation (see the module
        docstring).
    sensor : RadarParams or None
        The egos' radar (its latency, cycle and acceleration filter or tracker enter;
        noise and bias do not, but the radar's accuracies set the tracker's gain);
        None: the ideal sensor (true gap, leader speed and acceleration).
    v2v_accel : bool or None
        The leader's acceleration comes from V2V (delayed by ``v2v_latency_s``), not
        from the sensor: the cooperative mode, whatever ``v2v_accel_gain_s``.  None:
        when ``v2v_accel_gain_s > 0``.
    speed_gain : float
        k_v: weight of the relative speed in ``v_ref`` (dimensionless; 1 tracks the
        leader's speed, the default of `acc_ctrl.spacing.AccParams`).
    """

    time_gap_s: float = 1.5
    gap_gain_per_s: float = 0.25
    v2v_accel_gain_s: float = 0.0
    v2v_latency_s: float = 0.0
    sample_time_s: float | None = None
    sensor: RadarParams | None = None
    v2v_accel: bool | None = None
    speed_gain: float = 1.0

    def __post_init__(self) -> None:
        for name in ("time_gap_s", "gap_gain_per_s", "v2v_accel_gain_s", "v2v_latency_s",
                     "speed_gain"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0.0:
                raise ConfigError(name, v, "must be finite and >= 0")
        if self.sample_time_s is not None and not (self.sample_time_s > 0.0):
            raise ConfigError("sample_time_s", self.sample_time_s, "must be > 0 or None")


@dataclass(frozen=True)
class SumoGains:
    """One regime of SUMO's ACC/CACC law (see the module docstring).

    Parameters
    ----------
    space_gain : float
        ACC: k_s in 1/s^2 (acceleration per m of spacing error).  CACC: K_g per SUMO
        step, m/s of speed change per m of spacing error.
    speed_gain : float
        ACC: k_v in 1/s.  CACC: K_d per step (dimensionless).
    """

    space_gain: float
    speed_gain: float


#: MSCFModel_ACC defaults (SUMO 1.28 source, ``DEFAULT_GC_*``, ``DEFAULT_GCC_*``,
#: ``DEFAULT_CA_*``; docs: speedControlGainACC ... collisionAvoidanceGainSpeed).
SUMO_ACC_REGIMES: dict[str, SumoGains] = {
    "gap_control": SumoGains(0.23, 0.07),
    "gap_closing": SumoGains(0.04, 0.8),
    "collision_avoidance": SumoGains(0.8, 0.23),
}

#: MSCFModel_CACC defaults (``DEFAULT_GC_GAIN_GAP_CACC`` etc.), per 0.1 s step.
SUMO_CACC_REGIMES: dict[str, SumoGains] = {
    "gap_control": SumoGains(0.45, 0.0125),
    "gap_closing": SumoGains(0.005, 0.05),
    "collision_avoidance": SumoGains(0.45, 0.05),
}

_SUMO_CACC_STEP_S = 0.1  # the step the CACC gains are defined for


# ----------------------------------------------------------------------------- helpers
def _omega(omega_rad_s: np.ndarray | float) -> np.ndarray:
    w = np.atleast_1d(np.asarray(omega_rad_s, dtype=float))
    if w.size == 0 or np.any(~np.isfinite(w)) or np.any(w <= 0.0):
        raise ConfigError("omega_rad_s", "...", "must be finite, > 0 and non-empty")
    return w


def _controller(spec: ControllerSpec) -> PidParams | SmcParams:
    if isinstance(spec, (PidParams, SmcParams)):
        return spec
    if spec == "pid":
        return SCENARIO_PID
    if spec == "smc":
        return SmcParams()
    raise ConfigError("controller", spec, "must be pid, smc, PidParams or SmcParams")


@dataclass(frozen=True)
class _Ops:
    """Frequency responses of the loop's elementary operators on a grid."""

    integ: np.ndarray  # position from speed
    diff: np.ndarray  # measured acceleration from speed
    p_v: np.ndarray  # V / U
    p_f: np.ndarray  # F / U
    latency: np.ndarray  # V2V delay
    z: np.ndarray | None  # e^{j w dt} (sampled) or None
    s: np.ndarray  # j w


def _plant_ops(vehicle: VehicleParams, v0_mps: float, loop: AccLoop, w: np.ndarray) -> _Ops:
    m = _scalar(vehicle, "equivalent_mass_kg")
    c1 = _scalar(vehicle, "actuator_gain_n")
    lag = _scalar(vehicle, "actuator_lag_s")
    tau = _scalar(vehicle, "actuator_delay_s")
    b = drag_slope_n_per_mps(vehicle, v0_mps)
    s = 1j * w
    dt = loop.sample_time_s
    if dt is None:
        p_f = c1 * np.exp(-s * tau) / (lag * s + 1.0)
        p_v = p_f / (m * s + b)
        return _Ops(1.0 / s, s, p_v, p_f, np.exp(-s * loop.v2v_latency_s), None, s)
    z = np.exp(s * dt)
    a = np.array([[-b / m, 1.0 / m], [0.0, -1.0 / lag]])
    bb = np.array([[0.0], [c1 / lag]])
    aug = np.zeros((3, 3))
    aug[:2, :2] = a * dt
    aug[:2, 2:] = bb * dt
    e = scipy.linalg.expm(aug)
    ad, bd = e[:2, :2], e[:2, 2]
    # (zI - Ad)^{-1} Bd for every z, by the 2x2 adjugate.
    det = (z - ad[0, 0]) * (z - ad[1, 1]) - ad[0, 1] * ad[1, 0]
    x_v = ((z - ad[1, 1]) * bd[0] + ad[0, 1] * bd[1]) / det
    x_f = (ad[1, 0] * bd[0] + (z - ad[0, 0]) * bd[1]) / det
    n_del = tau / dt
    delay = z ** (-round(n_del)) if abs(n_del - round(n_del)) < 1e-9 else np.exp(-s * tau)
    n_lat = loop.v2v_latency_s / dt
    lat_s = loop.v2v_latency_s
    lat = z ** (-round(n_lat)) if abs(n_lat - round(n_lat)) < 1e-9 else np.exp(-s * lat_s)
    return _Ops(dt * z / (z - 1.0), (1.0 - 1.0 / z) / dt, x_v * delay, x_f * delay, lat, z, s)


def smc_linear_gains(
    smc: SmcParams, vehicle: VehicleParams, v0_mps: float
) -> tuple[float, float, float, float]:
    """Linear SMC law ``u = K_v v + K_F F + K_r v_r + K_a a_r`` around ``v0_mps``.

    Parameters
    ----------
    smc : SmcParams
        Gains k1, k2 in 1/s (``eta = 0`` assumed: the boundary layer is linear only
        near ``s2 = 0``, and its slope ``eta/phi`` adds to ``k2``; see Notes).
    vehicle : VehicleParams
        Nominal model (M_eq kg, c_d N/(m/s)^2, C1 N, T s).
    v0_mps : float
        Operating speed in m/s.

    Returns
    -------
    (K_v, K_F, K_r, K_a)
        In 1/(m/s), 1/N, 1/(m/s), 1/(m/s^2) of ``u`` (dimensionless).

    Notes
    -----
    Inside the boundary layer ``eta sat(s2/phi) = (eta/phi) s2``, so the switching
    term acts as ``k2 + eta/phi``; it is included that way.
    """
    m = _scalar(vehicle, "equivalent_mass_kg")
    c1 = _scalar(vehicle, "actuator_gain_n")
    lag = _scalar(vehicle, "actuator_lag_s")
    b = drag_slope_n_per_mps(vehicle, v0_mps)
    k1 = float(smc.k1_per_s)
    k2 = float(smc.k2_per_s) + float(smc.eta_n_per_s) / float(smc.boundary_layer_n)
    k_f = (1.0 + lag * ((b - m * k1) / m - k2)) / c1
    k_v = lag * ((m * k1 - b) * b / m - k2 * m * k1 + k2 * b) / c1
    k_a = lag * m * (k1 + k2) / c1
    k_r = lag * m * k1 * k2 / c1
    return k_v, k_f, k_r, k_a


def _controller_gains(
    ctl: PidParams | SmcParams, vehicle: VehicleParams, v0_mps: float, ops: _Ops, dt: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if isinstance(ctl, SmcParams):
        k_v, k_f, k_r, k_a = smc_linear_gains(ctl, vehicle, v0_mps)
        one = np.ones_like(ops.s)
        return k_v * one, k_f * one, k_r * one, k_a * one
    kp, ki, kd = float(ctl.kp), float(ctl.ki), float(ctl.kd)
    tf_s = float(ctl.derivative_filter_s)
    if dt is None:
        pi = kp + ki / ops.s
        dd = kd * ops.s / (tf_s * ops.s + 1.0)
    else:
        z = ops.z
        assert z is not None
        pi = kp + ki * dt / (z - 1.0)
        dd = kd * (1.0 - 1.0 / z) / (tf_s + dt - tf_s / z)
    zero = np.zeros_like(ops.s)
    k_r = pi + (dd if ctl.derivative_on == "error" else 0.0)
    k_v = -pi - dd
    return k_v, zero, k_r, zero


# ----------------------------------------------------------------------------- Gamma
def gamma_frequency_response(
    controller: ControllerSpec,
    omega_rad_s: np.ndarray | float,
    *,
    time_gap_s: float,
    vehicle: VehicleParams = PAPER_VEHICLE,
    v0_mps: float = 25.0,
    gap_gain_per_s: float = 0.25,
    v2v_accel_gain_s: float = 0.0,
    v2v_latency_s: float = 0.0,
    sample_time_s: float | None = None,
    sensor: RadarParams | None = None,
    v2v_accel: bool | None = None,
    speed_gain: float = 1.0,
) -> np.ndarray:
    """``Gamma(jw) = V_i / V_{i-1}`` of one HEV follower (see the module docstring).

    Parameters
    ----------
    controller : {"pid", "smc"} or PidParams or SmcParams
        Speed controller; the names give the scenario defaults (`SCENARIO_PID`,
        ``SmcParams()``: k1 = 0.5 /s, k2 = 1.5 /s).
    omega_rad_s : array_like
        Angular frequencies in rad/s (> 0).
    time_gap_s : float
        Time gap h in s.
    vehicle : VehicleParams
        Scalar vehicle parameters (plant and SMC model).
    v0_mps : float
        Operating speed in m/s (drag slope).
    gap_gain_per_s : float
        k_g in 1/s.
    v2v_accel_gain_s : float
        k_a in s (cooperative feed-forward; 0: radar only).
    v2v_latency_s : float
        Latency in s of the predecessor's acceleration.
    sample_time_s : float or None
        None: continuous time with the exact delay ``e^{-j w tau}``; dt in s: the
        sampled co-simulation.
    sensor : RadarParams or None
        The egos' radar (`acc_ctrl.radar`: latency, cycle and the acceleration filter
        or the tracker; noise and bias do not enter a linear gain); None: the ideal
        sensor.  In the
        cooperative mode the leader's acceleration is V2V's, the gap and the leader
        speed still the radar's.
    v2v_accel : bool or None
        The leader's acceleration from V2V (the cooperative mode); None: when
        ``v2v_accel_gain_s > 0``.
    speed_gain : float
        k_v, the weight of the relative speed in the desired speed (1: the default law).

    Returns
    -------
    numpy.ndarray of complex
        ``Gamma`` at each frequency (dimensionless), shape of ``omega_rad_s`` (1-D).
    """
    loop = AccLoop(time_gap_s, gap_gain_per_s, v2v_accel_gain_s, v2v_latency_s, sample_time_s,
                   sensor, v2v_accel, speed_gain)
    return _gamma(_controller(controller), _omega(omega_rad_s), vehicle, v0_mps, loop)


def _sensor_ops(loop: AccLoop, ops: _Ops) -> tuple[np.ndarray | float, np.ndarray | None]:
    """The radar's report operator ``S`` and acceleration filter ``F`` (module docstring
    of `acc_ctrl.radar`); ``(1, None)`` for the ideal sensor."""
    sp = loop.sensor
    if sp is None:
        return 1.0, None
    dt, s, t_a = loop.sample_time_s, ops.s, float(sp.accel_filter_s)
    if dt is None:
        t_u = float(sp.update_period_s)
        hold = (1.0 - np.exp(-s * t_u)) / (s * t_u)
        return np.exp(-s * float(sp.latency_s)) * hold, s / (t_a * s + 1.0)
    z = ops.z
    assert z is not None
    n_lat = whole_steps("sensor.latency_s", float(sp.latency_s), dt, 0)
    n_upd = whole_steps("sensor.update_period_s", float(sp.update_period_s), dt, 1)
    zi = 1.0 / z
    hold = (1.0 - zi**n_upd) / (n_upd * (1.0 - zi)) if n_upd > 1 else np.ones_like(z)
    return zi**n_lat * hold, (1.0 - zi) / (t_a + dt - t_a * zi)


def _tracker_ops(sp: RadarParams, loop: AccLoop, ops: _Ops
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tracker's leader position, speed and acceleration estimates per unit of
    ``V_p`` after the report ``S``: ``Phi_i = M_i0 Int + M_i1`` with ``M(z_u) = (I -
    A z_u^-1)^-1 K``, ``A = (I - K H) Phi``, the tracker running at its cycle ``T_u = N
    dt`` (``z_u = z^N``; continuous form: ``e^{s T_u}``, the sampled tracker seen as an
    operator on the continuous signal)."""
    dt = loop.sample_time_s
    if dt is None:
        t_u = float(sp.update_period_s)
        zu = np.exp(ops.s * t_u)
    else:
        n_upd = whole_steps("sensor.update_period_s", float(sp.update_period_s), dt, 1)
        t_u = n_upd * dt
        assert ops.z is not None
        zu = ops.z**n_upd
    a, k = _tracker_matrices(sp, t_u)
    # (I - A/z)^-1 = z (zI - A)^-1 = z adj(zI - A) / det(zI - A), by Cayley-Hamilton:
    # adj(zI - A) = z^2 I + z (A - c1 I) + (A^2 - c1 A + c2 I), det = z^3 - c1 z^2 + c2 z
    # - c3 (c1 the trace, c2 the sum of the principal 2x2 minors, c3 the determinant).
    c1 = float(np.trace(a))
    c2 = 0.5 * (c1 * c1 - float(np.trace(a @ a)))
    c3 = float(np.linalg.det(a))
    b1 = (a - c1 * np.eye(3)) @ k
    b2 = (a @ a - c1 * a + c2 * np.eye(3)) @ k
    det = ((zu - c1) * zu + c2) * zu - c3
    m = (zu[:, None, None] * (zu[:, None, None] ** 2 * k + zu[:, None, None] * b1 + b2)
         / det[:, None, None])
    out = [m[:, i, 0] * ops.integ + m[:, i, 1] for i in range(3)]
    return out[0], out[1], out[2]


@functools.lru_cache(maxsize=64)
def _tracker_matrices(sp: RadarParams, cycle_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``A = (I - K H) Phi`` and ``K`` of `acc_ctrl.radar.tracker_gains` (cached: the
    time-gap searches evaluate the same tracker many times)."""
    g = tracker_gains(sp, cycle_s)
    return g.closed, g.gain


def _gamma(
    ctl: PidParams | SmcParams, w: np.ndarray, vehicle: VehicleParams, v0_mps: float, loop: AccLoop
) -> np.ndarray:
    ops = _plant_ops(vehicle, v0_mps, loop, w)
    k_v, k_f, k_r, k_a = _controller_gains(ctl, vehicle, v0_mps, ops, loop.sample_time_s)
    h, kg, ka = loop.time_gap_s, loop.gap_gain_per_s, loop.v2v_accel_gain_s
    # Each input of the ACC law as (coefficient of V_p, coefficient of V): the gap
    # G = S Int (V_p - V), the leader speed V + S (V_p - V), the leader acceleration
    # from V2V (or the oracle) D_l V_p, or from the radar's filter F of its speed.
    report, filt = _sensor_ops(loop, ops)
    v2v = loop.v2v_accel if loop.v2v_accel is not None else ka > 0.0
    vl_p, vl_v = report, 1.0 - report
    g_p = report * ops.integ
    g_v = -g_p
    tracker = loop.sensor is not None and loop.sensor.estimator == "tracker"
    if tracker:
        # The tracker in the ego's odometer frame sees S Int V_p and S V_p only: its
        # estimates are S Phi_i V_p (`_tracker_ops`); the ego's own position at the
        # measurement (S Int V) is taken off the range; the leader's speed and
        # acceleration are the tracker's own (no V).
        phi_r, phi_v, phi_a = _tracker_ops(loop.sensor, loop, ops)
        g_p, g_v = report * phi_r, -report * ops.integ
        vl_p, vl_v = report * phi_v, 0.0
        filt = report * phi_a
    if filt is None or v2v:
        a_p, a_v = ops.diff * ops.latency, 0.0
    elif tracker:
        a_p, a_v = filt, 0.0
    else:
        a_p, a_v = filt * report, filt * (1.0 - report)
    kv = loop.speed_gain
    # V_r = V + k_v (V_l - V) + k_g (G - h V) + k_a A_l, A_r its rate
    r_p = kv * vl_p + kg * g_p + ka * a_p
    r_v = (1.0 - kv) + kv * vl_v + kg * g_v - kg * h + ka * a_v
    q_p = kv * a_p + kg * vl_p
    q_v = (1.0 - kv) * ops.diff + kv * a_v + kg * (vl_v - 1.0 - h * ops.diff)
    lhs = 1.0 - k_v * ops.p_v - k_f * ops.p_f - (k_r * r_v + k_a * q_v) * ops.p_v
    rhs = k_r * r_p + k_a * q_p
    return ops.p_v * rhs / lhs


def _peak_of(fun: Callable[[np.ndarray], np.ndarray], w: np.ndarray) -> tuple[float, float]:
    """Max of ``|fun|`` on the grid ``w``, refined between the neighbours of the best."""
    mag = np.abs(fun(w))
    i = int(np.argmax(mag))
    best, w_best = float(mag[i]), float(w[i])
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    if hi > lo:
        res = scipy.optimize.minimize_scalar(
            lambda x: -float(np.abs(fun(np.array([x])))[0]), bounds=(lo, hi), method="bounded",
            options={"xatol": 1e-9 * max(hi, 1e-12)},
        )
        if -res.fun > best:
            best, w_best = float(-res.fun), float(res.x)
    return best, w_best


def gamma_peak(
    controller: ControllerSpec,
    *,
    time_gap_s: float,
    omega_rad_s: np.ndarray | None = None,
    vehicle: VehicleParams = PAPER_VEHICLE,
    v0_mps: float = 25.0,
    gap_gain_per_s: float = 0.25,
    v2v_accel_gain_s: float = 0.0,
    v2v_latency_s: float = 0.0,
    sample_time_s: float | None = None,
    sensor: RadarParams | None = None,
    v2v_accel: bool | None = None,
    speed_gain: float = 1.0,
) -> tuple[float, float]:
    """Peak ``max_w |Gamma(jw)|`` and where it is.

    The grid (default `DEFAULT_OMEGA_RAD_S`, capped below the Nyquist frequency in
    the sampled form) is searched, then the maximum is refined between its two
    neighbours with a bounded scalar search.  Other parameters as in
    `gamma_frequency_response`.

    Returns
    -------
    (peak, omega_peak_rad_s) : tuple of float
        Dimensionless peak and its frequency in rad/s.
    """
    loop = AccLoop(time_gap_s, gap_gain_per_s, v2v_accel_gain_s, v2v_latency_s, sample_time_s,
                   sensor, v2v_accel, speed_gain)
    ctl = _controller(controller)
    w = _grid(omega_rad_s, sample_time_s)
    return _peak_of(lambda x: _gamma(ctl, x, vehicle, v0_mps, loop), w)


def _grid(omega_rad_s: np.ndarray | None, sample_time_s: float | None) -> np.ndarray:
    w = DEFAULT_OMEGA_RAD_S if omega_rad_s is None else _omega(omega_rad_s)
    if sample_time_s is not None:
        w = w[w < 0.999 * np.pi / sample_time_s]
    return w


def _bisect_time_gap(
    peak_of_h: Callable[[float], float], h_range_s: tuple[float, float], h_tol_s: float,
    n_scan: int = 40,
) -> float:
    """Smallest h in the range with ``peak(h) <= 1 + PEAK_TOL``.

    A coarse scan (``n_scan`` points) finds the first stable h; bisection between it
    and the last unstable one before it narrows the bracket to ``h_tol_s``.  Returns
    ``inf`` if no scanned h is stable and ``h_range_s[0]`` if the lowest is.
    """
    lo, hi = float(h_range_s[0]), float(h_range_s[1])
    if not (0.0 <= lo < hi) or not np.isfinite(hi):
        raise ConfigError("h_range_s", h_range_s, "must be 0 <= low < high, finite")
    grid = np.linspace(lo, hi, n_scan)
    ok = [peak_of_h(float(h)) <= 1.0 + PEAK_TOL for h in grid]
    if ok[0]:
        return lo
    if not any(ok):
        return float("inf")
    k = ok.index(True)
    a, b = float(grid[k - 1]), float(grid[k])
    while b - a > h_tol_s:
        mid = 0.5 * (a + b)
        if peak_of_h(mid) <= 1.0 + PEAK_TOL:
            b = mid
        else:
            a = mid
    return b


def min_stable_time_gap(
    controller: ControllerSpec,
    *,
    h_range_s: tuple[float, float] = (0.05, 6.0),
    h_tol_s: float = 1e-3,
    omega_rad_s: np.ndarray | None = None,
    vehicle: VehicleParams = PAPER_VEHICLE,
    v0_mps: float = 25.0,
    gap_gain_per_s: float = 0.25,
    v2v_accel_gain_s: float = 0.0,
    v2v_latency_s: float = 0.0,
    sample_time_s: float | None = None,
    sensor: RadarParams | None = None,
    v2v_accel: bool | None = None,
    speed_gain: float = 1.0,
) -> float:
    """Smallest time gap (s) with ``max_w |Gamma(jw)| <= 1``.

    Parameters
    ----------
    controller : {"pid", "smc"} or PidParams or SmcParams
        Speed controller.
    h_range_s : (float, float)
        Search range of the time gap in s.
    h_tol_s : float
        Width in s of the final bisection bracket; the returned h is its stable end.
    omega_rad_s : array_like, optional
        Frequency grid in rad/s (default `DEFAULT_OMEGA_RAD_S`).
    Other parameters
        As in `gamma_frequency_response`.

    Returns
    -------
    float
        The time gap in s, ``inf`` if none in the range is string stable.

    Notes
    -----
    Tolerances: ``|Gamma| <= 1 + PEAK_TOL`` (1e-9) on the grid plus the refined peak;
    the grid's lowest frequency 1e-3 rad/s bounds how well a low-frequency loss of
    string stability (``|Gamma|^2 = 1 + c w^2``, ``c > 0``) is seen: it is detected
    when ``c > 2e-3`` roughly, i.e. within well under 1e-3 s of h for these loops.
    The peak is assumed to fall with h past the first stable h (true for every loop
    here: ``h`` only adds damping ``k_g h`` to the spacing loop); the scan checks 40
    h values first so a non-monotone region would show as a stable island.
    """
    ctl = _controller(controller)
    w = _grid(omega_rad_s, sample_time_s)

    def peak(h: float) -> float:
        loop = AccLoop(h, gap_gain_per_s, v2v_accel_gain_s, v2v_latency_s, sample_time_s,
                       sensor, v2v_accel, speed_gain)
        return _peak_of(lambda x: _gamma(ctl, x, vehicle, v0_mps, loop), w)[0]

    return _bisect_time_gap(peak, h_range_s, h_tol_s)


# ----------------------------------------------------------------------------- SUMO
def sumo_acc_gamma(
    omega_rad_s: np.ndarray | float,
    *,
    time_gap_s: float,
    regime: str = "gap_closing",
    gains: SumoGains | None = None,
    sample_time_s: float | None = 0.1,
) -> np.ndarray:
    """``Gamma(jw)`` of SUMO's ACC model in one regime (no actuator lag).

    Parameters
    ----------
    omega_rad_s : array_like
        Angular frequencies in rad/s.
    time_gap_s : float
        SUMO's ``tau`` (the ACC time gap) in s.
    regime : {"gap_control", "gap_closing", "collision_avoidance"}
        Which default gain pair (`SUMO_ACC_REGIMES`), unless ``gains`` is given.
    gains : SumoGains, optional
        k_s in 1/s^2 and k_v in 1/s.
    sample_time_s : float or None
        SUMO step in s (``v_{k+1} = v_k + dt a_k``, Euler positions); None for the
        continuous limit ``s^2 V = k_s (G - h V) + k_v (V_l - V)``.

    Returns
    -------
    numpy.ndarray of complex
        ``Gamma`` (dimensionless).
    """
    g = gains if gains is not None else _regime(SUMO_ACC_REGIMES, regime)
    w = _omega(omega_rad_s)
    ks, kv, h = g.space_gain, g.speed_gain, float(time_gap_s)
    s = 1j * w
    if sample_time_s is None:
        return (kv * s + ks) / (s * s + (kv + ks * h) * s + ks)
    dt = float(sample_time_s)
    z = np.exp(s * dt)
    integ = dt * z / (z - 1.0)
    # (z - 1) V = dt [k_v (V_l - V) + k_s (Int (V_l - V) - h V)]
    num = dt * (kv + ks * integ)
    return num / (z - 1.0 + dt * (kv + ks * integ + ks * h))


def sumo_cacc_gamma(
    omega_rad_s: np.ndarray | float,
    *,
    time_gap_s: float,
    regime: str = "gap_control",
    gains: SumoGains | None = None,
    sample_time_s: float = 0.1,
) -> np.ndarray:
    """``Gamma(jw)`` of SUMO's CACC model behind a CACC predecessor, one regime.

    ``v_{k+1} = v_k + K_g (gap_k - h v_k) + K_d (v_{l,k} - v_k - h a_k)`` with
    ``a_k = (v_k - v_{k-1}) / dt``; gains per 0.1 s step (SUMO rescales the speed
    change for shorter steps, so the per-step gains scale with ``dt / 0.1``).

    Parameters
    ----------
    omega_rad_s : array_like
        Angular frequencies in rad/s.
    time_gap_s : float
        SUMO's ``tau`` in s.
    regime : {"gap_control", "gap_closing", "collision_avoidance"}
        Default gain pair (`SUMO_CACC_REGIMES`), unless ``gains`` is given.
    gains : SumoGains, optional
        ``K_g`` (1/step... m/s per m) and ``K_d`` (dimensionless), per 0.1 s.
    sample_time_s : float
        SUMO step in s.

    Returns
    -------
    numpy.ndarray of complex
        ``Gamma`` (dimensionless).
    """
    g = gains if gains is not None else _regime(SUMO_CACC_REGIMES, regime)
    w = _omega(omega_rad_s)
    dt = float(sample_time_s)
    scale = dt / _SUMO_CACC_STEP_S
    kg, kd, h = g.space_gain * scale, g.speed_gain * scale, float(time_gap_s)
    z = np.exp(1j * w * dt)
    integ = dt * z / (z - 1.0)
    diff = (1.0 - 1.0 / z) / dt
    num = kg * integ + kd
    return num / (z - 1.0 + kg * (integ + h) + kd * (1.0 + h * diff))


def _regime(table: dict[str, SumoGains], regime: str) -> SumoGains:
    if regime not in table:
        raise ConfigError("regime", regime, "must be one of " + ", ".join(table))
    return table[regime]


def min_stable_time_gap_sumo(
    model: Literal["sumo-acc", "sumo-cacc"],
    regime: str,
    *,
    h_range_s: tuple[float, float] = (0.05, 6.0),
    h_tol_s: float = 1e-3,
    sample_time_s: float = 0.1,
) -> float:
    """Smallest string-stable time gap (s) of one linear regime of SUMO's ACC/CACC."""
    w = _grid(None, sample_time_s)

    def peak(h: float) -> float:
        fun = sumo_acc_gamma if model == "sumo-acc" else sumo_cacc_gamma
        return _peak_of(
            lambda x: fun(x, time_gap_s=h, regime=regime, sample_time_s=sample_time_s), w
        )[0]

    return _bisect_time_gap(peak, h_range_s, h_tol_s)


# ----------------------------------------------------------------------------- check
def gamma_interconnect(
    controller: ControllerSpec,
    *,
    time_gap_s: float,
    vehicle: VehicleParams = PAPER_VEHICLE,
    v0_mps: float = 25.0,
    gap_gain_per_s: float = 0.25,
    v2v_accel_gain_s: float = 0.0,
    v2v_latency_s: float = 0.0,
    pade_order: int = 8,
    speed_gain: float = 1.0,
) -> Callable[[np.ndarray], np.ndarray]:
    """The same continuous loop built block by block with `control.interconnect`.

    An independent construction for tests: transfer-function blocks (actuator with a
    Padé delay of ``pade_order``, body, gap integrator, V2V latency), static blocks
    for the ACC law, and the speed controller as blocks of its own law (PID) or of
    `smc_linear_gains` (SMC).  The input is the predecessor's acceleration (so the
    predecessor's speed is a proper integrator output) and ``Gamma = H_v / H_vp``.

    Returns
    -------
    callable
        ``omega_rad_s -> Gamma(j omega)`` (complex array).
    """
    import control  # lazy: python-control costs about a second to import

    ctl = _controller(controller)
    m = _scalar(vehicle, "equivalent_mass_kg")
    c1 = _scalar(vehicle, "actuator_gain_n")
    lag = _scalar(vehicle, "actuator_lag_s")
    tau = _scalar(vehicle, "actuator_delay_s")
    b = drag_slope_n_per_mps(vehicle, v0_mps)
    h, kg, ka = float(time_gap_s), float(gap_gain_per_s), float(v2v_accel_gain_s)
    integ = control.tf([1.0], [1.0, 0.0])
    blocks = [
        _block(integ, inputs="a_p", outputs="v_p", name="pred"),
        _block(c1 * pade_unit_constant(tau, pade_order) * control.tf([1.0], [lag, 1.0]),
                      inputs="u", outputs="F", name="act"),
        _block(control.tf([1.0], [m, b]), inputs="F", outputs="v", name="body"),
        _block(integ, inputs="dv", outputs="g", name="gap"),
        _block(pade_unit_constant(v2v_latency_s, pade_order), inputs="a_p", outputs="a_l",
                      name="v2v"),
        control.summing_junction(["v_p", "-v"], "dv", name="rel"),
    ]
    # own acceleration from the plant's state equation (exactly s V)
    a_self = control.ss([], [], [], [[1.0 / m, -b / m]], inputs=["F", "v"], outputs=["a"],
                        name="accel")
    kv = float(speed_gain)
    vref = control.ss([], [], [], [[kv, kg, 1.0 - kv - kg * h, ka]],
                      inputs=["v_p", "g", "v", "a_l"], outputs=["v_r"], name="vref")
    aref = control.ss([], [], [], [[kv, kg, -kg, 1.0 - kv - kg * h]],
                      inputs=["a_l", "v_p", "v", "a"], outputs=["a_r"], name="aref")
    blocks += [a_self, vref, aref]
    if isinstance(ctl, SmcParams):
        k_v, k_f, k_r, k_a = smc_linear_gains(ctl, vehicle, v0_mps)
        law = control.ss([], [], [], [[k_v, k_f, k_r, k_a]], inputs=["v", "F", "v_r", "a_r"],
                         outputs=["u"], name="smc")
        blocks.append(law)
    else:
        kp, ki, kd = float(ctl.kp), float(ctl.ki), float(ctl.kd)
        tf_s = float(ctl.derivative_filter_s)
        blocks += [
            control.summing_junction(["v_r", "-v"], "e", name="err"),
            _block(control.tf([kp, ki], [1.0, 0.0]), inputs="e", outputs="u_pi", name="pi"),
            _block(control.tf([kd, 0.0], [tf_s, 1.0]),
                          inputs="e" if ctl.derivative_on == "error" else "nv",
                          outputs="u_d", name="d"),
            control.summing_junction(["u_pi", "u_d"], "u", name="pid"),
        ]
        if ctl.derivative_on != "error":
            neg = control.ss([], [], [], [[-1.0]], inputs=["v"], outputs=["nv"], name="neg")
            blocks.append(neg)
    ignore = [] if isinstance(ctl, SmcParams) else ["a_r"]  # the PID has no a_r input
    sys = control.interconnect(blocks, inputs=["a_p"], outputs=["v", "v_p"], ignore_outputs=ignore)

    def gamma(omega_rad_s: np.ndarray) -> np.ndarray:
        w = _omega(omega_rad_s)
        resp = sys(1j * w)  # (2, 1, n)
        resp = np.asarray(resp).reshape(2, -1)
        return resp[0] / resp[1]

    return gamma


def _block(
    tf: control.TransferFunction, *, inputs: str, outputs: str, name: str
) -> control.StateSpace:
    """A SISO transfer function as a named state-space block for `control.interconnect`."""
    import control  # lazy: python-control costs about a second to import

    return control.ss(tf, inputs=[inputs], outputs=[outputs], name=name)
