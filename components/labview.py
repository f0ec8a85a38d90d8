"""The PC 1 end of the TCP/IP link to LabVIEW as a component (paper II-E).

:class:`LabviewLink` stands in the controller slot: at each sample instant
``t_k = k / rate_hz`` it sends an estimate message to PC 2 (protocol:
:mod:`components.link`) and publishes the coil current commands that come back.

Timing: the command answering the estimate of ``t_k`` is PC 2's command over the
sample period ``[t_k, t_k + 1/rate_hz)``, exactly as a controller block stepped from
``t_k`` over one period gives it. In lockstep mode the link waits for that command in
the step holding ``t_k`` and publishes it at the first communication point at or after
``t_k + 1/rate_hz``; the run is then deterministic whatever the communication step or
the peer's speed. In free-running mode the link never waits for the peer: it
publishes the newest command received and its age, the simulated time since the
estimate it answers.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections import deque
from dataclasses import dataclass

from .base import TIME_EPS, Block, Parameters, Port, SampleClock, parameter
from .link import (
    BYE,
    COMMAND,
    COMMAND_FIELDS,
    ERROR,
    ESTIMATE,
    ESTIMATE_FIELDS,
    KIND_NAMES,
    PC1,
    PROTOCOL_VERSION,
    Connection,
    Hello,
    LinkError,
    Message,
    PeerGoneError,
    ProtocolError,
    accept,
    connect,
    encode_bye,
    encode_values,
    handshake,
)
from .parameters import MpcParams, ScheduleParams
from .schedule import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS

LOCKSTEP, FREE_RUNNING = 0, 1
"""Values of :attr:`LinkParams.mode`."""


def _octet(k: int, default: int) -> int:
    return parameter(
        default,
        "1",
        f"IPv4 address of the peer, octet {k} (host1.host2.host3.host4)",
        "test bed: PC 2's address; 127.0.0.1 for the stand-in peer on this machine",
        low=0,
        high=255,
    )


@dataclass(frozen=True)
class LinkParams(Parameters):
    """The PC 1 end of the TCP/IP link (paper II-E).

    The peer's address is four Integer octets because FMI parameters of this project
    are Real or Integer; :attr:`host` gives the dotted form.
    """

    host1: int = _octet(1, 127)
    host2: int = _octet(2, 0)
    host3: int = _octet(3, 0)
    host4: int = _octet(4, 1)
    port: int = parameter(
        50100, "1", "TCP port of the peer (or to listen on)", "assumed", low=1, high=65535
    )
    rate_hz: float = parameter(
        MpcParams.rate_hz,
        "Hz",
        "exchange rate: an estimate is sent at each k / rate_hz",
        "= MpcParams.rate_hz (paper III-C: 6-10 Hz MPC loop); the scenario sets the "
        "controller's communication rate",
        low=0.0,
        low_open=True,
    )
    timeout_s: float = parameter(
        5.0,
        "s",
        "longest wait for the peer (connect, hello, each command), wall-clock",
        "assumed: far above the paper's 100-150 ms loop",
        low=0.0,
        low_open=True,
    )
    mode: int = parameter(
        LOCKSTEP,
        "1",
        "0: lockstep (wait for the command of each estimate); 1: free-running (latest command)",
        "design option",
        low=0,
        high=1,
    )
    listen: int = parameter(
        0,
        "1",
        "0: connect to the peer; 1: listen on host:port and accept one peer",
        "design option (LabVIEW as TCP client uses TCP Open Connection)",
        low=0,
        high=1,
    )
    control_start_s: float = parameter(
        ScheduleParams().control_start_s,
        "s",
        "when the controller on PC 2 starts control; a run counts settling from it",
        "the controller's control_start_s (paper IV-C: t = 1 s); the link only states it",
        low=0.0,
    )

    @property
    def host(self) -> str:
        """The peer's IPv4 address, dotted."""
        return f"{self.host1}.{self.host2}.{self.host3}.{self.host4}"


LINK_INPUTS = (
    *CONTROLLER_INPUTS,
    Port("bias_hat", "rad/s", "gyro bias estimate"),
    Port("var_theta", "rad2", "variance of the pitch estimate"),
    Port("frame", "1", "camera held-sample counter", kind="Integer"),
)
LINK_OUTPUTS = (
    *CONTROLLER_OUTPUTS,
    Port("age", "s", "age of the command in force (since its estimate); -1 before the first", -1.0),
)


