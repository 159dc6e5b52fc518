"""The serial wire format: pure encode/decode, and the firmware's copy of it kept in step."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from led_tx import protocol as P
from led_tx.protocol import NakReason, PacketDecoder, PacketType

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware"


def _defines(path: Path) -> dict[str, int]:
    """Integer #defines of a firmware header, simple expressions of earlier ones included."""
    out: dict[str, int] = {}
    for name, expr in re.findall(
        r"^#define[ \t]+(\w+)[ \t]+(.+?)[ \t]*(?:/\*.*)?$", path.read_text(), re.M
    ):
        expr = re.sub(r"(?<=\d)U?L+\b", "", expr)
        try:
            out[name] = int(eval(expr, {"__builtins__": {}}, dict(out)))  # noqa: S307
        except Exception:
            continue
    return out


def test_firmware_header_matches_python_byte_for_byte() -> None:
    h = _defines(FIRMWARE / "src" / "protocol.h")
    assert h["PROTOCOL_VERSION"] == P.PROTOCOL_VERSION
    assert h["LED_COUNT"] == P.FIRMWARE_LED_COUNT
    assert h["MAX_PACKET_BYTES"] == P.MAX_PACKET_BYTES
    assert (h["TIMEOUT_MS_MIN"], h["TIMEOUT_MS_MAX"]) == P.TIMEOUT_MS_RANGE
    assert h["PACKET_IDLE_MS"] == P.PACKET_IDLE_MS
    c_types = {k[3:]: v for k, v in h.items() if k.startswith("PT_")}
    assert c_types == {t.name: t.value for t in PacketType}
    c_reasons = {k[4:]: v for k, v in h.items() if k.startswith("NAK_")}
    assert c_reasons == {r.name: r.value for r in NakReason}
    banner = P.Banner(1, (1, 0), 144, P.ResetCause(0), 1000, 2000)
    assert len(banner.to_payload()) == h["BANNER_PAYLOAD_BYTES"]
    assert len(P.FirmwareStats(0, 0, 0, 0).to_payload()) == h["STATS_PAYLOAD_BYTES"]


def test_firmware_baud_rate_matches_the_host() -> None:
    cfg = _defines(FIRMWARE / "src" / "config.h")
    assert cfg["BAUD"] == P.BAUD_RATE
    make = (FIRMWARE / "Makefile").read_text()
    assert re.search(r"^BAUD\s*\?=\s*(\d+)", make, re.M).group(1) == str(P.BAUD_RATE)  # type: ignore[union-attr]


def _crc_xmodem_reference(data: bytes) -> int:
    # the bitwise definition avr-libc documents for _crc_xmodem_update
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


@given(st.binary(max_size=500))
def test_crc_is_avr_libc_xmodem(data: bytes) -> None:
    assert P.crc16_xmodem(data) == _crc_xmodem_reference(data)


def test_crc_check_value() -> None:
    assert P.crc16_xmodem(b"123456789") == 0x31C3  # the catalogue's CRC-16/XMODEM check


def test_known_packet_bytes() -> None:
    # PING seq 7: body 01 07, CRC over it, then COBS with one block and the delimiter
    crc = P.crc16_xmodem(b"\x01\x07")
    assert P.encode_packet(PacketType.PING, 7) == bytes(
        [0x05, 0x01, 0x07, crc >> 8, crc & 0xFF, 0x00]
    )


@given(st.integers(0, 255), st.integers(0, 255), st.binary(max_size=P.MAX_PACKET_BYTES - 4))
def test_round_trip_and_no_zero_inside(ptype: int, seq: int, payload: bytes) -> None:
    wire = P.encode_packet(ptype, seq, payload)
    assert wire[-1] == 0 and 0 not in wire[:-1]
    assert P.decode_packet(wire[:-1]) == P.Packet(ptype, seq, payload)


@given(st.binary(min_size=1, max_size=60), st.data())
def test_any_single_bit_flip_is_refused(payload: bytes, data: st.DataObject) -> None:
    wire = bytearray(P.encode_packet(PacketType.FULL_FRAME, 3, payload)[:-1])
    i = data.draw(st.integers(0, len(wire) - 1))
    bit = data.draw(st.integers(0, 7))
    wire[i] ^= 1 << bit
    dec = PacketDecoder()
    # a flipped bit can make a 0x00 (splitting the frame): whatever comes out is not accepted
    assert dec.feed(bytes(wire) + b"\x00") == []
    assert dec.corrupt >= 1


def test_oversized_packet_is_refused_with_the_limit() -> None:
    with pytest.raises(ValueError, match="exceeds the firmware's 436-byte buffer"):
        P.encode_packet(PacketType.FULL_FRAME, 0, bytes(433))
    with pytest.raises(ValueError, match="sequence number 256"):
        P.encode_packet(PacketType.PING, 256)


