"""The real firmware ELF in simavr, driven through a pty by the real driver over pyserial.

What the LEDs would show is decoded from the recorded data pin, every bit checked against the
WS2812B datasheet timing; the harness flags every byte a real ATmega328P would have lost.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest

from led_tx import LedTransmitter, SerialLink, cap_current, estimate_current_a
from led_tx._simavr import CPU_HZ, LedFrame, SimulatedUno
from led_tx.protocol import (
    Ack,
    Banner,
    Nak,
    NakReason,
    PacketDecoder,
    PacketType,
    Reply,
    ResetCause,
    compact_payload,
    encode_packet,
    full_frame_payload,
    parse_reply,
    scale_channels,
)
from tests.led._camera import camera_samples

REPLY_TIMEOUT = 5.0  # wall seconds; generous for shared CI cores


def _frames_since_open(uno: SimulatedUno) -> list[LedFrame]:
    """Frames after the last reset (the open), without the firmware's all-off boot frame."""
    resets = [e["cycle"] for e in uno.events() if e["event"] == "reset"]
    frames = [f for f in uno.frames() if f.start_cycle > resets[-1]]
    assert frames and not frames[0].rgb.any(), "firmware must start with all LEDs off"
    return frames[1:]


def _assert_clean(uno: SimulatedUno, frames: list[LedFrame]) -> None:
    assert uno.lost_bytes() == [], "bytes a real UNO would have lost"
    for f in frames:
        assert f.violations == [], f.violations[:3]
        assert f.rgb.shape == (144, 3)


async def _raw(link: SerialLink, wire: bytes, dec: PacketDecoder) -> Reply:
    await link.write(wire)
    for _ in range(100):
        data = await link.read(REPLY_TIMEOUT)
        assert data, "no reply from the firmware"
        pkts = dec.feed(data)
        if pkts:
            assert len(pkts) == 1
            return parse_reply(pkts[0])
    raise AssertionError("no complete reply")


def _open(uno: SimulatedUno) -> LedTransmitter:
    return LedTransmitter.open(uno.port, reply_timeout=REPLY_TIMEOUT, banner_timeout=REPLY_TIMEOUT)


def _frame(seed: int, top: int = 60) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, top, (144, 3), dtype=np.uint8)


async def test_banner_bytes_and_full_frames_round_trip(uno: SimulatedUno) -> None:
    link = SerialLink(uno.port)
    await link.open()
    raw = b""
    while raw.count(b"\x00") < 1:
        raw += await link.read(REPLY_TIMEOUT)
    banner = Banner(1, (1, 1), 144, ResetCause(0), 1000, 2000)
    # byte for byte what led_tx.protocol encodes
    assert raw == encode_packet(PacketType.BANNER, 0, banner.to_payload())
    await link.close()

    async with _open(uno) as tx:
        sent = [_frame(i) for i in range(3)]
        sent.append(np.full((144, 3), 255, dtype=np.uint8) * (np.arange(144) % 9 == 0)[:, None])
        for f in sent:
            ack = await tx.show(f, compact=False)
            assert ack is not None
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert [f.rgb.tobytes() for f in frames] == [f.tobytes() for f in sent]


@pytest.mark.parametrize("colours", [2, 4, 16])
async def test_compact_frames_round_trip(uno: SimulatedUno, colours: int) -> None:
    rng = np.random.default_rng(colours)
    palette = [tuple(int(v) for v in rng.integers(0, 80, 3)) for _ in range(colours)]
    sent = []
    async with _open(uno) as tx:
        for _ in range(3):
            idx = rng.integers(0, colours, 144)
            assert await tx.send_compact(idx, palette) is not None  # type: ignore[arg-type]
            sent.append(np.asarray(palette, dtype=np.uint8)[idx])
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert [f.rgb.tobytes() for f in frames] == [s.tobytes() for s in sent]


