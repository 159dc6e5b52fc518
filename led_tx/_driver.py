"""Asyncio driver for the LED controller: flow control, statistics, resend/skip, reconnect."""

from __future__ import annotations

import asyncio
import collections
import enum
import logging
import time
from collections.abc import AsyncIterable, Iterable, Sequence
from dataclasses import dataclass, field
from types import TracebackType

import numpy as np
import numpy.typing as npt

from led_tx._link import LedLink, LinkError
from led_tx.power import DEFAULT_BUDGET_A, cap_current
from led_tx.protocol import (
    BRIGHTNESS_MAX,
    FIRMWARE_LED_COUNT,
    PROTOCOL_VERSION,
    TIMEOUT_MS_RANGE,
    Ack,
    Banner,
    DecodeError,
    FirmwareStats,
    Nak,
    NakReason,
    PacketDecoder,
    PacketType,
    Reply,
    compact_payload,
    encode_packet,
    full_frame_payload,
    parse_reply,
)

__all__ = ["LedTransmitter", "LedTxError", "ProtocolMismatchError", "SendPolicy", "TxStats"]

log = logging.getLogger("led_tx")


class LedTxError(Exception):
    """The LED controller could not be reached or kept answering wrongly."""


class ProtocolMismatchError(LedTxError):
    """The firmware speaks another protocol version or drives another number of LEDs."""


class SendPolicy(enum.StrEnum):
    """What to do with a frame the controller NAKed or did not answer."""

    RESEND = "resend"  # send it again, up to max_resends times, then skip it
    SKIP = "skip"  # drop it and go on with the next (keeps a symbol stream on time)


@dataclass
class TxStats:
    """Counters of one :class:`LedTransmitter` (``tx.stats``)."""

    frames_sent: int = 0  # frame packets written, resends included
    frames_acked: int = 0
    frames_skipped: int = 0
    naks: int = 0
    nak_reasons: collections.Counter[str] = field(default_factory=collections.Counter)
    resends: int = 0
    timeouts: int = 0
    reconnects: int = 0
    unexpected_resets: int = 0
    corrupt_replies: int = 0
    stale_replies: int = 0
    capped_frames: int = 0
    firmware_capped_frames: int = 0
    started: float = field(default_factory=time.monotonic)

    @property
    def fps(self) -> float:
        """Acknowledged frames per second since the transmitter was opened."""
        elapsed = time.monotonic() - self.started
        return self.frames_acked / elapsed if elapsed > 0 else 0.0

    def as_dict(self) -> dict[str, object]:
        return {
            "frames_sent": self.frames_sent,
            "frames_acked": self.frames_acked,
            "frames_skipped": self.frames_skipped,
            "naks": self.naks,
            "nak_reasons": dict(self.nak_reasons),
            "resends": self.resends,
            "timeouts": self.timeouts,
            "reconnects": self.reconnects,
            "unexpected_resets": self.unexpected_resets,
            "corrupt_replies": self.corrupt_replies,
            "stale_replies": self.stale_replies,
            "capped_frames": self.capped_frames,
            "firmware_capped_frames": self.firmware_capped_frames,
            "fps": round(self.fps, 2),
        }


def _rgb(c: npt.NDArray[np.uint8]) -> tuple[int, int, int]:
    return (int(c[0]), int(c[1]), int(c[2]))


class _Reset(Exception):
    """The controller sent a banner while a reply was awaited: it has reset."""

    def __init__(self, banner: Banner) -> None:
        super().__init__("controller reset")
        self.banner = banner


