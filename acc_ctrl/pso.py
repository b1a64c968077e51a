"""Hybrid chaotic particle swarm tuner for the PID speed loop (MODEL.md Sec. 6, Eq. 19-27).

The fitness of a candidate ``[Kp, Ki, Kd]`` is the paper's Eq. 21 for a unit step in
the desired speed on the linear plant ``H(s)`` (Eq. 18) in the loop of the paper's
Fig. 5::

    J = w1 * integral_0^T |e(t)| dt + w2 * t_s

where ``e = r - y`` and ``t_s`` is the 2 % settling time.  Both terms are evaluated on
one uniform time grid (``FitnessConfig.dt_s``): the integral by the trapezoidal rule,
``t_s`` as the last grid crossing of the band, refined by linear interpolation between
the two grid points around it.  `batch_cost` and `reference_cost` share this grid
definition, so they differ only by how ``e(t_k)`` is computed.

Batch evaluation (`batch_cost`)
-------------------------------
With ``H = N/D`` and the PID ``C = Nc/Dc``, ``Dc = s (Tf s + 1)``, the error transform
of a unit step is strictly proper, ``E(s) = Q(s)/P(s)`` with::

    P = D Dc + N Nc                          (closed-loop characteristic polynomial)
    Q = D (Tf s + 1)                         (derivative on the error, Fig. 5)
    Q = D (Tf s + 1) + Kd s N                (derivative on the measurement)

Both are affine in the gains, so the coefficients of all candidates come from one
matrix product.  The roots ``p_i`` of every ``P`` come from one batched eigenvalue call
on the companion matrices, the residues are ``r_i = Q(p_i)/P'(p_i)``, and the error on
the grid is ``e(t_k) = Re sum_i r_i exp(p_i t_k)``: exact at the grid points (no time
stepping error).  ``exp(p t_k)`` is factored as ``exp(p t_b) exp(p t_B j)`` (``k = jB + b``)
so the whole grid for all candidates is one batched complex matrix product instead of
``n * order * n_steps`` complex exponentials.  Candidates with (nearly) repeated poles,
whose residues would cancel badly, are recomputed by exact matrix exponentials of a
state-space realisation.

Unstable candidates, and stable ones that have not settled by the horizon, get the
finite ``FitnessConfig.penalty_cost``.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from acc_ctrl.errors import ConfigError, check_finite, check_nonnegative, check_positive
from acc_ctrl.params import PAPER_VEHICLE, VehicleParams

__all__ = [
    "FitnessConfig",
    "PsoConfig",
    "PsoResult",
    "batch_cost",
    "default_plant_coefficients",
    "default_plant_tf",
    "exact_cost",
    "expm_taylor",
    "pid_tf",
    "random_search",
    "reference_cost",
    "tune_pid",
]

#: Names of the three particle coordinates, in order.
GAIN_NAMES = ("kp", "ki", "kd")


def default_plant_coefficients(
    vehicle: VehicleParams = PAPER_VEHICLE, v0_mps: float = 20.0
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 18 as polynomial coefficients ``(num, den)``, highest power first.

    ``H(s) = C1 (1 - tau s/2) / ((T s + 1)(1 + tau s/2)(M_eq s + 2 c_d v0))``: the
    linearised plant with a first-order Pade delay, from the control signal ``u`` to
    the speed in m/s.  numpy only (python-control is imported by `default_plant_tf`).

    Parameters
    ----------
    vehicle : VehicleParams
        Scalar vehicle parameters (C1, T in s, tau in s, M_eq in kg, c_d in N/(m/s)^2).
    v0_mps : float
        Operating speed in m/s (the paper: 20 m/s).
    """
    c1 = float(vehicle.actuator_gain_n)
    lag_s = float(vehicle.actuator_lag_s)
    tau_s = float(vehicle.actuator_delay_s)
    m_kg = float(vehicle.equivalent_mass_kg)
    cd = float(vehicle.drag_coeff_ns2pm2)
    if tau_s == 0.0:  # no delay: drop the vanishing leading coefficients
        return np.array([c1]), np.polymul([lag_s, 1.0], [m_kg, 2.0 * cd * v0_mps])
    num = c1 * np.array([-tau_s / 2.0, 1.0])
    den = np.polymul(np.polymul([lag_s, 1.0], [tau_s / 2.0, 1.0]), [m_kg, 2.0 * cd * v0_mps])
    return num, den


def default_plant_tf(vehicle: VehicleParams = PAPER_VEHICLE, v0_mps: float = 20.0) -> Any:
    """`default_plant_coefficients` as a ``control.TransferFunction``."""
    import control

    return control.tf(*default_plant_coefficients(vehicle, v0_mps))


def pid_tf(kp: float, ki: float, kd: float, derivative_filter_s: float) -> Any:
    """The continuous PID ``Kp + Ki/s + Kd s/(Tf s + 1)`` as ``control.tf``."""
    import control

    tf_s = derivative_filter_s
    return control.tf([kp * tf_s + kd, kp + ki * tf_s, ki], [tf_s, 1.0, 0.0])


