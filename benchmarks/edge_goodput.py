"""Goodput and BER against distance, beside the paper's recognition table (issue 5 targets).

    .venv/bin/python benchmarks/edge_goodput.py --seconds 30 --json out/edge_goodput.json

One hovering drone per distance (10 m to 80 m, side by side in the sky of the PoC camera, four
street lights in view), each sending back-to-back messages of ``--message-bytes`` random bytes
in the cell layout :func:`led_tx.choose_cell_layout` picks at its distance; the synthetic
camera films them at 60 fps for ``--seconds`` and the receiver decodes them. Per distance:

* layout, the raw ceiling (cells x bits per cell x 30 symbols/s) and led_tx's net rate for
  back-to-back messages of this size (``led_tx.bit_rates``: after pilots, counter, line code,
  sync word, header, CRCs and padding);
* goodput (payload bits of messages received with a good CRC per second), and its ratio to
  both; BER of the sampled cells against the cells shown (errors / bits compared; with no
  error, the 95 % upper bound is 3 / bits compared);
* the detection rate beside the paper's recognition rate (YOLOv3, 100 test images), here and
  in a harder scene (:func:`edge._measure.detection_table`: random bearings and heights, the
  far drones against the tree line, flying, six street lights).

Targets of the issue: goodput >= 70 % of the layout's raw ceiling, BER < 1e-4, at every
distance. The raw-ceiling target cannot be met by led_tx's modulation by construction (its
net rate is below 70 % of raw in every layout: pilots and counter take 5 of 9 PANELS cells,
the WHOLE line codes carry 2/3 (colour) or 1/2 (OOK) of a bit per symbol bit); the table shows
it against the net rate too.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from edge._measure import detection_table, distance_table  # noqa: E402
from led_tx import Keying  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--message-bytes", type=int, default=16)
    ap.add_argument("--keying", choices=["ook", "colour", "both"], default="both")
    ap.add_argument("--detection-frames", type=int, default=60)
    ap.add_argument("--json", type=Path, dest="json_path")
    args = ap.parse_args()
    keyings = [Keying.OOK, Keying.COLOUR] if args.keying == "both" else [Keying(args.keying)]
    out: dict[str, object] = {"seconds": args.seconds, "message_bytes": args.message_bytes}
    for keying in keyings:
        rows = distance_table(keying=keying, seconds=args.seconds, message_bytes=args.message_bytes)
        print(
            f"\nkeying {keying.value}, {args.seconds:g} s per distance, "
            f"{args.message_bytes}-byte messages"
        )
        print(
            " dist  layout  raw b/s  net b/s  goodput  /raw   /net  msgs     BER (bits)"
            "        detect  paper"
        )
        for r in rows:
            bits = int(r["bits_compared"])  # type: ignore[call-overload]
            ber = float(r["ber"])  # type: ignore[arg-type]
            ber_text = f"{ber:.1e}" if ber > 0 else f"0 (<{3 / max(bits, 1):.0e})"
            r["ber_upper_95"] = ber if ber > 0 else 3 / max(bits, 1)
            r["meets_raw_target"] = (
                float(r["goodput_over_raw"]) >= 0.7 and ber < 1e-4  # type: ignore[arg-type]
            )
            r["meets_net_target"] = (
                float(r["goodput_over_net"]) >= 0.7 and ber < 1e-4  # type: ignore[arg-type]
            )
            print(
                f"{r['distance_m']:4.0f} m {r['cell_layout']:>7} {r['raw_ceiling_bps']:8.0f} "
                f"{r['net_bps']:8.1f} {r['goodput_bps']:8.1f} {r['goodput_over_raw']:5.2f} "
                f"{r['goodput_over_net']:6.2f} {r['messages_received']:>3}/{r['messages_sent']:<3} "
                f"{ber_text:>10} ({bits:>6}) {100 * float(r['detection_rate']):6.1f} %"  # type: ignore[arg-type]
                f" {r['paper_recognition_pct']:5.1f} %"
            )
        out[keying.value] = rows
    rows = detection_table(frames=args.detection_frames)
    print(
        f"\ndetection, harder scene: 4 drones per distance at random bearings and heights 3-15 m"
        f" (far ones against the tree line), flying 2 m/s, 6 street lights, "
        f"{args.detection_frames} frames"
    )
    print(" dist  drone-frames  detected  false/frame (lit)  paper")
    for r in rows:
        print(
            f"{r['distance_m']:4.0f} m {r['drone_frames']:>12} "
            f"{100 * float(r['detection_rate'] or 0):8.1f} % "  # type: ignore[arg-type]
            f"{r['false_per_frame']:8.2f} ({r['false_lit_per_frame']:.2f})"
            f"   {r['paper_recognition_pct']:5.1f} %"
        )
    out["detection"] = rows
    if args.json_path:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
        print(f"\nwritten to {args.json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
