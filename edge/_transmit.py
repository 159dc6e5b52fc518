"""What each drone's panel shows over time: led_tx symbols on a display clock (pure, no I/O).

A :class:`PanelTransmitter` wraps one :class:`led_tx.Modulator`, shows its symbols back to
back at ``symbol_rate_hz`` from ``start_s`` and remembers every message it sent, so a
measurement can compare the bits sent with the bits received. Before the first symbol the
panel is dark; after the last one it keeps showing it, as the transmitter does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from led_tx import CellLayout
from led_tx.modulations import AnyModulator

Grid = npt.NDArray[np.uint8]
FloatGrid = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SentMessage:
    """One message put on the panel: its payload and the symbols that carried it."""

    payload: bytes
    cell_layout: CellLayout
    first_symbol: int
    end_symbol: int  # one past the last symbol

    def shown_by(self, t_s: float, start_s: float, symbol_rate_hz: float) -> bool:
        """Was the whole message on the panel before ``t_s``?"""
        return start_s + self.end_symbol / symbol_rate_hz <= t_s


class PanelTransmitter:
    """One drone's panel: messages of random bytes, encoded and shown back to back.

    Args:
        drone_id: written into the first byte of every payload (the rest is random), so a
            received message names its sender.
        modulator: the led_tx modulator (its keying, colour and brightness are the panel's).
        layout_for: called before each message with the display time; returns the cell
            layout to use (e.g. :func:`led_tx.choose_cell_layout` at the drone's distance).
        message_bytes: payload size.
        seed: random payloads.
        start_s: when the first symbol appears.
        clock_ppm: the panel's symbol clock runs this many parts per million fast (negative:
            slow) against the camera's: the two are not locked.
        payload_for: called with the message's number (0, 1, ...) and display time, returns
            its payload instead of random bytes (e.g. ``flight run``'s telemetry).
    """

    def __init__(
        self,
        drone_id: int,
        modulator: AnyModulator,
        layout_for: Callable[[float], CellLayout] | None = None,
        message_bytes: int = 16,
        seed: int = 0,
        start_s: float = 0.0,
        clock_ppm: float = 0.0,
        payload_for: Callable[[int, float], bytes] | None = None,
    ) -> None:
        if not 2 <= message_bytes <= 4096:
            raise ValueError(f"message_bytes must be in 2..4096, got {message_bytes!r}")
        self.drone_id = drone_id
        self.modulator = modulator
        self.layout_for = layout_for
        self.payload_for = payload_for
        self.message_bytes = message_bytes
        self.start_s = float(start_s)
        if not abs(clock_ppm) < 1e5:
            raise ValueError(f"clock_ppm must be within +-100000, got {clock_ppm!r}")
        self.clock_ppm = float(clock_ppm)
        self.symbol_rate_hz = modulator.symbol_rate_hz * (1 + self.clock_ppm * 1e-6)
        self.sent: list[SentMessage] = []
        self._rng = np.random.default_rng(seed)
        self._symbols: list[Grid] = []
        layout = modulator.layout
        self._dark = np.zeros((layout.rows, layout.cols, 3), dtype=np.uint8)

    def _extend(self, upto: int) -> None:
        while len(self._symbols) <= upto:
            t = self.start_s + len(self._symbols) / self.symbol_rate_hz
            if self.layout_for is not None:
                self.modulator.cell_layout = self.layout_for(t)
            if self.payload_for is not None:
                payload = self.payload_for(len(self.sent), t)
            else:
                body = self._rng.integers(0, 256, self.message_bytes - 1, dtype=np.uint8)
                payload = bytes([self.drone_id & 0xFF]) + body.tobytes()
            first = len(self._symbols)
            self._symbols.extend(self.modulator.encode(payload))
            self.sent.append(
                SentMessage(payload, self.modulator.cell_layout, first, len(self._symbols))
            )

    def symbol_index(self, t_s: float) -> int:
        """Index of the symbol on the panel at ``t_s`` (-1 before the first)."""
        return math.floor((t_s - self.start_s) * self.symbol_rate_hz + 1e-9)

    def grid_at(self, t_s: float) -> Grid:
        """The LED grid (rows, cols, 3) uint8 RGB on the panel at ``t_s``."""
        k = self.symbol_index(t_s)
        if k < 0:
            return self._dark
        self._extend(k)
        return self._symbols[k]

    def exposed(self, t0_s: float, t1_s: float) -> FloatGrid:
        """The mean LED grid over an exposure ``[t0, t1)``: symbols weighted by time shown."""
        if not t1_s > t0_s:
            return self.grid_at(t0_s).astype(np.float64)
        k0, k1 = self.symbol_index(t0_s), self.symbol_index(t1_s - 1e-12)
        if k0 == k1:
            return self.grid_at(t0_s).astype(np.float64)
        acc = np.zeros(self._dark.shape, dtype=np.float64)
        edge = t0_s
        for k in range(k0, k1 + 1):
            end = min(t1_s, self.start_s + (k + 1) / self.symbol_rate_hz)
            acc += (end - edge) * self.grid_at(edge)
            edge = end
        return acc / (t1_s - t0_s)

    def sent_by(self, t_s: float) -> list[SentMessage]:
        """Messages whose every symbol had been shown by ``t_s``."""
        return [m for m in self.sent if m.shown_by(t_s, self.start_s, self.symbol_rate_hz)]
