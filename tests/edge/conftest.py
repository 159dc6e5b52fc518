"""Shared scenes for the edge receiver tests: the paper's PoC camera, drones in the sky."""

from __future__ import annotations

from pathlib import Path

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


def film_two_drones(path: Path, frames: int = 200) -> set[bytes]:
    """Write an MJPG .avi of two drones at 10 and 12 m sending pilot OOK messages, 1920x1080
    at 60 fps; returns the messages their panels sent during it."""
    import cv2

    poc = Camera.poc()
    distances = (10.0, 12.0)
    txs = transmitters(distances, poc, Keying.OOK, message_bytes=6)
    r = Renderer(poc, settings=RenderSettings(seed=4))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 60.0, (1920, 1080))
    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 95)
    assert writer.isOpened()
    pos = sky_positions(distances)
    for k in range(frames):
        writer.write(r.render(k, pos, txs).image)
    writer.release()
    return {m.payload for tx in txs for m in tx.sent_by(frames / 60)}

