"""``edge serve`` on a real stream: Debian's ffmpeg sends the synthetic camera's video to a
loopback UDP port, the server reads it through OpenCV's FFmpeg backend and publishes to a real
Mosquitto; a subscriber checks what arrives. ffmpeg is a required part of the project
(scripts/setup.sh installs it): when it is missing the test fails saying so."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import paho.mqtt.client as mqtt
import pytest
from paho.mqtt.enums import CallbackAPIVersion

from edge import PanelTransmitter, Renderer, RenderSettings, camera_at
from edge._serve import FrameGrabber, SourceError, open_capture, raw_i420
from edge._yuv import I420Frame
from edge.cli import main
from flight._state import DroneState, Mode
from flight._wire import encode_state, new_session_id
from flight.camera import Camera
from led_tx import Keying, PanelLayout, choose_cell_layout, make_modulator
from tests.mqtt_broker import MosquittoBroker

REPO = Path(__file__).resolve().parents[2]
SIZE = (1280, 720)
FPS = 60
SECONDS = 7.0
# drone id -> camera-frame position (m): 6 and 8 m away, in the sky
DRONES = {3: (-0.6, 6.0, 0.9), 4: (0.8, 8.0, 1.2)}


def ffmpeg() -> str:
    path = shutil.which("ffmpeg")
    if path is None:
        raise RuntimeError("Debian's ffmpeg is needed (apt-get install ffmpeg; scripts/setup.sh)")
    return path


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def telemetry(drone_id: int) -> Any:
    def payload(k: int, t: float) -> bytes:
        body = {"id": drone_id, "t": round(1765432100 + t, 2), "p": [1.0, 2.0, 3.0], "m": "CR"}
        return json.dumps(body, separators=(",", ":")).encode()[:48]

    return payload


def scene_frames() -> Iterator[bytes]:
    """The scene's BGR frames, SECONDS of them at FPS."""
    cam = camera_at(Camera.poc(), *SIZE)
    layout = PanelLayout()
    ids = sorted(DRONES)
    pos = np.array([DRONES[i] for i in ids])
    txs = [
        PanelTransmitter(
            i,
            make_modulator(
                "nrz",
                layout,
                choose_cell_layout(float(np.linalg.norm(p)), cam.intrinsics.fx_px, layout),
                Keying.OOK,
            ),
            payload_for=telemetry(i),
        )
        for i, p in zip(ids, pos, strict=True)
    ]
    renderer = Renderer(cam, settings=RenderSettings(seed=0))
    for k in range(int(SECONDS * FPS)):
        yield renderer.render(k, pos, txs).image.tobytes()


def true_centres() -> dict[int, tuple[float, float]]:
    """Each drone's true centre in the pixels of the swarm's camera model (``edge serve``'s
    ``--camera``, the PoC's at its own 1920x1080), in which the server publishes its
    measurements whatever the stream's size."""
    wire = Camera.poc()
    return {i: tuple(map(float, wire.project(np.array(p), 0.12)[0])) for i, p in DRONES.items()}


def render_video(path: Path) -> dict[int, tuple[float, float]]:
    """Encode the scene with ffmpeg (H.264 in MPEG-TS); returns :func:`true_centres`."""
    w, h = SIZE
    enc = subprocess.Popen(
        [ffmpeg(), "-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo"]
        + ["-pix_fmt", "bgr24", "-s", f"{w}x{h}", "-r", str(FPS), "-i", "-"]
        + ["-c:v", "libx264", "-preset", "ultrafast", "-crf", "12", "-g", "30"]
        + ["-pix_fmt", "yuv420p", "-f", "mpegts", str(path)],
        stdin=subprocess.PIPE,
    )
    assert enc.stdin is not None
    for frame in scene_frames():
        enc.stdin.write(frame)
    enc.stdin.close()
    assert enc.wait(60) == 0
    return true_centres()


