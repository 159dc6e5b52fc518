"""Measurements the paper did not make: BER and goodput against distance, and of a flown run.

Everything runs the synthetic camera and the receiver frame by frame; received payloads are
attributed to the drone that sent them by content (each payload starts with the drone id and
is otherwise random, so a match is exact), so a track switching drones cannot inflate a count.

* **goodput**: payload bits of messages received with a good CRC, per second of video.
* **BER**: channel bit errors of the sampled cells against the cells shown, on frames whose
  exposure saw a single symbol, before framing (the CRC hides what it drops).
* **detection rate**: (drone, frame) pairs in view with a confirmed track on the drone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from edge._pipeline import Receiver
from edge._render import Renderer, RenderSettings
from edge._transmit import PanelTransmitter
from flight.camera import Camera
from led_tx import CellLayout, Keying, Modulator, PanelLayout, bit_rates, choose_cell_layout
from led_tx.modulation import cell_shape

PAPER_RECOGNITION = {10: 93.2, 20: 91.8, 30: 98.3, 40: 95.6, 50: 99.6, 60: 97.8, 70: 99.3, 80: 97.2}
"""The paper's Table "Recognition rate" (percent, YOLOv3 on 100 test images per distance)."""


@dataclass
class DroneTally:
    drone_id: int
    frames_in_view: int = 0
    frames_detected: int = 0
    bits_compared: int = 0
    bit_errors: int = 0
    good_bits: int = 0
    messages_received: int = 0
    messages_sent: int = 0
    sent_bits: int = 0
    overlap_frames: int = 0  # frames in view whose body overlapped another drone's image
    seconds: float = 0.0  # of video filmed
    run: int = 0  # which run (seed) of a pooled measurement
    bins: dict[int, list[float]] = field(default_factory=dict)
    """Per 10 m distance bin: [frames in view, frames detected, bits compared, bit errors,
    good bits]."""

    def bin(self, distance_m: float) -> list[float]:
        return self.bins.setdefault(int(distance_m // 10) * 10, [0, 0, 0, 0, 0])

    @property
    def detection_rate(self) -> float:
        return self.frames_detected / self.frames_in_view if self.frames_in_view else 0.0

    @property
    def ber(self) -> float:
        return self.bit_errors / self.bits_compared if self.bits_compared else math.nan


def _cell_bits(
    grid: npt.NDArray[np.uint8], cl: CellLayout, layout: PanelLayout, keying: Keying
) -> npt.NDArray[np.bool_]:
    r, c = cell_shape(cl, layout)
    bh, bw = layout.rows // r, layout.cols // c
    centres = grid[bh // 2 :: bh, bw // 2 :: bw]
    on = centres > 16
    if keying is Keying.OOK:
        return np.asarray(on.any(axis=-1))
    return np.asarray(on)


def run_scene(
    camera: Camera,
    positions: npt.NDArray[np.float64],  # (T, N, 3) per frame
    transmitters: list[PanelTransmitter],
    keying: Keying,
    settings: RenderSettings | None = None,
    receiver: Receiver | None = None,
) -> list[DroneTally]:
    """Render ``positions`` frame by frame, receive, and tally each drone."""
    settings = settings if settings is not None else RenderSettings()
    renderer = Renderer(camera, settings=settings)
    rx = receiver if receiver is not None else Receiver(keying=keying)
    layout = renderer.layout
    tallies = [DroneTally(tx.drone_id) for tx in transmitters]
    # payload -> each drone's distance when it was first received
    by_payload: dict[bytes, dict[int, float]] = {}
    frames = positions.shape[0]
    fps = settings.fps
    for k in range(frames):
        vel = (positions[min(k + 1, frames - 1)] - positions[max(k - 1, 0)]) * fps / 2
        frame = renderer.render(k, positions[k], transmitters, velocities_mps=vel)
        result = rx.process(frame.image, k)
        t0 = frame.time_s
        for i, truth in enumerate(frame.drones):
            tally = next(t for t in tallies if t.drone_id == truth.drone_id)
            if not truth.in_view:
                continue
            tally.frames_in_view += 1
            b = tally.bin(truth.distance_m)
            b[0] += 1
            if any(
                o.drone_id != truth.drone_id
                and math.dist(o.centre_px, truth.centre_px)
                < o.body_radius_px + truth.body_radius_px
                for o in frame.drones
            ):
                tally.overlap_frames += 1
            near = [
                tr
                for tr in result.tracks
                if math.dist(tr.centre_px, truth.centre_px) <= max(truth.body_radius_px, 1.5)
            ]
            if not near:
                continue
            tally.frames_detected += 1
            b[1] += 1
            tx = transmitters[i]
            if tx.symbol_index(t0) != tx.symbol_index(t0 + settings.exposure_s) or not tx.sent:
                continue  # exposure saw two symbols: no single truth to compare with
            cl = tx.sent[-1].cell_layout if tx.symbol_index(t0) >= 0 else CellLayout.WHOLE
            sent_msg = next(
                (m for m in tx.sent if m.first_symbol <= tx.symbol_index(t0) < m.end_symbol), None
            )
            if sent_msg is not None:
                cl = sent_msg.cell_layout
            want = _cell_bits(truth.leds, cl, layout, keying)
            got = _cell_bits(result.grids[near[0].track_id], cl, layout, keying)
            errors = int((want != got).sum())
            tally.bits_compared += want.size
            tally.bit_errors += errors
            b[2] += want.size
            b[3] += errors
        distances = {t.drone_id: t.distance_m for t in frame.drones}
        for _, payload in result.messages:
            by_payload.setdefault(payload, distances)
    end = frames / fps
    for tally, tx in zip(tallies, transmitters, strict=True):
        tally.seconds = end
        sent = tx.sent_by(end)
        tally.messages_sent = len(sent)
        tally.sent_bits = 8 * sum(len(m.payload) for m in sent)
        delivered = [m for m in sent if m.payload in by_payload]
        tally.messages_received = len(delivered)
        tally.good_bits = 8 * sum(len(m.payload) for m in delivered)
        for m in delivered:
            tally.bin(by_payload[m.payload].get(tx.drone_id, 0.0))[4] += 8 * len(m.payload)
    return tallies


def distance_table(
    distances: tuple[float, ...] = (10, 20, 30, 40, 50, 60, 70, 80),
    keying: Keying = Keying.COLOUR,
    seconds: float = 10.0,
    message_bytes: int = 16,
    camera: Camera | None = None,
    seed: int = 0,
) -> list[dict[str, object]]:
    """One hovering drone per distance (side by side, in the sky): layout, goodput, BER."""
    camera = camera if camera is not None else Camera.poc()
    layout = PanelLayout()
    n = len(distances)
    us = np.linspace(-0.35, 0.35, n) if n > 1 else np.zeros(1)
    pos = np.array([[u * d, d, 0.15 * d] for u, d in zip(us, distances, strict=True)])
    frames = int(round(seconds * 60))
    positions = np.repeat(pos[None], frames, axis=0)
    txs = []
    for i, d in enumerate(distances):
        cl = choose_cell_layout(d, camera.intrinsics.fx_px, layout)
        txs.append(
            PanelTransmitter(
                i + 1, Modulator(layout, cl, keying), message_bytes=message_bytes, seed=seed + i
            )
        )
    tallies = run_scene(camera, positions, txs, keying, RenderSettings(seed=seed, street_lights=4))
    rates = {(r.cell_layout, r.keying): r for r in bit_rates(layout, message_bytes=message_bytes)}
    rows: list[dict[str, object]] = []
    for d, tx, t in zip(distances, txs, tallies, strict=True):
        rate = rates[(tx.modulator.cell_layout, keying)]
        goodput = t.good_bits / seconds
        rows.append(
            {
                "distance_m": float(d),
                "cell_layout": tx.modulator.cell_layout.value,
                "keying": keying.value,
                "raw_ceiling_bps": rate.raw_bps,
                "net_bps": rate.net_bps,
                "goodput_bps": goodput,
                "goodput_over_raw": goodput / rate.raw_bps,
                "goodput_over_net": goodput / rate.net_bps,
                "ber": t.ber,
                "bits_compared": t.bits_compared,
                "messages_sent": t.messages_sent,
                "messages_received": t.messages_received,
                "detection_rate": t.detection_rate,
                "paper_recognition_pct": PAPER_RECOGNITION.get(int(d)),
            }
        )
    return rows


def detection_table(
    distances: tuple[float, ...] = (10, 20, 30, 40, 50, 60, 70, 80),
    frames: int = 30,
    drones: int = 4,
    heights_m: tuple[float, float] = (3.0, 15.0),
    speed_mps: float = 2.0,
    camera: Camera | None = None,
    seed: int = 0,
) -> list[dict[str, object]]:
    """Per distance: the share of (drone, frame) pairs the detector finds, one frame at a time.

    Harder than :func:`distance_table`'s hovering drones in the sky: ``drones`` drones per
    distance at random bearings across the image and random heights above ground (so the far
    ones are seen against the tree line), flying at ``speed_mps`` in random directions, with
    six street lights, panels sending colour-keyed messages. Detections farther than the
    body's radius (at least 1.5 px) from every drone are counted as false; only the lit ones
    among them can start a confirmed track (``false_lit_per_frame``).
    """
    from edge._detect import BlobDetector

    camera = camera if camera is not None else Camera.poc()
    rng = np.random.default_rng(seed)
    layout = PanelLayout()
    detector = BlobDetector(layout)
    u_lo, u_hi = camera.intrinsics.u_bounds
    rows: list[dict[str, object]] = []
    for d in distances:
        renderer = Renderer(camera, layout, RenderSettings(seed=seed + int(d), street_lights=6))
        xs = rng.uniform(0.85 * u_lo, 0.85 * u_hi, drones) * d
        v_lo, v_hi = camera.intrinsics.v_bounds
        # Heights within the band, and within the view (what 0.85 of the half height shows).
        z_lo = max(heights_m[0] - camera.pose.height_m, 0.85 * v_lo * d)
        z_hi = max(min(heights_m[1] - camera.pose.height_m, 0.85 * v_hi * d), z_lo)
        zs = rng.uniform(z_lo, z_hi, drones)
        ys = np.sqrt(np.maximum(d * d - xs * xs - zs * zs, 1.0))
        start = np.stack([xs, ys, zs], axis=1)
        heading = rng.uniform(0, 2 * np.pi, drones)
        vel = (
            np.stack([np.cos(heading), 0.3 * np.sin(heading), np.sin(heading)], axis=1) * speed_mps
        )
        cl = choose_cell_layout(float(d), camera.intrinsics.fx_px, layout)
        txs = [
            PanelTransmitter(i + 1, Modulator(layout, cl, Keying.COLOUR), seed=seed + i)
            for i in range(drones)
        ]
        seen = in_view = false = false_lit = 0
        against_trees = 0
        for k in range(frames):
            pos = start + vel * k / renderer.settings.fps
            frame = renderer.render(k, pos, txs, velocities_mps=vel)
            found = detector.detect(frame.image)
            horizon = camera.intrinsics.cy
            for truth in frame.drones:
                if not truth.in_view:
                    continue
                in_view += 1
                against_trees += truth.centre_px[1] > horizon - 0.06 * camera.intrinsics.fy
                r = max(truth.body_radius_px, 1.5)
                seen += any(math.dist(f.centre_px, truth.centre_px) <= r for f in found)
            for f in found:
                if not any(
                    math.dist(f.centre_px, t.centre_px) <= max(t.body_radius_px, 1.5)
                    for t in frame.drones
                ):
                    false += 1
                    false_lit += f.lit
        rows.append(
            {
                "distance_m": float(d),
                "drone_frames": in_view,
                "detection_rate": seen / in_view if in_view else None,
                "false_per_frame": false / frames,
                "false_lit_per_frame": false_lit / frames,
                "share_near_tree_line": against_trees / in_view if in_view else None,
                "paper_recognition_pct": PAPER_RECOGNITION.get(int(d)),
            }
        )
    return rows
