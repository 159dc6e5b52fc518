"""An ideal camera over the frames the emulated UNO clocked out to the LEDs."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from led_tx import PanelLayout
from led_tx._simavr import LedFrame


def camera_samples(
    frames: list[LedFrame], per_symbol: int = 2, hold: int = 0
) -> list[npt.NDArray[np.uint8]]:
    """What a camera taking ``per_symbol`` frames per LED frame sees of ``frames``, upright
    (each LED frame is one symbol), then of the last frame held for ``hold`` more samples (the
    panels keep showing it, ``led-tx send --keep``).

    The NRZ receiver needs at least two samples per symbol; the pilot one reads one.
    """
    layout = PanelLayout()
    if frames and frames[-1].rgb.shape[0] != layout.n_leds:
        # Read while the emulated UNO was still clocking that frame out (a live recording):
        # the last frame is torn, not yet a frame.
        frames = frames[:-1]
    grids = [layout.from_chain(f.rgb) for f in frames]
    return [g for g in grids for _ in range(per_symbol)] + grids[-1:] * hold
