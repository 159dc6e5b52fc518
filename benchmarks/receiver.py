"""Receiver speed: does the edge server keep up with the 60 fps camera?

    .venv/bin/python benchmarks/receiver.py --json out/receiver.json

Renders ``--frames`` frames of ``--drones`` drones (PoC camera, 1920x1080 by default, drones
from 10 m to 80 m in the sky, panels sending colour-keyed messages with ``--modulation``,
default nrz, street lights in view) first, then times :meth:`edge.Receiver.process` alone on
them (detection, tracking, sampling, decoding), one frame after the other on one core, as a
camera would deliver them; ``--full-detect-every`` (default 6) is the receiver's whole-frame
search interval (1: every frame, the receiver before track guidance). Prints and writes
``fps``, ``ms_per_frame_p50`` and ``ms_per_frame_p99``; the targets: 60 fps or more for 8
drones at 1920x1080 (issue 5) and at 3840x2160 (issue 12) on this 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from edge import PanelTransmitter, Receiver, Renderer, RenderSettings, camera_at  # noqa: E402
from flight.camera import Camera  # noqa: E402
from led_tx import Keying, Modulation, PanelLayout, choose_cell_layout, make_modulator  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--drones", type=int, default=8)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", default="1920x1080")
    ap.add_argument("--modulation", choices=[m.value for m in Modulation], default="nrz")
    ap.add_argument(
        "--full-detect-every",
        type=int,
        default=6,
        help="frames between whole-frame searches (6, the default; 1: every frame, as before)",
    )
    ap.add_argument("--json", type=Path, dest="json_path")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    poc = Camera.poc()
    cam = camera_at(poc, w, h)
    layout = PanelLayout()
    distances = np.linspace(10, 80, args.drones)
    us = np.linspace(-0.35, 0.35, args.drones)
    pos = np.array([[u * d, d, 0.15 * d] for u, d in zip(us, distances, strict=True)])
    txs = [
        PanelTransmitter(
            i + 1,
            make_modulator(
                args.modulation,
                layout,
                choose_cell_layout(d, poc.intrinsics.fx_px, layout),
                Keying.COLOUR,
            ),
            seed=i,
        )
        for i, d in enumerate(distances)
    ]
    renderer = Renderer(cam, settings=RenderSettings(seed=0))
    frames = [renderer.render(k, pos, txs).image for k in range(args.frames)]
    rx = Receiver(
        keying=Keying.COLOUR,
        modulation=Modulation(args.modulation),
        full_detect_every=args.full_detect_every,
    )
    times = []
    for k, frame in enumerate(frames):
        t0 = time.perf_counter()
        rx.process(frame, k)
        times.append(time.perf_counter() - t0)
    ms = np.array(times[10:]) * 1000  # the first frames warm OpenCV's buffers up
    result = {
        "frame_size": [w, h],
        "drones": args.drones,
        "modulation": args.modulation,
        "full_detect_every": args.full_detect_every,
        "frames": args.frames,
        "fps": float(1000 / ms.mean()),
        "ms_per_frame_mean": float(ms.mean()),
        "ms_per_frame_p50": float(np.percentile(ms, 50)),
        "ms_per_frame_p99": float(np.percentile(ms, 99)),
        "tracks": len(rx.reports()),
        "messages": rx.stats.messages,
        "target_fps": 60.0,
        "loadavg": os.getloadavg(),
    }
    result["meets_target"] = result["fps"] >= 60.0
    print(
        f"{w}x{h}, {args.drones} drones, {args.frames} frames: {result['fps']:.1f} fps, "
        f"p50 {result['ms_per_frame_p50']:.2f} ms, p99 {result['ms_per_frame_p99']:.2f} ms "
        f"({'meets' if result['meets_target'] else 'misses'} the 60 fps target); "
        f"{result['tracks']} tracks, {result['messages']} messages"
    )
    if args.json_path:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
