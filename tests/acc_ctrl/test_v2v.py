"""The simulated V2V link: timing (latency, period, hold), losses and bad settings."""

from __future__ import annotations

import numpy as np
import pytest

from acc_ctrl.errors import ConfigError
from acc_ctrl.v2v import V2VLink

STEP_S = 0.1


def _accels(n_steps: int, n: int) -> np.ndarray:
    """A distinct value for every (step, vehicle): 1000 * vehicle + step + 1 (never 0)."""
    return np.arange(n_steps)[:, None] + 1.0 + 1000.0 * np.arange(n)[None, :]


def _run(link: V2VLink, acc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rx, valid = [], []
    for k, a in enumerate(acc):
        rx.append(link.step(k, a).copy())
        valid.append(link.valid.copy())
    return np.array(rx), np.array(valid)


def test_predecessor_accel_arrives_exactly_latency_later() -> None:
    n, lat_steps = 4, 3
    acc = _accels(50, n)
    link = V2VLink(n, STEP_S, period_s=STEP_S, latency_s=lat_steps * STEP_S, packet_loss=0.0,
                   rng=np.random.default_rng(0))
    rx, valid = _run(link, acc)
    # nothing before the first message arrives
    assert not valid[:lat_steps].any()
    np.testing.assert_array_equal(rx[:lat_steps], 0.0)
    # then vehicle j holds vehicle j-1's value from exactly lat_steps steps earlier
    np.testing.assert_array_equal(rx[lat_steps:, 1:], acc[:-lat_steps, :-1])
    np.testing.assert_array_equal(rx[:, 0], 0.0)  # the lead has no predecessor
    assert valid[lat_steps:, 1:].all() and not valid[:, 0].any()


def test_zero_latency_delivers_the_current_value() -> None:
    acc = _accels(10, 3)
    link = V2VLink(3, STEP_S, STEP_S, 0.0, 0.0, np.random.default_rng(0))
    rx, _ = _run(link, acc)
    np.testing.assert_array_equal(rx[:, 1:], acc[:, :-1])


def test_messages_only_every_period_and_held_between() -> None:
    n, period_steps, lat_steps = 3, 5, 2
    acc = _accels(60, n)
    link = V2VLink(n, STEP_S, period_steps * STEP_S, lat_steps * STEP_S, 0.0,
                   np.random.default_rng(0))
    rx, _ = _run(link, acc)
    for k in range(lat_steps, 60):
        sent = (k - lat_steps) // period_steps * period_steps  # last broadcast delivered by k
        np.testing.assert_array_equal(rx[k, 1:], acc[sent, :-1])
    # the received value changes only at delivery steps
    changes = np.flatnonzero(np.any(np.diff(rx[:, 1:], axis=0) != 0, axis=1)) + 1
    assert set(changes.tolist()) == set(range(lat_steps, 60, period_steps))


def test_packet_loss_fraction_and_hold_for_a_seed() -> None:
    n, n_steps, p = 101, 400, 0.3
    acc = _accels(n_steps, n)
    link = V2VLink(n, STEP_S, STEP_S, STEP_S, p, np.random.default_rng(42))
    rx, _ = _run(link, acc)
    sent = (n - 1) * (n_steps - 1)  # one message per receiver and step, the first arrives at k=1
    assert link.delivered + link.lost == sent
    sigma = np.sqrt(sent * p * (1 - p))  # binomial standard deviation, ~92 messages
    assert abs(link.lost - p * sent) < 4 * sigma
    # a lost message leaves the last received value in place (zero-order hold)
    for k in range(1, n_steps):
        fresh = rx[k, 1:] == acc[k - 1, :-1]
        held = rx[k, 1:] == rx[k - 1, 1:]
        assert np.all(fresh | held)
    n_fresh = sum(int(np.sum(rx[k, 1:] == acc[k - 1, :-1])) for k in range(1, n_steps))
    assert n_fresh == link.delivered


def test_same_seed_same_losses_other_seed_other_losses() -> None:
    acc = _accels(200, 20)

    def run(seed: int) -> np.ndarray:
        return _run(V2VLink(20, STEP_S, STEP_S, STEP_S, 0.5, np.random.default_rng(seed)), acc)[0]

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


def test_total_loss_never_delivers() -> None:
    link = V2VLink(5, STEP_S, STEP_S, 0.0, 1.0, np.random.default_rng(0))
    rx, valid = _run(link, _accels(30, 5))
    assert not valid.any() and link.delivered == 0
    np.testing.assert_array_equal(rx, 0.0)


@pytest.mark.parametrize(
    ("period_s", "latency_s", "field"),
    [(0.15, 0.1, "v2v.period_s"), (0.0, 0.1, "v2v.period_s"), (0.1, 0.05, "v2v.latency_s"),
     (0.1, -0.1, "v2v.latency_s")],
)
def test_off_grid_settings_are_rejected(period_s: float, latency_s: float, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        V2VLink(3, STEP_S, period_s, latency_s, 0.0, np.random.default_rng(0))
    assert exc.value.field == field
    assert field in str(exc.value)


def test_loss_outside_unit_interval_is_rejected() -> None:
    with pytest.raises(ConfigError, match="v2v.packet_loss"):
        V2VLink(3, STEP_S, STEP_S, STEP_S, 1.5, np.random.default_rng(0))
