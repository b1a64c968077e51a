"""The components of a multisine lead profile and the bound of its peak.

Pure numpy on a profile's fields (``frequencies_hz``, ``amplitude_mps``): below
`scenarios.config.schema`, which checks a multisine's peak against its speed with
them, and `scenarios.config.profiles`, which samples it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

__all__ = ["MULTISINE_ROLLOFF_HZ", "multisine_components", "multisine_peak_mps"]


class ProfileConfig(Protocol):
    """The fields of a multisine profile (`scenarios.config.schema.ProfileConfig`) read
    here."""

    @property
    def frequencies_hz(self) -> Sequence[float]: ...

    @property
    def amplitude_mps(self) -> float: ...


#: Above this frequency a multisine component's amplitude falls as 1/f (Hz), so that
#: each component's acceleration amplitude stays at most 2 pi 0.1 Hz x amplitude_mps.
MULTISINE_ROLLOFF_HZ = 0.1


def multisine_components(cfg: ProfileConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frequencies (Hz), amplitudes (m/s) and phases (rad) of a multisine's components.

    Phases after Schroeder (1970), "Synthesis of low-peak-factor signals and binary
    sequences with low autocorrelation", IEEE Trans. Inf. Theory 16(1): for K
    components ``phi_k = -pi k (k - 1) / K``, which keeps the sum's peak well below the
    sum of the amplitudes.  Amplitudes: ``amplitude_mps`` up to `MULTISINE_ROLLOFF_HZ`,
    ``amplitude_mps * 0.1 Hz / f`` above.
    """
    f = np.asarray(cfg.frequencies_hz, dtype=float)
    k = np.arange(1, f.size + 1, dtype=float)
    amp = cfg.amplitude_mps * np.minimum(1.0, MULTISINE_ROLLOFF_HZ / f)
    phase = -np.pi * k * (k - 1.0) / max(f.size, 1)
    return f, amp, phase


def multisine_peak_mps(cfg: ProfileConfig) -> float:
    """Upper bound of the multisine's deviation from ``speed_mps``, m/s.

    The largest deviation on a grid of 20 points per period of the fastest component
    over four periods of the slowest (at most 4000 s), plus the most it can change
    in half a grid step (``sum_k a_k w_k`` times half the step).
    """
    f, amp, phase = multisine_components(cfg)
    if f.size == 0:
        return 0.0
    span = min(4.0 / float(f.min()), 4000.0)
    step = 0.05 / float(f.max())
    t = np.arange(0.0, span, step)
    dev = (np.sin(np.outer(t, 2.0 * np.pi * f) + phase) - np.sin(phase)) @ amp
    return float(np.max(np.abs(dev)) + 0.5 * step * np.sum(amp * 2.0 * np.pi * f))
