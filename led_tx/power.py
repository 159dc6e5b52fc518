"""Current estimate and current cap for a WS2812B chain.

Model (one place for it; the firmware enforces the same cap, see ``firmware/``): a WS2812B
draws about 20 mA per colour channel at full PWM (value 255), linear in the value because the
channel is PWM-driven from a constant-current source, plus about 1 mA quiescent per LED for
its controller, lit or not. 144 LEDs at full white: 144 x (3 x 20 + 1) mA = 8.78 A, the
"about 8.6 A" of the LEDs alone plus 0.14 A idle.

:func:`cap_current` scales the channels so the estimate stays within a budget (2 A by
default, what a small BEC or a USB-powered rig can deliver) and reports that it did: the
caller gets the scale and a message, never a silent change.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

__all__ = [
    "CHANNEL_FULL_A",
    "DEFAULT_BUDGET_A",
    "IDLE_A",
    "CapResult",
    "cap_current",
    "estimate_current_a",
]

CHANNEL_FULL_A = 0.020
"""Current of one colour channel at value 255, amperes."""
IDLE_A = 0.001
"""Quiescent current of one LED, amperes."""
DEFAULT_BUDGET_A = 2.0
"""Default current budget of the whole chain, amperes."""


def _check(chain_rgb: object) -> npt.NDArray[np.uint8]:
    if not isinstance(chain_rgb, np.ndarray):
        raise ValueError(f"chain_rgb must be a numpy uint8 array, got {type(chain_rgb).__name__}")
    if chain_rgb.ndim < 1 or chain_rgb.shape[-1] != 3:
        raise ValueError(f"chain_rgb must have a last axis of 3 (R, G, B), got {chain_rgb.shape}")
    if chain_rgb.dtype != np.uint8:
        raise ValueError(f"chain_rgb must have dtype uint8, got {chain_rgb.dtype}")
    return chain_rgb


def estimate_current_a(
    chain_rgb: npt.NDArray[np.uint8],
    channel_full_a: float = CHANNEL_FULL_A,
    idle_a: float = IDLE_A,
) -> float:
    """Estimated current in amperes of the LEDs showing ``chain_rgb``.

    ``chain_rgb`` is any uint8 array whose last axis is (R, G, B): a chain ``(n_leds, 3)``
    or a grid ``(rows, cols, 3)``; every RGB triple is one LED.

    Raises:
        ValueError: not a uint8 array with a last axis of 3.
    """
    arr = _check(chain_rgb)
    n_leds = arr.size // 3
    channel_sum = int(arr.sum(dtype=np.int64))
    return n_leds * idle_a + channel_sum / 255 * channel_full_a


class CapResult(NamedTuple):
    """Result of :func:`cap_current`."""

    scaled: npt.NDArray[np.uint8]
    """The frame to show (the input itself when it was within budget)."""
    scale: float
    """Factor applied to every channel (1.0 when untouched)."""
    message: str | None
    """Why and how much the frame was dimmed, or None when untouched."""


def cap_current(
    chain_rgb: npt.NDArray[np.uint8],
    budget_a: float = DEFAULT_BUDGET_A,
    channel_full_a: float = CHANNEL_FULL_A,
    idle_a: float = IDLE_A,
) -> CapResult:
    """Dim ``chain_rgb`` uniformly so its estimated current is at most ``budget_a``.

    A frame within budget is returned as it is (same object, scale 1.0, no message). Otherwise
    every channel is multiplied by ``scale`` and rounded down, which keeps the estimate at or
    below the budget and keeps colours' ratios (hence the symbol each cell shows) as far as
    8-bit rounding allows; ``message`` says by how much and why.

    Raises:
        ValueError: ``chain_rgb`` is not a uint8 array with a last axis of 3, or the budget is
            not above the idle current of the chain (it could never be met).
    """
    arr = _check(chain_rgb)
    n_leds = arr.size // 3
    idle_total = n_leds * idle_a
    if not budget_a > idle_total:
        raise ValueError(
            f"budget_a {budget_a!r} A must exceed the idle current of {n_leds} LEDs "
            f"({idle_total:.3f} A)"
        )
    estimate = estimate_current_a(arr, channel_full_a, idle_a)
    if estimate <= budget_a:
        return CapResult(arr, 1.0, None)
    # A hair below the exact ratio, so float rounding cannot put the result a ulp over budget.
    scale = (budget_a - idle_total) / (estimate - idle_total) * (1 - 1e-12)
    scaled = np.floor(arr.astype(np.float64) * scale).astype(np.uint8)
    after = estimate_current_a(scaled, channel_full_a, idle_a)
    message = (
        f"estimated {estimate:.2f} A exceeds the {budget_a:.2f} A budget: "
        f"brightness scaled by {scale:.3f} to {after:.2f} A"
    )
    return CapResult(scaled, scale, message)
