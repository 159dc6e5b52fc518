"""Modulator and demodulator: messages to LED symbols and back, with the faults a camera makes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from led_tx.layout import ChainOrder, PanelLayout
from led_tx.pilot import (
    MIN_CELL_PX,
    CellLayout,
    Demodulator,
    Keying,
    Modulator,
    Orientation,
    bit_rates,
    cell_size_m,
    cells_to_grid,
    choose_cell_layout,
    find_orientation,
    focal_length_px,
    orient,
    symbol_map,
)

ALL = [(cl, k) for cl in CellLayout for k in Keying]
Grid = np.ndarray
HEADER_BITS = 16 + 40 + 16  # sync, header, header CRC: the payload starts after these


def camera(symbols: list[Grid], phase: float, drift: float, fps: float = 60.0) -> list[Grid]:
    """What a 60 fps camera samples of symbols shown at 30 symbols/s.

    Frame i is exposed at ((i + phase) / fps) * (1 + drift) seconds of the transmitter's
    clock and sees the symbol shown then.
    """
    out: list[Grid] = []
    i = 0
    while True:
        t = (i + phase) / fps * (1 + drift)
        k = math.floor(t * 30.0)
        if k >= len(symbols):
            return out
        out.append(symbols[k])
        i += 1


def held(symbols: list[Grid], n: int = 10) -> list[Grid]:
    """The last symbol kept on show for a while, as the transmitter does between messages."""
    return symbols + [symbols[-1]] * n


@pytest.mark.parametrize(("cell_layout", "keying"), ALL)
@settings(max_examples=25, deadline=None)
@given(message=st.binary(max_size=40))
def test_round_trip_one_sample_per_symbol(
    cell_layout: CellLayout, keying: Keying, message: bytes
) -> None:
    mod = Modulator(cell_layout=cell_layout, keying=keying)
    demod = Demodulator(keying=keying, samples_per_symbol=1)
    assert demod.feed(mod.encode(message)) == [message]
    assert demod.stats.crc_failures == 0
    assert demod.stats.messages == 1


@pytest.mark.parametrize(("cell_layout", "keying"), ALL)
@settings(max_examples=15, deadline=None)
@given(
    messages=st.lists(st.binary(max_size=24), min_size=1, max_size=3),
    phase=st.floats(0, 0.999),
    drift=st.floats(-0.01, 0.01),
    idle=st.integers(0, 12),
)
def test_round_trip_through_a_60fps_camera(
    cell_layout: CellLayout,
    keying: Keying,
    messages: list[bytes],
    phase: float,
    drift: float,
    idle: int,
) -> None:
    """Each symbol sampled once, twice or three times, as a free-running camera does,
    after the receiver has watched the LEDs dark for a while."""
    mod = Modulator(cell_layout=cell_layout, keying=keying)
    dark = np.zeros((12, 12, 3), dtype=np.uint8)
    symbols = [dark] * idle + [s for m in messages for s in mod.encode(m)]
    samples = camera(held(symbols), phase, drift)
    demod = Demodulator(keying=keying, samples_per_symbol=mod.samples_per_symbol)
    assert demod.feed(samples) == messages
    assert demod.stats.missed_symbols == 0
    assert demod.stats.timing_errors == 0


def test_ook_cells_show_the_configured_colour_and_brightness() -> None:
    mod = Modulator(cell_layout=CellLayout.PANELS, brightness=0.5)
    symbol = mod.encode(b"x")[0]
    colours = {tuple(int(v) for v in px) for px in symbol.reshape(-1, 3)}
    assert colours <= {(0, 0, 0), (128, 0, 0)}
    assert (128, 0, 0) in colours and (0, 0, 0) in colours
    green = Modulator(cell_layout=CellLayout.PANELS, colour=(0, 200, 0), brightness=1.0)
    colours = {tuple(int(v) for v in px) for px in green.encode(b"x")[0].reshape(-1, 3)}
    assert colours <= {(0, 0, 0), (0, 200, 0)}


def _payload_positions(
    cell_layout: CellLayout, keying: Keying, n_bytes: int
) -> list[tuple[int, int, int, int]]:
    """(symbol, row, col, block) of the LED blocks carrying payload bits of a first message."""
    layout = PanelLayout()
    smap = symbol_map(cell_layout, layout)
    per_cell = 3 if keying is Keying.COLOUR else 1
    per_symbol = len(smap.data) * per_cell
    block = layout.rows // smap.shape[0]
    out = []
    for bit in range(HEADER_BITS, HEADER_BITS + 8 * n_bytes, per_cell):
        k, j = divmod(bit // per_cell * per_cell, per_symbol)
        r, c = smap.data[j // per_cell]
        # + 1: the first symbol after a change of layout (here: the first ever) is doubled.
        out.append((k + 1, r * block, c * block, block))
    return out


def _corrupt_one_symbol(
    symbols: list[Grid], cell_layout: CellLayout, keying: Keying, n_bytes: int, pick: int
) -> list[Grid]:
    """A copy of ``symbols`` in which exactly one symbol is altered, inside the payload."""
    out = [s.copy() for s in symbols]
    if cell_layout is CellLayout.WHOLE:
        if keying is Keying.COLOUR:
            # An even-weight change keeps both neighbouring transitions valid: only the CRC
            # can catch it. Symbol 4 + 36 carries payload bits (preamble 4, header 36).
            k = 4 + HEADER_BITS // 2 + pick % (4 * n_bytes)
            on = 128  # the channel level at the default brightness 0.5
            state = (out[k] > 0).reshape(-1, 3)[0].astype(int)
            state ^= np.array([0, 1, 1])
            out[k][:] = (state * on).astype(np.uint8)
            return out
        # OOK: find a 3-symbol run carrying a payload bit, switch its middle symbol: the run
        # becomes three valid 1-symbol runs, so the error passes the timing check.
        levels = [bool(s.any()) for s in out]
        runs = []
        start = 0
        for i in range(1, len(levels) + 1):
            if i == len(levels) or levels[i] != levels[start]:
                runs.append((start, i - start))
                start = i
        first, last = 8 + HEADER_BITS, 8 + HEADER_BITS + 8 * n_bytes
        candidates = [s for j, (s, n) in enumerate(runs) if first <= j < last and n == 3]
        k = candidates[pick % len(candidates)] + 1
        out[k][:] = 0 if levels[k] else out[k - 2]  # k - 2: the previous (lit) run
        return out
    k, r, c, block = _payload_positions(cell_layout, keying, n_bytes)[pick % (8 * n_bytes // 3)]
    # Symbols 0 and 1 are one symbol shown twice (the first after a change of layout).
    for shown in (0, 1) if k == 1 else (k,):
        patch = out[shown][r : r + block, c : c + block]
        # Toggle the red channel: an OOK cell (red) goes on <-> off, a colour cell flips R.
        patch[..., 0] = np.where(patch[..., 0] > 0, 0, 128).astype(np.uint8)
    return out


@pytest.mark.parametrize(("cell_layout", "keying"), ALL)
@settings(max_examples=10, deadline=None)
@given(message=st.binary(min_size=8, max_size=24), pick=st.integers(0, 10_000))
def test_a_corrupted_symbol_fails_the_crc_and_is_counted(
    cell_layout: CellLayout, keying: Keying, message: bytes, pick: int
) -> None:
    if (
        cell_layout is CellLayout.WHOLE
        and keying is Keying.OOK
        and message.count(0) == len(message)
    ):
        message = b"\x01" + message[1:]  # OOK WHOLE needs a 1 bit (a long run) to corrupt
    mod = Modulator(cell_layout=cell_layout, keying=keying)
    bad = _corrupt_one_symbol(mod.encode(message), cell_layout, keying, len(message), pick)
    good = mod.encode(b"after")
    demod = Demodulator(keying=keying, samples_per_symbol=1)
    assert demod.feed(bad + good) == [b"after"]
    assert demod.stats.crc_failures == 1
    assert demod.stats.messages == 1


@pytest.mark.parametrize(("cell_layout", "keying"), ALL)
@settings(max_examples=10, deadline=None)
@given(message=st.binary(min_size=4, max_size=24), pick=st.integers(0, 10_000))
def test_a_missed_symbol_is_detected(
    cell_layout: CellLayout, keying: Keying, message: bytes, pick: int
) -> None:
    if cell_layout is CellLayout.LEDS:
        message = (message * 60)[:120]  # at least three LEDS symbols, so one can go missing
    mod = Modulator(cell_layout=cell_layout, keying=keying)
    symbols = mod.encode(message)
    # Inside the frame: after the WHOLE preamble, before the OOK tail symbol.
    # (Multi-cell: symbol 1 repeats symbol 0, the doubled first symbol; dropping it is no miss.)
    first = {CellLayout.WHOLE: 8 if keying is Keying.OOK else 4}.get(cell_layout, 2)
    k = first + pick % (len(symbols) - 1 - first)
    stream = camera(symbols[:k] + symbols[k + 1 :] + mod.encode(b"after"), 0.5, 0.0)
    demod = Demodulator(keying=keying, samples_per_symbol=2)
    got = demod.feed(held(stream))
    assert got == [b"after"]
    s = demod.stats
    if cell_layout is CellLayout.WHOLE:
        assert s.missed_symbols + s.timing_errors >= 1
    else:
        assert s.missed_symbols == 1


@pytest.mark.parametrize("cell_layout", [CellLayout.PANELS, CellLayout.LEDS])
@pytest.mark.parametrize("keying", list(Keying))
def test_a_repeated_symbol_is_detected_and_dropped(cell_layout: CellLayout, keying: Keying) -> None:
    mod = Modulator(cell_layout=cell_layout, keying=keying)
    symbols = mod.encode(bytes(range(40)))
    k = len(symbols) // 2
    demod = Demodulator(keying=keying, samples_per_symbol=1)
    assert demod.feed(symbols[: k + 1] + symbols[k:]) == [bytes(range(40))]
    # One repeat from the test, one from the doubled first symbol of a new layout.
    assert demod.stats.repeated_symbols == 2
    assert demod.stats.symbols == len(symbols) - 1


@pytest.mark.parametrize("keying", list(Keying))
@pytest.mark.parametrize("extra", [1, 3])
def test_a_repeated_whole_symbol_is_a_timing_error(keying: Keying, extra: int) -> None:
    """The single cell has no counter: a symbol shown too long breaks the run timing."""
    mod = Modulator(cell_layout=CellLayout.WHOLE, keying=keying)
    message = b"\xff\x00repeat me"
    symbols = mod.encode(message)
    k = 8 + HEADER_BITS + 4  # inside the payload for both codes
    stream = symbols[:k] + [symbols[k]] * extra + symbols[k:] + mod.encode(b"after")
    demod = Demodulator(keying=keying, samples_per_symbol=1)
    assert demod.feed(stream) == [b"after"]
    assert demod.stats.timing_errors >= 1


def test_a_layout_change_mid_stream_is_followed() -> None:
    mod = Modulator(keying=Keying.OOK)
    plan = [
        (CellLayout.LEDS, b"close"),
        (CellLayout.PANELS, b"further"),
        (CellLayout.WHOLE, b"far"),
        (CellLayout.WHOLE, b"still far"),
        (CellLayout.PANELS, b"back"),
        (CellLayout.LEDS, b"close again"),
    ]
    symbols = []
    for cl, msg in plan:
        mod.cell_layout = cl
        symbols += mod.encode(msg)
    demod = Demodulator(samples_per_symbol=2)
    got = demod.feed(camera(held(symbols), 0.3, 0.002))
    assert got == [msg for _, msg in plan]
    assert demod.stats.layout_changes == 4
    assert demod.stats.seq_gaps == 0
    assert demod.cell_layout is CellLayout.LEDS


def test_a_receiver_resolving_only_panels_follows_panels_and_whole() -> None:
    """Beyond a few metres the camera sees one colour per panel, not per LED."""
    mod = Modulator()
    symbols = mod.encode(b"panel-level")
    mod.cell_layout = CellLayout.WHOLE
    symbols += mod.encode(b"blob-level")
    # The camera's view: the mean colour of each 4x4 panel.
    seen = [s.reshape(3, 4, 3, 4, 3).mean(axis=(1, 3)).astype(np.uint8) for s in symbols]
    demod = Demodulator(samples_per_symbol=1)
    assert demod.feed(cells_to_grid(c) for c in held(seen)) == [b"panel-level", b"blob-level"]
    with pytest.raises(ValueError, match="divide"):
        cells_to_grid(np.zeros((5, 5, 3), dtype=np.uint8))


@pytest.mark.parametrize(("layout_id", "keying_id"), [(2, 0), (0, 0), (1, 1)])
def test_a_header_disagreeing_with_the_symbols_is_refused(layout_id: int, keying_id: int) -> None:
    """PANELS OOK symbols whose header claims another layout or keying: bits read with the
    wrong map must not be believed."""
    from led_tx._mod_framing import frame_bits
    from led_tx.pilot import _expand

    mod = Modulator(cell_layout=CellLayout.PANELS)
    cells = mod._multi_cells(CellLayout.PANELS, frame_bits(layout_id, keying_id, 7, b"lie"))
    grids = [mod._palette[_expand(c, mod.layout)] for c in cells]
    demod = Demodulator(samples_per_symbol=1)
    assert demod.feed(grids + mod.encode(b"truth")) == [b"truth"]
    assert demod.stats.bad_headers == 1
    assert demod.stats.crc_failures == 0


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 60))
def test_noise_never_yields_a_message(seed: int, n: int) -> None:
    """Random grids, and random data behind valid pilots and counters: never a message."""
    rng = np.random.default_rng(seed)
    demod = Demodulator(samples_per_symbol=1)
    grids = []
    for k in range(n):
        kind = int(rng.integers(3))
        if kind == 0:
            grids.append(rng.integers(0, 256, (12, 12, 3), dtype=np.uint8))
            continue
        cl = CellLayout.PANELS if kind == 1 else CellLayout.LEDS
        smap = symbol_map(cl, PanelLayout())
        cells = rng.integers(0, 2, smap.shape).astype(np.uint8)
        for p in smap.pilots_on:
            cells[p] = 1
        for p in smap.pilots_off:
            cells[p] = 0
        cells[smap.clock], cells[smap.guard] = k & 1, 1 - (k & 1)
        cells[smap.counter_hi] = (k >> 1) & 1
        block = 12 // smap.shape[0]
        leds = np.repeat(np.repeat(cells, block, 0), block, 1)
        grids.append((leds[..., None] * np.array([200, 0, 0])).astype(np.uint8))
    assert demod.feed(grids) == []


def _tear(old: Grid, new: Grid, rows: bool, at: int) -> Grid:
    """A rolling-shutter capture: LED rows (or columns) before ``at`` still old, the rest new."""
    torn = new.copy()
    if rows:
        torn[:at] = old[:at]
    else:
        torn[:, :at] = old[:, :at]
    return torn


@pytest.mark.parametrize("cell_layout", [CellLayout.PANELS, CellLayout.LEDS])
@pytest.mark.parametrize("keying", list(Keying))
@pytest.mark.parametrize("rows", [True, False])
def test_grids_torn_between_two_symbols_are_dropped(
    cell_layout: CellLayout, keying: Keying, rows: bool
) -> None:
    """Each symbol sampled twice, the first sample of each torn as a rolling shutter does."""
    mod = Modulator(cell_layout=cell_layout, keying=keying)
    message = bytes(range(60))
    symbols = mod.encode(message)
    block = 12 // symbol_map(cell_layout, PanelLayout()).shape[0]
    # Tears on every cell boundary: the guard and the clock are on opposite sides of each.
    ats = list(range(block, 12, block))
    samples = [symbols[0]]
    for k in range(1, len(symbols)):
        samples += [_tear(symbols[k - 1], symbols[k], rows, ats[k % len(ats)]), symbols[k]]
    demod = Demodulator(keying=keying, samples_per_symbol=2)
    assert demod.feed(held(samples)) == [message]
    s = demod.stats
    assert s.torn_samples + s.repeated_symbols >= len(symbols) - 1
    assert s.torn_samples >= 1
    assert s.crc_failures == 0 and s.missed_symbols == 0


def test_a_whole_symbol_torn_into_the_first_panels_symbol_is_not_read_as_data() -> None:
    """The guard cannot catch a tear from WHOLE: its lit colour fills the guard's corner while
    the first PANELS symbol's clock is off. The torn grid must not stand in for that symbol."""
    for i in range(20):
        mod = Modulator(cell_layout=CellLayout.WHOLE, keying=Keying.COLOUR)
        first = b"%d" % i
        whole = mod.encode(first)
        if mod._whole_state:  # ends on a lit colour
            break
    mod.cell_layout = CellLayout.PANELS
    panels = mod.encode(b"after")
    samples = [g for s in whole + panels for g in (s, s)]
    k = 2 * len(whole)
    samples[k] = _tear(whole[-1], panels[0], True, 4)  # top panel row still the WHOLE colour
    demod = Demodulator(keying=Keying.COLOUR, samples_per_symbol=2)
    assert demod.feed(held(samples)) == [first, b"after"]
    assert demod.stats.torn_samples == 1


