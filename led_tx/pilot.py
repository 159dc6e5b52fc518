"""The pilot modulation (:attr:`led_tx.modulations.Modulation.PILOT`): data to LED symbols for a
camera receiver, and the matching pure decoder; and what both modulations share (cell layouts,
keying, demodulator counts).

The panels are too small for a distant camera to resolve single LEDs, so the modulator works
on *cells*: the whole array as one cell (:attr:`CellLayout.WHOLE`), one cell per panel
(:attr:`CellLayout.PANELS`, 3x3 by default) or one cell per LED (:attr:`CellLayout.LEDS`,
12x12). :func:`choose_cell_layout` picks the finest layout whose cells still cover
:data:`MIN_CELL_PX` pixels at the drone's distance from the camera.

A *symbol* is one LED grid shown for ``camera_fps / symbol_rate_hz`` camera frames (2 by
default: 30 symbols/s for a 60 fps camera). Each cell is either on-off keyed
(:attr:`Keying.OOK`, 1 bit, the configured colour, red by default) or colour keyed
(:attr:`Keying.COLOUR`, 3 bits: red, green and blue each on or off).

Symbol structure of the multi-cell layouts (cell coordinates, ``R x C`` cells)::

    (0, 0)      tear guard: the clock inverted     (0, C-1)    pilot, always on
    (R-1, 0)    pilot, always off                  (R-1, C-1)  clock: symbol counter bit 0
    last other cell in raster order: symbol counter bit 1
    LEDS only: (0, C-2) pilot, always off
    every other cell: data, raster order; colour cells give their bits as R, G, B

Pilots, guard and counter cells are binary in both keyings (off, or fully on: the OOK colour,
white in colour keying).

Orientation: the static-on and static-off corners are diagonally opposite, the guard and the
clock toggle in antiphase in the other two. Every rotation or mirror image of the rectangle
moves a static corner onto a toggling one or swaps the two static ones, except the reflection
across the static corners' diagonal, which swaps guard and clock; read that way the counter
counts down, so a few symbols settle it. :func:`find_orientation` does exactly this.

The 2-bit counter (mod 4) tells a receiver sampling at 60 fps whether a grid is the same
symbol again (difference 0: dropped, counted as repeated), the next one (1) or whether one or
two symbols were missed (2, 3: counted, the frame in progress is abandoned).

Torn captures: a rolling-shutter camera that reads the panels while they change symbol
captures a grid that is part old, part new, whose new part's counter would pass it for the
next symbol. Guard and clock sit in opposite corners, so every tear along rows or columns
puts them on different sides; they then show the same value, and the grid is dropped
(``torn_samples``) for the symbol's next, clean sample.

The single WHOLE cell has no room for pilots or a counter, so it signals symbol boundaries
over time:

- OOK: run-length code. The cell alternates on and off; a run of 1 symbol is a 0 bit, a run of
  3 symbols a 1 bit. Sampled at ``s`` samples per symbol a run of ``k`` symbols gives
  ``k*s +- s/2`` samples whatever the phase between camera and LEDs, so runs of 1 and 3 never
  overlap, and a run fitting neither is a missed or repeated symbol (``timing_errors``).
- COLOUR: differential code with a transition every symbol. Two data bits pick one of the
  odd-weight codes 001, 010, 100, 111, which is XORed onto the previous colour. Repeated
  samples of a colour are therefore the same symbol; a missed symbol makes the observed change
  the XOR of two odd-weight codes, an even-weight change that no single symbol produces
  (``missed_symbols``).

Both WHOLE codes start each message with a preamble of eight 0 bits, so a receiver locks on
after a gap; OOK ends it with one 0 bit, whose transition closes the last data run. A hold of
8 symbols or more is idle (the transmitter keeps showing its last symbol between messages);
a hold longer than any symbol run but shorter than that is a timing error.

Messages are framed in the bit stream with a sync word, a header (format version, cell layout,
keying, 16-bit sequence number, 16-bit length) with its own CRC-16, the payload and a CRC-32
(:mod:`binascii`). The cell layout is signalled in-band twice: structurally (a WHOLE symbol is
uniform; a PANELS symbol is uniform inside every panel and has its pilots there; a LEDS symbol
has an off pilot at LED (0, C-2) beside the on pilot at (0, C-1), so it is never uniform inside
the top-right panel), and in every message header, which must agree. A message never straddles a
layout change, so a receiver follows a change from one symbol to the next. A WHOLE symbol
change torn by a rolling shutter (lit rows above dark ones) can pass for a multi-cell grid for
one sample, so the demodulator believes a change from WHOLE to a multi-cell layout only once a
second grid confirms it, and the modulator shows the first symbol after a change of layout
for two symbol periods so that there always is one. The tear guard cannot vouch for the first
grid (a tear from the WHOLE colour fills the guard's corner either way), so it is read only if
the confirming grid is identical; otherwise the confirming grid is read and the first one is
counted (torn, or missed). Torn multi-cell grids never pass for
another layout (their static pilots), so the other changes are immediate. Grids a WHOLE
receiver cannot classify count towards the run in progress, as a threshold would assign a
blurred exposure.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from led_tx._mod_framing import (
    MAX_PAYLOAD,
    Bits,
    FrameParser,
    ParserStats,
    frame_bits,
)
from led_tx.layout import PanelLayout

__all__ = [
    "MIN_CELL_PX",
    "BitRate",
    "CellLayout",
    "DemodStats",
    "Demodulator",
    "Keying",
    "Modulator",
    "Orientation",
    "SymbolMap",
    "bit_rates",
    "cell_shape",
    "cell_size_m",
    "cells_to_grid",
    "choose_cell_layout",
    "find_orientation",
    "focal_length_px",
    "orient",
    "symbol_map",
]

MIN_CELL_PX = 3.0
"""Minimum image size of a cell, in pixels, for :func:`choose_cell_layout`.