@dataclass(frozen=True)
class FitnessConfig:
    """Fitness of a PID candidate (Eq. 21) for a unit step in the desired speed.

    Parameters
    ----------
    plant : control.TransferFunction, (num, den) or None
        Strictly proper SISO plant ``H(s)`` from ``u`` to speed (m/s), as a
        python-control transfer function or a pair of coefficient arrays (highest
        power first). ``None`` means Eq. 18 from `PAPER_VEHICLE` at v0 = 20 m/s with a
        first-order Pade delay (`default_plant_coefficients`).
    w1 : float
        Weight of the integral of absolute error, per (m/s * s).  *(ours: 1)*
    w2 : float
        Weight of the settling time, per s.  *(ours: 1; the paper gives no values)*
    horizon_s : float
        Length of the step response in s.
    dt_s : float
        Grid step in s for the trapezoidal integral and the settling time.  0.02 s
        keeps the grid cost within 0.1 % of a 10x finer grid for the paper's gains
        and the tuned optimum (measured in ``tests/acc_ctrl/test_pso.py``).
    settling_band : float
        Settling band as a fraction of the unit step (0.02 = 2 %).
    derivative_on : {"error", "measurement"}
        Where the derivative acts; "error" is the paper's Fig. 5 loop.
    derivative_filter_s : float
        Time constant Tf in s of the derivative filter ``Kd s/(Tf s + 1)``; 0 gives
        the ideal derivative.  0.01 s puts the filter pole at 100 rad/s, far above
        the loop crossover (~1 rad/s); the paper's gains cost 6.94 with it and 7.05
        with the ideal derivative (the settling time moves by 0.1 s).
    penalty_cost : float
        Cost given to unstable candidates and to those not settled by the horizon.
    """

    plant: Any = None
    w1: float = 1.0
    w2: float = 1.0
    horizon_s: float = 100.0
    dt_s: float = 0.02
    settling_band: float = 0.02
    derivative_on: str = "error"
    derivative_filter_s: float = 0.01
    penalty_cost: float = 1.0e6

    def __post_init__(self) -> None:
        check_nonnegative("w1", self.w1)
        check_nonnegative("w2", self.w2)
        check_positive("horizon_s", self.horizon_s)
        check_positive("dt_s", self.dt_s)
        if self.dt_s >= self.horizon_s:
            raise ConfigError("dt_s", self.dt_s, "must be below horizon_s")
        check_positive("settling_band", self.settling_band)
        check_nonnegative("derivative_filter_s", self.derivative_filter_s)
        check_positive("penalty_cost", self.penalty_cost)
        if self.derivative_on not in ("error", "measurement"):
            raise ConfigError("derivative_on", self.derivative_on, "must be error or measurement")
        num, den = _plant_coefficients(self.plant)
        object.__setattr__(self, "_num_den", (num, den))

    def plant_coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """``(num, den)`` of the plant, leading zeros trimmed, highest power first."""
        num, den = self._num_den  # type: ignore[attr-defined]
        return num.copy(), den.copy()

    def plant_tf(self) -> Any:
        """The plant as a ``control.TransferFunction`` (imports python-control)."""
        import control

        return control.tf(*self.plant_coefficients())

    @property
    def time_grid_s(self) -> np.ndarray:
        """The evaluation grid ``0, dt, ..., horizon`` in s."""
        n = int(round(self.horizon_s / self.dt_s))
        return np.arange(n + 1) * self.dt_s


