"""The stand-in for PC 2: this project's MPC answering estimates over the link (paper II-E).

A :class:`ControllerSession` is one connection seen from PC 2: after the hellos it
steps a fresh controller block (by default :class:`components.controllers.MpcController`
with the parameters of a scenario's ``controller``) from each estimate's ``t`` over one
exchange period ``1 / rate_hz`` and answers with the block's ``u1..u4``, which is what the
same block in the controller slot would output. Its hello announces the controller's own
sample rate, so a PC 1 exchanging at another rate is refused when the link opens. Answers
can be held back by a fixed delay (the paper's 100-150 ms loop). :class:`PeerServer`
accepts links one after the other; :func:`connect_with_retry` lets PC 2 be the
connecting end instead.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

from capsule_cosim.components.base import Block
from capsule_cosim.components.link import (
    BYE,
    COMMAND,
    ERROR,
    ESTIMATE,
    ESTIMATE_FIELDS,
    KIND_NAMES,
    PC2,
    PROTOCOL_VERSION,
    Connection,
    Hello,
    LinkError,
    PeerGoneError,
    ProtocolError,
    connect,
    encode_error,
    encode_values,
    handshake,
)
from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.scenarios.resolve import resolve
from capsule_cosim.harness.ssp import load_scenario

HELLO_TIMEOUT_S = 10.0
"""How long the stand-in PC 2 waits for the other end's hello once connected, s."""
DEFAULT_SCENARIO = "mpc_ekf_cam1_0to30"
"""Scenario whose controller the stand-in runs by default."""


@dataclass(frozen=True)
class SessionReport:
    """How one link went.

    Attributes
    ----------
    peer : str
        ``host:port`` of the other end.
    answered : int
        Command messages sent.
    ended : str
        Why the session ended ('bye', 'closed' or the error).
    """

    peer: str
    answered: int
    ended: str

    @property
    def failed(self) -> bool:
        """True unless the other end said bye or closed the connection."""
        return self.ended not in ("bye", "closed")

    def __str__(self) -> str:
        return f"link from {self.peer}: {self.answered} commands sent; ended: {self.ended}"


def parse_address(text: str, what: str, host_required: bool = True) -> tuple[str, int]:
    """``'HOST:PORT'`` -> (host, port); UserError naming ``what`` if malformed.

    With ``host_required`` False the host may be empty (``':8787'``: every interface).
    """
    host, sep, port = text.rpartition(":")
    if not sep or (host_required and not host) or not port.isdigit() or int(port) > 65535:
        form = "HOST:PORT" if host_required else "[HOST]:PORT"
        raise UserError(f"{what} {text!r}: expected {form} with a port 0..65535")
    return host, int(port)


def controller_factory(scenario: str = DEFAULT_SCENARIO) -> tuple[Callable[[], Block], str]:
    """A maker of fresh controller blocks with the parameters of ``scenario``'s controller.

    Parameters
    ----------
    scenario : str
        Scenario name or path; its component ``controller`` gives the model and the
        parameter values.

    Returns
    -------
    factory : callable
        Makes one controller block per session.
    model : str
        The controller's registry name.
    """
    loaded = load_scenario(resolve(scenario, "inprocess"), backend="inprocess")
    try:
        try:
            comp = loaded.scenario.component("controller")
        except KeyError:
            raise UserError(f"scenario {scenario}: no component named controller") from None
        ctype = COMPONENTS.get(comp.model)
        if ctype is None or ctype.role != "controller" or comp.model == "LabviewLink":
            raise UserError(
                f"scenario {scenario}: component controller ({comp.model}) is not a controller "
                "this peer can run"
            )
        variables = loaded.variables["controller"]
        params = {k: v for k, v in comp.parameters if variables[k].causality == "parameter"}
    finally:
        loaded.cleanup()
    factory = partial(ctype.make, **params)
    try:
        factory()
    except (KeyError, ValueError, OSError) as exc:
        raise UserError(f"scenario {scenario}: component controller: {exc}") from None
    return factory, comp.model