class Subscriber:
    def __init__(self, broker: MosquittoBroker) -> None:
        self.messages: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id="test-sub")
        self.client.on_message = self._on
        self.client.connect(broker.host, broker.port)
        self.client.subscribe("vlc/default/#", qos=1)
        self.client.loop_start()

    def _on(self, _c: Any, _u: Any, msg: Any) -> None:
        with self._lock:
            self.messages.append((msg.topic, bytes(msg.payload)))

    def on(self, suffix: str) -> list[tuple[str, bytes]]:
        with self._lock:
            return [(t, p) for t, p in self.messages if t.endswith(suffix)]

    def stop(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()


def share_states(broker: MosquittoBroker, stop: threading.Event) -> None:
    """The swarm's states at 10 Hz: drones 3 and 4 where they are, and a wrong one, drone 5,
    on top of drone 4 (a drone whose GNSS is off by metres)."""
    client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id="test-swarm")
    client.connect(broker.host, broker.port)
    client.loop_start()
    sessions = {i: new_session_id() for i in (3, 4, 5)}
    where = {3: DRONES[3], 4: DRONES[4], 5: DRONES[4]}
    seq = 0
    while not stop.is_set():
        for i, p in where.items():
            state = DroneState(i, seq, time.time(), p, (0.0, 0.0, 0.0), p, Mode.CRUISE)
            client.publish(f"vlc/default/drones/{i}/state", encode_state(state, sessions[i]))
        seq += 1
        stop.wait(0.1)
    client.loop_stop()
    client.disconnect()


def end_server(
    server: subprocess.Popen[str] | None,
    stop: threading.Event,
    swarm: threading.Thread,
    sub: Subscriber,
) -> str:
    """SIGINT the server (its summary written on the way out), stop the swarm's states and
    the subscriber; the server's stderr."""
    err = ""
    if server is not None:
        server.send_signal(signal.SIGINT)
        _, err = server.communicate(timeout=30)
    stop.set()
    swarm.join(5)
    time.sleep(0.3)
    sub.stop()
    return err


