"""``hev-acc string-stability``: is the string stable at a time gap, by analysis and in SUMO?

For the chosen controller (``pid``, ``smc``, ``sumo-acc``, ``sumo-cacc``; default
``smc``) and time gap(s) this

1. evaluates ``|Gamma(jw)|`` of the linearised follower (`analysis.string_freq`) with
   the scenario's vehicle, gains and operating speed (the lead's profile speed), in
   the continuous form and in the sampled form of the co-simulation, and finds the
   minimum string-stable time gap of both;
2. unless ``--no-sumo``, runs the platoon scenario (default ``platoon_sine``) in SUMO
   once per time gap into ``DIR/runs/h_<gap>``, fits a sinusoid at the lead's
   excitation frequency to every vehicle's speed over the settled part of the record,
   and reports the amplitude ratio of every consecutive pair (and their median) next
   to the analytic ``|Gamma(j w0)|``, with the time-domain verdict of ``metrics.json``;
3. writes ``DIR/string_stability.json``, ``DIR/gamma.png`` (``|Gamma(jw)|`` per time
   gap, the line at 1) and ``DIR/string_speeds.png`` (speeds down the string of the
   first SUMO run).

SUMO's ACC and CACC switch between linear regimes with the sign (and size) of the
spacing error; their analytic part is given per regime (see `analysis.string_freq`)
and the SUMO runs decide.
"""

from __future__ import annotations

import json
import math
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from acc_ctrl.errors import ConfigError
from analysis.string_freq import (
    DEFAULT_OMEGA_RAD_S,
    PEAK_TOL,
    gamma_frequency_response,
    gamma_peak,
    min_stable_time_gap,
    min_stable_time_gap_sumo,
)
from analysis.string_stability import empirical_gain_at_frequency
from scenarios.config.controllers import (
    controller_params,
    loop_kwargs,
)
from scenarios.config.schema import Scenario
from scenarios.experiments.string_model import (
    SETTLE_MIN_S,
    SETTLE_PERIODS,
    excitation_hz,
    gamma_curve,
    modelled_kind,
    peak_of,
)
from scenarios.outputs.files import StagedOutput
from scenarios.outputs.jsonable import jsonable

if TYPE_CHECKING:
    import pandas as pd

#: Time gaps the study accepts, s (those of ``ego.time_gap_s``).
TIME_GAP_RANGE_S = (1e-3, 10.0)


def analytic_report(sc: Scenario, time_gaps_s: list[float]) -> dict[str, Any]:
    """Peak ``|Gamma|``, verdict, ``|Gamma(j w0)|`` per time gap, and the minimum gap."""
    ctrl = sc.ego.controller
    kind = modelled_kind(ctrl)
    dt = sc.simulation.step_length_s
    f0 = excitation_hz(sc)
    out: dict[str, Any] = {"controller": ctrl, "sample_time_s": dt, "excitation_hz": f0,
                           "peak_tol": PEAK_TOL, "time_gaps": {}}
    if kind.plant_driven:
        params = controller_params(sc)
        kw = loop_kwargs(sc)
        out["operating_speed_mps"] = kw["v0_mps"]
        out["gap_gain_per_s"] = kw["gap_gain_per_s"]
        out["min_stable_time_gap_s"] = {
            "continuous": min_stable_time_gap(params, **kw),
            "sampled": min_stable_time_gap(params, sample_time_s=dt, **kw),
        }
        for h in time_gaps_s:
            row: dict[str, Any] = {}
            for form, st in (("continuous", None), ("sampled", dt)):
                pk, wpk = gamma_peak(params, time_gap_s=h, sample_time_s=st, **kw)
                row[form] = {"peak": pk, "omega_peak_rad_s": wpk, "stable": pk <= 1.0 + PEAK_TOL}
                if f0 is not None:
                    g0 = gamma_frequency_response(params, 2 * math.pi * f0, time_gap_s=h,
                                                  sample_time_s=st, **kw)
                    row[form]["gain_at_excitation"] = float(np.abs(g0[0]))
            row["stable"] = row["sampled"]["stable"]
            out["time_gaps"][_key(h)] = row
        return out
    # SUMO's switching models: one linear Gamma per regime the string visits.
    regimes = kind.regimes
    w = DEFAULT_OMEGA_RAD_S[DEFAULT_OMEGA_RAD_S < 0.999 * math.pi / dt]
    model = typing.cast(Literal["sumo-acc", "sumo-cacc"], kind.name)
    out["regimes"] = {r: min_stable_time_gap_sumo(model, r, sample_time_s=dt) for r in regimes}
    h_min = max(out["regimes"].values())
    out["min_stable_time_gap_s"] = {"sampled": h_min, "note": (
        "largest over the regimes the switching law visits; a switching law can be "
        "unstable (or stable) where every regime is not, so SUMO runs decide")}
    for h in time_gaps_s:
        row = {}
        for r in regimes:
            mag = np.abs(gamma_curve(sc, h, w, regime=r))
            pk, wpk = peak_of(mag, w)
            entry = {"peak": pk, "omega_peak_rad_s": wpk, "stable": pk <= 1.0 + PEAK_TOL}
            if f0 is not None:
                entry["gain_at_excitation"] = float(np.abs(gamma_curve(
                    sc, h, np.array([2 * math.pi * f0]), regime=r)[0]))
            row[r] = entry
        row["stable"] = all(row[r]["stable"] for r in regimes)
        out["time_gaps"][_key(h)] = row
    return out


