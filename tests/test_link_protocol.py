"""The link's wire protocol: byte layout (and the dumps in docs/labview.md), decoding, hello checks."""

from __future__ import annotations

import math
import re
import socket
import struct
from pathlib import Path

import pytest

from capsule_cosim.components.labview import LinkParams
from capsule_cosim.components.link import (
    BYE,
    COMMAND,
    COMMAND_FIELDS,
    ERROR,
    ESTIMATE,
    ESTIMATE_FIELDS,
    HELLO,
    PC1,
    PC2,
    PROTOCOL_VERSION,
    Connection,
    Hello,
    LinkError,
    PeerGoneError,
    ProtocolError,
    check_hello,
    decode_payload,
    encode_bye,
    encode_error,
    encode_hello,
    encode_values,
    frame,
    handshake,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "labview.md"

EXAMPLE_ESTIMATE = (
    1.5,
    0.5,
    -0.25,
    0.0625,
    0.0009765625,
    3.0,
    math.radians(30.0),
    0.75,
    0,
    0.75,
    0,
)
EXAMPLE_COMMAND = (1.5, 0.8, 0.0, 0.8, 0.0)


def hexdump(data: bytes) -> str:
    """``hexdump -C`` layout without line compression (and without the final offset)."""
    lines = []
    for off in range(0, len(data), 16):
        chunk = data[off : off + 16]
        hexes = (
            " ".join(f"{b:02x}" for b in chunk[:8]) + "  " + " ".join(f"{b:02x}" for b in chunk[8:])
        )
        text = "".join(chr(b) if 32 <= b < 127 else "." for b in chunk)
        lines.append(f"{off:08x}  {hexes:<48}  |{text}|")
    return "\n".join(lines)


def doc_dumps() -> list[bytes]:
    """The bytes of every hex dump block in docs/labview.md, in order."""
    out = []
    for block in re.findall(r"```\n(0{8}  .*?)\n```", DOC.read_text(), flags=re.S):
        data = bytearray()
        for line in block.splitlines():
            data += bytes.fromhex(line[10:58])
        out.append(bytes(data))
    return out


def test_doc_dumps_are_the_implementations_bytes() -> None:
    hello, estimate, command = doc_dumps()
    assert hello == encode_hello(Hello(PROTOCOL_VERSION, PC1, 10.0))
    assert estimate == encode_values(ESTIMATE, EXAMPLE_ESTIMATE)
    assert command == encode_values(COMMAND, EXAMPLE_COMMAND)
    text = DOC.read_text()
    for data in (hello, estimate, command):
        assert hexdump(data) in text  # the ASCII column too
    assert decode_payload(estimate[4:]).values == pytest.approx(EXAMPLE_ESTIMATE, abs=0, rel=0)


def test_frame_layout_is_labview_flatten() -> None:
    """I32 big-endian count, I32 kind, big-endian float64 fields."""
    data = encode_values(COMMAND, EXAMPLE_COMMAND)
    (n,) = struct.unpack(">i", data[:4])
    assert n == len(data) - 4 == 4 + 8 * len(COMMAND_FIELDS)
    assert struct.unpack(">i5d", data[4:]) == (COMMAND, *EXAMPLE_COMMAND)
    assert frame(b"abc") == b"\x00\x00\x00\x03abc"
    assert encode_bye() == b"\x00\x00\x00\x04\x00\x00\x00\x05"


@pytest.mark.parametrize(
    "data",
    [
        encode_values(ESTIMATE, EXAMPLE_ESTIMATE),
        encode_values(COMMAND, EXAMPLE_COMMAND),
        encode_hello(Hello(PROTOCOL_VERSION, PC2, 0.0)),
        encode_error("100% wrong"),
        encode_bye(),
    ],
)
def test_decode_inverts_encode(data: bytes) -> None:
    msg = decode_payload(data[4:])
    kind = struct.unpack(">i", data[4:8])[0]
    assert msg.kind == kind
    if kind == ESTIMATE:
        assert msg.values == tuple(float(v) for v in EXAMPLE_ESTIMATE)
    elif kind == COMMAND:
        assert msg.values == EXAMPLE_COMMAND
    elif kind == HELLO:
        assert msg.hello == Hello(PROTOCOL_VERSION, PC2, 0.0, ESTIMATE_FIELDS, COMMAND_FIELDS)
    elif kind == ERROR:
        assert msg.text == "100% wrong"
    else:
        assert kind == BYE


@pytest.mark.parametrize(
    ("payload", "needle"),
    [
        (struct.pack(">i4d", COMMAND, 1.0, 0.0, 0.0, 0.0), "wrong field count"),
        (struct.pack(">i12d", ESTIMATE, *range(12)), "expected 11 fields"),
        (struct.pack(">i", 77), "unknown message kind 77"),
        (b"\x00\x00", "no message kind"),
        (struct.pack(">iiidi", HELLO, 1, 1, 10.0, 99), "does not fit"),
        (struct.pack(">ii", BYE, 0), "malformed bye"),
    ],
)
def test_bad_payloads_are_protocol_errors(payload: bytes, needle: str) -> None:
    with pytest.raises(ProtocolError, match=needle):
        decode_payload(payload)


def pair() -> tuple[Connection, socket.socket]:
    a, b = socket.socketpair()
    return Connection(a, "test:1"), b


def test_connection_reads_split_and_joined_frames() -> None:
    conn, other = pair()
    try:
        data = encode_values(COMMAND, EXAMPLE_COMMAND) + encode_bye()
        other.sendall(data[:7])
        assert conn.receive(0.0) is None  # incomplete: poll returns nothing
        other.sendall(data[7:])
        assert conn.receive(1.0).values == EXAMPLE_COMMAND
        assert conn.receive(0.0).kind == BYE
        other.close()
        with pytest.raises(PeerGoneError, match="test:1 closed the connection"):
            conn.receive(1.0)
    finally:
        conn.close()


def test_garbage_is_caught_by_the_frame_length() -> None:
    conn, other = pair()
    try:
        other.sendall(b"HTTP/1.1 200 OK\r\n")
        with pytest.raises(ProtocolError, match=r"garbage from the peer at test:1: frame length"):
            conn.receive(1.0)
    finally:
        conn.close()
        other.close()


def test_receive_times_out() -> None:
    conn, other = pair()
    try:
        assert conn.receive(0.05) is None
    finally:
        conn.close()
        other.close()


OWN = Hello(PROTOCOL_VERSION, PC1, 10.0)


@pytest.mark.parametrize(
    ("other", "needle"),
    [
        (Hello(2, PC2, 0.0), "speaks protocol version 2; this end speaks 1"),
        (Hello(1, PC1, 10.0), "announces role 1"),
        (
            Hello(1, PC2, 0.0, command_fields=("t", "u1", "u2")),
            "expects command fields t,u1,u2 (3)",
        ),
        (Hello(1, PC2, 0.0, estimate_fields=ESTIMATE_FIELDS[:6]), "expects estimate fields"),
        (Hello(1, PC2, 8.0), "PC 2 runs at 8.0 Hz but PC 1 exchanges at 10.0 Hz"),
    ],
)
def test_hello_mismatch_names_the_difference(other: Hello, needle: str) -> None:
    with pytest.raises(LinkError, match=re.escape(needle)):
        check_hello(OWN, other, "h:1")


def test_matching_hellos_pass_and_a_stated_rate_must_match() -> None:
    """A peer that states no rate (0) matches any rate; one that states a rate must state ours."""
    for own, other in (
        (OWN, Hello(1, PC2, 0.0)),
        (OWN, Hello(1, PC2, 10.0)),
        (Hello(1, PC2, 0.0), OWN),
    ):
        assert check_hello(own, other, "h:1") is None
    with pytest.raises(LinkError, match=re.escape("runs at 9.5 Hz")):
        check_hello(OWN, Hello(1, PC2, 9.5), "h:1")


@pytest.mark.parametrize(
    ("other", "prefix", "reason"),
    [
        (Hello(2, PC2, 0.0), "peer at h:1 ", "speaks protocol version 2; this end speaks 1"),
        (Hello(1, PC2, 8.0), "peer at h:1: ", "PC 2 runs at 8.0 Hz but PC 1 exchanges at 10.0 Hz"),
    ],
)
def test_the_accepting_end_tells_the_peer_what_is_wrong(
    other: Hello, prefix: str, reason: str
) -> None:
    """The peer gets the reason without its own address; this end's error names it."""
    a, b = socket.socketpair()
    accepting, peer = Connection(a, "h:1"), Connection(b, "h:2")
    try:
        peer.send(encode_hello(other), 1.0)
        with pytest.raises(LinkError, match=re.escape(prefix + reason)):
            handshake(accepting, OWN, initiator=False, timeout=1.0)
        msg = peer.receive(1.0)
        assert msg is not None and msg.kind == ERROR and msg.text == reason
    finally:
        accepting.close()
        peer.close()


def test_link_parameters() -> None:
    assert LinkParams().host == "127.0.0.1"
    assert LinkParams(host1=192, host2=168, host3=1, host4=20).host == "192.168.1.20"
    for bad in ({"port": 0}, {"host1": 256}, {"mode": 2}, {"timeout_s": 0.0}, {"rate_hz": -1.0}):
        with pytest.raises(ValueError, match="out of range"):
            LinkParams(**bad)  # type: ignore[arg-type]
