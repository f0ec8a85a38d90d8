"""The LabviewLink block against scripted peers: timing of both modes, and every fault."""

from __future__ import annotations

import re
import threading
import time
from functools import partial

import pytest
from test_link_support import (
    GARBAGE,
    PEER_ERROR,
    SHORT_COMMAND,
    FakePeer,
    close_after,
    echo,
    free_port,
    hello_with,
    refuse,
    silent,
)

from capsule_cosim.components.base import Block
from capsule_cosim.components.labview import FREE_RUNNING, LabviewLink, LinkParams
from capsule_cosim.components.link import (
    BYE,
    COMMAND,
    ESTIMATE,
    Connection,
    LinkError,
    PeerGoneError,
    ProtocolError,
    encode_values,
)
from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.components.schedule import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS
from capsule_cosim.harness.link import (
    ControllerSession,
    PeerServer,
    connect_with_retry,
    controller_handler,
)

RATE = 10.0


def link_to(peer: FakePeer, **params: float) -> LabviewLink:
    values = {"port": peer.port, "rate_hz": RATE, "timeout_s": 2.0, **params}
    return LabviewLink(LinkParams(**values))  # type: ignore[arg-type]


def run_steps(link: LabviewLink, h: float, n: int) -> list[tuple[float, float, float]]:
    """Step ``n`` times by ``h``; (end time, u1, age) after each step."""
    rows = []
    for k in range(n):
        link.u["theta_hat"] = 0.01 * k
        link.do_step(k * h, h)
        rows.append(((k + 1) * h, link.y["u1"], link.y["age"]))
    return rows


def test_unreachable_peer_fails_at_initialisation_naming_host_port() -> None:
    port = free_port()
    with pytest.raises(LinkError, match=f"peer at 127.0.0.1:{port}: connection refused"):
        LabviewLink(LinkParams(port=port, timeout_s=1.0))


@pytest.mark.parametrize(
    ("script", "needle"),
    [
        (hello_with(version=2), "speaks protocol version 2; this end speaks 1"),
        (
            hello_with(command_fields=("t", "u1", "u2", "u3")),
            "expects command fields t,u1,u2,u3 (4)",
        ),
        (hello_with(rate_hz=8.0), "PC 2 runs at 8.0 Hz but PC 1 exchanges at 10.0 Hz"),
        (refuse, "refused the link: another link is active"),
        (silent, "sent no hello within timeout_s = 0.3 s"),
    ],
)
def test_hello_problems_fail_at_initialisation(script, needle: str) -> None:  # type: ignore[no-untyped-def]
    with FakePeer(script) as peer:
        with pytest.raises(LinkError, match=re.escape(needle)) as info:
            link_to(peer, timeout_s=0.3)
        assert f"127.0.0.1:{peer.port}" in str(info.value)


@pytest.mark.parametrize("h", [0.001, 0.025, 0.1, 0.3])
def test_lockstep_publishes_the_command_of_t_k_at_t_k_plus_one_period(h: float) -> None:
    """Whatever the communication step: u1 = t_k from the first point at or after t_k + T."""
    with FakePeer(echo()) as peer:
        link = link_to(peer)
        rows = run_steps(link, h, round(1.2 / h))
        link.close()
    assert peer.error is None
    period = 1.0 / RATE
    for end, u1, age in rows:
        answered = [k / RATE for k in range(13) if k / RATE + period <= end + 1e-9]
        if not answered:
            assert (u1, age) == (0.0, -1.0)
        else:
            assert u1 == answered[-1]
            assert age == pytest.approx(end - answered[-1], abs=1e-12)
    assert peer.seen[-1] == BYE and peer.seen.count(ESTIMATE) == 12


