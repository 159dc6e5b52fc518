"""The live edge server through a real loopback stream: does ``edge serve`` keep up?

    .venv/bin/python benchmarks/serve_live.py --size 3840x2160 --json out/serve_live.json

Renders ``--seconds`` of ``--drones`` drones (PoC camera at ``--size``, 10 m to 80 m in the sky,
on-off keyed NRZ panels sending ``flight run``'s telemetry, street lights), encodes them once
with Debian's ffmpeg (``--codec``: H.264 CRF 12 in MPEG-TS by default; MJPEG, or raw frames,
yuv420p or BGR, in NUT), then streams the file in real time (``-re``, ``-c copy``) to a
loopback UDP port (or TCP, ``--transport``) that ``edge serve`` reads (OpenCV's FFmpeg backend),
publishing to a real Mosquitto. The shared states of the drones are published at 10 Hz, so
tracks are identified after one telemetry message. Prints and writes what ``edge serve``
reports: frames processed, dropped (the server behind) and lost in the stream (never reached
it), the processing rate, capture-to-publish latency (a frame's arrival at the server to the
publication of its measurements) p50 and p99, drones identified, measurements received.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import paho.mqtt.client as mqtt  # noqa: E402
from paho.mqtt.enums import CallbackAPIVersion  # noqa: E402

from edge import PanelTransmitter, Renderer, RenderSettings, camera_at  # noqa: E402
from flight._state import DroneState, Mode  # noqa: E402
from flight._wire import encode_state, new_session_id  # noqa: E402
from flight.camera import Camera  # noqa: E402
from led_tx import Keying, PanelLayout, choose_cell_layout, make_modulator  # noqa: E402
from tests.mqtt_broker import MosquittoBroker  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="3840x2160")
    ap.add_argument("--drones", type=int, default=8)
    ap.add_argument(
        "--payload",
        choices=("telemetry", "id"),
        default="telemetry",
        help="what the panels send: telemetry (48 bytes, as `flight run --led-port`) or the id "
        "alone (as it sends with --camera-feedback until the camera has named the drone: "
        "5.6 s a message on the far drones: a scene of 12 s or more holds most drones' whole)",
    )
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--full-detect-every", type=int, default=6)
    ap.add_argument(
        "--transport",
        choices=["udp", "tcp"],
        default="udp",
        help="udp (default; packets lost beyond the socket buffer are lost) or tcp (ffmpeg "
        "listens, edge serve connects; no loss)",
    )
    ap.add_argument(
        "--codec",
        choices=sorted(CODECS),
        default="h264",
        help="what the stream carries: h264 (MPEG-TS, the default), mjpeg (NUT), or raw frames "
        "(NUT): rawvideo (yuv420p, converted to BGR by the reader) or bgr24 (no conversion); "
        "raw frames need --transport tcp (UDP loses most of them beyond the socket buffer)",
    )
    ap.add_argument(
        "--loop",
        type=int,
        default=0,
        help="send the encoded scene this many extra times back to back (ffmpeg -stream_loop): "
        "a long stream from a short raw file; messages cut at the seam are lost",
    )
    ap.add_argument(
        "--decode-only",
        action="store_true",
        help="only read the encoded scene through OpenCV's FFmpeg backend as fast as it goes "
        "(what edge serve's grabber does per frame): frames per second and CPU per frame",
    )
    ap.add_argument(
        "--frames",
        choices=["auto", "bgr"],
        default="auto",
        help="edge serve --frames: auto keeps a raw I420 stream's frames as they come (the "
        "default), bgr has the reader convert every frame whole (before)",
    )
    ap.add_argument("--buffer", type=int, default=2, help="edge serve --buffer (2, its default)")
    ap.add_argument("--video", type=Path, help="reuse (or keep) the encoded scene here")
    ap.add_argument("--json", type=Path, dest="json_path")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    fps = 60
    poc = Camera.poc()
    cam = camera_at(poc, w, h)
    layout = PanelLayout()
    distances = np.linspace(10, 80, args.drones)
    us = np.linspace(-0.35, 0.35, args.drones)
    pos = np.array([[u * d, d, 0.15 * d] for u, d in zip(us, distances, strict=True)])
    ids = list(range(1, args.drones + 1))

    def telemetry(i: int) -> Any:
        def payload(k: int, t: float) -> bytes:
            if args.payload == "id":
                return json.dumps({"id": i}, separators=(",", ":")).encode()
            body = {"id": i, "t": round(1765432100 + t, 2), "p": [1.0, 2.0, 3.0], "m": "CR"}
            return json.dumps(body, separators=(",", ":")).encode()[:48]

        return payload

    txs = [
        PanelTransmitter(
            i,
            make_modulator(
                "nrz", layout, choose_cell_layout(d, poc.intrinsics.fx_px, layout), Keying.OOK
            ),
            payload_for=telemetry(i),
            start_s=-float(k),
        )
        for k, (i, d) in enumerate(zip(ids, distances, strict=True))
    ]
    renderer = Renderer(cam, settings=RenderSettings(seed=0))
    work = Path(tempfile.mkdtemp(prefix="serve_live_"))
    video = args.video if args.video else work / f"scene.{CODECS[args.codec][1]}"
    t0 = time.time()
    if video.is_file():
        print(f"reusing {video}", flush=True)
    else:
        render(video, renderer, pos, txs, w, h, fps, int(args.seconds * fps), args.codec)
        print(f"rendered and encoded {args.seconds:g} s in {time.time() - t0:.0f} s", flush=True)
    if args.decode_only:
        decode_only(args, video, w, h)
        return 0
    run_server(args, video, work, pos, ids, w, h, fps)
    return 0


def _cpu_s(proc: subprocess.Popen[bytes]) -> float:
    """Wait for ``proc``; the user and system CPU seconds it used."""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return float(usage.ru_utime + usage.ru_stime)


def decode_only(args: argparse.Namespace, video: Path, w: int, h: int) -> None:
    import cv2

    load_before = os.getloadavg()
    cap = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        raise SystemExit(f"OpenCV cannot open {video}")
    n = 0
    t0, c0 = time.perf_counter(), time.process_time()
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        n += 1
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    cap.release()
    result = {
        "frame_size": [w, h],
        "codec": args.codec,
        "frames": n,
        "fps": n / wall if wall > 0 else 0.0,
        "cpu_ms_per_frame": 1000 * cpu / max(n, 1),
        "cpu_limited_fps_per_core": n / cpu if cpu > 0 else 0.0,
        "file_bytes": video.stat().st_size,
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
    }
    print(
        f"{w}x{h} {args.codec}: {n} frames read by OpenCV at {result['fps']:.1f} fps, "
        f"{result['cpu_ms_per_frame']:.1f} ms CPU per frame (all threads), "
        f"{result['file_bytes'] / max(n, 1) / 1e6:.2f} MB per frame; load "
        f"{load_before[0]:.2f} -> {os.getloadavg()[0]:.2f}"
    )
    if args.json_path:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")


CODECS: dict[str, tuple[list[str], str]] = {
    # name: (ffmpeg encoder options, container)
    "h264": (
        [
            "-c:v",
            "libx264",
            "-preset",
            "ultrafast",
            "-crf",
            "12",
            "-g",
            "60",
            "-pix_fmt",
            "yuv420p",
        ],
        "mpegts",
    ),
    "mjpeg": (["-c:v", "mjpeg", "-q:v", "3", "-pix_fmt", "yuvj420p"], "nut"),
    "rawvideo": (["-c:v", "rawvideo", "-pix_fmt", "yuv420p"], "nut"),
    "bgr24": (["-c:v", "rawvideo", "-pix_fmt", "bgr24"], "nut"),
}


def render(  # noqa: PLR0913 - the scene as the other benchmark scripts pass it, plus the codec
    video: Path,
    renderer: Any,
    pos: Any,
    txs: Any,
    w: int,
    h: int,
    fps: int,
    n: int,
    codec: str = "h264",
) -> None:
    options, container = CODECS[codec]
    enc = subprocess.Popen(
        ["ffmpeg", "-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo"]
        + ["-pix_fmt", "bgr24", "-s", f"{w}x{h}", "-r", str(fps), "-i", "-"]
        + options
        + ["-f", container, str(video)],
        stdin=subprocess.PIPE,
    )
    assert enc.stdin is not None
    for k in range(n):
        enc.stdin.write(renderer.render(k, pos, txs).image.tobytes())
    enc.stdin.close()
    enc.wait()


def run_server(
    args: argparse.Namespace,
    video: Path,
    work: Path,
    pos: Any,
    ids: list[int],
    w: int,
    h: int,
    fps: int,
) -> None:
    broker = MosquittoBroker(work / "broker", verbose=False)
    broker.start()
    stop = threading.Event()

    def swarm() -> None:
        client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id="bench-swarm")
        client.connect(broker.host, broker.port)
        client.loop_start()
        sessions = {i: new_session_id() for i in ids}
        seq = 0
        while not stop.is_set():
            for i, p in zip(ids, pos, strict=True):
                q = (float(p[0]), float(p[1]), float(p[2]))
                state = DroneState(i, seq, time.time(), q, (0.0, 0.0, 0.0), q, Mode.CRUISE)
                client.publish(f"vlc/default/drones/{i}/state", encode_state(state, sessions[i]))
            seq += 1
            stop.wait(0.1)
        client.loop_stop()
        client.disconnect()

    received: list[str] = []
    sub = mqtt.Client(CallbackAPIVersion.VERSION2, client_id="bench-sub")
    sub.on_message = lambda _c, _u, m: received.append(m.topic)
    sub.connect(broker.host, broker.port)
    sub.subscribe("vlc/default/drones/+/measurement")
    sub.loop_start()
    threading.Thread(target=swarm, daemon=True).start()
    kind = socket.SOCK_DGRAM if args.transport == "udp" else socket.SOCK_STREAM
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    summary_path = work / "summary.json"
    load_before = os.getloadavg()
    sender_cmd = ["ffmpeg", "-hide_banner", "-loglevel", "error", "-nostdin", "-re"]
    if args.loop:
        sender_cmd += ["-stream_loop", str(args.loop)]
    sender_cmd += ["-i", str(video), "-c", "copy", "-f", CODECS[args.codec][1]]
    sender = None
    if args.transport == "tcp":
        sender = subprocess.Popen([*sender_cmd, f"tcp://127.0.0.1:{port}?listen=1"])
        time.sleep(1.0)
    server = subprocess.Popen(
        [sys.executable, "-m", "edge.cli", "serve"]
        + ["--source", f"{args.transport}://127.0.0.1:{port}"]
        + ["--broker", f"mqtt://{broker.host}:{broker.port}", "--fps", str(fps), "--quiet"]
        + ["--full-detect-every", str(args.full_detect_every), "--confirm-messages", "1"]
        + ["--json", str(summary_path), "--open-timeout", "30", "--frames", args.frames]
        + ["--buffer", str(args.buffer)],
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    if sender is None:
        time.sleep(1.5)
        sender = subprocess.Popen([*sender_cmd, f"udp://127.0.0.1:{port}?pkt_size=1316"])
    # CPU seconds each used (its own threads and the processes it waited for: the server's
    # search worker), from the kernel's accounting: what the machine's other load does not add.
    sender_cpu = _cpu_s(sender)
    time.sleep(1.0)
    server.send_signal(2)
    server_cpu = _cpu_s(server)
    stop.set()
    sub.loop_stop()
    broker.stop()
    if sender.returncode != 0:
        raise SystemExit(f"the ffmpeg sender failed (exit {sender.returncode})")
    summary = json.loads(summary_path.read_text())
    sent = int(args.seconds * fps) * (1 + args.loop)
    result = {
        "frame_size": [w, h],
        "drones": args.drones,
        "seconds": args.seconds,
        "payload": args.payload,
        "full_detect_every": args.full_detect_every,
        "transport": args.transport,
        "codec": args.codec,
        "frames": args.frames,
        "buffer": args.buffer,
        "frames_sent": sent,
        **{k: summary[k] for k in summary if k.startswith(("frames_", "fps_", "latency_"))},
        "server_cpu_ms_per_frame": 1000 * server_cpu / max(summary["frames_processed"], 1),
        "sender_cpu_ms_per_frame": 1000 * sender_cpu / max(sent, 1),
        "identified": len(summary["identified"]),
        "messages": summary["messages"],
        "measurements_received": len(received),
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
    }
    print(
        f"{w}x{h}, {args.drones} drones, {args.seconds:g} s at {fps} fps through "
        f"{args.transport} ({args.codec}, {result['frames_sent']} frames sent): processed "
        f"{result['frames_processed']} ({result['fps_processed']:.1f} fps), dropped "
        f"{result['frames_dropped']}, lost in the stream {result['frames_lost_in_stream']}; "
        f"latency p50 {result['latency_ms_p50']:.1f} ms, p99 {result['latency_ms_p99']:.1f} ms; "
        f"{result['identified']} identified, {result['measurements_received']} measurements; "
        f"CPU per frame: server {result['server_cpu_ms_per_frame']:.1f} ms, sender "
        f"{result['sender_cpu_ms_per_frame']:.1f} ms; "
        f"load {load_before[0]:.2f} -> {os.getloadavg()[0]:.2f}"
    )
    if args.json_path:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    sys.exit(main())
