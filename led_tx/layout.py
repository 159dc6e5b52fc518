"""Panel layout: where each LED of the WS2812B chain sits in the logical grid.

A drone carries ``panel_rows x panel_cols`` square panels of ``panel_size x panel_size``
WS2812B LEDs, daisy-chained into one data line. The modulator thinks in a logical grid
(row 0 at the top, column 0 on the left, as the camera sees the panels' front face); the
firmware receives colours in chain order. :class:`PanelLayout` maps between the two.

Conventions (one place for this fact, used by the modulator, the driver and the receiver):

- Panels are numbered by their grid position ``(panel_row, panel_col)``.
- ``panel_order`` says in which order the data line visits the panels: ``PROGRESSIVE``
  (row by row, each row left to right), ``SERPENTINE`` (row by row, even rows left to right,
  odd rows right to left), or an explicit tuple of ``(panel_row, panel_col)`` in chain order.
- ``wiring`` is the order inside a panel in the panel's own frame, starting at its data-in
  corner (the panel's own top-left): ``PROGRESSIVE`` or ``SERPENTINE`` as above.
- ``rotations`` gives, per panel in grid row-major order, how the panel is mounted: 0, 90,
  180 or 270 degrees clockwise, as seen from the front. A single int applies to every panel.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

__all__ = ["ChainOrder", "PanelLayout"]

_ROTATIONS = (0, 90, 180, 270)


class ChainOrder(enum.StrEnum):
    """Order in which a data line visits a grid (of panels, or of LEDs inside a panel)."""

    PROGRESSIVE = "progressive"
    SERPENTINE = "serpentine"


def _walk(rows: int, cols: int, order: ChainOrder) -> list[tuple[int, int]]:
    """Grid positions in the order the data line visits them."""
    out: list[tuple[int, int]] = []
    for r in range(rows):
        cs = range(cols)
        if order is ChainOrder.SERPENTINE and r % 2 == 1:
            cs = range(cols - 1, -1, -1)
        out.extend((r, c) for c in cs)
    return out


def _rotate(r: int, c: int, n: int, degrees: int) -> tuple[int, int]:
    """Where a panel's own LED (r, c) lands once the panel is turned clockwise."""
    if degrees == 0:
        return r, c
    if degrees == 90:
        return c, n - 1 - r
    if degrees == 180:
        return n - 1 - r, n - 1 - c
    return n - 1 - c, r


