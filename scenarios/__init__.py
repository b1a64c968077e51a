"""hev-acc scenarios: scenario files, the SUMO co-simulation, experiments, outputs.

The Python API (`scenarios.api`), imported lazily so the command line starts fast::

    from scenarios import run, load, Result, string_stability, sweep
"""

from __future__ import annotations

from typing import Any

__all__ = ["Result", "load", "run", "string_stability", "sweep"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from scenarios import api

        return getattr(api, name)
    raise AttributeError(f"module 'scenarios' has no attribute {name!r}")
