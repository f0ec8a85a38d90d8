"""Observers: see the system at chosen communication points (libcosim's observers).

:class:`TimeSeriesObserver` records chosen output variables at a chosen period. It
collects rows in a chunk and hands every full chunk to its sinks as the run goes: a
chunk ends after ``flush_interval`` s of simulated time or ``flush_rows`` rows,
whichever comes first. :class:`CsvSink` appends each chunk to a CSV file and flushes
it, so a run that is killed keeps every row up to its last chunk; the observer keeps
the whole record in memory only when asked to (``keep=True``, the default for
programmatic use), so memory stays flat otherwise.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
from abc import ABC, abstractmethod
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path
from typing import IO, Protocol

import numpy as np

from capsule_cosim.harness.master.algorithm import MultiRateAlgorithm

FLUSH_INTERVAL_S = Fraction(1, 2)
"""Simulated time a chunk of recorded rows spans at most before it is written, s."""
FLUSH_ROWS = 2000
"""Rows a chunk holds at most (for recording periods much shorter than 1 ms)."""


class Observer(ABC):
    """Sees the system at chosen communication points (libcosim's observer)."""

    period: Fraction

    @abstractmethod
    def observe(self, t: float, algorithm: MultiRateAlgorithm, tick: int = 0) -> None:
        """Record the system at time ``t`` s (= ``tick``): each slave's latest outputs
        (within a slave's step, those after the step in progress)."""


class RowSink(Protocol):
    """Receives the recorded rows chunk by chunk (time s, values in SI units)."""

    def write_rows(self, time: Sequence[float], rows: Sequence[Sequence[float]]) -> None:
        """Take one chunk: ``time[k]`` and the recorded values ``rows[k]``."""

    def close(self) -> None:
        """No more rows."""


def csv_row(t: float, row: Sequence[float]) -> list[str]:
    """One CSV row: every value as its shortest round-trip text (``repr``)."""
    return [repr(t), *(repr(v) for v in row)]


class CsvSink:
    """Appends each chunk to a CSV file (header row, ``time`` first) and flushes it.

    The file reads with ``fmpy.util.read_csv``; values are written with ``repr`` and so
    read back to the same floats.

    Parameters
    ----------
    path : Path
        The CSV file (created or replaced).
    variables : sequence of str
        Column names after ``time``.
    """

    def __init__(self, path: Path, variables: Sequence[str]) -> None:
        self.path = Path(path)
        # The sink owns the file until close(): rows are appended chunk by chunk.
        self._fh: IO[str] | None = open(self.path, "w", newline="")  # noqa: SIM115
        self._whole = 0  # bytes of whole rows in the file
        self._last: float | None = None  # time of the last row on disk
        self._buf = io.StringIO()
        self._writer = csv.writer(self._buf)
        self._writer.writerow(["time", *variables])
        self._emit()
        self.rows_written = 0

    def _emit(self) -> None:
        # One write per chunk: a process killed between chunks leaves whole rows only.
        if self._fh is None:
            raise ValueError(f"{self.path}: the CSV sink is closed")
        try:
            self._fh.write(self._buf.getvalue())
            self._fh.flush()
            self._whole = self._fh.tell()
        except OSError as exc:
            # A full disk may take part of a chunk: keep the whole rows before it.
            fh, self._fh = self._fh, None
            with contextlib.suppress(OSError):
                fh.close()
            with contextlib.suppress(OSError):
                os.truncate(self.path, self._whole)
            # A failed write() names no file: name it, and what it keeps.
            kept = "no row" if self._last is None else f"the rows up to t = {self._last:g} s"
            raise OSError(
                exc.errno, f"{exc.strerror or exc} ({kept} kept)", str(self.path)
            ) from None
        self._buf.seek(0)
        self._buf.truncate()

    def write_rows(self, time: Sequence[float], rows: Sequence[Sequence[float]]) -> None:
        """Append the chunk and hand it to the operating system."""
        self._writer.writerows(csv_row(t, row) for t, row in zip(time, rows, strict=True))
        self._emit()
        self.rows_written += len(time)
        if len(time):
            self._last = float(time[-1])

    def close(self) -> None:
        """Close the file (once)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None


class TimeSeriesObserver(Observer):
    """Records output variables at a fixed period, chunk by chunk, to its sinks.

    Parameters
    ----------
    variables : sequence of str
        ``component.output`` names.
    period : Fraction
        Recording period, s.
    sinks : sequence of RowSink
        Receive every chunk (e.g. a :class:`CsvSink`).
    keep : bool
        Also keep the whole record in memory (:attr:`time`, :attr:`rows`,
        :meth:`arrays`, :meth:`write_csv`).
    flush_interval : Fraction
        Simulated time a chunk spans at most, s.
    flush_rows : int
        Rows a chunk holds at most.
    """

    def __init__(
        self,
        variables: Sequence[str],
        period: Fraction,
        sinks: Sequence[RowSink] = (),
        keep: bool = True,
        flush_interval: Fraction = FLUSH_INTERVAL_S,
        flush_rows: int = FLUSH_ROWS,
    ) -> None:
        self.variables = tuple(variables)
        self.period = Fraction(period)
        self.sinks = list(sinks)
        self.keep = keep
        self.flush_interval = float(flush_interval)
        self.flush_rows = max(1, int(flush_rows))
        self.time: list[float] = []
        self.rows: list[list[float]] = []
        self._chunk_time: list[float] = []
        self._chunk_rows: list[list[float]] = []
        self._chunk_end = -float("inf")
        self._index: list[tuple[int, int]] = []
        self._slaves: list[int] = []
        self.rows_seen = 0
        self.last_time: float | None = None
        """Time of the last recorded row, s (None before the first)."""

    def bind(self, algorithm: MultiRateAlgorithm) -> None:
        """Resolve the variable names to (slave, output) indices."""
        self._index = [algorithm.output_index(v) for v in self.variables]
        self._slaves = sorted({s for s, _ in self._index})

    def observe(self, t: float, algorithm: MultiRateAlgorithm, tick: int = 0) -> None:
        algorithm.refresh(self._slaves)
        values = algorithm.values
        index = self._index
        if len(index) == 1:  # one variable (the common record): no comprehension
            s, o = index[0]
            row = [values[s][o]]
        else:
            row = [values[s][o] for s, o in index]
        self.rows_seen += 1
        self.last_time = t
        if self.keep:
            self.time.append(t)
            self.rows.append(row)
        if self.sinks:
            if not self._chunk_time:
                self._chunk_end = t + self.flush_interval
            self._chunk_time.append(t)
            self._chunk_rows.append(row)
            if t >= self._chunk_end or len(self._chunk_time) >= self.flush_rows:
                self.flush()

    def flush(self) -> None:
        """Hand the rows collected since the last chunk to the sinks."""
        if not self._chunk_time:
            return
        time, rows = self._chunk_time, self._chunk_rows
        self._chunk_time, self._chunk_rows = [], []
        for sink in self.sinks:
            sink.write_rows(time, rows)

    def close(self) -> None:
        """Flush the last chunk and close the sinks."""
        try:
            self.flush()
        finally:
            for sink in self.sinks:
                sink.close()

    def arrays(self) -> dict[str, np.ndarray]:
        """``{'time': ..., 'component.variable': ...}`` of the kept record (s, SI units)."""
        self._require_kept()
        data = np.array(self.rows, dtype=float).reshape(len(self.rows), len(self.variables))
        out = {"time": np.array(self.time, dtype=float)}
        for j, name in enumerate(self.variables):
            out[name] = data[:, j]
        return out

    def write_csv(self, path: Path) -> None:
        """The kept record as CSV, as :class:`CsvSink` writes it."""
        self._require_kept()
        sink = CsvSink(path, self.variables)
        try:
            sink.write_rows(self.time, self.rows)
        finally:
            sink.close()

    def _require_kept(self) -> None:
        if not self.keep:
            raise ValueError("the observer streams its rows to its sinks and keeps none")
