"""One error type for bad input, shared by every layer.

Every message has the form ``field: value: reason`` so that the CLI can print it
on one line (exit status 2) and a user can find the offending entry at once.
"""

from __future__ import annotations

import math
from typing import Any


class ConfigError(ValueError):
    """Bad input: a parameter, a scenario entry or a row of a road file.

    Parameters
    ----------
    field : str
        Dotted name of the field (``ego.time_gap_s``) or a row reference
        (``road.csv row 7``).
    value : Any
        The offending value, shown with ``repr``.
    reason : str
        Why it is rejected, short, lower case.
    """

    def __init__(self, field: str, value: Any, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field}: {value!r}: {reason}")


def one_line(exc: BaseException | str, limit: int = 300) -> str:
    """An error's text on one line, at most ``limit`` characters (its type if empty)."""
    text = " ".join(str(exc).split())
    if not text and isinstance(exc, BaseException):
        text = type(exc).__name__
    return text[:limit]


def check_finite(field: str, value: float) -> float:
    """Return ``float(value)`` or raise `ConfigError` if it is not a finite number."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ConfigError(field, value, "must be a number") from None
    if not math.isfinite(x):
        raise ConfigError(field, value, "must be finite")
    return x


def check_positive(field: str, value: float) -> float:
    """Finite and strictly greater than zero."""
    x = check_finite(field, value)
    if x <= 0.0:
        raise ConfigError(field, value, "must be > 0")
    return x


def check_nonnegative(field: str, value: float) -> float:
    """Finite and greater than or equal to zero."""
    x = check_finite(field, value)
    if x < 0.0:
        raise ConfigError(field, value, "must be >= 0")
    return x


def check_range(field: str, value: float, lo: float, hi: float) -> float:
    """Finite and within the closed interval ``[lo, hi]``."""
    x = check_finite(field, value)
    if not lo <= x <= hi:
        raise ConfigError(field, value, f"must be in [{lo}, {hi}]")
    return x


class NumericalError(FloatingPointError):
    """A non-finite input or state reached the plant.

    Parameters
    ----------
    signal : str
        Name of the offending signal (``u``, ``grade_rad``, ``speed_mps``...).
    vehicle : int
        Index of the first offending vehicle.
    value : float
        The offending value.
    """

    def __init__(self, signal: str, vehicle: int, value: float) -> None:
        self.signal = signal
        self.vehicle = vehicle
        self.value = value
        super().__init__(f"{signal}[{vehicle}]: {value!r}: must be finite")
