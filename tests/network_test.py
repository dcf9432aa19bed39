"""The seeded link model of quadstep.sim.network."""

from __future__ import annotations

import math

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


def _loss_runs(delivered: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive lost packets (a second implementation: a loop)."""
    runs, length = [], 0
    for ok in delivered:
        if ok:
            if length:
                runs.append(length)
            length = 0
        else:
            length += 1
    if length:
        runs.append(length)
    return np.array(runs)


def test_bursts_cluster_losses():
    """Gilbert-Elliott with burst_loss = 1 and no loss in the good state: the loss runs are
    the bad state's sojourns, geometric with mean 1/burst_exit = 5, and the lost fraction is
    the chain's stationary P(bad) = enter/(enter + exit) = 0.0909.  (Independent loss at the
    same rate gives runs of mean 1.1: it fails here.  The test used to measure the delivered
    runs, which any loss model passed.)"""
    model = LinkModel(burst_enter=0.02, burst_exit=0.2, burst_loss=1.0)
    s = schedule(SEND, model, np.random.default_rng(3))
    delivered = np.zeros(len(SEND), dtype=bool)
    delivered[s.packet] = True
    runs = _loss_runs(delivered)
    assert runs.sum() == s.lost
    # ~364 bursts: the mean's standard error is sqrt(0.8)/0.2/sqrt(364) = 0.23
    assert abs(runs.mean() - 1 / 0.2) < 0.8, runs.mean()
    assert abs(s.lost / s.sent - 0.02 / 0.22) < 0.02, s.lost / s.sent


def test_jitter_is_uniform_and_reordering_holds_its_share_back():
    """Latency = delay + U(0, jitter) (+ reorder_delay for a held-back packet): mean, spread
    and the held-back share against the model's parameters."""
    model = LinkModel(delay=0.05, jitter=0.04, reorder=0.1, reorder_delay=0.2)
    s = schedule(SEND, model, np.random.default_rng(4))
    latency = s.arrival - SEND[s.packet]
    held = latency >= 0.05 + 0.2  # jitter < reorder_delay: the two sets do not overlap
    plain = latency[~held] - 0.05
    assert abs(held.mean() - 0.1) < 0.01  # binomial: 3 sigma = 0.0064 of 20000
    assert np.all(latency[held] <= 0.05 + 0.2 + 0.04 + 1e-12)
    assert abs(plain.mean() - 0.02) < 0.001  # U(0, 0.04): mean 0.02, std 0.0115
    assert abs(plain.std() - 0.04 / np.sqrt(12)) < 0.0006
    assert plain.min() >= 0.0 and plain.max() <= 0.04


def test_seed_reproducibility():
    model = LinkModel(
        delay=0.1, jitter=0.02, loss=0.1, duplicate=0.05, reorder=0.1, reorder_delay=0.03
    )
    a = schedule(SEND, model, np.random.default_rng(7))
    b = schedule(SEND, model, np.random.default_rng(7))
    assert np.array_equal(a.packet, b.packet) and np.array_equal(a.arrival, b.arrival)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"delay": -1.0}, "LinkModel.delay = -1.0 must be finite and >= 0"),
        ({"loss": 1.5}, r"LinkModel.loss = 1.5 must be in \[0, 1\]"),
        ({"blackouts": ((2.0, 1.0),)}, "ends before it starts"),
        # a review's probes: a numpy ufunc TypeError and "cannot unpack non-iterable float"
        ({"delay": "0.1"}, "LinkModel.delay = '0.1' must be a real number"),
        ({"blackouts": (0.0, 1.0)}, "LinkModel.blackouts must be .start, end. pairs"),
        ({"blackouts": ((0.0, math.inf),)}, "must be finite"),
    ],
)
def test_bad_parameters_are_named(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        LinkModel(**kwargs)
