"""``convergence.png`` of ``hev-acc tune`` (the paper's Fig. 6): the swarm's best cost.

A layer below the commands: `scenarios.experiments.tune` (in the process) and the output
worker (`scenarios.outputs.worker`, its ``tune_figure`` job) both draw it from here, so
that neither imports the other.  matplotlib (and numpy) are imported when the figure
is drawn, not with this module: the command line reads `PRELOAD` and starts the worker
that will draw it before it has imported numpy.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["PRELOAD", "draw_convergence"]

#: What a process that will draw the figure can import beforehand (the output worker,
#: `scenarios.outputs.worker`, while the swarm runs).
PRELOAD: tuple[str, ...] = ("matplotlib.figure", "matplotlib.backends.backend_agg")


def draw_convergence(*, path: str, history: Sequence[float], paper_gains_cost: float,
                     n_particles: int, kp: float, ki: float, kd: float, cost: float) -> None:
    """``convergence.png`` (Fig. 6): the best cost per iteration, the paper's gains' cost.

    Parameters
    ----------
    path : str
        The PNG to write.
    history : sequence of float
        Best cost J after each iteration (1, dimensionless: w1 IAE + w2 t_s).
    paper_gains_cost : float
        J of the paper's gains (the dashed line).
    n_particles : int
        Swarm size (in the title).
    kp, ki, kd, cost : float
        The tuned gains and their J (in the title).
    """
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    # Fixed margins (a constrained layout draws the figure twice) and fast PNG
    # compression: the command's whole budget is about a second.
    fig = Figure(figsize=(7.0, 4.0), dpi=100)
    fig.subplots_adjust(left=0.11, right=0.98, bottom=0.12, top=0.91)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(np.arange(len(history)), history, "b.-", lw=1.2, ms=3,
            label="best cost (hybrid chaotic PSO)")
    ax.axhline(paper_gains_cost, color="r", ls="--", lw=1.0,
               label=f"paper's gains: J = {paper_gains_cost:.3f}")
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("best cost J = w1 IAE + w2 t_s")
    ax.set_title(
        f"PSO convergence ({n_particles} particles): "
        f"Kp={kp:.3f} Ki={ki:.4f} Kd={kd:.3f}, J={cost:.3f}"
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right")
    fig.savefig(path, format="png", pil_kwargs={"compress_level": 1})
