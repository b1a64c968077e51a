"""SUMO's own car-following models in numpy: one follower behind a given leader, many
parameter sets at once (the particles of a calibration).

Each model is SUMO 1.28's ``carFollowModel`` of the same name as it runs in the
co-simulation (step 0.1 s, Euler position update, ``actionStepLength`` one step, a
straight flat one-lane road, the leader driven by ``setSpeed``), so that a follower
fitted here behaves the same when SUMO drives it:

==============  ====================  =============================================
``name``        ``carFollowModel``    calibrated vType attributes
==============  ====================  =============================================
``sumo-acc``    ``ACC``               tau, minGap, accel, decel, the gap-closing and
                                      collision-avoidance gains
``sumo-cacc``   ``CACC``              tau, minGap, accel, decel, tauCACCToACC, the
                                      CACC's gap-control, gap-closing and collision-
                                      avoidance gains, its ACC law's gains as ``ACC``
``idm``         ``IDM``               tau, minGap, accel, decel, delta
``krauss``      ``Krauss``            tau, minGap, accel, decel (sigma held at 0)
==============  ====================  =============================================

One SUMO step, for every parameter set at once (``v``: the follower's speed,
``g``: the bumper-to-bumper gap, ``v_l``: the leader's speed, all at step ``k``;
SUMO plans every vehicle on the state of step ``k`` before any moves)::

    g' = g - minGap                                   SUMO's gap to the leader
    v_f = followSpeed(g', v, v_l)                     the model's own law
    v_pos = min(max(v_lane, v_min_comfort), v_f)      the lane's limit is no emergency
    v_min = min(v_min_comfort, max(v_pos, v - b_emergency dt))
    v(k+1) = max(v_min, min(v + a dt, maxSpeed, v_pos))            (finalizeSpeed)
    x(k+1) = x(k) + v(k+1) dt                                      (Euler update)

with ``v_lane = min(speed limit, maxSpeed)`` (a speed factor of exactly 1: the vType's
``speedFactor="1"`` *and* ``speedDev="0"``, else SUMO draws each car's factor around 1
and the IDM's desired speed with it), ``v_min_comfort =
max(v - decel dt, 0)`` and ``b_emergency`` the vType's ``emergencyDecel``.  The
laws (each class's ``_follow``) follow SUMO's sources ``MSCFModel.cpp``
(``maximumSafeFollowSpeed``, ``maximumSafeStopSpeedEuler``, ``brakeGapEuler``, the
emergency-deceleration correction), ``MSCFModel_ACC.cpp``, ``MSCFModel_CACC.cpp``,
``MSCFModel_IDM.cpp`` (one ``idmStepping`` iteration per 0.1 s step: SUMO rounds
``0.1 / 0.25`` to one) and ``MSCFModel_Krauss.cpp`` (no dawdling at sigma 0); the
driver-state perception errors SUMO can add are off (no driver-state device).  For
the CACC, SUMO's ``MSVehicle::executeMove`` also sets a next speed below
``0.1 NUMERICAL_EPS dt`` to 0 (it does so for every model; the others leave it out,
see `FollowerModel._snaps_to_halt`).
``tests/scenarios/test_car_following_sumo.py`` holds every model against SUMO itself.

Bounds of the calibrated parameters
-----------------------------------
They are wide enough for the measured commercial ACC cars (time gaps 1.1-1.2 s in
the OpenACC campaign: Makridis, Mattas, Anesiadou and Ciuffo 2021, *OpenACC. An open
database of car-following experiments to study the properties of commercial ACC
systems*, Transportation Research Part C 125, 103047) and inside what SUMO accepts
(``decel`` below the ``emergencyDecel`` of 9 m/s^2).  The IDM's follow the ranges of
Treiber and Kesting (2013), *Traffic Flow Dynamics*, Springer, ch. 11 (time gap
around 1-2 s, minimum gap of a few metres, maximum and comfortable accelerations of
order 1-3 m/s^2, acceleration exponent 4), widened so that a fit to automated cars
is not held at a bound.  The ACC's gains are bracketed around the values SUMO takes
from Milanes and Shladover (2014), *Modeling cooperative and autonomous adaptive
cruise control dynamic responses using experimental data*, Transportation Research
Part C 48, 285-300 (gap regulation 0.23 /s^2 and 0.07 /s) and Xiao, Wang and van
Arem (2017), *Realistic car-following models for microscopic simulation of adaptive
and cooperative adaptive cruise control vehicles*, Transportation Research Record
2623 (gap closing 0.04 /s^2 and 0.8 /s, collision avoidance 0.8 /s^2 and 0.23 /s),
one to two orders of magnitude either side.  Bounds of physical meaning and a cost on
spacing (not speed) are the practice that Punzo, Zheng and Montanino (2021), *About
calibration of car-following dynamics of automated and human-driven vehicles:
Methodology, guidelines and codes*, Transportation Research Part C 128, 103165,
recommend for calibrating car-following models on platoon data.

The ACC's gap-control pair (``gapControlGainSpace``, ``gapControlGainSpeed``) and
its speed-control gain act only within 0.1 m/s of the speed limit or beyond 100 m
of gap (SUMO's thresholds); a replayed platoon below the limit never reaches them,
so they stay at SUMO's defaults (they are not identifiable from such data).

The CACC (``sumo-cacc``) follows a CACC car with its own per-step law and any other
car (a measured one) with SUMO's ACC law at ``tauCACCToACC``; ``simulate``'s
``leader_is_cacc`` says which.  Its per-step gains are bracketed around SUMO's
defaults (Xiao, Wang and van Arem 2017): down by 10-22, up to 1 per step for the
spacing gains (a whole spacing error corrected in one step; the gap-closing one to
0.1) and 0.5 for the speed-error gains.  Its speed control (gain and the
``speedControlMinGap`` of 1.66 m) and the safe-speed margin
``collisionAvoidanceOverride`` stay at SUMO's defaults.  Its ``tau`` is also the
reaction time of the safe speed that bounds it: behind the replayed lead (9 m/s^2
of apparent deceleration) a CACC at SUMO's tau of 1.5 s and decel of 4.5 m/s^2
sits on that bound, not on its law.

Imports numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from acc_ctrl.errors import ConfigError

__all__ = [
    "FOLLOWER_MODELS",
    "FollowerModel",
    "ParamSpec",
    "leader_positions_m",
]

#: SUMO's ``NUMERICAL_EPS`` (m, or m/s where a speed is compared).
NUMERICAL_EPS = 1e-3
#: SUMO's ``EMERGENCY_DECEL_AMPLIFIER`` of ``maximumSafeFollowSpeed``.
EMERGENCY_DECEL_AMPLIFIER = 1.2
#: The project's vType values of SUMO-driven egos that are not calibrated (m/s^2, m/s).
EMERGENCY_DECEL_MPS2 = 9.0
MAX_SPEED_MPS = 70.0
#: ``decel`` of the replayed lead (its apparent deceleration, what a follower assumes
#: its leader can brake with), m/s^2.
LEADER_DECEL_MPS2 = 9.0
#: Frequencies (rad/s) on which `FollowerModel.string_gain` looks for the peak.
_OMEGA_MIN_RAD_S = 1e-3


@dataclass(frozen=True)
class ParamSpec:
    """One calibrated parameter of a SUMO car-following model.

    Attributes
    ----------
    name : str
        Name with its unit (``time_gap_s``).
    vtype_attr : str
        SUMO's vType attribute (``tau``).
    unit : str
        Unit, as text (``s``, ``m``, ``m/s^2``, ``1/s``, ``1/s^2``, ``-``).
    lower, upper : float
        Bounds of the calibration (inclusive).
    default : float
        SUMO's default (or the project's scenario default where it sets one).
    source : str
        Where the bounds come from (see the module docstring).
    """

    name: str
    vtype_attr: str
    unit: str
    lower: float
    upper: float
    default: float
    source: str


_TREIBER = "Treiber & Kesting 2013, Traffic Flow Dynamics, ch. 11 (widened)"
_OPENACC = "Makridis et al. 2021 (OpenACC, time gaps 1.1-1.2 s), widened"
_MILANES = "Milanes & Shladover 2014, TR-C 48 (0.23 /s^2, 0.07 /s), x/÷ 10-20"
_XIAO = "Xiao, Wang & van Arem 2017, TRR 2623 (SUMO's defaults), x/÷ 10-20"
_XIAO_STEP = ("Xiao, Wang & van Arem 2017, TRR 2623 (SUMO's CACC defaults, per 0.1 s step), "
              "÷ 10-22; up to 1 (K_g: a whole spacing error in one step) or 0.5 (K_d)")
_SUMO = "physical range; below SUMO's emergencyDecel (9 m/s^2)"


def _common(tau: float = 1.5, min_gap: float = 5.0) -> tuple[ParamSpec, ...]:
    """Time gap, standstill gap, accelerations: every SUMO model has them."""
    return (
        ParamSpec("time_gap_s", "tau", "s", 0.3, 3.0, tau, _OPENACC),
        ParamSpec("min_gap_m", "minGap", "m", 0.5, 10.0, min_gap, _OPENACC),
        ParamSpec("accel_mps2", "accel", "m/s^2", 0.3, 5.0, 2.6, _SUMO),
        ParamSpec("decel_mps2", "decel", "m/s^2", 0.5, 8.0, 4.5, _SUMO),
    )


def _brake_gap_euler(speed: np.ndarray, decel: np.ndarray, dt: float) -> np.ndarray:
    """SUMO's ``brakeGapEuler`` (headway 0): the distance covered braking with
    ``decel`` every step to a stop, m."""
    red = decel * dt
    steps = np.floor(speed / red)  # int() of a non-negative value
    return dt * (steps * speed - red * steps * (steps + 1.0) / 2.0)


def _max_safe_stop_speed_euler(gap: np.ndarray, decel: np.ndarray, headway: np.ndarray,
                               dt: float) -> np.ndarray:
    """SUMO's ``maximumSafeStopSpeedEuler``: the speed from which the vehicle stops
    within ``gap`` braking with ``decel`` after ``headway``, m/s."""
    g = gap - NUMERICAL_EPS
    b = decel * dt
    t = headway
    s = dt
    with np.errstate(invalid="ignore"):
        n = np.floor(0.5 - ((t + np.sqrt(s * s + 4.0 * (s * (2.0 * g / b - t) + t * t)) * -0.5)
                            / s))
    h = 0.5 * n * (n - 1.0) * b * s + n * b * t
    x = n * b + (g - h) / (n * s + t)
    return np.where(g < 0.0, 0.0, x)


@dataclass(frozen=True, eq=False)
class _Vt:
    """The per-particle vType values a step needs, each ``(P,)``."""

    tau: np.ndarray
    min_gap: np.ndarray
    accel: np.ndarray
    decel: np.ndarray
    extra: dict[str, np.ndarray]


@dataclass(eq=False)
class _Step:
    """What one step of a law needs besides the follower's state."""

    k: int
    dt: float
    v_lane: float  # min(speed limit, maxSpeed): the models' desired speed
    emergency_decel: float
    leader_decel: float
    b_leader: np.ndarray  # max(decel, leader's decel): the leader's assumed braking
    leader_is_cacc: bool
    max_speed: float = MAX_SPEED_MPS


