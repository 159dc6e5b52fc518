"""A high-efficiency modulation: scrambled NRZ cells, symbol timing recovered from transitions.

The first modulation (:mod:`led_tx.pilot`, "pilot") makes every symbol self-describing:
pilots, a tear guard and a symbol counter in 5 of the 9 PANELS cells, run-length and
differential line codes in WHOLE. It decodes from any single grid, but carries 24 % (PANELS
colour) to 36 % (WHOLE colour) of the raw ceiling. This one spends almost nothing per symbol:

* **NRZ cells.** Every cell carries data in every symbol: 3 bits in colour keying (R, G, B,
  cells in raster order), 1 in on-off keying. No pilot, guard or counter cell, no line code.
* **Whitening.** The frame's bits after the sync are XORed with a PRBS-15 sequence
  (x^15 + x^14 + 1, all-ones seed) restarted at every frame, so the symbols change often
  whatever the payload (7 of 8 WHOLE colour symbols differ from the previous one).
* **Timing from the transitions.** LED and camera clocks are not locked. The receiver sees
  which camera samples differ from the one before; a change at sample ``n`` needs a symbol
  boundary between the start of sample ``n - 1`` and the end of sample ``n``'s exposure. The
  :class:`NrzDemodulator` keeps the boundary phase that explains the most changes of the last
  :data:`TIMING_WINDOW` samples (a block estimate over a grid of phases, re-run for every
  symbol, so it follows a rate offset of any realistic size), and reads each symbol from the
  sample whose exposure lies inside the symbol nearest its middle. At two samples per symbol
  one of them is always clean (an exposure of under half a symbol straddles at most one
  boundary); samples blended across a boundary show up as changes on both sides and pin the
  phase to that exposure, so the other sample is read. Decisions wait for
  :data:`LOOKAHEAD` samples after the symbol, so that evidence is in.
* **Frames.** ``sync | header | header check | payload | CRC-32``: the sync is
  :func:`sync_symbols` known symbols (at least 24 bits: 1 PANELS or LEDS colour symbol, 8
  WHOLE colour symbols), not whitened; the header is 32 bits (version 2, cell layout, keying,
  a 12-bit sequence number, a 12-bit length), then a CRC-16 of it, the payload and a CRC-32 of
  header and payload; the frame is padded to whole symbols. The cell layout is known from which
  layout's sync matched, and the header must agree.

Nothing is dropped silently: a symbol the receiver cannot read cleanly (its clean samples
dropped by the camera) is an erasure that abandons the frame in progress (``missed_symbols``,
``frames_lost``); a jump of the recovered phase (``timing_slips``) does too; a frame whose sync
is damaged is counted when it was due (right after a frame, or after the held symbol of an idle
transmitter); bad headers and CRC failures are counted. Between messages the transmitter holds
its last symbol (a receiver sees no change: idle).
"""

from __future__ import annotations

import binascii
import functools
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from led_tx.layout import PanelLayout
from led_tx.pilot import CellLayout, DemodStats, Keying, cell_shape

__all__ = [
    "LOOKAHEAD",
    "MAX_PAYLOAD",
    "NRZ_VERSION",
    "OVERHEAD_BITS",
    "TIMING_WINDOW",
    "NrzDemodulator",
    "NrzModulator",
    "NrzStats",
    "nrz_bit_rates",
    "scrambler",
    "sync_symbols",
]

NRZ_VERSION = 2
MAX_PAYLOAD = 0xFFF
HEADER_BITS = 32
OVERHEAD_BITS = HEADER_BITS + 16 + 32
"""Header, header check and CRC-32 bits per frame (the sync symbols and padding come on top)."""
SYNC_MIN_BITS = 24
TIMING_WINDOW = 64
"""Camera samples the phase estimate looks at (about 1 s at 60 fps)."""
LOOKAHEAD = 3
"""Samples after a symbol's end the receiver waits for before reading it."""
MAX_LOOKAHEAD = 160
"""Samples it waits at most while the phase is ambiguous (see ``NrzDemodulator._estimate``).

After that it guesses the arc nearest the phase it had, and a wrong guess costs a message
when a later sample settles it the other way (a timing slip). That happens where a boundary
drifts into a sample's exposure under a clock offset (frame phase 0.03 to 0.13 of a frame,
-50 to -200 ppm): with one cell and on-off keying, blends read as "on" and a sample that
settles it can take seconds to come. In that region 48 samples lost a middle message in 10
of 150 random cases, 96 in 2 of 300, 160 in none of 450; elsewhere nothing changes. The wait
delays the messages of an ambiguous stretch by at most 2.7 s at 60 fps."""
_PHASES = 48  # grid of candidate boundary phases per symbol period
_MIN_CHANGES = 4  # changes seen before the phase is believed
_GUARD = 0.05  # samples between an exposure and a boundary for the sample to count as clean
_SLACK = 0.0  # samples of tolerance on the exposure (it is exact in time)

