"""A seeded model of one direction of an unreliable Internet link.

Packets are sent at known times (fixed rates); the link decides, independently of their
content, whether and when each copy arrives.  Because of that independence the whole arrival
schedule of a run can be drawn up front (vectorised, reproducible from the seed) and replayed
by the simulation loop.

Per packet: blackout windows drop everything; a two-state Gilbert-Elliott chain gives bursty
loss (``loss`` in the good state, ``burst_loss`` in the bad one); survivors get
``delay + jitter`` (jitter uniform in ``[0, jitter]``); a share ``reorder`` gets an extra
``reorder_delay`` so that later packets overtake it; a share ``duplicate`` arrives twice (the
copy with its own jitter).  Receivers see sequence numbers and timestamps and must discard
stale and duplicate packets themselves (firmware_c does, for the onboard side).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from quadstep.argtypes import is_real

__all__ = ["LinkModel", "Schedule", "schedule"]


@dataclass(frozen=True)
class LinkModel:
    """Impairments of one direction.

    Attributes
    ----------
    delay : float
        Base one-way delay [s], >= 0.
    jitter : float
        Extra delay uniform in ``[0, jitter]`` [s], >= 0.
    loss : float
        Loss probability in the good state, in [0, 1].
    burst_enter, burst_exit : float
        Per-packet probabilities good -> bad and bad -> good of the Gilbert-Elliott chain.
    burst_loss : float
        Loss probability in the bad state.
    duplicate : float
        Probability that a delivered packet arrives twice.
    reorder : float
        Probability that a delivered packet is held back by ``reorder_delay``.
    reorder_delay : float
        [s].
    blackouts : tuple of (float, float)
        Windows ``[start, end)`` [s] in which every packet is lost.
    """

    delay: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0
    burst_enter: float = 0.0
    burst_exit: float = 1.0
    burst_loss: float = 1.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay: float = 0.0
    blackouts: tuple[tuple[float, float], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        probabilities = ("loss", "burst_enter", "burst_exit", "burst_loss", "duplicate", "reorder")
        for name in ("delay", "jitter", "reorder_delay", *probabilities):
            value = getattr(self, name)
            if not is_real(value):
                raise ValueError(f"LinkModel.{name} = {value!r} must be a real number")
        for name in ("delay", "jitter", "reorder_delay"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"LinkModel.{name} = {value} must be finite and >= 0")
        for name in probabilities:
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"LinkModel.{name} = {value} must be in [0, 1]")
        for window in self.blackouts:
            if np.shape(window) != (2,):  # (0.0, 1.0) instead of ((0.0, 1.0),)
                raise ValueError(
                    f"LinkModel.blackouts must be (start, end) pairs [s], got {self.blackouts!r}"
                )
            start, end = window
            if not all(is_real(v) for v in window):
                raise ValueError(f"LinkModel blackout {window!r} must be two real numbers [s]")
            if not (math.isfinite(start) and math.isfinite(end)):
                raise ValueError(f"LinkModel blackout ({start}, {end}) must be finite")
            if not end >= start:
                raise ValueError(f"LinkModel blackout ({start}, {end}) ends before it starts")


@dataclass(frozen=True)
class Schedule:
    """Arrivals of one direction, sorted by arrival time.

    Attributes
    ----------
    packet : numpy.ndarray
        Index of the sent packet each arrival carries (int64).
    arrival : numpy.ndarray
        Arrival times [s] (float64), non-decreasing.
    sent : int
        Number of packets sent.
    lost : int
        Packets with no arrival at all.
    duplicated : int
        Extra copies delivered.
    """

    packet: np.ndarray
    arrival: np.ndarray
    sent: int
    lost: int
    duplicated: int


def _burst_states(rng: np.random.Generator, n: int, model: LinkModel) -> np.ndarray:
    """Gilbert-Elliott state per packet (True = bad)."""
    bad = np.zeros(n, dtype=bool)
    if model.burst_enter == 0.0:
        return bad
    u = rng.random(n)
    state = False
    for i in range(n):  # a two-state chain: sequential by nature, n ~ 1e4 per run
        state = (u[i] >= model.burst_exit) if state else (u[i] < model.burst_enter)
        bad[i] = state
    return bad


def schedule(send_times: np.ndarray, model: LinkModel, rng: np.random.Generator) -> Schedule:
    """Draw the arrival schedule of packets sent at ``send_times``.

    Parameters
    ----------
    send_times : numpy.ndarray
        Send times [s], non-decreasing.
    model : LinkModel
        The impairments.
    rng : numpy.random.Generator
        Source of randomness (seeded by the caller).

    Returns
    -------
    Schedule
        Arrivals sorted by time (ties by packet index).
    """
    t = np.asarray(send_times, dtype=float)
    n = len(t)
    bad = _burst_states(rng, n, model)
    p_loss = np.where(bad, model.burst_loss, model.loss)
    delivered = rng.random(n) >= p_loss
    for start, end in model.blackouts:
        delivered &= ~((t >= start) & (t < end))
    extra = np.where(rng.random(n) < model.reorder, model.reorder_delay, 0.0)
    first = t + model.delay + model.jitter * rng.random(n) + extra
    dup = delivered & (rng.random(n) < model.duplicate)
    second = t + model.delay + model.jitter * rng.random(n) + extra
    packets = np.concatenate([np.flatnonzero(delivered), np.flatnonzero(dup)])
    arrivals = np.concatenate([first[delivered], second[dup]])
    order = np.lexsort((packets, arrivals))
    return Schedule(
        packet=packets[order].astype(np.int64),
        arrival=arrivals[order],
        sent=n,
        lost=int(n - delivered.sum()),
        duplicated=int(dup.sum()),
    )
