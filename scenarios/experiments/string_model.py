"""The string-stability model of a scenario: its lead's excitation, the analytic
``Gamma`` of its egos, and the one verdict of a run (``metrics.json``'s
``string_stability``).

No SUMO and no output files: the output stage (`scenarios.outputs.array_outputs`)
takes the verdict from here, and the study (`scenarios.experiments.string_study`),
which runs SUMO through the output stage, builds on it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from acc_ctrl.errors import ConfigError
from analysis.string_freq import DEFAULT_OMEGA_RAD_S
from analysis.string_stability import Excitation, string_verdict
from scenarios.config.controllers import CONTROLLERS, ControllerKind, controller_kind
from scenarios.config.schema import Scenario

__all__ = ["SETTLE_MIN_S", "SETTLE_PERIODS", "analytic_gamma", "excitation_hz",
           "excitation_of", "gamma_curve", "modelled_kind", "peak_of", "run_verdict"]

#: Settled part of a sine run for the amplitude fit: from ``start_s`` plus this many
#: excitation periods (and at least `SETTLE_MIN_S`), to the end of the record.
SETTLE_PERIODS = 3.0
SETTLE_MIN_S = 30.0

def modelled_kind(name: str) -> ControllerKind:
    """The registry entry of a controller with a string-stability model, else ConfigError."""
    kind = controller_kind(name)
    if not kind.has_gamma:
        have = ", ".join(k for k, c in CONTROLLERS.items() if c.has_gamma)
        raise ConfigError("ego.controller", name, f"no string-stability model ({have})")
    return kind


# ----------------------------------------------------------------------------- model
def excitation_hz(sc: Scenario) -> float | None:
    """The lead's sine frequency in Hz, None for other profiles."""
    p = sc.lead.profile
    return float(p.frequency_hz) if p.kind == "sine" else None


def excitation_of(sc: Scenario) -> Excitation:
    """What the scenario's lead does, for `analysis.string_stability.string_verdict`.

    ``sine`` and ``multisine`` leads are periodic: their fit leaves out ``start_s``
    plus `SETTLE_PERIODS` periods (of the slowest component), at least `SETTLE_MIN_S`.
    Any other lead: the excitation starts at the profile's ``start_s`` (``brake``,
    ``stop_and_go``), at its first step (``steps``, ``paper``), or at 0 s.
    """
    p = sc.lead.profile
    if p.kind in ("sine", "multisine"):
        freqs = (float(p.frequency_hz),) if p.kind == "sine" else tuple(
            float(f) for f in p.frequencies_hz)
        settle = (max(SETTLE_MIN_S, SETTLE_PERIODS / freqs[0]) if p.kind == "sine"
                  else SETTLE_MIN_S + 1.0 / min(freqs))
        return Excitation(p.kind, float(p.start_s), freqs, settle, float(p.amplitude_mps))
    if p.kind in ("brake", "stop_and_go"):
        return Excitation("other", float(p.start_s))
    if p.kind == "steps" and p.times_s:
        return Excitation("other", float(p.times_s[0]))
    if p.kind == "paper":
        from scenarios.config.profiles import PAPER_BREAKPOINTS

        return Excitation("other", float(PAPER_BREAKPOINTS[1][0]))
    return Excitation("other", 0.0)


def analytic_gamma(sc: Scenario) -> tuple[Any, tuple[float, float]] | None:
    """``(omega -> Gamma(j omega), (peak, omega_peak))`` of the scenario's egos, sampled.

    Through `ControllerKind.gamma` with the scenario's parameters (its time gap, step
    length, vehicle, gains, V2V); the peak on `DEFAULT_OMEGA_RAD_S` below Nyquist.
    None for controllers without a single linear model (SUMO's switching laws, IDM,
    Krauss) and for a string whose egos have laws of their own (``[ego.per_ego]``).
    """
    from scenarios.config.resolve import uniform_law

    kind = controller_kind(sc.ego.controller)
    law = uniform_law(sc)
    if not (kind.has_gamma and kind.plant_driven) or law is None:
        return None
    h = law["time_gap_s"]
    dt = sc.simulation.step_length_s
    w = DEFAULT_OMEGA_RAD_S[DEFAULT_OMEGA_RAD_S < 0.999 * math.pi / dt]

    def gamma(omega_rad_s: np.ndarray) -> np.ndarray:
        return kind.gamma(sc, h, np.atleast_1d(omega_rad_s))

    pk, wpk = peak_of(np.abs(gamma(w)), w)
    return gamma, (pk, wpk)


def run_verdict(sc: Scenario, time_s: np.ndarray, speed_mps: np.ndarray,
                spacing_error_m: np.ndarray | None, order: Sequence[str]) -> dict[str, Any]:
    """metrics.json's ``string_stability`` of a run of ``sc`` (one criterion everywhere).

    `analysis.string_stability.string_verdict` with the lead's `excitation_of` and the
    analytic ``Gamma`` of `analytic_gamma`; the spread is that of the egos' sensor
    (``ego.sensor.kind``).
    """
    model = analytic_gamma(sc)
    gamma, peak = (model if model is not None else (None, None))
    return string_verdict(time_s, speed_mps, spacing_error_m, order, excitation_of(sc),
                          gamma=gamma, gamma_peak=peak, controller=sc.ego.controller,
                          sensor=sc.ego.sensor.kind)


def gamma_curve(sc: Scenario, time_gap_s: float, omega_rad_s: np.ndarray,
                sampled: bool = True, regime: str | None = None) -> np.ndarray:
    """``Gamma(jw)`` of the scenario's egos at ``time_gap_s`` (complex).

    ``sampled``: the form sampled at the step length (as the co-simulation runs), else
    continuous time (`ConfigError` for SUMO's CACC, a per-step law).  ``regime``: of a
    switching SUMO law, default its first (`ControllerKind.regimes`).
    """
    return modelled_kind(sc.ego.controller).gamma(sc, time_gap_s, omega_rad_s, sampled=sampled,
                                             regime=regime)


def peak_of(mag: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """The largest ``|Gamma|`` of ``mag`` and its frequency ``w`` (rad/s)."""
    i = int(np.argmax(mag))
    return float(mag[i]), float(w[i])
