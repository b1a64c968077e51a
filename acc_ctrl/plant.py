"""Nonlinear longitudinal plant of the HEV (MODEL.md Sec. 1, 3, 4), vectorised over vehicles.

Per vehicle, with control signal ``u`` (dimensionless):

* actuator: ``F_cmd(t) = sat(C1 u(t - tau))``, ``T dF_d/dt = -F_d + F_cmd`` (Eq. 8),
* body: ``M_eq dv/dt = F_d - R(v, theta)`` with
  ``R = c_d (v + v_w)|v + v_w| + C_rr M g cos(theta) + M g sin(theta)`` (Eq. 1-5).

Discretisation, in one place (`HevPlant.step`):

* ``u`` is held over the step (zero-order hold) and fed, once per sub-step of
  ``substep_s``, through an exact `DelayLine` (``tau`` must be a whole number of
  sub-steps);
* the saturated command is held over the sub-step, so the first-order lag is
  integrated exactly: ``F <- F_cmd + (F - F_cmd) exp(-h / T)``;
* speed and distance use classic RK4 on ``(v, x)`` with the *exact* ``F_d(t)`` of the
  lag at the RK4 stage times, and the resistive force of the speed at each stage;
* ``v >= 0``: the car neither rolls backwards nor is pushed backwards by its brakes.
  When a sub-step ends below zero the car stops inside it; the stop time is
  interpolated linearly and the distance is that of a uniform deceleration to 0.
  At standstill, rolling resistance and brakes act as static friction (they hold,
  they do not push), so a stopped car with a net backward force stays at ``v = 0``.
  A car stopped on a grade steeper than its brakes can hold is clamped too (no
  reverse motion is modelled).

Saturation *(ours, MODEL.md Sec. 3)*: ``-max_brake_force_n <= F_cmd <=
min(max_traction_force_n, max_power_w / max(v, 0.1 m/s))``, evaluated at the speed at
the start of each sub-step.

The per-step cost is a fixed number of numpy operations per sub-step whatever the
number of vehicles (no per-vehicle Python loop), with work arrays allocated once.  At
the sizes of a string (tens to hundreds of cars) each operation's call overhead is
most of its cost, so `HevPlant.step` makes few: it writes into work arrays, sums the
four RK4 stages as (acceleration, speed) pairs in one pass over both, holds its scalar
constants as 0-d arrays (numpy combines those with an array faster than a Python
float), and `DelayLine.push` is a row write and a view (one delay for all) or one
gather.  Each of its lines is the same sequence of double operations as the formula
beside it, so the results are those of the formulas to the last bit
(``tests/acc_ctrl/test_plant.py`` checks against them written out plainly).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import IntEnum
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import control
from numpy.typing import ArrayLike

from acc_ctrl.errors import ConfigError, NumericalError, check_positive
from acc_ctrl.kernels import kernels_module
from acc_ctrl.params import VehicleParams

#: Speed floor in m/s under which the power limit P / v is not evaluated (avoids 1/0).
POWER_LIMIT_SPEED_FLOOR_MPS = 0.1

#: Relative tolerance for "a whole number of sub-steps" (delays and step lengths).
_INTEGER_RTOL = 1e-9


class State(IntEnum):
    """Row indices of the python-control state ``x`` of `updfcn`."""

    SPEED = 0  # v in m/s
    FORCE = 1  # F_d in N


def _check_finite_array(signal: str, x: np.ndarray) -> None:
    """Raise `NumericalError` naming the first non-finite entry of ``x``.

    A float vector is tested first by its dot product with zeros: ``0 * x`` is 0 for
    every finite ``x`` and NaN for an infinite or NaN one, so the product is finite
    exactly when every entry is (and cannot overflow); one BLAS call, a third of
    ``isfinite(x).all()``'s cost in a per-step check.
    """
    if x.ndim == 1 and x.dtype == np.float64 and math.isfinite(x.dot(_zeros(x.size))):
        return
    if not np.isfinite(x).all():
        bad = int(np.argmax(~np.isfinite(np.atleast_1d(x))))
        raise NumericalError(signal, bad, float(np.atleast_1d(x)[bad]))


@lru_cache(maxsize=8)
def _zeros(n: int) -> np.ndarray:
    """A read-only vector of ``n`` zeros (`_check_finite_array`)."""
    z = np.zeros(n)
    z.flags.writeable = False
    return z


def whole_substeps(field: str, duration_s: ArrayLike, substep_s: float) -> np.ndarray:
    """Number of sub-steps in ``duration_s``, which must be a whole multiple.

    Parameters
    ----------
    field : str
        Name used in the `ConfigError` (``actuator_delay_s``, ``dt_s``).
    duration_s : float or ndarray
        Duration(s) in s, >= 0.
    substep_s : float
        Sub-step in s, > 0.

    Returns
    -------
    ndarray of int
        ``round(duration_s / substep_s)``, same shape as ``duration_s``.

    Raises
    ------
    ConfigError
        If a ratio is not an integer within ``1e-9`` relative, or is negative.
    """
    d = np.asarray(duration_s, dtype=float)
    ratio = d / substep_s
    k = np.rint(ratio)
    bad = ~np.isfinite(ratio) | (k < 0) | (np.abs(ratio - k) > _INTEGER_RTOL * np.maximum(k, 1.0))
    if np.any(bad):
        value = float(d) if d.ndim == 0 else float(d.ravel()[np.argmax(bad.ravel())])
        raise ConfigError(field, value, f"must be a non-negative multiple of {substep_s!r} s")
    return k.astype(np.int64)


def resistive_force_n(speed_mps: ArrayLike, grade_rad: ArrayLike, p: VehicleParams) -> np.ndarray:
    """Total resistive force R(v, theta) in N (MODEL.md Sec. 1).

    Parameters
    ----------
    speed_mps : float or ndarray
        Vehicle speed v in m/s.
    grade_rad : float or ndarray
        Road grade angle theta in rad, positive uphill.
    p : VehicleParams
        Vehicle parameters (scalars or per-vehicle arrays).

    Returns
    -------
    ndarray
        ``c_d (v + v_w)|v + v_w| + C_rr M g cos(theta) + M g sin(theta)`` in N.
    """
    air_mps = np.asarray(speed_mps, dtype=float) + p.headwind_mps
    grade = np.asarray(grade_rad, dtype=float)
    weight_n = p.mass_kg * p.gravity_mps2
    return p.drag_coeff_ns2pm2 * air_mps * np.abs(air_mps) + weight_n * (
        p.rolling_coeff * np.cos(grade) + np.sin(grade)
    )


def traction_force_limits_n(
    speed_mps: ArrayLike, p: VehicleParams
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on the traction force F_d in N at speed ``speed_mps`` *(ours)*.

    Parameters
    ----------
    speed_mps : float or ndarray
        Vehicle speed v in m/s.
    p : VehicleParams
        Vehicle parameters.

    Returns
    -------
    lower_n, upper_n : ndarray
        ``-max_brake_force_n`` and ``min(max_traction_force_n, max_power_w / max(v, 0.1))``.
    """
    v = np.maximum(np.asarray(speed_mps, dtype=float), POWER_LIMIT_SPEED_FLOOR_MPS)
    upper = np.minimum(p.max_traction_force_n, p.max_power_w / v)
    lower = np.broadcast_to(-np.asarray(p.max_brake_force_n, dtype=float), upper.shape)
    return lower, upper


