"""Real-time pacing: an observer that holds the execution to the wall clock.

At each of its instants the pacer sleeps until the wall-clock time that instant is due
(``start + (t - t_start) / factor`` on the monotonic clock), so no drift accumulates:
every deadline is computed from the start, never from the previous one. An instant
reached late is not made up by skipping; its lateness is recorded, and an instant
late by more than one pacing period counts as an overrun.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from fractions import Fraction

import numpy as np

from capsule_cosim.harness.master.algorithm import MultiRateAlgorithm
from capsule_cosim.harness.master.observers import Observer

PACING_PERIOD_S = Fraction(1, 100)
"""Pacing instants every 10 ms of simulated time."""
WAKE_S = 0.05
"""Longest single sleep while waiting for an instant, s: a stop acts within it."""


class RealTimePacer(Observer):
    """Paces the run to ``factor`` times real time.

    Parameters
    ----------
    factor : float
        Simulated seconds per wall-clock second (1: real time).
    period : Fraction
        Simulated time between pacing instants, s.
    """

    def __init__(self, factor: float = 1.0, period: Fraction = PACING_PERIOD_S) -> None:
        if not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"real-time factor must be a finite positive number, got {factor}")
        self.factor = float(factor)
        self.period = Fraction(period)
        self._start: tuple[float, float] | None = None
        self.lateness: list[float] = []
        self.stopped: Callable[[], bool] = lambda: False
        """Asked while waiting: True ends the wait (the run is to stop at this instant)."""

    def observe(self, t: float, algorithm: MultiRateAlgorithm, tick: int = 0) -> None:
        now = time.monotonic()
        if self._start is None:
            self._start = (now, t)
            return
        wall0, sim0 = self._start
        due = wall0 + (t - sim0) / self.factor
        if due > now:
            # In slices: a run paced slower than real time can wait minutes for one
            # instant, and a stop request (a signal) must not wait with it.
            while (left := due - time.monotonic()) > 0 and not self.stopped():
                time.sleep(min(left, WAKE_S))
            self.lateness.append(0.0)
        else:
            self.lateness.append(now - due)

    @property
    def overruns(self) -> int:
        """Instants reached more than one pacing period (of wall time) late."""
        limit = float(self.period) / self.factor
        return sum(1 for x in self.lateness if x > limit)

    def lateness_p99_ms(self) -> float:
        """99th percentile of the lateness of the pacing instants, ms."""
        return float(np.percentile(self.lateness, 99) * 1e3) if self.lateness else 0.0