@pytest.mark.parametrize(("cell_layout", "keying"), ALL)
def test_a_damaged_sync_word_is_counted(cell_layout: CellLayout, keying: Keying) -> None:
    """No header or CRC is checked before a sync is found; the parser counts a 1 bit between
    frames that does not begin one, since the transmitter sends only 0 bits there."""
    from led_tx._mod_framing import FrameParser, ParserStats, frame_bits

    bits = frame_bits(0, 0, 0, b"x")
    bits[3] ^= 1  # inside the sync word
    stats = ParserStats()
    parser = FrameParser(stats)
    assert parser.push(np.concatenate([np.zeros(8, np.uint8), bits, frame_bits(0, 0, 1, b"y")]))
    assert stats.frames_lost == 1 and stats.messages == 1
    # A clean stream through a camera counts nothing.
    mod = Modulator(cell_layout=cell_layout, keying=keying)
    symbols = mod.encode(b"one") + mod.encode(b"two")
    demod = Demodulator(keying=keying, samples_per_symbol=2)
    assert demod.feed(camera(held(symbols), 0.3, 0.002)) == [b"one", b"two"]
    assert demod.stats.frames_lost == 0


@pytest.mark.parametrize("keying", list(Keying))
@settings(max_examples=10, deadline=None)
@given(phase=st.floats(0, 0.999), at=st.integers(1, 11))
def test_whole_symbols_torn_by_the_shutter_still_decode(
    keying: Keying, phase: float, at: int
) -> None:
    """A receiver resolving LEDs sees WHOLE symbol changes half-way through some frames."""
    mod = Modulator(cell_layout=CellLayout.WHOLE, keying=keying)
    symbols = held(mod.encode(b"torn blob"))
    clean = camera(symbols, phase, 0.0)
    samples = list(clean)
    for i in range(1, len(clean)):
        if not (clean[i] == clean[i - 1]).all():
            samples[i] = _tear(clean[i - 1], clean[i], True, at)  # every change torn
    demod = Demodulator(keying=keying, samples_per_symbol=2)
    assert demod.feed(samples) == [b"torn blob"]
    assert demod.stats.unrecognised_samples > 0
    assert demod.stats.timing_errors == 0


