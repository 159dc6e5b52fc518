"""Wire format between the companion computer and the Arduino UNO LED firmware (pure, versioned).

This module is the one place of the serial packet format; ``firmware/src/protocol.h`` mirrors it
and ``tests/led/test_protocol.py`` holds the two together byte for byte.

A packet on the wire is ``COBS(type, seq, payload..., crc_hi, crc_lo) 0x00``: COBS framing (so
``0x00`` only ever appears as the delimiter), one type byte, one sequence byte, the payload, and
CRC-16/XMODEM (polynomial 0x1021, initial value 0, big-endian) over type, seq and payload.

Flow control (why the host can never overrun the UNO): the UNO's UART holds a single byte and
writing WS2812 data needs interrupts off for about 4.3 ms, so the host keeps at most one packet
in flight. Every packet from the host gets exactly one reply: ``ACK`` or ``NAK`` (or ``STATS``),
at its delimiter, or, if the line stays quiet for :data:`PACKET_IDLE_MS` before the delimiter
comes, a ``NAK`` then (``INCOMPLETE``, or ``OVERFLOW``/``FRAMING`` if bytes were lost). A
delimiter with nothing before it is not a packet and gets no reply. The ``ACK`` of a frame is
sent only after the frame has been clocked out, when the UNO listens again; the firmware itself
holds the next frame back until the 280 us latch has passed.
"""

from __future__ import annotations

import binascii
import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from cobs import cobs

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

__all__ = [
    "BAUD_RATE",
    "BRIGHTNESS_MAX",
    "COMPACT_BITS_PER_LED",
    "FIRMWARE_LED_COUNT",
    "MAX_PACKET_BYTES",
    "PACKET_IDLE_MS",
    "PROTOCOL_VERSION",
    "TIMEOUT_MS_RANGE",
    "Ack",
    "Banner",
    "DecodeError",
    "FirmwareStats",
    "Nak",
    "NakReason",
    "Packet",
    "PacketType",
    "PacketDecoder",
    "Reply",
    "ResetCause",
    "compact_payload",
    "crc16_xmodem",
    "decode_packet",
    "encode_packet",
    "full_frame_payload",
    "parse_reply",
    "scale_channels",
]

#: Bumped on every incompatible change; the firmware reports its own in the ready banner.
PROTOCOL_VERSION = 1
#: 1 Mbaud: exact at 16 MHz with U2X (UBRR0 = 1); see docs/led_tx.md for why not 2 Mbaud.
BAUD_RATE = 1_000_000
#: LEDs on the chain the firmware is built for (9 panels of 4x4).
FIRMWARE_LED_COUNT = 144
#: Largest decoded packet the firmware accepts: type, seq, a full frame, CRC.
MAX_PACKET_BYTES = 2 + 3 * FIRMWARE_LED_COUNT + 2
#: Bits per LED a compact frame may use (palette of 2, 4 or 16 colours).
COMPACT_BITS_PER_LED = (1, 2, 4)
BRIGHTNESS_MAX = 255
#: Allowed silence timeout (ms) after which the firmware turns all LEDs off.
TIMEOUT_MS_RANGE = (10, 60_000)
#: A packet still without its delimiter when the line has been quiet this long (ms) is NAKed
#: and dropped: a host must not pause this long inside a packet.
PACKET_IDLE_MS = 2


class PacketType(enum.IntEnum):
    # host -> Arduino
    PING = 0x01
    STATS_REQUEST = 0x02
    FULL_FRAME = 0x10
    COMPACT_FRAME = 0x11
    BRIGHTNESS = 0x12
    TIMEOUT = 0x13
    # Arduino -> host
    BANNER = 0x80
    ACK = 0x81
    NAK = 0x82
    STATS = 0x83


class NakReason(enum.IntEnum):
    CRC = 1
    LENGTH = 2
    OVERFLOW = 3  # packet longer than the buffer, or a byte lost in the UART (DOR)
    UNKNOWN_TYPE = 4
    FRAMING = 5  # bad COBS code, or a UART framing error
    BAD_VALUE = 6  # a field outside its range (bits per LED, timeout)
    INCOMPLETE = 7  # no delimiter before PACKET_IDLE_MS of quiet line, no byte lost


class ResetCause(enum.IntFlag):
    """MCUSR bits the firmware reports in its banner."""

    POWER_ON = 0x01
    EXTERNAL = 0x02
    BROWN_OUT = 0x04
    WATCHDOG = 0x08


class DecodeError(ValueError):
    """A packet that cannot be decoded: bad COBS, too short, or a CRC mismatch."""


def crc16_xmodem(data: bytes) -> int:
    """CRC-16/XMODEM, the same as avr-libc's ``_crc_xmodem_update`` starting from 0."""
    return binascii.crc_hqx(data, 0)


@dataclass(frozen=True, slots=True)
class Packet:
    type: int
    seq: int
    payload: bytes = b""


