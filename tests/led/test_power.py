"""Current estimate and cap of the WS2812B chain."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from led_tx.layout import PanelLayout
from led_tx.pilot import CellLayout, Demodulator, Keying, Modulator
from led_tx.power import DEFAULT_BUDGET_A, cap_current, estimate_current_a

frames = arrays(np.uint8, (144, 3))


def test_full_white_matches_the_datasheet_model() -> None:
    white = np.full((144, 3), 255, dtype=np.uint8)
    # 144 LEDs x (3 channels x 20 mA + 1 mA idle)
    assert estimate_current_a(white) == pytest.approx(144 * 0.061)
    assert estimate_current_a(np.zeros((144, 3), dtype=np.uint8)) == pytest.approx(0.144)
    half_red = np.zeros((12, 12, 3), dtype=np.uint8)
    half_red[..., 0] = 51  # a grid works as well as a chain
    assert estimate_current_a(half_red) == pytest.approx(144 * (0.004 + 0.001))


@given(frames, st.floats(0.2, 9.0))
def test_the_cap_holds_for_any_frame(frame: np.ndarray, budget: float) -> None:
    scaled, scale, message = cap_current(frame, budget)
    assert estimate_current_a(scaled) <= budget
    assert scaled.dtype == np.uint8 and scaled.shape == frame.shape
    assert (scaled <= frame).all()
    if estimate_current_a(frame) <= budget:
        assert scaled is frame and scale == 1.0 and message is None
    else:
        assert 0 < scale < 1
        assert message is not None and "budget" in message
        # Dimming is uniform: no channel scaled by more than the reported factor.
        assert (scaled >= np.floor(frame * scale) - 1).all()


def test_full_white_is_dimmed_and_reported() -> None:
    white = np.full((144, 3), 255, dtype=np.uint8)
    scaled, scale, message = cap_current(white)
    assert DEFAULT_BUDGET_A == 2.0
    assert estimate_current_a(scaled) <= 2.0
    assert estimate_current_a(scaled) > 1.9  # dimmed to the budget, not beyond
    assert scale == pytest.approx((2.0 - 0.144) / (8.784 - 0.144), rel=1e-6)
    assert message is not None and "8.78 A" in message and "2.00 A" in message


def test_the_default_red_modulation_stays_within_budget() -> None:
    """Red OOK at brightness 0.5 never needs dimming, even with every LED cell lit."""
    mod = Modulator(cell_layout=CellLayout.LEDS, keying=Keying.OOK)
    layout = PanelLayout()
    for symbol in mod.encode(b"\xff" * 200):
        chain = layout.to_chain(symbol)
        assert cap_current(chain).message is None


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="last axis of 3"):
        estimate_current_a(np.zeros((144, 4), dtype=np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        cap_current(np.zeros((144, 3), dtype=np.int16))
    with pytest.raises(ValueError, match="idle current"):
        cap_current(np.zeros((144, 3), dtype=np.uint8), budget_a=0.1)


def test_capped_symbols_still_decode() -> None:
    """Dimming to the budget keeps every lit channel above the receiver's threshold."""
    layout = PanelLayout()
    mod = Modulator(cell_layout=CellLayout.LEDS, keying=Keying.COLOUR, brightness=1.0)
    message = b"\xff" * 300  # mostly white cells: far over budget at full brightness
    shown = []
    dimmed = 0
    for symbol in mod.encode(message):
        capped, scale, note = cap_current(layout.to_chain(symbol))
        dimmed += note is not None
        assert estimate_current_a(capped) <= DEFAULT_BUDGET_A
        shown.append(layout.from_chain(capped))
    assert dimmed >= len(shown) - 1  # all but, perhaps, the zero-padded last symbol
    demod = Demodulator(keying=Keying.COLOUR, samples_per_symbol=1)
    assert demod.feed(shown) == [message]
