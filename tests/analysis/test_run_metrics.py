"""The run's metrics from its wide arrays (`analysis.run_metrics`)."""

from __future__ import annotations

import numpy as np
import pytest

from analysis import run_metrics

DT = 0.1
T = np.arange(0.0, 60.0 + DT / 2, DT)


def _signals(n_egos: int) -> dict[str, np.ndarray]:
    """Lead and ``n_egos`` egos, each ego's motion, gaps and modes its own (some NaN)."""
    rng = np.random.default_rng(7)
    shape = (T.size, n_egos + 1)
    v = 20.0 + rng.normal(0.0, 0.5, shape).cumsum(axis=0) * 0.02
    a = np.gradient(v, DT, axis=0)
    a[100:110, 3] = 2.5  # one ego accelerates beyond the envelope
    gap = 30.0 + rng.normal(0.0, 1.0, shape).cumsum(axis=0) * 0.05
    gap[:40, 2] = np.nan  # no leader in range at first
    mode = (rng.random(shape) > 0.1).astype(float)
    mode[-1] = np.nan  # nothing decided on the last row
    return {"speed_mps": v, "accel_mps2": a, "gap_m": gap, "gap_mode": mode,
            "leader_speed_mps": v + rng.normal(0.0, 0.2, shape),
            "control_u": rng.normal(0.0, 1.0, shape), "desired_gap_m": np.full(shape, 31.0)}


def test_iso_blocks_in_chunks_of_egos_are_the_blocks_of_all_at_once(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The ISO 15622 evaluation runs `ISO_CHUNK_EGOS` egos at a time (memory): each ego
    keeps its own block, in string order, whatever the chunks."""
    sig = _signals(5)
    monkeypatch.setattr(run_metrics, "ISO_CHUNK_EGOS", 1000)
    whole = run_metrics._iso_blocks_arrays(T, sig, 1.5)
    assert len(whole) == 5
    assert len({repr(b) for b in whole}) == 5  # every ego's block differs
    assert not whole[2]["compliant"]  # the ego that accelerates beyond the envelope
    for chunk in (1, 2, 3, 5):
        monkeypatch.setattr(run_metrics, "ISO_CHUNK_EGOS", chunk)
        assert run_metrics._iso_blocks_arrays(T, sig, 1.5) == whole
