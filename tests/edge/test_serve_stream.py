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
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import paho.mqtt.client as mqtt
import pytest
from paho.mqtt.enums import CallbackAPIVersion

from edge import PanelTransmitter, Renderer, RenderSettings, camera_at
from edge._serve import FrameGrabber, SourceError, open_capture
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


def render_video(path: Path) -> dict[int, tuple[float, float]]:
    """Encode the scene with ffmpeg (H.264 in MPEG-TS); returns each drone's true centre in
    the pixels of the swarm's camera model (``edge serve``'s ``--camera``, the PoC's at its own
    1920x1080), in which the server publishes its measurements whatever the stream's size."""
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
    w, h = SIZE
    enc = subprocess.Popen(
        [ffmpeg(), "-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo"]
        + ["-pix_fmt", "bgr24", "-s", f"{w}x{h}", "-r", str(FPS), "-i", "-"]
        + ["-c:v", "libx264", "-preset", "ultrafast", "-crf", "12", "-g", "30"]
        + ["-pix_fmt", "yuv420p", "-f", "mpegts", str(path)],
        stdin=subprocess.PIPE,
    )
    assert enc.stdin is not None
    for k in range(int(SECONDS * FPS)):
        frame = renderer.render(k, pos, txs)
        enc.stdin.write(frame.image.tobytes())
    enc.stdin.close()
    assert enc.wait(60) == 0
    wire = Camera.poc()
    return {i: tuple(map(float, wire.project(np.array(DRONES[i]), 0.12)[0])) for i in ids}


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
        server.send_signal(signal.SIGINT)
        _, err = server.communicate(timeout=30)
        stop.set()
        swarm.join(5)
        time.sleep(0.3)
        sub.stop()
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
    tmp_path: Path,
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

