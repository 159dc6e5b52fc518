"""Message framing inside the LED bit stream: sync word, header, payload, CRC-32.

Bits are sent most significant bit first. A frame is::

    sync    16 bits   0xEB90 (the classic PCM telemetry frame sync: low autocorrelation)
    header  40 bits   version (4) | cell layout (2) | keying (2), sequence (16), length (16)
    hcrc    16 bits   CRC-16/XMODEM of the header (binascii.crc_hqx, initial value 0)
    payload length bytes
    crc     32 bits   CRC-32 (binascii.crc32) of header + payload

The header check rejects a false sync found inside noise or payload before its length field
is believed: without it one bogus length of 60000 bytes would swallow every message behind it.

A damaged sync word would otherwise lose its frame without a trace (the header and the CRCs
are only checked once a sync is found). Between frames the transmitter sends only 0 bits (the
WHOLE preamble and OOK trailing bit, zero padding to whole multi-cell symbols) and every frame
starts with the sync word, whose first bit is 1. So at a frame boundary, a 1 bit that does not
begin a sync word is a frame whose sync was damaged, and it is counted in ``frames_lost``.
"""

from __future__ import annotations

import binascii
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FORMAT_VERSION = 1
SYNC_WORD = 0xEB90
SYNC_BITS = 16
HEADER_BYTES = 5
MAX_PAYLOAD = 0xFFFF
OVERHEAD_BITS = SYNC_BITS + 8 * HEADER_BYTES + 16 + 32

Bits = npt.NDArray[np.uint8]


def to_bits(data: bytes) -> Bits:
    """Bytes to a 0/1 uint8 array, most significant bit first."""
    return np.unpackbits(np.frombuffer(data, dtype=np.uint8))


def frame_bits(layout_id: int, keying_id: int, seq: int, payload: bytes) -> Bits:
    """The bits of one frame carrying ``payload``."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"message of {len(payload)} bytes exceeds the {MAX_PAYLOAD}-byte maximum")
    header = bytes(
        [
            (FORMAT_VERSION << 4) | (layout_id << 2) | keying_id,
            (seq >> 8) & 0xFF,
            seq & 0xFF,
            len(payload) >> 8,
            len(payload) & 0xFF,
        ]
    )
    hcrc = binascii.crc_hqx(header, 0)
    crc = binascii.crc32(header + payload)
    raw = (
        SYNC_WORD.to_bytes(2, "big")
        + header
        + hcrc.to_bytes(2, "big")
        + payload
        + crc.to_bytes(4, "big")
    )
    return to_bits(raw)


_SYNC_PATTERN = bytes(to_bits(SYNC_WORD.to_bytes(2, "big")).tolist())
_HEAD_BITS = SYNC_BITS + 8 * HEADER_BYTES + 16


@dataclass
class ParserStats:
    """Counts kept by :class:`FrameParser` (see :class:`led_tx.pilot.DemodStats`)."""

    messages: int = 0
    crc_failures: int = 0
    bad_headers: int = 0
    frames_lost: int = 0
    seq_gaps: int = 0


@dataclass(frozen=True)
class Frame:
    """A frame whose CRC-32 checked."""

    seq: int
    payload: bytes


class FrameParser:
    """Finds frames in a bit stream; only frames with a good CRC-32 come out.

    ``expect`` sets the cell layout and keying the header must carry: a frame announcing
    another one is refused (counted in ``bad_headers``), because its bits were read with the
    wrong map.
    """

    def __init__(self, stats: ParserStats) -> None:
        self._buf = bytearray()
        self._total: int | None = None
        self._expect: tuple[int, int] | None = None
        self._last_seq: int | None = None
        # At a frame boundary: the next 1 bit must begin a sync word (see the module doc).
        # Off after a frame broken half-way or a bad header, whose remaining bits are already
        # accounted for, until the next frame ends or the caller says a new frame starts.
        self._armed = True
        self.stats = stats

    def expect(self, layout_id: int, keying_id: int) -> None:
        self._expect = (layout_id, keying_id)

    @property
    def in_frame(self) -> bool:
        """A sync word has been seen and its frame is still arriving."""
        return self._total is not None or self._buf.startswith(_SYNC_PATTERN)

    def abandon(self, at_boundary: bool = False) -> None:
        """Drop everything buffered (the stream broke); a frame in progress counts as lost.

        ``at_boundary``: the next bits start a new frame (a change of layout, an idle
        transmitter), so a damaged sync word in them is counted.
        """
        if self.in_frame:
            self.stats.frames_lost += 1
            self._armed = False
        if at_boundary:
            self._armed = True
        self._buf.clear()
        self._total = None

    def push(self, bits: Bits) -> list[Frame]:
        self._buf.extend(bits.tobytes())
        out: list[Frame] = []
        while True:
            if self._total is None:
                one = self._buf.find(1)
                if (
                    self._armed
                    and 0 <= one <= len(self._buf) - SYNC_BITS
                    and not self._buf.startswith(_SYNC_PATTERN, one)
                ):
                    self.stats.frames_lost += 1  # a frame whose sync word arrived damaged
                    self._armed = False
                at = self._buf.find(_SYNC_PATTERN)
                if at < 0:
                    # Keep a tail that may be the start of a sync word split across pushes.
                    del self._buf[: max(0, len(self._buf) - (SYNC_BITS - 1))]
                    return out
                del self._buf[:at]
                if len(self._buf) < _HEAD_BITS:
                    return out
                head = np.packbits(np.frombuffer(self._buf[:_HEAD_BITS], dtype=np.uint8))
                header = bytes(head[2 : 2 + HEADER_BYTES])
                hcrc = int.from_bytes(bytes(head[2 + HEADER_BYTES :]), "big")
                ids = ((header[0] >> 2) & 0x3, header[0] & 0x3)
                if (
                    binascii.crc_hqx(header, 0) != hcrc
                    or header[0] >> 4 != FORMAT_VERSION
                    or (self._expect is not None and ids != self._expect)
                ):
                    self.stats.bad_headers += 1
                    self._armed = False
                    del self._buf[:1]
                    continue
                length = (header[3] << 8) | header[4]
                self._total = _HEAD_BITS + 8 * length + 32
            if len(self._buf) < self._total:
                return out
            raw = np.packbits(np.frombuffer(self._buf[: self._total], dtype=np.uint8)).tobytes()
            del self._buf[: self._total]
            self._total = None
            self._armed = True
            header = raw[2 : 2 + HEADER_BYTES]
            payload = raw[_HEAD_BITS // 8 : -4]
            if binascii.crc32(header + payload) != int.from_bytes(raw[-4:], "big"):
                self.stats.crc_failures += 1
                continue
            seq = (header[1] << 8) | header[2]
            if self._last_seq is not None:
                gap = (seq - self._last_seq - 1) & 0xFFFF
                # A jump "backwards" is a restarted transmitter or a resent message, not a gap.
                if gap < 0x8000:
                    self.stats.seq_gaps += gap
            self._last_seq = seq
            self.stats.messages += 1
            out.append(Frame(seq, payload))
