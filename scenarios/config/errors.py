"""Several bad-input errors at once: `ConfigErrors`, and the collector that builds it.

Every layer raises `acc_ctrl.errors.ConfigError` (``field: value: reason``).  The
scenario reader checks a whole file before it gives up, so it raises `ConfigErrors`, a
`ConfigError` holding the list (its own ``field``, ``value`` and ``reason`` are those of
the first error, and ``str()`` is one line per error).  `error_list` gives the list for
either kind, which is what the command line prints, one line each.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from acc_ctrl.errors import ConfigError

__all__ = ["Collector", "ConfigErrors", "did_you_mean", "error_list"]


class ConfigErrors(ConfigError):
    """Several `ConfigError` at once (at least one), in the order they were found."""

    def __init__(self, errors: Sequence[ConfigError]) -> None:
        flat = [e for err in errors for e in error_list(err)]
        if not flat:
            raise ValueError("ConfigErrors needs at least one error")
        first = flat[0]
        super().__init__(first.field, first.value, first.reason)
        self.errors: list[ConfigError] = flat
        self.args = ("\n".join(str(e) for e in flat),)

    def __str__(self) -> str:
        return "\n".join(str(e) for e in self.errors)

    def prefixed(self, prefix: str) -> ConfigErrors:
        """The same errors with ``prefix.`` before every field."""
        return ConfigErrors([ConfigError(f"{prefix}.{e.field}", e.value, e.reason)
                             for e in self.errors])


def error_list(exc: ConfigError) -> list[ConfigError]:
    """The errors ``exc`` stands for: its list for `ConfigErrors`, else ``[exc]``."""
    return list(exc.errors) if isinstance(exc, ConfigErrors) else [exc]


def did_you_mean(word: str, candidates: Iterable[str], cutoff: float = 0.6) -> str | None:
    """The closest of ``candidates`` to ``word`` (difflib), or None."""
    match = difflib.get_close_matches(word, list(candidates), n=1, cutoff=cutoff)
    return match[0] if match else None


class Collector:
    """Gathers errors instead of raising at the first.

    A field with an error is *broken*: checks that involve it (or a section above it)
    are skipped, so one bad value gives one line, not a cascade of follow-up errors.
    """

    def __init__(self) -> None:
        self.errors: list[ConfigError] = []
        self.broken: set[str] = set()

    def add(self, field: str, value: Any, reason: str) -> None:
        self.add_error(ConfigError(field, value, reason))

    def add_error(self, exc: ConfigError) -> None:
        for e in error_list(exc):
            self.errors.append(e)
            self.broken.add(e.field)

    def ok(self, *fields: str) -> bool:
        """No error yet for any of ``fields`` nor for a section that holds one."""
        for f in fields:
            parts = f.split(".")
            for i in range(1, len(parts) + 1):
                if ".".join(parts[:i]) in self.broken:
                    return False
        return True

    def check(self, fn: Callable[..., Any], field: str, *args: Any) -> None:
        """``fn(field, *args)`` (a check of `acc_ctrl.errors`), unless ``field`` is broken."""
        if not self.ok(field):
            return
        try:
            fn(field, *args)
        except ConfigError as exc:
            self.add_error(exc)

    def raise_if_any(self) -> None:
        if self.errors:
            raise ConfigErrors(self.errors)
