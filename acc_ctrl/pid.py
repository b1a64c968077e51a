"""Discrete PID speed controller, vectorised over vehicles or candidate gains.

Law (per vehicle, sample period ``dt``)::

    e_k = v_d,k - v_k
    P_k = Kp e_k
    D_k = a D_{k-1} + Kd (x_k - x_{k-1}) / (Tf + dt),   a = Tf / (Tf + dt)
    u_k = sat(P_k + I_k + D_k, u_min, u_max)

``x = -v`` (derivative on the measurement, default: no kick when the setpoint steps)
or ``x = e``.  ``D`` is the backward-Euler discretisation of ``Kd s / (Tf s + 1)``,
stable for every ``dt`` and exactly the ideal difference quotient for ``Tf = 0``.
``I`` is the integral term itself (in units of ``u``, so a change of ``Ki`` does not
jump the output), advanced after the output is formed (forward Euler)::

    clamping:         I += Ki e dt, except while saturated and Ki e pushes further out
    back_calculation: I += (Ki e + (u - u_raw) / T_t) dt
    none:             I += Ki e dt

The first step after `PidController.reset` without an observation has no previous
sample: its derivative increment is zero (no derivative kick on the first call).

A step is a fixed number of numpy operations for the whole batch; its gains, limits and
``Tf + dt`` are held as arrays (0-d for scalars), the clip is ``minimum(maximum(...))``
without ``np.clip``'s wrapper, and the clamping test is the product of the signs of
``u_raw - u`` and of the increment: the same doubles as the law written out, fewer
calls (``tests/acc_ctrl/test_pid.py`` checks to the last bit).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from acc_ctrl.controller import Observation
from acc_ctrl.errors import ConfigError
from acc_ctrl.kernels import kernels_module
from acc_ctrl.params import PAPER_VEHICLE, FloatOrArray

__all__ = ["PAPER_PID", "PidController", "PidParams", "PidState"]

_AW_MODES = ("clamping", "back_calculation", "none")


def _check_array(name: str, value: Any, *, nonneg: bool = False, allow_inf: bool = False) -> None:
    if isinstance(value, bool):
        raise ConfigError(name, value, "must be a number")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(name, value, "must be a number") from None
    if arr.ndim > 1:
        raise ConfigError(name, value, "must be a float or a 1-D array")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if np.any(bad):
        raise ConfigError(name, value, "must be finite" if not allow_inf else "must not be NaN")
    if nonneg and np.any(arr < 0.0):
        raise ConfigError(name, value, "must be >= 0")


@dataclass(frozen=True)
class PidParams:
    """PID gains and structure.

    Parameters
    ----------
    kp : float or ndarray (n,)
        Proportional gain, control units per (m/s) of speed error.
    ki : float or ndarray (n,)
        Integral gain, control units per (m/s * s).
    kd : float or ndarray (n,)
        Derivative gain, control units per (m/s^2).
    derivative_filter_s : float or ndarray (n,)
        Time constant Tf in s of the first-order derivative filter (0: unfiltered).
    derivative_on : {"measurement", "error"}
        Differentiate ``-v`` (default, no setpoint kick) or the error (paper's Fig. 5).
    u_min, u_max : float or ndarray (n,)
        Output limits of ``u`` (dimensionless, ``F_d = C1 u``); ``u_min < u_max``;
        infinite values mean no limit.
    anti_windup : {"clamping", "back_calculation", "none"}
        Conditional integration, back-calculation with ``tracking_time_s``, or none.
    tracking_time_s : float
        Back-calculation tracking time constant T_t in s (> 0).
    """

    kp: FloatOrArray = 1.0
    ki: FloatOrArray = 0.0
    kd: FloatOrArray = 0.0
    derivative_filter_s: FloatOrArray = 0.05
    derivative_on: str = "measurement"
    u_min: FloatOrArray = -np.inf
    u_max: FloatOrArray = np.inf
    anti_windup: str = "clamping"
    tracking_time_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            _check_array(name, getattr(self, name))
        _check_array("derivative_filter_s", self.derivative_filter_s, nonneg=True)
        _check_array("u_min", self.u_min, allow_inf=True)
        _check_array("u_max", self.u_max, allow_inf=True)
        lo, hi = np.asarray(self.u_min, float), np.asarray(self.u_max, float)
        try:
            ok = np.all(lo < hi)
        except ValueError:
            raise ConfigError("u_max", self.u_max, "shape does not match u_min") from None
        if not ok:
            raise ConfigError("u_min", self.u_min, "must be below u_max")
        if self.derivative_on not in ("measurement", "error"):
            raise ConfigError("derivative_on", self.derivative_on, "must be measurement or error")
        if self.anti_windup not in _AW_MODES:
            raise ConfigError("anti_windup", self.anti_windup, f"must be one of {_AW_MODES}")
        _check_array("tracking_time_s", self.tracking_time_s)
        if np.any(np.asarray(self.tracking_time_s, float) <= 0.0):
            raise ConfigError("tracking_time_s", self.tracking_time_s, "must be > 0")


#: The paper's PSO optimum (Ganji et al. 2013, Sec. 4: Kp 2.14, Ki 0.08, Kd 1.81), with
#: output limits from `PAPER_VEHICLE`'s traction (5000 N) and brake (11760 N) forces
#: divided by C1 = 743 N *(ours)*, a 0.05 s derivative filter *(ours)* and the
#: derivative on the measurement *(ours; the paper's Fig. 5 differentiates the error)*.
PAPER_PID = PidParams(
    kp=2.14,
    ki=0.08,
    kd=1.81,
    derivative_filter_s=0.05,
    derivative_on="measurement",
    u_min=-float(PAPER_VEHICLE.max_brake_force_n) / float(PAPER_VEHICLE.actuator_gain_n),
    u_max=float(PAPER_VEHICLE.max_traction_force_n) / float(PAPER_VEHICLE.actuator_gain_n),
)


@dataclass(frozen=True)
class PidState:
    """Explicit PID state, every field ``(n,)``.

    Attributes
    ----------
    integral : ndarray
        Integral term I (control units).
    derivative : ndarray
        Filtered derivative term D (control units).
    prev_input : ndarray
        Previous differentiated signal x (m/s): ``-v`` or ``e``.
    has_prev : ndarray of bool
        False until a previous sample exists (no kick on the first step).
    saturated : ndarray of bool
        Whether the last output hit a limit (for logs).
    """

    integral: np.ndarray
    derivative: np.ndarray
    prev_input: np.ndarray
    has_prev: np.ndarray
    saturated: np.ndarray


def _contiguous(x: Any) -> np.ndarray:
    """``x`` as a float array (0-d for a scalar), C-contiguous."""
    a = np.asarray(x, float)
    return a if a.flags.c_contiguous else a.copy()


class PidController:
    """Vectorised discrete PID (see the module docstring for the law).

    Parameters
    ----------
    params : PidParams
        Gains may be arrays of length ``n_vehicles`` (one candidate per vehicle).
    """

    def __init__(self, params: PidParams = PAPER_PID) -> None:
        self.params = params
        # The gains and limits as arrays (0-d for a scalar): numpy combines those with an
        # array faster than Python floats, with the same doubles and so the same results.
        # Contiguous (a column of a gains table is not): the compiled sample reads them so.
        self._kp = _contiguous(params.kp)
        self._ki = _contiguous(params.ki)
        self._kd = _contiguous(params.kd)
        self._tf = _contiguous(params.derivative_filter_s)
        self._u_min = _contiguous(params.u_min)
        self._u_max = _contiguous(params.u_max)
        self._param_sizes = {a.size for a in (self._kp, self._ki, self._kd, self._tf,
                                              self._u_min, self._u_max)}
        self._zero = np.array(0.0)
        self._dt_s = float("nan")  # the sample period of the cached constants below
        self._c_dt = np.array(0.0)
        self._tf_dt = np.array(0.0)  # Tf + dt
        self._all_true: dict[tuple[int, ...], np.ndarray] = {}  # has_prev, every vehicle
        # The compiled sample (`acc_ctrl._kernels.pid_step`: the same operations as
        # `step` below) for clamping or no anti-windup; None: numpy.
        kernels = kernels_module() if params.anti_windup != "back_calculation" else None
        self._kernel = None if kernels is None else kernels.pid_step

    def reset(self, n_vehicles: int, obs: Observation | None = None) -> PidState:
        """Zero integral and derivative; with ``obs`` the first step has a previous sample."""
        n = int(n_vehicles)
        if n < 1:
            raise ConfigError("n_vehicles", n_vehicles, "must be >= 1")
        zeros = np.zeros(n)
        if obs is None:
            prev, has = zeros.copy(), np.zeros(n, bool)
        else:
            prev = np.broadcast_to(self._diff_input(obs), (n,)).astype(float)
            has = np.ones(n, bool)
        return PidState(zeros.copy(), zeros.copy(), prev, has, np.zeros(n, bool))

    def _diff_input(self, obs: Observation) -> np.ndarray:
        v = np.asarray(obs.speed_mps, float)
        if self.params.derivative_on == "measurement":
            return -v
        return np.asarray(obs.desired_speed_mps, float) - v

    def step(self, obs: Observation, state: PidState, dt_s: float) -> tuple[np.ndarray, PidState]:
        """One controller sample.

        Parameters
        ----------
        obs : Observation
            Uses ``desired_speed_mps`` (setpoint) and ``speed_mps`` (measurement).
        state : PidState
            From `reset` or the previous step.
        dt_s : float
            Sample period in s (> 0).

        Returns
        -------
        u : ndarray (n,)
            Saturated control signal.
        state : PidState
            The next state.
        """
        if not dt_s > 0.0:
            raise ConfigError("dt_s", dt_s, "must be > 0")
        p = self.params
        if dt_s != self._dt_s:
            self._dt_s = dt_s
            self._c_dt = np.array(float(dt_s))
            self._tf_dt = self._tf + self._c_dt
        v = np.asarray(obs.speed_mps, float)
        has_prev = state.has_prev
        if self._kernel is not None:
            out = self._compiled_step(v, np.asarray(obs.desired_speed_mps, float), state,
                                      dt_s)
            if out is not None:
                return out
        e = np.asarray(obs.desired_speed_mps, float) - v
        x = -v if p.derivative_on == "measurement" else e
        if has_prev is self._all_true.get(has_prev.shape):  # every sample has a previous one
            dx = x - state.prev_input
        else:
            dx = np.where(has_prev, x - state.prev_input, 0.0)
        deriv = (self._tf * state.derivative + self._kd * dx) / self._tf_dt
        u_raw = self._kp * e + state.integral + deriv
        # np.clip(u_raw, u_min, u_max), without its Python wrapper
        u = np.minimum(np.maximum(u_raw, self._u_min), self._u_max)
        sat = u != u_raw
        inc = self._ki * e * self._c_dt
        if p.anti_windup == "clamping":
            # Integrate only if unsaturated or if the increment pulls back inside: where
            # the output was clipped (u_raw - u has the sign of the clipped side, 0 where
            # not clipped) and the increment has that sign, it is dropped.  The product
            # of two signs is exact, so this is the comparison of both signs.
            pushing_out = np.sign(u_raw - u) * np.sign(inc) > self._zero
            if isinstance(inc, np.ndarray) and inc.ndim and pushing_out.shape == inc.shape:
                inc[pushing_out] = 0.0
            else:
                inc = np.where(pushing_out, 0.0, inc)
            integral = state.integral + inc
        elif p.anti_windup == "back_calculation":
            integral = state.integral + inc + (u - u_raw) * dt_s / p.tracking_time_s
        else:
            integral = state.integral + inc
        n = e.shape
        if integral.shape == n and deriv.shape == n and u.shape == n:
            # Every result is a fresh array of the batch shape: no copies needed.
            all_true = self._all_true.get(n)
            if all_true is None:
                all_true = self._all_true[n] = np.ones(n, bool)
                all_true.flags.writeable = False
            return u, PidState(integral, deriv, x, all_true, sat)
        new = PidState(
            integral=np.broadcast_to(integral, n).astype(float),
            derivative=np.broadcast_to(deriv, n).astype(float),
            prev_input=x.astype(float),
            has_prev=np.ones(n, bool),
            saturated=np.broadcast_to(sat, n).copy(),
        )
        return np.broadcast_to(u, n).astype(float), new

    def _compiled_step(self, v: np.ndarray, v_des: np.ndarray, state: PidState,
                       dt_s: float) -> tuple[np.ndarray, PidState] | None:
        """`step` by the compiled kernel where it applies (a batch of ``(n,)`` vectors,
        every sample with a previous one); None elsewhere (the numpy code then runs)."""
        n = v.shape
        if (v.ndim != 1 or v_des.shape != n or state.integral.shape != n
                or state.derivative.shape != n or state.prev_input.shape != n
                or not (v.flags.c_contiguous and v_des.flags.c_contiguous)
                or not self._param_sizes <= {1, n[0]}):
            return None
        has_prev = state.has_prev
        all_true = self._all_true.get(n)
        if has_prev is not all_true and not has_prev.all():
            return None
        if all_true is None:
            all_true = self._all_true[n] = np.ones(n, bool)
            all_true.flags.writeable = False
        u, integral, deriv, x = (np.empty(n) for _ in range(4))
        sat = np.empty(n, bool)
        self._kernel(u, integral, deriv, x, sat, v, v_des, state.integral, state.derivative,
                     state.prev_input, self._kp, self._ki, self._kd, self._tf, self._tf_dt,
                     self._u_min, self._u_max, float(self._c_dt),
                     self.params.derivative_on == "measurement",
                     self.params.anti_windup == "clamping")
        return u, PidState(integral, deriv, x, all_true, sat)
