"""Shared helpers of the link tests (no tests here): scripted fake peers on free ports."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from capsule_cosim.components.link import (
    BYE,
    COMMAND,
    COMMAND_FIELDS,
    ESTIMATE,
    ESTIMATE_FIELDS,
    PC2,
    PROTOCOL_VERSION,
    Connection,
    Hello,
    PeerGoneError,
    encode_error,
    encode_hello,
    encode_values,
    frame,
)


def free_port() -> int:
    """A port nothing listens on (bound once, then released)."""
    with socket.create_server(("127.0.0.1", 0)) as s:
        return int(s.getsockname()[1])


class FakePeer:
    """A PC 2 on a free loopback port that runs ``script(conn, peer)`` for one link."""

    def __init__(self, script: Callable[[Connection, FakePeer], None]) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.server.settimeout(30.0)
        self.port = int(self.server.getsockname()[1])
        self.script = script
        self.release = threading.Event()
        self.seen: list[int] = []
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            sock, _ = self.server.accept()
        except OSError:
            return
        conn = Connection(sock, "pc1")
        try:
            self.script(conn, self)
        except PeerGoneError:
            pass
        except BaseException as exc:
            self.error = exc
        finally:
            conn.close()

    def close(self) -> None:
        """Let a stalled script go and wait for it."""
        self.release.set()
        self.server.close()
        self.thread.join(10.0)

    def __enter__(self) -> FakePeer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def answer_hello(conn: Connection, **changes: Any) -> None:
    """Read PC 1's hello, answer with PC 2's (fields of ``Hello`` changed by ``changes``)."""
    assert conn.receive(10.0) is not None
    hello = Hello(PROTOCOL_VERSION, PC2, 0.0, ESTIMATE_FIELDS, COMMAND_FIELDS)
    conn.send(encode_hello(Hello(**{**hello.__dict__, **changes})), 5.0)


def echo(
    n: int | None = None, delay_s: float = 0.0, after: bytes | None = None
) -> Callable[[Connection, FakePeer], None]:
    """Answer ``n`` estimates (None: all) with u = (t, 1, 2, 3) after ``delay_s``, then
    send ``after`` (if given) and stop answering until released."""

    def script(conn: Connection, peer: FakePeer) -> None:
        answer_hello(conn)
        answered = 0
        while n is None or answered < n:
            msg = conn.receive(10.0)
            if msg is None:
                continue
            peer.seen.append(msg.kind)
            if msg.kind == BYE:
                return
            assert msg.kind == ESTIMATE
            t = msg.values[0]
            if delay_s:
                time.sleep(delay_s)
            conn.send(encode_values(COMMAND, (t, t, 1.0, 2.0, 3.0)), 5.0)
            answered += 1
        if after is not None:
            conn.send(after, 5.0)
        peer.release.wait(30.0)

    return script


def close_after(n: int) -> Callable[[Connection, FakePeer], None]:
    """Answer ``n`` estimates, then close the connection."""
    inner = echo(n)

    def script(conn: Connection, peer: FakePeer) -> None:
        peer.release.set()  # do not wait after the n answers: return and close
        inner(conn, peer)

    return script


GARBAGE = b"HTTP/1.1 400 Bad Request\r\n\r\n"
SHORT_COMMAND = frame(b"\x00\x00\x00\x03" + b"\x00" * 32)  # a command of 4 fields
PEER_ERROR = encode_error("MATLAB Script Node: error 1048")


def hello_with(**changes: Any) -> Callable[[Connection, FakePeer], None]:
    """Answer the hello with a changed hello, then wait."""

    def script(conn: Connection, peer: FakePeer) -> None:
        answer_hello(conn, **changes)
        peer.release.wait(30.0)

    return script


def refuse(conn: Connection, peer: FakePeer) -> None:
    """Answer the hello with an error message."""
    conn.receive(10.0)
    conn.send(encode_error("another link is active"), 5.0)


def silent(conn: Connection, peer: FakePeer) -> None:
    """Accept and never answer."""
    peer.release.wait(30.0)
