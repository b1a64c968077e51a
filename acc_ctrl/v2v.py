"""A simulated V2V link: each vehicle broadcasts its acceleration; each follower
listens to one sender, its partner.

The cooperative ACC mode uses the leader's acceleration as feed-forward.  The link is
modelled by three parameters: the broadcast period, a fixed latency, and an
independent packet-loss probability per message; a receiver holds the last value it
got (zero-order hold).  A receiver's partner is its string predecessor unless the
caller names another string vehicle (`V2VLink.step`'s ``source``: after a manoeuvre
the vehicle ahead of an ego need not be its predecessor); when the partner changes,
the value held from the old one is dropped and the receiver waits for the new one's
next message.  Everything is on the controller's time grid and vectorised over the
string; the random losses come from the caller's seeded generator.
"""

from __future__ import annotations

import numpy as np

from acc_ctrl.errors import ConfigError


class V2VLink:
    """Periodic, delayed, lossy broadcast of accelerations along a string.

    Parameters
    ----------
    n_vehicles : int
        Vehicles in the string (index 0 is the lead).
    step_s : float
        Controller period in s (the time grid).
    period_s : float
        Broadcast period in s, a whole multiple of ``step_s``.
    latency_s : float
        Delivery latency in s, a whole multiple of ``step_s``.
    packet_loss : float
        Probability in [0, 1] that a message is lost.
    rng : numpy.random.Generator
        Source of the losses (seeded by the scenario).
    """

    def __init__(
        self,
        n_vehicles: int,
        step_s: float,
        period_s: float,
        latency_s: float,
        packet_loss: float,
        rng: np.random.Generator,
    ) -> None:
        self.period_steps = _whole("v2v.period_s", period_s, step_s, minimum=1)
        self.latency_steps = _whole("v2v.latency_s", latency_s, step_s, minimum=0)
        if not 0.0 <= packet_loss <= 1.0:
            raise ConfigError("v2v.packet_loss", packet_loss, "must be in [0, 1]")
        self.packet_loss = float(packet_loss)
        self._rng = rng
        self._hist = np.zeros((self.latency_steps + 1, n_vehicles))
        self.received_mps2 = np.zeros(n_vehicles)  # what each vehicle last got from its partner
        self.valid = np.zeros(n_vehicles, dtype=bool)
        #: Each receiver's partner (string index of the sender it listens to; -1: the lead's)
        self.source = np.arange(n_vehicles) - 1
        self.delivered = 0
        self.lost = 0

    def step(self, k: int, accel_mps2: np.ndarray,
             source: np.ndarray | None = None) -> np.ndarray:
        """Broadcast at step ``k`` and deliver what arrives now; return received accels.

        ``received[j]`` is the partner's acceleration as last delivered to vehicle
        ``j``: by default the predecessor's (``j - 1``); ``source`` (int, ``(n,)``, its
        first entry unused) names each receiver's partner from now on, a string
        vehicle ahead of it.  ``received[0]`` is always 0 (the lead has no partner).
        Where a partner changes, the held value is dropped (``valid`` False, 0) until
        the new partner's next message arrives.
        """
        if source is not None:
            changed = source[1:] != self.source[1:]
            if changed.any():
                self.source[1:] = source[1:]
                self.valid[1:][changed] = False
                self.received_mps2[1:][changed] = 0.0
        slot = k % (self.latency_steps + 1)
        self._hist[slot] = accel_mps2
        k_sent = k - self.latency_steps
        if k_sent >= 0 and k_sent % self.period_steps == 0:
            msg = self._hist[k_sent % (self.latency_steps + 1)]
            ok = self._rng.random(msg.size - 1) >= self.packet_loss
            self.received_mps2[1:] = np.where(ok, msg[self.source[1:]], self.received_mps2[1:])
            self.valid[1:] |= ok
            n_ok = int(ok.sum())
            self.delivered += n_ok
            self.lost += ok.size - n_ok
        return self.received_mps2


def _whole(field: str, value_s: float, step_s: float, minimum: int) -> int:
    ratio = value_s / step_s
    n = int(round(ratio))
    if abs(ratio - n) > 1e-6 or n < minimum:
        raise ConfigError(field, value_s, f"must be a whole multiple of the {step_s} s step")
    return n
