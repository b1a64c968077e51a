"""Shared test helpers."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable

import pytest

#: Set to 1 (CI does) and a test that needs a browser or an X server fails without it.
REQUIRE_DISPLAY_TESTS = "HEV_ACC_REQUIRE_DISPLAY_TESTS"


def require_or_skip(binary: str, why: str) -> str:
    """The path of ``binary`` on PATH; without it the test skips, or fails if required.

    Parameters
    ----------
    binary : str
        An executable, e.g. ``chromium`` or ``xvfb-run``.
    why : str
        What the test needs it for (the skip's reason).
    """
    path = shutil.which(binary)
    if path is None:
        reason = f"{binary} not found on PATH: {why}"
        if os.environ.get(REQUIRE_DISPLAY_TESTS) == "1":
            pytest.fail(f"{reason} ({REQUIRE_DISPLAY_TESTS}=1)")
        pytest.skip(reason)
    return path


@pytest.fixture(name="require_or_skip")
def _require_or_skip() -> Callable[[str, str], str]:
    """`require_or_skip` as a fixture: ``require_or_skip("chromium", "the browser test")``."""
    return require_or_skip