@dataclass(frozen=True, eq=False)
class FollowerModel:
    """One SUMO car-following model (see the module docstring).

    Attributes
    ----------
    name : str
        ``ego.controller`` (``sumo-acc``, ``idm``, ...).
    sumo_model : str
        SUMO's ``carFollowModel``.
    params : tuple of ParamSpec
        The calibrated parameters, in the column order of a parameter row.
    fixed : mapping
        vType attributes held fixed (written with every row).
    """

    name: str
    sumo_model: str
    params: tuple[ParamSpec, ...]
    fixed: Mapping[str, str] = field(default_factory=dict)

    # ------------------------------------------------------------ parameter rows
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    @property
    def lower(self) -> np.ndarray:
        return np.array([p.lower for p in self.params])

    @property
    def upper(self) -> np.ndarray:
        return np.array([p.upper for p in self.params])

    @property
    def default(self) -> np.ndarray:
        """SUMO's (or the scenario's) values as one row ``(k,)``."""
        return np.array([p.default for p in self.params])

    def spec(self, vtype_attr: str) -> ParamSpec:
        """The parameter of a vType attribute; `KeyError` if not calibrated here."""
        for p in self.params:
            if p.vtype_attr == vtype_attr:
                return p
        raise KeyError(vtype_attr)

    def check_row(self, row: np.ndarray | list[float], where: str = "params") -> np.ndarray:
        """``row`` as ``(k,)`` floats, each finite and inside its bounds (`ConfigError`)."""
        r = np.asarray(row, dtype=float)
        if r.shape != (len(self.params),):
            raise ConfigError(where, list(np.ravel(r)),
                              f"{self.name} takes {len(self.params)} values "
                              f"({', '.join(self.names)})")
        for p, x in zip(self.params, r, strict=True):
            if not (math.isfinite(x) and p.lower <= x <= p.upper):
                raise ConfigError(f"{where}.{p.name}", float(x),
                                  f"must be in [{p.lower:g}, {p.upper:g}] {p.unit}")
        return r

    def row_from_vtype(self, attrs: Mapping[str, float]) -> np.ndarray:
        """A parameter row from vType attributes (the rest at their defaults)."""
        row = self.default.copy()
        for k, v in attrs.items():
            row[self.params.index(self.spec(k))] = float(v)
        return row

    def vtype_attributes(self, row: np.ndarray | list[float]) -> dict[str, str]:
        """SUMO vType attributes of one parameter row (``carFollowModel`` included),
        each value written so that SUMO reads back the same double."""
        r = self.check_row(row)
        out = {"carFollowModel": self.sumo_model, **self.fixed}
        out.update({p.vtype_attr: repr(float(x)) for p, x in zip(self.params, r, strict=True)})
        return out

    def _vt(self, params: np.ndarray) -> _Vt:
        cols = {p.vtype_attr: params[:, i] for i, p in enumerate(self.params)}
        return _Vt(tau=cols.pop("tau"), min_gap=cols.pop("minGap"), accel=cols.pop("accel"),
                   decel=cols.pop("decel"), extra=cols)

    # ------------------------------------------------------------ simulation
    def simulate(self, params: np.ndarray, leader_pos_m: np.ndarray,
                 leader_speed_mps: np.ndarray, leader_length_m: float, gap0_m: float,
                 speed0_mps: float, dt_s: float, *, speed_limit_mps: float = math.inf,
                 max_speed_mps: float = MAX_SPEED_MPS,
                 emergency_decel_mps2: float = EMERGENCY_DECEL_MPS2,
                 leader_decel_mps2: float = LEADER_DECEL_MPS2,
                 leader_is_cacc: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Followers with the parameter rows ``params`` behind one leader, as SUMO runs them.

        Parameters
        ----------
        params : ndarray (P, k)
            One parameter row per follower (particle), columns as `params`.
        leader_pos_m : ndarray (n_t,)
            The leader's front position at each step, m (on SUMO's lane, or any
            straight coordinate); its back is ``leader_pos_m - leader_length_m``.
        leader_speed_mps : ndarray (n_t,)
            The leader's speed at each step, m/s (what the follower reads).
        leader_length_m : float
            The leader's length, m.
        gap0_m, speed0_mps : float or ndarray (P,)
            The follower's bumper-to-bumper gap and speed at step 0, m and m/s.
        dt_s : float
            The step, s (SUMO's step length; the models' laws are per step).
        speed_limit_mps : float
            The road's speed limit, m/s (SUMO's lane speed; speed factor exactly 1).
        max_speed_mps : float
            The vType's ``maxSpeed``, m/s.
        emergency_decel_mps2 : float
            The vType's ``emergencyDecel``, m/s^2.
        leader_decel_mps2 : float
            The leader's apparent deceleration (its vType ``decel``), m/s^2.
        leader_is_cacc : bool
            ``sumo-cacc`` only: the leader is a CACC car too (SUMO's CACC mode; else
            the CACC follows it as an ACC).

        Returns
        -------
        speed_mps, gap_m : ndarray (P, n_t)
            The follower's speed and bumper-to-bumper gap at each step (step 0: the
            given initial values).
        """
        p = np.atleast_2d(np.asarray(params, dtype=float))
        if p.ndim != 2 or p.shape[1] != len(self.params):
            raise ConfigError("params", p.shape, f"must be (P, {len(self.params)}) "
                              f"({', '.join(self.names)})")
        if not np.all(np.isfinite(p)):
            raise ConfigError("params", "...", "must be finite")
        xl = np.asarray(leader_pos_m, dtype=float)
        vl = np.asarray(leader_speed_mps, dtype=float)
        if xl.ndim != 1 or vl.shape != xl.shape or xl.size < 1:
            raise ConfigError("leader_speed_mps", vl.shape,
                              f"must be one value per leader position {xl.shape}")
        if not dt_s > 0:
            raise ConfigError("dt_s", dt_s, "must be > 0")
        n_p, n_t = p.shape[0], xl.size
        vt = self._vt(p)
        dt = float(dt_s)
        v_lane = min(float(speed_limit_mps), float(max_speed_mps))
        speed = np.empty((n_p, n_t))
        gap = np.empty((n_p, n_t))
        speed[:, 0] = speed0_mps
        back = xl - float(leader_length_m)
        x = back[0] - np.broadcast_to(np.asarray(gap0_m, dtype=float), (n_p,))
        state = self._start(n_p)
        step = _Step(k=0, dt=dt, v_lane=v_lane, max_speed=float(max_speed_mps),
                     emergency_decel=float(emergency_decel_mps2),
                     leader_decel=float(leader_decel_mps2),
                     b_leader=np.maximum(vt.decel, float(leader_decel_mps2)),
                     leader_is_cacc=bool(leader_is_cacc))
        for k in range(n_t):
            g = back[k] - x
            gap[:, k] = g
            if k == n_t - 1:
                break
            step.k = k
            v = speed[:, k]
            g2p = g - vt.min_gap
            v_f = self._follow(vt, state, step, g2p, v, float(vl[k]))
            v_comfort = self._min_next_speed(vt, v, step)
            v_pos = np.minimum(np.maximum(v_lane, v_comfort), v_f)
            v_min = np.minimum(v_comfort, np.maximum(
                v_pos, np.maximum(v - emergency_decel_mps2 * dt, 0.0)))
            v_max = np.minimum(np.minimum(v + vt.accel * dt, max_speed_mps), v_pos)
            v_next = np.maximum(v_min, v_max)
            if self._snaps_to_halt:  # MSVehicle::executeMove: NUMERICAL_EPS_SPEED
                v_next = np.where(v_next < 0.1 * NUMERICAL_EPS * dt, 0.0, v_next)
            self._after_step(state, v_next, v, step)
            speed[:, k + 1] = v_next
            x = x + v_next * dt
        return speed, gap

    # Hooks of the models ------------------------------------------------------------
    #: SUMO sets a next speed below ``0.1 NUMERICAL_EPS dt`` (m/s) to 0 (for any model,
    #: a vehicle without stops); applied for the CACC only so far: the ACC, IDM and
    #: Krauss are checked against SUMO without it (runs that never creep to a halt).
    _snaps_to_halt: ClassVar[bool] = False

    def _start(self, n_p: int) -> dict[str, np.ndarray]:
        """Per-follower memory of the law (the ACC's control mode, the CACC's ...)."""
        return {}

    def _after_step(self, state: dict[str, np.ndarray], v_next: np.ndarray, v: np.ndarray,
                    step: _Step) -> None:
        """Update the law's memory with the speed SUMO realised."""

    def _min_next_speed(self, vt: _Vt, v: np.ndarray, step: _Step) -> np.ndarray:
        """SUMO's ``minNextSpeed`` (Euler): braking with ``decel`` for one step."""
        return np.maximum(v - vt.decel * step.dt, 0.0)

    def _follow(self, vt: _Vt, state: dict[str, np.ndarray], step: _Step, g2p: np.ndarray,
                v: np.ndarray, vl: float) -> np.ndarray:
        """SUMO's ``followSpeed``: the next speed the law asks for, m/s."""
        raise NotImplementedError

    @staticmethod
    def _safe_follow_speed(vt: _Vt, g2p: np.ndarray, v: np.ndarray, vl: float, step: _Step,
                           *, correct: bool = True) -> np.ndarray:
        """SUMO's ``maximumSafeFollowSpeed`` (Euler): the speed from which the follower
        can still stop behind a leader braking to a stop, with SUMO's correction where
        that would need more than ``decel`` (``correct``; off as at insertion)."""
        dt = step.dt
        stop = g2p + _brake_gap_euler(np.full_like(g2p, vl), step.b_leader, dt)
        x = _max_safe_stop_speed_euler(stop, vt.decel, vt.tau, dt)
        if not correct:
            return x
        need = (v - x) / dt
        hard = (need > vt.decel + NUMERICAL_EPS) & (vt.decel != step.emergency_decel)
        if np.any(hard):
            safe = EMERGENCY_DECEL_AMPLIFIER * _emergency_decel(
                g2p, v, vl, step.leader_decel, step.emergency_decel, dt)
            safe = np.minimum(np.maximum(safe, vt.decel), need)
            x = np.where(hard, np.maximum(v - safe * dt, 0.0), x)
        return x

    # ------------------------------------------------------------ string stability
    def linear_step(self, row: np.ndarray, speed_mps: float, *, speed_limit_mps: float,
                    dt_s: float, regime: str | None = None,
                    leader_is_cacc: bool = False) -> tuple[float, ...]:
        """Partial derivatives ``(df/dgap, df/dv, df/dv_l)`` of one step ``v(k+1) =
        f(gap, v, v_l)`` at the equilibrium at ``speed_mps`` (`string_gain`); a law
        that also reads the follower's last acceleration (the CACC behind a CACC car)
        adds ``df/dv(k-1)``."""
        raise ConfigError("model", self.name, "has no linearised string-stability model")

    def string_gain(self, row: np.ndarray | list[float], speed_mps: float, *,
                    speed_limit_mps: float = 36.0, dt_s: float = 0.1,
                    regime: str | None = None,
                    leader_is_cacc: bool = False) -> tuple[float, float]:
        """Peak of ``|Gamma|`` of the step linearised at ``speed_mps`` and its frequency.

        ``Gamma(z) = V / V_l`` of one follower (``z = exp(j w dt)``), from the step's
        partial derivatives ``f_g, f_v, f_l`` and ``f_p`` (on ``v(k-1)``; 0 but for
        the CACC behind a CACC car) (`linear_step`) and SUMO's Euler gap
        ``G = dt z / (z - 1) (V_l - V)``::

            Gamma = (f_l + f_g I) / (z - f_v - f_p / z + f_g I),      I = dt z / (z - 1)

        searched on ``0 < w < pi / dt``.  A peak above 1 is string unstable (for
        small deviations around the equilibrium).  ``regime``: which linear regime of
        a switching law (the ACC's, the CACC's); ``leader_is_cacc``: ``sumo-cacc``
        only, behind a CACC car (its CACC law) rather than any other (its ACC law).

        Returns
        -------
        (peak, freq_hz) : tuple of float
        """
        r = self.check_row(row)
        f = self.linear_step(r, float(speed_mps), speed_limit_mps=speed_limit_mps,
                             dt_s=dt_s, regime=regime, leader_is_cacc=leader_is_cacc)
        return _peak(f, dt_s)

    def gamma(self, row: np.ndarray | list[float], speed_mps: float,
              omega_rad_s: np.ndarray, *, speed_limit_mps: float = 36.0, dt_s: float = 0.1,
              regime: str | None = None, leader_is_cacc: bool = False) -> np.ndarray:
        """``Gamma(exp(j w dt))`` (complex) of `string_gain` on ``omega_rad_s``."""
        r = self.check_row(row)
        f = self.linear_step(r, float(speed_mps), speed_limit_mps=speed_limit_mps, dt_s=dt_s,
                             regime=regime, leader_is_cacc=leader_is_cacc)
        return _gamma(f, np.asarray(omega_rad_s, dtype=float), dt_s)


