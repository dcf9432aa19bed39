"""The seeded link model of quadstep.sim.network."""

from __future__ import annotations

import numpy as np
import pytest
from quadstep.sim.network import LinkModel, schedule

SEND = np.arange(20000) * 0.01  # 100 Hz for 200 s


def test_ideal_link_delivers_everything_in_order_with_the_delay():
    s = schedule(SEND, LinkModel(delay=0.1), np.random.default_rng(0))
    assert s.lost == 0 and s.duplicated == 0
    assert np.array_equal(s.packet, np.arange(len(SEND)))
    assert np.allclose(s.arrival - SEND, 0.1)


def test_loss_jitter_duplication_statistics():
    model = LinkModel(delay=0.1, jitter=0.05, loss=0.3, duplicate=0.1)
    s = schedule(SEND, model, np.random.default_rng(1))
    assert abs(s.lost / s.sent - 0.3) < 0.02
    assert abs(s.duplicated / (s.sent - s.lost) - 0.1) < 0.01
    latency = s.arrival - SEND[s.packet]
    assert latency.min() >= 0.1 and latency.max() <= 0.15 + 1e-12
    assert np.all(np.diff(s.arrival) >= 0)


def test_reordering_happens_and_blackouts_drop_everything():
    model = LinkModel(delay=0.05, reorder=0.2, reorder_delay=0.05, blackouts=((10.0, 12.0),))
    s = schedule(SEND, model, np.random.default_rng(2))
    assert np.any(np.diff(s.packet) < 0)  # later packets overtake held-back ones
    sent_in_blackout = (SEND[s.packet] >= 10.0) & (SEND[s.packet] < 12.0)
    assert not sent_in_blackout.any()
    assert s.lost == 200


def test_bursts_cluster_losses():
    model = LinkModel(burst_enter=0.02, burst_exit=0.2, burst_loss=1.0)
    s = schedule(SEND, model, np.random.default_rng(3))
    delivered = np.zeros(len(SEND), dtype=bool)
    delivered[s.packet] = True
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[1], delivered.astype(int), [1]]))))
    assert s.lost > 0 and runs[1::2].mean() > 2  # mean burst length ~ 1/burst_exit = 5


def test_seed_reproducibility():
    model = LinkModel(
        delay=0.1, jitter=0.02, loss=0.1, duplicate=0.05, reorder=0.1, reorder_delay=0.03
    )
    a = schedule(SEND, model, np.random.default_rng(7))
    b = schedule(SEND, model, np.random.default_rng(7))
    assert np.array_equal(a.packet, b.packet) and np.array_equal(a.arrival, b.arrival)


@pytest.mark.parametrize("kwargs", [{"delay": -1.0}, {"loss": 1.5}, {"blackouts": ((2.0, 1.0),)}])
def test_bad_parameters_are_named(kwargs):
    with pytest.raises(ValueError, match="LinkModel"):
        LinkModel(**kwargs)
