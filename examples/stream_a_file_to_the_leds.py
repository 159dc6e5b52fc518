"""Stream a file to the LED panels: modulate it and send the symbols to the Arduino UNO.

    .venv/bin/python examples/stream_a_file_to_the_leds.py FILE [--port /dev/ttyACM0]

Without ``--port`` it sends to the in-process model of the firmware (``VirtualLink``); give the
UNO's serial port, or the pty of the firmware running in simavr (docs/led_tx.md), to send for
real. ``led-tx send`` does the same with every option.
"""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

from led_tx import DEFAULT_MODULATION, LedTransmitter, VirtualLink, make_modulator

RATE_HZ = 30.0  # symbols per second: two camera frames each at 60 fps
CHUNK_BYTES = 256  # one message of the modulation at a time (as led-tx send)


async def main(path: Path, port: str | None) -> None:
    data = path.read_bytes()
    modulator = make_modulator(DEFAULT_MODULATION)
    symbols = []
    for i in range(0, max(len(data), 1), CHUNK_BYTES):
        symbols += modulator.encode(data[i:i + CHUNK_BYTES])
    async with LedTransmitter.open(port if port is not None else VirtualLink()) as tx:
        await tx.stream(symbols, rate_hz=RATE_HZ)
        await tx.off()
        stats = tx.stats
    print(f"{len(data)} bytes as {len(symbols)} symbols ({DEFAULT_MODULATION.value}): "
          f"{stats.frames_sent} frames sent, {stats.frames_acked} acknowledged")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("file", type=Path)
    parser.add_argument("--port", help="serial port or pty (default: the in-process firmware)")
    args = parser.parse_args()
    asyncio.run(main(args.file, args.port))