def _gamma(f: tuple[float, ...], w: np.ndarray, dt: float) -> np.ndarray:
    f_g, f_v, f_l = f[:3]
    f_p = f[3] if len(f) > 3 else 0.0
    z = np.exp(1j * w * dt)
    integ = dt * z / (z - 1.0)
    return (f_l + f_g * integ) / (z - f_v - f_p / z + f_g * integ)


def _peak(f: tuple[float, ...], dt: float) -> tuple[float, float]:
    w = np.logspace(math.log10(_OMEGA_MIN_RAD_S), math.log10(0.999 * math.pi / dt), 4000)
    mag = np.abs(_gamma(f, w, dt))
    i = int(np.argmax(mag))
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    fine = np.linspace(lo, hi, 201)
    mf = np.abs(_gamma(f, fine, dt))
    j = int(np.argmax(mf))
    return float(mf[j]), float(fine[j] / (2.0 * math.pi))


def _emergency_decel(g2p: np.ndarray, v: np.ndarray, vl: float, leader_decel: float,
                     emergency_decel: float, dt: float) -> np.ndarray:
    """SUMO's ``calculateEmergencyDeceleration``: the deceleration that stops behind a
    leader braking with its apparent deceleration, or, where that exceeds it, the one
    that matches the leader's speed within the gap, m/s^2."""
    pred_brake = 0.5 * vl * vl / leader_decel
    with np.errstate(divide="ignore", invalid="ignore"):
        b1 = 0.5 * v * v / (g2p + pred_brake)
        b2 = 0.5 * (v * v - vl * vl) / g2p
    return np.where(b1 <= leader_decel, b1,
                    np.where(g2p <= 0.0, -emergency_decel * dt, b2))


