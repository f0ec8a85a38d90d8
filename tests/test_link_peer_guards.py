"""The stand-in PC 2 against a PC 1 it cannot serve: another exchange rate, a PC 1 gone
silent mid-run, and a failed session of ``peer --listen --sessions`` (exit status 1)."""

from __future__ import annotations

import threading

import pytest
from test_link_support import GARBAGE, free_port

from capsule_cosim.components.labview import LabviewLink, LinkParams
from capsule_cosim.components.link import (
    COMMAND,
    ESTIMATE,
    ESTIMATE_FIELDS,
    PC1,
    PROTOCOL_VERSION,
    Hello,
    LinkError,
    encode_values,
    handshake,
)
from capsule_cosim.components.parameters import MpcParams
from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.cli.main import main
from capsule_cosim.harness.link import (
    PeerServer,
    SessionReport,
    connect_with_retry,
    controller_handler,
)


def serve_one(server: PeerServer) -> tuple[threading.Thread, list[SessionReport]]:
    reports: list[SessionReport] = []
    thread = threading.Thread(
        target=lambda: reports.extend(server.serve(sessions=1, wait_s=20.0)), daemon=True
    )
    thread.start()
    return thread, reports


def test_the_stand_in_refuses_a_pc1_at_another_rate() -> None:
    """Its MPC samples at its own rate: a link at twice that rate fails at the hello."""
    rate = MpcParams().rate_hz
    server = PeerServer("127.0.0.1", 0, controller_handler(COMPONENTS["MpcController"].make))
    thread, reports = serve_one(server)
    message = f"PC 2 runs at {rate!r} Hz but PC 1 exchanges at {2 * rate!r} Hz"
    with pytest.raises(LinkError, match=message):
        LabviewLink(LinkParams(port=server.address[1], rate_hz=2 * rate, timeout_s=5.0))
    thread.join(20.0)
    [report] = reports
    assert report.failed and "refused at the hello" in report.ended and message in report.ended


def test_the_stand_in_ends_a_link_whose_pc1_goes_silent() -> None:
    """A PC 1 that stops sending (no FIN: a pulled cable) ends the session after the wait."""
    make = COMPONENTS["MpcController"].make
    server = PeerServer("127.0.0.1", 0, controller_handler(make, timeout_s=0.3))
    thread, reports = serve_one(server)
    conn = connect_with_retry("127.0.0.1", server.address[1], 10.0)
    try:
        hello = Hello(PROTOCOL_VERSION, PC1, MpcParams().rate_hz)
        handshake(conn, hello, initiator=True, timeout=5.0)
        conn.send(encode_values(ESTIMATE, (0.0,) * len(ESTIMATE_FIELDS)), 5.0)
        answer = conn.receive(5.0)
        assert answer is not None and answer.kind == COMMAND
        thread.join(10.0)  # PC 1 says nothing more
        assert not thread.is_alive()
    finally:
        conn.close()
    [report] = reports
    assert report.failed and report.answered == 1
    assert "sent no estimate within 0.3 s (--timeout) after 1 commands" in report.ended


def test_cli_listening_peer_exits_1_when_its_session_failed(
    capsys: pytest.CaptureFixture[str],
) -> None:
    port = free_port()

    def pc1() -> None:
        conn = connect_with_retry("127.0.0.1", port, 30.0)
        try:
            handshake(conn, Hello(PROTOCOL_VERSION, PC1, 10.0), initiator=True, timeout=10.0)
            conn.send(GARBAGE, 5.0)
            conn.receive(10.0)  # the peer's error message
        finally:
            conn.close()

    thread = threading.Thread(target=pc1, daemon=True)
    thread.start()
    args = ["--listen", f"127.0.0.1:{port}", "--sessions", "1", "--timeout", "30"]
    code = main(["peer", "--role", "controller", *args])
    thread.join(10.0)
    out = capsys.readouterr().out
    assert "garbage from the peer" in out, out
    assert code == 1


def test_the_stand_in_names_its_own_wait_for_a_silent_hello(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A PC 1 that connects and says nothing: the report names the stand-in's hello wait,
    not the link's ``timeout_s``."""
    from capsule_cosim.harness.link import peer

    monkeypatch.setattr(peer, "HELLO_TIMEOUT_S", 0.3)
    server = PeerServer("127.0.0.1", 0, controller_handler(COMPONENTS["MpcController"].make))
    thread, reports = serve_one(server)
    conn = connect_with_retry("127.0.0.1", server.address[1], 10.0)
    try:
        thread.join(10.0)
        assert not thread.is_alive()
    finally:
        conn.close()
    [report] = reports
    assert report.failed
    assert report.ended.endswith("sent no hello within HELLO_TIMEOUT_S = 0.3 s")