def encode_packet(ptype: int, seq: int, payload: bytes = b"") -> bytes:
    """One packet as it goes on the wire, delimiter included."""
    if not 0 <= ptype <= 0xFF:
        raise ValueError(f"packet type {ptype!r} is not a byte (0..255)")
    if not 0 <= seq <= 0xFF:
        raise ValueError(f"sequence number {seq!r} is not a byte (0..255)")
    body = bytes((ptype, seq)) + payload
    if len(body) + 2 > MAX_PACKET_BYTES:
        raise ValueError(
            f"packet of {len(body) + 2} bytes exceeds the firmware's {MAX_PACKET_BYTES}-byte buffer"
        )
    crc = crc16_xmodem(body)
    return bytes(cobs.encode(body + crc.to_bytes(2, "big"))) + b"\x00"


def decode_packet(frame: bytes) -> Packet:
    """Decode one COBS frame (without its 0x00 delimiter) and check its CRC."""
    try:
        raw = cobs.decode(frame)
    except cobs.DecodeError as exc:
        raise DecodeError(f"bad COBS framing: {exc}") from exc
    if len(raw) < 4:
        raise DecodeError(f"packet of {len(raw)} bytes is shorter than the 4-byte minimum")
    if crc16_xmodem(raw) != 0:  # XMODEM over data + big-endian CRC leaves residue 0
        got = int.from_bytes(raw[-2:], "big")
        raise DecodeError(f"CRC mismatch: packet says 0x{got:04x}, data gives "
                          f"0x{crc16_xmodem(raw[:-2]):04x}")
    return Packet(raw[0], raw[1], bytes(raw[2:-2]))


class PacketDecoder:
    """Splits a byte stream into packets; corrupt ones are counted, never returned."""

    def __init__(self, max_frame: int = 2 * MAX_PACKET_BYTES) -> None:
        self._buf = bytearray()
        self._max = max_frame
        self.corrupt = 0
        self.last_error: str | None = None

    def feed(self, data: bytes) -> list[Packet]:
        out: list[Packet] = []
        for chunk_end in _split_keep(data):
            self._buf += chunk_end[0]
            if not chunk_end[1]:
                break
            frame = bytes(self._buf)
            self._buf.clear()
            if not frame:
                continue  # back-to-back delimiters: nothing between them
            try:
                out.append(decode_packet(frame))
            except DecodeError as exc:
                self.corrupt += 1
                self.last_error = str(exc)
        if len(self._buf) > self._max:
            self.corrupt += 1
            self.last_error = f"no delimiter within {self._max} bytes"
            self._buf.clear()
        return out


def _split_keep(data: bytes) -> list[tuple[bytes, bool]]:
    parts = data.split(b"\x00")
    return [(p, i < len(parts) - 1) for i, p in enumerate(parts)]


def _rgb_bytes(chain_rgb: object, led_count: int) -> bytes:
    import numpy as np

    arr = np.asarray(chain_rgb)
    if arr.shape != (led_count, 3):
        raise ValueError(
            f"frame has shape {arr.shape}, expected ({led_count}, 3) RGB in chain order"
        )
    if arr.dtype != np.uint8:
        if not np.issubdtype(arr.dtype, np.integer) or arr.min() < 0 or arr.max() > 255:
            raise ValueError("frame values must be integers 0..255 (uint8)")
        arr = arr.astype(np.uint8)
    return arr.tobytes()


def full_frame_payload(chain_rgb: object, led_count: int = FIRMWARE_LED_COUNT) -> bytes:
    """Payload of a FULL_FRAME: R, G, B per LED in chain order (the firmware sends GRB)."""
    return _rgb_bytes(chain_rgb, led_count)


def compact_payload(
    indices: Sequence[int] | object,
    palette: Sequence[tuple[int, int, int]],
    led_count: int = FIRMWARE_LED_COUNT,
) -> bytes:
    """Payload of a COMPACT_FRAME: ``bpl``, a palette of ``2**bpl`` RGB colours, then the palette
    index of each LED packed most significant bit first.

    ``bpl`` is the smallest of 1, 2, 4 bits that holds the palette; unused palette entries are
    sent as black.
    """
    import numpy as np

    idx = np.asarray(indices).reshape(-1)
    if idx.shape != (led_count,):
        raise ValueError(f"compact frame has {idx.size} indices, expected {led_count}")
    if len(palette) == 0:
        raise ValueError("palette is empty; give 1 to 16 colours")
    bpl = next((b for b in COMPACT_BITS_PER_LED if len(palette) <= 1 << b), None)
    if bpl is None:
        raise ValueError(f"palette has {len(palette)} colours; a compact frame holds at most 16")
    if idx.size and (idx.min() < 0 or idx.max() >= len(palette)):
        raise ValueError(
            f"palette index {int(idx.max()) if idx.max() >= len(palette) else int(idx.min())} "
            f"outside 0..{len(palette) - 1}"
        )
    pal = bytearray()
    for colour in list(palette) + [(0, 0, 0)] * ((1 << bpl) - len(palette)):
        if len(colour) != 3 or any(not 0 <= int(c) <= 255 for c in colour):
            raise ValueError(f"palette colour {colour!r} is not an (r, g, b) of 0..255")
        pal += bytes(int(c) for c in colour)
    bits = np.unpackbits(idx.astype(np.uint8)[:, None], axis=1)[:, 8 - bpl:]
    packed = np.packbits(bits.reshape(-1)).tobytes()
    return bytes((bpl,)) + bytes(pal) + packed