def test_edge_serve_reads_a_live_udp_stream_and_publishes_confirmed_drones_only(
    tmp_path: Path, mosquitto: MosquittoBroker
) -> None:
    video = tmp_path / "scene.ts"
    truth = render_video(video)
    port = free_udp_port()
    sub = Subscriber(mosquitto)
    stop = threading.Event()
    swarm = threading.Thread(target=share_states, args=(mosquitto, stop), daemon=True)
    swarm.start()
    summary_path = tmp_path / "summary.json"
    messages_path = tmp_path / "messages.jsonl"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    server = subprocess.Popen(
        [sys.executable, "-m", "edge.cli", "serve", "--source", f"udp://127.0.0.1:{port}"]
        + ["--broker", f"mqtt://{mosquitto.host}:{mosquitto.port}", "--fps", str(FPS)]
        + ["--messages", str(messages_path), "--json", str(summary_path), "--quiet"]
        + ["--open-timeout", "30", "--buffer", "32"],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(1.0)  # the server listens before the first packet
        sender = subprocess.run(
            # At a quarter of real time (15 fps): a loaded test machine keeps up, so the decoding
            # checked here does not depend on its load (dropping is tested below).
            [ffmpeg(), "-hide_banner", "-loglevel", "error", "-readrate", "0.25", "-i", str(video)]
            + ["-c", "copy", "-f", "mpegts", f"udp://127.0.0.1:{port}?pkt_size=1316"],
            timeout=120,
        )
        assert sender.returncode == 0
        time.sleep(1.0)  # the last frames through the server
    finally:
        err = end_server(server, stop, swarm, sub)
    assert server.returncode == 0, err
    summary = json.loads(summary_path.read_text())
    # Every frame that arrived was processed or dropped and counted (the buffer holds 32).
    done = summary["frames_processed"] + summary["frames_dropped"]
    assert done <= summary["frames_grabbed"] <= done + 32
    assert summary["frames_processed"] > FPS  # the stream was read
    assert set(summary["identified"]) == {"3", "4"}, json.dumps(summary)
    # Measurements for the identified drones only: the wrong shared state (drone 5 on top of
    # drone 4) never became a measurement, nor moved drone 4's.
    measured = sub.on("/measurement")
    ids = {t.split("/")[3] for t, _ in measured}
    assert ids == {"3", "4"}
    for topic, payload in measured:
        m = json.loads(payload)
        assert set(m) == {"v", "kind", "id", "camera", "frame", "stamp", "px", "size", "sigma_px"}
        assert m["v"] == 2 and m["kind"] == "measurement" and str(m["id"]) == topic.split("/")[3]
        tx, ty = truth[m["id"]]
        error = math.dist(m["px"], (tx, ty))
        assert error <= 3 * math.sqrt(2) * m["sigma_px"], (m, truth[m["id"]])
    links = sub.on("/link/3") + sub.on("/link/4")
    assert links and all(json.loads(p)["goodput_bps"] >= 0 for _, p in links)
    # Decoded messages went to the topic and to the file, with their drone once identified.
    on_topic = sub.on("/edge/cam0/messages")
    in_file = [json.loads(line) for line in messages_path.read_text().splitlines()]
    assert len(on_topic) == len(in_file) == summary["messages"] >= 4
    assert {m["id"] for m in in_file} >= {3, 4}


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def test_edge_serve_takes_a_raw_i420_tcp_stream_as_it_comes_and_reads_it_alike(
    tmp_path: Path, mosquitto: MosquittoBroker
) -> None:
    """A raw camera's stream (rawvideo yuv420p in NUT over TCP, as a capture card gives it):
    the server keeps its frames planar and converts only what it reads (``--frames auto``),
    and identifies and measures the drones as from the encoded stream above."""
    port = free_tcp_port()
    w, h = SIZE
    sender = subprocess.Popen(
        # At half real time: a loaded test machine keeps up, so no frame is dropped and what
        # is decoded does not depend on its load.
        [ffmpeg(), "-hide_banner", "-loglevel", "error", "-readrate", "0.5", "-f", "rawvideo"]
        + ["-pix_fmt", "bgr24", "-s", f"{w}x{h}", "-r", str(FPS), "-i", "-", "-pix_fmt", "yuv420p"]
        + ["-c:v", "rawvideo", "-f", "nut", f"tcp://127.0.0.1:{port}?listen=1"],
        stdin=subprocess.PIPE,
    )
    assert sender.stdin is not None
    sub = Subscriber(mosquitto)
    stop = threading.Event()
    swarm = threading.Thread(target=share_states, args=(mosquitto, stop), daemon=True)
    swarm.start()
    summary_path = tmp_path / "summary.json"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    server = None
    try:
        frames = scene_frames()
        sender.stdin.write(next(frames))  # ffmpeg listens once it knows its input
        time.sleep(1.0)
        server = subprocess.Popen(
            [sys.executable, "-m", "edge.cli", "serve", "--source", f"tcp://127.0.0.1:{port}"]
            + ["--broker", f"mqtt://{mosquitto.host}:{mosquitto.port}", "--fps", str(FPS)]
            + ["--json", str(summary_path), "--quiet", "--open-timeout", "30"]
            + ["--buffer", "32"],
            env=env,
            stderr=subprocess.PIPE,
            text=True,
        )
        # TCP holds the sender to what the server reads: nothing is lost in the stream.
        for frame in frames:
            sender.stdin.write(frame)
        sender.stdin.close()
        assert sender.wait(120) == 0
        time.sleep(1.0)  # the last frames through the server
    finally:
        if sender.poll() is None:
            sender.kill()
        err = end_server(server, stop, swarm, sub)
    assert server is not None and server.returncode == 0, err
    summary = json.loads(summary_path.read_text())
    assert summary["frames_format"] == "i420", summary
    assert summary["refused"] == {}, summary  # (failed reads: those after the stream ended)
    # Every frame sent was processed, dropped or counted lost (a few before the server's
    # first read, in both modes), none refused.
    done = summary["frames_processed"] + summary["frames_dropped"]
    assert done + summary["frames_lost_in_stream"] == int(SECONDS * FPS), summary
    assert done >= int(SECONDS * FPS) - 8 and summary["frames_dropped"] == 0, summary
    assert set(summary["identified"]) == {"3", "4"}, json.dumps(summary)
    truth = true_centres()
    measured = sub.on("/measurement")
    assert {t.split("/")[3] for t, _ in measured} == {"3", "4"}
    for _, payload in measured:
        m = json.loads(payload)
        error = math.dist(m["px"], truth[m["id"]])
        assert error <= 3 * math.sqrt(2) * m["sigma_px"], (m, truth[m["id"]])
    assert summary["messages"] >= 4


def test_a_raw_i420_source_is_read_as_sent_and_an_encoded_one_as_before(tmp_path: Path) -> None:
    w, h, n = 64, 48, 12
    rng = np.random.default_rng(7)
    frames = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]
    raw, sent = tmp_path / "raw.nut", tmp_path / "sent.yuv"
    for out, fmt in ((raw, ["-c:v", "rawvideo", "-f", "nut"]), (sent, ["-f", "rawvideo"])):
        subprocess.run(
            [ffmpeg(), "-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo"]
            + ["-pix_fmt", "bgr24", "-s", f"{w}x{h}", "-r", "60", "-i", "-"]
            + ["-pix_fmt", "yuv420p", *fmt, str(out)],
            input=b"".join(f.tobytes() for f in frames),
            check=True,
            timeout=60,
        )
    cap = open_capture(str(raw))
    size = raw_i420(cap)
    assert size == (w, h)
    grabber = FrameGrabber(cap, buffer=n, max_failures=1, i420_size=size).start()
    while not grabber.ended:
        time.sleep(0.01)
    got = []
    while (g := grabber.get(0.1)) is not None:
        got.append(g)
    grabber.stop()
    # Each frame's bytes exactly as ffmpeg sent them.
    planes = np.frombuffer(sent.read_bytes(), np.uint8).reshape(n, -1)
    assert len(got) == n and all(isinstance(g.image, I420Frame) for g in got)
    assert all(np.array_equal(g.image.data, p) for g, p in zip(got, planes, strict=True))  # type: ignore[union-attr]
    # An encoded stream is not raw I420: its frames come converted, as before.
    avi = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"MJPG"), 60, (w, h))
    for f in frames:
        writer.write(f)
    writer.release()
    cap = open_capture(str(avi))
    assert raw_i420(cap) is None
    ok, image = cap.read()
    cap.release()
    assert ok and image.shape == (h, w, 3)


