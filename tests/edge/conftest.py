"""Shared scenes for the edge receiver tests: the paper's PoC camera, drones in the sky."""

from __future__ import annotations

import numpy as np
import pytest

from edge import PanelTransmitter, Renderer, RenderSettings
from flight.camera import Camera
from led_tx import CellLayout, Keying, Modulator, PanelLayout, choose_cell_layout

DISTANCES_M = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0)


def sky_positions(distances: tuple[float, ...], spread: float = 0.7) -> np.ndarray:
    """Drones side by side across the image, each 0.15 rad above the horizon (in the sky)."""
    n = len(distances)
    us = np.linspace(-spread / 2, spread / 2, n) if n > 1 else np.zeros(1)
    return np.array([[u * d, d, 0.15 * d] for u, d in zip(us, distances, strict=True)])


def transmitters(
    distances: tuple[float, ...],
    camera: Camera,
    keying: Keying = Keying.OOK,
    message_bytes: int = 8,
    cell_layout: CellLayout | None = None,
) -> list[PanelTransmitter]:
    layout = PanelLayout()
    out = []
    for i, d in enumerate(distances):
        cl = cell_layout or choose_cell_layout(d, camera.intrinsics.fx_px, layout)
        mod = Modulator(layout, cl, keying)
        out.append(PanelTransmitter(i + 1, mod, message_bytes=message_bytes, seed=i, start_s=0.05))
    return out


@pytest.fixture(scope="module")
def poc() -> Camera:
    return Camera.poc()


@pytest.fixture(scope="module")
def renderer(poc: Camera) -> Renderer:
    return Renderer(poc, settings=RenderSettings(seed=3))
