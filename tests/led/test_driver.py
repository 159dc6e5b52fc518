"""The asyncio driver against the in-process virtual controller (the firmware itself is tested
in simavr, tests/led/test_firmware_emulated.py)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from led_tx import (
    LedTransmitter,
    LedTxError,
    ProtocolMismatchError,
    SendPolicy,
    VirtualLink,
    VirtualUno,
    estimate_current_a,
)
from led_tx.protocol import PacketType, compact_payload, encode_packet


def _frame(seed: int, top: int = 40) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, top, (144, 3), dtype=np.uint8)


async def test_full_frame_is_shown_as_sent() -> None:
    uno = VirtualUno()
    async with LedTransmitter.open(VirtualLink(uno)) as tx:
        assert tx.banner is not None and tx.banner.led_count == 144
        frame = _frame(1)
        ack = await tx.show(frame)
        assert ack is not None and ack.applied_scale == 255
        assert np.array_equal(uno.shown[-1], frame)
        assert tx.stats.frames_sent == tx.stats.frames_acked == 1


async def test_few_colours_go_compact_and_show_the_same() -> None:
    uno = VirtualUno()
    link = VirtualLink(uno)
    written: list[bytes] = []
    orig = link.write

    async def spy(data: bytes) -> None:
        written.append(data)
        await orig(data)

    link.write = spy  # type: ignore[method-assign]
    async with LedTransmitter.open(link) as tx:
        frame = np.zeros((144, 3), dtype=np.uint8)
        frame[::3] = (200, 0, 0)
        frame[1::7] = (0, 0, 90)
        await tx.show(frame)
        assert np.array_equal(uno.shown[-1], frame)
        assert len(written[-1]) < 60  # a full frame is 439 bytes on the wire
        await tx.show(frame, compact=False)
        assert len(written[-1]) > 432
        assert np.array_equal(uno.shown[-1], frame)


async def test_bright_frames_are_capped_and_said_so() -> None:
    uno = VirtualUno()
    async with LedTransmitter.open(VirtualLink(uno), budget_a=2.0) as tx:
        white = np.full((144, 3), 255, dtype=np.uint8)
        await tx.show(white)
        assert estimate_current_a(uno.shown[-1]) <= 2.0
        assert tx.stats.capped_frames == 1
        assert tx.last_cap_message is not None and "2.00 A budget" in tx.last_cap_message
        # many colours: the full-frame path is capped as well
        await tx.show(np.random.default_rng(0).integers(200, 256, (144, 3), dtype=np.uint8))
        assert estimate_current_a(uno.shown[-1]) <= 2.0
        assert tx.stats.capped_frames == 2


async def test_nak_resends_under_the_resend_policy() -> None:
    uno = VirtualUno()
    async with LedTransmitter.open(VirtualLink(uno), policy=SendPolicy.RESEND) as tx:
        uno.corrupt_next(1)
        frame = _frame(2)
        assert await tx.show(frame) is not None
        assert np.array_equal(uno.shown[-1], frame)
        assert tx.stats.naks == 1 and tx.stats.resends == 1
        assert tx.stats.nak_reasons["CRC"] == 1
        assert tx.stats.frames_sent == 2 and tx.stats.frames_acked == 1


async def test_nak_skips_under_the_skip_policy_and_leds_keep_the_last_frame() -> None:
    uno = VirtualUno()
    async with LedTransmitter.open(VirtualLink(uno), policy=SendPolicy.SKIP) as tx:
        first = _frame(3)
        await tx.show(first)
        uno.corrupt_next(1)
        assert await tx.show(_frame(4)) is None
        assert len(uno.shown) == 1 and np.array_equal(uno.shown[-1], first)
        assert tx.stats.frames_skipped == 1 and tx.stats.resends == 0


async def test_a_burst_through_the_driver_loses_nothing() -> None:
    uno = VirtualUno()
    async with LedTransmitter.open(VirtualLink(uno)) as tx:
        frames = [_frame(10 + i) for i in range(30)]
        acks = await asyncio.gather(*(tx.show(f) for f in frames))
        assert all(a is not None for a in acks)
        assert uno.lost_bytes == 0
        assert [s.tobytes() for s in uno.shown] == [f.tobytes() for f in frames]


async def test_the_twin_loses_bytes_like_the_uno_when_the_host_does_not_wait() -> None:
    # what the driver's flow control prevents: a second frame sent while the first is shown
    uno = VirtualUno()
    link = VirtualLink(uno)
    async with LedTransmitter.open(link):
        pkt = encode_packet(
            PacketType.COMPACT_FRAME, 1, compact_payload(np.zeros(144, dtype=int), [(9, 9, 9)])
        )
        await link.write(pkt + pkt)
        assert uno.lost_bytes > 0


async def test_the_twin_naks_a_cut_off_packet_once_the_line_is_quiet_like_the_uno() -> None:
    uno = VirtualUno()
    link = VirtualLink(uno)
    async with LedTransmitter.open(link) as tx:
        wire = encode_packet(PacketType.FULL_FRAME, 77, bytes(range(144)) * 3)
        await link.write(b"\x00" * 50 + wire[:-1])  # bare delimiters: no reply; then no end
        await asyncio.sleep(0.05)
        assert await link.read(0.5) == encode_packet(PacketType.NAK, 77, b"\x07")
        # not the packet in flight: counted as stale, the frame goes through unresent
        await link.write(wire[:200])
        await asyncio.sleep(0.05)
        frame = _frame(8)
        assert await tx.show(frame, compact=False) is not None
        assert tx.stats.stale_replies == 1 and tx.stats.resends == 0 and tx.stats.naks == 0
        assert np.array_equal(uno.shown[-1], frame)


async def test_reconnects_after_unplugging() -> None:
    uno = VirtualUno()
    async with LedTransmitter.open(VirtualLink(uno)) as tx:
        await tx.set_brightness(100)
        uno.unplug()
        frame = _frame(5)
        assert await tx.show(frame) is not None
        assert tx.stats.reconnects == 1
        assert uno.brightness == 100  # settings restored after the reset
        assert uno.resets == 2


async def test_wrong_firmware_is_refused() -> None:
    with pytest.raises(ProtocolMismatchError, match="drives 100 LEDs, expected 144"):
        async with LedTransmitter.open(VirtualLink(VirtualUno(led_count=100))):
            pass


async def test_no_banner_is_a_clear_error() -> None:
    with pytest.raises(LedTxError, match="no ready banner from virtual within 0.1 s"):
        async with LedTransmitter.open(VirtualLink(VirtualUno(boot_s=5.0)), banner_timeout=0.1):
            pass


async def test_bad_arguments_name_the_value() -> None:
    async with LedTransmitter.open(VirtualLink()) as tx:
        with pytest.raises(ValueError, match=r"\(144, 3\) uint8 RGB .* shape \(12, 12, 3\)"):
            await tx.show(np.zeros((12, 12, 3), dtype=np.uint8))
        with pytest.raises(ValueError, match="brightness 300 outside 0..255"):
            await tx.set_brightness(300)
        with pytest.raises(ValueError, match="silence timeout 5 ms outside 10..60000 ms"):
            await tx.set_silence_timeout(5)
    with pytest.raises(ValueError, match="max_resends must be >= 0"):
        LedTransmitter(VirtualLink(), max_resends=-1)


async def test_stream_shows_grids_in_order() -> None:
    from led_tx import PanelLayout

    uno = VirtualUno()
    layout = PanelLayout()
    grids = [np.full((12, 12, 3), (i * 20, 0, 0), dtype=np.uint8) for i in range(5)]
    grids[2][0, 0] = (0, 255, 0)
    async with LedTransmitter.open(VirtualLink(uno)) as tx:
        assert await tx.stream(grids, rate_hz=200.0) == 5
    assert [layout.from_chain(s).tobytes() for s in uno.shown] == [g.tobytes() for g in grids]


async def test_firmware_stats_and_ping() -> None:
    uno = VirtualUno()
    async with LedTransmitter.open(VirtualLink(uno)) as tx:
        assert await tx.ping()
        await tx.show(_frame(6))
        st = await tx.firmware_stats()
        assert st.frames_shown == 1
