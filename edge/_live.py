"""The live edge server's logic, one frame at a time (pure: frames and shared states in,
MQTT messages out; ``edge serve`` (edge/_serve.py) does the I/O around it).

Per frame: the :class:`edge.Receiver` detects, tracks and decodes; every decoded message goes
to the :class:`edge._identify.Identifier` (a telemetry payload names its drone) and out on the
messages topic; every live track is shown to the identifier with, per drone, where the
swarm's shared state projects in the image; then, for every identified track *measured* in
this frame (detected, not predicted), one camera measurement on
``<prefix>/drones/<id>/measurement``. Once a second per identified drone, its link report
(goodput and estimated BER over the last ``link_window_s``).

The measurement's uncertainty ``sigma_px`` is :func:`centre_sigma_px` of the body's radius.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from edge._identify import Identifier, TrackSeen
from edge._pipeline import FrameResult, Receiver, TrackReport
from edge._wire import (
    DecodedMessage,
    LinkReport,
    check_camera_id,
    encode_link,
    encode_measurement,
    encode_message,
    link_topic,
    measurement_topic,
    messages_topic,
)
from flight._wire import check_prefix
from flight.camera import Camera

FRAME_OVERHEAD_BITS = 80
"""Header and checks of one led_tx frame besides its payload (docs/led_modulation.md)."""


def centre_sigma_px(radius_px: float) -> float:
    """1-sigma error of a measured body centre per image axis (pixels): 0.3 px plus 5 % of
    the radius (moments of a thresholded blob: quantisation, blur and noise at its edge)."""
    return 0.3 + 0.05 * max(radius_px, 0.0)


@dataclass(frozen=True)
class Outgoing:
    """One MQTT publication."""

    topic: str
    payload: bytes
    qos: int = 0
    retain: bool = False


@dataclass(frozen=True)
class Measured:
    """One published measurement (for the record and the summary)."""

    drone_id: int
    track_id: int
    frame: int
    stamp: float
    centre_px: tuple[float, float]
    size_px: tuple[float, float]
    sigma_px: float


@dataclass
class StepResult:
    result: FrameResult
    outgoing: list[Outgoing] = field(default_factory=list)
    messages: list[DecodedMessage] = field(default_factory=list)
    measured: list[Measured] = field(default_factory=list)
    links: list[LinkReport] = field(default_factory=list)


@dataclass
class _LinkWindow:
    samples: deque[tuple[float, int, int, int]] = field(default_factory=deque)
    # (stamp, good bits, good messages, crc failures), cumulative of the track


class LiveCore:
    """See the module docstring.

    Args:
        receiver: the receiver (its frame size fixed or fixed by the first frame).
        camera: the camera model at the frames' size (projects the shared states).
        camera_id: the camera's name on the wire.
        prefix: the swarm's topic prefix (``vlc/default``).
        identifier: who is who (default :class:`Identifier`).
        drone_radius_m: ``d_r``, for the shared states' image radius.
        link_every_s, link_window_s: link reports per drone, and the window they cover.
        wire_camera: the swarm's camera model (its own image size), in whose pixels the
            measurements are published and recorded: the runners fuse them with that model,
            whatever size the stream's frames have (default ``camera``: the same size).
    """

    def __init__(  # noqa: PLR0913 - the server core's settings, each with its default
        self,
        receiver: Receiver,
        camera: Camera,
        camera_id: str = "cam0",
        prefix: str = "vlc/default",
        identifier: Identifier | None = None,
        drone_radius_m: float = 0.12,
        link_every_s: float = 1.0,
        link_window_s: float = 10.0,
        wire_camera: Camera | None = None,
    ) -> None:
        if not (link_every_s > 0 and link_window_s >= link_every_s):
            raise ValueError(
                f"need link_every_s > 0 and link_window_s >= link_every_s, got "
                f"{link_every_s!r}, {link_window_s!r}"
            )
        self.receiver = receiver
        self.camera = camera
        self.wire_camera = camera if wire_camera is None else wire_camera
        frame, wire = camera.intrinsics, self.wire_camera.intrinsics
        # Frame pixels to the wire camera's: through normalised image coordinates, so the
        # measurement keeps its bearing (the two differ in size only, not in field of view).
        self._to_wire = (
            wire.fx_px / frame.fx_px, frame.cx, wire.cx, wire.fy / frame.fy, frame.cy, wire.cy
        )
        self.camera_id = check_camera_id(camera_id)
        self.prefix = check_prefix(prefix)
        self.identifier = identifier if identifier is not None else Identifier()
        self.drone_radius_m = drone_radius_m
        self.link_every_s = link_every_s
        self.link_window_s = link_window_s
        self._links: dict[int, _LinkWindow] = {}
        self._next_link: float | None = None
        self.measurements = 0
        self.messages = 0

    def shared_pixels(
        self, positions: Mapping[int, tuple[float, float, float]]
    ) -> dict[int, tuple[float, float]]:
        """Where each drone's shared position (camera frame, m) projects (pixels); drones
        behind the camera are left out."""
        ids = [i for i, p in positions.items() if p[1] > 0 and all(map(math.isfinite, p))]
        if not ids:
            return {}
        pts: npt.NDArray[np.float64] = np.array([positions[i] for i in ids], dtype=np.float64)
        centres, _ = self.camera.project(pts, self.drone_radius_m)
        return {i: (float(c[0]), float(c[1])) for i, c in zip(ids, centres, strict=True)}

    def step(
        self,
        frame: object,
        index: int,
        stamp: float,
        shared: Mapping[int, tuple[float, float, float]] | None = None,
    ) -> StepResult:
        """Process one frame captured at ``stamp`` (s since the epoch), with the swarm's
        latest shared positions by drone id."""
        res = self.receiver.process(frame, index)
        out = StepResult(res)
        ident = self.identifier
        for track_id, payload in res.messages:
            ident.message(track_id, payload)
        seen = [TrackSeen(t.track_id, t.centre_px, t.radius_px) for t in res.tracks]
        if res.refused is None:
            ident.update(seen, self.shared_pixels(shared) if shared else None)
        for track_id, payload in res.messages:
            m = DecodedMessage(
                self.camera_id, ident.drone_of(track_id), track_id, index, stamp, payload
            )
            out.messages.append(m)
            out.outgoing.append(
                Outgoing(messages_topic(self.prefix, self.camera_id), encode_message(m), qos=1)
            )
        self.messages += len(res.messages)
        for tr in res.tracks:
            drone_id = ident.drone_of(tr.track_id)
            if drone_id is None or not tr.detected:
                continue
            kx, cx, wx, ky, cy, wy = self._to_wire
            centre = (wx + (tr.centre_px[0] - cx) * kx, wy + (tr.centre_px[1] - cy) * ky)
            radius = tr.radius_px * kx
            size = (2 * radius, 2 * radius)
            sigma = centre_sigma_px(tr.radius_px) * kx
            meas = Measured(drone_id, tr.track_id, index, stamp, centre, size, sigma)
            out.measured.append(meas)
            out.outgoing.append(
                Outgoing(
                    measurement_topic(self.prefix, drone_id),
                    encode_measurement(drone_id, self.camera_id, index, stamp, centre, size, sigma),
                )
            )
        self.measurements += len(out.measured)
        if self._next_link is None:
            self._next_link = stamp
        if stamp >= self._next_link:
            self._next_link = stamp + self.link_every_s
            out.links = self._link_reports(stamp)
            for r in out.links:
                out.outgoing.append(
                    Outgoing(
                        link_topic(self.prefix, self.camera_id, r.drone_id),
                        encode_link(r),
                        retain=True,
                    )
                )
        return out

    def _link_reports(self, stamp: float) -> list[LinkReport]:
        ids = self.identifier.identified()
        reports: dict[int, TrackReport] = {r.track_id: r for r in self.receiver.reports()}
        for track_id in [t for t in self._links if t not in reports]:
            del self._links[track_id]
        out = []
        for track_id, report in reports.items():
            window = self._links.setdefault(track_id, _LinkWindow())
            good = report.good_bits
            window.samples.append((stamp, good, len(report.messages), report.demod.crc_failures))
            while window.samples and window.samples[0][0] < stamp - self.link_window_s - 1e-9:
                window.samples.popleft()
            drone_id = ids.get(track_id)
            if drone_id is None:
                continue
            t0, bits0, msgs0, fail0 = window.samples[0]
            span = stamp - t0
            messages = len(report.messages) - msgs0
            failures = report.demod.crc_failures - fail0
            out.append(
                LinkReport(
                    camera=self.camera_id,
                    drone_id=drone_id,
                    stamp=stamp,
                    track_id=track_id,
                    goodput_bps=(good - bits0) / span if span > 0 else 0.0,
                    ber=estimated_ber(messages, failures, report),
                    messages=messages,
                    crc_failures=failures,
                    window_s=self.link_window_s,
                )
            )
        return out


def estimated_ber(messages: int, failures: int, report: TrackReport) -> float | None:
    """The bit error rate that makes ``failures`` of ``messages + failures`` frames fail their
    CRC, for frames of this track's mean payload plus :data:`FRAME_OVERHEAD_BITS`: the
    receiver cannot see the bits sent, only which frames arrived whole. None with no frame."""
    frames = messages + failures
    if frames == 0:
        return None
    payload_bits = report.good_bits / len(report.messages) if report.messages else 8 * 48
    bits = payload_bits + FRAME_OVERHEAD_BITS
    frame_error = failures / frames
    if frame_error >= 1.0:
        return 0.5
    return float(1.0 - (1.0 - frame_error) ** (1.0 / bits))


def pooled_ber(reports: list[TrackReport]) -> float | None:
    """:func:`estimated_ber` over every track's frames so far."""
    messages = sum(len(r.messages) for r in reports)
    failures = sum(r.demod.crc_failures for r in reports)
    bits = sum(r.good_bits for r in reports)
    pooled = TrackReport(0, 0, 0)
    if messages:
        pooled.messages = [(0, bytes(round(bits / 8 / messages)))]
    return estimated_ber(messages, failures, pooled)