class LedTransmitter:
    """Sends LED frames to the controller with one packet in flight (see led_tx.protocol).

    Use ``async with LedTransmitter.open(port) as tx: await tx.show(chain_rgb)``. ``port`` is a
    serial port name (opened with :class:`~led_tx._serial_link.SerialLink`) or any
    :class:`LedLink`. Opening resets the UNO; the transmitter waits for its ready banner.

    Args:
        link: the byte link.
        policy: what to do with a NAKed or unanswered frame.
        max_resends: resends of one frame under :attr:`SendPolicy.RESEND` before it is skipped.
        reply_timeout: seconds to wait for the reply to one packet.
        banner_timeout: seconds to wait for the ready banner after opening (the UNO's bootloader
            takes about a second after a reset).
        reconnect_timeout: seconds to keep reopening a vanished port before giving up.
        budget_a: current budget the host caps every frame to (see :func:`cap_current`).
    """

    def __init__(
        self,
        link: LedLink,
        *,
        policy: SendPolicy = SendPolicy.RESEND,
        max_resends: int = 2,
        reply_timeout: float = 0.5,
        banner_timeout: float = 3.0,
        reconnect_timeout: float = 10.0,
        budget_a: float = DEFAULT_BUDGET_A,
    ) -> None:
        if max_resends < 0:
            raise ValueError(f"max_resends must be >= 0, got {max_resends!r}")
        for name, value in (("reply_timeout", reply_timeout), ("banner_timeout", banner_timeout),
                            ("reconnect_timeout", reconnect_timeout)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0 s, got {value!r}")
        self.link = link
        self.policy = SendPolicy(policy)
        self.max_resends = max_resends
        self.reply_timeout = reply_timeout
        self.banner_timeout = banner_timeout
        self.reconnect_timeout = reconnect_timeout
        self.budget_a = budget_a
        self.stats = TxStats()
        self.banner: Banner | None = None
        self.last_cap_message: str | None = None
        self._decoder = PacketDecoder()
        self._replies: collections.deque[Reply] = collections.deque()
        self._seq = 0
        self._lock = asyncio.Lock()
        self._brightness = BRIGHTNESS_MAX
        self._timeout_ms: int | None = None

    @classmethod
    def open(cls, port: str | LedLink, **kwargs: object) -> LedTransmitter:
        """A transmitter for ``port``, to be entered with ``async with``."""
        if isinstance(port, LedLink):
            link = port
        else:
            from led_tx._serial_link import SerialLink

            link = SerialLink(port)
        return cls(link, **kwargs)  # type: ignore[arg-type]

    async def __aenter__(self) -> LedTransmitter:
        await self.connect()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    @property
    def led_count(self) -> int:
        return self.banner.led_count if self.banner else FIRMWARE_LED_COUNT

    async def connect(self) -> Banner:
        """Open the link and wait for the ready banner. Raises LedTxError, LinkError."""
        await self.link.open()
        self._decoder = PacketDecoder()
        self._replies.clear()
        try:
            banner = await self._wait_banner(self.banner_timeout)
        except BaseException:
            await self.link.close()
            raise
        self._accept_banner(banner)
        return banner

    async def close(self) -> None:
        await self.link.close()

    def _accept_banner(self, banner: Banner) -> None:
        if banner.protocol_version != PROTOCOL_VERSION:
            raise ProtocolMismatchError(
                f"firmware on {self.link.name} speaks protocol {banner.protocol_version}, this "
                f"driver speaks {PROTOCOL_VERSION}: flash firmware/build/led_fw.hex"
            )
        if banner.led_count != FIRMWARE_LED_COUNT:
            raise ProtocolMismatchError(
                f"firmware on {self.link.name} drives {banner.led_count} LEDs, "
                f"expected {FIRMWARE_LED_COUNT}"
            )
        self.banner = banner
        self._seq = 0

    async def _wait_banner(self, timeout: float) -> Banner:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            while self._replies:
                reply = self._replies.popleft()
                if isinstance(reply, Banner):
                    return reply
            left = deadline - loop.time()
            if left <= 0:
                raise LedTxError(
                    f"no ready banner from {self.link.name} within {timeout:.1f} s: is the "
                    "LED firmware flashed, and does opening the port reset the board (DTR)?"
                )
            await self._pump(left)

    async def _pump(self, timeout: float) -> None:
        data = await self.link.read(timeout)
        if not data:
            return
        before = self._decoder.corrupt
        for pkt in self._decoder.feed(data):
            try:
                self._replies.append(parse_reply(pkt))
            except DecodeError as exc:
                self.stats.corrupt_replies += 1
                log.warning("dropped reply from %s: %s", self.link.name, exc)
        if self._decoder.corrupt != before:
            self.stats.corrupt_replies += self._decoder.corrupt - before
            log.warning("dropped corrupt reply from %s: %s", self.link.name,
                        self._decoder.last_error)

    async def _reply_for(self, seq: int, timeout: float) -> Ack | Nak | FirmwareStats | None:
        """The reply to the packet in flight, None on timeout. Raises _Reset on a banner."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            while self._replies:
                reply = self._replies.popleft()
                if isinstance(reply, Banner):
                    raise _Reset(reply)
                if isinstance(reply, Nak):
                    if reply.reason == NakReason.INCOMPLETE and reply.seq != seq:
                        # The firmware dropped a packet the line went quiet in, and it is not
                        # the one in flight (seq as received): bytes someone else wrote, or
                        # left from before. Count it and keep waiting for the real reply.
                        self.stats.stale_replies += 1
                        log.warning("%s dropped a cut-off packet (seq %d) that is not the "
                                    "one in flight (%d)", self.link.name, reply.seq, seq)
                        continue
                    # one packet in flight: any other NAK is about it, even if its seq was
                    # corrupted
                    return reply
                if isinstance(reply, FirmwareStats) or reply.seq == seq:
                    return reply
                self.stats.stale_replies += 1
            left = deadline - loop.time()
            if left <= 0:
                return None
            await self._pump(left)

    async def _transact(
        self, ptype: PacketType, payload: bytes, *, is_frame: bool
    ) -> Ack | FirmwareStats | None:
        async with self._lock:
            attempts = 1 + (self.max_resends if self.policy is SendPolicy.RESEND else 0)
            for attempt in range(attempts):
                self._seq = (self._seq + 1) & 0xFF
                seq = self._seq
                wire = encode_packet(ptype, seq, payload)
                if is_frame:
                    self.stats.frames_sent += 1
                    if attempt:
                        self.stats.resends += 1
                try:
                    await self.link.write(wire)
                    reply = await self._reply_for(seq, self.reply_timeout)
                except LinkError as exc:
                    log.warning("link to %s lost: %s; reconnecting", self.link.name, exc)
                    await self._reconnect()
                    continue
                except _Reset as reset:
                    self.stats.unexpected_resets += 1
                    log.warning("controller on %s reset (cause %s); frame lost",
                                self.link.name, reset.banner.reset_cause)
                    self._accept_banner(reset.banner)
                    await self._restore_settings()
                    continue
                if reply is None:
                    self.stats.timeouts += 1
                    log.warning("no reply from %s to packet %d within %.2f s",
                                self.link.name, seq, self.reply_timeout)
                    continue
                if isinstance(reply, Nak):
                    self.stats.naks += 1
                    reason = (reply.reason.name if isinstance(reply.reason, NakReason)
                              else str(reply.reason))
                    self.stats.nak_reasons[reason] += 1
                    log.info("packet %d NAKed by %s: %s", seq, self.link.name, reason)
                    continue
                if is_frame and isinstance(reply, Ack):
                    self.stats.frames_acked += 1
                    # the ACK carries the brightness unless the firmware's cap dimmed further
                    if reply.applied_scale < self._brightness:
                        self.stats.firmware_capped_frames += 1
                return reply
            if is_frame:
                self.stats.frames_skipped += 1
            return None

    async def _reconnect(self) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.reconnect_timeout
        while True:
            await self.link.close()
            try:
                await self.link.open()
                self._decoder = PacketDecoder()
                self._replies.clear()
                banner = await self._wait_banner(self.banner_timeout)
            except (LinkError, LedTxError) as exc:
                if loop.time() >= deadline:
                    raise LedTxError(
                        f"{self.link.name} did not come back within "
                        f"{self.reconnect_timeout:.1f} s: {exc}"
                    ) from exc
                await asyncio.sleep(0.2)
                continue
            self.stats.reconnects += 1
            self._accept_banner(banner)
            await self._restore_settings()
            return

    async def _restore_settings(self) -> None:
        # called with the lock held: talk directly, one packet at a time
        for ptype, payload in self._settings():
            self._seq = (self._seq + 1) & 0xFF
            await self.link.write(encode_packet(ptype, self._seq, payload))
            try:
                await self._reply_for(self._seq, self.reply_timeout)
            except _Reset:
                continue

    def _settings(self) -> list[tuple[PacketType, bytes]]:
        out: list[tuple[PacketType, bytes]] = []
        if self._brightness != BRIGHTNESS_MAX:
            out.append((PacketType.BRIGHTNESS, bytes((self._brightness,))))
        if self._timeout_ms is not None:
            out.append((PacketType.TIMEOUT, self._timeout_ms.to_bytes(2, "big")))
        return out

    # ----------------------------------------------------------------------------- public API

    async def show(
        self, chain_rgb: npt.NDArray[np.uint8], *, compact: bool | None = None
    ) -> Ack | None:
        """Show one frame, ``(led_count, 3)`` uint8 RGB in chain order.

        The frame is first capped to ``budget_a`` (:attr:`last_cap_message` says when). With
        ``compact=None`` a frame of at most 16 distinct colours goes as a compact frame (up to
        15 times fewer bytes), any other as a full frame. Returns the ACK once the LEDs show
        it, or None if the frame was skipped (NAKed or unanswered; see ``policy``).
        """
        arr = np.asarray(chain_rgb)
        if arr.shape != (self.led_count, 3) or arr.dtype != np.uint8:
            raise ValueError(
                f"frame must be a ({self.led_count}, 3) uint8 RGB array in chain order, got "
                f"shape {arr.shape} dtype {arr.dtype}"
            )
        capped, scale, message = cap_current(arr, self.budget_a)
        if message is not None:
            self.stats.capped_frames += 1
            self.last_cap_message = message
            log.info("%s", message)
        if compact is not False:
            colours, inverse = np.unique(capped, axis=0, return_inverse=True)
            if len(colours) <= 16:
                palette = [_rgb(c) for c in colours]
                return await self.send_compact(inverse.reshape(-1), palette, _capped=True)
            if compact:
                raise ValueError(f"frame has {len(colours)} colours; a compact frame holds 16")
        result = await self._transact(
            PacketType.FULL_FRAME, full_frame_payload(capped, self.led_count), is_frame=True
        )
        return result if isinstance(result, Ack) else None

    async def send_compact(
        self,
        indices: Sequence[int] | npt.NDArray[np.integer],
        palette: Sequence[tuple[int, int, int]],
        *,
        _capped: bool = False,
    ) -> Ack | None:
        """Show a frame given as one palette index per LED and up to 16 RGB colours."""
        payload = compact_payload(indices, palette, self.led_count)
        if not _capped:
            idx = np.asarray(indices).reshape(-1)
            pal = np.asarray(palette, dtype=np.uint8).reshape(-1, 3)
            _, scale, message = cap_current(pal[idx], self.budget_a)
            if message is not None:
                self.stats.capped_frames += 1
                self.last_cap_message = message
                scaled = np.floor(pal.astype(np.float64) * scale).astype(np.uint8)
                payload = compact_payload(idx, [_rgb(c) for c in scaled], self.led_count)
        result = await self._transact(PacketType.COMPACT_FRAME, payload, is_frame=True)
        return result if isinstance(result, Ack) else None

    async def off(self) -> Ack | None:
        """All LEDs off."""
        return await self.send_compact([0] * self.led_count, [(0, 0, 0)])

    async def set_brightness(self, level: int) -> None:
        """Global brightness 0..255 the firmware applies to every following frame."""
        if not isinstance(level, int) or not 0 <= level <= BRIGHTNESS_MAX:
            raise ValueError(f"brightness {level!r} outside 0..{BRIGHTNESS_MAX}")
        self._brightness = level
        if await self._transact(PacketType.BRIGHTNESS, bytes((level,)), is_frame=False) is None:
            raise LedTxError(f"{self.link.name} did not accept brightness {level}")

    async def set_silence_timeout(self, ms: int) -> None:
        """Time without frames after which the firmware turns the LEDs off."""
        lo, hi = TIMEOUT_MS_RANGE
        if not isinstance(ms, int) or not lo <= ms <= hi:
            raise ValueError(f"silence timeout {ms!r} ms outside {lo}..{hi} ms")
        self._timeout_ms = ms
        if await self._transact(PacketType.TIMEOUT, ms.to_bytes(2, "big"), is_frame=False) is None:
            raise LedTxError(f"{self.link.name} did not accept a silence timeout of {ms} ms")

    async def ping(self) -> bool:
        return await self._transact(PacketType.PING, b"", is_frame=False) is not None

    async def firmware_stats(self) -> FirmwareStats:
        reply = await self._transact(PacketType.STATS_REQUEST, b"", is_frame=False)
        if not isinstance(reply, FirmwareStats):
            raise LedTxError(f"{self.link.name} did not answer the statistics request")
        return reply

    async def stream(
        self,
        frames: Iterable[npt.NDArray[np.uint8]] | AsyncIterable[npt.NDArray[np.uint8]],
        rate_hz: float,
    ) -> int:
        """Show ``frames`` one after another at ``rate_hz`` (the modulator's symbol rate).

        Frames are ``(led_count, 3)`` chain-order RGB or ``(rows, cols, 3)`` grids, which are
        mapped to the chain with the default :class:`PanelLayout`. A frame that is late is sent
        at once and the schedule is kept (no catching up by skipping). Returns frames shown.
        """
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        from led_tx.layout import PanelLayout

        layout = PanelLayout()
        loop = asyncio.get_running_loop()
        period = 1.0 / rate_hz
        start = loop.time()
        shown = 0
        index = 0

        async def items() -> AsyncIterable[npt.NDArray[np.uint8]]:
            if isinstance(frames, AsyncIterable):
                async for f in frames:
                    yield f
            else:
                for f in frames:
                    yield f

        async for frame in items():
            arr = np.asarray(frame)
            if arr.ndim == 3:
                arr = layout.to_chain(arr)
            due = start + index * period
            delay = due - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            if await self.show(arr) is not None:
                shown += 1
            index += 1
        return shown