def leader_positions_m(speed_mps: np.ndarray, dt_s: float, pos0_m: float = 0.0) -> np.ndarray:
    """Positions of a vehicle SUMO moves at the speeds ``speed_mps`` (Euler:
    ``x(k+1) = x(k) + v(k+1) dt``), from ``pos0_m``, m."""
    v = np.asarray(speed_mps, dtype=float)
    out = np.empty_like(v)
    out[0] = pos0_m
    out[1:] = pos0_m + np.cumsum(v[1:] * float(dt_s))
    return out


# ------------------------------------------------------------------------- the models
class _Krauss(FollowerModel):
    """SUMO's ``Krauss``: the largest safe speed (stop behind a braking leader after
    the reaction time ``tau``), no faster than one step of ``accel``; sigma 0."""

    def _follow(self, vt, state, step, g2p, v, vl):  # type: ignore[no-untyped-def]
        safe = self._safe_follow_speed(vt, g2p, v, vl, step)
        return np.minimum(safe, np.minimum(v + vt.accel * step.dt, step.max_speed))

    def linear_step(self, row, speed_mps, *, speed_limit_mps, dt_s,  # type: ignore[no-untyped-def]
                    regime=None, leader_is_cacc=False):
        if regime is not None:
            raise ConfigError("regime", regime, "krauss has one regime")
        vt = self._vt(row[None, :])

        step = _Step(k=0, dt=dt_s, v_lane=speed_limit_mps, max_speed=MAX_SPEED_MPS,
                     emergency_decel=EMERGENCY_DECEL_MPS2, leader_decel=LEADER_DECEL_MPS2,
                     b_leader=np.maximum(vt.decel, LEADER_DECEL_MPS2), leader_is_cacc=False)

        def f(g: float, v: float, v_l: float) -> float:
            return float(self._safe_follow_speed(vt, np.array([g]) - vt.min_gap,
                                                 np.array([v]), v_l, step)[0])

        g_eq = _solve_equilibrium(lambda g: f(g, speed_mps, speed_mps) - speed_mps,
                                  float(vt.min_gap[0]), 1000.0)
        h = 1e-4
        return ((f(g_eq + h, speed_mps, speed_mps) - f(g_eq - h, speed_mps, speed_mps)) / (2 * h),
                (f(g_eq, speed_mps + h, speed_mps) - f(g_eq, speed_mps - h, speed_mps)) / (2 * h),
                (f(g_eq, speed_mps, speed_mps + h) - f(g_eq, speed_mps, speed_mps - h)) / (2 * h))


