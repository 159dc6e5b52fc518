"""The NRZ modulation: whitened cells, timing recovered from transitions, counted losses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from led_tx import (
    CellLayout,
    Demodulator,
    Keying,
    Modulation,
    Modulator,
    NrzDemodulator,
    NrzModulator,
    make_demodulator,
    make_modulator,
    nrz_bit_rates,
)
from led_tx.nrz import MAX_LOOKAHEAD, scrambler, sync_symbols

Grid = np.ndarray
EXPOSURE_S = 0.004


def film(
    symbols: list[Grid],
    phase: float,
    ppm: float,
    gain: float = 8.0,
    lead: int = 6,
    tail: int = MAX_LOOKAHEAD // 2 + 8,
) -> tuple[list[Grid], list[tuple[int, int]]]:
    """A 60 fps global-shutter camera (4 ms exposure) filming symbols shown at 30/s.

    The LED clock runs ``ppm`` fast; frame ``i`` opens at ``(i + phase) / 60`` s. A frame
    whose exposure straddles a symbol change is the time-weighted blend of the two, times
    ``gain`` (a lit LED saturates the sensor at 8). The panel is dark for ``lead`` symbols
    and holds the last symbol for ``tail`` (longer than the receiver's longest wait for
    evidence, ``MAX_LOOKAHEAD`` samples, so the stream's end cuts no decision short). Also
    returns, per frame, the first and last symbol index (into ``symbols``) its exposure saw.
    """
    rate = 30.0 * (1 + ppm * 1e-6)
    dark = np.zeros_like(symbols[0])
    seq = [dark] * lead + symbols + [symbols[-1]] * tail
    frames, seen = [], []
    i = 0
    while True:
        t0 = (i + phase) / 60.0
        t1 = t0 + EXPOSURE_S
        k0, k1 = math.floor(t0 * rate + 1e-9), math.floor(t1 * rate - 1e-9)
        if k1 >= len(seq):
            return frames, seen
        if k0 == k1:
            g = seq[k0].astype(np.float64)
        else:
            b = k1 / rate
            g = (seq[k0] * (b - t0) + seq[k1] * (t1 - b)) / EXPOSURE_S
        frames.append(np.clip(g * gain, 0, 255).astype(np.uint8))
        seen.append((k0 - lead, k1 - lead))
        i += 1


def messages(n: int, size: int, seed: int = 0) -> list[bytes]:
    rng = np.random.default_rng(seed)
    return [b"%d:" % i + rng.integers(0, 256, size, dtype=np.uint8).tobytes() for i in range(n)]


def encode(mod: NrzModulator, msgs: list[bytes]) -> list[Grid]:
    out: list[Grid] = []
    for m in msgs:
        out += mod.encode(m)
    return out


LAYOUT_KEYING = [(cl, k) for cl in CellLayout for k in Keying]


@pytest.mark.parametrize(("cell_layout", "keying"), LAYOUT_KEYING)
@settings(max_examples=8, deadline=None)
@given(phase=st.floats(0, 0.999), ppm=st.floats(-200, 200), size=st.integers(0, 24))
@example(phase=0.0, ppm=-57.0, size=0)  # LEDS, colour: the first message's header refused
def test_round_trip_through_an_unlocked_60fps_camera(
    cell_layout: CellLayout, keying: Keying, phase: float, ppm: float, size: int
) -> None:
    mod = NrzModulator(cell_layout=cell_layout, keying=keying)
    per = len(NrzModulator(cell_layout=cell_layout, keying=keying).encode(bytes(size + 2)))
    sent = messages(max(3, -(-30 // per)), size)  # at least 30 symbols
    frames, _ = film(encode(mod, sent), phase, ppm)
    demod = NrzDemodulator(keying=keying)
    got = demod.feed(frames)
    s = demod.stats
    if got != sent:
        # Only the ends may cost a message, and then it is counted: the first when the first
        # samples leave the phase ambiguous and the guess is wrong; the last when a blend
        # first shows in its last symbols and the idle hold after it brings no evidence. A
        # message is counted lost where its header or its payload failed its CRC, or where
        # the timing slipped or symbols or frames went missing.
        assert got in (sent[1:], sent[:-1], sent[1:-1]), s
        lost = len(sent) - len(got)
        counted = s.timing_slips + s.missed_symbols + s.frames_lost + s.crc_failures
        assert counted + s.bad_headers >= lost, s
    assert s.crc_failures + s.bad_headers <= 2


@pytest.mark.parametrize(
    ("phase", "ppm", "size"),
    [
        (0.055, -163.0, 2),  # the property test above drew this one in a CI run
        (0.075, -179.9, 9),
        (0.081, -123.4, 24),
        (0.045, -77.1, 18),
        (0.068, -91.2, 15),
        (0.043, -143.6, 1),
        (0.032, -76.1, 7),
        (0.048, -106.0, 10),
    ],
)
def test_a_boundary_drifting_into_an_exposure_costs_no_message_in_the_middle(
    phase: float, ppm: float, size: int
) -> None:
    """One cell, on-off keying: as the slow LED clock moves the symbol boundaries into the
    even samples' exposures, the phase is ambiguous between two arcs for seconds (a blend reads
    "on"). A receiver that guessed too soon jumped twice and lost the middle message."""
    mod = NrzModulator(cell_layout=CellLayout.WHOLE, keying=Keying.OOK)
    sent = messages(3, size)
    frames, _ = film(encode(mod, sent), phase, ppm)
    demod = NrzDemodulator(keying=Keying.OOK)
    got = demod.feed(frames)
    assert got == sent, demod.stats
    assert demod.stats.timing_slips == 0


@pytest.mark.parametrize(
    ("cell_layout", "keying"),
    [(CellLayout.PANELS, Keying.COLOUR), (CellLayout.WHOLE, Keying.COLOUR)],
)
@settings(max_examples=10, deadline=None)
@given(phase=st.floats(0, 0.999), ppm=st.floats(-2000, 2000), gain=st.sampled_from([1.0, 8.0]))
def test_timing_recovery_reads_every_symbol_from_an_unblended_frame(
    cell_layout: CellLayout, keying: Keying, phase: float, ppm: float, gain: float
) -> None:
    """Across phase crossings (2000 ppm drifts a boundary through a sample in 8 s), every
    symbol is read once, in order, from a frame that shows it as it is (no visible blend)."""
    mod = NrzModulator(cell_layout=cell_layout, keying=keying)
    symbols = encode(mod, messages(6 if cell_layout is CellLayout.WHOLE else 60, 40))
    frames, seen = film(symbols, phase, ppm, gain)
    reads: list[int] = []
    demod = NrzDemodulator(keying=keying, on_symbol=lambda n, _: reads.append(n))
    demod.feed(frames)
    read = []
    for n in reads:
        a, b = seen[n]
        if a < 0 or b >= len(symbols):
            continue  # the dark lead-in and the held tail
        clean = [k for k in {a, b} if ((symbols[k] * gain > 16) == (frames[n] > 16)).all()]
        assert clean, f"symbol read from frame {n}, a visible blend of symbols {a} and {b}"
        read.append(clean[0] if len(clean) == 1 or not read else read[-1] + 1)
    assert read == list(range(read[0], read[0] + len(read))), "a symbol skipped or doubled"
    assert len(read) >= len(symbols) - 2
    assert demod.stats.timing_slips == 0


@pytest.mark.parametrize("keying", list(Keying))
@settings(max_examples=15, deadline=None)
@given(
    layouts=st.lists(st.sampled_from(list(CellLayout)), min_size=2, max_size=4),
    size=st.integers(1, 24),
    phase=st.floats(0, 0.999),
    ppm=st.floats(-3000, 3000),
    gain=st.sampled_from([1.0, 8.0]),
    seed=st.integers(0, 2**32 - 1),
    p_drop=st.floats(0, 0.05),
    p_flip=st.floats(0, 0.01),
    unknown_drops=st.booleans(),
)
def test_a_rough_camera_never_yields_a_wrong_message_nor_loses_one_silently(  # noqa: PLR0913 - hypothesis draws each parameter
    keying: Keying,
    layouts: list[CellLayout],
    size: int,
    phase: float,
    ppm: float,
    gain: float,
    seed: int,
    p_drop: float,
    p_flip: float,
    unknown_drops: bool,
) -> None:
    """Random phase, rate offsets, blends, layout changes, dropped frames (reported as None
    or silently missing) and flipped channels: a message is delivered intact or counted."""
    rng = np.random.default_rng(seed)
    mod = NrzModulator(keying=keying)
    sent = messages(len(layouts), size, seed % 1000)
    symbols: list[Grid] = []
    for cl, m in zip(layouts, sent, strict=True):
        mod.cell_layout = cl
        symbols += mod.encode(m)
    frames, _ = film(symbols, phase, ppm, gain)
    fed: list[Grid | None] = []
    for g in frames:
        if rng.random() < p_drop:
            if not unknown_drops:
                fed.append(None)
            continue
        flips = rng.random(g.shape) < p_flip
        fed.append(np.where(flips, 255 - g, g).astype(np.uint8))
    demod = NrzDemodulator(keying=keying)
    got = demod.feed(fed)
    it = iter(sent)
    assert all(m in it for m in got), "only sent messages, in order"
    if len(got) < len(sent):
        s = demod.stats
        counted = (
            s.missed_symbols
            + s.timing_slips
            + s.crc_failures
            + s.bad_headers
            + s.frames_lost
            + s.unlocked_changes
        )
        assert counted > 0, f"lost {len(sent) - len(got)} message(s) without a trace: {s}"


@pytest.mark.parametrize("keying", list(Keying))
def test_a_damaged_sync_is_counted_and_the_next_frame_still_decodes(keying: Keying) -> None:
    mod = NrzModulator(cell_layout=CellLayout.PANELS, keying=keying)
    sent = messages(3, 20)
    per = [mod.encode(m) for m in sent]
    k = len(sync_symbols(CellLayout.PANELS, keying, mod.layout))
    for j in range(k):
        per[1][j] = 255 - per[1][j]  # every sync symbol of the second frame inverted
    frames, _ = film([g for p in per for g in p], 0.4, 100)
    demod = NrzDemodulator(keying=keying)
    assert demod.feed(frames) == [sent[0], sent[2]]
    assert demod.stats.frames_lost == 1


def test_a_corrupted_symbol_fails_the_crc_and_is_counted() -> None:
    mod = NrzModulator(cell_layout=CellLayout.PANELS, keying=Keying.COLOUR)
    sent = messages(2, 60)
    symbols = encode(mod, sent)
    symbols[10] = symbols[10].copy()
    symbols[10][4:8, 4:8, 0] ^= 0x80  # the centre panel's red channel: one payload bit
    frames, _ = film(symbols, 0.3, 0)
    demod = NrzDemodulator(keying=Keying.COLOUR)
    assert demod.feed(frames) == [sent[1]]
    assert demod.stats.crc_failures == 1


def test_dropped_frames_reported_as_none_keep_the_timing() -> None:
    """With every symbol sampled twice, losing one frame of a symbol costs nothing."""
    mod = NrzModulator(cell_layout=CellLayout.WHOLE, keying=Keying.COLOUR)
    sent = messages(2, 10)
    frames, seen = film(encode(mod, sent), 0.3, 0)
    fed: list[Grid | None] = list(frames)
    for i in range(40, len(fed), 16):  # one frame in 16, never both frames of one symbol
        fed[i] = None
    demod = NrzDemodulator(keying=Keying.COLOUR)
    assert demod.feed(fed) == sent
    assert demod.stats.missing_samples == len(range(40, len(fed), 16))


def test_whitening_gives_transitions_for_a_constant_payload() -> None:
    mod = NrzModulator(cell_layout=CellLayout.WHOLE, keying=Keying.COLOUR)
    symbols = mod.encode(bytes(128))
    changes = sum(not (a == b).all() for a, b in zip(symbols, symbols[1:], strict=False))
    assert changes >= 0.7 * (len(symbols) - 1)
    seq = scrambler(40000)
    assert 0.49 < seq.mean() < 0.51
    assert (seq[32767:] == seq[: 40000 - 32767]).all()  # PRBS-15: period 2^15 - 1


def test_the_overhead_is_about_a_tenth_with_128_byte_messages() -> None:
    rates = {(r.cell_layout, r.keying): r for r in nrz_bit_rates(message_bytes=128)}
    panels = rates[(CellLayout.PANELS, Keying.COLOUR)]
    whole = rates[(CellLayout.WHOLE, Keying.COLOUR)]
    assert (panels.raw_bps, whole.raw_bps) == (810.0, 90.0)
    # 1 sync symbol + 80 bits of header, checks and padding: 42 symbols of 27 bits.
    assert panels.symbols_per_message == 42
    assert panels.net_bps / panels.raw_bps == pytest.approx(1024 / (42 * 27))
    # 8 sync symbols (24 bits) + 368 data symbols of 3 bits.
    assert whole.symbols_per_message == 376
    assert whole.net_bps / whole.raw_bps > 0.9


def test_sync_symbols_of_a_layout_never_read_as_another() -> None:
    lay = NrzModulator().layout
    for keying in Keying:
        for cl in (CellLayout.PANELS, CellLayout.LEDS):
            sync = sync_symbols(cl, keying, lay)
            assert all(not (s == s.flat[0]).all() for s in sync)  # never uniform
        whole = sync_symbols(CellLayout.WHOLE, keying, lay)
        assert len(whole) * (3 if keying is Keying.COLOUR else 1) >= 24
        changes = sum(bool((a != b).any()) for a, b in zip(whole, whole[1:], strict=False))
        assert changes >= 0.6 * (len(whole) - 1)  # transitions for the timing


def test_the_pilot_modulation_stream_yields_nothing_in_the_nrz_receiver() -> None:
    symbols = Modulator(cell_layout=CellLayout.PANELS, keying=Keying.COLOUR).encode(b"x" * 30)
    frames, _ = film(symbols, 0.3, 0)
    demod = NrzDemodulator(keying=Keying.COLOUR)
    assert demod.feed(frames) == []


def test_configuration_selects_the_modulation() -> None:
    assert isinstance(make_modulator(Modulation.NRZ, cell_layout=CellLayout.WHOLE), NrzModulator)
    assert isinstance(make_modulator("pilot"), Modulator)
    assert isinstance(make_demodulator("nrz", keying=Keying.COLOUR), NrzDemodulator)
    assert isinstance(make_demodulator(Modulation.PILOT), Demodulator)
    with pytest.raises(ValueError):
        make_modulator("fm")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"samples_per_symbol": 1.5}, "samples_per_symbol"),
        ({"threshold": 300}, "threshold"),
        ({"exposure_frames": 1.0}, "exposure_frames"),
    ],
)
def test_bad_demodulator_configuration_is_refused(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        NrzDemodulator(**kwargs)  # type: ignore[arg-type]


def test_bad_input_is_refused() -> None:
    mod = NrzModulator()
    with pytest.raises(ValueError, match="4095"):
        mod.encode(bytes(4096))
    with pytest.raises(TypeError):
        mod.encode("text")  # type: ignore[arg-type]
    demod = NrzDemodulator()
    with pytest.raises(ValueError, match="shape"):
        demod.feed([np.zeros((3, 3, 3), dtype=np.uint8)])
    with pytest.raises(ValueError, match="dtype"):
        demod.feed([np.zeros((12, 12, 3), dtype=np.float32)])  # type: ignore[list-item]
