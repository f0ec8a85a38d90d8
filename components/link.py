"""Wire protocol of the TCP/IP link between the two PCs of the test bed (paper II-E).

PC 1 runs the camera, the BLE IMU and the EKF and sends the pitch estimate over TCP/IP
to PC 2, where LabVIEW runs the MPC and commands the four NI 9505 current modules.
This module is the protocol both ends speak, with plain sockets; the component that
stands in the controller slot is :class:`components.labview.LabviewLink`.

Every message is a frame: an I32 big-endian byte count followed by that many payload
bytes (LabVIEW's Flatten To String of a string with its size prepended). A payload
starts with an I32 message kind. Estimate and command payloads then hold big-endian
float64 fields (LabVIEW's default flatten byte order); a hello holds the protocol
version, the sender's role, PC 1's exchange rate and both field lists as LabVIEW
strings (I32 length, then ASCII), so that a mismatch fails when the link opens rather
than as wrong numbers later. ``docs/labview.md`` gives the byte layout, a hex dump of
each message and the LabVIEW block diagram.

Only the standard library (``socket``, ``struct``) is used.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass

PROTOCOL_VERSION = 1
"""Version carried by the hello message; both ends must speak the same."""
MAX_FRAME = 65536
"""Largest payload accepted, bytes (a longer count is not this protocol)."""
NO_LIMIT_S = 1e9
"""A wait of at least this many seconds (about 32 years; ``inf`` too) has no limit: a
socket's timeout must stay within the platform's time range (about 9.2e9 s)."""

HELLO, ESTIMATE, COMMAND, ERROR, BYE = 1, 2, 3, 4, 5
"""Message kinds (the payload's leading I32)."""
KIND_NAMES = {HELLO: "hello", ESTIMATE: "estimate", COMMAND: "command", ERROR: "error", BYE: "bye"}

PC1, PC2 = 1, 2
"""Roles in the hello: PC 1 sends estimates, PC 2 sends commands."""
ROLE_NAMES = {PC1: "PC 1 (estimator side)", PC2: "PC 2 (controller side)"}

ESTIMATE_FIELDS = (
    "t",
    "theta_hat",
    "omega_hat",
    "bias_hat",
    "var_theta",
    "frame",
    "theta_ref",
    "i1",
    "i2",
    "i3",
    "i4",
)
"""Fields of an estimate message (PC 1 -> PC 2): s, rad, rad/s, rad/s, rad^2, 1, rad, A."""
COMMAND_FIELDS = ("t", "u1", "u2", "u3", "u4")
"""Fields of a command message (PC 2 -> PC 1): s (the estimate answered), A."""

_I32 = struct.Struct(">i")
_HELLO_HEAD = struct.Struct(">iiid")  # kind, version, role, rate_hz


class LinkError(ConnectionError):
    """The link failed or cannot open; the message names the peer (host:port) and the reason."""


class ProtocolError(LinkError):
    """Bytes from the peer that are not this protocol (garbage, wrong kind or size)."""


class PeerGoneError(LinkError):
    """The peer closed the connection."""


@dataclass(frozen=True)
class Hello:
    """What each end announces when the link opens.

    Attributes
    ----------
    version : int
        Protocol version.
    role : int
        :data:`PC1` or :data:`PC2`.
    rate_hz : float
        PC 1's exchange rate, Hz; PC 2 answers with the same value or 0.
    estimate_fields, command_fields : tuple of str
        Field names of the estimate and command messages, in order.
    """

    version: int
    role: int
    rate_hz: float
    estimate_fields: tuple[str, ...] = ESTIMATE_FIELDS
    command_fields: tuple[str, ...] = COMMAND_FIELDS


@dataclass(frozen=True)
class Message:
    """One decoded payload.

    Attributes
    ----------
    kind : int
        Message kind.
    values : tuple of float
        Fields of an estimate or command.
    hello : Hello or None
        Contents of a hello.
    text : str
        Reason carried by an error message.
    """

    kind: int
    values: tuple[float, ...] = ()
    hello: Hello | None = None
    text: str = ""


# --------------------------------------------------------------------------- encoding
def frame(payload: bytes) -> bytes:
    """``payload`` preceded by its length as an I32 big-endian (LabVIEW string flatten)."""
    return _I32.pack(len(payload)) + payload


def _lv_string(text: str) -> bytes:
    data = text.encode("ascii")
    return _I32.pack(len(data)) + data


def encode_values(kind: int, values: Sequence[float]) -> bytes:
    """A framed estimate or command message: kind, then float64 big-endian fields."""
    expected = len(ESTIMATE_FIELDS if kind == ESTIMATE else COMMAND_FIELDS)
    if kind not in (ESTIMATE, COMMAND) or len(values) != expected:
        raise ValueError(f"{KIND_NAMES.get(kind, kind)} message needs {expected} fields")
    return frame(_I32.pack(kind) + struct.pack(f">{len(values)}d", *values))


def encode_hello(hello: Hello) -> bytes:
    """A framed hello message."""
    head = _HELLO_HEAD.pack(HELLO, hello.version, hello.role, hello.rate_hz)
    fields = _lv_string(",".join(hello.estimate_fields)) + _lv_string(
        ",".join(hello.command_fields)
    )
    return frame(head + fields)


def encode_error(text: str) -> bytes:
    """A framed error message carrying ``text`` (ASCII; other characters become '?')."""
    data = text.encode("ascii", "replace")[: MAX_FRAME - 8]
    return frame(_I32.pack(ERROR) + _I32.pack(len(data)) + data)


def encode_bye() -> bytes:
    """A framed bye message (the sender ends the link)."""
    return frame(_I32.pack(BYE))


def _read_string(payload: bytes, offset: int, what: str) -> tuple[str, int]:
    if offset + 4 > len(payload):
        raise ProtocolError(f"malformed {what}: payload ends before a string length")
    (n,) = _I32.unpack_from(payload, offset)
    offset += 4
    if n < 0 or offset + n > len(payload):
        raise ProtocolError(f"malformed {what}: string of {n} bytes does not fit the payload")
    try:
        return payload[offset : offset + n].decode("ascii"), offset + n
    except UnicodeDecodeError:
        raise ProtocolError(f"malformed {what}: string is not ASCII") from None


def decode_payload(payload: bytes) -> Message:
    """Decode one payload (the bytes after the frame's length).

    Raises
    ------
    ProtocolError
        Unknown kind, or a size that does not fit the kind (e.g. a wrong field count).
    """
    if len(payload) < 4:
        raise ProtocolError(f"payload of {len(payload)} bytes has no message kind")
    (kind,) = _I32.unpack_from(payload)
    if kind in (ESTIMATE, COMMAND):
        names = ESTIMATE_FIELDS if kind == ESTIMATE else COMMAND_FIELDS
        body = len(payload) - 4
        if body % 8 or body // 8 != len(names):
            raise ProtocolError(
                f"wrong field count: {KIND_NAMES[kind]} message of {body} bytes after the kind "
                f"({body / 8:g} float64 fields); expected {len(names)} fields {','.join(names)}"
            )
        return Message(kind, struct.unpack_from(f">{len(names)}d", payload, 4))
    if kind == HELLO:
        if len(payload) < _HELLO_HEAD.size:
            raise ProtocolError(f"malformed hello: {len(payload)} bytes")
        _, version, role, rate = _HELLO_HEAD.unpack_from(payload)
        est, offset = _read_string(payload, _HELLO_HEAD.size, "hello")
        cmd, offset = _read_string(payload, offset, "hello")
        if offset != len(payload):
            raise ProtocolError(f"malformed hello: {len(payload) - offset} trailing bytes")
        fields = (tuple(est.split(",")) if est else (), tuple(cmd.split(",")) if cmd else ())
        return Message(HELLO, hello=Hello(version, role, rate, *fields))
    if kind == ERROR:
        text, offset = _read_string(payload, 4, "error message")
        return Message(ERROR, text=text)
    if kind == BYE:
        if len(payload) != 4:
            raise ProtocolError(f"malformed bye: {len(payload)} bytes")
        return Message(BYE)
    raise ProtocolError(f"unknown message kind {kind} (garbage, or not this protocol)")


# --------------------------------------------------------------------------- transport
def socket_timeout(timeout: float | None) -> float | None:
    """``timeout`` (s) as a socket takes it: None (no limit) from :data:`NO_LIMIT_S` on."""
    return None if timeout is None or timeout >= NO_LIMIT_S else timeout


class Connection:
    """A connected TCP socket speaking the protocol, with timeouts on every call.

    Parameters
    ----------
    sock : socket.socket
        Connected stream socket (for TCP, Nagle's algorithm is switched off: the
        messages are small and each is waited for).
    label : str
        ``host:port`` of the peer, used in every message.
    """

    def __init__(self, sock: socket.socket, label: str) -> None:
        self.sock = sock
        self.label = label
        self._buf = bytearray()
        if sock.family in (socket.AF_INET, socket.AF_INET6):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def send(self, data: bytes, timeout: float | None) -> None:
        """Send a framed message within ``timeout`` s (None: wait)."""
        try:
            self.sock.settimeout(socket_timeout(timeout))
            self.sock.sendall(data)
        except TimeoutError:
            raise LinkError(
                f"peer at {self.label} did not take the message within {timeout} s"
            ) from None
        except OSError as exc:
            raise PeerGoneError(
                f"peer at {self.label} closed the connection ({exc.strerror or exc})"
            ) from None

    def _frame(self) -> Message | None:
        buf = self._buf
        if len(buf) < 4:
            return None
        (n,) = _I32.unpack_from(buf)
        if not 4 <= n <= MAX_FRAME:
            raise ProtocolError(
                f"garbage from the peer at {self.label}: frame length {n} bytes is outside "
                f"4..{MAX_FRAME} (first bytes {bytes(buf[:8]).hex(' ')})"
            )
        if len(buf) < 4 + n:
            return None
        payload = bytes(buf[4 : 4 + n])
        del buf[: 4 + n]
        try:
            return decode_payload(payload)
        except ProtocolError as exc:
            raise ProtocolError(f"peer at {self.label}: {exc}") from None

    def receive(self, timeout: float | None) -> Message | None:
        """The next message, or None if none is complete within ``timeout`` s (0: poll).

        Raises
        ------
        PeerGoneError
            The peer closed the connection.
        ProtocolError
            The peer sent something that is not this protocol.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            msg = self._frame()
            if msg is not None:
                return msg
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                self.sock.settimeout(socket_timeout(remaining))
                chunk = self.sock.recv(65536)
            except (TimeoutError, BlockingIOError):
                return None
            except OSError as exc:
                raise PeerGoneError(
                    f"peer at {self.label} closed the connection ({exc.strerror or exc})"
                ) from None
            if not chunk:
                raise PeerGoneError(f"peer at {self.label} closed the connection")
            self._buf += chunk

    def close(self) -> None:
        """Close the socket (idempotent)."""
        with contextlib.suppress(OSError):
            self.sock.close()


def check_hello(own: Hello, other: Hello, label: str) -> None:
    """Raise :class:`LinkError` if the peer's hello does not match this end's.

    Parameters
    ----------
    own, other : Hello
        This end's hello and the peer's.
    label : str
        ``host:port`` of the peer.
    """
    where = f"peer at {label}"
    if other.version != own.version:
        raise LinkError(
            f"{where} speaks protocol version {other.version}; this end speaks {own.version}"
        )
    if other.role == own.role or other.role not in ROLE_NAMES:
        raise LinkError(
            f"{where} announces role {other.role}; expected {ROLE_NAMES[PC2 + PC1 - own.role]}"
        )
    for what, mine, theirs in (
        ("estimate", own.estimate_fields, other.estimate_fields),
        ("command", own.command_fields, other.command_fields),
    ):
        if mine != theirs:
            raise LinkError(
                f"{where} expects {what} fields {','.join(theirs) or '(none)'} "
                f"({len(theirs)}); this end sends {','.join(mine)} ({len(mine)})"
            )
    pc1 = own if own.role == PC1 else other
    pc2 = other if own.role == PC1 else own
    if not (math.isfinite(pc1.rate_hz) and pc1.rate_hz > 0):
        raise LinkError(f"{where}: PC 1 announces exchange rate {pc1.rate_hz} Hz")
    if pc2.rate_hz not in (0.0, pc1.rate_hz):
        raise LinkError(
            f"{where}: PC 2 runs at {pc2.rate_hz} Hz but PC 1 exchanges at {pc1.rate_hz} Hz"
        )


def _expect_hello(conn: Connection, timeout: float, limit: str) -> Hello:
    msg = conn.receive(timeout)
    if msg is None:
        raise LinkError(f"peer at {conn.label} sent no hello within {limit} = {timeout} s")
    if msg.kind == ERROR:
        raise LinkError(f"peer at {conn.label} refused the link: {msg.text}")
    if msg.hello is None:
        raise ProtocolError(
            f"peer at {conn.label} sent a {KIND_NAMES[msg.kind]} message instead of a hello"
        )
    return msg.hello


def handshake(
    conn: Connection, own: Hello, initiator: bool, timeout: float, limit: str = "timeout_s"
) -> Hello:
    """Exchange hellos: the connecting end speaks first, the accepting end answers.

    A mismatch found by the accepting end is sent back as an error message. Returns
    the peer's hello; raises :class:`LinkError` naming the mismatch, or the wait of
    ``timeout`` s (the setting called ``limit``) that passed without a hello.
    """
    try:
        if initiator:
            conn.send(encode_hello(own), timeout)
            other = _expect_hello(conn, timeout, limit)
            check_hello(own, other, conn.label)
            return other
        other = _expect_hello(conn, timeout, limit)
        try:
            check_hello(own, other, conn.label)
        except LinkError as exc:
            # the peer is told what is wrong with its hello, without its own address
            reason = str(exc).removeprefix(f"peer at {conn.label}").lstrip(": ")
            conn.send(encode_error(reason), timeout)
            raise
        pc1_rate = other.rate_hz if own.role == PC2 else own.rate_hz
        conn.send(encode_hello(Hello(own.version, own.role, pc1_rate)), timeout)
        return other
    except PeerGoneError as exc:
        raise PeerGoneError(f"{exc} during the hello") from None


def connect(host: str, port: int, timeout: float) -> Connection:
    """Open a TCP connection to ``host:port`` within ``timeout`` s."""
    label = f"{host}:{port}"
    try:
        sock = socket.create_connection((host, port), timeout=socket_timeout(timeout))
    except ConnectionRefusedError:
        raise LinkError(
            f"cannot reach the peer at {label}: connection refused (nothing listens there; "
            "start the peer first)"
        ) from None
    except TimeoutError:
        raise LinkError(
            f"cannot reach the peer at {label} within timeout_s = {timeout} s"
        ) from None
    except OSError as exc:
        raise LinkError(f"cannot reach the peer at {label}: {exc.strerror or exc}") from None
    return Connection(sock, label)


def accept(host: str, port: int, timeout: float) -> Connection:
    """Listen on ``host:port`` and accept one connection within ``timeout`` s."""
    label = f"{host}:{port}"
    try:
        server = socket.create_server((host, port))
    except OSError as exc:
        raise LinkError(f"cannot listen on {label}: {exc.strerror or exc}") from None
    try:
        server.settimeout(socket_timeout(timeout))
        sock, addr = server.accept()
    except TimeoutError:
        raise LinkError(f"no peer connected to {label} within timeout_s = {timeout} s") from None
    finally:
        server.close()
    return Connection(sock, f"{addr[0]}:{addr[1]}")
