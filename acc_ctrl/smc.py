"""Sliding mode speed controller (MODEL.md Sec. 7, Eq. 36-47), vectorised over vehicles.

Design model (delay ignored, as in the paper): ``M_eq dv/dt = F_d - R(v, theta)``,
``T dF_d/dt = -F_d + C1 u`` with ``R = c_d v|v| + C_rr M g cos(theta) + M g sin(theta)``.

Backstepping with two surfaces::

    s1   = v - v_d
    x2d  = M_eq (dv_d/dt - k1 s1) + R(v, theta)                    (Eq. 41)
    s2   = F_d - x2d
    u    = (T (dx2d/dt - k2 s2 - eta sat(s2/phi)) + F_d) / C1       (Eq. 45 + ours)

so that on the design model ``ds1/dt = -k1 s1 + s2/M_eq`` (Eq. 42) and
``ds2/dt = -k2 s2 - eta sat(s2/phi)`` (Eq. 46; with ``eta = 0`` exactly the paper's law).

``dx2d/dt = M_eq (d2v_d/dt2 - k1 (dv/dt - dv_d/dt)) + dR/dt`` needs ``dv/dt``.
By default it is the model estimate ``(F_d - R)/M_eq`` from the measured force, which
is noise free and exact on the design model; ``accel_source="measured"`` uses
``Observation.accel_mps2`` instead.  ``dR/dt = 2 c_d |v| dv/dt + M g (cos theta -
C_rr sin theta) d theta/dt``, the grade rate from ``Observation.grade_rate_radps`` (the
road map ahead of the car; 0 when unknown).  Without it a climb that steepens at
1 %/100 m at 23 m/s leaves ``s2`` at about 30 N and the speed ~0.04 m/s off while it lasts.

What the switching term can and cannot do: it acts on ``s2``, so it rejects errors
in ``dx2d/dt`` (a wrong mass or an unknown grade make the model ``dv/dt`` wrong, a
matched disturbance of ``s2``).  An unknown resistive force ``dR`` (unknown grade) is
unmatched for ``s2``: it shifts the speed by ``dR / (M_eq k1)`` in steady state, with or
without the switching term.

Chattering.  The paper's law has no switching term by default (``eta = 0``), yet in
steady following on the bundled road its ``u`` reversed direction about 1.6 times a
second (the ISO 15622 block of ``metrics.json``: sign changes of ``du/dt`` beyond
0.05 /s).  Measured: the road's grade is piecewise linear in chainage with a vertex
every ~25 m; each vertex steps ``R`` and pulses the grade rate in ``dR/dt``, which
``T dx2d/dt`` amplifies by the actuator lag (a pulse of ~0.1 in ``u`` per 0.1 %
grade change), once a vertex.  ``grade_filter_s`` (default 0.7 s *(ours)*) passes the
grade the law uses through a first-order filter and takes its rate as the filter's
exact derivative; fed with the road map ``grade_filter_s`` of travel ahead
(``Observation.grade_preview_rad``), the filter's lag cancels on a steady change of
grade.  Reversals in steady following on the bundled ``highway`` run: 1.59 /s ->
0.97 /s (a steepening climb of vertices alone: 1.75 /s -> 0, `tests/acc_ctrl/
test_smc.py`); what is left is the answer to the grade the plant really feels
between vertices and to the leader's motion.  A longer filter removes more
(1.0 s: 0.77 /s) but lets the grade error move the speed (SUMO set-speed overshoot
above 1 %).  A boundary layer would not help: the reversals are not switching.

Behind the radar the reversals are its noise: linearised, ``u`` holds the desired
acceleration with the gain ``T M_eq (k1 + k2) / C1`` (4.0 per m/s^2 for the paper's
car) and the desired speed with ``T M_eq k1 k2 / C1`` (1.5 per m/s), so the estimated
leader acceleration and speed carry their noise into the demanded force (measured on
``highway``, derivative estimate: 0.58 and 0.31 of ``u``, 0.88 together).  A quieter
estimate lags more and costs the SMC string stability (`acc_ctrl.radar`, the tracker;
the README's table "Chattering behind the radar").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from acc_ctrl.controller import Observation
from acc_ctrl.errors import ConfigError
from acc_ctrl.kernels import is_kernel_vector, kernel_vector, kernels_module
from acc_ctrl.params import PAPER_VEHICLE, FloatOrArray, VehicleParams, _validate, nonneg, positive

__all__ = ["SmcController", "SmcParams", "SmcState"]


@dataclass(frozen=True)
class SmcParams:
    """Sliding mode gains.

    Parameters
    ----------
    k1_per_s : float
        Speed surface rate k1 in 1/s (> 0).  Default 0.5 /s: speed-error time
        constant 2 s, comparable to the PID loop and within the comfort limits for
        the step sizes of the paper's profile.
    k2_per_s : float
        Force surface rate k2 in 1/s (> 0).  Default 1.5 /s: ``k2 tau = 0.3`` with the
        plant's 0.2 s delay, below ``1/e = 0.37`` where the delayed loop
        ``ds2/dt = -k2 s2(t - tau)`` stops being monotone (and far from the stability
        limit ``pi/2``); ``k2 = 3 k1`` keeps the cascade from overshooting.
    eta_n_per_s : float
        Switching gain eta in N/s (>= 0); 0 is the paper's law.
    boundary_layer_n : float
        Boundary-layer width phi in N (> 0) of ``sat(s2/phi)`` (no chattering).
    grade_filter_s : float
        Time constant in s (>= 0) of a first-order low-pass on the grade the law
        uses in ``R`` and ``dR/dt`` (0: the observed grade and grade rate, the paper's
        law).  See the module docstring, "Chattering".
    u_min, u_max : float
        Output limits of ``u`` (dimensionless, ``F_d = C1 u``).  Defaults: the
        `PAPER_VEHICLE` brake and traction force limits over C1 *(ours)*.
    accel_source : {"model", "measured"}
        Where ``dv/dt`` in ``dx2d/dt`` comes from.
    """

    k1_per_s: float = positive(0.5)
    k2_per_s: float = positive(1.5)
    eta_n_per_s: float = nonneg(0.0)
    boundary_layer_n: float = positive(200.0)
    grade_filter_s: FloatOrArray = nonneg(0.7)
    u_min: float = -float(PAPER_VEHICLE.max_brake_force_n) / float(PAPER_VEHICLE.actuator_gain_n)
    u_max: float = float(PAPER_VEHICLE.max_traction_force_n) / float(PAPER_VEHICLE.actuator_gain_n)
    accel_source: str = "model"

    def __post_init__(self) -> None:
        _validate(self)
        for name in ("u_min", "u_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or np.isnan(np.asarray(v, dtype=float)).any():
                raise ConfigError(name, v, "must be a number")
        if not np.all(np.asarray(self.u_min, float) < np.asarray(self.u_max, float)):
            raise ConfigError("u_min", self.u_min, "must be below u_max")
        if self.accel_source not in ("model", "measured"):
            raise ConfigError("accel_source", self.accel_source, "must be model or measured")


@dataclass(frozen=True)
class SmcState:
    """Surfaces of the last step (logged by the co-simulation), every field ``(n,)``.

    Attributes
    ----------
    s1_mps : ndarray
        Speed surface ``v - v_d`` in m/s.
    s2_n : ndarray
        Force surface ``F_d - x2d`` in N.
    x2d_n : ndarray
        Virtual (desired) traction force in N.
    saturated : ndarray of bool
        Whether ``u`` hit a limit.
    grade_rad : ndarray or None
        The grade (rad) the law used (low-passed with ``grade_filter_s``); None
        before the first step (the filter then starts at the first grade it sees).
    """

    s1_mps: np.ndarray
    s2_n: np.ndarray
    x2d_n: np.ndarray
    saturated: np.ndarray
    grade_rad: np.ndarray | None = None


def _as_shape(x: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``x`` as a float array of ``shape`` (broadcast only where it is not already)."""
    a = np.asarray(x, float)
    return a if a.shape == shape else np.broadcast_to(a, shape)


