"""The link's limits: waits without limit, free-running commands that answer nothing,
the in-process link's bye, and a refused ``peer --connect`` in one line and exit 1."""

from __future__ import annotations

import math
import socket
import time

import pytest
from test_link_support import FakePeer, answer_hello, echo, refuse

from capsule_cosim.components.labview import FREE_RUNNING, LabviewLink, LinkParams
from capsule_cosim.components.link import (
    BYE,
    COMMAND,
    Connection,
    ProtocolError,
    encode_bye,
    encode_values,
)
from capsule_cosim.harness.cli.main import main
from capsule_cosim.harness.link import connect_with_retry
from capsule_cosim.harness.master.slaves import BlockSlave


def test_an_unlimited_wait_is_no_socket_timeout() -> None:
    """``--timeout inf`` (and any wait past the platform's time range) waits without limit."""
    with socket.create_server(("127.0.0.1", 0)) as server:
        conn = connect_with_retry("127.0.0.1", server.getsockname()[1], math.inf)
        other, _ = server.accept()
        other.sendall(encode_bye())
        try:
            assert conn.receive(math.inf) is not None
        finally:
            conn.close()
            other.close()


def test_an_unlimited_receive_returns_what_arrives() -> None:
    a, b = socket.socketpair()
    conn = Connection(a, "pair")
    b.sendall(encode_bye())
    try:
        msg = conn.receive(math.inf)
        assert msg is not None and msg.kind == BYE
        conn.send(encode_bye(), 1e300)
    finally:
        conn.close()
        b.close()


def test_free_running_refuses_a_command_that_answers_no_estimate() -> None:
    def future_t(conn: Connection, peer: FakePeer) -> None:
        answer_hello(conn)
        msg = conn.receive(5.0)
        assert msg is not None
        conn.send(encode_values(COMMAND, (msg.values[0] + 0.5, 0.0, 0.0, 0.0, 0.0)), 5.0)
        peer.release.wait(10.0)

    with FakePeer(future_t) as peer:
        link = LabviewLink(
            LinkParams(port=peer.port, rate_hz=10.0, timeout_s=2.0, mode=FREE_RUNNING)
        )
        with pytest.raises(ProtocolError, match=r"command of t = 0\.5 s, which answers no"):
            for k in range(20):
                link.do_step(0.1 * k, 0.1)
                time.sleep(0.05)
        link.close()


def test_in_process_link_says_bye_at_terminate() -> None:
    with FakePeer(echo()) as peer:
        slave = BlockSlave("link", "LabviewLink")
        slave.setup({"port": peer.port, "timeout_s": 2.0}, 0.0)
        slave.do_step(0.0, 0.1)
        slave.terminate()
        peer.thread.join(10.0)
    assert peer.seen[-1] == BYE


def test_cli_peer_connect_refused_is_one_line_and_exit_1(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with FakePeer(refuse) as peer:
        code = main(["peer", "--role", "controller", "--connect", f"127.0.0.1:{peer.port}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert len(err) == 1 and "refused the link: another link is active" in err[0], err
    assert err[0].startswith("capsule-cosim peer: error: ")