class DelayLine:
    """Exact pure delay of a per-vehicle signal, as a ring buffer of sub-step samples.

    Parameters
    ----------
    delay_samples : int or array of int
        Delay of each vehicle in samples (>= 0); a scalar applies to all.
    n_vehicles : int
        Number of vehicles (signal width).

    Notes
    -----
    `push` returns the value pushed ``delay_samples`` calls earlier (the current value
    for a zero delay).  Before that the line returns what `fill` put in (0 at start).
    """

    def __init__(self, delay_samples: ArrayLike, n_vehicles: int) -> None:
        d = np.broadcast_to(np.asarray(delay_samples), (n_vehicles,)).astype(np.int64)
        if np.any(d < 0):
            raise ConfigError("delay_samples", int(d.min()), "must be >= 0")
        self.n_vehicles = n_vehicles
        self.delay_samples = d.copy()
        self._length = int(d.max(initial=0)) + 1
        self._buf = np.zeros(self._length * n_vehicles)
        cols = np.arange(n_vehicles, dtype=np.int64)
        # Flat index of the sample written `d` pushes ago, for each position of the head
        # (computed once: a push is one row write and one gather).
        base = ((self._length - d) % self._length) * n_vehicles + cols
        heads = np.arange(self._length, dtype=np.int64)[:, None] * n_vehicles
        self._read_idx = (base[None, :] + heads) % self._buf.size
        # One delay for all: the delayed sample is a row of the buffer itself.
        self._uniform = n_vehicles > 0 and bool(np.all(d == d[0]))
        self._rows = self._buf.reshape(self._length, n_vehicles)
        self._head = 0
        self._out = np.empty(n_vehicles)

    @classmethod
    def from_seconds(cls, delay_s: ArrayLike, substep_s: float, n_vehicles: int) -> DelayLine:
        """Delay line for ``delay_s`` in s at a sample period ``substep_s`` in s.

        Raises `ConfigError` naming ``actuator_delay_s`` unless every delay is a whole
        number of samples (1e-9 relative).
        """
        check_positive("substep_s", substep_s)
        return cls(whole_substeps("actuator_delay_s", delay_s, substep_s), n_vehicles)

    def fill(self, value: ArrayLike) -> None:
        """Set every stored sample to ``value`` (scalar or ``(n,)``), e.g. an equilibrium."""
        self._buf.reshape(self._length, self.n_vehicles)[:] = value

    def push(self, u: ArrayLike) -> np.ndarray:
        """Store ``u`` (shape ``(n,)`` or scalar) and return the delayed sample.

        The returned array is a work buffer, overwritten by the next call: copy it to keep it.
        """
        head = self._head
        self._rows[head] = u
        self._head = (head + 1) % self._length
        if self._uniform:  # row `head - d`; the next push writes it at the earliest
            return self._rows[(head - int(self.delay_samples[0])) % self._length]
        self._buf.take(self._read_idx[head], out=self._out)
        return self._out