def _key(h: float) -> str:
    return f"{h:.3f}"


def _dirname(h: float) -> str:
    return f"h_{h:.3f}".rstrip("0").rstrip(".")


# ----------------------------------------------------------------------------- SUMO
def settled_start_s(sc: Scenario) -> float:
    """Start of the part of a sine run used for the amplitude fit, in s."""
    p = sc.lead.profile
    f0 = excitation_hz(sc)
    settle = SETTLE_MIN_S if f0 is None else max(SETTLE_MIN_S, SETTLE_PERIODS / f0)
    return float(p.start_s + settle)


def empirical_gains(df: pd.DataFrame, order: list[str], freq_hz: float,
                    t_settled_s: float) -> dict[str, Any]:
    """Amplitude ratio at ``freq_hz`` of every consecutive pair, and their median.

    Parameters
    ----------
    df : pandas.DataFrame
        Tidy run data (``time_s`` s, ``vehicle``, ``speed_mps`` m/s).
    order : list of str
        Lead first, then the egos.
    freq_hz : float
        Excitation frequency in Hz.
    t_settled_s : float
        Start of the fitted window in s.
    """
    speed = df[df["vehicle"].isin(order)].pivot_table(
        index="time_s", columns="vehicle", values="speed_mps", aggfunc="first")[order].sort_index()
    t = speed.index.to_numpy(dtype=float)
    pairs = []
    for a, b in zip(order[:-1], order[1:], strict=True):
        g, ph = empirical_gain_at_frequency(  # type: ignore[misc]  # (gain, phase) here
            t, speed[a].to_numpy(float), speed[b].to_numpy(float), freq_hz,
            t_settled_s=t_settled_s, return_phase=True)
        pairs.append({"predecessor": a, "follower": b, "gain": float(g), "phase_rad": float(ph)})
    gains = np.array([p["gain"] for p in pairs])
    return {"median_gain": float(np.median(gains)), "max_gain": float(np.max(gains)),
            "min_gain": float(np.min(gains)), "pairs": pairs, "t_settled_s": t_settled_s}


def run_sumo(sc: Scenario, h: float, out_dir: Path) -> dict[str, Any]:
    """Run ``sc`` at time gap ``h`` (s) into ``out_dir``; return the SUMO part of the report."""
    from scenarios.config.schema import apply_overrides
    from scenarios.outputs.writer import run_to_dir

    sc_h = apply_overrides(sc, {"ego.time_gap_s": float(h), "output.recording": False})
    metrics = run_to_dir(sc_h, out_dir, progress=False, recording=False)
    res: dict[str, Any] = {
        "dir": str(out_dir), "complete": bool(metrics.get("complete")),
        "error": metrics.get("error"),
        "collisions": len(metrics.get("collision_events", [])),
        "max_speed_mismatch_mps": metrics.get("max_speed_mismatch_mps"),
    }
    ss = metrics.get("string_stability")
    if isinstance(ss, dict) and "verdict" in ss:
        # the run's own verdict (metrics.json): the one criterion of `string_model.run_verdict`
        res["verdict"] = {k: ss.get(k) for k in (
            "verdict", "string_stable", "method", "gain_max", "spread", "window_s",
            "agrees_with_analysis", "analytic", "l2_gain_max", "sensor")}
    f0 = excitation_hz(sc_h)
    if f0 is not None and sc_h.ego.count >= 1:
        import pandas as pd

        df = pd.read_parquet(out_dir / "timeseries.parquet")
        order = ["lead"] + [f"ego{i}" for i in range(sc_h.ego.count)]
        try:
            res["empirical"] = empirical_gains(df, order, f0, settled_start_s(sc_h))
        except ConfigError as exc:
            res["empirical"] = {"error": str(exc)}
    return res


