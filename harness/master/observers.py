"""Observers: see the system at chosen communication points (libcosim's observers).

:class:`TimeSeriesObserver` records chosen output variables at a chosen period to
memory and writes CSV with the time column first.
"""

from __future__ import annotations

import csv
from abc import ABC, abstractmethod
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path

import numpy as np

from capsule_cosim.harness.master.algorithm import MultiRateAlgorithm


class Observer(ABC):
    """Sees the system at chosen communication points (libcosim's observer)."""

    period: Fraction

    @abstractmethod
    def observe(self, t: float, algorithm: MultiRateAlgorithm, tick: int = 0) -> None:
        """Record the system at time ``t`` s (= ``tick``): each slave's latest outputs."""


class TimeSeriesObserver(Observer):
    """Records output variables at a fixed period, to memory and CSV.

    Parameters
    ----------
    variables : sequence of str
        ``component.output`` names.
    period : Fraction
        Recording period, s.
    """

    def __init__(self, variables: Sequence[str], period: Fraction) -> None:
        self.variables = tuple(variables)
        self.period = Fraction(period)
        self.time: list[float] = []
        self.rows: list[list[float]] = []
        self._index: list[tuple[int, int]] = []

    def bind(self, algorithm: MultiRateAlgorithm) -> None:
        """Resolve the variable names to (slave, output) indices."""
        self._index = [algorithm.output_index(v) for v in self.variables]

    def observe(self, t: float, algorithm: MultiRateAlgorithm, tick: int = 0) -> None:
        values = algorithm.values
        self.time.append(t)
        self.rows.append([values[s][o] for s, o in self._index])

    def arrays(self) -> dict[str, np.ndarray]:
        """``{'time': ..., 'component.variable': ...}`` as float arrays (s, SI units)."""
        data = np.array(self.rows, dtype=float).reshape(len(self.rows), len(self.variables))
        out = {"time": np.array(self.time, dtype=float)}
        for j, name in enumerate(self.variables):
            out[name] = data[:, j]
        return out

    def write_csv(self, path: Path) -> None:
        """CSV with a header row, ``time`` first (readable by ``fmpy.util.read_csv``)."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["time", *self.variables])
            for t, row in zip(self.time, self.rows, strict=True):
                w.writerow([repr(t), *(repr(v) for v in row)])
