"""``edge serve``'s command: options checked, the parts built, the summary written."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import signal
import sys
import time
from pathlib import Path

import cv2

from edge._identify import Identifier, IdentityParams
from edge._live import LiveCore
from edge._pipeline import Receiver
from edge._render import camera_at
from edge._serve import FrameGrabber, MqttLink, SourceError, open_capture, raw_i420, serve
from flight._wire import check_prefix, default_prefix
from flight.camera import Camera
from flight.scenario import load_scenario
from led_tx import Keying, Modulation


def _camera(text: str) -> Camera:
    if text == "poc":
        return Camera.poc()
    path = Path(text)
    if not path.is_file():
        raise ValueError(f"--camera {text!r}: not 'poc' nor a scenario TOML file")
    return load_scenario(path).camera


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def cmd_serve(args: argparse.Namespace) -> int:
    # Ctrl-C ends the server with its summary written, however it was started: a program
    # started in the background by a script inherits SIGINT ignored, and Python then keeps it
    # so (seen: SIGINT'd beside PX4, it streamed on until killed, its summary lost).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if not 1 <= args.buffer <= 64:
        raise ValueError(f"--buffer {args.buffer!r} must be 1 to 64 frames")
    if not 1 <= args.opencv_threads <= 64:
        raise ValueError(f"--opencv-threads {args.opencv_threads!r} must be 1 to 64")
    cv2.setNumThreads(args.opencv_threads)
    if args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0):
        raise ValueError(f"--fps {args.fps!r} must be a positive number of frames per second")
    prefix = check_prefix(args.topic_prefix) if args.topic_prefix else default_prefix()
    camera = _camera(args.camera)
    identity = IdentityParams(confirm_messages=args.confirm_messages)
    cap = open_capture(args.source, args.open_timeout, args.read_timeout)
    w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
    h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    fps = args.fps or float(cap.get(cv2.CAP_PROP_FPS) or 0.0) or 60.0
    if w <= 0 or h <= 0:
        cap.release()
        raise SourceError(f"source {args.source!r} does not say its frame size")
    if not args.symbol_rate > 0 or fps < 2 * args.symbol_rate:
        cap.release()
        raise ValueError(
            f"source {args.source!r} runs at {fps:g} fps: it must sample each of the "
            f"{args.symbol_rate:g} symbols/s at least twice (give --fps if it says wrong)"
        )
    is_file = Path(args.source).is_file()
    rx = Receiver(
        frame_size=(w, h),
        keying=Keying(args.keying),
        modulation=Modulation(args.modulation),
        samples_per_symbol=fps / args.symbol_rate,
        full_detect_every=args.full_detect_every,
        background_search=args.search == "background",
    )
    core = LiveCore(
        rx,
        camera_at(camera, w, h),
        camera_id=args.camera_id,
        prefix=prefix,
        identifier=Identifier(identity),
        wire_camera=camera,
    )
    link = None
    if args.broker:
        link = MqttLink(args.broker, prefix)
        try:
            link.start()
        except ConnectionError:
            cap.release()
            raise
    i420 = raw_i420(cap) if args.frames == "auto" else None
    grabber = FrameGrabber(
        cap,
        i420_size=i420,
        pace_fps=fps if is_file else None,
        buffer=args.buffer,
        fps=fps,
        max_failures=1 if is_file else 30,
        stall_s=0.0 if is_file else args.stall,
    )
    print(
        f"edge serve: {args.source} {w}x{h} at {fps:g} fps -> "
        f"{link.config.url if link else 'no broker'} ({prefix}), camera {args.camera_id}"
        + (", raw I420 frames" if i420 else ""),
        file=sys.stderr,
    )
    t0 = time.monotonic()
    with contextlib.ExitStack() as stack:
        messages = stack.enter_context(args.messages.open("a")) if args.messages else None
        record = stack.enter_context(args.record.open("a")) if args.record else None
        stack.callback(rx.close)
        # A search worker still importing would leave the first frames to regions alone.
        rx.wait_ready(args.open_timeout)
        grabber.start()
        signal.signal(signal.SIGTERM, _interrupt)
        try:
            stats = serve(
                core,
                grabber,
                link,
                messages_file=messages,
                record_file=record,
                max_frames=args.max_frames,
                duration_s=args.duration,
                status=None if args.quiet else sys.stderr,
            )
        finally:
            grabber.stop(args.read_timeout + 1.0)
            if link is not None:
                time.sleep(0.2)  # let paho's thread write what is queued
                link.stop()
    wall = time.monotonic() - t0
    summary = {
        "source": args.source,
        "frame_size": [w, h],
        "fps_source": fps,
        "frames_processed": rx.stats.frames,
        "frames_grabbed": grabber.grabbed,
        "frames_dropped": grabber.dropped,
        "frames_lost_in_stream": grabber.lost,
        "frames_failed": grabber.failed,
        "frames_format": "i420" if i420 else "bgr",
        "fps_processed": stats.fps,
        "wall_s": wall,
        "latency_ms_p50": stats.latency_percentile(50),
        "latency_ms_p99": stats.latency_percentile(99),
        "messages": rx.stats.messages,
        "measurements": core.measurements,
        "identified": {str(d): t for t, d in core.identifier.identified().items()},
        "identity": dataclasses.asdict(core.identifier.stats),
        "full_detections": rx.stats.full_detections,
        "search": args.search,
        "full_detect_overdue": rx.stats.full_detect_overdue,
        "full_detect_failures": rx.stats.full_detect_failures,
        "refused": dict(rx.stats.refused),
        "published": link.published if link else 0,
        "publish_failed": link.publish_failed if link else 0,
        "bus": dataclasses.asdict(link.stats) if link else None,
    }
    print(json.dumps(summary, default=str), file=sys.stderr)
    if args.json_path:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return 0