# ----------------------------------------------------------------------------- plots
def plot_gammas(sc: Scenario, time_gaps_s: list[float], out_png: Path) -> None:
    """``|Gamma(jw)|`` (sampled form) per time gap, the line at 1, the excitation marked."""
    from analysis.plots import plot_gamma

    dt = sc.simulation.step_length_s
    w = DEFAULT_OMEGA_RAD_S[DEFAULT_OMEGA_RAD_S < 0.999 * math.pi / dt][::8]
    ctrl = sc.ego.controller
    regimes: Sequence[str | None] = modelled_kind(ctrl).regimes or (None,)
    curves = [(h, r, np.abs(gamma_curve(sc, h, w, regime=r))) for h in time_gaps_s for r in regimes]
    fig = plot_gamma(w, curves[0][2], out_png)
    ax = fig.axes[0]
    ax.lines[0].set_label(_label(ctrl, *curves[0][:2]))
    for h, r, mag in curves[1:]:
        ax.loglog(w, mag, label=_label(ctrl, h, r))
    f0 = excitation_hz(sc)
    if f0 is not None:
        ax.axvline(2 * math.pi * f0, color="0.5", linestyle=":", linewidth=1.0, label="excitation")
    ax.set_ylim(0.05, max(2.0, 1.1 * max(float(np.max(c[2])) for c in curves)))
    ax.set_title(f"{ctrl}: |Γ(jω)| = |V_i / V_(i-1)|, sampled at {dt:g} s")
    ax.legend(loc="lower left", fontsize="small")
    fig.savefig(out_png, format="png", dpi=100)


def _label(ctrl: str, h: float, regime: str | None) -> str:
    """Legend entry of one curve: ``smc, h = 1.5 s`` or ``sumo-acc, h = 1 s (gap_closing)``."""
    return f"{ctrl}, h = {h:g} s" + (f" ({regime})" if regime else "")


# ----------------------------------------------------------------------------- main
def check_time_gaps(time_gaps_s: Sequence[float] | None, sc: Scenario) -> list[float]:
    """The time gaps to study (s): as given, or the scenario's ``ego.time_gap_s``."""
    gaps = [float(sc.ego.time_gap_s)] if not time_gaps_s else list(time_gaps_s)
    lo, hi = TIME_GAP_RANGE_S
    for h in gaps:
        if isinstance(h, bool) or not isinstance(h, (int, float)) or not (
                math.isfinite(h) and lo <= h <= hi):
            raise ConfigError("time_gaps_s", h, f"must be in [{lo:g}, {hi:g}] s")
    return [float(h) for h in gaps]


def check_study(sc: Scenario, time_gaps_s: Sequence[float] | None = None, *,
                sumo: bool = True) -> list[float]:
    """Check that ``sc`` can be studied; return the time gaps (`check_time_gaps`).

    Raises `ConfigError` for a controller without a string-stability model, a time gap
    out of range, or (with ``sumo``) fewer than two egos.
    """
    modelled_kind(sc.ego.controller)
    gaps = check_time_gaps(time_gaps_s, sc)
    if sumo and sc.ego.count < 2:
        raise ConfigError("ego.count", sc.ego.count, "needs at least 2 egos for a string")
    return gaps