@pytest.mark.parametrize(
    ("script", "error", "needle"),
    [
        # an end of stream, or a reset (ECONNRESET, its reason in parentheses) when the
        # estimate of 0.3 s reached the closed socket first
        (
            close_after(3),
            PeerGoneError,
            r"closed the connection( \([^)]+\))? while the link waited for the command of t = 0\.3 s",
        ),
        (echo(3, after=GARBAGE), ProtocolError, "garbage from the peer"),
        (echo(3, after=SHORT_COMMAND), ProtocolError, "wrong field count: command message"),
        (echo(3, after=PEER_ERROR), LinkError, "reported an error while the link waited"),
        (echo(3), LinkError, "did not answer the estimate of t = 0.3 s within timeout_s = 0.5 s"),
    ],
)
def test_midrun_faults_fail_the_step(script, error: type, needle: str) -> None:  # type: ignore[no-untyped-def]
    with FakePeer(script) as peer:
        link = link_to(peer, timeout_s=0.5)
        t0 = time.monotonic()
        with pytest.raises(error, match=needle) as info:
            run_steps(link, 0.1, 10)
        waited = time.monotonic() - t0
        link.close()
    assert f"127.0.0.1:{peer.port}" in str(info.value)
    assert (waited >= 0.5) is ("timeout_s" in needle)


def test_command_for_another_t_is_refused() -> None:
    def wrong_t(conn: Connection, peer: FakePeer) -> None:
        from test_link_support import answer_hello

        answer_hello(conn)
        msg = conn.receive(5.0)
        assert msg is not None
        conn.send(encode_values(COMMAND, (msg.values[0] + 0.5, 0.0, 0.0, 0.0, 0.0)), 5.0)
        peer.release.wait(10.0)

    with FakePeer(wrong_t) as peer:
        link = link_to(peer)
        with pytest.raises(ProtocolError, match=r"answered with the command of t = 0.5 s"):
            run_steps(link, 0.1, 1)
        link.close()


class EchoController(Block):
    """A controller slot block whose command u1 is the t of its last step."""

    INPUTS = CONTROLLER_INPUTS
    OUTPUTS = CONTROLLER_OUTPUTS

    def _step(self, t: float, h: float) -> None:
        self.y["u1"] = t

    def reset(self) -> None:
        """Nothing to reset."""


@pytest.mark.slow
def test_free_running_publishes_the_newest_command_and_its_age() -> None:
    """Paced to the wall clock against the peer answering 120 ms late: age ~ 0.12-0.13 s."""
    delay, h = 0.12, 0.01
    server = PeerServer("127.0.0.1", 0, controller_handler(EchoController, delay))
    thread = threading.Thread(target=server.serve, kwargs={"sessions": 1}, daemon=True)
    thread.start()
    link = LabviewLink(
        LinkParams(port=server.address[1], rate_hz=RATE, timeout_s=2.0, mode=FREE_RUNNING)
    )
    start = time.monotonic()
    rows = []
    for k in range(150):
        link.do_step(k * h, h)
        rows.append((link.y["u1"], link.y["age"]))
        time.sleep(max(0.0, start + (k + 1) * h - time.monotonic()))
    link.close()
    thread.join(10.0)
    fresh = [age for (u1, age), (u0, _) in zip(rows[1:], rows, strict=False) if u1 != u0]
    assert len(fresh) >= 10  # one new command per period once they flow
    assert all(0.11 <= age <= 0.2 for age in fresh), fresh
    assert rows[10][1] == -1.0  # nothing arrives before the delay


def test_listen_mode_serves_a_connecting_pc2() -> None:
    """PC 1 listens, PC 2 connects (LabVIEW's TCP Open Connection); equals the local block."""
    port = free_port()
    make = partial(COMPONENTS["OnOffController"].make, rate_hz=RATE)  # the link's rate
    reports = []

    def pc2() -> None:
        conn = connect_with_retry("127.0.0.1", port, 10.0)
        reports.append(ControllerSession(conn, make, initiator=True).run())

    thread = threading.Thread(target=pc2, daemon=True)
    thread.start()
    link = LabviewLink(LinkParams(port=port, listen=1, timeout_s=10.0, rate_hz=RATE))
    local = make()
    for k in range(20):
        for block in (link, local):
            block.u.update(theta_hat=0.02 * k, theta_ref=0.5)
            block.do_step(k * 0.1, 0.1)
        assert [link.y[f"u{j}"] for j in range(1, 5)] == [local.y[f"u{j}"] for j in range(1, 5)]
    assert local.y["u1"] > 0  # the schedule reached control
    link.close()
    thread.join(10.0)
    assert reports[0].answered == 20 and reports[0].ended == "bye"