def plant_kernel(plant: HevPlant) -> Any:
    """The compiled sub-step bound to ``plant``'s arrays, or None (numpy sub-step)."""
    kernels = kernels_module()
    if kernels is None:
        return None
    n = plant.n_vehicles
    p = plant.params

    def const(x: ArrayLike) -> np.ndarray:  # a per-vehicle constant, contiguous
        return np.ascontiguousarray(np.broadcast_to(np.asarray(x, float), (n,)))

    arrays = {
        "speed_mps": plant.speed_mps, "position_m": plant.position_m,
        "traction_force_n": plant.traction_force_n, "force_cmd_n": plant.force_cmd_n,
        "saturated": plant.saturated, "static_n": plant._static_n,
        "gain": const(plant._gain), "inv_meq": const(plant._inv_meq),
        "drag_per_meq": const(plant._drag_per_meq), "headwind_mps": const(p.headwind_mps),
        "lag_decay": const(plant._lag_decay), "lag_decay_half": const(plant._lag_decay_half),
        "brake_u": const(plant._brake_u), "max_power_w": const(p.max_power_w),
        "max_traction_force_n": const(p.max_traction_force_n),
    }
    h = plant.substep_s
    return kernels.PlantKernel(arrays, n, plant._has_wind, float(plant._c_floor), h,
                               float(plant._c_half_h), float(plant._c_sixth_h))


