"""``led-tx``: find the LED controller, stream a file as VLC symbols, test patterns, statistics.

    led-tx ports
    led-tx send --port /dev/ttyACM0 FILE [--modulation nrz] [--cells panels] [--keying ook]
                [--rate 30]
    led-tx pattern --port /dev/ttyACM0 {off,red,grid,chase} [--seconds 5]
    led-tx stats --port /dev/ttyACM0

``--port auto`` (the default) takes the only Arduino UNO or clone found by USB VID:PID.
``send`` uses the NRZ modulation by default, the default of ``edge decode`` too
(:data:`led_tx.modulations.DEFAULT_MODULATION`); ``--modulation pilot`` sends the pilot one.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt

from led_tx._driver import LedTransmitter, LedTxError, SendPolicy
from led_tx._link import LinkError
from led_tx._ports import find_ports
from led_tx._serial_link import SerialLink
from led_tx.layout import PanelLayout
from led_tx.modulations import DEFAULT_KEYING, DEFAULT_MODULATION, Modulation, make_modulator
from led_tx.pilot import CellLayout, Keying
from led_tx.power import DEFAULT_BUDGET_A
from led_tx.protocol import BAUD_RATE

__all__ = ["main"]

PATTERNS = ("off", "red", "grid", "chase")
#: Bytes per message when a file is streamed (each message has its own CRC-32).
CHUNK_BYTES = 256


class UsageError(Exception):
    pass


def _resolve_port(port: str) -> str:
    if port != "auto":
        return port
    found = find_ports()
    if not found:
        raise UsageError("no Arduino UNO or known clone found by USB VID:PID; give --port")
    if len(found) > 1:
        names = ", ".join(p.device for p in found)
        raise UsageError(f"several boards found ({names}); choose one with --port")
    return found[0].device


def pattern_frames(name: str, layout: PanelLayout | None = None) -> Iterator[npt.NDArray[np.uint8]]:
    """Endless chain-order frames of a test pattern (red, the paper's colour, at half power)."""
    lay = layout or PanelLayout()
    red = np.array([128, 0, 0], dtype=np.uint8)
    if name == "off":
        while True:
            yield np.zeros((lay.n_leds, 3), dtype=np.uint8)
    if name == "red":
        while True:
            yield np.tile(red, (lay.n_leds, 1))
    if name == "grid":
        grid = np.zeros((lay.rows, lay.cols, 3), dtype=np.uint8)
        grid[(np.add.outer(np.arange(lay.rows), np.arange(lay.cols)) % 2) == 0] = red
        chain = lay.to_chain(grid)
        while True:
            yield chain
            yield lay.to_chain(grid[:, ::-1].copy())
    if name == "chase":
        i = 0
        while True:
            grid = np.zeros((lay.rows, lay.cols, 3), dtype=np.uint8)
            r, c = divmod(i % lay.n_leds, lay.cols)
            grid[r, c] = (255, 0, 0)
            yield lay.to_chain(grid)
            i += 1
    raise UsageError(f"unknown pattern {name!r}; choose one of {', '.join(PATTERNS)}")


def _tx(args: argparse.Namespace) -> LedTransmitter:
    return LedTransmitter.open(
        SerialLink(_resolve_port(args.port), args.baud),
        policy=SendPolicy(args.policy),
        budget_a=args.budget,
        banner_timeout=args.banner_timeout,
    )


async def _send(args: argparse.Namespace) -> dict[str, object]:
    data = Path(args.file).read_bytes()
    modulation = Modulation(args.modulation)
    mod = make_modulator(modulation, cell_layout=CellLayout(args.cells),
                         keying=Keying(args.keying), symbol_rate_hz=args.rate,
                         camera_fps=args.camera_fps)
    symbols: list[npt.NDArray[np.uint8]] = []
    for i in range(0, max(len(data), 1), CHUNK_BYTES):
        symbols += mod.encode(data[i:i + CHUNK_BYTES])
    async with _tx(args) as tx:
        for _ in range(args.repeat):
            await tx.stream(symbols, rate_hz=args.rate)
        if not args.keep:
            await tx.off()
        return {"file": args.file, "modulation": modulation.value, "bytes": len(data),
                "symbols": len(symbols) * args.repeat,
                "seconds_at_rate": round(len(symbols) * args.repeat / args.rate, 2),
                **tx.stats.as_dict()}


async def _pattern(args: argparse.Namespace) -> dict[str, object]:
    frames = pattern_frames(args.name)
    count = max(1, round(args.seconds * args.fps))
    async with _tx(args) as tx:

        def limited() -> Iterator[npt.NDArray[np.uint8]]:
            for _ in range(count):
                yield next(frames)

        await tx.stream(limited(), rate_hz=args.fps)
        return {"pattern": args.name, **tx.stats.as_dict(),
                "cap": tx.last_cap_message}


async def _stats(args: argparse.Namespace) -> dict[str, object]:
    async with _tx(args) as tx:
        fw = await tx.firmware_stats()
        banner = tx.banner
        assert banner is not None
        return {
            "port": tx.link.name,
            "protocol_version": banner.protocol_version,
            "firmware_version": ".".join(map(str, banner.firmware_version)),
            "led_count": banner.led_count,
            "reset_cause": str(banner.reset_cause),
            "silence_timeout_ms": banner.timeout_ms,
            "firmware_budget_ma": banner.budget_ma,
            "frames_shown": fw.frames_shown,
            "naks": fw.naks,
            "uart_errors": fw.uart_errors,
            "timeouts": fw.timeouts,
        }


def _print(result: dict[str, object], as_json: bool) -> None:
    if as_json:
        print(json.dumps(result, indent=2, default=str))
        return
    width = max(len(k) for k in result)
    for k, v in result.items():
        print(f"{k:<{width}}  {v}")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="led-tx", description=__doc__.split("\n")[0])
    ap.add_argument("-v", "--verbose", action="store_true", help="log every NAK and resend")
    ap.add_argument("--json", action="store_true", help="machine-readable output")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("ports", help="list Arduino UNO boards and clones by USB VID:PID")

    def link_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--port", default="auto", help="serial port (default: auto-detect)")
        p.add_argument("--baud", type=int, default=BAUD_RATE,
                       help=f"must match the firmware build (default {BAUD_RATE})")
        p.add_argument("--policy", choices=[s.value for s in SendPolicy], default="resend",
                       help="what to do with a NAKed frame (default resend)")
        p.add_argument("--budget", type=float, default=DEFAULT_BUDGET_A,
                       help=f"current budget in A (default {DEFAULT_BUDGET_A})")
        p.add_argument("--banner-timeout", type=float, default=3.0,
                       help="seconds to wait for the board after the port reset (default 3)")

    p = sub.add_parser("send", help="stream a file as VLC symbols")
    p.add_argument("file")
    p.add_argument("--modulation", choices=[m.value for m in Modulation],
                   default=DEFAULT_MODULATION.value,
                   help=f"nrz or pilot (default {DEFAULT_MODULATION.value}, as edge decode); "
                   "the receiver must use the same")
    p.add_argument("--cells", choices=[c.value for c in CellLayout], default="panels")
    p.add_argument("--keying", choices=[k.value for k in Keying], default=DEFAULT_KEYING.value)
    p.add_argument("--rate", type=float, default=30.0, help="symbols per second (default 30)")
    p.add_argument("--camera-fps", type=float, default=60.0,
                   help="frame rate of the receiving camera (default 60; >= 2 x --rate)")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--keep", action="store_true", help="leave the last symbol on at the end")
    link_args(p)
    p = sub.add_parser("pattern", help="show a test pattern")
    p.add_argument("name", choices=PATTERNS)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--fps", type=float, default=30.0)
    link_args(p)
    p = sub.add_parser("stats", help="the firmware's banner and counters")
    link_args(p)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="led-tx: %(message)s")
    try:
        if args.cmd == "ports":
            ports = find_ports()
            if args.json:
                print(json.dumps([{"device": p.device, "usb_id": p.usb_id, "board": p.board,
                                   "serial_number": p.serial_number} for p in ports], indent=2))
            elif not ports:
                print("no Arduino UNO or known clone found")
            for p in ports if not args.json else []:
                print(f"{p.device}  {p.usb_id}  {p.board}  {p.serial_number or ''}")
            return 0 if ports else 1
        if args.cmd == "send" and args.repeat < 1:
            raise UsageError(f"--repeat {args.repeat} must be at least 1")
        if args.cmd == "send" and not args.rate > 0:
            raise UsageError(f"--rate {args.rate} must be > 0")
        runner = {"send": _send, "pattern": _pattern, "stats": _stats}[args.cmd]
        _print(asyncio.run(runner(args)), args.json)
        return 0
    except (UsageError, ValueError, OSError) as exc:
        print(f"led-tx: {exc}", file=sys.stderr)
        return 2
    except (LedTxError, LinkError) as exc:
        print(f"led-tx: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
