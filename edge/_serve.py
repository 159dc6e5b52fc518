"""``edge serve``: the live edge server's I/O around :class:`edge._live.LiveCore`.

Two threads, so that both cores work: a **grabber** reads and decodes the source (OpenCV's
FFmpeg or V4L2 backend, which releases the GIL while it decodes) and stamps each frame with
the wall clock as it arrives; the **server** thread runs the receiver on the newest frames.
Between them a buffer of ``buffer`` frames: when the server falls behind, the grabber drops
the oldest waiting frame and counts it (:attr:`FrameGrabber.dropped`); frames are never queued
without bound, and the receiver sees the gap in the frame numbers (the NRZ decoder keeps its
timing through it). A file is read at its own frame rate (real time), a camera or a stream as
fast as it delivers. A stream of raw I420 frames is taken as it comes (:func:`raw_i420`,
``--frames auto``) and converted to BGR only where the receiver reads it (:mod:`edge._yuv`).

MQTT through paho-mqtt (its own network thread; ``publish`` never waits for the network): the
measurements, link reports and messages go out; the swarm's states come in
(``<prefix>/drones/+/state`` and ``status``), refused and counted by the swarm's own
:class:`flight.bus.PeerTable` rules, and their positions help identify the tracks.
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import cv2
import numpy as np
import numpy.typing as npt

from edge._live import LiveCore, Outgoing, StepResult, pooled_ber
from edge._wire import encode_message
from edge._yuv import Frame, I420Frame

BgrFrame = npt.NDArray[np.uint8]

STREAM_SCHEMES = ("udp", "rtp", "rtsp", "rtmp", "srt", "tcp", "http", "https")


class SourceError(RuntimeError):
    """A source that cannot be opened, with the reason and what is allowed."""


def open_capture(
    source: str, open_timeout_s: float = 10.0, read_timeout_s: float = 5.0
) -> cv2.VideoCapture:
    """Open ``source``: a video file, a camera device (``/dev/videoN`` or its number N), or a
    network stream (``udp://``, ``rtsp://``... through OpenCV's FFmpeg backend).

    Raises:
        SourceError: it does not exist, or OpenCV cannot open it (the message says which).
    """
    ms = int(open_timeout_s * 1000)
    # Once OpenCV's interrupt callback has fired, every later read of that capture fails, so
    # the read timeout must outlast a slow first 4K frame (2 s did not, under load).
    read_ms = int(read_timeout_s * 1000)
    params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, read_ms]
    if source.isdigit() or source.startswith("/dev/video"):
        dev: int | str = int(source) if source.isdigit() else source
        cap = cv2.VideoCapture(dev, cv2.CAP_V4L2)
        if not cap.isOpened():
            raise SourceError(f"camera device {source!r} cannot be opened (V4L2): is it there?")
        return cap
    if "://" in source:
        scheme = source.split("://", 1)[0].lower()
        if scheme not in STREAM_SCHEMES:
            raise SourceError(
                f"stream {source!r}: scheme {scheme!r} is not one of {', '.join(STREAM_SCHEMES)}"
            )
        # Low latency: no input buffering in FFmpeg; a UDP socket that overruns loses packets
        # rather than ending the stream. A caller's own options win.
        os.environ.setdefault(
            "OPENCV_FFMPEG_CAPTURE_OPTIONS",
            "fflags;nobuffer|flags;low_delay|overrun_nonfatal;1|fifo_size;50000000|buffer_size;16777216",
        )
        cap = cv2.VideoCapture(source, cv2.CAP_FFMPEG, params)
        if not cap.isOpened():
            raise SourceError(
                f"stream {source!r} cannot be opened by OpenCV's FFmpeg backend within "
                f"{open_timeout_s:g} s: nothing sent there, or a format FFmpeg cannot read"
            )
        return cap
    path = Path(source)
    if not path.is_file():
        raise SourceError(
            f"source {source!r} is not a file, a camera (/dev/videoN or N) or a stream "
            f"({'://, '.join(STREAM_SCHEMES)}://)"
        )
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        raise SourceError(f"video {source!r}: not a container or codec OpenCV can read")
    return cap


_I420 = int.from_bytes(b"I420", "little")
_I420_TAGS = (0, _I420, int.from_bytes(b"IYUV", "little"))


def raw_i420(capture: cv2.VideoCapture) -> tuple[int, int] | None:
    """Switch ``capture`` to its stream's packets if its frames are raw I420 (rawvideo
    yuv420p: a raw camera's or capture card's stream), and return their (width, height);
    None, the capture unchanged, for anything else (an encoded stream, another layout, an
    odd size). Its reads then give the frames' bytes as sent, without FFmpeg's conversion to
    BGR (see :mod:`edge._yuv`)."""
    prop = getattr(cv2, "CAP_PROP_CODEC_PIXEL_FORMAT", None)  # OpenCV 4.5 and later
    if prop is None:
        return None
    try:
        pixel_format = int(capture.get(prop))
        codec = int(capture.get(cv2.CAP_PROP_FOURCC))
        w = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    except (cv2.error, TypeError, ValueError, OverflowError):
        return None
    if pixel_format != _I420 or codec not in _I420_TAGS or w < 2 or h < 2 or w % 2 or h % 2:
        return None
    if not capture.set(cv2.CAP_PROP_FORMAT, -1):  # -1: the demuxed packets themselves
        return None
    return w, h


@dataclass(frozen=True)
class Grabbed:
    index: int  # frame number in the source, gaps where frames were dropped
    stamp: float  # wall clock when it arrived (s since the epoch)
    image: Frame | None  # None: failed to decode


class FrameGrabber:
    """Reads a capture on its own thread into a bounded buffer; see the module docstring.

    Args:
        capture: an opened ``cv2.VideoCapture`` (or anything with ``read()`` and ``release()``).
        pace_fps: deliver at most this many frames per second (a file in real time); None:
            as fast as the source gives them.
        buffer: frames waiting at most; the oldest is dropped (and counted) beyond.
        max_failures, stall_s: the source ends after ``max_failures`` failed reads in a row
            with no frame for ``stall_s`` seconds (a live stream whose sender paused, or that
            a loaded machine starved for a moment, recovers; 0: at the first failure run,
            as for a file's end).
        i420_size: (width, height) if the capture gives raw I420 packets (:func:`raw_i420`):
            each becomes an :class:`edge._yuv.I420Frame`; a packet of another size is a
            failed read.
        fps: the source's frame rate; with it, a frame's number comes from its timestamp in
            the stream (``CAP_PROP_POS_MSEC``), so a frame lost before it reached us (a UDP
            packet overrun, a decoding error) leaves a gap the receiver sees, as a dropped one
            does. Without it (or without timestamps) frames are numbered as they arrive.
    """

    def __init__(
        self,
        capture: Any,
        pace_fps: float | None = None,
        buffer: int = 2,
        max_failures: int = 30,
        clock: Callable[[], float] = time.time,
        stall_s: float = 0.0,
        fps: float | None = None,
        i420_size: tuple[int, int] | None = None,
    ) -> None:
        if buffer < 1:
            raise ValueError(f"buffer must be >= 1 frame, got {buffer!r}")
        self.capture = capture
        self.pace_fps = pace_fps if pace_fps and pace_fps > 0 else None
        self.buffer = buffer
        self.max_failures = max_failures
        self.stall_s = stall_s
        self.clock = clock
        self.fps = fps if fps and fps > 0 else None
        self.i420_size = i420_size
        self.lost = 0  # frames missing by the stream's timestamps
        self.grabbed = 0
        self.dropped = 0
        self.failed = 0
        self.ended = False
        self._queue: deque[Grabbed] = deque()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="edge-grabber", daemon=True)
        self._started = False

    def start(self) -> FrameGrabber:
        self._started = True
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 6.0) -> None:
        """Stop reading; the grabber's thread releases the capture when its read returns
        (releasing it under a read in progress crashes OpenCV's FFmpeg backend), so wait
        for it up to ``timeout_s`` (longer than the capture's read timeout)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout_s)
        elif not self._started:
            self.capture.release()

    def _run(self) -> None:
        failures = 0
        index = 0
        t0 = last_frame = time.monotonic()
        try:
            while not self._stop.is_set():
                if self.pace_fps is not None:
                    wait = t0 + index / self.pace_fps - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                ok, img = self.capture.read()
                stamp = self.clock()
                frame = self._frame(img) if ok and img is not None else None
                if frame is None:
                    failures += 1
                    self.failed += 1
                    stalled = time.monotonic() - last_frame >= self.stall_s
                    if failures >= self.max_failures and stalled:
                        break
                    if self.stall_s > 0:
                        time.sleep(0.01)
                    continue
                failures = 0
                last_frame = time.monotonic()
                number = self._number(index)
                self.lost += max(number - index, 0)
                self._put(Grabbed(number, stamp, frame))
                index = number + 1
        finally:
            self.capture.release()
            with self._cond:
                self.ended = True
                self._cond.notify_all()

    def _frame(self, img: Any) -> Frame | None:
        data = np.asarray(img, dtype=np.uint8)
        if self.i420_size is None:
            return data
        try:
            return I420Frame(data, *self.i420_size)
        except ValueError:  # a packet of another size
            return None

    def _number(self, next_index: int) -> int:
        """The frame's number by its stream timestamp, never going back."""
        if self.fps is None:
            return next_index
        try:
            pos_ms = float(self.capture.get(cv2.CAP_PROP_POS_MSEC))
        except (AttributeError, TypeError, cv2.error):
            return next_index
        if not (math.isfinite(pos_ms) and pos_ms > 0):
            return next_index
        return max(next_index, round(pos_ms * self.fps / 1000.0))

    def _put(self, g: Grabbed) -> None:
        with self._cond:
            self.grabbed += 1
            while len(self._queue) >= self.buffer:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(g)
            self._cond.notify_all()

    def get(self, timeout_s: float = 1.0) -> Grabbed | None:
        """The oldest waiting frame; None when the source ended (or after ``timeout_s``
        with nothing: check :attr:`ended`)."""
        with self._cond:
            if not self._queue and not self.ended:
                self._cond.wait(timeout_s)
            return self._queue.popleft() if self._queue else None


class MqttLink:
    """paho-mqtt client: publishes, and keeps the swarm's shared states (PeerTable rules)."""

    def __init__(self, url: str, prefix: str, client_id: str = "edge-serve") -> None:
        import paho.mqtt.client as mqtt
        from paho.mqtt.enums import CallbackAPIVersion

        from flight._wire import new_session_id, subscriptions
        from flight.bus import BrokerConfig
        from flight.bus._peers import BusStats, PeerTable

        self.config = BrokerConfig.from_url(url, topic_prefix=prefix)
        self.prefix = self.config.prefix
        self.stats = BusStats()
        self._lock = threading.Lock()
        # Drone ids are 1-255: id 0 is nobody, so every state is a peer's.
        self._peers = PeerTable(0, new_session_id(), self.prefix, self.stats)
        self.published = 0
        self.publish_failed = 0
        self.connected = threading.Event()
        self._subs = subscriptions(self.prefix)
        client = mqtt.Client(
            CallbackAPIVersion.VERSION2, client_id=f"{client_id}-{new_session_id()[:8]}"
        )
        if self.config.username:
            client.username_pw_set(self.config.username, self.config.password)
        if self.config.tls:
            client.tls_set(ca_certs=str(self.config.tls_ca) if self.config.tls_ca else None)
        client.on_connect = self._on_connect
        client.on_disconnect = self._on_disconnect
        client.on_message = self._on_message
        client.reconnect_delay_set(1, 2)
        self._client = client

    def start(self, timeout_s: float = 5.0) -> None:
        """Connect (in the background, retrying); raise ConnectionError after ``timeout_s``."""
        self._client.connect_async(self.config.host, self.config.port, keepalive=10)
        self._client.loop_start()
        if not self.connected.wait(timeout_s):
            self.stop()
            raise ConnectionError(f"no MQTT broker answered at {self.config.url} in {timeout_s} s")

    def stop(self) -> None:
        self._client.disconnect()
        self._client.loop_stop()

    def _on_connect(self, client: Any, _u: Any, _f: Any, reason: Any, _p: Any) -> None:
        if not reason.is_failure:
            for sub in self._subs:
                client.subscribe(sub, qos=1)
            self.connected.set()

    def _on_disconnect(self, _c: Any, _u: Any, _f: Any, _r: Any, _p: Any) -> None:
        self.connected.clear()

    def _on_message(self, _c: Any, _u: Any, msg: Any) -> None:
        with self._lock:
            self._peers.handle(
                msg.topic, bytes(msg.payload), retained=bool(msg.retain), now=time.monotonic()
            )

    def shared_positions(self, max_age_s: float = 1.0) -> dict[int, tuple[float, float, float]]:
        """Each online drone's shared position if fresher than ``max_age_s``."""
        with self._lock:
            peers = self._peers.peers(time.monotonic())
        return {
            p.state.drone_id: p.state.position
            for p in peers
            if p.state.online and p.age_s <= max_age_s
        }

    def publish(self, out: Outgoing) -> None:
        info = self._client.publish(out.topic, out.payload, qos=out.qos, retain=out.retain)
        if info.rc == 0:
            self.published += 1
        else:
            self.publish_failed += 1


@dataclass
class ServeStats:
    frames: int = 0
    started: float = field(default_factory=time.monotonic)
    latencies_ms: list[float] = field(default_factory=list)  # capture to publish, per frame
    measurements: int = 0
    messages: int = 0
    first_at: float = math.nan  # monotonic time the first frame was done
    last_at: float = math.nan

    @property
    def fps(self) -> float:
        """Frames processed per second between the first and the last."""
        span = self.last_at - self.first_at
        return (self.frames - 1) / span if self.frames > 1 and span > 0 else 0.0

    def latency_percentile(self, q: float) -> float:
        return float(np.percentile(self.latencies_ms, q)) if self.latencies_ms else math.nan


def status_line(core: LiveCore, grabber: FrameGrabber, stats: ServeStats, fps: float) -> str:
    """fps, drones tracked and identified, messages, BER, frames dropped, and with the
    background search how many frames its latest result came after its frame and how many
    frames found it still busy when the next search fell due (the machine behind)."""
    rx = core.receiver
    tracked = len(rx.reports()) - sum(1 for r in rx.reports() if r.lost is not None)
    reports = rx.reports()
    ber = pooled_ber(reports)
    ber_text = "BER -" if ber is None else f"BER {ber:.1e}"
    return (
        f"{fps:5.1f} fps  tracked {tracked}  identified {len(core.identifier.identified())}  "
        f"messages {rx.stats.messages}  {ber_text}  measurements {stats.measurements}  "
        f"dropped {grabber.dropped + grabber.lost}/{grabber.grabbed + grabber.lost}  "
        f"p99 {stats.latency_percentile(99):.0f} ms"
        + (
            f"  search lag {rx.stats.full_detect_lag_frames} overdue {rx.stats.full_detect_overdue}"
            if rx.background_search
            else ""
        )
    )


def serve(  # noqa: PLR0913 - keyword-only options of `edge serve`, each with a default
    core: LiveCore,
    grabber: FrameGrabber,
    link: MqttLink | None,
    *,
    messages_file: TextIO | None = None,
    record_file: TextIO | None = None,
    max_frames: int | None = None,
    duration_s: float | None = None,
    status: TextIO | None = sys.stderr,
    status_every_s: float = 1.0,
    on_step: Callable[[StepResult], None] | None = None,
) -> ServeStats:
    """Run until the source ends, ``max_frames``, ``duration_s`` or Ctrl-C (SIGINT); returns
    the statistics."""
    try:
        return _serve(
            core,
            grabber,
            link,
            messages_file,
            record_file,
            max_frames,
            duration_s,
            status,
            status_every_s,
            on_step,
            stats := ServeStats(),
        )
    except KeyboardInterrupt:
        return stats


def _serve(  # noqa: C901,PLR0913 - the serve loop: stop conditions and outputs side by side in one place; serve()'s options passed through unchanged
    core: LiveCore,
    grabber: FrameGrabber,
    link: MqttLink | None,
    messages_file: TextIO | None,
    record_file: TextIO | None,
    max_frames: int | None,
    duration_s: float | None,
    status: TextIO | None,
    status_every_s: float,
    on_step: Callable[[StepResult], None] | None,
    stats: ServeStats,
) -> ServeStats:
    next_status = time.monotonic() + status_every_s
    window: deque[float] = deque(maxlen=120)
    tty = status is not None and status.isatty()
    end = None if duration_s is None else time.monotonic() + duration_s
    while True:
        if max_frames is not None and stats.frames >= max_frames:
            break
        if end is not None and time.monotonic() >= end:
            break
        g = grabber.get(timeout_s=0.5)
        if g is None:
            if grabber.ended:
                break
            continue
        shared = link.shared_positions() if link is not None else None
        step = core.step(g.image, g.index, g.stamp, shared)
        if link is not None:
            for o in step.outgoing:
                link.publish(o)
        stats.latencies_ms.append((time.time() - g.stamp) * 1000)
        stats.frames += 1
        stats.last_at = time.monotonic()
        if stats.frames == 1:
            stats.first_at = stats.last_at
        stats.measurements += len(step.measured)
        stats.messages += len(step.messages)
        window.append(time.monotonic())
        if messages_file is not None:
            for m in step.messages:
                messages_file.write(encode_message(m).decode() + "\n")
            messages_file.flush()
        if record_file is not None:
            for meas in step.measured:
                record_file.write(
                    json.dumps(
                        {
                            "kind": "measurement",
                            "id": meas.drone_id,
                            "track": meas.track_id,
                            "frame": meas.frame,
                            "stamp": meas.stamp,
                            "px": list(meas.centre_px),
                            "size": list(meas.size_px),
                            "sigma_px": meas.sigma_px,
                        },
                        separators=(",", ":"),
                    )
                    + "\n"
                )
            for r in step.links:
                record_file.write(
                    json.dumps({"kind": "link", **r.__dict__}, separators=(",", ":")) + "\n"
                )
        if on_step is not None:
            on_step(step)
        now = time.monotonic()
        if status is not None and now >= next_status:
            next_status = now + status_every_s
            fps = (len(window) - 1) / (window[-1] - window[0]) if len(window) > 1 else 0.0
            line = status_line(core, grabber, stats, fps)
            status.write(("\r" + line + "   ") if tty else line + "\n")
            status.flush()
    if status is not None and tty:
        status.write("\n")
    return stats
