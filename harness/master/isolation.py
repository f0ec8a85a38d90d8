"""FMUs in child processes: a crash or a hang of an FMU cannot take the master down.

:class:`ProcessSlave` stands in the master for one :class:`FmuSlave` that lives in a
child process of its own: a fresh interpreter (``python -c``) that shares nothing with
the master, not even its ``__main__``. Each step is one round trip over a socket pair:
the inputs, the step, the outputs.
The master waits for an answer at most the step timeout (wall time); a child that
does not answer is killed, a child that dies (a segfault in the FMU's binary) is
noticed at once, and either way the master gets a :class:`SlaveError` naming the
component, the simulated time and what happened, and goes on to write what ran. The
child runs in a process group of its own and ignores SIGINT, so that a signal to the
master's group (Ctrl-C in a terminal, ``kill -- -PGID``) reaches the master alone, which
decides how a run ends; the child ends when its socket closes.
A round trip costs some tens of microseconds, so an isolated run is slower than an
in-process one.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from capsule_cosim.harness.master.fmu_slave import FmuSlave
from capsule_cosim.harness.master.slaves import ParamValue, Slave, SlaveError
from capsule_cosim.harness.master.variables import Variable, read_fmu_variables
from capsule_cosim.harness.master.watchdog import DEFAULT_STEP_TIMEOUT_S

SETUP_TIMEOUT_S = 120.0
"""Wall time a child gets to start, load its FMU and initialise it, s."""
END_TIMEOUT_S = 10.0
"""Wall time a child gets to terminate and free its FMU, s."""
MAX_POLL_S = 86400.0
"""Longest single wait for a child's answer, s: a connection's ``poll`` refuses a wait
of more than about 24.8 days (2^31 ms), so a longer step timeout is waited in slices."""

CHILD = "from capsule_cosim.harness.master.isolation import serve_main; serve_main()"
"""What the child interpreter runs; its arguments: the socket, the name, the FMU, the folder."""


def _answered(conn: Connection, timeout_s: float) -> bool:
    """Does ``conn`` have an answer within ``timeout_s`` s of wall time?"""
    if timeout_s <= MAX_POLL_S:
        return conn.poll(timeout_s)
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > MAX_POLL_S:
        if conn.poll(MAX_POLL_S):
            return True
    return conn.poll(max(left, 0.0))


def serve_main() -> None:
    """Entry point of the child: ``sys.argv[1:]`` = socket fd, name, FMU path, folder."""
    fd, name, fmu_path, unzip_root = sys.argv[1:5]
    _serve(Connection(int(fd)), name, fmu_path, unzip_root)


def _serve(conn: Connection, name: str, fmu_path: str, unzip_root: str) -> None:
    """The child's loop: one :class:`FmuSlave`, driven by messages on ``conn``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    slave: Any = None
    try:
        slave = FmuSlave(name, Path(fmu_path), Path(unzip_root))
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            op = msg[0]
            try:
                reply: Any = None
                if op == "step":
                    if msg[1] is not None:
                        slave.set_inputs(msg[1])
                    slave.do_step(msg[2], msg[3])
                    reply = slave.get_outputs()
                elif op == "setup":
                    slave.setup(msg[1], msg[2])
                elif op == "bind":
                    slave.bind(msg[1], msg[2])
                    reply = slave.get_outputs()
                elif op == "outputs":
                    if msg[1] is not None:
                        slave.set_inputs(msg[1])
                    reply = slave.get_outputs()
                elif op == "set_value":
                    slave.set_value(msg[1], msg[2])
                elif op == "get_value":
                    reply = slave.get_value(msg[1])
                elif op == "terminate":
                    slave.terminate()
                    slave = None
                    conn.send(("ok", None))
                    break
                conn.send(("ok", reply))
            except SlaveError as exc:
                conn.send(("error", exc.time, exc.detail))
            except Exception as exc:
                conn.send(("error", math.nan, f"{type(exc).__name__}: {exc}"))
    except SlaveError as exc:  # the FMU's description did not read
        with contextlib.suppress(OSError):
            conn.send(("error", exc.time, exc.detail))
    finally:
        if slave is not None:
            slave.terminate()
        conn.close()
        # pythonfmu's runtime may abort in the interpreter's teardown: skip it.
        os._exit(0)


