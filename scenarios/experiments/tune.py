"""`hev-acc tune`: the PID tuned by hybrid chaotic PSO on ``H(s)`` at 20 m/s (Fig. 6).

Kept apart from `scenarios.experiments.paper` so that the command imports numpy,
matplotlib's Agg canvas and the tuner only (matplotlib in a second process,
`scenarios.outputs.worker`, while the swarm runs, where a CPU is idle; it then draws
the figure of `analysis.convergence_plot`):
python-control (about a second to import, mostly scipy.signal) is not needed to tune.
The tuned gains' cost is checked here by a second method, the exact state-space
propagation (`acc_ctrl.pso.exact_cost`); the paper experiment checks it against
python-control (`acc_ctrl.pso.reference_cost`), and so do the tests.
"""

from __future__ import annotations

import contextlib
import csv
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from acc_ctrl.pso import FitnessConfig, PsoConfig, batch_cost, exact_cost, tune_pid
from analysis.convergence_plot import PRELOAD as FIGURE_PRELOAD
from analysis.convergence_plot import draw_convergence
from scenarios.outputs.files import StagedOutput
from scenarios.outputs.jsonable import write_json
from scenarios.outputs.worker import OutputWorker, idle_cpu

__all__ = ["PAPER_GAINS", "draw_convergence", "run_tune", "tune_summary",
           "write_tune_outputs"]

#: The paper's PSO optimum (Sec. 4): Kp, Ki, Kd.
PAPER_GAINS: tuple[float, float, float] = (2.14, 0.08, 1.81)

#: How each check of the tuned cost is described in ``gains.json``.
CHECK_NOTES = {
    "exact_cost": "cost of the tuned gains by exact state-space propagation "
    "(expm of the closed loop's canonical form), a second method beside the modal batch cost",
    "reference_cost": "cost of the tuned gains from control.forced_response "
    "(python-control), the independent check of the batch cost",
}


def gains_dict(gains: Sequence[float]) -> dict[str, float]:
    """``{"kp", "ki", "kd"}`` as floats."""
    kp, ki, kd = (float(g) for g in gains)
    return {"kp": kp, "ki": ki, "kd": kd}


def tune_summary(
    seed: int, particles: int, iterations: int,
    check: Callable[[np.ndarray, FitnessConfig], float] = exact_cost,
) -> dict[str, Any]:
    """Run the hybrid chaotic PSO; what ``gains.json`` records, plus ``history``.

    ``check`` recomputes the tuned gains' cost by another method; its value is
    ``reference_cost`` with a ``reference_cost_note`` naming the method.
    """
    cfg = PsoConfig(n_particles=int(particles), n_iterations=int(iterations), seed=int(seed))
    fit = FitnessConfig()
    res = tune_pid(cfg, fit)
    paper_cost = float(batch_cost(np.asarray([PAPER_GAINS]), fit)[0])
    ref = float(check(res.gains, fit))
    settings = {
        "n_particles": cfg.n_particles,
        "n_iterations": cfg.n_iterations,
        "w_start": cfg.w_start,
        "w_end": cfg.w_end,
        "c1": cfg.c1,
        "c2": cfg.c2,
        "lower": list(cfg.lower),
        "upper": list(cfg.upper),
        "v_max_frac": cfg.v_max_frac,
        "n_chaos": cfg.n_chaos,
        "chaos_n": cfg.chaos_n,
        "fitness": {
            "plant": "H(s) of Eq. 18 at 20 m/s (first-order Pade)",
            "w1_iae": fit.w1,
            "w2_settling_s": fit.w2,
            "horizon_s": fit.horizon_s,
            "dt_s": fit.dt_s,
            "settling_band": fit.settling_band,
            "derivative_on": fit.derivative_on,
            "derivative_filter_s": fit.derivative_filter_s,
        },
    }
    return {
        **gains_dict([float(g) for g in res.gains]),
        "cost": float(res.cost),
        "paper_gains": gains_dict(PAPER_GAINS),
        "paper_gains_cost": paper_cost,
        "reference_cost": ref,
        "reference_cost_note": CHECK_NOTES.get(getattr(check, "__name__", ""),
                                               "cost of the tuned gains by another method"),
        "n_evaluations": int(res.n_evaluations),
        "elapsed_s": float(res.elapsed_s),
        "seed": int(seed),
        "settings": settings,
        "history": [float(c) for c in res.history],
    }


def write_tune_outputs(stage: StagedOutput, tune: dict[str, Any],
                       worker: OutputWorker | None = None) -> None:
    """gains.json, convergence.csv and convergence.png into the staging dir.

    With ``worker`` (an `OutputWorker` that has imported matplotlib while the swarm
    ran) the figure is drawn there, meanwhile the two other files are written here.
    """
    history = tune["history"]
    figure = {"path": str(stage.path / "convergence.png"), "history": history,
              "paper_gains_cost": tune["paper_gains_cost"],
              "n_particles": tune["settings"]["n_particles"],
              "kp": tune["kp"], "ki": tune["ki"], "kd": tune["kd"], "cost": tune["cost"]}
    if worker is not None:
        worker.submit("tune_figure", **figure)
    write_json(stage.path / "gains.json", {k: v for k, v in tune.items() if k != "history"})
    with open(stage.path / "convergence.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["iteration", "best_cost"])
        for i, c in enumerate(history):
            w.writerow([i, repr(c)])
    if worker is not None:
        worker.result()
    else:
        draw_convergence(**figure)


def run_tune(
    out_dir: str | os.PathLike[str], seed: int = 0, particles: int = 30, iterations: int = 100,
    *, overwrite: bool = False, figure_worker: OutputWorker | None = None,
) -> dict[str, Any]:
    """Tune ``[Kp, Ki, Kd]`` by hybrid chaotic PSO on ``H(s)`` at 20 m/s (Fig. 6).

    Parameters
    ----------
    out_dir : path-like
        Output directory; receives ``gains.json``, ``convergence.csv`` and
        ``convergence.png`` (all written to a staging directory first, then moved in).
    seed : int
        Seed of the swarm (the tune is deterministic for a seed).
    particles, iterations : int
        Swarm size and number of iterations (the paper: 30 particles; 100 iterations).
    overwrite : bool
        Replace a previous output of ``tune`` in ``out_dir``.
    figure_worker : OutputWorker, optional
        A worker for the figure already started by the caller, which also closes it
        (the command line starts it before it parses the flags); without it, one is
        started here where a CPU is idle, else the figure is drawn in the process.

    Returns
    -------
    dict
        The content of ``gains.json`` (kp, ki, kd, cost, paper_gains_cost,
        reference_cost and its note, elapsed_s in s of tune time, seed, settings).
    """
    with StagedOutput(Path(out_dir), "tune", overwrite=overwrite) as stage, \
            contextlib.ExitStack() as stack:
        # matplotlib (~0.4 s to import) is imported by a second process meanwhile, if a
        # CPU is idle (niced: it does not slow the swarm; the figure's job lifts it)
        worker = figure_worker
        if worker is None and idle_cpu():
            worker = stack.enter_context(OutputWorker(FIGURE_PRELOAD))
        tune = tune_summary(seed, particles, iterations)
        write_tune_outputs(stage, tune, worker)
        stage.commit()
    return {k: v for k, v in tune.items() if k != "history"}