async def test_corrupt_packets_are_naked_and_leds_keep_the_last_good_frame(
    uno: SimulatedUno,
) -> None:
    good = _frame(7)
    async with _open(uno) as tx:
        assert await tx.show(good, compact=False) is not None
        link = tx.link
        assert isinstance(link, SerialLink)
        dec = PacketDecoder()
        wire = bytearray(encode_packet(PacketType.FULL_FRAME, 9, full_frame_payload(_frame(8))))
        wire[100] ^= 0x10  # a line error in the middle of the pixel data
        cases: list[tuple[bytes, NakReason]] = [
            (bytes(wire), NakReason.CRC),
            (encode_packet(PacketType.FULL_FRAME, 10, bytes(30)), NakReason.LENGTH),
            (encode_packet(0x55, 11, b""), NakReason.UNKNOWN_TYPE),
            (encode_packet(PacketType.COMPACT_FRAME, 12, b"\x03" + bytes(60)), NakReason.BAD_VALUE),
            (encode_packet(PacketType.TIMEOUT, 13, (5).to_bytes(2, "big")), NakReason.BAD_VALUE),
            (b"\x05\x01\x02\x00", NakReason.FRAMING),  # COBS block cut short
            (b"\xff" * 500 + b"\x00", NakReason.OVERFLOW),
            (b"\x02\x01\x00", NakReason.LENGTH),
        ]
        for wire_bytes, reason in cases:
            reply = await _raw(link, wire_bytes, dec)
            assert isinstance(reply, Nak) and reply.reason == reason, (reason, reply)
        assert dec.corrupt == 0
        st = await tx.firmware_stats()
        assert st.naks == len(cases) and st.frames_shown == 1
        # and the link still works
        again = _frame(9)
        assert await tx.show(again, compact=False) is not None
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    # nothing was clocked out for the refused packets: the LEDs held the good frame until the
    # next good one
    assert [f.rgb.tobytes() for f in frames] == [good.tobytes(), again.tobytes()]


async def test_a_burst_faster_than_the_leds_loses_nothing_and_tears_nothing(
    uno: SimulatedUno,
) -> None:
    sent = [_frame(100 + i) for i in range(12)]
    red = [np.zeros((144, 3), dtype=np.uint8) for _ in range(12)]
    for i, r in enumerate(red):
        r[i::12] = (255, 0, 0)
    async with _open(uno) as tx:
        # all at once: the driver keeps one packet in flight, the firmware latches each
        acks = await asyncio.gather(*(tx.show(f) for f in [*sent, *red]))
        assert all(isinstance(a, Ack) for a in acks)
        assert tx.stats.naks == 0 and tx.stats.resends == 0
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert [f.rgb.tobytes() for f in frames] == [f.tobytes() for f in [*sent, *red]]
    gaps = np.diff([f.start_cycle for f in frames]) - (144 * 24 * 20)
    assert gaps.min() >= 280e-6 * CPU_HZ  # every frame latched before the next began
    summary = uno.stop()
    assert summary["lost"] == 0 and summary["arrived_during_output"] == 0


async def test_line_noise_is_naked_counted_and_resent_and_never_shown(
    firmware: tuple[Path, Path], tmp_path: Path
) -> None:
    elf, sim = firmware
    sent = [_frame(200 + i) for i in range(8)]
    for i in range(24):
        f = np.zeros((144, 3), dtype=np.uint8)
        f[(np.arange(144) * 7 + i) % 24 < 8] = (200, 0, 0)  # a third lit: within 2 A
        sent.append(f)
    with SimulatedUno(elf, sim, workdir=tmp_path, corrupt_every=613) as uno:
        async with LedTransmitter.open(
            uno.port, reply_timeout=0.5, max_resends=8, banner_timeout=REPLY_TIMEOUT
        ) as tx:
            for f in sent:
                assert await tx.show(f) is not None
            stats = tx.stats
        frames = _frames_since_open(uno)
    assert uno.summary is not None and uno.summary["corrupted"] >= 5
    assert stats.naks + stats.timeouts >= 3 and stats.resends >= 3
    assert stats.frames_skipped == 0
    for fr in frames:
        assert fr.violations == []
    # a resend answered twice may show a frame twice in a row; nothing else is shown
    shown = [f.rgb.tobytes() for f in frames]
    dedup = [b for i, b in enumerate(shown) if i == 0 or b != shown[i - 1]]
    assert dedup == [f.tobytes() for f in sent]


