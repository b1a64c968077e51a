"""Values as plain JSON: numpy scalars unwrapped, NaN as null, infinities as strings."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np


def jsonable(x: Any) -> Any:
    """Plain JSON types: numpy scalars unwrapped, NaN -> null, inf -> "inf".

    >>> jsonable({"a": np.float64("nan"), "b": [np.int64(2), float("inf")]})
    {'a': None, 'b': [2, 'inf']}
    """
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        f = float(x)
        if np.isnan(f):
            return None
        if np.isinf(f):
            return "inf" if f > 0 else "-inf"
        return f
    return x


def from_json_number(v: Any) -> Any:
    """The inverse for numbers: ``"inf"`` / ``"-inf"`` back to floats, the rest as is."""
    if isinstance(v, str) and v in ("inf", "-inf"):
        return float(v)
    return v


def write_json(path: Path, data: Any) -> None:
    """``data`` as strict JSON (no NaN or infinity allowed), indented, with a final newline."""
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
