"""The camera in the loop of a SITL flight: the synthetic camera films the vehicles' truth,
Debian's ffmpeg streams it to a loopback UDP port, ``edge serve`` reads the stream and
publishes its measurements to the flight's broker.

:class:`LiveCamera` renders, in a thread of the test process, one frame per 1/60 s of wall
time (or as fast as the machine allows: the stream's clock then runs behind the wall clock,
and every frame is still of the truth at the moment it was rendered) with edge's
:class:`edge.Renderer`, the drones where the :class:`tests.flight_sitl._harness.Field`'s
recorder last saw them, and each drone's panel showing what ``flight run --led-port`` shows:
its id alone (``{"id":N}``, about 5 s of video) until the server has measured the drone
within ``flight.runner.IDENTIFIED_FOR_S`` (the runner with ``--camera-feedback`` knows so from
the same measurement topic, which this camera subscribes to as well), then the id alone and
its telemetry (``{"id":N,"t":..., "p":[...],"m":..}`` cut at 48 bytes, about 16 s) by turns,
on-off keyed NRZ, as one cell (WHOLE: the panels span a few pixels at these distances). ffmpeg
encodes the raw frames (H.264, ultrafast, zero latency) into MPEG-TS over UDP; ``edge
serve`` identifies the drones by that telemetry and writes ``--record`` (what ``flight
report`` reads) and its summary.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

from edge import PanelTransmitter, Renderer, RenderSettings, camera_at
from flight._wire import default_prefix
from flight.runner import IDENTIFIED_FOR_S
from led_tx import CellLayout, Keying, PanelLayout, make_modulator
from tests.edge.test_serve_stream import ffmpeg, free_udp_port
from tests.flight_sitl._harness import CAMERA, DRONE_RADIUS_M, REPO, Field

SIZE = (1280, 720)
FPS = 60
SCENARIO = REPO / "scenarios" / "paper.toml"  # its camera is the harness's (simulation, 1 m)
MESSAGE_BYTES = 48  # flight run --led-port's telemetry is cut there
LEAD_S = 1.5  # video time at which the panels' first whole message begins


@dataclass
class Measurement:
    drone_id: int
    frame: int  # the frame's number by the stream's timestamps (the rendered frame's, offset)
    stamp: float  # wall clock (time.time()) of the frame's arrival at the server
    centre_px: tuple[float, float]
    radius_px: float
    sigma_px: float


@dataclass
class LiveCamera:
    """See the module docstring; ``drone_ids[k]`` is the id of the Field's vehicle k."""

    field: Field
    drone_ids: list[int]
    size: tuple[int, int] = SIZE
    frames_rendered: int = 0
    frames_late: int = 0  # rendered after their slot (the stream's clock fell behind)
    # per rendered frame: the wall clock it was rendered at and the truth it shows
    rendered: list[tuple[float, np.ndarray]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    _encoder: subprocess.Popen[bytes] | None = None
    _server: subprocess.Popen[bytes] | None = None
    _error: BaseException | None = None
    _measured_at: dict[int, float] = field(default_factory=dict)  # drone id -> wall clock
    _sub: Any = None

    def _identified(self, drone_id: int) -> bool:
        at = self._measured_at.get(drone_id)
        return at is not None and time.time() - at <= IDENTIFIED_FOR_S

    def _on_measurement(self, _c: Any, _u: Any, msg: Any) -> None:
        self._measured_at[int(msg.topic.split("/")[-2])] = time.time()

    @property
    def record(self) -> Path:
        return self.field.workdir / "edge_record.jsonl"

    @property
    def messages(self) -> Path:
        return self.field.workdir / "edge_messages.jsonl"

    @property
    def server_log(self) -> Path:
        return self.field.workdir / "edge_serve.err"

    def start(self) -> None:
        sub = mqtt.Client(CallbackAPIVersion.VERSION2, client_id="live-camera-panels")
        sub.on_message = self._on_measurement
        sub.connect(self.field.broker.host, self.field.broker.port)
        sub.subscribe(f"{default_prefix()}/drones/+/measurement")
        sub.loop_start()
        self._sub = sub
        port = free_udp_port()
        w, h = self.size
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
        with self.server_log.open("wb") as err:
            self._server = subprocess.Popen(
                [sys.executable, "-m", "edge.cli", "serve", "--source", f"udp://127.0.0.1:{port}"]
                + ["--camera", str(SCENARIO), "--broker", self.field.broker.url]
                + ["--fps", str(FPS), "--confirm-messages", "1", "--buffer", "4"]
                + ["--record", str(self.record), "--messages", str(self.messages)]
                + ["--json", str(self.field.workdir / "edge_summary.json")]
                + ["--open-timeout", "60", "--read-timeout", "10", "--stall", "60"],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=err,
                env=env,
                cwd=str(REPO),
            )
        time.sleep(1.0)  # listening before the first packet
        self._encoder = subprocess.Popen(
            [ffmpeg(), "-hide_banner", "-loglevel", "error", "-f", "rawvideo"]
            + ["-pix_fmt", "bgr24", "-s", f"{w}x{h}", "-r", str(FPS), "-i", "-"]
            + ["-c:v", "libx264", "-preset", "ultrafast", "-tune", "zerolatency"]
            + ["-crf", "14", "-g", "30", "-pix_fmt", "yuv420p"]
            + ["-f", "mpegts", f"udp://127.0.0.1:{port}?pkt_size=1316"],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        self._thread = threading.Thread(target=self._film, name="live-camera", daemon=True)
        self._thread.start()

    def _telemetry(self, k: int) -> Any:
        def payload(n: int, _t: float) -> bytes:
            # flight run --led-port --camera-feedback: the id alone until the camera has named
            # the drone, then the id alone and telemetry by turns.
            if n % 2 == 0 or not self._identified(self.drone_ids[k]):
                return json.dumps({"id": self.drone_ids[k]}, separators=(",", ":")).encode()
            s = self.field.samples[-1] if self.field.samples else None
            p = s.positions[k].tolist() if s is not None else [0.0, 0.0, 0.0]
            body = {"id": self.drone_ids[k], "t": round(time.time(), 2),
                    "p": [round(c, 2) for c in p], "m": "CR"}  # fmt: skip
            return json.dumps(body, separators=(",", ":")).encode()[:MESSAGE_BYTES]

        return payload

    def _film(self) -> None:
        try:
            self._film_frames()
        except BaseException as e:  # reported by stop(), the test's thread
            self._error = e

    def _film_frames(self) -> None:
        assert self._encoder is not None and self._encoder.stdin is not None
        cam = camera_at(CAMERA, *self.size)
        layout = PanelLayout()
        modulators = [
            make_modulator("nrz", layout, CellLayout.WHOLE, Keying.OOK) for _ in self.drone_ids
        ]
        # The panels were sending before the camera began filming: the message on show then
        # is cut (and lost), the next begins LEAD_S into the video.
        message_s = len(modulators[0].encode(self._telemetry(0)(0, 0.0))) / 30.0
        txs = [
            PanelTransmitter(
                i,
                modulators[k],
                message_bytes=MESSAGE_BYTES,
                payload_for=self._telemetry(k),
                start_s=LEAD_S - message_s,
            )
            for k, i in enumerate(self.drone_ids)
        ]
        renderer = Renderer(cam, settings=RenderSettings(seed=5))
        start = time.monotonic()
        k = 0
        while not self._stop.is_set():
            if not self.field.samples:
                time.sleep(0.05)
                continue
            slot = start + k / FPS
            ahead = slot - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
            elif ahead < -1.0 / FPS:
                self.frames_late += 1
            s = self.field.samples[-1]
            pos = np.asarray(s.positions, dtype=float)
            image = renderer.render(k, pos, txs).image
            self.rendered.append((time.time(), pos))
            self._encoder.stdin.write(image.tobytes())
            self.frames_rendered += 1
            k += 1

    def stop(self) -> dict[str, Any]:
        """Stop filming and the server; returns ``edge serve``'s summary."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10)
        if self._encoder is not None:
            if self._encoder.stdin is not None:
                self._encoder.stdin.close()
            try:
                self._encoder.wait(20)
            except subprocess.TimeoutExpired:
                self._encoder.kill()
                self._encoder.wait()
        if self._server is not None:
            time.sleep(1.0)  # the last frames through the server
            self._server.send_signal(signal.SIGINT)
            try:
                self._server.wait(30)
            except subprocess.TimeoutExpired:
                self._server.kill()
                self._server.wait()
        if self._sub is not None:
            self._sub.loop_stop()
            self._sub.disconnect()
        path = self.field.workdir / "edge_summary.json"
        self.summary = json.loads(path.read_text()) if path.exists() else {}
        if self._error is not None:
            raise AssertionError(f"the synthetic camera failed: {self._error!r}")
        return self.summary

    def server_output(self) -> str:
        return self.server_log.read_text(errors="replace") if self.server_log.exists() else ""

    def measurements(self) -> list[Measurement]:
        out = []
        if not self.record.exists():
            return out
        for line in self.record.read_text().splitlines():
            r = json.loads(line)
            if r.get("kind") == "measurement":
                out.append(
                    Measurement(int(r["id"]), int(r["frame"]), float(r["stamp"]),
                                (r["px"][0], r["px"][1]), float(r["size"][0]) / 2,
                                float(r["sigma_px"]))
                )  # fmt: skip
        return out

    def truth_centres(self) -> dict[int, np.ndarray]:
        """Per drone id, per rendered frame, the image centre of the truth that frame shows,
        in the swarm camera's pixels as the server publishes its measurements (the stream's
        frames are smaller); NaN where the drone was behind the camera."""
        out = {i: np.full((len(self.rendered), 2), np.nan) for i in self.drone_ids}
        for k, (_, pos) in enumerate(self.rendered):
            for j, i in enumerate(self.drone_ids):
                if pos[j][1] > 0:
                    out[i][k] = CAMERA.project(pos[j], DRONE_RADIUS_M)[0]
        return out

    def frame_offset(
        self, measured: list[Measurement], centres: dict[int, np.ndarray], search: int = 600
    ) -> int:
        """The offset from the server's frame numbers to the rendered frames' (0 when it read
        the stream from its first frame): the one under which the measurements lie nearest,
        in the median, to the truth of the frames they name."""
        sample = measured[:: max(1, len(measured) // 300)]
        n = len(self.rendered)
        frames = np.array([m.frame for m in sample])
        seen = np.array([m.centre_px for m in sample], dtype=float).reshape(-1, 2)
        truth = np.stack([centres[m.drone_id] for m in sample]) if sample else np.empty((0, n, 2))
        best, best_err = 0, math.inf
        for d in range(-search, search + 1):
            k = frames + d
            ok = (k >= 0) & (k < n)
            err = np.full(len(sample), np.inf)
            err[ok] = np.hypot(*(truth[ok, k[ok]] - seen[ok]).T)
            median = float(np.nanmedian(err)) if len(err) else math.inf
            if median < best_err:
                best, best_err = d, median
        return best

    def latency_s(self, m: Measurement, offset: int) -> float | None:
        """From rendering the frame to its arrival at the server."""
        k = m.frame + offset
        return m.stamp - self.rendered[k][0] if 0 <= k < len(self.rendered) else None