class LabviewLink(Block):
    """PC 1's end of the link to LabVIEW on PC 2, in the controller slot.

    At each sample instant ``t_k = k / rate_hz`` it sends an estimate message
    (:data:`ESTIMATE_FIELDS`, from its inputs held over the step) and takes the command
    message answering it: ``u1..u4`` (A), and ``age`` = simulated time since ``t_k`` (s).
    The connection opens when the block is made (initialisation); a peer that cannot be
    reached, or that answers with a different protocol, raises :class:`LinkError` there.
    Mid-run, a peer that closes, stalls past ``timeout_s`` or sends garbage fails the
    step with a :class:`LinkError` naming it. :meth:`reset` restarts the local clock
    only; the peer keeps its state.
    """

    INPUTS = LINK_INPUTS
    OUTPUTS = LINK_OUTPUTS
    SAMPLE_RATE_ATTR = "rate_hz"

    def __init__(self, params: LinkParams | None = None) -> None:
        super().__init__()
        self.params = params or LinkParams()
        p = self.params
        self.period = 1.0 / p.rate_hz
        self.hello = Hello(PROTOCOL_VERSION, PC1, p.rate_hz)
        self.exchanges = 0
        self.conn: Connection | None = None
        if p.listen:
            conn = accept(p.host, p.port, p.timeout_s)
        else:
            conn = connect(p.host, p.port, p.timeout_s)
        try:
            handshake(conn, self.hello, initiator=not p.listen, timeout=p.timeout_s)
        except LinkError:
            conn.close()
            raise
        self.conn = conn
        self.reset()

    def reset(self) -> None:
        """Sample 0 next, no command yet (zero currents, age -1)."""
        self.clock = SampleClock(self.params.rate_hz)
        self.pending: deque[tuple[float, tuple[float, ...]]] = deque()
        self.unanswered: deque[tuple[float, float]] = deque()
        self.command_t: float | None = None
        for p in self.OUTPUTS:
            self.y[p.name] = float(p.start)

    @property
    def _conn(self) -> Connection:
        if self.conn is None:
            raise LinkError("the link is closed")
        return self.conn

    def _step(self, t: float, h: float) -> None:
        conn = self._conn
        lockstep = self.params.mode == LOCKSTEP
        for instant in self.clock.due(t, h):
            u = self.u
            values = (instant, *(u[n] for n in ESTIMATE_FIELDS[1:]))
            try:
                conn.send(encode_values(ESTIMATE, values), self.params.timeout_s)
            except LinkError as exc:
                where = f"when the link sent the estimate of t = {instant!r} s"
                raise type(exc)(f"{exc} {where}") from None
            self.exchanges += 1
            if lockstep:
                self.pending.append((instant + self.period, self._await(instant)))
            else:
                self.unanswered.append((instant, time.monotonic()))
        end = t + h
        if lockstep:
            while self.pending and self.pending[0][0] <= end + TIME_EPS:
                self._publish(self.pending.popleft()[1])
        else:
            self._poll()
        if self.command_t is not None:
            self.y["age"] = end - self.command_t

    def _publish(self, command: tuple[float, ...]) -> None:
        self.command_t = command[0]
        for k in range(1, 5):
            self.y[f"u{k}"] = command[k]

    def _command(self, msg: Message, waiting: str) -> tuple[float, ...]:
        """The values of a command message; anything else fails the link."""
        label = self._conn.label
        if msg.kind == COMMAND:
            bad = [
                n for n, v in zip(COMMAND_FIELDS, msg.values, strict=True) if not math.isfinite(v)
            ]
            if bad:
                raise ProtocolError(
                    f"peer at {label} sent a command with non-finite {', '.join(bad)} {waiting}"
                )
            return msg.values
        if msg.kind == ERROR:
            raise LinkError(f"peer at {label} reported an error {waiting}: {msg.text}")
        if msg.kind == BYE:
            raise PeerGoneError(f"peer at {label} ended the link {waiting}")
        raise ProtocolError(f"peer at {label} sent a {KIND_NAMES[msg.kind]} message {waiting}")

    def _await(self, instant: float) -> tuple[float, ...]:
        """Lockstep: block until the command answering the estimate of ``instant``."""
        conn, timeout = self._conn, self.params.timeout_s
        waiting = f"while the link waited for the command of t = {instant!r} s"
        try:
            msg = conn.receive(timeout)
        except PeerGoneError as exc:
            raise PeerGoneError(f"{exc} {waiting} (after {self.exchanges - 1} exchanges)") from None
        if msg is None:
            raise LinkError(
                f"peer at {conn.label} did not answer the estimate of t = {instant!r} s "
                f"within timeout_s = {timeout} s"
            )
        command = self._command(msg, waiting)
        if command[0] != instant:
            raise ProtocolError(
                f"peer at {conn.label} answered with the command of t = {command[0]!r} s {waiting}"
            )
        return command

    def _poll(self) -> None:
        """Free-running: take every command already received, publish the newest."""
        conn = self._conn
        latest = None
        while (msg := conn.receive(0.0)) is not None:
            latest = self._command(msg, "in free-running mode")
            if latest[0] not in (t_k for t_k, _ in self.unanswered):
                raise ProtocolError(
                    f"peer at {conn.label} answered with the command of t = {latest[0]!r} s, "
                    "which answers no estimate awaiting its command, in free-running mode"
                )
            while self.unanswered and self.unanswered[0][0] <= latest[0] + TIME_EPS:
                self.unanswered.popleft()
        if latest is not None:
            self._publish(latest)
        if self.unanswered:
            t_k, sent = self.unanswered[0]
            if time.monotonic() - sent > self.params.timeout_s:
                raise LinkError(
                    f"peer at {conn.label} did not answer the estimate of t = {t_k!r} s "
                    f"within timeout_s = {self.params.timeout_s} s"
                )

    def close(self) -> None:
        """Say bye to the peer and close the connection (idempotent)."""
        conn, self.conn = self.conn, None
        if conn is None:
            return
        with contextlib.suppress(LinkError):  # a peer already gone needs no bye
            conn.send(encode_bye(), min(self.params.timeout_s, 1.0))
        conn.close()