@dataclass(frozen=True, slots=True)
class Banner:
    """The ready banner the firmware sends after every reset."""

    protocol_version: int
    firmware_version: tuple[int, int]
    led_count: int
    reset_cause: ResetCause
    timeout_ms: int
    budget_ma: int

    @classmethod
    def from_payload(cls, payload: bytes) -> Banner:
        if len(payload) != 10:
            raise DecodeError(f"banner payload of {len(payload)} bytes, expected 10")
        return cls(
            protocol_version=payload[0],
            firmware_version=(payload[1], payload[2]),
            led_count=int.from_bytes(payload[3:5], "big"),
            reset_cause=ResetCause(payload[5] & 0x0F),
            timeout_ms=int.from_bytes(payload[6:8], "big"),
            budget_ma=int.from_bytes(payload[8:10], "big"),
        )

    def to_payload(self) -> bytes:
        return (
            bytes((self.protocol_version, *self.firmware_version))
            + self.led_count.to_bytes(2, "big")
            + bytes((int(self.reset_cause),))
            + self.timeout_ms.to_bytes(2, "big")
            + self.budget_ma.to_bytes(2, "big")
        )


@dataclass(frozen=True, slots=True)
class Ack:
    seq: int
    #: For a frame, the scale n the firmware applied: every channel v was shown as
    #: ``(v * (n + 1)) >> 8`` (:func:`scale_channels`), so 255 means exactly "shown as sent".
    #: n is the brightness setting, or lower when the firmware's own current cap dimmed the
    #: frame. PING and BRIGHTNESS report the brightness setting, TIMEOUT 255.
    applied_scale: int


def scale_channels(chain_rgb: npt.ArrayLike, applied_scale: int) -> npt.NDArray[np.uint8]:
    """What the firmware shows for channels ``chain_rgb`` (uint8) ACKed with ``applied_scale``."""
    import numpy as np

    if not 0 <= applied_scale <= 255:
        raise ValueError(f"applied scale {applied_scale!r} is not a byte (0..255)")
    arr = np.asarray(chain_rgb, dtype=np.uint8)
    return ((arr.astype(np.uint16) * (applied_scale + 1)) >> 8).astype(np.uint8)


@dataclass(frozen=True, slots=True)
class Nak:
    seq: int
    reason: NakReason | int


@dataclass(frozen=True, slots=True)
class FirmwareStats:
    frames_shown: int
    naks: int
    uart_errors: int
    timeouts: int

    @classmethod
    def from_payload(cls, payload: bytes) -> FirmwareStats:
        if len(payload) != 10:
            raise DecodeError(f"stats payload of {len(payload)} bytes, expected 10")
        return cls(
            frames_shown=int.from_bytes(payload[0:4], "big"),
            naks=int.from_bytes(payload[4:6], "big"),
            uart_errors=int.from_bytes(payload[6:8], "big"),
            timeouts=int.from_bytes(payload[8:10], "big"),
        )

    def to_payload(self) -> bytes:
        return (
            self.frames_shown.to_bytes(4, "big")
            + self.naks.to_bytes(2, "big")
            + self.uart_errors.to_bytes(2, "big")
            + self.timeouts.to_bytes(2, "big")
        )


Reply = Banner | Ack | Nak | FirmwareStats


def parse_reply(packet: Packet) -> Reply:
    """Turn a packet from the Arduino into its typed reply; unknown types raise DecodeError."""
    if packet.type == PacketType.BANNER:
        return Banner.from_payload(packet.payload)
    if packet.type == PacketType.ACK:
        if len(packet.payload) != 1:
            raise DecodeError(f"ACK payload of {len(packet.payload)} bytes, expected 1")
        return Ack(packet.seq, packet.payload[0])
    if packet.type == PacketType.NAK:
        if len(packet.payload) != 1:
            raise DecodeError(f"NAK payload of {len(packet.payload)} bytes, expected 1")
        code = packet.payload[0]
        reason: NakReason | int = NakReason(code) if code in NakReason._value2member_map_ else code
        return Nak(packet.seq, reason)
    if packet.type == PacketType.STATS:
        return FirmwareStats.from_payload(packet.payload)
    raise DecodeError(f"unknown reply type 0x{packet.type:02x} from the Arduino")