def _plant_coefficients(plant: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(num, den)`` of a plant given as None, a (num, den) pair or a SISO transfer
    function (anything with python-control's ``num``/``den``/``ninputs``/``noutputs``)."""
    if plant is None:
        num, den = default_plant_coefficients()
    elif isinstance(plant, tuple) and len(plant) == 2:
        num, den = plant
    elif hasattr(plant, "num") and hasattr(plant, "den"):
        if getattr(plant, "ninputs", 1) != 1 or getattr(plant, "noutputs", 1) != 1:
            raise ConfigError("plant", plant, "must be a SISO transfer function")
        num, den = plant.num[0][0], plant.den[0][0]
    else:
        raise ConfigError("plant", plant, "must be a transfer function or (num, den)")
    try:
        num = np.trim_zeros(np.atleast_1d(np.asarray(num, float)), "f")
        den = np.trim_zeros(np.atleast_1d(np.asarray(den, float)), "f")
    except (TypeError, ValueError):
        raise ConfigError("plant", plant, "coefficients must be numbers") from None
    if num.ndim != 1 or den.ndim != 1 or not (np.all(np.isfinite(num))
                                              and np.all(np.isfinite(den))):
        raise ConfigError("plant", plant, "coefficients must be finite 1-D arrays")
    if num.size == 0 or num.size >= den.size:
        raise ConfigError("plant", plant, "must be strictly proper")
    return num, den


# ---------------------------------------------------------------------------------
# cost on a grid (shared definition)
# ---------------------------------------------------------------------------------


def _grid_cost(t_s: np.ndarray, err: np.ndarray, fit: FitnessConfig,
               work: _Workspace | None = None) -> np.ndarray:
    """Eq. 21 from sampled errors ``err`` of shape ``(n, n_t)``; penalty if not settled.

    Every operation is row by row, so a row's cost does not depend on the other rows.
    ``work``: buffers reused between calls (`_Workspace`), the same values."""
    dt = t_s[1] - t_s[0]
    if work is None:
        a = np.abs(err)
        out = a > fit.settling_band
    else:
        a = np.abs(err, out=work.get("abs", err.shape, float))
        out = np.greater(a, fit.settling_band, out=work.get("out", err.shape, bool))
    iae = dt * (a.sum(axis=1) - 0.5 * (a[:, 0] + a[:, -1]))
    n_t = t_s.size
    # index of the last sample outside the band (-1 if always inside)
    last = np.where(out.any(axis=1), n_t - 1 - np.argmax(out[:, ::-1], axis=1), -1)
    settled = last < n_t - 1
    ts = np.zeros(err.shape[0])
    inner = settled & (last >= 0)
    i = last[inner]
    a0 = a[inner, i]
    a1 = a[inner, i + 1]
    ts[inner] = t_s[i] + dt * (a0 - fit.settling_band) / (a0 - a1)
    cost = fit.w1 * iae + fit.w2 * ts
    bad = ~settled | ~np.isfinite(cost)
    return np.where(bad, fit.penalty_cost, cost)


class _Workspace(threading.local):
    """The batch cost's large arrays, kept between calls of one thread.

    The swarm evaluates arrays of the same few shapes (about 3 MB at 40 candidates)
    every iteration; allocated afresh, the C allocator hands large blocks back to the
    system and the next call faults the pages in again (measured: the paper's tune
    0.60 s against 0.23 s with reused buffers).  Reusing them changes no value."""

    def __init__(self) -> None:
        self._arrays: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        a = self._arrays.get(name)
        if a is None or a.shape != shape or a.dtype != np.dtype(dtype):
            a = self._arrays[name] = np.empty(shape, dtype)
        return a


_WORK = _Workspace()


# ---------------------------------------------------------------------------------
# batch evaluation (modal)
# ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Poly:
    """Gain-affine closed-loop polynomials, highest power first, padded to one length."""

    p0: np.ndarray  # (m+1,) gain-free part of P
    p_gain: np.ndarray  # (3, m+1) d P / d [kp, ki, kd]
    q0: np.ndarray  # (m,) gain-free part of Q
    q_kd: np.ndarray  # (m,) d Q / d kd


def _pad(a: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate([np.zeros(n - a.size), a])


def _closed_loop_polys(fit: FitnessConfig) -> _Poly:
    num, den = fit.plant_coefficients()
    tf_s = fit.derivative_filter_s
    dc = np.array([tf_s, 1.0, 0.0])
    # Nc = kp (Tf s^2 + s) + ki (Tf s + 1) + kd s^2
    basis = [np.array([tf_s, 1.0, 0.0]), np.array([0.0, tf_s, 1.0]), np.array([1.0, 0.0, 0.0])]
    parts = [np.polymul(den, dc)] + [np.polymul(num, b) for b in basis]
    q_parts = [np.polymul(den, [tf_s, 1.0])]
    q_parts.append(np.polymul(num, [1.0, 0.0]) if fit.derivative_on == "measurement" else [0.0])
    # Degree of P: drop leading powers whose coefficient is zero for every gain.
    width = max(p.size for p in parts)
    stack = np.array([_pad(np.asarray(p, float), width) for p in parts])
    lead = int(np.argmax(np.any(stack != 0.0, axis=0)))
    stack = stack[:, lead:]
    m = stack.shape[1] - 1
    q = np.array([_pad(np.trim_zeros(np.asarray(p, float), "f"), m) for p in q_parts])
    return _Poly(p0=stack[0], p_gain=stack[1:], q0=q[0], q_kd=q[1])


def _polyval_batch(coef: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Horner for per-row polynomials ``coef (n, k)`` at ``x (n, m)``."""
    out = np.zeros(x.shape, dtype=x.dtype) + coef[:, :1]
    for j in range(1, coef.shape[1]):
        out = out * x + coef[:, j : j + 1]
    return out


def _companions(p: np.ndarray) -> np.ndarray:
    """Companion matrices ``(n, m, m)`` of the rows of ``p`` (n, m+1), highest power
    first: the closed loops' ``x' = A x`` in controllable canonical form."""
    n, m1 = p.shape
    m = m1 - 1
    comp = np.zeros((n, m, m))
    comp[:, 0, :] = -(p[:, 1:] / p[:, :1])
    if m > 1:
        comp[:, np.arange(1, m), np.arange(m - 1)] = 1.0
    return comp


def _modal_errors(
    p: np.ndarray, q: np.ndarray, t_s: np.ndarray, block: int = 64
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sampled step errors for ``E = Q/P`` (rows), a flag for ill-conditioned rows, poles.

    ``p`` is (n, m+1) with nonzero leading coefficient, ``q`` is (n, m).
    """
    n, m1 = p.shape
    m = m1 - 1
    poles = np.linalg.eigvals(_companions(p))  # (n, m)
    dp = p[:, :-1] * np.arange(m, 0, -1)  # P'
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        res = _polyval_batch(q, poles) / _polyval_batch(dp, poles)
    # Residues much larger than e(0+) = q0/p0 signal nearly repeated poles.
    ill = ~np.all(np.isfinite(res), axis=1) | (np.max(np.abs(res), axis=1) > 1e4)
    n_t = t_s.size
    n_blk = -(-n_t // block)
    dt = t_s[1] - t_s[0]
    t_in = np.arange(block) * dt
    t_out = np.arange(n_blk) * block * dt
    safe_res = np.where(ill[:, None], 0.0, res)
    with np.errstate(over="ignore", invalid="ignore"):
        inner = np.exp(poles[:, :, None] * t_in)  # (n, m, B)
        outer = np.exp(poles[:, None, :] * t_out[:, None]) * safe_res[:, None, :]  # (n, J, m)
        grid = np.matmul(outer, inner, out=_WORK.get("grid", (n, n_blk, block), complex))
    return grid.reshape(n, n_blk * block)[:, :n_t].real, ill, poles


def expm_taylor(a: np.ndarray, terms: int = 18) -> np.ndarray:
    """Matrix exponential by scaling and squaring of its Taylor series (numpy only).

    ``A`` is scaled by ``2^-s`` to a 1-norm of at most 1/4, where ``terms`` = 18 terms
    leave a truncation error below ``0.25^19 / 19! ~ 3e-29`` relative, then squared
    ``s`` times.  For the small (order <= 6) closed-loop matrices of the tuner; checked
    against ``scipy.linalg.expm`` in the tests.
    """
    a = np.asarray(a, dtype=float)
    norm = float(np.abs(a).sum(axis=0).max()) if a.size else 0.0
    s = max(0, int(np.ceil(np.log2(norm / 0.25)))) if norm > 0.25 else 0
    b = a / 2.0**s
    out = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, terms + 1):
        term = term @ b / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def _expm_errors(p: np.ndarray, q: np.ndarray, t_s: np.ndarray, block: int = 64) -> np.ndarray:
    """Exact sampled step errors of ``Q/P`` by matrix exponentials (per row).

    In controllable canonical form ``x' = A x``, ``x(0) = e_1`` gives the impulse
    response of ``Q/P``, which is the step error since ``E(s) = Q/P`` is the error
    transform.  With ``Ad = expm(A dt)``, ``x(t_k) = Ad^k e_1``, computed as
    ``Ad^(jB) (Ad^b e_1)`` for ``k = jB + b`` (B matrix-vector and ~k/B matrix-matrix
    products instead of k).
    """
    n_t = t_s.size
    n_blk = -(-n_t // block)
    m = p.shape[1] - 1
    out = np.empty((p.shape[0], n_t))
    for i, a in enumerate(_companions(p)):
        c = q[i] / p[i, 0]
        ad = expm_taylor(a * (t_s[1] - t_s[0]))
        inner = np.empty((block, m))  # Ad^b e_1
        x = np.zeros(m)
        x[0] = 1.0
        for b in range(block):
            inner[b] = x
            x = ad @ x
        ad_block = np.linalg.matrix_power(ad, block)
        outer = np.empty((n_blk, m, m))  # Ad^(jB)
        outer[0] = np.eye(m)
        for j in range(1, n_blk):
            outer[j] = ad_block @ outer[j - 1]
        states = np.einsum("jmk,bk->jbm", outer, inner).reshape(n_blk * block, m)[:n_t]
        out[i] = states @ c
    return out


def batch_cost(gains: np.ndarray, fitness: FitnessConfig | None = None) -> np.ndarray:
    """Eq. 21 cost for many PID candidates in one vectorised evaluation.

    Parameters
    ----------
    gains : ndarray, shape (n, 3)
        Rows ``[Kp, Ki, Kd]`` (Kp, Kd dimensionless per (m/s), Ki per (m/s * s)).
    fitness : FitnessConfig, optional
        Cost definition; default `FitnessConfig()`.

    Returns
    -------
    ndarray, shape (n,)
        Cost per candidate; ``fitness.penalty_cost`` where unstable or not settled.
    """
    fit = FitnessConfig() if fitness is None else fitness
    g = np.atleast_2d(np.asarray(gains, float))
    if g.ndim != 2 or g.shape[1] != 3:
        raise ConfigError("gains", g.shape, "must have shape (n, 3)")
    polys = _cached_polys(fit)
    return _batch_cost_polys(g, fit, polys)


_POLY_CACHE: dict[int, tuple[FitnessConfig, _Poly]] = {}


def _cached_polys(fit: FitnessConfig) -> _Poly:
    hit = _POLY_CACHE.get(id(fit))
    if hit is not None and hit[0] is fit:
        return hit[1]
    polys = _closed_loop_polys(fit)
    if len(_POLY_CACHE) > 64:
        _POLY_CACHE.clear()
    _POLY_CACHE[id(fit)] = (fit, polys)
    return polys


def _batch_cost_polys(g: np.ndarray, fit: FitnessConfig, polys: _Poly, *,
                      exact: bool = False) -> np.ndarray:
    """Costs of the candidates ``g``; ``exact``: every stable one by `_expm_errors`
    (no modal evaluation), as `exact_cost` checks it."""
    n = g.shape[0]
    cost = np.full(n, fit.penalty_cost)
    finite = np.all(np.isfinite(g), axis=1)
    p = polys.p0[None, :] + g @ polys.p_gain
    q = polys.q0[None, :] + g[:, 2:3] * polys.q_kd[None, :]
    lead_ok = np.abs(p[:, 0]) > 1e-12 * np.max(np.abs(p), axis=1)
    ok = finite & lead_ok
    if not np.any(ok):
        return cost
    t = fit.time_grid_s
    if exact:
        err, poles = None, np.linalg.eigvals(_companions(p[ok]))
        ill = np.ones(poles.shape[0], dtype=bool)
    else:
        err, ill, poles = _modal_errors(p[ok], q[ok], t)
    stable = np.all(poles.real < 0.0, axis=1)
    idx = np.flatnonzero(ok)
    use = stable & ~ill
    if np.any(use):
        assert err is not None
        # every row (its cost is row by row; the others' values are discarded)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            cost[idx[use]] = _grid_cost(t, err, fit, _WORK)[use]
    redo = stable & ill
    if np.any(redo):
        cost[idx[redo]] = _grid_cost(t, _expm_errors(p[ok][redo], q[ok][redo], t), fit)
    return cost


def reference_cost(gains: np.ndarray, fitness: FitnessConfig | None = None) -> float:
    """Eq. 21 cost of one candidate, from python-control (the independent reference).

    The closed loop is built with ``control.tf`` / ``control.feedback`` and its unit
    step response computed by ``control.forced_response`` on ``fitness.time_grid_s``;
    the cost is then evaluated with the same grid definition as `batch_cost`.
    """
    import control

    fit = FitnessConfig() if fitness is None else fitness
    kp, ki, kd = (float(x) for x in np.asarray(gains, float).reshape(3))
    h = fit.plant_tf()
    c = pid_tf(kp, ki, kd, fit.derivative_filter_s)
    if fit.derivative_on == "error":
        loop = control.feedback(c * h, 1)
    else:
        # u = C_PI (r - y) - C_D y  =>  Y/R = C_PI H / (1 + C H)
        c_pi = control.tf([kp, ki], [1.0, 0.0])
        loop = control.minreal(c_pi * control.feedback(h, c), verbose=False)
    if np.any(np.real(loop.poles()) >= 0.0):
        return float(fit.penalty_cost)
    t = fit.time_grid_s
    resp = control.forced_response(loop, T=t, U=np.ones_like(t))
    err = 1.0 - np.asarray(resp.outputs, float).reshape(1, -1)
    return float(_grid_cost(t, err, fit)[0])


def exact_cost(gains: np.ndarray, fitness: FitnessConfig | None = None) -> float:
    """Eq. 21 cost of one candidate by the state-space matrix exponential.

    The closed loop's error transform ``Q/P`` in controllable canonical form is
    propagated exactly from grid point to grid point with ``expm(A dt)`` (`expm_taylor`);
    no poles, no residues.  It checks `batch_cost`'s modal evaluation by another
    method without importing python-control (`reference_cost` is the check that
    builds the loop independently, with python-control's algebra).
    """
    fit = FitnessConfig() if fitness is None else fitness
    g = np.asarray(gains, float).reshape(1, 3)
    return float(_batch_cost_polys(g, fit, _cached_polys(fit), exact=True)[0])


# ---------------------------------------------------------------------------------
# the swarm
# ---------------------------------------------------------------------------------

_BAD_Z0 = (0.0, 0.25, 0.5, 0.75, 1.0)


@dataclass(frozen=True)
class PsoConfig:
    """Hybrid chaotic PSO settings (Eq. 19-27).

    Parameters
    ----------
    n_particles : int
        Swarm size (the paper: 30).
    n_iterations : int
        Number of swarm updates after the initial evaluation.
    w_start, w_end : float
        Inertia weight, decreasing linearly over the iterations (Shi & Eberhart).
    c1, c2 : float
        Cognitive and social acceleration coefficients.
    lower, upper : tuple of 3 float
        Search box for ``[Kp, Ki, Kd]``.  ``[0,10] x [0,2] x [0,10]`` *(ours)*: about
        five times the paper's optimum in Kp and Kd; Ki above 2 only destabilises
        this plant (its slow pole is at 0.019 rad/s, the loop crosses near 1 rad/s).
    v_max_frac : float
        Velocity limit per coordinate as a fraction of the box width.
    reinit_frac : float
        A particle whose every velocity component is below ``reinit_frac * v_max``
        gets a fresh velocity uniform in ``[-v_max, v_max]`` (Eq. 25-27).
    chaos_mu : float
        Logistic map parameter (4 = fully chaotic).
    chaos_z0 : tuple of 3 float
        Initial logistic-map values per coordinate, in (0, 1) but not 0.25/0.5/0.75.
    chaos_n : int
        Exponent of the shrinking disturbance ``lambda_k = 1 - ((k-1)/k)^n``.
    n_chaos : int
        Chaotic local-search candidates around the global best per iteration
        (evaluated in the same batch as the particles).
    seed : int
        Seed of the random generator; the tuner is deterministic for a seed.
    """

    n_particles: int = 30
    n_iterations: int = 100
    w_start: float = 0.9
    w_end: float = 0.4
    c1: float = 2.0
    c2: float = 2.0
    lower: tuple[float, float, float] = (0.0, 0.0, 0.0)
    upper: tuple[float, float, float] = (10.0, 2.0, 10.0)
    v_max_frac: float = 0.2
    reinit_frac: float = 0.01
    chaos_mu: float = 4.0
    chaos_z0: tuple[float, float, float] = (0.1234, 0.3571, 0.6803)
    chaos_n: int = 2
    n_chaos: int = 10
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("n_particles", "n_iterations", "chaos_n", "n_chaos", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ConfigError(name, v, "must be an integer")
        if self.n_particles < 2:
            raise ConfigError("n_particles", self.n_particles, "must be >= 2")
        if self.n_iterations < 1:
            raise ConfigError("n_iterations", self.n_iterations, "must be >= 1")
        if self.chaos_n < 1:
            raise ConfigError("chaos_n", self.chaos_n, "must be >= 1")
        if self.n_chaos < 0:
            raise ConfigError("n_chaos", self.n_chaos, "must be >= 0")
        for name in ("w_start", "w_end", "c1", "c2"):
            check_nonnegative(name, getattr(self, name))
        check_positive("v_max_frac", self.v_max_frac)
        check_nonnegative("reinit_frac", self.reinit_frac)
        check_positive("chaos_mu", self.chaos_mu)
        for name in ("lower", "upper", "chaos_z0"):
            if len(getattr(self, name)) != 3:
                raise ConfigError(name, getattr(self, name), "needs 3 entries (kp, ki, kd)")
        for i, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True)):
            check_finite(f"lower[{i}]", lo)
            check_finite(f"upper[{i}]", hi)
            if not lo < hi:
                raise ConfigError(f"upper[{i}]", hi, "must be above lower")
        for i, z in enumerate(self.chaos_z0):
            zf = check_finite(f"chaos_z0[{i}]", z)
            if not 0.0 < zf < 1.0 or any(abs(zf - b) < 1e-9 for b in _BAD_Z0):
                raise ConfigError(f"chaos_z0[{i}]", z, "must be in (0,1), not 0.25/0.5/0.75")


@dataclass(frozen=True)
class PsoResult:
    """Outcome of `tune_pid`.

    Attributes
    ----------
    gains : ndarray, shape (3,)
        Best ``[Kp, Ki, Kd]`` found.
    cost : float
        Its Eq. 21 cost.
    history : ndarray, shape (n_iterations + 1,)
        Best cost after the initial swarm and after each iteration (Fig. 6).
    n_evaluations : int
        Number of cost evaluations spent.
    elapsed_s : float
        Wall-clock time of the tune in s.
    """

    gains: np.ndarray
    cost: float
    history: np.ndarray
    n_evaluations: int
    elapsed_s: float = field(default=0.0)


def _logistic(z: np.ndarray, mu: float) -> np.ndarray:
    z = mu * z * (1.0 - z)
    # Finite precision can land the orbit on a fixed point (0, 0.75) or on 0.5 -> 1 -> 0;
    # nudge it off so the search keeps moving.
    stuck = (z <= 1e-12) | (z >= 1.0 - 1e-12) | (np.abs(z - 0.75) < 1e-12)
    return np.where(stuck, 0.1234567 + 0.5 * z * 1e-3, z)


def tune_pid(config: PsoConfig | None = None, fitness: FitnessConfig | None = None) -> PsoResult:
    """Tune ``[Kp, Ki, Kd]`` by hybrid chaotic PSO on the Eq. 21 fitness.

    Each iteration: inertia ``w_k`` (linear from ``w_start`` to ``w_end``); velocity
    update Eq. 19 clipped to ``v_max``; re-initialisation of stalled velocities
    (Eq. 25-27); position update Eq. 20 clipped to the box (the velocity component
    that hits a wall is zeroed); ``n_chaos`` chaotic local-search candidates
    ``x' = (1 - lambda_k) g + lambda_k z`` around the global best ``g`` (box mapped to
    [0, 1], logistic map per coordinate, Eq. 22-24).  Particles and chaotic candidates
    are evaluated together in one `batch_cost` call; a better chaotic candidate
    replaces the global best.

    Parameters
    ----------
    config : PsoConfig, optional
        Swarm settings; default `PsoConfig()`.
    fitness : FitnessConfig, optional
        Cost definition; default `FitnessConfig()`.

    Returns
    -------
    PsoResult
    """
    cfg = PsoConfig() if config is None else config
    fit = FitnessConfig() if fitness is None else fitness
    t0 = time.perf_counter()
    polys = _cached_polys(fit)
    res = swarm_minimise(lambda g: _batch_cost_polys(g, fit, polys), cfg.lower, cfg.upper,
                         cfg, chaos_z0=cfg.chaos_z0)
    return dataclasses.replace(res, elapsed_s=time.perf_counter() - t0)


def chaos_start(n_dims: int) -> np.ndarray:
    """Initial logistic-map values for ``n_dims`` coordinates: spread over (0, 1) by the
    golden ratio from 0.1234, nudged off the map's bad points (0, 0.25, 0.5, 0.75, 1)."""
    z = np.mod(0.1234 + 0.6180339887 * np.arange(n_dims), 1.0)
    bad = np.isclose(z[:, None], np.array(_BAD_Z0)[None, :], atol=1e-3).any(axis=1)
    return np.where(bad, z + 0.0137, z)


def swarm_minimise(
    batch_cost_fn: Callable[[np.ndarray], np.ndarray],
    lower: Sequence[float],
    upper: Sequence[float],
    config: PsoConfig | None = None,
    chaos_z0: Sequence[float] | None = None,
) -> PsoResult:
    """Minimise ``batch_cost_fn`` (``(m, d) -> (m,)``) over the box ``[lower, upper]``:
    `swarms_minimise` with one swarm (the hybrid chaotic PSO of `tune_pid`)."""
    lo = np.asarray(lower, float)[None, :]
    hi = np.asarray(upper, float)[None, :]
    z0 = None if chaos_z0 is None else np.asarray(chaos_z0, float)[None, :]
    return swarms_minimise(lambda x: np.asarray(batch_cost_fn(x[0]), float)[None, :],
                           lo, hi, config, chaos_z0=z0)[0]


def swarms_minimise(
    batch_cost_fn: Callable[[np.ndarray], np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    config: PsoConfig | None = None,
    chaos_z0: np.ndarray | None = None,
) -> list[PsoResult]:
    """Independent swarms, one per problem, moved in lock step by hybrid chaotic PSO.

    Each swarm minimises its own cost over its own box; all candidates of all swarms
    go to ``batch_cost_fn`` in one call (the calibration simulates every follower's
    particles in one vectorised run).  Per swarm and iteration: inertia ``w_k``
    (linear from ``w_start`` to ``w_end``); velocity update Eq. 19 clipped to
    ``v_max``; re-initialisation of stalled velocities (Eq. 25-27); position update
    Eq. 20 clipped to the box (the velocity component that hits a wall is zeroed);
    ``n_chaos`` chaotic local-search candidates ``x' = (1 - lambda_k) g + lambda_k z``
    around the swarm's global best ``g`` (box mapped to [0, 1], logistic map per
    coordinate, Eq. 22-24); a better chaotic candidate replaces the global best.

    Parameters
    ----------
    batch_cost_fn : callable
        ``(S, m, d) array -> (S, m) costs``: candidate ``j`` of swarm ``i`` is
        ``x[i, j]``.
    lower, upper : ndarray (S, d)
        Each swarm's box (lower < upper, finite).
    config : PsoConfig, optional
        Swarm settings (its ``lower``/``upper`` are not used here).
    chaos_z0 : ndarray (S, d), optional
        Initial logistic-map values; default `chaos_start` for every swarm.

    Returns
    -------
    list of PsoResult
        One per swarm; ``gains`` holds its best point.
    """
    cfg = PsoConfig() if config is None else config
    t0 = time.perf_counter()
    lo = np.atleast_2d(np.asarray(lower, float))
    hi = np.atleast_2d(np.asarray(upper, float))
    n_s, d = lo.shape
    if hi.shape != lo.shape or d == 0 or not np.all(np.isfinite(lo) & np.isfinite(hi)):
        raise ConfigError("upper", hi.tolist(), "the box needs finite lower and upper bounds")
    if not np.all(lo < hi):
        raise ConfigError("upper", hi.tolist(), "must be above lower in every coordinate")
    rng = np.random.default_rng(cfg.seed)
    lo3, width = lo[:, None, :], (hi - lo)[:, None, :]
    hi3 = hi[:, None, :]
    v_max = cfg.v_max_frac * width
    n_p = cfg.n_particles
    swarms = np.arange(n_s)

    x = lo3 + rng.random((n_s, n_p, d)) * width
    v = (2.0 * rng.random((n_s, n_p, d)) - 1.0) * v_max
    cost = np.asarray(batch_cost_fn(x), float)
    n_eval = n_p
    p_best, p_cost = x.copy(), cost.copy()
    ib = np.argmin(cost, axis=1)
    g_best, g_cost = x[swarms, ib].copy(), cost[swarms, ib].copy()
    history = [g_cost.copy()]
    z = (np.tile(chaos_start(d), (n_s, 1)) if chaos_z0 is None
         else np.array(np.broadcast_to(np.asarray(chaos_z0, float), (n_s, d))))
    k_total = cfg.n_iterations
    v_max_b = np.broadcast_to(v_max, (n_s, n_p, d))

    for k in range(1, k_total + 1):
        w = cfg.w_start - (cfg.w_start - cfg.w_end) * (k - 1) / max(k_total - 1, 1)
        r1 = rng.random((n_s, n_p, d))
        r2 = rng.random((n_s, n_p, d))
        v = w * v + cfg.c1 * r1 * (p_best - x) + cfg.c2 * r2 * (g_best[:, None, :] - x)
        v = np.clip(v, -v_max, v_max)
        stalled = np.all(np.abs(v) < cfg.reinit_frac * v_max, axis=2)
        if np.any(stalled):
            v[stalled] = ((2.0 * rng.random((int(stalled.sum()), d)) - 1.0)
                          * v_max_b[stalled])
        x = x + v
        hit = (x < lo3) | (x > hi3)
        x = np.clip(x, lo3, hi3)
        v[hit] = 0.0

        # Chaotic local search around each global best (Eq. 22-24).
        lam = 1.0 - ((k - 1) / k) ** cfg.chaos_n
        g01 = (g_best - lo) / (hi - lo)
        cand = np.empty((n_s, cfg.n_chaos, d))
        for j in range(cfg.n_chaos):
            z = _logistic(z, cfg.chaos_mu)
            cand[:, j] = lo + ((1.0 - lam) * g01 + lam * z) * (hi - lo)

        all_x = np.concatenate([x, cand], axis=1)
        all_cost = np.asarray(batch_cost_fn(all_x), float)
        n_eval += all_x.shape[1]
        cost = all_cost[:, :n_p]
        better = cost < p_cost
        p_best[better] = x[better]
        p_cost[better] = cost[better]
        ib = np.argmin(all_cost, axis=1)
        best = all_cost[swarms, ib]
        improved = best < g_cost
        g_best[improved] = all_x[swarms, ib][improved]
        g_cost[improved] = best[improved]
        history.append(g_cost.copy())

    hist = np.asarray(history)
    elapsed = time.perf_counter() - t0
    return [PsoResult(gains=g_best[i].copy(), cost=float(g_cost[i]), history=hist[:, i].copy(),
                      n_evaluations=n_eval, elapsed_s=elapsed) for i in range(n_s)]


def random_search(
    n_evaluations: int,
    config: PsoConfig | None = None,
    fitness: FitnessConfig | None = None,
    batch: int = 40,
) -> PsoResult:
    """Pure random search in the PSO box with ``n_evaluations`` cost evaluations.

    The baseline `tune_pid` must beat; uses ``config.seed`` and ``config`` bounds.
    """
    cfg = PsoConfig() if config is None else config
    fit = FitnessConfig() if fitness is None else fitness
    t0 = time.perf_counter()
    polys = _cached_polys(fit)
    rng = np.random.default_rng(cfg.seed)
    lo = np.asarray(cfg.lower, float)
    hi = np.asarray(cfg.upper, float)
    best_x, best_c = lo.copy(), np.inf
    history = []
    done = 0
    while done < n_evaluations:
        m = min(batch, n_evaluations - done)
        xs = lo + rng.random((m, 3)) * (hi - lo)
        cs = _batch_cost_polys(xs, fit, polys)
        i = int(np.argmin(cs))
        if cs[i] < best_c:
            best_x, best_c = xs[i].copy(), float(cs[i])
        history.append(best_c)
        done += m
    return PsoResult(
        gains=best_x,
        cost=best_c,
        history=np.asarray(history),
        n_evaluations=done,
        elapsed_s=time.perf_counter() - t0,
    )