@pytest.mark.parametrize("cell_layout", [CellLayout.PANELS, CellLayout.LEDS])
@pytest.mark.parametrize("turns", range(4))
@pytest.mark.parametrize("mirrored", [False, True])
def test_pilots_resolve_every_rotation_and_mirror(
    cell_layout: CellLayout, turns: int, mirrored: bool
) -> None:
    mod = Modulator(cell_layout=cell_layout)
    message = b"which way up?" * 40
    symbols = mod.encode(message)
    seen = [orient(s, Orientation(turns, mirrored)) for s in symbols]
    fix = find_orientation(seen[:10], cell_layout)
    assert fix is not None
    upright = [orient(s, fix) for s in seen]
    assert all((u == s).all() for u, s in zip(upright, symbols, strict=True))
    assert Demodulator(samples_per_symbol=1).feed(upright) == [message]
    # One symbol (here shown twice) has its clock in one state only: not enough to decide,
    # and it says so.
    assert find_orientation(seen[:2], cell_layout) is None


@pytest.mark.parametrize("keying", list(Keying))
@settings(max_examples=12, deadline=None)
@given(
    plan=st.lists(
        st.tuples(st.sampled_from(list(CellLayout)), st.binary(min_size=1, max_size=20)),
        min_size=2,
        max_size=4,
    ),
    phase=st.floats(0, 0.999),
    drift=st.floats(-0.005, 0.005),
    seed=st.integers(0, 2**32 - 1),
    p_tear=st.floats(0, 0.5),
    p_drop=st.floats(0, 0.02),
)
# Found with colour keying: the last WHOLE symbol torn into the first PANELS one passed the
# tear guard (the WHOLE colour lit the guard's corner) and was read as the first symbol.
@example(
    plan=[
        (CellLayout.WHOLE, b"\x00"),
        (CellLayout.WHOLE, b"\x00"),
        (CellLayout.WHOLE, b"\x00\x00\x00\x04"),
        (CellLayout.PANELS, b"\x00"),
    ],
    phase=0.0,
    drift=0.0,
    seed=195002,
    p_tear=0.375,
    p_drop=0.0,
)
def test_a_rough_camera_never_yields_a_wrong_message_nor_loses_one_silently(
    keying: Keying,
    plan: list[tuple[CellLayout, bytes]],
    phase: float,
    drift: float,
    seed: int,
    p_tear: float,
    p_drop: float,
) -> None:
    """Layout changes, clock drift, rolling-shutter tears and dropped camera frames at once."""
    rng = np.random.default_rng(seed)
    mod = Modulator(keying=keying)
    sent = [b"%d:" % i + m for i, (_, m) in enumerate(plan)]
    symbols: list[Grid] = []
    for (cl, _), m in zip(plan, sent, strict=True):
        mod.cell_layout = cl
        symbols += mod.encode(m)
    clean = camera(held(symbols, 12), phase, drift)
    samples = []
    for i, g in enumerate(clean):
        if rng.random() < p_drop:
            continue  # the camera dropped a frame
        if i and not (g == clean[i - 1]).all() and rng.random() < p_tear:
            rows = bool(rng.random() < 0.5)
            at = int(rng.integers(1, 12))
            g = _tear(clean[i - 1], g, rows, at)
        samples.append(g)
    demod = Demodulator(keying=keying, samples_per_symbol=2)
    got = demod.feed(samples)
    it = iter(sent)
    assert all(m in it for m in got), "only sent messages, in order"
    if len(got) < len(sent):
        s = demod.stats
        errors = s.missed_symbols + s.timing_errors + s.crc_failures + s.bad_headers + s.frames_lost
        assert errors > 0, f"lost {len(sent) - len(got)} message(s) without a trace: {s}"


