"""The drone's LED panels while it flies: ``flight run --led-port P [--led-data FILE]
[--led-modulation nrz|pilot]``.

Streams data as VLC symbols through :class:`led_tx.LedTransmitter`: the bytes of a file, in
messages, over and over, or (``telemetry``) the drone's own state once a second, in the NRZ
modulation by default (:data:`led_tx.modulations.DEFAULT_MODULATION`, what ``edge decode``
expects by default) or the pilot one. Before each
message the cell layout is chosen from the drone's distance to the camera and the camera's
focal length (:func:`led_tx.pilot.choose_cell_layout`), so the receiver can resolve
every cell; the layout is signalled in-band.

The flight never depends on the LEDs: a controller that is missing, unplugged or answering
wrongly is reported and retried with backoff, and never stops or delays the control loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from flight._state import DroneState
from flight.camera import Camera

if TYPE_CHECKING:
    from led_tx.pilot import CellLayout

_log = logging.getLogger("flight.led")

TELEMETRY = "telemetry"
MESSAGE_BYTES = 48  # one message: about 1.3 s of PANELS colour, 13 s of WHOLE on-off


@dataclass
class LedStats:
    modulation: str = ""
    messages: int = 0
    symbols: int = 0
    layouts: dict[str, int] = field(default_factory=dict)
    errors: int = 0
    last_error: str | None = None

    def as_dict(self) -> dict[str, object]:
        return {
            "modulation": self.modulation,
            "messages": self.messages,
            "symbols": self.symbols,
            "layouts": dict(self.layouts),
            "errors": self.errors,
            "last_error": self.last_error,
        }


def check_led_source(source: str) -> str | Path:
    """``telemetry`` or a readable, non-empty file; raises ValueError saying which it is not."""
    if source == TELEMETRY:
        return TELEMETRY
    path = Path(source)
    try:
        size = path.stat().st_size
        with path.open("rb"):
            pass
    except OSError as exc:
        raise ValueError(
            f"--led-data {source!r}: cannot read it ({exc.strerror}); give a file or '{TELEMETRY}'"
        ) from None
    if size == 0:
        raise ValueError(f"--led-data {source!r} is empty: nothing to send")
    return path


class LedBeacon:
    """Sends data on the LED panels until cancelled."""

    def __init__(
        self,
        port: str,
        source: str | Path,
        camera: Camera,
        own_state: Callable[[], DroneState | None],
        *,
        modulation: str | None = None,
        retry_s: float = 2.0,
        identified: Callable[[], bool] | None = None,
    ) -> None:
        """``modulation``: "nrz" or "pilot" (:class:`led_tx.Modulation`); None: the default.
        ``identified``: whether the camera has measured this drone lately (its measurements
        reach the drone with ``--camera-feedback``), so that the edge server knows its id;
        until it says so, telemetry sends the id alone (see :meth:`next_payload`). None: not
        known (telemetry and the id by turns).

        Raises:
            ValueError: an unknown ``modulation``.
        """
        from led_tx.modulations import DEFAULT_MODULATION, Modulation

        self.modulation = Modulation(modulation or DEFAULT_MODULATION)
        self.port = port
        self.source = source
        self.camera = camera
        self.own_state = own_state
        self.retry_s = retry_s
        self.identified = identified
        self.stats = LedStats(modulation=self.modulation.value)

    def _chunks(self) -> list[bytes]:
        assert isinstance(self.source, Path)
        data = self.source.read_bytes()
        return [data[i : i + MESSAGE_BYTES] for i in range(0, len(data), MESSAGE_BYTES)]

    def _identification(self) -> bytes:
        """The drone's id alone (``{"id":N}``, 8 to 10 bytes), what the edge server needs to
        name the drone: a few seconds on one whole-panel cell, where a 48-byte telemetry
        message takes 16 s and a single frame the camera loses abandons it."""
        state = self.own_state()
        if state is None:
            return json.dumps({"id": None}).encode()
        return json.dumps({"id": state.drone_id}, separators=(",", ":")).encode()

    def _telemetry(self) -> bytes:
        state = self.own_state()
        if state is None:
            return json.dumps({"id": None}).encode()
        body = {
            "id": state.drone_id,
            "t": round(state.stamp, 2),
            "p": [round(c, 2) for c in state.position],
            "m": state.mode.value[:2],
        }
        return json.dumps(body, separators=(",", ":")).encode()[:MESSAGE_BYTES]

    def next_payload(self, index: int, chunks: list[bytes]) -> bytes:
        """Message ``index``: the file's next chunk; or, for telemetry, the id alone while the
        camera has not measured the drone lately (a hovering drone waits for it: the id alone
        takes a third of a telemetry message's symbols, so it is named in seconds, not after
        a 16 s message it may lose), else telemetry and the id alone by turns (a small,
        swaying drone far from the camera loses most long messages: docs/edge.md)."""
        if chunks:
            return chunks[index % len(chunks)]
        if self.identified is not None and not self.identified():
            return self._identification()
        return self._identification() if index % 2 else self._telemetry()

    def _layout(self) -> CellLayout:
        from led_tx.pilot import CellLayout, choose_cell_layout

        state = self.own_state()
        if state is None:
            return CellLayout.WHOLE  # unknown distance: the layout every distance resolves
        x, y, z = state.position
        distance = (x * x + y * y + z * z) ** 0.5
        from led_tx.layout import PanelLayout

        return choose_cell_layout(distance, self.camera.intrinsics.fx_px, PanelLayout())

    async def run(self) -> None:
        from led_tx import LedTransmitter
        from led_tx.modulations import make_modulator

        chunks = self._chunks() if isinstance(self.source, Path) else []
        index = 0
        while True:
            try:
                async with LedTransmitter.open(self.port) as tx:
                    modulator = make_modulator(self.modulation)
                    while self.own_state() is None:
                        # No position yet, so no distance to choose the cells by: wait rather
                        # than start a slow whole-panel message the drone will outfly.
                        await asyncio.sleep(0.2)
                    while True:
                        payload = self.next_payload(index, chunks)
                        index += 1
                        layout = self._layout()
                        modulator.cell_layout = layout
                        symbols = modulator.encode(payload)
                        await tx.stream(symbols, rate_hz=modulator.symbol_rate_hz)
                        self.stats.messages += 1
                        self.stats.symbols += len(symbols)
                        name = layout.value
                        self.stats.layouts[name] = self.stats.layouts.get(name, 0) + 1
                        if not chunks:
                            await asyncio.sleep(1.0)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # the LEDs must never take the flight down
                self.stats.errors += 1
                self.stats.last_error = f"{type(exc).__name__}: {exc}"
                if self.stats.errors == 1 or self.stats.errors % 10 == 0:
                    _log.warning("LED panels on %s: %s; retrying", self.port, self.stats.last_error)
                await asyncio.sleep(self.retry_s)


async def stop_beacon(task: asyncio.Task[None] | None) -> None:
    if task is None:
        return
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError, Exception):
        await task