A cell of ``w`` pixels always contains a pixel it covers completely once ``w >= 2``; a Bayer
sensor measures colour over 2x2 pixels, and lens blur and the resize before detection smear a
pixel or so further. Three pixels leave one clean colour sample per cell.
"""

Grid = npt.NDArray[np.uint8]
Cell = tuple[int, int]
# A classified grid: its cell layout, its per-LED states and its per-cell states.
_Found = tuple["CellLayout", npt.NDArray[np.uint8], npt.NDArray[np.uint8]]


class CellLayout(enum.StrEnum):
    """How the LED grid is divided into independently modulated cells."""

    WHOLE = "whole"
    """The whole array is one cell."""
    PANELS = "panels"
    """One cell per panel (3x3 for the default layout)."""
    LEDS = "leds"
    """One cell per LED (12x12 for the default layout)."""


class Keying(enum.StrEnum):
    """What a cell carries per symbol."""

    OOK = "ook"
    """On-off keying: 1 bit, the configured colour or off."""
    COLOUR = "colour"
    """Colour keying: 3 bits, red, green and blue channels each on or off."""


_LAYOUT_ID = {CellLayout.WHOLE: 0, CellLayout.PANELS: 1, CellLayout.LEDS: 2}
_KEYING_ID = {Keying.OOK: 0, Keying.COLOUR: 1}
_BITS_PER_CELL = {Keying.OOK: 1, Keying.COLOUR: 3}
_FULL = {Keying.OOK: 1, Keying.COLOUR: 7}
_PREAMBLE_BITS = 8
_COLOUR_CODE = (0b001, 0b010, 0b100, 0b111)
_COLOUR_DECODE = {code: d for d, code in enumerate(_COLOUR_CODE)}
_OOK_RUNS = (1, 3)
_IDLE_SYMBOLS = 8


def focal_length_px(image_width_px: float, hfov_deg: float) -> float:
    """Focal length in pixels of a pinhole camera from its image width and horizontal FOV.

    The PoC camera (1920 px, about 70 degrees) gives about 1371 px.

    Raises:
        ValueError: a non-positive width, or a field of view outside (0, 180) degrees.
    """
    if not image_width_px > 0:
        raise ValueError(f"image_width_px must be > 0, got {image_width_px!r}")
    if not 0 < hfov_deg < 180:
        raise ValueError(f"hfov_deg must be in (0, 180) degrees, got {hfov_deg!r}")
    return image_width_px / 2 / math.tan(math.radians(hfov_deg) / 2)


def cell_shape(cell_layout: CellLayout, layout: PanelLayout) -> tuple[int, int]:
    """Rows and columns of cells."""
    if cell_layout is CellLayout.WHOLE:
        return 1, 1
    if cell_layout is CellLayout.PANELS:
        return layout.panel_rows, layout.panel_cols
    return layout.rows, layout.cols


def cell_size_m(cell_layout: CellLayout, layout: PanelLayout) -> float:
    """Lit width of one cell in metres (the smaller side for WHOLE)."""
    if cell_layout is CellLayout.WHOLE:
        return min(layout.width_m, layout.height_m)
    if cell_layout is CellLayout.PANELS:
        return layout.panel_width_m
    return layout.led_pitch_m


def choose_cell_layout(
    distance_m: float,
    focal_px: float,
    layout: PanelLayout,
    min_cell_px: float = MIN_CELL_PX,
) -> CellLayout:
    """The finest cell layout whose cells span at least ``min_cell_px`` pixels.

    A cell of width ``w`` at distance ``d`` from the camera images to ``focal_px * w / d``
    pixels (pinhole model, panels facing the camera). With the default layout and the PoC
    camera (focal length 1371 px) that means LEDS up to about 3.7 m, PANELS up to about 14.6 m
    and WHOLE beyond. WHOLE is returned even when the whole array is smaller than
    ``min_cell_px``: it is the last resort, and whether the drone is detectable at all is the
    detectable range's business, not the modulator's.

    Raises:
        ValueError: a non-positive distance, focal length or minimum.
    """
    for name, value in (
        ("distance_m", distance_m),
        ("focal_px", focal_px),
        ("min_cell_px", min_cell_px),
    ):
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")
    for candidate in (CellLayout.LEDS, CellLayout.PANELS):
        cell_px = focal_px * cell_size_m(candidate, layout) / distance_m
        if _unusable(candidate, layout) is None and cell_px >= min_cell_px:
            return candidate
    return CellLayout.WHOLE


@dataclass(frozen=True)
class SymbolMap:
    """Roles of the cells of one multi-cell layout (cell coordinates, row-major)."""

    shape: tuple[int, int]
    pilots_on: tuple[Cell, ...]
    pilots_off: tuple[Cell, ...]
    clock: Cell
    """Counter bit 0: toggles every symbol."""
    guard: Cell
    """Tear guard: always the inverse of the clock."""
    counter_hi: Cell
    """Counter bit 1."""
    data: tuple[Cell, ...]
    """Data cells in the order their bits are sent."""


def _unusable(cell_layout: CellLayout, layout: PanelLayout) -> str | None:
    """Why ``cell_layout`` cannot be used on ``layout``, or None."""
    if cell_layout is CellLayout.WHOLE:
        return None
    r, c = cell_shape(cell_layout, layout)
    if r < 2 or c < 3:
        return (
            f"{cell_layout.value} needs at least 2x3 cells (5 for pilots, guard and counter, "
            f"one for data), the panel layout gives {r}x{c}"
        )
    if cell_layout is CellLayout.LEDS and (layout.panel_size < 2 or c < 4):
        return (
            "leds needs panels of at least 2x2 LEDs and 4 LED columns "
            f"(with 1x1 panels it equals panels), the panel layout gives {r}x{c} LEDs"
        )
    return None


def symbol_map(cell_layout: CellLayout, layout: PanelLayout) -> SymbolMap:
    """Pilot, tear-guard, counter and data cells of ``cell_layout`` on ``layout``.

    Raises:
        ValueError: WHOLE (it has no cell map), or a panel layout too small for the pilots.
    """
    if cell_layout is CellLayout.WHOLE:
        raise ValueError("the whole layout has a single cell and no symbol map")
    why = _unusable(cell_layout, layout)
    if why is not None:
        raise ValueError(why)
    r, c = cell_shape(cell_layout, layout)
    pilots_on = ((0, c - 1),)
    pilots_off: tuple[Cell, ...] = ((r - 1, 0),)
    if cell_layout is CellLayout.LEDS:
        # Next to the on pilot, in the same panel: a LEDS symbol is never uniform per panel.
        pilots_off += ((0, c - 2),)
    clock, guard = (r - 1, c - 1), (0, 0)
    fixed = set(pilots_on) | set(pilots_off) | {clock, guard}
    free = [(i, j) for i in range(r) for j in range(c) if (i, j) not in fixed]
    return SymbolMap((r, c), pilots_on, pilots_off, clock, guard, free[-1], tuple(free[:-1]))


def _data_bits_per_symbol(cell_layout: CellLayout, keying: Keying, layout: PanelLayout) -> float:
    """Data bits per symbol; for WHOLE OOK the mean over random data."""
    if cell_layout is CellLayout.WHOLE:
        return 2.0 if keying is Keying.COLOUR else 2 / sum(_OOK_RUNS)
    return len(symbol_map(cell_layout, layout).data) * _BITS_PER_CELL[keying]


def _expand(cells: npt.NDArray[np.uint8], layout: PanelLayout) -> npt.NDArray[np.uint8]:
    """Cell states to LED states: each cell fills its block of LEDs."""
    bh, bw = layout.rows // cells.shape[0], layout.cols // cells.shape[1]
    return np.repeat(np.repeat(cells, bh, axis=0), bw, axis=1)


def cells_to_grid(cells_rgb: Grid, layout: PanelLayout | None = None) -> Grid:
    """A receiver's per-cell colours ``(R, C, 3)`` as the LED grid the Demodulator reads.

    A receiver that resolves only the panels (3x3) or only the whole array (1x1) samples one
    colour per cell; every LED of the cell gets that colour.

    Raises:
        ValueError: not a uint8 ``(R, C, 3)`` array, or R x C does not divide the LED grid.
    """
    layout = layout if layout is not None else PanelLayout()
    if not isinstance(cells_rgb, np.ndarray) or cells_rgb.ndim != 3 or cells_rgb.shape[2] != 3:
        got = cells_rgb.shape if isinstance(cells_rgb, np.ndarray) else type(cells_rgb).__name__
        raise ValueError(f"cells_rgb must be an (R, C, 3) uint8 array, got {got}")
    if cells_rgb.dtype != np.uint8:
        raise ValueError(f"cells_rgb must have dtype uint8, got {cells_rgb.dtype}")
    r, c = cells_rgb.shape[:2]
    if r == 0 or c == 0 or layout.rows % r or layout.cols % c:
        raise ValueError(
            f"{r}x{c} cells do not divide the {layout.rows}x{layout.cols} LED grid evenly"
        )
    return _expand(cells_rgb, layout)


class Modulator:
    """Turns messages into LED symbols: ``(rows, cols, 3)`` uint8 RGB grids, one per symbol.

    Show each symbol for ``1 / symbol_rate_hz`` seconds, in order, and keep showing the last
    one until the next message (a WHOLE receiver reads a held last symbol as idle, not as data).
    The modulator is stateful: the symbol counter, the WHOLE line-code state and the message
    sequence number continue from one :meth:`encode` to the next, so messages can be shown
    back to back, and ``cell_layout`` may be changed between messages. The first multi-cell
    message after a change of layout (or the first ever) starts with its first symbol twice,
    so a receiver coming from WHOLE can confirm the change.

    Args:
        layout: the panel arrangement.
        cell_layout: initial cell layout (see :func:`choose_cell_layout`).
        keying: on-off or colour keying.
        colour: RGB of an "on" cell in OOK (red by default, the paper's choice against trees
            and sky). Colour keying uses the full channels instead.
        brightness: scale applied to every lit channel, in (0, 1]. The total current is
            capped separately, see :func:`led_tx.power.cap_current`.
        symbol_rate_hz: symbols per second.
        camera_fps: the receiving camera's frame rate; it must sample each symbol at least
            twice, so ``camera_fps >= 2 * symbol_rate_hz``.

    Raises:
        ValueError: any argument outside the range described above.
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
        self._cell_layout = CellLayout.WHOLE
        self.cell_layout = cell_layout
        self._counter = 0
        self._seq = 0
        self._whole_state = 0
        self._last_layout: CellLayout | None = None

    @property
    def cell_layout(self) -> CellLayout:
        """Cell layout used by the next :meth:`encode`; settable between messages."""
        return self._cell_layout

    @cell_layout.setter
    def cell_layout(self, value: CellLayout) -> None:
        value = CellLayout(value)
        why = _unusable(value, self.layout)
        if why is not None:
            raise ValueError(why)
        self._cell_layout = value

    @property
    def samples_per_symbol(self) -> float:
        """Camera frames per symbol (give it to the :class:`Demodulator`)."""
        return self.camera_fps / self.symbol_rate_hz

    @property
    def next_seq(self) -> int:
        """Sequence number the next message gets (16 bits, wraps)."""
        return self._seq

    def encode(self, message: bytes) -> list[Grid]:
        """The symbols carrying ``message`` in the current cell layout, in display order.

        Each is a fresh ``(rows, cols, 3)`` uint8 grid; put it in chain order with
        :meth:`PanelLayout.to_chain` and cap it with :func:`led_tx.power.cap_current`.

        Raises:
            TypeError: ``message`` is not bytes-like.
            ValueError: ``message`` is longer than 65535 bytes.
        """
        if not isinstance(message, bytes | bytearray | memoryview):
            raise TypeError(f"message must be bytes, got {type(message).__name__}")
        payload = bytes(message)
        if len(payload) > MAX_PAYLOAD:
            raise ValueError(
                f"message of {len(payload)} bytes exceeds the {MAX_PAYLOAD}-byte maximum"
            )
        cl = self._cell_layout
        bits = frame_bits(_LAYOUT_ID[cl], _KEYING_ID[self.keying], self._seq, payload)
        self._seq = (self._seq + 1) & 0xFFFF
        if cl is CellLayout.WHOLE:
            if self._last_layout is not CellLayout.WHOLE:
                # A receiver restarts the WHOLE line code at a layout change from "off".
                self._whole_state = 0
            states = self._whole_states(bits)
            symbols = [np.full((1, 1), s, dtype=np.uint8) for s in states]
        else:
            symbols = self._multi_cells(cl, bits)
            if self._last_layout is not cl:
                # Shown for two symbol periods, so a receiver sees the new layout in at least
                # two camera frames and can confirm the change (see Demodulator).
                symbols.insert(0, symbols[0])
        self._last_layout = cl
        return [self._palette[_expand(cells, self.layout)] for cells in symbols]

    def _whole_states(self, frame: Bits) -> list[int]:
        preamble = np.zeros(_PREAMBLE_BITS, dtype=np.uint8)
        out: list[int] = []
        state = self._whole_state
        if self.keying is Keying.OOK:
            bits = np.concatenate([preamble, frame, np.zeros(1, dtype=np.uint8)])
            for bit in bits.tolist():
                state ^= 1
                out.extend([state] * _OOK_RUNS[bit])
        else:
            bits = np.concatenate([preamble, frame])
            for hi, lo in bits.reshape(-1, 2).tolist():
                state ^= _COLOUR_CODE[(hi << 1) | lo]
                out.append(state)
        self._whole_state = state
        return out

    def _multi_cells(self, cl: CellLayout, bits: Bits) -> list[npt.NDArray[np.uint8]]:
        smap = symbol_map(cl, self.layout)
        per_cell = _BITS_PER_CELL[self.keying]
        per_symbol = len(smap.data) * per_cell
        n_symbols = -(-len(bits) // per_symbol)
        padded = np.zeros(n_symbols * per_symbol, dtype=np.uint8)
        padded[: len(bits)] = bits
        if per_cell == 3:
            padded = (4 * padded[0::3] + 2 * padded[1::3] + padded[2::3]).astype(np.uint8)
        values = padded.reshape(n_symbols, len(smap.data))
        data_r = np.array([p[0] for p in smap.data])
        data_c = np.array([p[1] for p in smap.data])
        full = _FULL[self.keying]
        out = []
        for k in range(n_symbols):
            cells = np.zeros(smap.shape, dtype=np.uint8)
            for p in smap.pilots_on:
                cells[p] = full
            cells[smap.clock] = full * (self._counter & 1)
            cells[smap.guard] = full * (1 - (self._counter & 1))
            cells[smap.counter_hi] = full * ((self._counter >> 1) & 1)
            cells[data_r, data_c] = values[k]
            out.append(cells)
            self._counter = (self._counter + 1) & 3
        return out


@dataclass
class DemodStats(ParserStats):
    """What a :class:`Demodulator` saw. Every refused or lost thing is counted here.

    Attributes:
        messages: messages returned (CRC-32 good).
        crc_failures: complete frames whose CRC-32 failed; never returned.
        bad_headers: sync words whose header failed its CRC-16 or announced another cell
            layout or keying than the symbols carry.
        frames_lost: frames abandoned half-way (missed symbol, timing error, layout change),
            or whose sync word arrived damaged (a 1 bit between frames that does not begin
            a sync word).
        seq_gaps: messages missing between two received ones, by sequence number.
        samples: grids fed.
        symbols: distinct symbols read (multi-cell: new counter values).
        repeated_symbols: grids showing a symbol already read (same counter), dropped. At two
            camera frames per symbol about half of all samples are repeats.
        missed_symbols: symbols missing by the counter (multi-cell) or by an even-weight
            colour change (WHOLE colour); also the first multi-cell grid after WHOLE when
            no second sample of its symbol confirmed it (it was not read).
        timing_errors: WHOLE runs of a length no symbol sequence gives (missed or repeated).
        torn_samples: grids whose tear guard equals the clock: captured while the LEDs
            changed symbol (rolling shutter); skipped. Also the first multi-cell grid after
            WHOLE when the grid after it shows its counter with other cells (a tear from the
            WHOLE symbol, which the guard cannot catch).
        unrecognised_samples: grids matching no cell layout's pilots; skipped.
        layout_changes: cell layout changes followed.
    """

    samples: int = 0
    symbols: int = 0
    repeated_symbols: int = 0
    missed_symbols: int = 0
    timing_errors: int = 0
    torn_samples: int = 0
    unrecognised_samples: int = 0
    layout_changes: int = 0


class Demodulator:
    """Pure decoder: LED grids sampled by a receiver back to messages.

    Feed it one ``(rows, cols, 3)`` RGB grid per camera frame, oriented upright (see
    :func:`find_orientation`); a receiver that resolves only panels, or only the whole array,
    fills each LED of a cell with the cell's colour. A channel above ``threshold`` is on.
    The cell layout is found per grid and followed (a change from WHOLE once a second grid
    confirms it); the keying is configuration shared with the :class:`Modulator` (and checked
    against every message header). Everything dropped is counted in :attr:`stats`.

    Args:
        layout: the panel arrangement.
        keying: the keying the transmitter uses.
        samples_per_symbol: camera frames per symbol (``Modulator.samples_per_symbol``);
            the WHOLE layout measures symbol runs in it. Use 1 to feed one grid per symbol.
        threshold: channel value above which a channel counts as on.

    Raises:
        ValueError: ``samples_per_symbol`` < 1 or ``threshold`` outside 0..254.
    """

    def __init__(
        self,
        layout: PanelLayout | None = None,
        keying: Keying = Keying.OOK,
        samples_per_symbol: float = 2.0,
        threshold: int = 16,
    ) -> None:
        self.layout = layout if layout is not None else PanelLayout()
        self.keying = Keying(keying)
        if not samples_per_symbol >= 1:
            raise ValueError(f"samples_per_symbol must be >= 1, got {samples_per_symbol!r}")
        if not 0 <= threshold <= 254:
            raise ValueError(f"threshold must be in 0..254, got {threshold!r}")
        self.samples_per_symbol = float(samples_per_symbol)
        self.threshold = int(threshold)
        self.stats = DemodStats()
        self._parser = FrameParser(self.stats)
        self._maps = {
            cl: symbol_map(cl, self.layout)
            for cl in (CellLayout.PANELS, CellLayout.LEDS)
            if _unusable(cl, self.layout) is None
        }
        self._layout: CellLayout | None = None
        self._counter: int | None = None
        self._pending: _Found | None = None
        self._reset_whole()

    @property
    def cell_layout(self) -> CellLayout | None:
        """Cell layout of the last recognised grid."""
        return self._layout

    def feed(self, samples: Iterable[Grid] | Grid) -> list[bytes]:
        """Decode grids; return the messages completed by them (CRC-32 good), in order.

        Raises:
            ValueError: a grid of the wrong shape or dtype.
        """
        if isinstance(samples, np.ndarray) and samples.ndim == 3:
            samples = [samples]
        out: list[bytes] = []
        for sample in samples:
            self.stats.samples += 1
            states = self._states(sample)
            found = self._classify(states)
            if self._pending is not None:
                pending, self._pending = self._pending, None
                if found is not None and found[0] is pending[0]:
                    self._change(pending[0])
                    out.extend(self._confirm(pending, found))
                else:
                    self._unrecognised()
            if found is None:
                self._unrecognised()
            elif self._layout is CellLayout.WHOLE and found[0] is not CellLayout.WHOLE:
                # From WHOLE, a change is believed once a second grid confirms it: a WHOLE
                # symbol change torn by the shutter (lit rows above dark rows) can pass for a
                # multi-cell grid, but only for one sample. Torn multi-cell grids never pass
                # for another layout (their static pilots), so other changes are immediate.
                self._pending = found
            else:
                if found[0] is not self._layout:
                    self._change(found[0])
                out.extend(self._decode(*found))
        return out

    def _decode(
        self, cl: CellLayout, states: npt.NDArray[np.uint8], cells: npt.NDArray[np.uint8]
    ) -> list[bytes]:
        if cl is CellLayout.WHOLE:
            bits = self._whole(int(states[0, 0]))
        else:
            bits = self._multi(self._maps[cl], cells)
        if bits is None or not len(bits):
            return []
        return [f.payload for f in self._parser.push(bits)]

    def _confirm(self, pending: _Found, found: _Found) -> list[bytes]:
        """Settle the grid that announced a change from WHOLE, now that ``found`` confirms it.

        The tear guard cannot vouch for that grid: its predecessor was a WHOLE symbol, whose
        one colour fills the guard's corner lit or dark whatever the clock shows, so a capture
        torn between the last WHOLE symbol and the first multi-cell one passes the guard with
        some data cells still showing the WHOLE colour. Only the grid after it can be trusted
        (its predecessor is of its own layout), and the Modulator shows the first symbol after
        a change of layout twice, so that grid normally shows the same symbol. The pending
        grid is therefore read only if it equals the confirming one (which then counts as a
        repeat); otherwise it is dropped, as a tear if it carries the confirming grid's
        counter, else as a missed symbol (a symbol the receiver could not verify), so that
        a frame starting in it is not lost without a count.
        """
        if (pending[2] == found[2]).all():
            return self._decode(*pending)
        smap = self._maps[found[0]]
        counted = _counter_of(pending[2], smap)
        if counted is not None and counted == _counter_of(found[2], smap):
            self.stats.torn_samples += 1
        else:
            self.stats.missed_symbols += 1
        return []

    def _unrecognised(self) -> None:
        self.stats.unrecognised_samples += 1
        if self._layout is CellLayout.WHOLE:
            # A WHOLE symbol change caught mid-readout: count the sample to the run in
            # progress, as a threshold would assign a blurred exposure.
            self._whole(self._prev_state)

    def _states(self, sample: object) -> npt.NDArray[np.uint8]:
        shape = (self.layout.rows, self.layout.cols, 3)
        if not isinstance(sample, np.ndarray) or sample.shape != shape:
            got = sample.shape if isinstance(sample, np.ndarray) else type(sample).__name__
            raise ValueError(f"a sample must be a uint8 array of shape {shape}, got {got}")
        if sample.dtype != np.uint8:
            raise ValueError(f"a sample must have dtype uint8, got {sample.dtype}")
        return _led_states(sample, self.threshold)

    def _classify(self, states: npt.NDArray[np.uint8]) -> _Found | None:
        if (states == states[0, 0]).all():
            return CellLayout.WHOLE, states, states[:1, :1]
        for cl, smap in self._maps.items():
            cells = _cells_of(states, cl, self.layout)
            if cells is not None and _pilots_ok(cells, smap):
                return cl, states, cells
        return None

    def _change(self, cl: CellLayout) -> None:
        if self._layout is not None:
            self.stats.layout_changes += 1
        self._parser.abandon(at_boundary=True)
        self._parser.expect(_LAYOUT_ID[cl], _KEYING_ID[self.keying])
        self._layout = cl
        self._counter = None
        self._reset_whole()

    def _multi(self, smap: SymbolMap, cells: npt.NDArray[np.uint8]) -> Bits | None:
        counter = _counter_of(cells, smap)
        if counter is None:
            self.stats.torn_samples += 1
            return None
        if self._counter is not None:
            step = (counter - self._counter) & 3
            if step == 0:
                self.stats.repeated_symbols += 1
                return None
            if step > 1:
                self.stats.missed_symbols += step - 1
                self._parser.abandon()
        self._counter = counter
        self.stats.symbols += 1
        values = np.array([cells[p] for p in smap.data], dtype=np.uint8)
        if self.keying is Keying.OOK:
            ook: Bits = (values != 0).astype(np.uint8)
            return ook
        bits: Bits = np.unpackbits(values[:, None], axis=1)[:, 5:].ravel()
        return bits

    def _reset_whole(self) -> None:
        # The run in progress began unseen: treat it as idle, so its length is not judged.
        self._prev_state = 0
        self._run = 0
        self._idle = True

    def _whole(self, state: int) -> Bits | None:
        s = self.samples_per_symbol
        ook = self.keying is Keying.OOK
        same = (state != 0) == (self._prev_state != 0) if ook else state == self._prev_state
        if same:
            self._run += 1
            if not self._idle and self._run >= _IDLE_SYMBOLS * s:
                self._went_idle()
            return None
        run, prev, known = self._run, self._prev_state, not self._idle
        self._prev_state, self._run, self._idle = state, 1, False
        if ook:
            if not known:
                return None
            for bit, k in enumerate(_OOK_RUNS):
                if abs(run - k * s) <= s / 2:
                    self.stats.symbols += k
                    return np.array([bit], dtype=np.uint8)
            self._timing_error()
            return None
        if known and run > 1.5 * s:
            self._timing_error()
        change = state ^ prev
        if change not in _COLOUR_DECODE:
            self.stats.missed_symbols += 1
            self._parser.abandon()
            return None
        self.stats.symbols += 1
        d = _COLOUR_DECODE[change]
        return np.array([d >> 1, d & 1], dtype=np.uint8)

    def _timing_error(self) -> None:
        # A run no symbol sequence produces: a symbol was missed or shown (sampled) too long.
        self.stats.timing_errors += 1
        self._parser.abandon()

    def _went_idle(self) -> None:
        # Held for _IDLE_SYMBOLS symbols: idle between messages, or, mid-frame, a stall.
        self._idle = True
        if self._parser.in_frame:
            self.stats.timing_errors += 1
        self._parser.abandon(at_boundary=True)


def _led_states(sample: Grid, threshold: int) -> npt.NDArray[np.uint8]:
    """Per-LED 3-bit state (R<<2 | G<<1 | B) of an RGB grid, a channel on above threshold."""
    on = (sample > threshold).astype(np.uint8)
    return (4 * on[..., 0] + 2 * on[..., 1] + on[..., 2]).astype(np.uint8)


def _cells_of(
    states: npt.NDArray[np.uint8], cl: CellLayout, layout: PanelLayout
) -> npt.NDArray[np.uint8] | None:
    """Cell states of a LED-state grid in layout ``cl``, or None if a cell is not uniform."""
    if cl is CellLayout.LEDS:
        return states
    n = layout.panel_size
    blocks = states.reshape(layout.panel_rows, n, layout.panel_cols, n)
    cells = blocks[:, 0, :, 0]
    if not (blocks == cells[:, None, :, None]).all():
        return None
    return cells


def _counter_of(cells: npt.NDArray[np.uint8], smap: SymbolMap) -> int | None:
    """The symbol counter of a multi-cell grid, or None if its guard shows it torn."""
    clock = int(cells[smap.clock] != 0)
    if clock == int(cells[smap.guard] != 0):
        return None
    return (int(cells[smap.counter_hi] != 0) << 1) | clock


def _pilots_ok(cells: npt.NDArray[np.uint8], smap: SymbolMap) -> bool:
    return all(cells[p] != 0 for p in smap.pilots_on) and all(
        cells[p] == 0 for p in smap.pilots_off
    )


@dataclass(frozen=True)
class Orientation:
    """A rotation and mirror of a sampled grid: ``np.rot90(fliplr(g) if mirrored, turns)``."""

    turns: int
    """Counter-clockwise quarter turns (as ``np.rot90``), applied after the mirror."""
    mirrored: bool


def orient(grid: Grid, orientation: Orientation) -> Grid:
    """Apply ``orientation`` to a grid (the first two axes)."""
    g = np.fliplr(grid) if orientation.mirrored else grid
    return np.ascontiguousarray(np.rot90(g, orientation.turns))


def find_orientation(
    samples: Sequence[Grid],
    cell_layout: CellLayout,
    layout: PanelLayout | None = None,
    threshold: int = 16,
) -> Orientation | None:
    """The orientation that makes sampled grids upright, from their pilots and counter.

    ``samples`` are consecutive grids of one stream, as seen (repeats and torn grids are
    fine, missed symbols are not). A grid seen rotated or mirrored is made upright by
    :func:`orient` with the result. The static-on and static-off corners (diagonally
    opposite) and the two toggling corners (guard and clock) rule out every rotation and
    mirror image but the reflection across the diagonal through the static corners, which
    swaps guard and clock; the symbol counter rules that out, as it counts up only when read
    from the real clock and counter cells. With too few distinct symbols (a single one, or a
    counter that happens to count up either way) the answer is ambiguous and None is returned,
    as it is when no orientation fits.

    Raises:
        ValueError: ``cell_layout`` is WHOLE (a single cell has no orientation).
    """
    layout = layout if layout is not None else PanelLayout()
    smap = symbol_map(cell_layout, layout)
    fits: list[Orientation] = []
    for mirrored in (False, True):
        for turns in range(4):
            o = Orientation(turns, mirrored)
            counters: list[int] = []
            ok = True
            for sample in samples:
                g = orient(sample, o)
                if g.shape != (layout.rows, layout.cols, 3):
                    ok = False
                    break
                cells = _cells_of(_led_states(g, threshold), cell_layout, layout)
                if cells is None or not _pilots_ok(cells, smap):
                    ok = False
                    break
                clock = int(cells[smap.clock] != 0)
                if clock == int(cells[smap.guard] != 0):
                    continue  # torn between two symbols
                counter = (int(cells[smap.counter_hi] != 0) << 1) | clock
                if not counters or counters[-1] != counter:
                    counters.append(counter)
            steps = [(b - a) & 3 for a, b in zip(counters, counters[1:], strict=False)]
            if ok and steps and all(step == 1 for step in steps):
                fits.append(o)
    return fits[0] if len(fits) == 1 else None


@dataclass(frozen=True)
class BitRate:
    """Bit rates of one cell layout and keying.

    Attributes:
        raw_bps: every cell bit of every symbol (cells x bits per cell x symbol rate).
        data_bps: bits available to frames after pilots, counter and line code (WHOLE OOK:
            the mean over random data).
        net_bps: payload bits per second for back-to-back messages of ``message_bytes``
            pseudo-random bytes in one layout, after framing, padding and preamble.
    """

    cell_layout: CellLayout
    keying: Keying
    cells: int
    raw_bps: float
    data_bps: float
    net_bps: float
    message_bytes: int
    symbols_per_message: int


def bit_rates(
    layout: PanelLayout | None = None,
    symbol_rate_hz: float = 30.0,
    message_bytes: int = 64,
) -> list[BitRate]:
    """Raw, data and net bit rate of every usable cell layout in both keyings.

    Raises:
        ValueError: a non-positive symbol rate or a message size outside 1..65535.
    """
    layout = layout if layout is not None else PanelLayout()
    if not symbol_rate_hz > 0:
        raise ValueError(f"symbol_rate_hz must be > 0, got {symbol_rate_hz!r}")
    if not 1 <= message_bytes <= MAX_PAYLOAD:
        raise ValueError(f"message_bytes must be in 1..{MAX_PAYLOAD}, got {message_bytes!r}")
    # Deterministic pseudo-random payload: the WHOLE OOK run-length code depends on the data.
    payload = np.random.default_rng(0).integers(0, 256, message_bytes, dtype=np.uint8).tobytes()
    rows = []
    for cl in CellLayout:
        if _unusable(cl, layout) is not None:
            continue
        r, c = cell_shape(cl, layout)
        for keying in Keying:
            mod = Modulator(
                layout, cl, keying, symbol_rate_hz=symbol_rate_hz, camera_fps=2 * symbol_rate_hz
            )
            mod.encode(payload)  # the first message after a change of layout is one longer
            n = len(mod.encode(payload))
            rows.append(
                BitRate(
                    cell_layout=cl,
                    keying=keying,
                    cells=r * c,
                    raw_bps=r * c * _BITS_PER_CELL[keying] * symbol_rate_hz,
                    data_bps=_data_bits_per_symbol(cl, keying, layout) * symbol_rate_hz,
                    net_bps=8 * message_bytes * symbol_rate_hz / n,
                    message_bytes=message_bytes,
                    symbols_per_message=n,
                )
            )
    return rows
