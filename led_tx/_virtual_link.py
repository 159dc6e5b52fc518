"""In-process virtual backend of :class:`LedLink`: a model of the UNO firmware for tests.

It speaks the same protocol as ``firmware/`` (it uses :mod:`led_tx.protocol`) and keeps the
firmware's timing where the driver depends on it:

- bytes arrive at wire speed (10 bit times per byte at the configured baud rate);
- a frame is clocked out for ``24 * 1.25 us`` per LED with interrupts off, and any byte that
  arrives meanwhile is lost, as on the real UNO (the next packet is then NAKed);
- the ACK of a frame comes only after it is clocked out; the next frame waits for the latch;
- a packet still without its delimiter after ``PACKET_IDLE_MS`` of quiet line is NAKed
  (``INCOMPLETE``, or ``OVERFLOW`` if bytes were lost) and dropped; a bare delimiter gets no
  reply;
- opening the link resets it: ready banner after ``boot_s``.

Where it differs from the firmware: time is the event loop's clock scaled by ``time_scale``
(1.0 = real time), CPU time of the firmware is not modelled, and line errors happen only when
injected with :meth:`VirtualUno.corrupt_next`. The firmware itself is tested in simavr.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from led_tx._link import LedLink, LinkClosedError, LinkError
from led_tx.protocol import (
    BAUD_RATE,
    COMPACT_BITS_PER_LED,
    FIRMWARE_LED_COUNT,
    MAX_PACKET_BYTES,
    PACKET_IDLE_MS,
    PROTOCOL_VERSION,
    TIMEOUT_MS_RANGE,
    Banner,
    DecodeError,
    FirmwareStats,
    NakReason,
    PacketType,
    ResetCause,
    decode_packet,
    encode_packet,
    scale_channels,
)

__all__ = ["VirtualLink", "VirtualUno"]

_BIT_S = 1.25e-6
_LATCH_S = 280e-6


@dataclass
class VirtualUno:
    """The modelled controller; inspect :attr:`shown` (RGB frames in chain order) in tests."""

    led_count: int = FIRMWARE_LED_COUNT
    baudrate: int = BAUD_RATE
    boot_s: float = 0.01
    time_scale: float = 1.0
    budget_ma: int = 2000
    timeout_ms: int = 1000
    shown: list[npt.NDArray[np.uint8]] = field(default_factory=list)
    lost_bytes: int = 0
    naks: int = 0
    resets: int = 0
    brightness: int = 255
    _busy_until: float = 0.0
    _last_arrival: float = 0.0
    _rx: bytearray = field(default_factory=bytearray)
    _overrun: bool = False
    _corrupt: int = 0
    _unplugged: bool = False

    def corrupt_next(self, count: int = 1) -> None:
        """Flip a bit in each of the next ``count`` packets, as a line error would."""
        self._corrupt += count

    def unplug(self) -> None:
        """The USB cable is pulled: the link fails until it is reopened."""
        self._unplugged = True

    @property
    def frame_s(self) -> float:
        return self.led_count * 24 * _BIT_S

    def _banner(self) -> bytes:
        banner = Banner(PROTOCOL_VERSION, (1, 1), self.led_count, ResetCause.EXTERNAL,
                        self.timeout_ms, self.budget_ma)
        return encode_packet(PacketType.BANNER, 0, banner.to_payload())

    def _show(self, rgb: npt.NDArray[np.uint8], scale: int) -> None:
        self.shown.append(scale_channels(rgb, scale))

    def _scale_for(self, rgb: npt.NDArray[np.uint8]) -> int:
        """The firmware's frame_scale: the brightness, or lower to keep within the budget."""
        total = int(rgb.astype(np.uint32).sum())
        n = self.brightness
        limit = (self.budget_ma - self.led_count) * 255 // 20
        if (total * (n + 1)) >> 8 > limit:
            s = (limit << 8) // total
            n = max(s, 1) - 1
        return n

    def cut_off(self, raw_frame: bytes) -> bytes:
        """Reply to a packet the line went quiet in, before its delimiter."""
        if self._overrun:
            self._overrun = False
            return self._nak(0, NakReason.OVERFLOW)
        decoded = _cobs_prefix(raw_frame)
        if len(decoded) > MAX_PACKET_BYTES:
            return self._nak(decoded[1], NakReason.OVERFLOW)
        return self._nak(decoded[1] if len(decoded) > 1 else 0, NakReason.INCOMPLETE)

    def handle(self, raw_frame: bytes) -> tuple[bytes, bool]:  # noqa: C901 - one branch per firmware reply, as in firmware/ (the twin it mirrors)
        """Reply to one received COBS frame; the flag says whether LEDs were updated."""
        if self._overrun:
            self._overrun = False
            return self._nak(0, NakReason.OVERFLOW), False
        if self._corrupt and raw_frame:
            self._corrupt -= 1
            raw_frame = raw_frame[:-1] + bytes([raw_frame[-1] ^ 0x04 or 1])
        if len(raw_frame) > MAX_PACKET_BYTES + 3:
            return self._nak(0, NakReason.OVERFLOW), False
        try:
            pkt = decode_packet(raw_frame)
        except DecodeError as exc:
            reason = NakReason.CRC if "CRC" in str(exc) else (
                NakReason.LENGTH if "shorter" in str(exc) else NakReason.FRAMING)
            return self._nak(raw_frame[1] if len(raw_frame) > 1 else 0, reason), False
        p, seq = pkt.payload, pkt.seq
        if pkt.type == PacketType.FULL_FRAME:
            if len(p) != 3 * self.led_count:
                return self._nak(seq, NakReason.LENGTH), False
            rgb = np.frombuffer(p, dtype=np.uint8).reshape(-1, 3)
            scale = self._scale_for(rgb)
            self._show(rgb, scale)
            return encode_packet(PacketType.ACK, seq, bytes((scale,))), True
        if pkt.type == PacketType.COMPACT_FRAME:
            if not p or p[0] not in COMPACT_BITS_PER_LED:
                return self._nak(seq, NakReason.BAD_VALUE if p else NakReason.LENGTH), False
            bpl = p[0]
            colours = 1 << bpl
            if len(p) != 1 + 3 * colours + (self.led_count * bpl + 7) // 8:
                return self._nak(seq, NakReason.LENGTH), False
            pal = np.frombuffer(p[1:1 + 3 * colours], dtype=np.uint8).reshape(-1, 3)
            flat = np.unpackbits(np.frombuffer(p[1 + 3 * colours:], dtype=np.uint8))
            bits = flat[: self.led_count * bpl].reshape(-1, bpl)
            idx = bits.dot(1 << np.arange(bpl - 1, -1, -1))
            rgb = pal[idx]
            scale = self._scale_for(rgb)
            self._show(rgb, scale)
            return encode_packet(PacketType.ACK, seq, bytes((scale,))), True
        if pkt.type == PacketType.BRIGHTNESS and len(p) == 1:
            self.brightness = p[0]
            return encode_packet(PacketType.ACK, seq, p), False
        if pkt.type == PacketType.TIMEOUT and len(p) == 2:
            ms = int.from_bytes(p, "big")
            if not TIMEOUT_MS_RANGE[0] <= ms <= TIMEOUT_MS_RANGE[1]:
                return self._nak(seq, NakReason.BAD_VALUE), False
            self.timeout_ms = ms
            return encode_packet(PacketType.ACK, seq, b"\xff"), False
        if pkt.type == PacketType.PING and not p:
            return encode_packet(PacketType.ACK, seq, bytes((self.brightness,))), False
        if pkt.type == PacketType.STATS_REQUEST and not p:
            st = FirmwareStats(len(self.shown), self.naks, 0, 0)
            return encode_packet(PacketType.STATS, seq, st.to_payload()), False
        if pkt.type in (PacketType.BRIGHTNESS, PacketType.TIMEOUT, PacketType.PING,
                        PacketType.STATS_REQUEST):
            return self._nak(seq, NakReason.LENGTH), False
        return self._nak(seq, NakReason.UNKNOWN_TYPE), False

    def _nak(self, seq: int, reason: NakReason) -> bytes:
        self.naks += 1
        return encode_packet(PacketType.NAK, seq, bytes((reason,)))