def test_frames_the_server_cannot_take_are_dropped_and_counted(tmp_path: Path) -> None:
    """A consumer that never keeps up: the buffer stays bounded, every other frame counted."""
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 60, (64, 48))
    for k in range(40):
        writer.write(np.full((48, 64, 3), k * 5, np.uint8))
    writer.release()
    grabber = FrameGrabber(open_capture(str(path)), buffer=3, max_failures=1).start()
    while not grabber.ended:
        time.sleep(0.01)  # the server is busy elsewhere
    got = []
    while (g := grabber.get(0.1)) is not None:
        got.append(g)
    grabber.stop()
    assert grabber.grabbed == 40
    assert len(got) == 3 and grabber.dropped == 37
    assert [g.index for g in got] == [37, 38, 39]  # the newest kept, numbered by position


def test_a_source_that_cannot_be_used_is_refused_naming_it_and_what_is_allowed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SourceError, match=r"'nowhere\.mp4' is not a file, a camera"):
        open_capture("nowhere.mp4")
    with pytest.raises(SourceError, match="scheme 'ftp' is not one of udp, rtp, rtsp"):
        open_capture("ftp://127.0.0.1/x")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video")
    with pytest.raises(SourceError, match="not a container or codec OpenCV can read"):
        open_capture(str(junk))
    assert main(["serve", "--source", "nowhere.mp4"]) == 2
    assert main(["serve", "--source", str(junk), "--buffer", "0"]) == 2
    capsys.readouterr()
    assert main(["serve", "--source", str(junk), "--opencv-threads", "0"]) == 2
    assert "--opencv-threads 0 must be 1 to 64" in capsys.readouterr().err


def test_edge_serve_ends_on_sigint_with_its_summary_even_when_started_with_sigint_ignored(
    tmp_path: Path,
) -> None:
    # A program started in the background by a script inherits SIGINT ignored (POSIX sh);
    # the operator's Ctrl-C (or a harness's SIGINT) must still end the server cleanly.
    video = tmp_path / "scene.ts"
    render_video(video)
    port = free_udp_port()
    summary_path = tmp_path / "summary.json"
    server = subprocess.Popen(
        [sys.executable, "-m", "edge.cli", "serve", "--source", f"udp://127.0.0.1:{port}"]
        + ["--fps", str(FPS), "--json", str(summary_path), "--quiet"]
        + ["--open-timeout", "30", "--read-timeout", "10", "--stall", "60"],
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        time.sleep(1.0)
        sender = subprocess.run(
            [ffmpeg(), "-hide_banner", "-loglevel", "error", "-readrate", "1", "-i", str(video)]
            + ["-c", "copy", "-f", "mpegts", f"udp://127.0.0.1:{port}?pkt_size=1316"],
            timeout=120,
            stdin=subprocess.DEVNULL,
        )
        assert sender.returncode == 0
    finally:
        # The stream has stopped; the server would wait --stall (60 s) for more.
        server.send_signal(signal.SIGINT)
        try:
            _, err = server.communicate(timeout=25)
        except subprocess.TimeoutExpired:
            server.kill()
            _, err = server.communicate()
            raise AssertionError(f"edge serve ignored SIGINT: {err[-2000:]}") from None
    assert server.returncode == 0, err
    summary = json.loads(summary_path.read_text())
    assert summary["frames_processed"] > 0

