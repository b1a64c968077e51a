"""The controller kinds an ego can have: one registry instead of string comparisons.

Each kind says who drives the ego (our HEV plant under a speed controller, or one of
SUMO's car-following models), the parameters it takes from a scenario, and its string
transfer function ``Gamma(jw) = V_i / V_(i-1)`` where one exists:

==========  =============  =======================  ===================================
kind        driven by      parameters               Gamma
==========  =============  =======================  ===================================
pid         HEV plant      ``[ego.pid]``            `analysis.string_freq`, linearised
smc         HEV plant      ``[ego.smc]``            `analysis.string_freq`, linearised
sumo-acc    SUMO ``ACC``   SUMO's defaults          per linear regime (switching law)
sumo-cacc   SUMO ``CACC``  SUMO's defaults          per linear regime, discrete only
idm         SUMO ``IDM``   SUMO's defaults          none
krauss      SUMO ``Krauss`` SUMO's defaults         none
==========  =============  =======================  ===================================

Nothing here imports SUMO; the frequency-domain functions are imported when used.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from acc_ctrl.errors import ConfigError

if TYPE_CHECKING:
    from acc_ctrl.pid import PidParams
    from acc_ctrl.smc import SmcParams
    from scenarios.config.schema import Scenario

__all__ = ["CONTROLLERS", "ControllerKind", "controller_kind", "controller_params",
           "loop_kwargs"]

#: vType attributes of egos under a SUMO model (a passenger car; SUMO's own defaults).
SUMO_EGO_ACCEL_MPS2 = 2.6
SUMO_EGO_DECEL_MPS2 = 4.5
SUMO_EGO_EMERGENCY_DECEL_MPS2 = 9.0


@dataclass(frozen=True)
class ControllerKind:
    """One controller kind.

    Attributes
    ----------
    name : str
        As written in ``ego.controller``.
    description : str
        One line for help texts.
    plant_driven : bool
        True: our HEV plant integrates the ego's speed under a speed controller, and
        SUMO's safety model is off for it (speed mode 0).  False: a SUMO car-following
        model drives it and the co-simulation only reads it.
    sumo_model : str or None
        SUMO's ``carFollowModel`` for a SUMO-driven kind.
    vtype : mapping
        Extra vType attributes of a SUMO-driven ego (SUMO's defaults made explicit).
    regimes : tuple of str
        Linear regimes of a switching SUMO law that a string below the speed limit
        visits (each has its own ``Gamma``); empty for the HEV controllers.
    continuous_gamma : bool
        Whether a continuous-time ``Gamma`` exists (SUMO's CACC is a per-step law).
    """

    name: str
    description: str
    plant_driven: bool
    sumo_model: str | None = None
    vtype: Mapping[str, str] = field(default_factory=dict)
    regimes: tuple[str, ...] = ()
    continuous_gamma: bool = True
    has_gamma: bool = False

    def gamma(self, sc: Scenario, time_gap_s: float, omega_rad_s: np.ndarray, *,
              sampled: bool = True, regime: str | None = None) -> np.ndarray:
        """``Gamma(jw)`` (complex) of the scenario's egos at ``time_gap_s`` (s).

        ``sampled``: the form sampled at ``simulation.step_length_s`` as the
        co-simulation runs (otherwise continuous time).  ``regime``: for a switching
        SUMO law, which linear regime (default: its first in `regimes`).
        """
        from analysis import string_freq

        dt = sc.simulation.step_length_s if sampled else None
        if not self.has_gamma:
            raise ConfigError("ego.controller", self.name, "has no string-stability model "
                              "(" + ", ".join(k for k, c in CONTROLLERS.items() if c.has_gamma)
                              + ")")
        if self.plant_driven:
            return string_freq.gamma_frequency_response(
                controller_params(sc), omega_rad_s, time_gap_s=time_gap_s, sample_time_s=dt,
                **loop_kwargs(sc))
        if dt is None and not self.continuous_gamma:
            raise ConfigError("sampled", False,
                              f"{self.name} is a per-step law: it has no continuous form")
        use = regime or self.regimes[0]
        if use not in self.regimes:
            raise ConfigError("regime", use, "must be one of " + ", ".join(self.regimes))
        if self.continuous_gamma:  # SUMO's ACC: continuous or sampled
            return string_freq.sumo_acc_gamma(omega_rad_s, time_gap_s=time_gap_s, regime=use,
                                              sample_time_s=dt)
        assert dt is not None  # a per-step law (CACC): sampled only, checked above
        return string_freq.sumo_cacc_gamma(omega_rad_s, time_gap_s=time_gap_s, regime=use,
                                           sample_time_s=dt)


_SUMO_VTYPE = {"accel": f"{SUMO_EGO_ACCEL_MPS2}", "decel": f"{SUMO_EGO_DECEL_MPS2}",
               "emergencyDecel": f"{SUMO_EGO_EMERGENCY_DECEL_MPS2}"}

#: Every controller kind, by name (the order of help texts).
CONTROLLERS: dict[str, ControllerKind] = {
    c.name: c for c in (
        ControllerKind("pid", "PID speed controller on the HEV plant (paper gains)",
                       plant_driven=True, has_gamma=True),
        ControllerKind("smc", "sliding mode controller on the HEV plant (Eq. 36-47)",
                       plant_driven=True, has_gamma=True),
        ControllerKind("sumo-acc", "SUMO's ACC car-following model (Milanes & Shladover)",
                       plant_driven=False, sumo_model="ACC", vtype=_SUMO_VTYPE,
                       regimes=("gap_closing", "collision_avoidance"), has_gamma=True),
        ControllerKind("sumo-cacc", "SUMO's CACC car-following model",
                       plant_driven=False, sumo_model="CACC", vtype=_SUMO_VTYPE,
                       regimes=("gap_control", "gap_closing", "collision_avoidance"),
                       continuous_gamma=False, has_gamma=True),
        ControllerKind("idm", "SUMO's IDM (human-driver baseline)", plant_driven=False,
                       sumo_model="IDM", vtype=_SUMO_VTYPE),
        ControllerKind("krauss", "SUMO's Krauss model (its default driver)", plant_driven=False,
                       sumo_model="Krauss", vtype=_SUMO_VTYPE),
    )
}


def _check_the_schema() -> None:
    from typing import get_args

    from scenarios.config.schema import Controller

    assert set(get_args(Controller)) == set(CONTROLLERS), "ego.controller's Literal: the registry"


_check_the_schema()


def controller_kind(name: str) -> ControllerKind:
    """The registry entry of ``name``; `ConfigError` for an unknown kind."""
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ConfigError("ego.controller", name,
                          "must be one of " + ", ".join(CONTROLLERS)) from None


def controller_params(sc: Scenario) -> PidParams | SmcParams:
    """The scenario's PID or SMC gains as `acc_ctrl` parameters (no output limits)."""
    from acc_ctrl.pid import PidParams
    from acc_ctrl.smc import SmcParams

    e = sc.ego
    if e.controller == "pid":
        g = e.pid
        return PidParams(kp=g.kp, ki=g.ki, kd=g.kd, derivative_filter_s=g.derivative_filter_s,
                         derivative_on=g.derivative_on)
    if e.controller == "smc":
        s = e.smc
        return SmcParams(k1_per_s=s.k1_per_s, k2_per_s=s.k2_per_s, eta_n_per_s=s.eta_n_per_s,
                         boundary_layer_n=s.boundary_layer_n,
                         grade_filter_s=s.grade_filter_s)
    raise ConfigError("ego.controller", e.controller, "has no HEV plant model (pid or smc only)")


def loop_kwargs(sc: Scenario) -> dict[str, Any]:
    """Keyword arguments of `analysis.string_freq` for a scenario's egos (no time gap):
    vehicle, operating speed, ACC gains, V2V and the sensor (`sensors.radar_params`).
    With ``[ego.per_ego]`` every ego must have the same law (`resolve.uniform_law`; the
    lag and delay of the first ego); `ConfigError` otherwise."""
    import dataclasses

    from scenarios.config.resolve import uniform_law
    from scenarios.config.schema import vehicle_params
    from scenarios.config.sensors import radar_params

    e = sc.ego
    law = uniform_law(sc)
    if law is None:
        raise ConfigError("ego.per_ego", "...", "the egos' laws differ: no single Gamma "
                          "(take one ego's values)")
    vehicle = vehicle_params(sc)
    own = {name: values[0] for name, values in e.per_ego.given().items()
           if name in ("actuator_lag_s", "actuator_delay_s")}
    if own:
        vehicle = dataclasses.replace(vehicle, **own)
    return {
        "sensor": radar_params(sc),
        "vehicle": vehicle,
        "v0_mps": float(sc.lead.profile.speed_mps),
        "gap_gain_per_s": law["gap_gain_per_s"],
        "speed_gain": law["speed_gain"],
        "v2v_accel_gain_s": float(e.feedforward_gain_s) if e.cooperative else 0.0,
        "v2v_latency_s": float(sc.v2v.latency_s) if e.cooperative else 0.0,
        "v2v_accel": bool(e.cooperative),
    }