def _solve_equilibrium(fun, lo: float, hi: float) -> float:  # type: ignore[no-untyped-def]
    """The gap (m) in [lo, hi] where ``fun`` (increasing in the gap) crosses 0."""
    f_lo, f_hi = fun(lo), fun(hi)
    if f_lo > 0 or f_hi < 0:
        raise ConfigError("speed_mps", "...", "no equilibrium gap at that speed")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if fun(mid) > 0:
            hi = mid
        else:
            lo = mid
        if hi - lo < 1e-10:
            break
    return 0.5 * (lo + hi)


class _Idm(FollowerModel):
    """SUMO's ``IDM`` (Treiber, Hennecke & Helbing 2000), one Euler step per SUMO step::

        s* = minGap + max(0, v tau + v (v - v_l) / (2 sqrt(a b)))
        v' = max(0, v + dt a (1 - (v / v_0)^delta - (s* / gap)^2))

    ``gap`` bumper to bumper, ``v_0`` the lane's limit (``maxSpeed`` capped).  SUMO's
    IDM may brake harder than ``decel`` (up to 1.5 m/s^2 where ``decel`` is lower)."""

    def _min_next_speed(self, vt, v, step):  # type: ignore[no-untyped-def]
        b = np.maximum(vt.decel, min(step.emergency_decel, 1.5))
        return np.maximum(v - b * step.dt, 0.0)

    def _follow(self, vt, state, step, g2p, v, vl):  # type: ignore[no-untyped-def]
        dt, v_lane = step.dt, step.v_lane
        delta = vt.extra["delta"]
        two_sqrt_ab = 2.0 * np.sqrt(vt.accel * vt.decel)
        gap = np.maximum(NUMERICAL_EPS, g2p + vt.min_gap)
        s = np.maximum(0.0, v * vt.tau + v * (v - vl) / two_sqrt_ab) + vt.min_gap
        acc = vt.accel * (1.0 - (v / max(NUMERICAL_EPS, v_lane)) ** delta - (s * s) / (gap * gap))
        return np.maximum(0.0, v + acc * dt)

    def linear_step(self, row, speed_mps, *, speed_limit_mps, dt_s,  # type: ignore[no-untyped-def]
                    regime=None, leader_is_cacc=False):
        if regime is not None:
            raise ConfigError("regime", regime, "idm has one regime")
        vt = self._vt(row[None, :])
        a, b, tau, s0 = (float(vt.accel[0]), float(vt.decel[0]), float(vt.tau[0]),
                         float(vt.min_gap[0]))
        delta = float(vt.extra["delta"][0])
        v, v0 = speed_mps, min(speed_limit_mps, MAX_SPEED_MPS)
        free = 1.0 - (v / v0) ** delta
        if not (0 < v < v0 and free > 0):
            raise ConfigError("speed_mps", v, f"must be in (0, {v0:g}) m/s (the speed limit)")
        s_star = s0 + v * tau
        gap = s_star / math.sqrt(free)  # equilibrium: a (1 - (v/v0)^delta - (s*/gap)^2) = 0
        k = 2.0 * math.sqrt(a * b)
        ds_dv, ds_dvl = tau + v / k, -v / k
        f_g = dt_s * 2.0 * a * s_star ** 2 / gap ** 3
        f_v = 1.0 + dt_s * a * (-delta * v ** (delta - 1) / v0 ** delta
                                - 2.0 * s_star * ds_dv / gap ** 2)
        f_l = dt_s * a * (-2.0 * s_star * ds_dvl / gap ** 2)
        return f_g, f_v, f_l


#: MSCFModel_ACC's fixed thresholds: speed control beyond, gap control within, m.
ACC_SPEED_CONTROL_GAP_M = 120.0
ACC_GAP_CONTROL_GAP_M = 100.0
ACC_EMERGENCY_OVERRIDE_MPS = 2.0  # SUMO's default ``collisionAvoidanceOverride``
ACC_REGIMES = ("gap_closing", "collision_avoidance")