OTHER_LAYOUTS = [
    PanelLayout(2, 4, 3),  # 6x12, wider than tall
    PanelLayout(4, 3, 2, rotations=90),
    PanelLayout(3, 5, 3, panel_order=ChainOrder.PROGRESSIVE, wiring=ChainOrder.PROGRESSIVE),
]


@pytest.mark.parametrize("layout", OTHER_LAYOUTS, ids=lambda lay: f"{lay.rows}x{lay.cols}")
@pytest.mark.parametrize(("cell_layout", "keying"), ALL)
def test_other_panel_layouts_round_trip_and_orient(
    layout: PanelLayout, cell_layout: CellLayout, keying: Keying
) -> None:
    mod = Modulator(layout, cell_layout, keying)
    message = bytes(range(256)) * 2
    symbols = mod.encode(message)
    demod = Demodulator(layout, keying, samples_per_symbol=2)
    assert demod.feed(camera(held(symbols), 0.7, -0.003)) == [message]
    if cell_layout is CellLayout.WHOLE:
        return
    for turns in range(4):
        for mirrored in (False, True):
            seen = [orient(s, Orientation(turns, mirrored)) for s in symbols[:10]]
            fix = find_orientation(seen, cell_layout, layout)
            assert fix is not None
            assert all((orient(v, fix) == s).all() for v, s in zip(seen, symbols, strict=False))