async def test_the_harness_flags_what_a_real_uno_would_lose(uno: SimulatedUno) -> None:
    # a host ignoring the flow control: the second packet arrives while the first is shown
    link = SerialLink(uno.port)
    await link.open()
    dec = PacketDecoder()
    raw = b""
    while not dec.feed(raw):
        raw = await link.read(REPLY_TIMEOUT)
    # full frames: the second one is still arriving when the first is clocked out
    pkt = encode_packet(PacketType.FULL_FRAME, 1, full_frame_payload(_frame(1)))
    await link.write(pkt * 3)
    replies: list[Reply] = []
    while len(replies) < 2:
        data = await link.read(REPLY_TIMEOUT)
        assert data
        replies += [parse_reply(p) for p in dec.feed(data)]
    lost = uno.lost_bytes()
    assert lost, "bytes sent during the LED output must be flagged"
    assert any("LED output" in e["why"] for e in lost)
    assert any(isinstance(r, Nak) and r.reason == NakReason.OVERFLOW for r in replies)

    # bytes lost and the delimiter never comes: the firmware answers once the line is quiet
    # instead of hanging, and the link recovers
    dec = PacketDecoder()
    while await link.read(0.2):
        pass  # the rest of the replies to the burst above
    await link.write(pkt + pkt[:-1])
    replies = []
    while len(replies) < 2:
        data = await link.read(REPLY_TIMEOUT)
        assert data, replies
        replies += [parse_reply(p) for p in dec.feed(data)]
    assert isinstance(replies[0], Ack)
    assert isinstance(replies[1], Nak) and replies[1].reason == NakReason.OVERFLOW
    await link.close()


async def test_silence_turns_the_leds_off_after_the_timeout(uno: SimulatedUno) -> None:
    async with _open(uno) as tx:
        await tx.set_silence_timeout(30)
        shown = _frame(3)
        assert await tx.show(shown, compact=False) is not None
        for _ in range(500):  # wall time is not the test's clock: wait for the off frame
            if len(_frames_since_open(uno)) >= 2:
                break
            await asyncio.sleep(0.01)
        st = await tx.firmware_stats()
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert frames[0].rgb.tobytes() == shown.tobytes()
    assert len(frames) >= 2 and not frames[1].rgb.any()
    silence_ms = (frames[1].start_cycle - frames[0].end_cycle) / CPU_HZ * 1000
    assert 30 <= silence_ms < 31  # Timer1 ticks are 4 us
    assert st.timeouts == 1


async def test_the_firmware_caps_the_current_itself(uno: SimulatedUno) -> None:
    async with _open(uno) as tx:
        link = tx.link
        assert isinstance(link, SerialLink)
        white = np.full((144, 3), 255, dtype=np.uint8)
        # bypass the host's cap: the firmware is the backstop
        reply = await _raw(
            link,
            encode_packet(PacketType.FULL_FRAME, 50, full_frame_payload(white)),
            PacketDecoder(),
        )
        assert isinstance(reply, Ack) and reply.applied_scale < 255
        reply = await _raw(
            link,
            encode_packet(
                PacketType.COMPACT_FRAME,
                51,
                compact_payload(np.zeros(144, dtype=int), [(255, 255, 0)]),
            ),
            PacketDecoder(),
        )
        assert isinstance(reply, Ack) and reply.applied_scale < 255
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert len(frames) == 2
    for f in frames:
        assert 1.8 < estimate_current_a(f.rgb) <= 2.0
    assert frames[1].rgb[:, 2].max() == 0 and frames[1].rgb[:, 0].min() > 0


def _channels(total: int) -> np.ndarray:
    """A frame whose channel values add up to ``total``: channels of 255, then the rest."""
    flat = np.zeros(432, dtype=np.uint8)
    full, rest = divmod(total, 255)
    flat[:full] = 255
    flat[full] = rest
    return flat.reshape(144, 3)


# The firmware's budget as a channel sum: (2000 mA - 144 x 1 mA) x 255 / 20 mA
BUDGET_SUM = (2000 - 144) * 255 // 20


