"""Receiver speed: does the edge server keep up with the 60 fps camera?

    .venv/bin/python benchmarks/receiver.py --json out/receiver.json

Renders ``--frames`` frames of ``--drones`` drones (PoC camera, 1920x1080 by default, drones
from 10 m to 80 m in the sky, panels sending colour-keyed messages with ``--modulation``,
default nrz, street lights in view) first, then times :meth:`edge.Receiver.process` alone on
them (detection, tracking, sampling, decoding), one frame after the other, handed over at
the camera's ``--pace`` (60 fps; 0: back to back) as a camera would deliver them.
``--full-detect-every`` (default 6) is the receiver's whole-frame search interval (1: every
frame, the receiver before track guidance); ``--search background`` (the default, as `edge
serve` runs it) does that search in a worker process off the frame path, ``inline`` on it
(the receiver before).

Prints and writes ``fps`` (1000 over the mean wall time of one frame's ``process``),
``ms_per_frame_p50``/``p99`` (wall time of one ``process``), ``cpu_ms_per_frame_p50``/``p99``
(the CPU time the frame path's thread spent on it, which other processes of a loaded
machine do not inflate), ``latency_ms_p50``/``p99`` (a frame's arrival at its pace to the end
of its ``process``, waiting behind slower frames included: this benchmark queues, `edge
serve` drops), the whole-frame searches made, the frames at which one fell due while the
worker was busy, and the lag of the last one. Targets: 60 fps or more for 8 drones at
1920x1080 (issue 5) and at 3840x2160 (issue 12) on this 2-core machine, capture-to-publish
p99 <= 50 ms (issue 12).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from edge import PanelTransmitter, Receiver, Renderer, RenderSettings, camera_at  # noqa: E402
from edge._yuv import I420Frame  # noqa: E402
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
    ap.add_argument(
        "--pace",
        type=float,
        default=60.0,
        help="frames per second handed to the receiver, as a camera (0: back to back)",
    )
    ap.add_argument(
        "--search",
        choices=["background", "inline"],
        default="background",
        help="whole-frame search in a worker process (default) or on the frame path (before)",
    )
    ap.add_argument(
        "--format",
        dest="frames_format",
        choices=["bgr", "i420"],
        default="bgr",
        help="the frames handed over: BGR (an encoded stream's, converted by the reader) or raw "
        "I420 as a raw camera sends them (converted where the receiver reads them)",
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
    frames: list[Any] = [renderer.render(k, pos, txs).image for k in range(args.frames)]
    if args.frames_format == "i420":
        frames = [
            I420Frame(cv2.cvtColor(f, cv2.COLOR_BGR2YUV_I420).reshape(-1), w, h) for f in frames
        ]
    rx = Receiver(
        frame_size=(w, h),
        keying=Keying.COLOUR,
        modulation=Modulation(args.modulation),
        full_detect_every=args.full_detect_every,
        background_search=args.search == "background",
    )
    if not rx.wait_ready(120.0):
        print("the background search's worker did not start within 120 s", file=sys.stderr)
        return 1
    times = []
    cpu_times = []
    latencies = []
    t_start = time.perf_counter()
    for k, frame in enumerate(frames):
        arrival = t_start + k / args.pace if args.pace > 0 else time.perf_counter()
        if (ahead := arrival - time.perf_counter()) > 0:
            time.sleep(ahead)
        t0, c0 = time.perf_counter(), time.thread_time()
        rx.process(frame, k)
        t1 = time.perf_counter()
        cpu_times.append(time.thread_time() - c0)
        times.append(t1 - t0)
        latencies.append(t1 - arrival)
    wall = time.perf_counter() - t_start
    rx.close()
    ms = np.array(times[10:]) * 1000  # the first frames warm OpenCV's buffers up
    result = {
        "frame_size": [w, h],
        "drones": args.drones,
        "modulation": args.modulation,
        "full_detect_every": args.full_detect_every,
        "search": args.search,
        "format": args.frames_format,
        "frames": args.frames,
        "wall_fps": args.frames / wall,
        "full_detections": rx.stats.full_detections,
        "full_detect_overdue": rx.stats.full_detect_overdue,
        "full_detect_lag_frames": rx.stats.full_detect_lag_frames,
        "fps": float(1000 / ms.mean()),
        "ms_per_frame_mean": float(ms.mean()),
        "ms_per_frame_p50": float(np.percentile(ms, 50)),
        "ms_per_frame_p99": float(np.percentile(ms, 99)),
        "cpu_ms_per_frame_p50": float(np.percentile(np.array(cpu_times[10:]) * 1000, 50)),
        "cpu_ms_per_frame_p99": float(np.percentile(np.array(cpu_times[10:]) * 1000, 99)),
        "pace_fps": args.pace,
        "latency_ms_p50": float(np.percentile(np.array(latencies[10:]) * 1000, 50)),
        "latency_ms_p99": float(np.percentile(np.array(latencies[10:]) * 1000, 99)),
        "tracks": len(rx.reports()),
        "messages": rx.stats.messages,
        "target_fps": 60.0,
        "loadavg": os.getloadavg(),
    }
    result["meets_target"] = result["fps"] >= 60.0
    result["meets_latency_target"] = result["latency_ms_p99"] <= 50.0
    print(
        f"{w}x{h}, {args.drones} drones, {args.frames} frames, {args.search} search: "
        f"{result['fps']:.1f} fps, p50 {result['ms_per_frame_p50']:.2f} ms, p99 "
        f"{result['ms_per_frame_p99']:.2f} ms per frame, latency p99 "
        f"{result['latency_ms_p99']:.1f} ms at {args.pace:g} fps, the frame path's CPU p50 "
        f"{result['cpu_ms_per_frame_p50']:.1f} ms, p99 {result['cpu_ms_per_frame_p99']:.1f} ms "
        f"({'meets' if result['meets_target'] else 'misses'} the 60 fps target, "
        f"{'meets' if result['meets_latency_target'] else 'misses'} p99 <= 50 ms); "
        f"{result['tracks']} tracks, {result['messages']} messages; "
        f"{rx.stats.full_detections} whole-frame searches, {rx.stats.full_detect_overdue} "
        f"frames with one overdue; load {os.getloadavg()[0]:.1f}"
    )
    if args.json_path:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