class HevPlant:
    """Nonlinear longitudinal dynamics of ``n_vehicles`` HEVs, advanced together.

    Parameters
    ----------
    params : VehicleParams
        Vehicle parameters, scalars or per-vehicle arrays of length ``n_vehicles``.
    n_vehicles : int
        Number of vehicles.
    substep_s : float
        Integration sub-step h in s; every actuator delay must be a whole multiple.

    Attributes
    ----------
    speed_mps : ndarray
        Speed v in m/s at the end of the last step.
    traction_force_n : ndarray
        Traction force F_d in N (actuator state) at the end of the last step.
    position_m : ndarray
        Distance travelled in m since `reset` (plus the initial position given there).
    accel_mps2 : ndarray
        Mean acceleration over the last step, ``(v_end - v_start) / dt_s``, in m/s^2.
        A sensor that differentiates speed sees this; `accel_end_mps2` gives the
        instantaneous value at the end of the step.
    saturated : ndarray of bool
        True where the actuator limits clipped the command in any sub-step of the last step.
    u_delayed : ndarray
        The delayed control signal u(t - tau) of the last sub-step (before clipping).
    force_cmd_n : ndarray
        The (clipped) commanded force C1 u(t - tau) of the last sub-step in N.
    time_s : float
        Simulated time since `reset` in s.
    """

    def __init__(self, params: VehicleParams, n_vehicles: int, substep_s: float = 0.01) -> None:
        if int(n_vehicles) != n_vehicles or n_vehicles < 1:
            raise ConfigError("n_vehicles", n_vehicles, "must be a positive integer")
        self.substep_s = check_positive("substep_s", substep_s)
        n = int(n_vehicles)
        self.n_vehicles = n
        self.params = params.broadcast(n)
        p = self.params
        self._delay = DelayLine.from_seconds(p.actuator_delay_s, self.substep_s, n)
        h = self.substep_s
        # Per-vehicle constants of the discretisation, computed once.
        self._lag_decay = np.exp(-h / p.actuator_lag_s)  # F(h) weight of F(0)
        self._lag_decay_half = np.exp(-0.5 * h / p.actuator_lag_s)
        self._inv_meq = 1.0 / p.equivalent_mass_kg
        self._drag_per_meq = p.drag_coeff_ns2pm2 * self._inv_meq
        self._has_wind = bool(np.any(p.headwind_mps != 0.0))  # skip an add per RK4 stage
        self._gain = np.asarray(p.actuator_gain_n, dtype=float)
        self._weight_n = p.mass_kg * p.gravity_mps2
        self._brake_u = -p.max_brake_force_n / self._gain  # lower limit on u, constant
        self._static_n = np.zeros(n)  # rolling + grade force of the current step
        # RK4 work rows, one (acceleration, speed) pair per stage: the weighted sum of the
        # four stages is then one pass over both; stage 1's speed row is `speed_mps`
        # itself (so the state lives in it and needs no copy).
        self._rk = np.zeros((4, 2, n))
        self._rk_sum = np.empty((2, n))
        self._rk_tmp = np.empty((2, n))
        self._a_cmd = np.empty(n)
        self._a_gap = np.empty(n)
        self._a_half = np.empty(n)
        self._drag = np.empty(n)
        self._air = np.empty(n)
        self._cos = np.empty(n)
        self.speed_mps = self._rk[0, 1]
        # Scalar constants of a sub-step as 0-d arrays: numpy combines those with an
        # array faster than a Python float (the same double, so the same results).
        h = self.substep_s
        self._c_floor = np.array(POWER_LIMIT_SPEED_FLOOR_MPS)
        self._c_h = np.array(h)
        self._c_half_h = np.array(0.5 * h)
        self._c_sixth_h = np.array(h / 6.0)
        self._c_two = np.array(2.0)
        self.traction_force_n = np.zeros(n)
        self.position_m = np.zeros(n)
        self.accel_mps2 = np.zeros(n)
        self.saturated = np.zeros(n, dtype=bool)
        self.u_delayed = np.zeros(n)
        self.force_cmd_n = np.zeros(n)
        self.time_s = 0.0
        self._u_hi = np.empty(n)
        self._u_clip = np.empty(n)
        self._sat_now = np.empty(n, dtype=bool)
        self._v_start = np.empty(n)
        self._last_dt_s = float("nan")
        self._last_n_sub = 0
        self._kernel = plant_kernel(self)
        self.reset(0.0)

    # -- helpers ----------------------------------------------------------------------
    def _vector(self, signal: str, x: ArrayLike) -> np.ndarray:
        """``x`` as a finite ``(n,)`` float array (scalars broadcast)."""
        arr = np.asarray(x, dtype=float)
        if arr.ndim == 0:
            arr = np.full(self.n_vehicles, float(arr))
        elif arr.shape != (self.n_vehicles,):
            raise ConfigError(signal, arr.shape, f"must be a scalar or shape ({self.n_vehicles},)")
        _check_finite_array(signal, arr)
        return arr

    def _set_grade(self, grade_rad: np.ndarray) -> None:
        """``M g (C_rr cos(theta) + sin(theta))`` into the work array, without temporaries."""
        c = self._cos
        if np.ndim(grade_rad) == 0:
            c[:] = np.cos(grade_rad)
            c *= self.params.rolling_coeff
            c += np.sin(grade_rad)
        else:
            np.cos(grade_rad, out=c)
            c *= self.params.rolling_coeff
            c += np.sin(grade_rad, out=self._static_n)
        np.multiply(self._weight_n, c, out=self._static_n)

    def _drag_into(self, speed_mps: np.ndarray) -> np.ndarray:
        """`_drag_accel` into a work array (the same operations, no temporaries)."""
        air = speed_mps
        if self._has_wind:
            air = np.add(speed_mps, self.params.headwind_mps, self._air)
        d = np.multiply(self._drag_per_meq, air, self._drag)
        d *= np.abs(air, self._air)
        return d

    def _accel(self, speed_mps: np.ndarray, force_n: np.ndarray) -> np.ndarray:
        """dv/dt in m/s^2 at ``speed_mps`` with traction force ``force_n`` (no clamping)."""
        return (force_n - self._static_n) * self._inv_meq - self._drag_accel(speed_mps)

    def _drag_accel(self, speed_mps: np.ndarray) -> np.ndarray:
        """Aerodynamic deceleration c_d (v + v_w)|v + v_w| / M_eq in m/s^2."""
        air = speed_mps + self.params.headwind_mps if self._has_wind else speed_mps
        return self._drag_per_meq * air * np.abs(air)

    @property
    def accel_end_mps2(self) -> np.ndarray:
        """Instantaneous dv/dt in m/s^2 at the end of the last step (0 while held stopped)."""
        a = self._accel(self.speed_mps, self.traction_force_n)
        return np.where((self.speed_mps <= 0.0) & (a < 0.0), 0.0, a)

    # -- public -------------------------------------------------------------------------
    def reset(
        self,
        speed_mps: ArrayLike,
        grade_rad: ArrayLike = 0.0,
        position_m: ArrayLike = 0.0,
        force_n: ArrayLike | None = None,
    ) -> None:
        """Put every vehicle in equilibrium at ``speed_mps`` on grade ``grade_rad``.

        Parameters
        ----------
        speed_mps : float or ndarray
            Initial speed v in m/s, >= 0.
        grade_rad : float or ndarray
            Grade angle theta in rad at the start.
        position_m : float or ndarray
            Initial position (distance coordinate) in m, for a ``grade_fn``.
        force_n : float or ndarray, optional
            Initial traction force in N instead of the equilibrium one (e.g. 0 for a
            coast-down); the delay line is filled with ``force_n / C1`` as well.

        Notes
        -----
        ``F_d = R(v, theta)`` and the delay line is filled with ``u = F_d / C1``, so
        holding that ``u`` keeps the speed constant.  At ``v = 0`` the force that holds
        the car is taken as 0 (brakes hold it without any command).
        """
        v = self._vector("speed_mps", speed_mps)
        if np.any(v < 0.0):
            raise ConfigError("speed_mps", float(v[np.argmax(v < 0.0)]), "must be >= 0")
        grade = self._vector("grade_rad", grade_rad)
        if force_n is None:
            force = resistive_force_n(v, grade, self.params)
            force = np.where(v > 0.0, force, 0.0)
        else:
            force = self._vector("force_n", force_n)
        lower, upper = traction_force_limits_n(v, self.params)
        bad = (force > upper) | (force < lower)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ConfigError(
                "speed_mps", float(v[i]), f"vehicle {i}: initial force outside the force limits"
            )
        self._set_grade(grade)
        self.speed_mps[:] = v
        self.traction_force_n[:] = force
        self.force_cmd_n[:] = force
        self.position_m[:] = self._vector("position_m", position_m)
        self.u_delayed[:] = force / self._gain
        self._delay.fill(self.u_delayed)
        self.accel_mps2[:] = 0.0
        self.saturated[:] = False
        self.time_s = 0.0

    def step(
        self,
        u: ArrayLike,
        grade_rad: ArrayLike | None,
        dt_s: float,
        *,
        grade_fn: Callable[[np.ndarray], ArrayLike] | None = None,
    ) -> None:
        """Advance all vehicles by ``dt_s`` with ``u`` held (zero-order hold).

        Parameters
        ----------
        u : float or ndarray
            Control signal (dimensionless), ``(n,)`` or scalar.
        grade_rad : float, ndarray or None
            Grade angle theta in rad over the step (scalar or ``(n,)``); ``None`` iff
            ``grade_fn`` is given.
        dt_s : float
            Step length in s, a whole multiple of ``substep_s``.
        grade_fn : callable, optional
            ``grade_fn(position_m) -> grade_rad`` with ``(n,)`` arrays, evaluated at the
            start of every sub-step (the grade then follows the road under the car).

        Raises
        ------
        NumericalError
            If ``u`` or the grade is not finite (names the vehicle and the signal).
        ConfigError
            If ``dt_s`` is not a whole multiple of ``substep_s``, or the grade
            arguments are inconsistent.
        """
        if dt_s != self._last_dt_s:  # validated once per step length, not every call
            self._last_n_sub = int(whole_substeps("dt_s", dt_s, self.substep_s))
            self._last_dt_s = dt_s
        n_sub = self._last_n_sub
        if n_sub < 1:
            raise ConfigError("dt_s", dt_s, "must be > 0")
        u_arr = np.asarray(u, dtype=float)
        _check_finite_array("u", u_arr)
        if u_arr.ndim != 0 and u_arr.shape != (self.n_vehicles,):
            raise ConfigError("u", u_arr.shape, f"must be a scalar or shape ({self.n_vehicles},)")
        if (grade_fn is None) == (grade_rad is None):
            raise ConfigError("grade_rad", grade_rad, "give exactly one of grade_rad, grade_fn")
        if grade_fn is None:
            self._checked_grade(grade_rad)
        if self._kernel is not None:
            self._compiled_substeps(u_arr, n_sub, grade_fn)
            return

        p = self.params
        h = self.substep_s
        v = self.speed_mps
        x = self.position_m
        f = self.traction_force_n
        u_hi, u_clip, sat_now = self._u_hi, self._u_clip, self._sat_now
        rk, rk_sum, rk_tmp = self._rk, self._rk_sum, self._rk_tmp
        (a1, _), (a2, v2), (a3, v3), (a4, v4) = rk
        a_cmd, a_gap, a_half = self._a_cmd, self._a_gap, self._a_half
        gain, inv_meq, static_n, saturated = self._gain, self._inv_meq, self._static_n, \
            self.saturated
        decay, decay_half = self._lag_decay, self._lag_decay_half
        c_h, c_half_h, c_two = self._c_h, self._c_half_h, self._c_two
        drag = self._drag_into
        add, subtract, multiply = np.add, np.subtract, np.multiply
        self._v_start[:] = v
        for i in range(n_sub):
            if grade_fn is not None:
                self._checked_grade(grade_fn(x))
            u_del = self._delay.push(u_arr)
            # Actuator limits, as bounds on u (so a huge finite u cannot overflow C1 u).
            np.maximum(v, self._c_floor, out=u_hi)
            np.divide(p.max_power_w, u_hi, u_hi)
            np.minimum(u_hi, p.max_traction_force_n, out=u_hi)
            np.divide(u_hi, gain, u_hi)
            np.minimum(u_del, u_hi, out=u_clip)  # np.clip's wrapper costs more than these two
            np.maximum(u_clip, self._brake_u, out=u_clip)
            if i == 0:
                np.not_equal(u_clip, u_del, saturated)
            else:
                np.not_equal(u_clip, u_del, sat_now)
                np.logical_or(saturated, sat_now, saturated)
            f_cmd = multiply(u_clip, gain, self.force_cmd_n)
            # Exact lag response to the held command at the RK4 stage times, in m/s^2
            # with the rolling and grade forces already taken off.
            subtract(f_cmd, static_n, a_cmd)
            a_cmd *= inv_meq
            subtract(f, f_cmd, a_gap)
            a_gap *= inv_meq
            # RK4 on (v, x); x' = v uses the stage speeds.  Every line is the same
            # sequence of double operations as the formula in its comment.
            add(a_cmd, a_gap, a1)  # a1 = (a_cmd + a_gap) - drag(v)
            a1 -= drag(v)
            multiply(a1, c_half_h, v2)  # v2 = v + h/2 a1
            v2 += v
            multiply(a_gap, decay_half, a_half)  # a_half = a_cmd + a_gap exp(-h/2T)
            a_half += a_cmd
            subtract(a_half, drag(v2), a2)  # a2 = a_half - drag(v2)
            multiply(a2, c_half_h, v3)  # v3 = v + h/2 a2
            v3 += v
            subtract(a_half, drag(v3), a3)  # a3 = a_half - drag(v3)
            multiply(a3, c_h, v4)  # v4 = v + h a3
            v4 += v
            multiply(a_gap, decay, a4)  # a4 = (a_cmd + a_gap exp(-h/T)) - drag(v4)
            a4 += a_cmd
            a4 -= drag(v4)
            # (v_new - v, dx) = h/6 ((a1, v) + 2 (a2, v2) + 2 (a3, v3) + (a4, v4))
            multiply(rk[1], c_two, rk_sum)
            rk_sum += rk[0]
            multiply(rk[2], c_two, rk_tmp)
            rk_sum += rk_tmp
            rk_sum += rk[3]
            rk_sum *= self._c_sixth_h
            v_new, dx = rk_sum
            v_new += v
            # Stopping inside the sub-step: interpolate the stop time, no reverse motion.
            if np.minimum.reduce(v_new) < 0.0:
                stopped = v_new < 0.0
                with np.errstate(divide="ignore", invalid="ignore"):
                    t_stop = h * v / (v - v_new)  # where stopped: v >= 0 > v_new, 0 <= t < h
                np.copyto(dx, 0.5 * v * t_stop, where=stopped)
                np.copyto(v_new, 0.0, where=stopped)
            v[:] = v_new
            x += dx
            f -= f_cmd  # F <- F_cmd + (F - F_cmd) exp(-h / T), in place
            f *= decay
            f += f_cmd
        self._end_step(u_del, n_sub)

    def _checked_grade(self, grade_rad: ArrayLike) -> None:
        """The grade of the next sub-steps, rad, checked finite (`NumericalError`)."""
        grade = np.asarray(grade_rad, dtype=float)
        _check_finite_array("grade_rad", grade)
        self._set_grade(grade)

    def _end_step(self, u_delayed: np.ndarray, n_sub: int) -> None:
        """After the sub-steps: the last delayed control, the step's mean acceleration,
        the clock."""
        h = self.substep_s
        self.u_delayed[:] = u_delayed
        np.subtract(self.speed_mps, self._v_start, out=self.accel_mps2)
        self.accel_mps2 /= n_sub * h
        self.time_s += n_sub * h

    def _compiled_substeps(self, u: np.ndarray, n_sub: int,
                           grade_fn: Callable[[np.ndarray], ArrayLike] | None) -> None:
        """The sub-steps of `step` by the compiled kernel (`plant_kernel`): the same
        operations as the numpy loop of `step`, the same bookkeeping after it."""
        kernel = self._kernel
        self._v_start[:] = self.speed_mps
        for i in range(n_sub):
            if grade_fn is not None:
                self._checked_grade(grade_fn(self.position_m))
            u_del = self._delay.push(u)
            kernel.substep(u_del, i == 0)
        self._end_step(u_del, n_sub)