async def test_ack_255_means_shown_as_sent_and_any_other_value_says_exactly_how(
    uno: SimulatedUno,
) -> None:
    at_budget, one_over = _channels(BUDGET_SUM), _channels(BUDGET_SUM + 1)
    sixteen = np.full((144, 3), 16, dtype=np.uint8)
    sent: list[np.ndarray] = []
    acks: list[int] = []
    # budget_a=9 A: no host cap, so the firmware's own cap sees every frame as it is
    async with LedTransmitter.open(
        uno.port, reply_timeout=REPLY_TIMEOUT, banner_timeout=REPLY_TIMEOUT, budget_a=9.0
    ) as tx:
        for brightness, frame in [
            (255, at_budget),
            (255, one_over),
            (254, sixteen),
            (127, sixteen),
            (1, sixteen),
            (0, sixteen),
        ]:
            if brightness != 255:
                await tx.set_brightness(brightness)
            ack = await tx.show(frame, compact=False)
            assert ack is not None
            sent.append(frame)
            acks.append(ack.applied_scale)
        stats = tx.stats
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    shown = [f.rgb for f in frames]
    # exactly at the budget: untouched, and the only ACK 255
    assert acks[0] == 255 and np.array_equal(shown[0], at_budget)
    # one unit over: dimmed, and said so (255 turned into 254 must not be ACKed 255)
    assert acks[1] < 255 and not np.array_equal(shown[1], one_over)
    assert int(shown[1].sum(dtype=np.int64)) <= BUDGET_SUM
    # brightness 254 shows 16 as 15 and is ACKed 254; every ACK says exactly what was shown
    assert acks[2:] == [254, 127, 1, 0]
    for frame, scale, got in zip(sent, acks, shown, strict=True):
        assert np.array_equal(got, scale_channels(frame, scale)), scale
    assert shown[2].max() == 15 and not shown[-1].any()
    # the driver counts the firmware's cap, not the brightness the host asked for
    assert stats.firmware_capped_frames == 1 and stats.capped_frames == 0


async def test_the_host_cap_is_the_reference_and_the_firmware_leaves_its_frames_alone(
    uno: SimulatedUno,
) -> None:
    white = np.full((144, 3), 255, dtype=np.uint8)
    async with _open(uno) as tx:
        ack = await tx.show(white, compact=False)  # capped by the host to its 2 A budget
        assert ack is not None and ack.applied_scale == 255
        assert tx.stats.capped_frames == 1 and tx.stats.firmware_capped_frames == 0
        link = tx.link
        assert isinstance(link, SerialLink)
        # the same frame uncapped: the firmware's backstop dims it itself, one value further
        reply = await _raw(
            link,
            encode_packet(PacketType.FULL_FRAME, 60, full_frame_payload(white)),
            PacketDecoder(),
        )
        assert isinstance(reply, Ack) and reply.applied_scale < 255
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    host, _, _ = cap_current(white)
    assert np.array_equal(frames[0].rgb, host)  # 54 each: shown as the host capped it
    assert np.array_equal(frames[1].rgb, scale_channels(white, reply.applied_scale))
    assert int(frames[1].rgb.max()) == int(host.max()) - 1  # 53: the firmware's 8-bit scale


async def test_a_packet_cut_off_with_no_byte_lost_is_naked_once_the_line_is_quiet(
    uno: SimulatedUno,
) -> None:
    good = _frame(21)
    async with _open(uno) as tx:
        link = tx.link
        assert isinstance(link, SerialLink)
        dec = PacketDecoder()
        first = encode_packet(PacketType.FULL_FRAME, 21, full_frame_payload(_frame(22)))
        second = encode_packet(
            PacketType.FULL_FRAME, 22, full_frame_payload(np.full((144, 3), 7, dtype=np.uint8))
        )
        # 100 bytes and then nothing; a whole frame but its delimiter
        for cut, seq in ((first[:100], 21), (second[:-1], 22)):
            reply = await _raw(link, cut, dec)
            assert reply == Nak(seq, NakReason.INCOMPLETE), reply
        # nothing of the cut-off packets is left over to spoil the next one
        reply = await _raw(
            link, encode_packet(PacketType.FULL_FRAME, 23, full_frame_payload(good)), dec
        )
        assert reply == Ack(23, 255), reply
        st = await tx.firmware_stats()
        assert st.naks == 2 and st.frames_shown == 1 and st.uart_errors == 0
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert [f.rgb.tobytes() for f in frames] == [good.tobytes()]