@dataclass(frozen=True)
class PanelLayout:
    """Arrangement, chain order and physical size of the LED panels on one drone.

    The default is the PoC: 3x3 panels of 4x4 LEDs (a 12x12 grid, 144 LEDs), both the panel
    order and the wiring inside each panel serpentine, no panel rotated. ``led_pitch_m``
    (8 mm) and ``panel_gap_m`` (2 mm) are configuration: they decide what a camera can
    resolve and therefore which cell layout the modulator picks
    (:func:`led_tx.pilot.choose_cell_layout`).

    Raises:
        ValueError: a count below 1, a rotation other than 0/90/180/270, a rotations tuple
            of the wrong length, an explicit panel order that is not a permutation of the
            panel grid, or a non-positive pitch / negative gap.
    """

    panel_rows: int = 3
    panel_cols: int = 3
    panel_size: int = 4
    panel_order: ChainOrder | tuple[tuple[int, int], ...] = ChainOrder.SERPENTINE
    wiring: ChainOrder = ChainOrder.SERPENTINE
    rotations: int | tuple[int, ...] = 0
    led_pitch_m: float = 0.008
    panel_gap_m: float = 0.002
    _chain_of_grid: npt.NDArray[np.intp] = field(init=False, repr=False, compare=False)
    _grid_of_chain: npt.NDArray[np.intp] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("panel_rows", "panel_cols", "panel_size"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        n_panels = self.panel_rows * self.panel_cols
        if isinstance(self.rotations, int):
            rotations: tuple[int, ...] = (self.rotations,) * n_panels
        else:
            rotations = tuple(self.rotations)
        if len(rotations) != n_panels:
            raise ValueError(
                f"rotations needs one entry per panel ({n_panels}), got {len(rotations)}"
            )
        for rot in rotations:
            if rot not in _ROTATIONS:
                raise ValueError(f"panel rotation must be one of {_ROTATIONS}, got {rot!r}")
        object.__setattr__(self, "rotations", rotations)
        if isinstance(self.panel_order, str):
            object.__setattr__(self, "panel_order", ChainOrder(self.panel_order))
        else:
            order = tuple((int(r), int(c)) for r, c in self.panel_order)
            expected = {(r, c) for r in range(self.panel_rows) for c in range(self.panel_cols)}
            if len(order) != n_panels or set(order) != expected:
                raise ValueError(
                    f"explicit panel_order must list each of the {n_panels} panel positions "
                    f"(panel_row, panel_col) exactly once, got {order!r}"
                )
            object.__setattr__(self, "panel_order", order)
        object.__setattr__(self, "wiring", ChainOrder(self.wiring))
        if not self.led_pitch_m > 0:
            raise ValueError(f"led_pitch_m must be > 0, got {self.led_pitch_m!r}")
        if not self.panel_gap_m >= 0:
            raise ValueError(f"panel_gap_m must be >= 0, got {self.panel_gap_m!r}")
        table = self._build_map()
        inverse = np.empty(self.n_leds, dtype=np.intp)
        inverse[table.ravel()] = np.arange(self.n_leds)
        inverse.setflags(write=False)
        object.__setattr__(self, "_chain_of_grid", table)
        object.__setattr__(self, "_grid_of_chain", inverse)

    def _build_map(self) -> npt.NDArray[np.intp]:
        n = self.panel_size
        if isinstance(self.panel_order, ChainOrder):
            panels = _walk(self.panel_rows, self.panel_cols, self.panel_order)
        else:
            panels = list(self.panel_order)
        inside = _walk(n, n, self.wiring)
        assert isinstance(self.rotations, tuple)
        table = np.full((self.rows, self.cols), -1, dtype=np.intp)
        index = 0
        for pr, pc in panels:
            rot = self.rotations[pr * self.panel_cols + pc]
            for lr, lc in inside:
                gr, gc = _rotate(lr, lc, n, rot)
                table[pr * n + gr, pc * n + gc] = index
                index += 1
        table.setflags(write=False)
        return table

    @property
    def rows(self) -> int:
        """LED rows of the logical grid."""
        return self.panel_rows * self.panel_size

    @property
    def cols(self) -> int:
        """LED columns of the logical grid."""
        return self.panel_cols * self.panel_size

    @property
    def n_leds(self) -> int:
        """LEDs in the chain."""
        return self.rows * self.cols

    @property
    def panel_width_m(self) -> float:
        """Lit extent of one panel (``panel_size`` LED pitches), metres."""
        return self.panel_size * self.led_pitch_m

    @property
    def width_m(self) -> float:
        """Width of the whole panel array, gaps included, metres."""
        return self.panel_cols * self.panel_width_m + (self.panel_cols - 1) * self.panel_gap_m

    @property
    def height_m(self) -> float:
        """Height of the whole panel array, gaps included, metres."""
        return self.panel_rows * self.panel_width_m + (self.panel_rows - 1) * self.panel_gap_m

    def chain_index(self, row: int, col: int) -> int:
        """Chain index (0 = first LED after the Arduino) of grid position (row, col).

        Raises:
            ValueError: (row, col) outside the grid.
        """
        if not (0 <= row < self.rows and 0 <= col < self.cols):
            raise ValueError(
                f"grid position ({row}, {col}) outside the {self.rows}x{self.cols} grid"
            )
        return int(self._chain_of_grid[row, col])

    def grid_position(self, index: int) -> tuple[int, int]:
        """Grid position (row, col) of chain index ``index``.

        Raises:
            ValueError: index outside 0..n_leds-1.
        """
        if not 0 <= index < self.n_leds:
            raise ValueError(f"chain index {index} outside 0..{self.n_leds - 1}")
        flat = int(self._grid_of_chain[index])
        return divmod(flat, self.cols)

    def to_chain(self, grid: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """Reorder a ``(rows, cols, 3)`` uint8 RGB grid into ``(n_leds, 3)`` chain order.

        Raises:
            ValueError: wrong shape or dtype.
        """
        _check_rgb(grid, (self.rows, self.cols, 3), "grid")
        flat = grid.reshape(self.n_leds, 3)
        return np.ascontiguousarray(flat[self._grid_of_chain])

    def from_chain(self, chain: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """Inverse of :meth:`to_chain`: ``(n_leds, 3)`` chain order to a ``(rows, cols, 3)`` grid.

        Raises:
            ValueError: wrong shape or dtype.
        """
        _check_rgb(chain, (self.n_leds, 3), "chain")
        grid = chain[self._chain_of_grid.ravel()].reshape(self.rows, self.cols, 3)
        return np.ascontiguousarray(grid)


def _check_rgb(array: object, shape: tuple[int, ...], name: str) -> None:
    if not isinstance(array, np.ndarray):
        raise ValueError(f"{name} must be a numpy array of shape {shape}, got {type(array)}")
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if array.dtype != np.uint8:
        raise ValueError(f"{name} must have dtype uint8, got {array.dtype}")
