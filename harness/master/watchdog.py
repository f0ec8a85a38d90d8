"""A per-step watchdog: finds a slave whose step does not return within a wall-time limit.

A daemon thread reads every slave's step counter (:attr:`Slave.beat`, odd while a step
is under way) a few times per timeout. A step that stays under way for longer than
the timeout (wall time, s) is a hang: the watchdog records it (:attr:`StepWatchdog.hang`),
tells its ``on_hang`` callback, and interrupts the main thread with ``SIGUSR1``, whose
handler raises :class:`StepTimeout` there. That ends a step stuck in Python code or in
an interruptible system call (a sleep, a blocking read): the master then reports the
hang, naming the component and the simulated time. A step stuck in native code that
ignores signals does not return even then; after a grace period the watchdog calls
``on_stuck`` from its own thread (the command line writes what ran, removes its
temporary folders and ends the process there). Started from another thread (a Dask
worker's), where no signal handler runs, the watchdog raises :class:`StepTimeout` in
that thread as an asynchronous exception instead, which ends a step stuck in Python
code; a step stuck in a blocking call or in native code is left to ``on_stuck``.
"""

from __future__ import annotations

import contextlib
import ctypes
import signal
import threading
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import FrameType, TracebackType
from typing import Any

from capsule_cosim.harness.master.slaves import Slave, SlaveError

DEFAULT_STEP_TIMEOUT_S = 30.0
"""Wall time one step of one slave may take, s (generous: a paper step takes < 1 ms)."""
GRACE_S = 5.0
"""Wall time the main thread gets to leave a hung step after the interrupt, s."""
INTERRUPT = signal.SIGUSR1
"""The signal that makes the main thread raise :class:`StepTimeout`."""


@dataclass(frozen=True)
class Hang:
    """A step that did not return in time.

    Attributes
    ----------
    component : str
        Instance name of the slave.
    time : float
        Simulated time of the communication point whose step hung, s.
    timeout_s : float
        The wall-time limit, s.
    """

    component: str
    time: float
    timeout_s: float

    def error(self) -> SlaveError:
        """The failure, naming the component, the time and the limit."""
        return SlaveError(
            self.component,
            self.time,
            f"its step did not return within {self.timeout_s:g} s of wall time (step timeout)",
        )

    def message(self) -> str:
        """One line naming the component, the time and the limit."""
        return str(self.error())


class StepTimeout(BaseException):
    """Raised in the main thread to end a step that overran the watchdog's limit.

    A ``BaseException``, so that a component's own ``except Exception`` does not
    swallow it.
    """


class StepWatchdog:
    """Watches the steps of ``slaves``; a context manager that runs the watching thread.

    Parameters
    ----------
    slaves : sequence of Slave
        The slaves whose steps are timed.
    timeout_s : float
        Wall time one step may take, s (> 0).
    time_of : callable
        The simulated time now, s (the execution's current communication point).
    on_hang : callable, optional
        Called with the :class:`Hang` from the watchdog thread, before the interrupt.
    on_stuck : callable, optional
        Called with the :class:`Hang` from the watchdog thread when the main thread
        has not left the step ``grace_s`` after the interrupt.
    grace_s : float
        See ``on_stuck``, s.
    interrupt : bool
        Interrupt the main thread on a hang (when started from it).
    """

    def __init__(
        self,
        slaves: Sequence[Slave],
        timeout_s: float,
        time_of: Callable[[], float],
        on_hang: Callable[[Hang], None] | None = None,
        on_stuck: Callable[[Hang], None] | None = None,
        grace_s: float = GRACE_S,
        interrupt: bool = True,
    ) -> None:
        if not timeout_s > 0:
            raise ValueError(f"step timeout must be positive, got {timeout_s!r} s")
        self.slaves = list(slaves)
        self.timeout_s = float(timeout_s)
        self.time_of = time_of
        self.on_hang = on_hang
        self.on_stuck = on_stuck
        self.grace_s = float(grace_s)
        self.interrupt = interrupt
        self.poll_s = min(1.0, self.timeout_s / 10.0)
        self.hang: Hang | None = None
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self._main = threading.main_thread().ident
        self._previous: Any = None
        self._handler_installed = False
        self._runner: int | None = None

    def __enter__(self) -> StepWatchdog:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def start(self) -> None:
        """Install the interrupt handler (main thread only) and start watching."""
        if self.interrupt and threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(INTERRUPT, self._interrupted)
            self._handler_installed = True
        elif self.interrupt:
            self._runner = threading.get_ident()
        self._thread = threading.Thread(target=self._watch, name="step-watchdog", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop watching and restore the previous handler."""
        self._done.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        if self._handler_installed:
            signal.signal(INTERRUPT, self._previous)
            self._handler_installed = False
        if self._runner is not None and self._runner == threading.get_ident():
            _async_raise(self._runner, None)  # an interrupt not yet delivered is dropped
            self._runner = None

    def _interrupted(self, signum: int, frame: FrameType | None) -> None:
        if self.hang is not None and not self._done.is_set():
            raise StepTimeout(self.hang.message())

    def _watch(self) -> None:
        under_way: dict[int, tuple[int, float]] = {}
        while not self._done.wait(self.poll_s):
            now = _time.monotonic()
            for k, slave in enumerate(self.slaves):
                beat = slave.beat
                if beat % 2 == 0:
                    under_way.pop(k, None)
                    continue
                seen = under_way.get(k)
                if seen is None or seen[0] != beat:
                    under_way[k] = (beat, now)
                elif now - seen[1] >= self.timeout_s:
                    self._fire(slave)
                    return

    def _fire(self, slave: Slave) -> None:
        self.hang = Hang(slave.name, float(self.time_of()), self.timeout_s)
        if self.on_hang is not None:
            self.on_hang(self.hang)
        if self._handler_installed and self._main is not None:
            with contextlib.suppress(OSError, ValueError):
                signal.pthread_kill(self._main, INTERRUPT)
        elif self._runner is not None:
            _async_raise(self._runner, StepTimeout)
        if not self._done.wait(self.grace_s) and self.on_stuck is not None:
            self.on_stuck(self.hang)


def _async_raise(thread: int, exc: type[BaseException] | None) -> None:
    """Raise ``exc`` in the thread ``thread`` at its next bytecode (None: cancel it)."""
    ctypes.pythonapi.PyThreadState_SetAsyncExc(
        ctypes.c_ulong(thread), None if exc is None else ctypes.py_object(exc)
    )