class _DropsTheTail(SerialLink):
    """A serial link that loses the last ``drop`` bytes of its ``which``-th write, as a USB
    bridge losing its last packet would: the UART sees no error, the delimiter never comes."""

    def __init__(self, port: str, which: int, drop: int) -> None:
        super().__init__(port)
        self.writes = 0
        self._which, self._drop = which, drop

    async def write(self, data: bytes) -> None:
        self.writes += 1
        await super().write(data[: -self._drop] if self.writes == self._which else data)


async def test_the_driver_learns_of_a_cut_off_frame_at_once_and_resends_it(
    uno: SimulatedUno,
) -> None:
    frame = _frame(31)
    link = _DropsTheTail(uno.port, which=1, drop=40)
    async with LedTransmitter.open(link, reply_timeout=2.0, banner_timeout=REPLY_TIMEOUT) as tx:
        ack = await tx.show(frame, compact=False)
        assert ack is not None
        stats = tx.stats
    # NAKed when the line went quiet, not found out by the reply timeout
    assert stats.timeouts == 0
    assert stats.naks == 1 and dict(stats.nak_reasons) == {"INCOMPLETE": 1}
    assert stats.resends == 1 and stats.frames_acked == 1
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert [f.rgb.tobytes() for f in frames] == [frame.tobytes()]


async def test_the_driver_does_not_take_someone_elses_cut_off_packet_for_its_own(
    uno: SimulatedUno,
) -> None:
    frame = _frame(32)
    async with _open(uno) as tx:
        # half a packet from someone else (another program, a crashed run), then quiet
        await tx.link.write(encode_packet(PacketType.PING, 200)[:3])
        await asyncio.sleep(0.5)  # wall time; the firmware answers after 2 ms of emulated time
        assert await tx.show(frame, compact=False) is not None
        stats = tx.stats
    assert stats.stale_replies == 1  # the NAK of packet 200, counted
    assert stats.naks == 0 and stats.resends == 0 and stats.timeouts == 0
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert [f.rgb.tobytes() for f in frames] == [frame.tobytes()]


@pytest.mark.parametrize("build", ["1 Mbaud", "2 Mbaud"])
async def test_a_flood_of_delimiters_gets_no_reply_and_cannot_fill_the_receive_ring(
    request: pytest.FixtureRequest,
    tmp_path: Path,
    build: str,
) -> None:
    elf, sim = request.getfixturevalue("firmware" if build == "1 Mbaud" else "firmware_2mbaud")
    good = _frame(41)
    with SimulatedUno(elf, sim, workdir=tmp_path) as uno:
        async with _open(uno) as tx:
            link = tx.link
            assert isinstance(link, SerialLink)
            dec = PacketDecoder()
            # 5000 empty packets back to back at the line's speed, then a frame
            wire = bytes(5000) + encode_packet(PacketType.FULL_FRAME, 41, full_frame_payload(good))
            assert await _raw(link, wire, dec) == Ack(41, 255)
            assert await link.read(0.3) == b""  # and nothing else
            st = await tx.firmware_stats()
            assert st.naks == 0 and st.uart_errors == 0
        frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert frames[0].rgb.tobytes() == good.tobytes()
    assert not any(f.rgb.any() for f in frames[1:])  # at most the silence timeout's off frame
    assert uno.summary is not None
    # the zeros do not pile up: the ring holds at most the frame's own backlog
    assert 0 < uno.summary["ring_peak"] < 255


async def test_at_2_mbaud_a_full_frame_leaves_the_receive_ring_its_margin(
    firmware_2mbaud: tuple[Path, Path],
    tmp_path: Path,
) -> None:
    elf, sim = firmware_2mbaud
    # all zeros is the slowest frame to decode (every byte starts a COBS block), then others
    sent = [
        np.zeros((144, 3), dtype=np.uint8),
        _frame(51),
        _frame(52, top=256),
        np.full((144, 3), 255, dtype=np.uint8),
    ]
    with SimulatedUno(elf, sim, workdir=tmp_path) as uno:
        async with _open(uno) as tx:
            tx.budget_a = 9.0  # the white frame as it is: the firmware caps it
            for f in sent:
                assert await tx.show(f, compact=False) is not None
            assert tx.stats.naks == 0
        frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert uno.summary is not None
    # docs/led_tx.md: the ring peaks at 203 of 255 bytes while a full frame arrives
    assert uno.summary["ring_peak"] <= 210, uno.summary


