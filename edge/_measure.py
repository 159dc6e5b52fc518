"""Measurements the paper did not make: BER and goodput against distance, and of a flown run.

Everything runs the synthetic camera and the receiver frame by frame; received payloads are
attributed to the drone that sent them by content (each payload starts with the drone id and
is otherwise random, so a match is exact), so a track switching drones cannot inflate a count.

* **goodput**: payload bits of messages received with a good CRC, per second of video; and
  a steady goodput (``DroneTally.steady_*``) over the messages shown whole between a warm-up
  and a decoding delay before the end, per second they took (long messages cut by either end
  of the video are not a loss of the link).
* **BER**: with the pilot modulation, channel bit errors of the sampled cells against the
  cells shown, on frames whose exposure saw a single symbol, before framing (the CRC hides
  what it drops). With the NRZ modulation, errors of the symbols the decoder *read* (the
  sample its timing recovery chose) against the symbol on the panel at that sample's
  mid-exposure, so a timing error counts too; every read symbol is compared.
* **detection rate**: (drone, frame) pairs in view with a confirmed track on the drone.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from edge._pipeline import DEFAULT_FULL_DETECT_EVERY, Receiver
from edge._render import Renderer, RenderSettings
from edge._transmit import PanelTransmitter
from flight.camera import Camera
from led_tx import (
    CellLayout,
    Keying,
    Modulation,
    PanelLayout,
    bit_rates,
    choose_cell_layout,
    make_modulator,
    modulation_of,
    nrz_bit_rates,
)
from led_tx.pilot import cell_shape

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
    steady_bits: int = 0  # payload bits delivered of the messages counted for the steady rate
    steady_seconds: float = 0.0  # the time those messages took to show
    steady_sent: int = 0
    steady_received: int = 0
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


def run_scene(  # noqa: C901 - one frame loop; its branches are the tally's cases side by side
    camera: Camera,
    positions: npt.NDArray[np.float64],  # (T, N, 3) per frame
    transmitters: list[PanelTransmitter],
    keying: Keying,
    settings: RenderSettings | None = None,
    receiver: Receiver | None = None,
    full_detect_every: int = DEFAULT_FULL_DETECT_EVERY,
    background_search: bool = False,
) -> list[DroneTally]:
    """Render ``positions`` frame by frame, receive, and tally each drone (with a receiver
    searching the whole frame every ``full_detect_every`` frames, in a worker process with
    ``background_search``, unless one is given)."""
    settings = settings if settings is not None else RenderSettings()
    renderer = Renderer(camera, settings=settings)
    modulation = modulation_of(transmitters[0].modulator) if transmitters else Modulation.PILOT
    nrz = modulation is Modulation.NRZ
    rx = (
        receiver
        if receiver is not None
        else Receiver(
            frame_size=(camera.intrinsics.width_px, camera.intrinsics.height_px),
            keying=keying,
            modulation=modulation,
            record_symbols=nrz,
            full_detect_every=full_detect_every,
            background_search=background_search,
        )
    )
    # A camera films before the receiver starts: a worker still importing is not a loss of
    # the link.
    rx.wait_ready(120.0)
    try:
        return _run_scene(rx, renderer, positions, transmitters, keying, settings, nrz)
    finally:
        if receiver is None:
            rx.close()


def _run_scene(  # noqa: C901 - one pass over the scene's frames; each branch is one tally of it
    rx: Receiver,
    renderer: Renderer,
    positions: npt.NDArray[np.float64],
    transmitters: list[PanelTransmitter],
    keying: Keying,
    settings: RenderSettings,
    nrz: bool,
) -> list[DroneTally]:
    if nrz:
        rx.record_symbols = True
    # (track id, frame) -> (transmitter index, distance): whose symbols a track read then
    owner: dict[tuple[int, int], tuple[int, float]] = {}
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
            if nrz:
                owner[(near[0].track_id, k)] = (i, truth.distance_m)
                continue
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
        if nrz:
            _compare_reads(rx, owner, transmitters, tallies, fps, settings, layout, keying)
        distances = {t.drone_id: t.distance_m for t in frame.drones}
        for _, payload in result.messages:
            by_payload.setdefault(payload, distances)
    end = frames / fps
    for tally, tx in zip(tallies, transmitters, strict=True):
        tally.seconds = end
        # Messages shown whole within the video (a transmitter may start before it).
        sent = [m for m in tx.sent_by(end) if tx.symbol_index(0.0) <= m.first_symbol]
        tally.messages_sent = len(sent)
        tally.sent_bits = 8 * sum(len(m.payload) for m in sent)
        delivered = [m for m in sent if m.payload in by_payload]
        tally.messages_received = len(delivered)
        tally.good_bits = 8 * sum(len(m.payload) for m in delivered)
        for m in delivered:
            tally.bin(by_payload[m.payload].get(tx.drone_id, 0.0))[4] += 8 * len(m.payload)
        # Steady rate: the messages shown after a warm-up (track confirmation, timing
        # acquisition) that had ended a decoding delay before the video's end, over the time
        # they took: not biased by a long message cut by either end of the video.
        rate = tx.symbol_rate_hz
        steady = [
            m
            for m in tx.sent
            if tx.start_s + m.first_symbol / rate >= STEADY_WARMUP_S
            and tx.start_s + m.end_symbol / rate <= end - STEADY_LATENCY_S
        ]
        if steady:
            tally.steady_seconds = (steady[-1].end_symbol - steady[0].first_symbol) / rate
            tally.steady_sent = len(steady)
            ok = [m for m in steady if m.payload in by_payload]
            tally.steady_received = len(ok)
            tally.steady_bits = 8 * sum(len(m.payload) for m in ok)
    return tallies


STEADY_WARMUP_S = 0.5
STEADY_LATENCY_S = 0.5


def _compare_reads(
    rx: Receiver,
    owner: dict[tuple[int, int], tuple[int, float]],
    transmitters: list[PanelTransmitter],
    tallies: list[DroneTally],
    fps: float,
    settings: RenderSettings,
    layout: PanelLayout,
    keying: Keying,
) -> None:
    """Bit errors of the symbols the NRZ decoders read against the symbols shown then."""
    for track_id, k, grid in rx.symbol_log:
        found = owner.get((track_id, k))
        if found is None:
            continue  # a track on no drone at that frame
        i, distance = found
        tx, tally = transmitters[i], tallies[i]
        t_mid = k / fps + settings.exposure_s / 2
        j = tx.symbol_index(t_mid)
        msg = next((m for m in tx.sent if m.first_symbol <= j < m.end_symbol), None)
        if j < 0 or msg is None:
            continue
        truth = tx.grid_at(t_mid)
        want = _cell_bits(truth, msg.cell_layout, layout, keying)
        got = _cell_bits(grid, msg.cell_layout, layout, keying)
        errors = int((want != got).sum())
        tally.bits_compared += want.size
        tally.bit_errors += errors
        b = tally.bin(distance)
        b[2] += want.size
        b[3] += errors
    rx.symbol_log.clear()


def distance_table(  # noqa: PLR0913 - the distance table's knobs, all keyword defaults a CLI maps one to one
    distances: tuple[float, ...] = (10, 20, 30, 40, 50, 60, 70, 80),
    keying: Keying = Keying.COLOUR,
    seconds: float = 10.0,
    message_bytes: int = 16,
    camera: Camera | None = None,
    seed: int = 0,
    modulation: Modulation = Modulation.PILOT,
    drones_per_distance: int = 1,
    clock_ppm: float = 0.0,
    progress: Callable[[str], None] | None = None,
    full_detect_every: int = DEFAULT_FULL_DETECT_EVERY,
    background_search: bool = False,
) -> list[dict[str, object]]:
    """Hovering drones in the sky: layout, goodput, BER per distance (the receiver searching
    the whole frame every ``full_detect_every`` frames, the tracks' regions in between).

    With ``drones_per_distance`` 1, one scene holds one drone per distance side by side (the
    original measurement). With more, each distance is its own scene of that many drones in
    two rows across the sky, all at that distance (more compared bits per second of video),
    each with its own random start (phase within a symbol, and place in its message stream)
    and a symbol clock ``clock_ppm`` x U(-1, 1) off the camera's.
    """
    camera = camera if camera is not None else Camera.poc()
    layout = PanelLayout()
    frames = int(round(seconds * 60))
    rng = np.random.default_rng(seed)
    if modulation is Modulation.NRZ:
        rates = {
            (r.cell_layout, r.keying): (r.raw_bps, r.net_bps)
            for r in nrz_bit_rates(layout, message_bytes=message_bytes)
        }
    else:
        rates = {
            (r.cell_layout, r.keying): (r.raw_bps, r.net_bps)
            for r in bit_rates(layout, message_bytes=message_bytes)
        }

    def transmitter(drone_id: int, d: float, start_s: float, ppm: float) -> PanelTransmitter:
        cl = choose_cell_layout(d, camera.intrinsics.fx_px, layout)
        return PanelTransmitter(
            drone_id,
            make_modulator(modulation, layout, cl, keying),
            message_bytes=message_bytes,
            seed=seed + drone_id,
            start_s=start_s,
            clock_ppm=ppm,
        )

    scenes: list[tuple[list[float], npt.NDArray[np.float64], list[PanelTransmitter]]] = []
    if drones_per_distance == 1:
        n = len(distances)
        us = np.linspace(-0.35, 0.35, n) if n > 1 else np.zeros(1)
        pos = np.array([[u * d, d, 0.15 * d] for u, d in zip(us, distances, strict=True)])
        txs = [transmitter(i + 1, d, 0.0, 0.0) for i, d in enumerate(distances)]
        scenes.append((list(distances), pos, txs))
    else:
        per_row = -(-drones_per_distance // 2)
        for d in distances:
            pts = []
            for j in range(drones_per_distance):
                line, col = divmod(j, per_row)
                u = (col - (per_row - 1) / 2) * (1.1 / max(per_row - 1, 1))
                v = 0.1 + 0.1 * line
                x, z = u * d / math.hypot(1, u), v * d / math.hypot(1, v)
                pts.append([x, math.sqrt(max(d * d - x * x - z * z, 1.0)), z])
            txs = []
            for j in range(drones_per_distance):
                start = -float(rng.uniform(0, 12.0))  # mid-stream when the video starts
                ppm = clock_ppm * float(rng.uniform(-1, 1))
                txs.append(transmitter(j + 1, d, start, ppm))
            scenes.append(([float(d)] * drones_per_distance, np.array(pts), txs))
    rows: list[dict[str, object]] = []
    for dists, pos, txs in scenes:
        positions = np.repeat(pos[None], frames, axis=0)
        tallies = run_scene(
            camera,
            positions,
            txs,
            keying,
            RenderSettings(seed=seed, street_lights=4),
            full_detect_every=full_detect_every,
            background_search=background_search,
        )
        groups: dict[float, list[tuple[PanelTransmitter, DroneTally]]] = {}
        for d, tx, t in zip(dists, txs, tallies, strict=True):
            groups.setdefault(float(d), []).append((tx, t))
        for d, members in groups.items():
            cl = members[0][0].modulator.cell_layout
            raw, net = rates[(cl, keying)]
            good = sum(t.good_bits for _, t in members)
            compared = sum(t.bits_compared for _, t in members)
            errors = sum(t.bit_errors for _, t in members)
            steady_s = sum(t.steady_seconds for _, t in members)
            steady_bits = sum(t.steady_bits for _, t in members)
            goodput = good / seconds / len(members)
            steady = steady_bits / steady_s if steady_s else math.nan
            row: dict[str, object] = {
                "distance_m": d,
                "drones": len(members),
                "modulation": modulation.value,
                "cell_layout": CellLayout(cl).value,
                "keying": keying.value,
                "message_bytes": message_bytes,
                "raw_ceiling_bps": raw,
                "net_bps": net,
                "goodput_bps": goodput,
                "goodput_over_raw": goodput / raw,
                "goodput_over_net": goodput / net,
                "steady_goodput_bps": steady,
                "steady_over_raw": steady / raw,
                "steady_over_net": steady / net,
                "steady_messages_sent": sum(t.steady_sent for _, t in members),
                "steady_messages_received": sum(t.steady_received for _, t in members),
                "ber": errors / compared if compared else math.nan,
                "bit_errors": errors,
                "bits_compared": compared,
                "messages_sent": sum(t.messages_sent for _, t in members),
                "messages_received": sum(t.messages_received for _, t in members),
                "detection_rate": (
                    sum(t.frames_detected for _, t in members)
                    / max(sum(t.frames_in_view for _, t in members), 1)
                ),
                "paper_recognition_pct": PAPER_RECOGNITION.get(int(d)),
            }
            rows.append(row)
            if progress is not None:
                progress(
                    f"{d:.0f} m: {row['steady_over_raw']:.2f} of raw, "
                    f"{errors} errors in {compared} bits"
                )
    rows.sort(key=lambda r: float(r["distance_m"]))  # type: ignore[arg-type]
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
            PanelTransmitter(
                i + 1, make_modulator(Modulation.PILOT, layout, cl, Keying.COLOUR), seed=seed + i
            )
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
