"""The examples in the public docstrings run (those that need SUMO are marked skip)."""

from __future__ import annotations

import doctest

import pytest

import scenarios.api
import scenarios.outputs.jsonable


@pytest.mark.parametrize("module", [scenarios.api, scenarios.outputs.jsonable],
                         ids=lambda m: m.__name__)
def test_docstring_examples(module: object) -> None:
    failed, tried = doctest.testmod(module, optionflags=doctest.ELLIPSIS, verbose=False)
    assert tried > 0 and failed == 0