@given(st.lists(st.binary(max_size=40), max_size=8), st.data())
def test_decoder_splits_a_stream_in_any_chunking(
    payloads: list[bytes], data: st.DataObject
) -> None:
    stream = b"".join(P.encode_packet(PacketType.ACK, i, p) for i, p in enumerate(payloads))
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=6)))
    dec = PacketDecoder()
    got: list[P.Packet] = []
    prev = 0
    for c in [*cuts, len(stream)]:
        got += dec.feed(stream[prev:c])
        prev = c
    assert [(p.seq, p.payload) for p in got] == list(enumerate(payloads))
    assert dec.corrupt == 0


def test_decoder_drops_and_counts_garbage_between_packets() -> None:
    dec = PacketDecoder()
    good = P.encode_packet(PacketType.ACK, 1, b"\xff")
    got = dec.feed(b"\x03garbage\x00" + good + b"\x02\x00")
    assert [p.seq for p in got] == [1]
    assert dec.corrupt == 2
    assert dec.last_error is not None


def test_full_frame_payload_is_rgb_in_chain_order() -> None:
    frame = np.arange(432, dtype=np.int64).reshape(144, 3) % 256
    assert P.full_frame_payload(frame.astype(np.uint8)) == bytes(frame.reshape(-1).tolist())
    with pytest.raises(ValueError, match=r"shape \(12, 12, 3\), expected \(144, 3\)"):
        P.full_frame_payload(np.zeros((12, 12, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="0..255"):
        P.full_frame_payload(np.full((144, 3), 300))


def test_compact_payload_layout() -> None:
    idx = np.zeros(144, dtype=np.int64)
    idx[0] = 1
    idx[9] = 1
    p = P.compact_payload(idx, [(0, 0, 0), (255, 0, 0)])
    assert p[0] == 1  # bits per LED
    assert p[1:7] == bytes([0, 0, 0, 255, 0, 0])
    assert p[7:] == bytes([0x80, 0x40]) + bytes(16)
    assert len(p) == 1 + 6 + 18

    idx4 = np.arange(144) % 3
    p = P.compact_payload(idx4, [(1, 2, 3), (4, 5, 6), (7, 8, 9)])
    assert p[0] == 2 and len(p) == 1 + 12 + 36
    assert p[1 + 9 : 1 + 12] == bytes(3)  # the unused fourth colour is black
    assert p[13] == 0b00011000  # indices 0, 1, 2, 0 at two bits each

    p = P.compact_payload(np.arange(144) % 16, [(i, i, i) for i in range(16)])
    assert p[0] == 4 and len(p) == 1 + 48 + 72 and p[49] == 0x01


def test_compact_payload_errors_name_the_value() -> None:
    with pytest.raises(
        ValueError, match="palette has 17 colours; a compact frame holds at most 16"
    ):
        P.compact_payload(np.zeros(144, dtype=int), [(0, 0, 0)] * 17)
    with pytest.raises(ValueError, match=r"palette index 2 outside 0..1"):
        P.compact_payload(np.full(144, 2), [(0, 0, 0), (1, 1, 1)])
    with pytest.raises(ValueError, match="143 indices, expected 144"):
        P.compact_payload(np.zeros(143, dtype=int), [(0, 0, 0)])
    with pytest.raises(ValueError, match="not an"):
        P.compact_payload(np.zeros(144, dtype=int), [(0, 0, 256)])


def test_replies_parse_and_bad_ones_are_refused() -> None:
    banner = P.Banner(1, (1, 0), 144, P.ResetCause.WATCHDOG, 1000, 2000)
    assert P.parse_reply(P.Packet(PacketType.BANNER, 0, banner.to_payload())) == banner
    assert P.parse_reply(P.Packet(PacketType.ACK, 5, b"\x80")) == P.Ack(5, 0x80)
    assert P.parse_reply(P.Packet(PacketType.NAK, 5, b"\x01")) == P.Nak(5, NakReason.CRC)
    assert P.parse_reply(P.Packet(PacketType.NAK, 5, b"\x63")) == P.Nak(5, 0x63)
    with pytest.raises(P.DecodeError, match="unknown reply type 0x10"):
        P.parse_reply(P.Packet(PacketType.FULL_FRAME, 0, b""))
    with pytest.raises(P.DecodeError, match="ACK payload of 0 bytes"):
        P.parse_reply(P.Packet(PacketType.ACK, 0, b""))


def test_scale_channels_is_the_firmwares_rule() -> None:
    v = np.array([0, 1, 16, 128, 254, 255], dtype=np.uint8)
    assert P.scale_channels(v, 255).tolist() == v.tolist()  # 255: as sent, and only 255
    assert P.scale_channels(v, 254).tolist() == [0, 0, 15, 127, 253, 254]
    assert P.scale_channels(v, 53).tolist() == [0, 0, 3, 27, 53, 53]
    assert not P.scale_channels(v, 0).any()
    with pytest.raises(ValueError, match="applied scale 256 is not a byte"):
        P.scale_channels(v, 256)