def _cobs_prefix(raw: bytes) -> bytes:
    """The bytes a streaming COBS decoder has produced from ``raw`` (no delimiter yet)."""
    out = bytearray()
    i = 0
    while i < len(raw):
        code = raw[i]
        out += raw[i + 1:i + code]
        i += code
        if i < len(raw) and code != 0xFF:
            out.append(0)
    return bytes(out)


class VirtualLink(LedLink):
    """A :class:`LedLink` to a :class:`VirtualUno` in the same process."""

    def __init__(self, uno: VirtualUno | None = None) -> None:
        self.uno = uno if uno is not None else VirtualUno()
        self.name = "virtual"
        self._rxq: asyncio.Queue[bytes] | None = None
        self._open = False

    @property
    def is_open(self) -> bool:
        return self._open

    def _now(self) -> float:
        return asyncio.get_running_loop().time() / self.uno.time_scale

    def _at(self, t: float, data: bytes) -> None:
        loop = asyncio.get_running_loop()
        q = self._rxq
        if q is None:
            return
        loop.call_at(t * self.uno.time_scale, q.put_nowait, data)

    async def open(self) -> None:
        uno = self.uno
        uno._unplugged = False
        uno.resets += 1
        uno._rx.clear()
        uno._overrun = False
        uno.brightness = 255
        self._rxq = asyncio.Queue()
        self._open = True
        now = self._now()
        uno._busy_until = now + uno.boot_s
        uno._last_arrival = now
        self._at(now + uno.boot_s, uno._banner())

    async def close(self) -> None:
        self._open = False
        self._rxq = None

    def _check(self) -> None:
        if not self._open:
            raise LinkClosedError("virtual link is not open")
        if self.uno._unplugged:
            self._open = False
            raise LinkError("virtual link: device unplugged")

    async def write(self, data: bytes) -> None:
        self._check()
        uno = self.uno
        byte_s = 10.0 / uno.baudrate
        t = max(self._now(), uno._last_arrival)
        for b in data:
            t += byte_s
            if t < uno._busy_until:
                uno.lost_bytes += 1  # the UART held nothing while the LEDs were written
                uno._overrun = True
                continue
            if b != 0:
                uno._rx.append(b)
                continue
            frame = bytes(uno._rx)
            uno._rx.clear()
            if not frame:
                continue
            reply, shown = uno.handle(frame)
            done = t
            if shown:
                start = max(t, uno._busy_until + _LATCH_S)
                done = start + uno.frame_s
                uno._busy_until = done
            self._at(done, reply)
        uno._last_arrival = t
        if uno._rx or uno._overrun:
            idle_at = t + PACKET_IDLE_MS / 1000
            asyncio.get_running_loop().call_at(idle_at * uno.time_scale, self._idle, t)

    def _idle(self, last_arrival: float) -> None:
        """The firmware's quiet-line check: answer a packet cut off before its delimiter."""
        uno = self.uno
        if not self._open or uno._last_arrival != last_arrival:
            return  # more bytes came meanwhile (or the link was reset)
        if not uno._rx and not uno._overrun:
            return
        frame = bytes(uno._rx)
        uno._rx.clear()
        q = self._rxq
        if q is not None:
            q.put_nowait(uno.cut_off(frame))

    async def read(self, timeout: float) -> bytes:
        self._check()
        assert self._rxq is not None
        try:
            first = await asyncio.wait_for(self._rxq.get(), timeout)
        except TimeoutError:
            self._check()
            return b""
        out = bytearray(first)
        while not self._rxq.empty():
            out += self._rxq.get_nowait()
        return bytes(out)