class SmcController:
    """Sliding mode controller on the nominal vehicle model (see the module docstring).

    Parameters
    ----------
    params : SmcParams
        Gains and limits.
    vehicle : VehicleParams
        Nominal model: equivalent mass (kg), mass (kg), c_d (N/(m/s)^2), C_rr,
        g (m/s^2), C1 (N), T (s).  Fields may be per-vehicle arrays.
    """

    def __init__(
        self, params: SmcParams | None = None, vehicle: VehicleParams = PAPER_VEHICLE
    ) -> None:
        self.params = SmcParams() if params is None else params
        self.vehicle = vehicle
        # The compiled sample after the grade filter (`acc_ctrl.kernels`: the same
        # operations as `step` below); None: numpy.
        kernels = kernels_module()
        p = self.params
        scalar = all(np.ndim(x) == 0 for x in (p.k1_per_s, p.k2_per_s, p.eta_n_per_s,
                                                p.boundary_layer_n, p.u_min, p.u_max))
        self._kernel = kernels.smc_step if kernels is not None and scalar else None
        self._vehicle_vectors: tuple[np.ndarray, ...] | None = None
        self._filter: tuple[Any, ...] | None = None  # `_grade`'s constants for a dt

    def reset(self, n_vehicles: int, obs: Observation | None = None) -> SmcState:
        """Zero surfaces; the grade-rate filter starts at the first step's grade rate
        (``obs`` is accepted, unused)."""
        n = int(n_vehicles)
        if n < 1:
            raise ConfigError("n_vehicles", n_vehicles, "must be >= 1")
        z = np.zeros(n)
        return SmcState(z.copy(), z.copy(), z.copy(), np.zeros(n, bool))

    def resistance_n(self, speed_mps: np.ndarray, grade_rad: np.ndarray) -> np.ndarray:
        """Nominal resistive force R(v, theta) in N (aero + rolling + grade)."""
        veh = self.vehicle
        v = np.asarray(speed_mps, float)
        th = np.asarray(grade_rad, float)
        mg = veh.mass_kg * veh.gravity_mps2
        return veh.drag_coeff_ns2pm2 * v * np.abs(v) + veh.rolling_coeff * mg * np.cos(
            th
        ) + mg * np.sin(th)

    def _grade(self, obs: Observation, state: SmcState, shape: tuple[int, ...],
               dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The grade (rad) and grade rate (rad/s) the law uses: the observed ones, or
        with ``grade_filter_s`` the road's grade through ``tau dth_f/dt = th - th_f``
        (backward Euler: stable and monotone for any dt) and the filter's own exact
        derivative ``(th - th_f) / tau``, both continuous where the road's
        piecewise-linear grade has kinks (the observed grade rate is then unused)."""
        th = _as_shape(obs.grade_rad, shape)
        rate = _as_shape(obs.grade_rate_radps, shape)
        f = self._filter
        if f is None or f[0] != dt_s:  # the filter's constants for this sample period
            tau = np.asarray(self.params.grade_filter_s, float)
            on = tau > 0.0
            f = self._filter = (dt_s, on, bool(np.any(on)), bool(np.all(on)),
                                dt_s / (tau + dt_s), np.where(on, tau, 1.0))
        _, on, any_on, all_on, weight, tau_or_1 = f
        if not any_on:
            return th, rate
        ahead = th if obs.grade_preview_rad is None else _as_shape(obs.grade_preview_rad, shape)
        prev = state.grade_rad
        th_f = ahead if prev is None else prev + (ahead - prev) * weight
        rate_f = (ahead - th_f) / tau_or_1
        if all_on:  # np.where(on, ...) would pick these, every one
            return th_f, rate_f
        return np.where(on, th_f, th), np.where(on, rate_f, rate)

    def step(self, obs: Observation, state: SmcState, dt_s: float) -> tuple[np.ndarray, SmcState]:
        """One control sample (static but for the grade-rate filter).

        Parameters
        ----------
        obs : Observation
            Speed (m/s), desired speed (m/s), its first and second derivatives
            (m/s^2, m/s^3), traction force (N), grade (rad), and the measured
            acceleration (m/s^2) if ``accel_source == "measured"``.
        state : SmcState
            The previous step's: only the filtered grade rate is carried over.
        dt_s : float
            Sample period in s (> 0).

        Returns
        -------
        u : ndarray (n,)
            Saturated control signal.
        state : SmcState
            Surfaces s1, s2 and x2d at this sample.
        """
        if not dt_s > 0.0:
            raise ConfigError("dt_s", dt_s, "must be > 0")
        p = self.params
        veh = self.vehicle
        m_eq = veh.equivalent_mass_kg
        v = np.asarray(obs.speed_mps, float)
        force = np.asarray(obs.traction_force_n, float)
        th, rate = self._grade(obs, state, v.shape, dt_s)
        if self._kernel is not None:
            out = self._compiled_step(obs, v, force, th, rate)
            if out is not None:
                return out
        res = self.resistance_n(v, th)
        s1 = v - obs.desired_speed_mps
        x2d = m_eq * (obs.desired_accel_mps2 - p.k1_per_s * s1) + res
        s2 = force - x2d
        if p.accel_source == "model":
            accel = (force - res) / m_eq
        else:
            accel = np.asarray(obs.accel_mps2, float)
        ds1 = accel - obs.desired_accel_mps2
        # dR/dt: aero through dv/dt, rolling and grade through the grade rate.
        mg = veh.mass_kg * veh.gravity_mps2
        dres = 2.0 * veh.drag_coeff_ns2pm2 * np.abs(v) * accel + mg * (
            np.cos(th) - veh.rolling_coeff * np.sin(th)
        ) * rate
        dx2d = m_eq * (obs.desired_jerk_mps3 - p.k1_per_s * ds1) + dres
        switch = p.eta_n_per_s * np.clip(s2 / p.boundary_layer_n, -1.0, 1.0)
        u_raw = (veh.actuator_lag_s * (dx2d - p.k2_per_s * s2 - switch) + force) / (
            veh.actuator_gain_n
        )
        u = np.clip(u_raw, p.u_min, p.u_max)
        n = v.shape
        new = SmcState(
            s1_mps=np.broadcast_to(s1, n).astype(float),
            s2_n=np.broadcast_to(s2, n).astype(float),
            x2d_n=np.broadcast_to(x2d, n).astype(float),
            saturated=np.broadcast_to(u != u_raw, n).copy(),
            grade_rad=np.array(th, float),
        )
        return np.broadcast_to(u, n).astype(float), new

    def _compiled_step(self, obs: Observation, v: np.ndarray, force: np.ndarray,
                       th: np.ndarray, rate: np.ndarray) -> tuple[np.ndarray, SmcState] | None:
        """`step` after the grade filter by the compiled kernel, for ``(n,)`` vectors
        (the grade's cosine and sine by numpy); None where it does not apply."""
        n = v.shape
        p = self.params
        measured = p.accel_source != "model"
        signals = [v, force, obs.desired_speed_mps, obs.desired_accel_mps2,
                   obs.desired_jerk_mps3] + ([obs.accel_mps2] if measured else [])
        if v.ndim != 1 or not all(is_kernel_vector(x, n) for x in signals):
            return None
        vectors = self._vehicle_vectors
        if vectors is None:
            veh = self.vehicle
            vectors = self._vehicle_vectors = tuple(
                kernel_vector(x) for x in (
                    veh.equivalent_mass_kg, veh.mass_kg, veh.gravity_mps2,
                    veh.drag_coeff_ns2pm2, veh.rolling_coeff, veh.actuator_lag_s,
                    veh.actuator_gain_n))
        if any(x.size not in (1, n[0]) for x in vectors):
            return None
        u, s1, s2, x2d = (np.empty(n) for _ in range(4))
        sat = np.empty(n, bool)
        self._kernel(u, s1, s2, x2d, sat, v, force, obs.desired_speed_mps,
                     obs.desired_accel_mps2, obs.desired_jerk_mps3,
                     obs.accel_mps2 if measured else None, np.cos(th), np.sin(th),
                     np.ascontiguousarray(rate, dtype=float), *vectors,
                     float(p.k1_per_s), float(p.k2_per_s), float(p.eta_n_per_s),
                     float(p.boundary_layer_n), float(p.u_min), float(p.u_max))
        return u, SmcState(s1_mps=s1, s2_n=s2, x2d_n=x2d, saturated=sat,
                           grade_rad=np.array(th, float))