def test_poc_camera_geometry() -> None:
    """The issue's figures: a 4x4 panel spans a few pixels at 10 m and about one at 40 m."""
    f = focal_length_px(1920, 70)
    assert f == pytest.approx(1371, abs=1)
    layout = PanelLayout()
    panel_px = [f * cell_size_m(CellLayout.PANELS, layout) / d for d in (10.0, 40.0)]
    assert 3 < panel_px[0] < 6
    assert 0.8 < panel_px[1] < 1.5
    assert choose_cell_layout(2.0, f, layout) is CellLayout.LEDS
    assert choose_cell_layout(10.0, f, layout) is CellLayout.PANELS
    assert choose_cell_layout(40.0, f, layout) is CellLayout.WHOLE
    assert choose_cell_layout(80.0, f, layout) is CellLayout.WHOLE


@given(d1=st.floats(0.1, 200), d2=st.floats(0.1, 200), f=st.floats(100, 5000))
def test_cell_choice_is_coarser_further_away_and_meets_the_minimum(
    d1: float, d2: float, f: float
) -> None:
    layout = PanelLayout()
    order = [CellLayout.LEDS, CellLayout.PANELS, CellLayout.WHOLE]
    near, far = sorted((d1, d2))
    a, b = choose_cell_layout(near, f, layout), choose_cell_layout(far, f, layout)
    assert order.index(a) <= order.index(b)
    if a is not CellLayout.WHOLE:
        assert f * cell_size_m(a, layout) / near >= MIN_CELL_PX
    finer = order[order.index(a) - 1] if a is not CellLayout.LEDS else None
    if finer is not None:
        assert f * cell_size_m(finer, layout) / near < MIN_CELL_PX


