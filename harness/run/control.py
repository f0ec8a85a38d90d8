"""How a recorded run ends early: signals, the wall-time projection, a hung step.

:class:`RunControl` is the one switch: whatever wants the run to end (SIGINT or SIGTERM,
the projection of the wall time, the step watchdog) calls :meth:`RunControl.request`,
and the execution stops at its next communication point
(:attr:`capsule_cosim.harness.master.Execution.halt`), so every FMU is between steps,
the observers have recorded that point and the outputs can be written.

SIGINT and SIGTERM only set the switch: an exception raised inside an FMU's step
would turn into an FMU failure. A second signal of either kind raises
:class:`Interrupted` at once (a step that never returns), as either signal does
outside a run (:func:`interruptible`), so that the temporary folders are removed on
the way out.
"""

from __future__ import annotations

import signal
import threading
import time as _time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from fractions import Fraction
from types import FrameType
from typing import Any

from capsule_cosim.harness.master import Execution, UserError
from capsule_cosim.harness.ssp import LoadedScenario

MAX_WALL_S = 3600.0
"""A run projected to take longer than this (wall time, s) needs confirming (``--yes``)."""
PROJECT_AFTER_S = 1.0
"""Wall time after which the run's own pace gives the projection, s."""
STEP_COST_S = {"fmu": 4e-6, "isolate": 2e-5, "inprocess": 1e-6}
"""Lower bound of the wall time of one slave step per backend, s (the FMI call overhead
measured with FMPy's ctypes calls, a socket round trip to a child, a Python call)."""


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM that ends the command at once; ``signum`` is the signal.

    ``detail`` (one line, may be empty) says what the command kept, for its message.
    """

    def __init__(self, signum: int, detail: str = "") -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.detail = detail


def _raise(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signum)


@contextmanager
def interruptible() -> Iterator[None]:
    """Make SIGTERM, like SIGINT, raise :class:`Interrupted` while the block runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _raise) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@dataclass(frozen=True)
class Stop:
    """Why a run ended early.

    Attributes
    ----------
    reason : str
        'signal', 'projection' or 'timeout'.
    message : str
        One line for the user.
    signum : int or None
        The signal, for 'signal'.
    """

    reason: str
    message: str
    signum: int | None = None

    @property
    def exit_code(self) -> int:
        """128 + signal number for a signal (130 SIGINT, 143 SIGTERM), else 2."""
        return 128 + self.signum if self.signum is not None else 2


class RunControl:
    """The switch that ends a run at its next communication point."""

    def __init__(self) -> None:
        self.stop: Stop | None = None
        self.execution: Execution | None = None
        self._signals = 0

    def request(self, stop: Stop) -> None:
        """End the run (the first request wins)."""
        if self.stop is None:
            self.stop = stop
        if self.execution is not None:
            self.execution.halt = self.stop.reason

    def attach(self, execution: Execution) -> None:
        """The execution to halt; halted at once if a request came before it existed."""
        self.execution = execution
        if self.stop is not None:
            execution.halt = self.stop.reason

    @property
    def signal_count(self) -> int:
        """SIGINT and SIGTERM received while :meth:`signals` was in force."""
        return self._signals

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self._signals += 1
        if self._signals > 1:
            raise Interrupted(signum)
        name = signal.Signals(signum).name
        self.request(Stop("signal", f"{name} received", signum))

    @contextmanager
    def signals(self) -> Iterator[RunControl]:
        """Turn SIGINT and SIGTERM into requests while the block runs (main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous: dict[Any, Any] = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, self._on_signal)
        try:
            yield self
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


def slave_steps(loaded: LoadedScenario, stop_time: Fraction) -> int:
    """Number of slave steps from the start to ``stop_time`` s (every component)."""
    s = loaded.scenario
    span = stop_time - s.start_time
    return sum(-(-span // c.step) for c in s.components)


def check_projection(
    loaded: LoadedScenario,
    stop_time: Fraction,
    backend: str,
    confirmed: bool,
    realtime: float | None = None,
) -> None:
    """Refuse a run whose wall time is sure to exceed :data:`MAX_WALL_S` (unless confirmed).

    The bound is the number of slave steps times the least cost of one step, and for a
    run paced to ``realtime`` times real time the simulated span divided by that factor
    if it is longer, so a run refused here would take longer still.

    Raises
    ------
    UserError
        Projected over the limit and not confirmed.
    """
    if confirmed:
        return
    steps = slave_steps(loaded, stop_time)
    wall = steps * STEP_COST_S.get(backend, min(STEP_COST_S.values()))
    if realtime is not None:
        paced = float(stop_time - loaded.scenario.start_time) / realtime
        if paced > max(wall, MAX_WALL_S):
            raise UserError(
                f"file {loaded.label}: stop time {float(stop_time):g} s at {realtime:g} times "
                f"real time takes {_hours(paced)} of wall time; add --yes to run it"
            )
    if wall > MAX_WALL_S:
        raise UserError(
            f"file {loaded.label}: stop time {float(stop_time):g} s means {steps:.3g} "
            f"component steps, at least {_hours(wall)} of wall time; add --yes to run it"
        )


def pace_guard(
    control: RunControl, start: float, stop: float, confirmed: bool
) -> Callable[[float], None]:
    """A progress callback that ends the run once its own pace projects over the limit.

    After :data:`PROJECT_AFTER_S` of wall time the remaining simulated time divided by
    the pace so far gives the projection; over :data:`MAX_WALL_S` (and not confirmed)
    it requests a stop.
    """
    t0 = _time.perf_counter()

    def guard(t: float) -> None:
        if confirmed or control.stop is not None:
            return
        wall = _time.perf_counter() - t0
        if wall < PROJECT_AFTER_S or t <= start:
            return
        projected = wall + (stop - t) * wall / (t - start)
        if projected > MAX_WALL_S:
            control.request(
                Stop(
                    "projection",
                    f"stopped at t = {t:.3f} s: at {(t - start) / wall:.3g} s simulated per "
                    f"second the run to {stop:g} s would take {_hours(projected)} of wall "
                    "time; add --yes to run it",
                )
            )

    return guard


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.3g} h" if seconds >= 3600 else f"{seconds:.0f} s"