class ProcessSlave(Slave):
    """An FMU in a child process of its own, with a wall-time limit on every call.

    Parameters
    ----------
    name : str
        Instance name.
    fmu_path : Path
        The .fmu file.
    timeout_s : float
        Wall time a step (or any call after set-up) may take, s.
    """

    def __init__(
        self, name: str, fmu_path: Path, timeout_s: float = DEFAULT_STEP_TIMEOUT_S
    ) -> None:
        super().__init__(name)
        self.fmu_path = Path(fmu_path)
        self.md, self._variables, _ = read_fmu_variables(self.fmu_path)
        if self.md.coSimulation is None:
            raise SlaveError(name, math.nan, f"{self.fmu_path.name} does not support co-simulation")
        self.timeout_s = float(timeout_s)
        self._root = Path(tempfile.mkdtemp(prefix=f"cosim-{name}-"))
        parent, child = socket.socketpair()
        with child:
            args = [str(child.fileno()), name, str(self.fmu_path), str(self._root)]
            self._proc: subprocess.Popen[bytes] | None = subprocess.Popen(
                [sys.executable, "-c", CHILD, *args],
                pass_fds=(child.fileno(),),
                process_group=0,
            )
        self._conn: Connection | None = Connection(parent.detach())
        self._inputs: list[float] | None = None
        self._outputs: list[float] = []
        self._fresh = False
        self._t = math.nan

    @property
    def variables(self) -> Mapping[str, Variable]:
        return self._variables

    @property
    def pid(self) -> int | None:
        """Process id of the child (None once it has ended)."""
        return None if self._proc is None else self._proc.pid

    def _call(self, msg: tuple[Any, ...], timeout_s: float) -> Any:
        conn = self._conn
        if conn is None:
            raise SlaveError(self.name, self._t, "its process has already ended")
        try:
            conn.send(msg)
            if not _answered(conn, timeout_s):
                self._end(kill=True)
                raise SlaveError(
                    self.name,
                    self._t,
                    f"no answer within {timeout_s:g} s of wall time (step timeout); "
                    "its process was stopped",
                )
            reply = conn.recv()
        except (EOFError, OSError) as exc:
            raise SlaveError(self.name, self._t, self._death()) from exc
        except SlaveError:
            raise
        except BaseException:
            # Left mid-call (a second signal): the child's state is unknown and it may be
            # hung, so it is not asked to terminate (which waits for it) but killed.
            self._end(kill=True)
            raise
        if reply[0] == "error":
            t = reply[1] if not math.isnan(reply[1]) else self._t
            raise SlaveError(self.name, t, reply[2])
        return reply[1]

    def _death(self) -> str:
        proc = self._proc
        code = None
        if proc is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                code = proc.wait(END_TIMEOUT_S)
        self._end(kill=True)
        if code is None:
            return "its process stopped answering"
        if code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = f"signal {-code}"
            return f"its process died with {name}"
        return f"its process exited with status {code}"

    def setup(self, start_values: Mapping[str, ParamValue], start_time: float) -> None:
        self._call(("setup", dict(start_values), start_time), max(SETUP_TIMEOUT_S, self.timeout_s))
        self._t = start_time

    def bind(self, inputs: Sequence[str], outputs: Sequence[str]) -> None:
        super().bind(inputs, outputs)
        self._outputs = self._call(("bind", self.inputs, self.outputs), self.timeout_s)
        self._fresh = True

    def set_inputs(self, values: Sequence[float]) -> None:
        self._inputs = list(values)
        self._fresh = False

    def do_step(self, t: float, h: float) -> None:
        self._t = t
        self._outputs = self._call(("step", self._inputs, t, h), self.timeout_s)
        self._inputs = None
        self._fresh = True

    def get_outputs(self) -> list[float]:
        if not self._fresh:
            self._outputs = self._call(("outputs", self._inputs), self.timeout_s)
            self._inputs = None
            self._fresh = True
        return list(self._outputs)

    def set_value(self, name: str, value: float) -> None:
        self._call(("set_value", name, value), self.timeout_s)
        self._fresh = False

    def get_value(self, name: str) -> float:
        return float(self._call(("get_value", name), self.timeout_s))

    def _end(self, kill: bool) -> None:
        proc, conn = self._proc, self._conn
        self._conn = None
        if conn is not None:
            if not kill:
                with contextlib.suppress(OSError, EOFError):
                    conn.send(("terminate",))
                    if conn.poll(END_TIMEOUT_S):
                        conn.recv()
            conn.close()
        if proc is not None:
            try:
                proc.wait(0.1 if kill else END_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(END_TIMEOUT_S)

    def discard(self) -> None:
        """Kill the child and remove its extraction folder."""
        self._end(kill=True)
        shutil.rmtree(self._root, ignore_errors=True)

    def terminate(self) -> None:
        """End the child (terminate and free its FMU) and remove its extraction folder."""
        if self._proc is not None:
            self._end(kill=False)
            self._proc = None
        shutil.rmtree(self._root, ignore_errors=True)