async def test_reopening_the_port_resets_the_uno_and_the_driver_reconnects(
    uno: SimulatedUno,
) -> None:
    async with _open(uno) as tx:
        await tx.show(_frame(1))
        await tx.link.close()  # as if unplugged: the next send fails and reconnects
        after = _frame(2)
        assert await tx.show(after, compact=False) is not None
        assert tx.stats.reconnects == 1
    assert sum(e["event"] == "reset" for e in uno.events()) == 2, uno.events()
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert frames[-1].rgb.tobytes() == after.tobytes()


async def test_a_modulated_message_shown_frame_by_frame_decodes_back(uno: SimulatedUno) -> None:
    from led_tx import CellLayout, Demodulator, Keying, Modulator, PanelLayout

    layout = PanelLayout()
    message = b"drone 3: x=12.5 y=40.0 z=8.0 CRUISE"
    cases = [(CellLayout.PANELS, Keying.OOK), (CellLayout.LEDS, Keying.COLOUR)]
    counts = []
    async with _open(uno) as tx:
        for cells, keying in cases:
            symbols = Modulator(layout, cell_layout=cells, keying=keying).encode(message)
            counts.append(len(symbols))
            assert await tx.stream(symbols, rate_hz=1000.0) == len(symbols)
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert len(frames) == sum(counts)
    start = 0
    for (_, keying), n in zip(cases, counts, strict=True):
        demod = Demodulator(layout, keying=keying, samples_per_symbol=1)
        got = demod.feed([layout.from_chain(f.rgb) for f in frames[start : start + n]])
        start += n
        assert got == [message], (keying, demod.stats)


def _led_tx_send(uno: SimulatedUno, src: Path, *options: str) -> dict[str, object]:
    """``led-tx send SRC`` to the emulated UNO, as a user runs it; its JSON report."""
    import subprocess
    import sys

    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "led_tx.cli",
            "--json",
            "send",
            str(src),
            "--port",
            uno.port,
            "--rate",
            "500",
            "--camera-fps",
            "1000",
            "--keep",
            *options,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    report: dict[str, object] = json.loads(proc.stdout)
    assert report["frames_acked"] == report["symbols"] and report["naks"] == 0
    return report


def test_led_tx_send_pilot_streams_a_file_that_decodes_back(
    uno: SimulatedUno, tmp_path: Path
) -> None:
    from led_tx import Demodulator, Keying, PanelLayout

    payload = bytes(range(256)) + b"the end"  # two messages of the CLI's 256-byte chunks
    src = tmp_path / "data.bin"
    src.write_bytes(payload)
    report = _led_tx_send(
        uno, src, "--modulation", "pilot", "--cells", "leds", "--keying", "colour"
    )
    assert report["modulation"] == "pilot"
    frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    layout = PanelLayout()
    demod = Demodulator(layout, keying=Keying.COLOUR, samples_per_symbol=1)
    got = demod.feed([layout.from_chain(f.rgb) for f in frames])
    assert b"".join(got) == payload