def format_report(report: dict[str, Any]) -> str:
    """A short text table of the analytic and SUMO results."""
    a = report["analysis"]
    ctrl = a["controller"]
    hmin = a["min_stable_time_gap_s"]
    lines = [f"string stability of {report['scenario']} / {ctrl}"]
    if "continuous" in hmin:
        lines.append(f"minimum string-stable time gap: {hmin['continuous']:.3f} s (continuous), "
                     f"{hmin['sampled']:.3f} s (sampled at {a['sample_time_s']:g} s)")
    else:
        per = ", ".join(f"{r} {v:.3f} s" for r, v in a["regimes"].items())
        lines.append(f"minimum string-stable time gap per linear regime: {per}")
    f0 = a.get("excitation_hz")
    head = f"{'h s':>7} {'peak|G|':>9} {'analysis':>9}"
    if f0 is not None:
        head += f" {'|G(jw0)|':>9} {'SUMO med':>9} {'SUMO max':>9}"
    if report.get("sumo"):
        head += f" {'gain':>7} {'spread':>7}  run verdict"
    lines.append(f"excitation {f0} Hz" if f0 is not None else "no sine excitation")
    lines.append(head)
    for key, row in a["time_gaps"].items():
        if "sampled" in row:
            pk = row["sampled"]["peak"]
            g0 = row["sampled"].get("gain_at_excitation")
        else:
            pk = max(v["peak"] for k, v in row.items() if isinstance(v, dict))
            g0s = [v.get("gain_at_excitation") for v in row.values() if isinstance(v, dict)]
            known = [g for g in g0s if g is not None]
            g0 = min(known) if known and len(known) == len(g0s) else None
        line = f"{float(key):>7.3f} {pk:>9.4f} {'stable' if row['stable'] else 'UNSTABLE':>9}"
        s = report.get("sumo", {}).get(key)
        if f0 is not None:
            line += f" {g0:>9.4f}" if g0 is not None else f" {'-':>9}"
            emp = (s or {}).get("empirical", {})
            if "median_gain" in emp:
                line += f" {emp['median_gain']:>9.4f} {emp['max_gain']:>9.4f}"
            else:
                line += f" {'-':>9} {'-':>9}"
        if report.get("sumo"):
            rv = (s or {}).get("verdict") or {}
            for k in ("gain_max", "spread"):
                v = rv.get(k)
                line += f" {v:>7.4f}" if isinstance(v, (int, float)) else f" {'-':>7}"
            word = rv.get("verdict", "-")
            if rv.get("agrees_with_analysis") is False:
                word += " (disagrees with the analysis)"
            line += f"  {word}"
        lines.append(line)
    if "regimes" in a:
        lines.append("(SUMO model: peak and |G(jw0)| over its linear regimes; SUMO runs decide)")
    if report.get("sumo"):
        lines.append("(run verdict: metrics.json's string_stability; a sine lead shows "
                     "amplification at f0 or not, string stability is the analysis's verdict "
                     "or a multisine run's)")
    return "\n".join(lines)


def _study_into(
    out: Path, sc: Scenario, gaps: list[float], sumo: bool
) -> dict[str, Any]:
    """The study's files written into ``out`` (a staging directory); the report."""
    report: dict[str, Any] = {
        "scenario": sc.name, "analysis": analytic_report(sc, gaps), "sumo": {},
    }
    plot_gammas(sc, gaps, out / "gamma.png")
    if sumo:
        for i, h in enumerate(gaps):
            rel = Path("runs") / _dirname(h)
            run_dir = out / rel
            res = run_sumo(sc, h, run_dir)
            res["dir"] = rel.as_posix()
            report["sumo"][_key(h)] = res
            if i == 0 and (run_dir / "timeseries.parquet").is_file():
                import pandas as pd

                from analysis.plots import plot_string

                df = pd.read_parquet(run_dir / "timeseries.parquet")
                plot_string(df, ["lead"] + [f"ego{k}" for k in range(sc.ego.count)],
                            out / "string_speeds.png")
    report["complete"] = all(r["complete"] for r in report["sumo"].values())
    (out / "string_stability.json").write_text(json.dumps(jsonable(report), indent=2))
    return report


def string_stability_study(
    sc: Scenario, out: str | Path | None, *, time_gaps_s: Sequence[float] | None = None,
    sumo: bool = True, overwrite: bool = False, protect: Sequence[str | Path] = (),
) -> dict[str, Any]:
    """Is the string of ``sc`` stable at each time gap, by analysis and in SUMO?

    See the module docstring for what is computed and written.

    Parameters
    ----------
    sc : Scenario
        A platoon scenario whose controller has a string-stability model (pid, smc,
        sumo-acc, sumo-cacc) and, with ``sumo``, at least two egos.
    out : path or None
        Output directory (staged: it appears complete or not at all); None: nothing
        is kept (the SUMO runs go to a temporary directory).
    time_gaps_s : sequence of float, optional
        Time gaps to study, s (default: the scenario's ``ego.time_gap_s``).
    sumo : bool
        Also run the scenario in SUMO at each time gap (``DIR/runs/h_<gap>``).
    overwrite : bool
        Replace an earlier output of this study in ``out``.
    protect : sequence of path
        Input files ``out`` must not be or hold (the scenario file).

    Returns
    -------
    dict
        The report of ``string_stability.json``; ``report["complete"]`` is False if a
        SUMO run ended early.  `format_report` makes it a text table.
    """
    gaps = check_study(sc, time_gaps_s, sumo=sumo)
    if out is None:
        import tempfile

        with tempfile.TemporaryDirectory(prefix="hev-acc-") as tmp:
            return _study_into(Path(tmp), sc, gaps, sumo=sumo)
    with StagedOutput(Path(out), "string-stability", overwrite=overwrite,
                      protect=[Path(p) for p in protect]) as stage:
        report = _study_into(stage.path, sc, gaps, sumo=sumo)
        stage.commit()
    return report
