"""Raw and net bit rates of each LED cell layout, and where the PoC camera can use each.

    .venv/bin/python benchmarks/led_bitrates.py --json out.json

For every cell layout (WHOLE, PANELS, LEDS) and keying (OOK, COLOUR) it prints:

* raw bit/s: every cell bit of every symbol (cells x bits per cell x symbol rate);
* data bit/s: what is left for frames after pilots, the symbol counter and line code;
* net bit/s: payload of back-to-back messages of ``--message-bytes`` pseudo-random bytes,
  after sync word, header, CRCs, padding and preamble;
* the distance band in which :func:`led_tx.pilot.choose_cell_layout` picks the layout
  for the PoC camera (1920 px, 70 degrees);
* CPU time of the pure encoder and decoder per symbol on this machine (the decoder fed two
  camera frames per symbol, as at 60 fps), which must stay far below the 33 ms a symbol lasts.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from led_tx.layout import PanelLayout  # noqa: E402
from led_tx.pilot import (  # noqa: E402
    MIN_CELL_PX,
    CellLayout,
    Demodulator,
    Modulator,
    bit_rates,
    cell_size_m,
    focal_length_px,
)


def distance_band(cl: CellLayout, layout: PanelLayout, focal_px: float) -> tuple[float, float]:
    """Distances (m) at which choose_cell_layout picks ``cl``: [near, far)."""
    finest_far = {
        cl2: focal_px * cell_size_m(cl2, layout) / MIN_CELL_PX
        for cl2 in (CellLayout.LEDS, CellLayout.PANELS)
    }
    if cl is CellLayout.LEDS:
        return 0.0, finest_far[CellLayout.LEDS]
    if cl is CellLayout.PANELS:
        return finest_far[CellLayout.LEDS], finest_far[CellLayout.PANELS]
    return finest_far[CellLayout.PANELS], float("inf")


def cpu_per_symbol(cl: CellLayout, keying: Any, payload: bytes, repeat: int) -> tuple[float, float]:
    """Mean CPU seconds per symbol to encode, and to decode at two samples per symbol."""
    enc = dec = 0.0
    n_symbols = 0
    for _ in range(repeat):
        mod = Modulator(cell_layout=cl, keying=keying)
        t0 = time.process_time()
        symbols = mod.encode(payload)
        t1 = time.process_time()
        samples = [s for s in symbols for _ in range(2)] + [symbols[-1]] * 20
        demod = Demodulator(keying=keying, samples_per_symbol=2)
        t2 = time.process_time()
        got = demod.feed(samples)
        t3 = time.process_time()
        if got != [payload]:
            raise RuntimeError(f"{cl.value}/{keying.value}: round trip failed")
        enc += t1 - t0
        dec += t3 - t2
        n_symbols += len(symbols)
    return enc / n_symbols, dec / n_symbols


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--message-bytes", type=int, default=64)
    parser.add_argument("--symbol-rate", type=float, default=30.0, help="symbols per second")
    parser.add_argument("--repeat", type=int, default=5, help="timing repetitions")
    parser.add_argument("--json", type=Path, help="write the figures to this file")
    args = parser.parse_args(argv)

    layout = PanelLayout()
    focal_px = focal_length_px(1920, 70)
    payload = np.random.default_rng(1).integers(0, 256, args.message_bytes, np.uint8).tobytes()
    rows = []
    header = (
        f"{'layout':<7} {'keying':<7} {'cells':>5} {'raw b/s':>9} {'data b/s':>9} "
        f"{'net b/s':>9} {'sym/msg':>7} {'distance (m)':>14} {'enc us/sym':>10} {'dec us/sym':>10}"
    )
    print(
        f"{layout.panel_rows}x{layout.panel_cols} panels of {layout.panel_size}x"
        f"{layout.panel_size} LEDs, pitch {layout.led_pitch_m * 1000:.0f} mm; "
        f"{args.symbol_rate:g} symbols/s; {args.message_bytes}-byte messages; "
        f"camera f = {focal_px:.0f} px, min {MIN_CELL_PX:g} px per cell"
    )
    print(header)
    for r in bit_rates(layout, args.symbol_rate, args.message_bytes):
        near, far = distance_band(r.cell_layout, layout, focal_px)
        enc, dec = cpu_per_symbol(r.cell_layout, r.keying, payload, args.repeat)
        band = f"{near:.1f}-{far:.1f}" if far != float("inf") else f">= {near:.1f}"
        print(
            f"{r.cell_layout.value:<7} {r.keying.value:<7} {r.cells:>5} {r.raw_bps:>9.1f} "
            f"{r.data_bps:>9.1f} {r.net_bps:>9.1f} {r.symbols_per_message:>7} {band:>14} "
            f"{enc * 1e6:>10.1f} {dec * 1e6:>10.1f}"
        )
        rows.append(
            {
                "cell_layout": r.cell_layout.value,
                "keying": r.keying.value,
                "cells": r.cells,
                "raw_bps": r.raw_bps,
                "data_bps": r.data_bps,
                "net_bps": r.net_bps,
                "symbols_per_message": r.symbols_per_message,
                "distance_min_m": near,
                "distance_max_m": None if far == float("inf") else far,
                "encode_cpu_us_per_symbol": enc * 1e6,
                "decode_cpu_us_per_symbol": dec * 1e6,
            }
        )
    if args.json is not None:
        result = {
            "symbol_rate_hz": args.symbol_rate,
            "message_bytes": args.message_bytes,
            "focal_px": focal_px,
            "min_cell_px": MIN_CELL_PX,
            "rows": rows,
        }
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