@pytest.mark.parametrize(
    ("options", "keying"),
    [
        ((), "ook"),  # every default: NRZ, PANELS, on-off
        (("--cells", "leds", "--keying", "colour"), "colour"),
    ],
)
def test_led_tx_send_by_default_streams_nrz_that_decodes_back(
    uno: SimulatedUno, tmp_path: Path, options: tuple[str, ...], keying: str
) -> None:
    from led_tx import DEFAULT_MODULATION, Demodulator, Keying, Modulation, NrzDemodulator

    assert DEFAULT_MODULATION is Modulation.NRZ  # what edge decode expects by default
    payload = bytes(range(256)) + b"the end"
    src = tmp_path / "data.bin"
    src.write_bytes(payload)
    report = _led_tx_send(uno, src, *options)
    assert report["modulation"] == "nrz"
    resets = [e["cycle"] for e in uno.events() if e["event"] == "reset"]
    # From the firmware's all-off boot frame on: the camera sees the dark panels first.
    frames = [f for f in uno.frames() if f.start_cycle > resets[-1]]
    _assert_clean(uno, frames)
    samples = camera_samples(frames, hold=8)
    demod = NrzDemodulator(keying=Keying(keying), samples_per_symbol=2)
    got = demod.feed(samples)
    assert b"".join(got) == payload, demod.stats
    assert demod.stats.frames_lost == demod.stats.crc_failures == demod.stats.bad_headers == 0
    # The pilot receiver reads nothing of it: sender and receiver must agree.
    pilot = Demodulator(keying=Keying(keying), samples_per_symbol=1)
    assert pilot.feed([s for s in samples[::2]]) == []


def _wave(
    bits: list[int],
    t0h: int = 6,
    t1h: int = 13,
    period: int = 20,
    gap_after: dict[int, int] | None = None,
) -> np.ndarray:
    """A pin record of the given bits (cycles at 16 MHz), then a latch."""
    out, t = [], 1000
    for i, b in enumerate(bits):
        out += [(t << 1) | 1, ((t + (t1h if b else t0h)) << 1)]
        t += period + (gap_after or {}).get(i, 0)
    return np.array(out, dtype=np.uint64)


def test_the_waveform_decoder_reads_grb_msb_first() -> None:
    from led_tx._simavr import decode_ws2812

    grb = [0x12, 0xAB, 0x00]
    bits = [(byte >> (7 - k)) & 1 for byte in grb for k in range(8)]
    (frame,) = decode_ws2812(_wave(bits))
    assert frame.violations == []
    assert frame.rgb.tolist() == [[0xAB, 0x12, 0x00]]


def test_the_waveform_decoder_flags_timing_outside_the_datasheet() -> None:
    from led_tx._simavr import decode_ws2812

    bits = [1, 0] * 12
    # T0H of 10 cycles = 625 ns: neither 400+-150 nor 800+-150 ns
    (frame,) = decode_ws2812(_wave(bits, t0h=10))
    assert any("neither T0H nor T1H" in v.what for v in frame.violations)
    # a 40 cycle (2.5 us) period is outside 1.25+-0.6 us
    (frame,) = decode_ws2812(_wave(bits, period=40))
    assert any("bit period" in v.what for v in frame.violations)
    # 60 us low inside a frame: an older WS2812 latches there
    (frame,) = decode_ws2812(_wave(bits, gap_after={11: 960}))
    assert any("torn frame" in v.what for v in frame.violations)
    # 23 bits is not a whole LED
    (frame,) = decode_ws2812(_wave(bits[:23]))
    assert any("not a whole number" in v.what for v in frame.violations)


async def test_a_hung_firmware_is_reset_by_the_watchdog_and_turns_the_leds_off(
    firmware_test_hooks: tuple[Path, Path], tmp_path: Path
) -> None:
    elf, sim = firmware_test_hooks
    with SimulatedUno(elf, sim, workdir=tmp_path) as uno:
        async with _open(uno) as tx:
            lit = _frame(11)
            assert await tx.show(lit, compact=False) is not None
            link = tx.link
            assert isinstance(link, SerialLink)
            # packet 0x7E exists only in TEST_HOOKS builds: the main loop stops kicking the dog
            reply = await _raw(link, encode_packet(0x7E, 1, b""), PacketDecoder())
            assert isinstance(reply, Banner), reply
            assert reply.reset_cause & ResetCause.WATCHDOG
            # and the board works again
            assert await tx.show(lit, compact=False) is not None
        frames = _frames_since_open(uno)
    _assert_clean(uno, frames)
    assert [f.rgb.any() for f in frames] == [True, False, True]  # lit, off at reboot, lit
    hung_ms = (frames[1].start_cycle - frames[0].end_cycle) / CPU_HZ * 1000
    assert 200 < hung_ms < 400  # WDTO_250MS, give or take the watchdog oscillator
