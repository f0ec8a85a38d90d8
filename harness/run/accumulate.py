"""The metrics and the figure's data of a run, gathered chunk by chunk as it is recorded.

:class:`MetricsSink` receives the recorded rows (a sink of
:class:`capsule_cosim.harness.master.TimeSeriesObserver`), keeps the columns the metrics
need in compact arrays of at most :data:`METRICS_BLOCK_ROWS` rows and folds each full
block into running reductions; :meth:`MetricsSink.metrics` then gives what
:func:`capsule_cosim.harness.run.metrics.compute_metrics` gives. A record of at most one
block (333 s at the paper's 1 ms recording period) is reduced in one piece with the same
numpy operations, so its metrics are those of ``compute_metrics`` to the last bit;
a longer record differs only by the order of its floating-point sums. Memory stays
bounded however long the run.

:class:`SparseRecord` keeps the series the trajectory figure draws, every ``stride``-th
row, the stride doubling whenever :data:`PLOT_ROWS` would be exceeded (every row, for
records of up to that many rows).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from typing import Any

import numpy as np

from capsule_cosim.harness.run.metrics import SETTLING_BAND_DEG, SETTLING_DWELL_S

METRICS_BLOCK_ROWS = 2**18
"""Rows of the metrics' columns held in memory before they are folded in."""
PLOT_ROWS = 2**16
"""Rows the figure's record holds at most."""

PITCH = "plant.theta"
ESTIMATE = "estimator.theta_hat"
CURRENTS = tuple(f"driver.i{j}" for j in range(1, 5))
PLOTTED = (PITCH, ESTIMATE, "camera.theta_cam", *CURRENTS)
"""The series :func:`capsule_cosim.harness.run.figures.plot_trajectory` draws."""


class _Columns:
    """Selected columns of the recorded rows, in ``array('d')`` buffers."""

    def __init__(self, variables: Sequence[str], wanted: Sequence[str]) -> None:
        self.names = [n for n in wanted if n in variables]
        self.index = [list(variables).index(n) for n in self.names]
        self.clear()

    def clear(self) -> None:
        self.time = array("d")
        self.cols = [array("d") for _ in self.names]

    def append(self, t: float, row: Sequence[float]) -> None:
        self.time.append(t)
        for col, j in zip(self.cols, self.index, strict=True):
            col.append(row[j])

    def __len__(self) -> int:
        return len(self.time)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"time": np.frombuffer(self.time, dtype=float).copy()}
        for name, col in zip(self.names, self.cols, strict=True):
            out[name] = np.frombuffer(col, dtype=float).copy()
        return out


