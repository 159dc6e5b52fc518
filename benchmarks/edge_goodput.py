"""Goodput and BER against distance, beside the paper's recognition table (issue 5 targets).

    .venv/bin/python benchmarks/edge_goodput.py --json benchmarks/results/edge_goodput.json

Per distance (10 m to 80 m) a scene of ``--drones`` hovering drones side by side in two rows
across the sky of the PoC camera (all at that distance, four street lights in view), each
sending back-to-back messages of ``--message-bytes`` random bytes with the ``--modulation``
(default ``nrz``, led_tx's scrambled NRZ) in the cell layout
:func:`led_tx.choose_cell_layout` picks at that distance. Every drone starts at a random
point of its message stream and phase, and its symbol clock is off the camera's by a random
offset within ``--clock-ppm``. The full synthetic camera (1920x1080, 60 fps, 4 ms exposure
blending symbol changes, blur, noise) films ``--seconds`` s and the full receiver
(detector, tracker, sampler, NRZ timing recovery, decoder) decodes it. Per distance:

* layout, the raw ceiling (cells x bits per cell x 30 symbols/s) and the modulation's net
  rate for back-to-back messages of this size (after sync, header, CRCs and padding);
* goodput: payload bits of the messages received with a good CRC. ``steady``: over the
  messages shown after a 0.5 s warm-up and ending 0.5 s before the end of the video, per
  second those messages took (a 12.5 s WHOLE message cut by either end of a 60 s video is
  not a loss of the link); ``video``: all good bits per second of video, for comparison;
* BER: bit errors of the symbols the decoder read (the camera sample its timing recovery
  chose) against the symbol on the panel at that sample, over every symbol read; with no
  error, the 95 % upper bound is 3 / bits compared (rule of three), with k errors the Poisson
  95 % upper bound (4.74 / bits for one);
* the detection rate beside the paper's recognition rate (YOLOv3, 100 test images), here and
  in a harder scene (:func:`edge._measure.detection_table`).

Targets of the issue: goodput >= 70 % of the layout's raw ceiling and BER < 1e-4 at every
distance.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from edge._measure import detection_table, distance_table  # noqa: E402
from led_tx import Keying, Modulation  # noqa: E402


def poisson_upper_95(errors: int) -> float:
    """The 95 % upper confidence bound of a Poisson mean after ``errors`` events (3.0 at 0)."""
    lo, hi = 0.0, 10.0 + 3.0 * errors
    for _ in range(100):
        lam = (lo + hi) / 2
        term = cdf = math.exp(-lam)
        for i in range(1, errors + 1):
            term *= lam / i
            cdf += term
        lo, hi = (lam, hi) if cdf > 0.05 else (lo, lam)
    return (lo + hi) / 2


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--drones", type=int, default=16, help="drones per distance")
    ap.add_argument("--message-bytes", type=int, default=128)
    ap.add_argument("--modulation", choices=[m.value for m in Modulation], default="nrz")
    ap.add_argument("--keying", choices=["ook", "colour", "both"], default="colour")
    ap.add_argument("--clock-ppm", type=float, default=200.0)
    ap.add_argument("--distances", default="10,20,30,40,50,60,70,80")
    ap.add_argument("--detection-frames", type=int, default=60)
    ap.add_argument(
        "--full-detect-every",
        default="6",
        help="frames between whole-frame searches of the receiver, comma-separated to compare "
        "(1: every frame, the receiver before track guidance; default 6)",
    )
    ap.add_argument(
        "--search",
        default="inline",
        help="where the whole-frame search runs: inline (on the frame path, default) or "
        "background (a worker process, as edge serve runs it); comma-separated to compare",
    )
    ap.add_argument("--json", type=Path, dest="json_path")
    args = ap.parse_args()
    keyings = [Keying.OOK, Keying.COLOUR] if args.keying == "both" else [Keying(args.keying)]
    distances = tuple(float(v) for v in args.distances.split(","))
    t_start = time.time()
    load_before = os.getloadavg()
    out: dict[str, object] = {
        "seconds": args.seconds,
        "drones_per_distance": args.drones,
        "message_bytes": args.message_bytes,
        "modulation": args.modulation,
        "clock_ppm": args.clock_ppm,
    }
    everies = [int(v) for v in args.full_detect_every.split(",")]
    out["full_detect_every"] = everies
    searches = args.search.split(",")
    if not set(searches) <= {"inline", "background"}:
        ap.error(f"--search {args.search!r}: each must be inline or background")
    out["search"] = searches
    runs = [(k, e, s) for k in keyings for e in everies for s in searches]
    for keying, every, search in runs:
        rows = distance_table(
            distances,
            keying=keying,
            seconds=args.seconds,
            message_bytes=args.message_bytes,
            modulation=Modulation(args.modulation),
            drones_per_distance=args.drones,
            clock_ppm=args.clock_ppm,
            progress=lambda m: print("  " + m, flush=True),
            full_detect_every=every,
            background_search=search == "background",
        )
        print(
            f"\n{args.modulation} modulation, keying {keying.value}, {args.drones} drones x "
            f"{args.seconds:g} s per distance, {args.message_bytes}-byte messages, clocks within "
            f"+-{args.clock_ppm:g} ppm, whole-frame search every {every} frame(s), {search}"
        )
        print(
            " dist  layout  raw b/s  net b/s  steady  /raw  /net   msgs     video /raw"
            "  BER (95 % bound)  errors/bits  detect  paper"
        )
        for r in rows:
            bits = int(r["bits_compared"])  # type: ignore[call-overload]
            errors = int(r["bit_errors"])  # type: ignore[call-overload]
            ber = float(r["ber"])  # type: ignore[arg-type]
            upper = poisson_upper_95(errors) / max(bits, 1)
            ber_text = f"{ber:.0e} (<{upper:.0e})"
            r["ber_upper_95"] = upper
            steady = float(r["steady_over_raw"])  # type: ignore[arg-type]
            r["meets_raw_target"] = bool(steady >= 0.7 and upper < 1e-4)
            print(
                f"{r['distance_m']:4.0f} m {r['cell_layout']:>7} {r['raw_ceiling_bps']:8.0f} "
                f"{r['net_bps']:8.1f} {r['steady_goodput_bps']:7.1f} {steady:5.2f} "
                f"{r['steady_over_net']:5.2f} {r['steady_messages_received']:>3}/"
                f"{r['steady_messages_sent']:<3} {r['goodput_bps']:7.1f} "
                f"{r['goodput_over_raw']:4.2f}  {ber_text:>16} {errors:>3}/{bits:<7}"
                f" {100 * float(r['detection_rate']):6.1f} %"  # type: ignore[arg-type]
                f" {r['paper_recognition_pct']:5.1f} %"
            )
        met = all(bool(r["meets_raw_target"]) for r in rows)
        print(f"target (>= 0.70 of raw, BER < 1e-4 at 95 %) at every distance: {met}")
        name = keying.value if every == everies[0] else f"{keying.value}_full_every_{every}"
        if search != searches[0]:
            name += f"_{search}"
        out[name] = rows
        out[f"{name}_meets_target"] = met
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
    out["runtime_s"] = time.time() - t_start
    out["loadavg_before"] = load_before
    out["loadavg_after"] = os.getloadavg()
    print(
        f"\n{out['runtime_s']:.0f} s; load average before {load_before[0]:.2f}, after "
        f"{os.getloadavg()[0]:.2f} (2 shared cores)"
    )
    if args.json_path:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(out, indent=2, default=lambda v: None if v != v else v)
        args.json_path.write_text(text.replace("NaN", "null") + "\n", encoding="utf-8")
        print(f"written to {args.json_path}")
    return 0 if math.isfinite(float(out["runtime_s"])) else 1  # type: ignore[arg-type]


if __name__ == "__main__":
    sys.exit(main())