class _Acc(FollowerModel):
    """SUMO's ``ACC`` (Milanes & Shladover 2014; Xiao, Wang & van Arem 2017): per step
    ``v' = max(0, v + dt a)`` with ``a`` from one of four laws::

        speed control   a = k_sc (v - v_des)                     gap' > 120 m
        gap control     a = k_s e + k_v (v_l - v)     |e| < 0.2 m and |v - v_des| < 0.1 m/s
        collision av.   a = k_s,ca e + k_v,ca (v_l - v)           e < 0
        gap closing     a = k_s,gc e + k_v,gc (v_l - v)           e >= 0

    ``e = gap' - tau v - d0(v)`` with ``gap'`` SUMO's gap (minGap taken off),
    ``d0 = clip(75 / v - 5, 0, 2)`` m (Xiao et al. 2018's margin at low speed) and
    ``v_des`` the lane's limit; between 100 and 120 m the previous step's choice of
    speed or gap control holds (speed control before the first choice).  SUMO
    overrides the result with the safe speed + 2 m/s where that is lower."""

    def _start(self, n_p):  # type: ignore[no-untyped-def]
        return {"mode": np.zeros(n_p, dtype=bool)}  # True: gap control (SUMO starts without)

    def _follow(self, vt, state, step, g2p, v, vl):  # type: ignore[no-untyped-def]
        v_acc = self._acc_speed(vt, vt.tau, state, step, g2p, v, vl)
        safe = self._safe_follow_speed(vt, g2p, v, vl, step)
        return np.where(safe + ACC_EMERGENCY_OVERRIDE_MPS < v_acc,
                        safe + ACC_EMERGENCY_OVERRIDE_MPS, v_acc)

    @staticmethod
    def _acc_speed(vt: _Vt, tau: np.ndarray, state: dict[str, np.ndarray], step: _Step,
                   g2p: np.ndarray, v: np.ndarray, vl: float) -> np.ndarray:
        """``MSCFModel_ACC::_v``: the ACC's next speed before the safety override
        (``state["mode"]``: the stored choice of gap control, updated)."""
        e, dt = vt.extra, step.dt
        v_err = v - step.v_lane
        with np.errstate(divide="ignore"):
            d0 = np.maximum(0.0, np.minimum(75.0 / v - 5.0, 2.0))
        err = g2p - tau * v - d0
        dv = vl - v
        gap_mode = (np.abs(err) < 0.2) & (np.abs(v_err) < 0.1)
        a_gap = np.where(
            gap_mode, e["gapControlGainSpeed"] * dv + e["gapControlGainSpace"] * err,
            np.where(err < 0.0,
                     e["collisionAvoidanceGainSpeed"] * dv + e["collisionAvoidanceGainSpace"] * err,
                     e["gapClosingControlGainSpeed"] * dv + e["gapClosingControlGainSpace"] * err))
        a_speed = e["speedControlGainACC"] * v_err
        far, near = g2p > ACC_SPEED_CONTROL_GAP_M, g2p < ACC_GAP_CONTROL_GAP_M
        use_gap = np.where(far, False, np.where(near, True, state["mode"]))
        state["mode"] = use_gap
        return np.maximum(0.0, v + dt * np.where(use_gap, a_gap, a_speed))

    def linear_step(self, row, speed_mps, *, speed_limit_mps, dt_s,  # type: ignore[no-untyped-def]
                    regime=None, leader_is_cacc=False):
        use = regime or ACC_REGIMES[0]
        if use not in ACC_REGIMES:
            raise ConfigError("regime", use, "must be one of " + ", ".join(ACC_REGIMES))
        vt = self._vt(row[None, :])
        prefix = "gapClosingControl" if use == "gap_closing" else "collisionAvoidance"
        ks = float(vt.extra[f"{prefix}GainSpace"][0])
        kv = float(vt.extra[f"{prefix}GainSpeed"][0])
        tau = float(vt.tau[0])
        # v' = v + dt (k_s (g - minGap - tau v - d0) + k_v (v_l - v)); d0 = 0 above 15 m/s
        if speed_mps < 15.0:
            raise ConfigError("speed_mps", speed_mps,
                              "the linear ACC model needs >= 15 m/s (no low-speed margin)")
        return dt_s * ks, 1.0 - dt_s * (ks * tau + kv), dt_s * kv


#: MSCFModel_CACC's fixed switching on the time gap ``gap' / v``: speed control above
#: this (s; where the spacing error also exceeds ``speedControlMinGap``), gap control
#: below the other, the previous step's choice in between.
CACC_SPEED_CONTROL_TIME_GAP_S = 2.0
CACC_GAP_CONTROL_TIME_GAP_S = 1.5
#: The spacing error (m) below which the CACC's gap mode applies (above 0).
CACC_GAP_MODE_MAX_ERROR_M = 0.2
#: The step (s) the CACC's per-step gains are defined for; SUMO rescales shorter steps.
CACC_GAIN_STEP_S = 0.1
#: The CACC's regimes behind a CACC car (`FollowerModel.string_gain`; the names of
#: ``scenarios.config.controllers``); behind any other it has the ACC's `ACC_REGIMES`.
CACC_REGIMES = ("gap_control", "gap_closing", "collision_avoidance")
_CACC_GAIN_PREFIX = {"gap_control": "gapControl", "gap_closing": "gapClosingControl",
                     "collision_avoidance": "collisionAvoidance"}