Grid = npt.NDArray[np.uint8]
Bits = npt.NDArray[np.uint8]
_LAYOUT_ID = {CellLayout.WHOLE: 0, CellLayout.PANELS: 1, CellLayout.LEDS: 2}
_KEYING_ID = {Keying.OOK: 0, Keying.COLOUR: 1}
_BITS_PER_CELL = {Keying.OOK: 1, Keying.COLOUR: 3}


@functools.lru_cache(maxsize=1)
def _prbs15() -> Bits:
    state, out = 0x7FFF, np.empty(0x7FFF, dtype=np.uint8)
    for i in range(0x7FFF):
        bit = ((state >> 14) ^ (state >> 13)) & 1
        out[i] = bit
        state = ((state << 1) | bit) & 0x7FFF
    out.setflags(write=False)
    return out


def scrambler(n: int) -> Bits:
    """The first ``n`` bits of the whitening sequence (PRBS-15, x^15 + x^14 + 1, seed all ones)."""
    seq = _prbs15()
    reps = -(-n // len(seq)) if n else 0
    return np.tile(seq, max(reps, 1))[:n]


def bits_per_symbol(cell_layout: CellLayout, keying: Keying, layout: PanelLayout) -> int:
    r, c = cell_shape(cell_layout, layout)
    return r * c * _BITS_PER_CELL[Keying(keying)]


def sync_symbols(cell_layout: CellLayout, keying: Keying, layout: PanelLayout) -> Bits:
    """The known cell values of the sync, ``(K, rows, cols)`` (0..7 colour, 0/1 on-off).

    ``K`` symbols give at least 24 bits. Most consecutive symbols differ (transitions for the
    timing); the sync is far (in bits) from itself shifted by up to half its length and from a
    held symbol; a multi-cell sync symbol has every channel on in a third to two thirds of its
    cells, so it is never near a uniform (WHOLE) grid.
    """
    return _sync(
        CellLayout(cell_layout),
        Keying(keying),
        layout.panel_rows,
        layout.panel_cols,
        layout.panel_size,
    ).copy()


def _sync_bits_of(cells: Bits, keying: Keying) -> Bits:
    if keying is Keying.OOK:
        ook: Bits = (cells != 0).astype(np.uint8).reshape(len(cells), -1)
        return ook
    bits: Bits = np.unpackbits(cells[..., None], axis=-1)[..., 5:].reshape(len(cells), -1)
    return bits


def _sync_ok(cells: Bits, keying: Keying) -> bool:
    """A sync far from itself shifted by whole symbols, and from runs of one symbol."""
    k = len(cells)
    bits = _sync_bits_of(cells, keying)
    flat = bits.ravel()
    bps = bits.shape[1]
    for d in range(1, k // 2 + 1):
        # The sync seen d symbols early: its first k - d symbols in the last k - d places.
        if int((bits[d:] != bits[: k - d]).sum()) < max(2, (k - d) * bps // 4):
            return False
    if k > 1:
        for v in np.unique(cells.reshape(k, -1), axis=0):
            # Held or dark symbols before the sync must not pass for its first part.
            run = _sync_bits_of(np.broadcast_to(v.reshape(cells.shape[1:]), cells.shape), keying)
            if int((run.ravel() != flat).sum()) < len(flat) // 3:
                return False
        changes = sum(bool((a != b).any()) for a, b in zip(cells, cells[1:], strict=False))
        if changes < 0.6 * (k - 1):
            return False
    return True


@functools.lru_cache(maxsize=32)
def _sync(cl: CellLayout, keying: Keying, pr: int, pc: int, n: int) -> Bits:
    layout = PanelLayout(pr, pc, n)
    r, c = cell_shape(cl, layout)
    bps = bits_per_symbol(cl, keying, layout)
    k = -(-SYNC_MIN_BITS // bps)
    top = 8 if keying is Keying.COLOUR else 2
    rng = np.random.default_rng(0xEB90 + 4 * _LAYOUT_ID[cl] + _KEYING_ID[keying])
    while True:
        out = rng.integers(0, top, (k, r, c), dtype=np.uint8)
        if r * c > 1:
            # Balanced: every channel on in a third to two thirds of each symbol's cells, so
            # no uniform grid (a WHOLE symbol) comes near a multi-cell sync.
            bits = (out[..., None] >> np.arange(3 if keying is Keying.COLOUR else 1)) & 1
            share = bits.reshape(k, -1, bits.shape[-1]).mean(axis=1)
            if ((share < 1 / 3) | (share > 2 / 3)).any():
                continue
        if _sync_ok(out, keying):
            out.setflags(write=False)
            return out


def _header(cl: CellLayout, keying: Keying, seq: int, length: int) -> bytes:
    return bytes(
        [
            (NRZ_VERSION << 4) | (_LAYOUT_ID[cl] << 2) | _KEYING_ID[keying],
            (seq >> 4) & 0xFF,
            ((seq & 0xF) << 4) | (length >> 8),
            length & 0xFF,
        ]
    )


def _to_bits(data: bytes) -> Bits:
    return np.unpackbits(np.frombuffer(data, dtype=np.uint8))


class NrzModulator:
    """Messages to LED symbols, scrambled NRZ (see the module docstring).

    Same interface as :class:`led_tx.Modulator`: ``encode(message)`` returns the symbols
    (``(rows, cols, 3)`` uint8 RGB grids) of one message; show them at ``symbol_rate_hz``
    and hold the last one until the next message. ``cell_layout`` may change between messages.

    Raises:
        ValueError: an argument out of range (as :class:`led_tx.Modulator`).
    """

    def __init__(
        self,
        layout: PanelLayout | None = None,
        cell_layout: CellLayout = CellLayout.PANELS,
        keying: Keying = Keying.OOK,
        colour: tuple[int, int, int] = (255, 0, 0),
        brightness: float = 0.5,
        symbol_rate_hz: float = 30.0,
        camera_fps: float = 60.0,
    ) -> None:
        self.layout = layout if layout is not None else PanelLayout()
        self.keying = Keying(keying)
        if len(colour) != 3 or any(
            not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= 255 for v in colour
        ):
            raise ValueError(f"colour must be three integers in 0..255, got {colour!r}")
        if not 0 < brightness <= 1:
            raise ValueError(f"brightness must be in (0, 1], got {brightness!r}")
        if not symbol_rate_hz > 0:
            raise ValueError(f"symbol_rate_hz must be > 0, got {symbol_rate_hz!r}")
        if not camera_fps >= 2 * symbol_rate_hz:
            raise ValueError(
                f"camera_fps ({camera_fps!r}) must be at least twice symbol_rate_hz "
                f"({symbol_rate_hz!r}) so that every symbol is sampled"
            )
        on = np.round(np.asarray(colour, dtype=np.float64) * brightness).astype(np.uint8)
        level = round(255 * brightness)
        if not on.any() or level == 0:
            raise ValueError(
                f"colour {colour!r} at brightness {brightness!r} leaves every channel off"
            )
        self.colour = tuple(colour)
        self.brightness = float(brightness)
        self.symbol_rate_hz = float(symbol_rate_hz)
        self.camera_fps = float(camera_fps)
        palette = np.zeros((8, 3), dtype=np.uint8)
        if self.keying is Keying.OOK:
            palette[1] = on
        else:
            for v in range(8):
                palette[v] = [level * ((v >> 2) & 1), level * ((v >> 1) & 1), level * (v & 1)]
        self._palette = palette
        self.cell_layout = CellLayout(cell_layout)
        self._seq = 0

    @property
    def samples_per_symbol(self) -> float:
        """Camera frames per symbol (give it to the :class:`NrzDemodulator`)."""
        return self.camera_fps / self.symbol_rate_hz

    @property
    def next_seq(self) -> int:
        """Sequence number the next message gets (12 bits, wraps)."""
        return self._seq

    def encode(self, message: bytes) -> list[Grid]:
        """The symbols carrying ``message`` in the current cell layout, in display order.

        Raises:
            TypeError: ``message`` is not bytes-like.
            ValueError: ``message`` is longer than 4095 bytes.
        """
        if not isinstance(message, bytes | bytearray | memoryview):
            raise TypeError(f"message must be bytes, got {type(message).__name__}")
        payload = bytes(message)
        if len(payload) > MAX_PAYLOAD:
            raise ValueError(
                f"message of {len(payload)} bytes exceeds the {MAX_PAYLOAD}-byte maximum"
            )
        cl = CellLayout(self.cell_layout)
        header = _header(cl, self.keying, self._seq, len(payload))
        self._seq = (self._seq + 1) & 0xFFF
        body = (
            header
            + binascii.crc_hqx(header, 0xFFFF).to_bytes(2, "big")
            + payload
            + binascii.crc32(header + payload).to_bytes(4, "big")
        )
        bits = _to_bits(body)
        bps = bits_per_symbol(cl, self.keying, self.layout)
        n_symbols = -(-len(bits) // bps)
        padded = np.zeros(n_symbols * bps, dtype=np.uint8)
        padded[: len(bits)] = bits
        padded ^= scrambler(len(padded))
        r, c = cell_shape(cl, self.layout)
        if self.keying is Keying.COLOUR:
            values = 4 * padded[0::3] + 2 * padded[1::3] + padded[2::3]
        else:
            values = padded
        cells = np.concatenate(
            [
                _sync(
                    cl,
                    self.keying,
                    self.layout.panel_rows,
                    self.layout.panel_cols,
                    self.layout.panel_size,
                ),
                values.astype(np.uint8).reshape(n_symbols, r, c),
            ]
        )
        bh, bw = self.layout.rows // r, self.layout.cols // c
        return [self._palette[np.repeat(np.repeat(s, bh, axis=0), bw, axis=1)] for s in cells]


@dataclass
class NrzStats(DemodStats):
    """What an :class:`NrzDemodulator` saw (the fields of :class:`DemodStats`, plus these).

    ``symbols`` are symbols read; ``missed_symbols`` symbols with no clean sample (erasures);
    ``layout_changes`` frames in another cell layout than the previous frame.

    Attributes:
        missing_samples: samples fed as None (frames the camera or receiver lost).
        timing_slips: jumps of the recovered symbol phase by more than 3/8 of a symbol; the
            frame in progress is abandoned (a symbol may have been read twice or skipped).
        unlocked_changes: changes of the panel that left the timing window before the
            receiver had the symbol timing (too few changes, or two phases it could not tell
            apart): whatever they carried was not read, and is counted here instead.
    """

    missing_samples: int = 0
    timing_slips: int = 0
    unlocked_changes: int = 0


@dataclass
class _Symbol:
    grid: Grid
    key: bytes
    uniform: bool
    bits: dict[CellLayout, Bits]


class _Parser:
    """Frames in a stream of symbols: sync, header, payload; only good CRC-32 come out."""

    def __init__(self, layout: PanelLayout, keying: Keying, stats: NrzStats) -> None:
        self.layout, self.keying, self.stats = layout, keying, stats
        shape = (layout.panel_rows, layout.panel_cols, layout.panel_size)
        self._layouts = [CellLayout.LEDS, CellLayout.PANELS, CellLayout.WHOLE]
        if layout.panel_size == 1:
            self._layouts.remove(CellLayout.LEDS)  # LEDS is PANELS there
        self._sync_bits: dict[CellLayout, Bits] = {}
        for cl in self._layouts:
            sync = _sync(cl, keying, *shape)
            self._sync_bits[cl] = self._values_to_bits(sync.reshape(len(sync), -1))
        self._buf: list[_Symbol] = []
        self._frame: tuple[CellLayout, int, int] | None = None  # layout, sync symbols, total
        self._armed = True
        self._prev: bytes | None = None
        self._last_seq: int | None = None
        self._last_layout: CellLayout | None = None

    def _values_to_bits(self, values: npt.NDArray[np.uint8]) -> Bits:
        """Cell values (K, cells) to their bits, K x cells x bits per cell, R G B order."""
        if self.keying is Keying.OOK:
            ook: Bits = (values != 0).astype(np.uint8).ravel()
            return ook
        bits: Bits = np.unpackbits(values.astype(np.uint8)[..., None], axis=-1)[..., 5:].ravel()
        return bits

    def symbol(self, on: npt.NDArray[np.bool_], grid: Grid) -> _Symbol:
        lay = self.layout
        bits: dict[CellLayout, Bits] = {}
        ook = self.keying is Keying.OOK
        for cl in self._layouts:
            r, c = cell_shape(cl, lay)
            if cl is CellLayout.LEDS:
                cells = on
            else:
                # A cell is on when more than half its LEDs are: counted one axis at a time
                # (numpy reduces one axis of a view at a time far faster than two at once).
                block = on.reshape(r, lay.rows // r, c, lay.cols // c, 3)
                cells = 2 * block.sum(axis=3).sum(axis=1) > (lay.rows // r) * (lay.cols // c)
            if ook:
                bits[cl] = cells.any(axis=-1).astype(np.uint8).ravel()
            else:
                bits[cl] = cells.astype(np.uint8).ravel()
        flat = on.reshape(-1, 3)
        return _Symbol(grid, np.packbits(on).tobytes(), bool((flat == flat[0]).all()), bits)

    def erase(self) -> None:
        """A symbol could not be read: the frame in progress (or due) is lost."""
        if self._frame is not None:
            self.stats.frames_lost += 1
        self._frame = None
        self._armed = False
        self._buf.clear()

    def slip(self) -> None:
        """The symbol timing jumped: symbols may be missing or doubled."""
        self.erase()

    def push(self, sym: _Symbol) -> list[bytes]:  # noqa: C901 - the frame reader's state machine, its states side by side
        self._buf.append(sym)
        out: list[bytes] = []
        while True:
            if self._frame is not None:
                cl, k, total = self._frame
                if total < 0:
                    if self._read_header(cl, k) == "wait":
                        return out
                    continue
                if len(self._buf) < total:
                    return out
                msg = self._finish(cl, k, total)
                if msg is not None:
                    out.append(msg)
                continue
            if not self._buf:
                return out
            # Due here (armed): a damaged sync is still taken for one, the header decides.
            tol_div = 12 if self._armed else 24
            waiting = False
            for cl in self._layouts:
                ref = self._sync_bits[cl]
                bps = bits_per_symbol(cl, self.keying, self.layout)
                k = len(ref) // bps
                m = min(k, len(self._buf))
                uniform = [s.uniform for s in self._buf[:m]]
                if cl is CellLayout.WHOLE and not all(uniform):
                    continue
                if cl is not CellLayout.WHOLE and all(uniform):
                    continue  # a multi-cell sync symbol is never uniform
                got = np.concatenate([s.bits[cl] for s in self._buf[:m]])
                if int((got != ref[: m * bps]).sum()) > len(ref) // tol_div:
                    continue
                if m < k:
                    waiting = True  # could still be this layout's sync
                    continue
                self._frame = (cl, k, -1)
                break
            if self._frame is not None:
                continue
            if waiting:
                return out
            head = self._buf.pop(0)
            if self._armed and self._prev is not None and head.key != self._prev:
                # A frame was due here (after a frame, or after an idle hold) and no sync
                # came: a frame whose sync was damaged.
                self.stats.frames_lost += 1
                self._armed = False
            self._prev = head.key

    def _data_bits(self, cl: CellLayout, k: int, end: int) -> Bits:
        bits = np.concatenate([s.bits[cl] for s in self._buf[k:end]])
        return bits ^ scrambler(len(bits))

    def _read_header(self, cl: CellLayout, k: int) -> str:
        """Check the header once its symbols are in: "wait", "bad" (counted) or "ok"."""
        bps = bits_per_symbol(cl, self.keying, self.layout)
        need = k + -(-(HEADER_BITS + 16) // bps)
        if len(self._buf) < need:
            return "wait"
        raw = np.packbits(self._data_bits(cl, k, need)[: HEADER_BITS + 16]).tobytes()
        header, hcrc = raw[:4], int.from_bytes(raw[4:6], "big")
        if (
            binascii.crc_hqx(header, 0xFFFF) != hcrc
            or header[0] >> 4 != NRZ_VERSION
            or (header[0] >> 2) & 3 != _LAYOUT_ID[cl]
            or header[0] & 3 != _KEYING_ID[self.keying]
        ):
            self.stats.bad_headers += 1
            self._frame = None
            self._armed = False
            self._prev = self._buf.pop(0).key
            return "bad"
        length = ((header[2] & 0xF) << 8) | header[3]
        total = k + -(-(OVERHEAD_BITS + 8 * length) // bps)
        self._frame = (cl, k, total)
        return "ok"

    def _finish(self, cl: CellLayout, k: int, total: int) -> bytes | None:
        bits = self._data_bits(cl, k, total)
        raw = np.packbits(bits).tobytes()
        header = raw[:4]
        length = ((header[2] & 0xF) << 8) | header[3]
        payload = raw[6 : 6 + length]
        crc = int.from_bytes(raw[6 + length : 10 + length], "big")
        self._prev = self._buf[total - 1].key
        del self._buf[:total]
        self._frame = None
        self._armed = True
        if self._last_layout is not None and cl is not self._last_layout:
            self.stats.layout_changes += 1
        self._last_layout = cl
        if binascii.crc32(header + payload) != crc:
            self.stats.crc_failures += 1
            return None
        seq = (header[1] << 4) | (header[2] >> 4)
        if self._last_seq is not None:
            gap = (seq - self._last_seq - 1) & 0xFFF
            if gap < 0x800:
                self.stats.seq_gaps += gap
        self._last_seq = seq
        self.stats.messages += 1
        return payload


class NrzDemodulator:
    """Camera samples of NRZ symbols back to messages; see the module docstring.

    Feed one ``(rows, cols, 3)`` uint8 RGB grid per camera frame, upright, in order, and
    None for a frame that was lost (so the timing stays right). A channel above ``threshold``
    is on.

    Args:
        layout: the panel arrangement.
        keying: the transmitter's keying.
        samples_per_symbol: camera frames per symbol (``camera_fps / symbol_rate_hz``), >= 2.
        threshold: channel value above which a channel counts as on.
        exposure_frames: the camera's exposure over its frame period (4 ms at 60 fps: 0.24).
        on_symbol: called with (sample index, grid) for every symbol read (the grid of the
            sample it was read from), e.g. to measure the bit error rate.

    Raises:
        ValueError: ``samples_per_symbol`` < 2, ``threshold`` outside 0..254 or
            ``exposure_frames`` outside [0, samples_per_symbol / 2).
    """

    def __init__(
        self,
        layout: PanelLayout | None = None,
        keying: Keying = Keying.OOK,
        samples_per_symbol: float = 2.0,
        threshold: int = 16,
        exposure_frames: float = 0.25,
        on_symbol: Callable[[int, Grid], None] | None = None,
    ) -> None:
        self.layout = layout if layout is not None else PanelLayout()
        self.keying = Keying(keying)
        if not samples_per_symbol >= 2:
            raise ValueError(f"samples_per_symbol must be >= 2, got {samples_per_symbol!r}")
        if not 0 <= threshold <= 254:
            raise ValueError(f"threshold must be in 0..254, got {threshold!r}")
        if not 0 <= exposure_frames < samples_per_symbol / 2:
            raise ValueError(
                f"exposure_frames must be in [0, {samples_per_symbol / 2}), got {exposure_frames!r}"
            )
        self.samples_per_symbol = float(samples_per_symbol)
        self.threshold = int(threshold)
        self.exposure = float(exposure_frames)
        self.on_symbol = on_symbol
        self.stats = NrzStats()
        self._parser = _Parser(self.layout, self.keying, self.stats)
        self._n = 0  # index of the next sample
        self._samples: dict[int, tuple[npt.NDArray[np.bool_], Grid] | None] = {}
        self._changes: list[int] = []  # sample indices that differ from the one before
        self._unmixed: list[int] = []  # samples that are no mix of their two neighbours
        self._last_key: bytes | None = None
        self._start: float | None = None  # start of the next symbol to read (sample units)
        self._phase: float | None = None
        s = self.samples_per_symbol
        self._grid = (np.arange(_PHASES) + 0.5) * s / _PHASES

    @property
    def phase(self) -> float | None:
        """The recovered boundary phase (sample units, modulo samples per symbol), or None."""
        return self._phase

    def feed(self, samples: Iterable[Grid | None] | Grid) -> list[bytes]:
        """Decode samples (None: a lost frame); return the messages completed, CRC-32 good.

        Raises:
            ValueError: a grid of the wrong shape or dtype.
        """
        if isinstance(samples, np.ndarray) and samples.ndim == 3:
            samples = [samples]
        out: list[bytes] = []
        shape = (self.layout.rows, self.layout.cols, 3)
        for sample in samples:
            n = self._n
            self._n += 1
            self.stats.samples += 1
            if sample is None:
                self.stats.missing_samples += 1
                self._samples[n] = None
                self._last_key = None
            else:
                if not isinstance(sample, np.ndarray) or sample.shape != shape:
                    got = sample.shape if isinstance(sample, np.ndarray) else type(sample).__name__
                    raise ValueError(f"a sample must be a uint8 array of shape {shape}, got {got}")
                if sample.dtype != np.uint8:
                    raise ValueError(f"a sample must have dtype uint8, got {sample.dtype}")
                on = sample > self.threshold
                key = np.packbits(on).tobytes()
                if self._last_key is not None and key != self._last_key:
                    self._changes.append(n)
                    mid, before = self._samples.get(n - 1), self._samples.get(n - 2)
                    # A sample exposed across a boundary mixes the symbols on either side:
                    # every bit equals the one before or the one after it.
                    if (
                        mid is not None
                        and before is not None
                        and not ((mid[0] == before[0]) | (mid[0] == on)).all()
                    ):
                        self._unmixed.append(n - 1)
                self._last_key = key
                self._samples[n] = (on, sample)
            out.extend(self._advance())
        return out

    # -- timing -----------------------------------------------------------------------------

    def _estimate(self) -> tuple[float | None, bool]:
        """The boundary phase explaining the recent samples best, and whether that is ambiguous.

        The cost of a phase counts the changes it cannot explain and the samples it would
        put across a boundary that are no mix of their neighbours. The best phases form arcs;
        two arcs far apart (a boundary inside the even or inside the odd samples' exposures,
        which the changes alone cannot tell apart) are ambiguous until a sample that is no
        mix rules one out. Of the best arcs, the one nearest the previous phase is returned.
        """
        lo = self._n - TIMING_WINDOW
        while self._changes and self._changes[0] <= lo:
            self._changes.pop(0)
            if self._start is None:  # never read: without timing, no symbol was
                self.stats.unlocked_changes += 1
        while self._unmixed and self._unmixed[0] <= lo:
            self._unmixed.pop(0)
        if len(self._changes) < _MIN_CHANGES:
            return self._phase, False
        s = self.samples_per_symbol
        idx = np.asarray(self._changes, dtype=np.float64)
        # A change at n is explained by a boundary in (n - 1, n + exposure + slack).
        explained = (
            np.mod(self._grid[:, None] - idx[None, :] + 1.0, s) < 1.0 + self.exposure + _SLACK
        )
        cost = (~explained).sum(axis=1)
        if self._unmixed:
            # A boundary inside a sample's exposure would make it a mix of its neighbours.
            um = np.asarray(self._unmixed, dtype=np.float64)
            cost += (np.mod(self._grid[:, None] - um[None, :], s) < self.exposure).sum(axis=1)
        best = cost == cost.min()
        if best.all():
            return self._phase, False
        g = len(best)
        start = int(np.argmin(best))  # a worse phase: no run wraps past it
        runs: list[tuple[float, int]] = []  # (centre in grid steps, length)
        length = 0
        for j in range(1, g + 1):
            i = (start + j) % g
            if best[i]:
                length += 1
            if length and (not best[i] or j == g):
                end = start + j - (0 if best[i] else 1)
                runs.append(((end - (length - 1) / 2) % g, length))
                length = 0
        centres = [float((c + 0.5) * s / g) for c, _ in runs]

        def gap(a: float, b: float) -> float:
            return abs((a - b + s / 2) % s - s / 2)

        ambiguous = any(gap(a, b) > 0.375 * s for a in centres for b in centres)
        if self._phase is None:
            pick = max(range(len(runs)), key=lambda r: runs[r][1])
        else:
            prev = self._phase
            pick = min(range(len(runs)), key=lambda r: (gap(centres[r], prev), -runs[r][1]))
        return centres[pick], ambiguous

    def _advance(self) -> list[bytes]:
        s = self.samples_per_symbol
        out: list[bytes] = []
        newest = self._n - 1
        if self._start is None:
            phase, ambiguous = self._estimate()
            waited = newest - self._changes[0] if self._changes else 0
            if phase is None or (ambiguous and waited < MAX_LOOKAHEAD):
                self._forget(newest - TIMING_WINDOW - MAX_LOOKAHEAD)
                return out
            self._phase = phase
            oldest = min(self._samples) if self._samples else newest
            self._start = phase + s * math.ceil((oldest - phase) / s)
        while newest >= self._start + s + LOOKAHEAD:
            phase, ambiguous = self._estimate()
            assert phase is not None
            jump = self._phase is not None and abs((phase - self._phase + s / 2) % s - s / 2)
            if ambiguous and jump and jump > 0.125 * s and newest < self._start + s + MAX_LOOKAHEAD:
                break  # about to jump to one of two arcs: wait for a sample that settles it
            self._phase = phase
            start = self._start
            end = start + s
            corr = (phase - end + s / 2) % s - s / 2
            end += corr
            if abs(corr) > 0.375 * s:
                self.stats.timing_slips += 1
                self._parser.slip()
            self._start = end
            out.extend(self._read(start, end))
        self._forget(min(newest - TIMING_WINDOW, math.floor(self._start) - 1))
        return out

    def _read(self, start: float, end: float) -> list[bytes]:
        e = self.exposure
        centre = 0.5 * (start + end) - 0.5 * e
        best: int | None = None
        for m in range(math.ceil(start + _GUARD), math.floor(end - _GUARD - e) + 1):
            if self._samples.get(m) is not None and (
                best is None or abs(m - centre) < abs(best - centre)
            ):
                best = m
        if best is None:
            self.stats.missed_symbols += 1
            self._parser.erase()
            return []
        entry = self._samples[best]
        assert entry is not None
        on, grid = entry
        self.stats.symbols += 1
        if self.on_symbol is not None:
            self.on_symbol(best, grid)
        return self._parser.push(self._parser.symbol(on, grid))

    def _forget(self, before: float) -> None:
        for m in [m for m in self._samples if m < before]:
            del self._samples[m]


@dataclass(frozen=True)
class NrzBitRate:
    """Raw and net bit rate of one cell layout and keying with the NRZ modulation."""

    cell_layout: CellLayout
    keying: Keying
    cells: int
    raw_bps: float
    net_bps: float
    message_bytes: int
    symbols_per_message: int


def nrz_bit_rates(
    layout: PanelLayout | None = None, symbol_rate_hz: float = 30.0, message_bytes: int = 128
) -> list[NrzBitRate]:
    """Raw ceiling and net rate (payload of back-to-back messages) per layout and keying.

    Raises:
        ValueError: a non-positive symbol rate or a message size outside 1..4095.
    """
    layout = layout if layout is not None else PanelLayout()
    if not symbol_rate_hz > 0:
        raise ValueError(f"symbol_rate_hz must be > 0, got {symbol_rate_hz!r}")
    if not 1 <= message_bytes <= MAX_PAYLOAD:
        raise ValueError(f"message_bytes must be in 1..{MAX_PAYLOAD}, got {message_bytes!r}")
    rows = []
    for cl in CellLayout:
        r, c = cell_shape(cl, layout)
        for keying in Keying:
            mod = NrzModulator(
                layout, cl, keying, symbol_rate_hz=symbol_rate_hz, camera_fps=2 * symbol_rate_hz
            )
            n = len(mod.encode(bytes(message_bytes)))
            rows.append(
                NrzBitRate(
                    cl,
                    keying,
                    r * c,
                    r * c * _BITS_PER_CELL[keying] * symbol_rate_hz,
                    8 * message_bytes * symbol_rate_hz / n,
                    message_bytes,
                    n,
                )
            )
    return rows