def test_bit_rates_table() -> None:
    rows = bit_rates()
    assert {(r.cell_layout, r.keying) for r in rows} == set(ALL)
    for r in rows:
        bits = 3 if r.keying is Keying.COLOUR else 1
        assert r.raw_bps == r.cells * bits * 30.0
        assert 0 < r.net_bps < r.data_bps <= r.raw_bps
        mod = Modulator(cell_layout=r.cell_layout, keying=r.keying)
        first, second = len(mod.encode(bytes(64))), len(mod.encode(bytes(64)))
        if r.cell_layout is not CellLayout.WHOLE:
            assert first == second + 1  # the first symbol after a change of layout, doubled
        if r.cell_layout is not CellLayout.WHOLE or r.keying is Keying.COLOUR:
            assert r.symbols_per_message == second  # independent of the data
    by = {(r.cell_layout, r.keying): r.net_bps for r in rows}
    for k in Keying:
        assert by[CellLayout.WHOLE, k] < by[CellLayout.PANELS, k] < by[CellLayout.LEDS, k]
    for cl in CellLayout:
        assert by[cl, Keying.OOK] < by[cl, Keying.COLOUR]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"brightness": 0.0}, "brightness"),
        ({"brightness": 1.5}, "brightness"),
        ({"colour": (0, 0, 0)}, "every channel off"),
        ({"colour": (300, 0, 0)}, "colour"),
        ({"symbol_rate_hz": 40.0}, "at least twice"),
        ({"symbol_rate_hz": -1.0}, "symbol_rate_hz"),
        ({"cell_layout": "stripes"}, "stripes"),
        ({"layout": PanelLayout(1, 3, 4), "cell_layout": CellLayout.PANELS}, "2x3"),
        ({"layout": PanelLayout(3, 3, 1), "cell_layout": CellLayout.LEDS}, "2x2 LEDs"),
        ({"layout": PanelLayout(1, 1, 3), "cell_layout": CellLayout.LEDS}, "4 LED columns"),
    ],
)
def test_bad_modulator_configuration_is_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Modulator(**kwargs)  # type: ignore[arg-type]


def test_bad_input_is_refused() -> None:
    mod = Modulator()
    with pytest.raises(TypeError, match="bytes"):
        mod.encode("text")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="65536 bytes exceeds"):
        mod.encode(bytes(65536))
    demod = Demodulator()
    with pytest.raises(ValueError, match="shape"):
        demod.feed([np.zeros((3, 3, 3), dtype=np.uint8)])
    with pytest.raises(ValueError, match="uint8"):
        demod.feed([np.zeros((12, 12, 3), dtype=np.float32)])
    with pytest.raises(ValueError, match="samples_per_symbol"):
        Demodulator(samples_per_symbol=0.5)
    with pytest.raises(ValueError, match="distance_m"):
        choose_cell_layout(0.0, 1371.0, PanelLayout())
    with pytest.raises(ValueError, match="single cell"):
        find_orientation([], CellLayout.WHOLE)