class _Cacc(_Acc):
    """SUMO's ``CACC`` (Milanes & Shladover 2014; Xiao, Wang & van Arem 2017), per
    0.1 s step, with ``t_g = gap' / max(v, 1 mm/s)`` and ``e = gap' - tau v``
    (``gap'``: SUMO's gap, minGap taken off)::

        speed control   v' = v + dt k_sc (v - v_des)     t_g > 2 s and e > speedControlMinGap
        gap control     (below)                          t_g < 1.5 s

    and the previous step's choice in between (speed control before any).  Gap
    control behind a CACC car (``leader_is_cacc``), with ``a`` the follower's own
    acceleration over the last step and ``e_v = v_l - v - tau a``::

        gap             v' = v + K_g e + K_d e_v                 0 < e < 0.2 m, v - v_des < 0.1
        collision av.   v' = v + K_g,ca e + K_d,ca e_v           e < 0
        gap closing     v' = v + K_g,gc e + K_d,gc e_v           otherwise

    (gains per 0.1 s step; for a shorter step SUMO scales the speed change by
    ``dt / 0.1``).  Gap control behind any other car is SUMO's ACC law (`SUMO_ACC`)
    with ``tauCACCToACC`` as its time gap and the vType's ACC gains; that law's own
    choice of speed control (beyond 120 m) or gap control (below 100 m) is never
    stored when the CACC calls it (the CACC has taken the step's update already), so
    between 100 and 120 m it is speed control.  The result, at least 0, is
    overridden by the safe speed (without SUMO's emergency correction) +
    ``min(collisionAvoidanceOverride, gap')`` where that is lower."""

    _snaps_to_halt = True  # a CACC creeps up to a standing leader: the snap acts there

    def _start(self, n_p):  # type: ignore[no-untyped-def]
        # mode: SUMO's CACC_ControlMode (True: gap control); accel: getAcceleration()
        return {"mode": np.zeros(n_p, dtype=bool), "accel": np.zeros(n_p)}

    def _after_step(self, state, v_next, v, step):  # type: ignore[no-untyped-def]
        state["accel"] = (v_next - v) / step.dt

    def _follow(self, vt, state, step, g2p, v, vl):  # type: ignore[no-untyped-def]
        e, dt = vt.extra, step.dt
        v_err = v - step.v_lane
        time_gap = g2p / np.maximum(NUMERICAL_EPS, v)
        err = g2p - vt.tau * v
        speed_ctl = ((time_gap > CACC_SPEED_CONTROL_TIME_GAP_S)
                     & (err > e["speedControlMinGap"]))
        gap_ctl = ~speed_ctl & (time_gap < CACC_GAP_CONTROL_TIME_GAP_S)
        use_gap = np.where(speed_ctl, False, np.where(gap_ctl, True, state["mode"]))
        state["mode"] = use_gap
        v_speed = v + (e["speedControlGainCACC"] * v_err) * dt
        if step.leader_is_cacc:
            e_v = vl - v - vt.tau * state["accel"]
            gap_mode = (err > 0.0) & (err < CACC_GAP_MODE_MAX_ERROR_M) & (v_err < 0.1)
            prefix = np.where(gap_mode, 0, np.where(err < 0.0, 2, 1))
            k_g = np.choose(prefix, [e["gapControlGainGap"], e["gapClosingControlGainGap"],
                                     e["collisionAvoidanceGainGap"]])
            k_d = np.choose(prefix, [e["gapControlGainGapDot"],
                                     e["gapClosingControlGainGapDot"],
                                     e["collisionAvoidanceGainGapDot"]])
            v_gap = v + k_g * err + k_d * e_v  # (v + K e) + K_d e_v, as SUMO adds
        else:  # the ACC's stored choice stays SUMO's initial speed control
            v_gap = self._acc_speed(vt, e["tauCACCToACC"], {"mode": np.zeros_like(use_gap)},
                                    step, g2p, v, vl)
        v_new = np.where(use_gap, v_gap, v_speed)
        if dt < CACC_GAIN_STEP_S:  # SUMO's DELTA_T < 100 ms
            v_new = v + ((v_new - v) * 10.0) * dt
        v_cacc = np.maximum(0.0, v_new)
        # (SUMO's safe speed inside minGap, v - emergencyDecel dt, is left out: the
        # emergency floor of finalizeSpeed gives the same next speed)
        safe = self._safe_follow_speed(vt, g2p, v, vl, step, correct=False)
        over = np.minimum(e["collisionAvoidanceOverride"], g2p)
        return np.where(safe + over < v_cacc, np.maximum(0.0, safe + over), v_cacc)

    def linear_step(self, row, speed_mps, *, speed_limit_mps, dt_s,  # type: ignore[no-untyped-def]
                    regime=None, leader_is_cacc=False):
        """At the equilibrium of one regime, behind a CACC car (``leader_is_cacc``;
        `CACC_REGIMES`, default gap control) or any other (its ACC law at
        ``tauCACCToACC``, `ACC_REGIMES`, default gap closing).

        Behind a CACC car the equilibrium is ``gap' = tau v`` (``e = 0``), where
        gap control (``e > 0``) and collision avoidance (``e < 0``) meet: the law is
        linear there only with equal gains in both (``v' = v + K_g e + K_d (v_l - v -
        tau (v - v(k-1)) / dt)``, gains scaled to the step as SUMO does).  Behind any
        other car it is the ACC law at ``gap' = tauCACCToACC v`` (needs >= 15 m/s).
        Either is the gap control that the CACC chooses below a time gap of 1.5 s and
        keeps up to 2 s (and beyond, while the spacing error stays within
        ``speedControlMinGap``); a `ConfigError` where it would switch to speed control
        at the equilibrium, or where the safe-speed override binds there."""
        vt = self._vt(row[None, :])
        if leader_is_cacc:
            use = regime or CACC_REGIMES[0]
            if use not in CACC_REGIMES:
                raise ConfigError("regime", use, "must be one of " + ", ".join(CACC_REGIMES)
                                  + " (behind a CACC car)")
            if not 0.0 < speed_mps < speed_limit_mps:
                raise ConfigError("speed_mps", speed_mps,
                                  f"must be in (0, {speed_limit_mps:g}) m/s (the speed limit)")
            tau = float(vt.tau[0])
            self._check_no_override(vt, tau * speed_mps, speed_mps, speed_limit_mps, dt_s, True)
            pre = _CACC_GAIN_PREFIX[use]
            scale = dt_s / CACC_GAIN_STEP_S if dt_s < CACC_GAIN_STEP_S else 1.0
            k_g = scale * float(vt.extra[f"{pre}GainGap"][0])
            k_d = scale * float(vt.extra[f"{pre}GainGapDot"][0])
            f = (k_g, 1.0 - k_g * tau - k_d - k_d * tau / dt_s, k_d, k_d * tau / dt_s)
            _check_own_loop_stable(f, dt_s)
            return f
        tau_acc = float(vt.extra["tauCACCToACC"][0])
        if (tau_acc > CACC_SPEED_CONTROL_TIME_GAP_S and (tau_acc - float(vt.tau[0])) * speed_mps
                > float(vt.extra["speedControlMinGap"][0])):
            raise ConfigError("tauCACCToACC", tau_acc,
                              "above 2 s (and tau) the CACC switches to speed control at "
                              "its equilibrium behind a non-CACC car (no linear model)")
        if dt_s < CACC_GAIN_STEP_S:
            raise ConfigError("dt_s", dt_s, "the CACC's ACC law is linearised for steps of "
                              "at least 0.1 s (SUMO rescales it on shorter steps)")
        self._check_no_override(vt, tau_acc * speed_mps, speed_mps, speed_limit_mps, dt_s,
                                False)
        acc_row = SUMO_ACC.default.copy()
        for i, q in enumerate(SUMO_ACC.params):
            if q.vtype_attr == "tau":
                acc_row[i] = tau_acc
            else:
                acc_row[i] = float(row[self.params.index(self.spec(q.vtype_attr))])
        f = SUMO_ACC.linear_step(acc_row, speed_mps, speed_limit_mps=speed_limit_mps,
                                 dt_s=dt_s, regime=regime)
        _check_own_loop_stable(f, dt_s)
        return f

    def _check_no_override(self, vt: _Vt, g2p: float, v: float, limit: float, dt: float,
                           leader_is_cacc: bool) -> None:
        """The safe-speed override must not bind at the equilibrium (behind a leader of
        the same vType, or the replayed lead's 9 m/s^2, as `simulate`'s default)."""
        lead_decel = float(vt.decel[0]) if leader_is_cacc else LEADER_DECEL_MPS2
        step = _Step(k=0, dt=dt, v_lane=limit, emergency_decel=EMERGENCY_DECEL_MPS2,
                     leader_decel=lead_decel, b_leader=np.maximum(vt.decel, lead_decel),
                     leader_is_cacc=leader_is_cacc)
        safe = float(self._safe_follow_speed(vt, np.array([g2p]), np.array([v]), v, step,
                                             correct=False)[0])
        over = min(float(vt.extra["collisionAvoidanceOverride"][0]), g2p)
        if safe + over < v:
            raise ConfigError("speed_mps", v, f"the safe speed ({safe:.2f} m/s) + "
                              f"{over:g} m/s binds at the equilibrium gap {g2p:.2f} m: "
                              "no linear model")


