"""Wall-clock time of a run's stages (``metrics.json``'s ``timings_s``).

One `StageClock` follows a run from its set-up to its last file; each stage adds its
wall time (s) under its name, so a stage met twice counts its total.  Timings are
measurements, not results: they are left out of determinism checks.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

__all__ = ["StageClock"]


class StageClock:
    """Seconds per named stage, in the order the stages were first met."""

    def __init__(self, seconds: dict[str, float] | None = None) -> None:
        #: stage name -> s; a given dict is filled in place (a run's ``timings_s``)
        self.seconds: dict[str, float] = {} if seconds is None else seconds

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the block as stage ``name`` (also when it raises)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - t0)

    def add(self, name: str, seconds: float) -> None:
        """Add ``seconds`` to stage ``name``."""
        self.seconds[name] = self.seconds.get(name, 0.0) + float(seconds)
