"""Process-wide settings of a command: how much it says (``-q`` / ``-v``).

The command line sets the level once (`set_verbosity`); the rest of the tool reads it
with `verbosity` or the helpers below, never from the command line itself.  The level
is also kept in the environment variable ``HEV_ACC_VERBOSITY``, so that the child
processes of a command (a sweep's runs, Dask workers) say as much as their parent.

=====  ==========  ==========================================================
level  flag        meaning
=====  ==========  ==========================================================
-1     ``-q``      errors only: no progress bar, no summary lines
0      (none)      progress bars and summaries; SUMO's own warnings hidden
1      ``-v``      also SUMO's own warnings (``sumo --no-warnings false``)
2      ``-vv``     also SUMO's step log and the tool's debug lines
=====  ==========  ==========================================================
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

#: Environment variable holding the level (an integer) for child processes.
ENV_VAR = "HEV_ACC_VERBOSITY"
QUIET, NORMAL, VERBOSE, DEBUG = -1, 0, 1, 2

#: The level set by `set_verbosity` in this process (None: not set, read `ENV_VAR`).
VERBOSITY: int | None = None

__all__ = ["DEBUG", "ENV_VAR", "NORMAL", "QUIET", "VERBOSE", "VERBOSITY", "quiet",
           "set_verbosity", "show_progress", "sumo_warnings", "verbosity", "verbosity_set"]


def set_verbosity(level: int) -> None:
    """Set the level for this process and the processes it starts (clipped to -1..2)."""
    global VERBOSITY
    VERBOSITY = max(QUIET, min(DEBUG, int(level)))
    os.environ[ENV_VAR] = str(VERBOSITY)


def verbosity() -> int:
    """The level: as set in this process, else from ``HEV_ACC_VERBOSITY``, else 0."""
    if VERBOSITY is not None:
        return VERBOSITY
    try:
        return max(QUIET, min(DEBUG, int(os.environ.get(ENV_VAR, "0"))))
    except ValueError:
        return NORMAL


def quiet() -> bool:
    """``-q``: print errors only."""
    return verbosity() <= QUIET


def show_progress() -> bool:
    """Whether progress bars are shown (not with ``-q``)."""
    return verbosity() > QUIET


def sumo_warnings() -> bool:
    """Whether SUMO prints its own warnings (``-v``): ``--no-warnings false``."""
    return verbosity() >= VERBOSE


@contextlib.contextmanager
def verbosity_set(level: int) -> Iterator[None]:
    """`set_verbosity` for a block; the previous level (and environment) after it."""
    global VERBOSITY
    old, old_env = VERBOSITY, os.environ.get(ENV_VAR)
    set_verbosity(level)
    try:
        yield
    finally:
        VERBOSITY = old
        if old_env is None:
            os.environ.pop(ENV_VAR, None)
        else:
            os.environ[ENV_VAR] = old_env
