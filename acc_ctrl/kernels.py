"""The compiled steps of acc_ctrl (`acc_ctrl._kernels`, built from ``acc_ctrl/_kernels.c``).

Each is the same sequence of double operations as the numpy code it stands in for
(`HevPlant.step`'s sub-step, `PidController.step`, the co-simulation's ACC law), so a
run gives the same numbers to the last bit with or without them; they only take the
numpy calls' fixed cost (about a microsecond each) out of a step.  The extension is
optional: where it was not built (no C compiler at install time) or
``HEV_ACC_KERNELS=0``, the numpy code runs.  ``tests/acc_ctrl/test_kernels.py``
compares the two to the last bit.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

#: Environment variable: ``0`` runs the numpy code even where the compiled steps are built.
KERNELS_ENV_VAR = "HEV_ACC_KERNELS"
#: The kernels' version this code calls (``KERNELS_VERSION`` in ``_kernels.c``): a build
#: left from an older source (an editable install not rebuilt) is not used.
KERNELS_VERSION = 1


def kernels_module() -> Any:
    """`acc_ctrl._kernels`, or None where it is not built, is older than this code
    (`KERNELS_VERSION`) or ``HEV_ACC_KERNELS=0``."""
    if os.environ.get(KERNELS_ENV_VAR, "1") == "0":
        return None
    try:
        from acc_ctrl import _kernels
    except ImportError:
        return None
    return _kernels if getattr(_kernels, "VERSION", None) == KERNELS_VERSION else None


def kernel_vector(x: Any) -> np.ndarray:
    """``x`` (one value, or one per vehicle) as the flat C-contiguous float vector the
    kernels read."""
    return np.ascontiguousarray(np.asarray(x, float).reshape(-1))


def is_kernel_vector(x: Any, shape: tuple[int, ...]) -> bool:
    """Whether ``x`` is a C-contiguous float64 ndarray of ``shape``, which a kernel reads
    as it is."""
    return (isinstance(x, np.ndarray) and x.shape == shape and x.dtype == np.float64
            and x.flags.c_contiguous)