def _check_own_loop_stable(f: tuple[float, ...], dt: float) -> None:
    """`ConfigError` unless the follower's own loop (behind a leader at constant speed)
    is stable: a ``Gamma`` of an unstable loop is no string gain.  Its poles are the
    roots of ``(z^2 - f_v z - f_p)(z - 1) + f_g dt z^2`` (`_gamma`'s denominator)."""
    f_g, f_v = f[0], f[1]
    f_p = f[3] if len(f) > 3 else 0.0
    radius = float(np.max(np.abs(np.roots([1.0, f_g * dt - 1.0 - f_v, f_v - f_p, f_p]))))
    if not radius < 1.0:
        raise ConfigError("params", [round(x, 6) for x in f],
                          f"the follower's own loop is unstable there (pole radius "
                          f"{radius:.4f}): no string gain")


def _cacc_gains() -> tuple[ParamSpec, ...]:
    """SUMO's CACC: the time gap of its ACC law behind a non-CACC car, and its per-step
    gains (m/s of speed change per m of spacing error, and per m/s of speed error)."""
    return (
        ParamSpec("time_gap_acc_s", "tauCACCToACC", "s", 0.3, 3.0, 1.5, _OPENACC),
        ParamSpec("cacc_gap_gain_per_step", "gapControlGainGap", "1/step", 0.02, 1.0, 0.45,
                  _XIAO_STEP),
        ParamSpec("cacc_gap_dot_gain_per_step", "gapControlGainGapDot", "-", 0.001, 0.5,
                  0.0125, _XIAO_STEP),
        ParamSpec("cacc_gap_closing_gain_per_step", "gapClosingControlGainGap", "1/step",
                  0.0005, 0.1, 0.005, _XIAO_STEP),
        ParamSpec("cacc_gap_closing_dot_gain_per_step", "gapClosingControlGainGapDot", "-",
                  0.005, 0.5, 0.05, _XIAO_STEP),
        ParamSpec("cacc_collision_avoidance_gain_per_step", "collisionAvoidanceGainGap",
                  "1/step", 0.02, 1.0, 0.45, _XIAO_STEP),
        ParamSpec("cacc_collision_avoidance_dot_gain_per_step", "collisionAvoidanceGainGapDot",
                  "-", 0.005, 0.5, 0.05, _XIAO_STEP),
    )


def _acc_gains() -> tuple[ParamSpec, ...]:
    return (
        ParamSpec("gap_closing_space_gain_per_s2", "gapClosingControlGainSpace", "1/s^2",
                  0.002, 1.0, 0.04, _XIAO),
        ParamSpec("gap_closing_speed_gain_per_s", "gapClosingControlGainSpeed", "1/s",
                  0.02, 3.0, 0.8, _XIAO),
        ParamSpec("collision_avoidance_space_gain_per_s2", "collisionAvoidanceGainSpace",
                  "1/s^2", 0.02, 3.0, 0.8, _XIAO),
        ParamSpec("collision_avoidance_speed_gain_per_s", "collisionAvoidanceGainSpeed",
                  "1/s", 0.01, 3.0, 0.23, _XIAO),
    )


#: Gains of SUMO's ACC held at its defaults (they act only at the speed limit or beyond
#: 100 m; see the module docstring), written into the vType so that a run says them.
ACC_FIXED = {"speedControlGainACC": "-0.4", "gapControlGainSpace": "0.23",
             "gapControlGainSpeed": "0.07"}


class _AccModel(_Acc):
    def _vt(self, params):  # type: ignore[no-untyped-def]
        vt = super()._vt(params)
        n = params.shape[0]
        for k, v in ACC_FIXED.items():
            vt.extra.setdefault(k, np.full(n, float(v)))
        return vt


SUMO_ACC = _AccModel("sumo-acc", "ACC", _common() + _acc_gains(), fixed=ACC_FIXED)
IDM = _Idm("idm", "IDM", _common() + (
    ParamSpec("delta", "delta", "-", 1.0, 10.0, 4.0, _TREIBER),), )
KRAUSS = _Krauss("krauss", "Krauss", _common(), fixed={"sigma": "0"})


#: The CACC's speed control (gain and the spacing error above which it applies, m) and
#: its safe-speed margin (m/s), held at SUMO's defaults: speed control acts only far
#: behind, and the margin as for the ACC.
CACC_FIXED = {"speedControlGainCACC": "-0.4", "speedControlMinGap": "1.66",
              "collisionAvoidanceOverride": "2"}


class _CaccModel(_Cacc):
    def _vt(self, params):  # type: ignore[no-untyped-def]
        vt = super()._vt(params)
        n = params.shape[0]
        for k, v in {**ACC_FIXED, **CACC_FIXED}.items():
            vt.extra.setdefault(k, np.full(n, float(v)))
        return vt


SUMO_CACC = _CaccModel("sumo-cacc", "CACC", _common() + _cacc_gains() + _acc_gains(),
                       fixed={**ACC_FIXED, **CACC_FIXED})

#: Every SUMO model by ``ego.controller`` name.
FOLLOWER_MODELS: dict[str, FollowerModel] = {m.name: m
                                             for m in (SUMO_ACC, SUMO_CACC, IDM, KRAUSS)}