# -- python-control form ------------------------------------------------------------------
def updfcn(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
    """Right-hand side of the delay-free nonlinear plant (Eq. 9-10), python-control style.

    Parameters
    ----------
    t : float
        Time in s (unused: the plant is time invariant).
    x : ndarray
        State ``[v (m/s), F_d (N)]``, shape ``(2,)`` or ``(2, n_vehicles)``; rows by `State`.
    u : ndarray
        Control signal u (dimensionless), shape ``(1,)``, scalar or ``(n_vehicles,)``.
    params : dict
        ``vehicle``: `VehicleParams`; ``grade_rad``: grade in rad (default 0);
        ``saturate``: apply `traction_force_limits_n` to ``C1 u`` (default True).

    Returns
    -------
    ndarray
        ``[dv/dt (m/s^2), dF_d/dt (N/s)]``, same shape as ``x``.  ``dv/dt`` is 0 where the
        car is stopped and the net force is backwards (no reverse motion).
    """
    p: VehicleParams = params["vehicle"]
    v = x[State.SPEED]
    force = x[State.FORCE]
    u_arr = np.asarray(u, dtype=float)
    if u_arr.ndim == 1 and u_arr.size == 1 and np.ndim(v) == 0:
        u_arr = u_arr[0]
    f_cmd = p.actuator_gain_n * u_arr
    if params.get("saturate", True):
        lower, upper = traction_force_limits_n(v, p)
        f_cmd = np.clip(f_cmd, lower, upper)
    accel = (force - resistive_force_n(v, params.get("grade_rad", 0.0), p)) / p.equivalent_mass_kg
    accel = np.where((v <= 0.0) & (accel < 0.0), 0.0, accel)
    dforce = (f_cmd - force) / p.actuator_lag_s
    return np.stack([np.broadcast_to(accel, np.shape(v)), np.broadcast_to(dforce, np.shape(v))])


def outfcn(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
    """Output ``y = v`` in m/s (Eq. 11)."""
    return np.atleast_1d(x[State.SPEED])


def nonlinear_system(
    params: VehicleParams, grade_rad: float = 0.0, saturate: bool = True
) -> control.NonlinearIOSystem:
    """The delay-free nonlinear plant as a `control.NonlinearIOSystem` (one vehicle).

    Parameters
    ----------
    params : VehicleParams
        Scalar vehicle parameters.
    grade_rad : float
        Constant road grade in rad.
    saturate : bool
        Clip ``C1 u`` to the traction/brake limits, as `HevPlant` does.

    Returns
    -------
    control.NonlinearIOSystem
        Input ``u``, output ``v``, states ``v``, ``F_d``.
    """
    import control  # deferred: the co-simulation never needs python-control

    return control.NonlinearIOSystem(
        updfcn,
        outfcn,
        inputs=["u"],
        outputs=["v"],
        states=["v", "F_d"],
        params={"vehicle": params, "grade_rad": grade_rad, "saturate": saturate},
        name="hev_plant",
    )