class MetricsSink:
    """Running closed-loop metrics of a recording (the rows of ``variables``).

    Parameters
    ----------
    variables : sequence of str
        The recorded columns after ``time``.
    ref : float
        Target pitch, rad.
    control_start : float
        Control start, s (counts start here).
    band_deg : float
        Settling band, deg.
    block_rows : int
        Rows folded in at a time.
    """

    def __init__(
        self,
        variables: Sequence[str],
        ref: float,
        control_start: float,
        band_deg: float = SETTLING_BAND_DEG,
        block_rows: int = METRICS_BLOCK_ROWS,
    ) -> None:
        self.ref = ref
        self.t0 = control_start
        self.band_deg = band_deg
        self.band = math.radians(band_deg)
        self.block_rows = int(block_rows)
        self._buf = _Columns(variables, (PITCH, ESTIMATE, *CURRENTS))
        self.has_pitch = PITCH in self._buf.names
        self.has_estimate = ESTIMATE in self._buf.names
        self.rows = 0
        self.last_time: float | None = None
        self.final_theta: float | None = None
        self.peak_current = 0.0
        # over the samples at time >= t0:
        self.n_sel = 0
        self.first_sel: float | None = None
        self.last_sel: float | None = None
        self.prev_sel: tuple[float, float] | None = None  # (t, |error| deg) of the last one
        self.entry: float | None = None  # time of the sample after the last one outside
        self.direction: float | None = None
        self.excursion = -math.inf
        self.iae = 0.0
        self.sq_err = 0.0

    def write_rows(self, time: Sequence[float], rows: Sequence[Sequence[float]]) -> None:
        """Take one chunk of recorded rows."""
        for t, row in zip(time, rows, strict=True):
            self._buf.append(t, row)
            if len(self._buf) >= self.block_rows:
                self._fold()

    def close(self) -> None:
        """Fold in the rows still held."""
        self._fold()

    def _fold(self) -> None:
        if not len(self._buf):
            return
        data = self._buf.arrays()
        self._buf.clear()
        t = data["time"]
        self.rows += t.size
        self.last_time = float(t[-1])
        currents = [data[k] for k in CURRENTS if k in data]
        if currents:
            self.peak_current = max(
                self.peak_current, float(max(np.max(np.abs(c)) for c in currents))
            )
        if not self.has_pitch:
            return
        th = data[PITCH]
        self.final_theta = float(th[-1])
        sel = t >= self.t0 - 1e-12
        ts, ths = t[sel], th[sel]
        if ts.size == 0:
            return
        if self.first_sel is None:
            self.first_sel = float(ts[0])
            self.entry = float(ts[0])
            self.direction = 1.0 if ths[0] <= self.ref else -1.0
        # settling: the sample after the last one outside the band
        outside = np.nonzero(np.abs(ths - self.ref) > self.band)[0]
        if outside.size:
            last = int(outside[-1])
            self.entry = float(ts[last + 1]) if last < ts.size - 1 else None
        elif self.entry is None:
            self.entry = float(ts[0])
        # overshoot
        direction = 1.0 if self.direction is None else self.direction
        self.excursion = max(self.excursion, float(np.max(direction * (ths - self.ref))))
        # integral of the absolute error (trapezoid), joined to the previous block
        err = np.degrees(np.abs(ths - self.ref))
        tt = ts
        if self.prev_sel is not None:
            tt = np.concatenate(([self.prev_sel[0]], ts))
            err = np.concatenate(([self.prev_sel[1]], err))
        if tt.size >= 2:
            self.iae += float(np.sum(0.5 * (err[1:] + err[:-1]) * np.diff(tt)))
        self.prev_sel = (float(ts[-1]), float(err[-1]))
        if self.has_estimate:
            self.sq_err += float(np.sum((data[ESTIMATE][sel] - ths) ** 2))
        self.n_sel += int(ts.size)
        self.last_sel = float(ts[-1])

    def metrics(self) -> dict[str, Any]:
        """The ``metrics.json`` content of what was recorded (rows held are folded in)."""
        self._fold()
        settle: float | None = None
        if (
            self.entry is not None
            and self.last_sel is not None
            and self.last_sel - self.entry >= SETTLING_DWELL_S - 1e-9
        ):
            settle = self.entry - self.t0
        rms = None
        if self.has_estimate:
            rms = math.degrees(float(np.sqrt(self.sq_err / self.n_sel))) if self.n_sel else 0.0
        return {
            "settling_time_s": settle,
            "settled": settle is not None,
            "overshoot_deg": max(0.0, math.degrees(self.excursion)) if self.n_sel else 0.0,
            "iae_deg_s": self.iae,
            "peak_current_a": self.peak_current,
            "estimate_rms_deg": rms,
            "final_theta_deg": (
                math.degrees(self.final_theta) if self.final_theta is not None else None
            ),
            "target_deg": math.degrees(self.ref),
            "control_start_s": self.t0,
            "settling_band_deg": self.band_deg,
            "settling_dwell_s": SETTLING_DWELL_S,
            "stop_time_s": self.last_time,
        }


class SparseRecord:
    """The plotted series, every ``stride``-th row, at most :data:`PLOT_ROWS` rows."""

    def __init__(self, variables: Sequence[str], max_rows: int = PLOT_ROWS) -> None:
        self._cols = _Columns(variables, PLOTTED)
        self.max_rows = int(max_rows)
        self.stride = 1
        self._seen = 0

    def write_rows(self, time: Sequence[float], rows: Sequence[Sequence[float]]) -> None:
        """Take one chunk of recorded rows."""
        for t, row in zip(time, rows, strict=True):
            if self._seen % self.stride == 0:
                if len(self._cols) >= self.max_rows:
                    self._thin()
                if self._seen % self.stride == 0:
                    self._cols.append(t, row)
            self._seen += 1

    def _thin(self) -> None:
        kept = self._cols
        time, cols = kept.time[::2], [c[::2] for c in kept.cols]
        kept.time, kept.cols = time, cols
        self.stride *= 2

    def close(self) -> None:
        """Nothing to release."""

    def arrays(self) -> dict[str, np.ndarray]:
        """``{'time': ..., series...}`` as float arrays (s, SI units)."""
        return self._cols.arrays()