class ControllerSession:
    """PC 2's side of one link: answers each estimate with a controller's command.

    Parameters
    ----------
    conn : Connection
        The connected socket.
    make_controller : callable
        Makes the controller block (inputs named as estimate fields, outputs u1..u4).
    delay_s : float
        Each command is sent this long after its estimate arrived, s.
    initiator : bool
        True if this end connected (it then speaks first).
    timeout_s : float, optional
        Longest wait for each estimate, s (None: no limit); past it the session ends
        with an error naming the wait.
    """

    def __init__(
        self,
        conn: Connection,
        make_controller: Callable[[], Block],
        delay_s: float = 0.0,
        initiator: bool = False,
        timeout_s: float | None = None,
    ) -> None:
        self.conn = conn
        self.make_controller = make_controller
        self.delay_s = delay_s
        self.initiator = initiator
        self.timeout_s = timeout_s

    def run(self) -> SessionReport:
        """Serve the link until the other end says bye, closes, or breaks the protocol."""
        conn, answered = self.conn, 0
        try:
            block = self.make_controller()
            own = Hello(PROTOCOL_VERSION, PC2, controller_rate_hz(block))
            pc1 = handshake(conn, own, self.initiator, HELLO_TIMEOUT_S, "HELLO_TIMEOUT_S")
        except LinkError as exc:  # a mismatch was already answered with an error message
            conn.close()
            return SessionReport(conn.label, 0, f"refused at the hello: {exc}")
        except BaseException:
            conn.close()
            raise
        try:
            period = 1.0 / pc1.rate_hz
            queue: deque[tuple[float, bytes]] = deque()
            while True:
                if queue:
                    msg = conn.receive(max(0.0, queue[0][0] - time.monotonic()))
                else:
                    msg = conn.receive(self.timeout_s)
                    if msg is None:
                        raise LinkError(
                            f"peer at {conn.label} sent no estimate within {self.timeout_s:g} s "
                            f"(--timeout) after {answered} commands"
                        )
                if msg is not None:
                    if msg.kind == ESTIMATE:
                        answer = self._answer(block, msg.values, period)
                        queue.append((time.monotonic() + self.delay_s, answer))
                    elif msg.kind == BYE:
                        return SessionReport(conn.label, answered, "bye")
                    elif msg.kind == ERROR:
                        return SessionReport(conn.label, answered, f"error: {msg.text}")
                    else:
                        raise ProtocolError(
                            f"peer at {conn.label} sent a {KIND_NAMES[msg.kind]} message mid-run"
                        )
                while queue and queue[0][0] <= time.monotonic():
                    conn.send(queue.popleft()[1], HELLO_TIMEOUT_S)
                    answered += 1
        except PeerGoneError:
            return SessionReport(conn.label, answered, "closed")
        except LinkError as exc:
            with contextlib.suppress(LinkError):
                conn.send(encode_error(str(exc)), 1.0)
            return SessionReport(conn.label, answered, str(exc))
        finally:
            conn.close()

    def _answer(self, block: Block, values: tuple[float, ...], period: float) -> bytes:
        """Step the controller from the estimate's t over one period; the command message."""
        est = dict(zip(ESTIMATE_FIELDS, values, strict=True))
        for name in block.u:
            if name in est:
                block.u[name] = est[name]
        t = est["t"]
        try:
            block.do_step(t, period)
        except Exception as exc:
            raise LinkError(f"the controller failed at t = {t!r} s: {exc}") from exc
        return encode_values(COMMAND, (t, *(block.y[f"u{k}"] for k in range(1, 5))))


def controller_rate_hz(block: Block) -> float:
    """The sample rate PC 2's hello announces for ``block``, Hz: its own (0 if it has none).

    A sampled controller stepped over periods of another rate would not be the
    controller of its scenario, so the hello makes a PC 1 at another rate fail at once.
    """
    attr = block.SAMPLE_RATE_ATTR
    params = getattr(block, "params", None)
    return float(getattr(params, attr)) if attr and params is not None else 0.0


class PeerServer:
    """Listens for links and serves them one after the other.

    Parameters
    ----------
    host, port : str, int
        Where to listen (port 0: a free port, see :attr:`address`).
    handler : callable
        Serves one accepted :class:`Connection` and returns its :class:`SessionReport`.
    """

    def __init__(self, host: str, port: int, handler: Callable[[Connection], SessionReport]):
        try:
            self.sock = socket.create_server((host, port))
        except OSError as exc:
            raise UserError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
        self.sock.settimeout(0.2)
        self.address: tuple[str, int] = self.sock.getsockname()[:2]
        self.handler = handler
        self.stopped = threading.Event()

    def serve(
        self,
        sessions: int | None = None,
        log: Callable[[str], None] | None = None,
        wait_s: float | None = None,
    ) -> list[SessionReport]:
        """Accept and serve ``sessions`` links (None: until :meth:`stop`).

        ``wait_s``: the longest wait for each link, s (None: no limit); when none
        arrives within it, :class:`LinkError` names the address and the wait.
        """
        reports: list[SessionReport] = []
        try:
            since = time.monotonic()
            while not self.stopped.is_set() and (sessions is None or len(reports) < sessions):
                try:
                    sock, addr = self.sock.accept()
                except TimeoutError:
                    if wait_s is not None and time.monotonic() - since > wait_s:
                        host, port = self.address
                        raise LinkError(
                            f"no peer connected to {host}:{port} within {wait_s:g} s (--timeout)"
                        ) from None
                    continue
                report = self.handler(Connection(sock, f"{addr[0]}:{addr[1]}"))
                reports.append(report)
                if log is not None:
                    log(str(report))
                since = time.monotonic()
        finally:
            self.sock.close()
        return reports

    def stop(self) -> None:
        """Make :meth:`serve` return after the session in progress."""
        self.stopped.set()


def controller_handler(
    make_controller: Callable[[], Block], delay_s: float = 0.0, timeout_s: float | None = None
) -> Callable[[Connection], SessionReport]:
    """The handler serving each accepted link with a :class:`ControllerSession`."""

    def handle(conn: Connection) -> SessionReport:
        return ControllerSession(conn, make_controller, delay_s, timeout_s=timeout_s).run()

    return handle


def connect_with_retry(host: str, port: int, timeout_s: float) -> Connection:
    """Connect to PC 1 listening at ``host:port``, retrying for up to ``timeout_s`` s."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return connect(host, port, max(0.1, deadline - time.monotonic()))
        except LinkError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.05)
