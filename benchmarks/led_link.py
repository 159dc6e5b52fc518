"""Frame rate of the LED link: driver -> pty -> firmware in simavr -> decoded LED frames.

Counts emulated time (cycles of the emulated 16 MHz ATmega328P), not wall time. The harness
pauses the emulation while it waits for the host's next packet (``--host-wait-ms``), so the
figures measure the firmware and the UART, with the host's turnaround modelled as
``--host-latency-us`` (0: an infinitely fast host; a real USB bridge adds about 1 ms).

    .venv/bin/python benchmarks/led_link.py --json out/led_link.json

Writes fps_compact, fps_full, frames_lost, limit_fps (the physical limit for 144 LEDs:
144 x 24 x 1.25 us + 280 us latch = 4.60 ms, about 217 fps) and the host CPU per frame.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from led_tx import LedTransmitter  # noqa: E402
from led_tx._simavr import CPU_HZ, LedFrame, SimulatedUno, build_firmware  # noqa: E402
from led_tx.protocol import FIRMWARE_LED_COUNT  # noqa: E402

LIMIT_S = FIRMWARE_LED_COUNT * 24 * 1.25e-6 + 280e-6


def _compact_frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    out = []
    for _ in range(n):
        f = np.zeros((FIRMWARE_LED_COUNT, 3), dtype=np.uint8)
        f[rng.random(FIRMWARE_LED_COUNT) < 0.5] = (160, 0, 0)  # OOK red, within 2 A
        out.append(f)
    return out


def _full_frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(2)
    return [rng.integers(0, 50, (FIRMWARE_LED_COUNT, 3), dtype=np.uint8) for _ in range(n)]


async def _run(port: str, frames: list[np.ndarray], compact: bool) -> tuple[float, int, int]:
    async with LedTransmitter.open(port, reply_timeout=5.0, banner_timeout=5.0) as tx:
        cpu0 = time.process_time()
        for f in frames:
            await tx.show(f, compact=None if compact else False)
        cpu = time.process_time() - cpu0
        return cpu, tx.stats.frames_acked, tx.stats.naks + tx.stats.timeouts


def _measure(
    elf: Path, sim: Path, frames: list[np.ndarray], compact: bool, latency_us: int
) -> dict[str, float | int]:
    with SimulatedUno(elf, sim, host_wait_ms=2000, host_latency_us=latency_us) as uno:
        cpu, acked, failures = asyncio.run(_run(uno.port, frames, compact))
        resets = [e["cycle"] for e in uno.events() if e["event"] == "reset"]
        decoded: list[LedFrame] = [f for f in uno.frames() if f.start_cycle > resets[-1]][1:]
    summary = uno.summary or {}
    uno.cleanup()
    shown = [f.rgb.tobytes() for f in decoded if not f.violations]
    sent = [f.tobytes() for f in frames]
    lost = sum(1 for a, b in zip(sent, shown, strict=False) if a != b) + max(
        0, len(sent) - len(shown)
    )
    starts = np.array([f.start_cycle for f in decoded], dtype=np.float64)
    period_s = float(np.mean(np.diff(starts))) / CPU_HZ if len(starts) > 1 else float("nan")
    return {
        "fps": round(1.0 / period_s, 1),
        "period_ms": round(period_s * 1000, 3),
        "frames": len(frames),
        "frames_lost": lost,
        "naks_or_timeouts": failures,
        "bytes_lost_by_uart": int(summary.get("lost", -1)),
        "bytes_during_led_output": int(summary.get("arrived_during_output", -1)),
        "ring_peak": int(summary.get("ring_peak", -1)),  # of the firmware's 255-byte ring
        "timing_violations": sum(len(f.violations) for f in decoded),
        "host_cpu_ms_per_frame": round(cpu / len(frames) * 1000, 3),
        "emulated_mhz": round(summary.get("cycles", 0) / summary.get("wall_s", 1) / 1e6, 1),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--frames", type=int, default=200, help="frames per run (default 200)")
    ap.add_argument(
        "--host-latency-us",
        type=int,
        default=0,
        help="modelled host + USB turnaround per reply (default 0)",
    )
    ap.add_argument(
        "--baud",
        type=int,
        choices=(500_000, 1_000_000, 2_000_000),
        help="build and measure the firmware at this baud rate instead of the "
        "default build (into firmware/build/baud-<baud>)",
    )
    args = ap.parse_args()
    if args.baud:
        elf, sim = build_firmware([f"BAUD={args.baud}"], build_dir=f"build/baud-{args.baud}")
    else:
        elf, sim = build_firmware()
    compact = _measure(elf, sim, _compact_frames(args.frames), True, args.host_latency_us)
    full = _measure(elf, sim, _full_frames(args.frames), False, args.host_latency_us)
    limit_fps = 1.0 / LIMIT_S
    result = {
        "fps_compact": compact["fps"],
        "fps_full": full["fps"],
        "frames_lost": int(compact["frames_lost"]) + int(full["frames_lost"]),
        "limit_fps": round(limit_fps, 1),
        "compact_of_limit": round(float(compact["fps"]) / limit_fps, 3),
        "full_of_limit": round(float(full["fps"]) / limit_fps, 3),
        "host_latency_us": args.host_latency_us,
        "baud": args.baud or "default build",
        "compact": compact,
        "full": full,
    }
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
