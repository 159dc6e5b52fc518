"""Synthetic camera, detector and tracker on rendered frames (priority 1 of issue 5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge import BlobDetector, Receiver, Renderer, RenderSettings, Tracker, camera_at
from flight.camera import Camera
from tests.edge.conftest import DISTANCES_M, sky_positions, transmitters


def _matched(det_centre: tuple[float, float], truth_centre: tuple[float, float], r: float) -> bool:
    return math.dist(det_centre, truth_centre) <= max(r, 1.5)


def test_frames_are_bgr_uint8_with_truth_from_the_camera_model(poc: Camera) -> None:
    r = Renderer(poc, settings=RenderSettings(noise_sigma=0.0, seed=1))
    pos = sky_positions((10.0, 40.0))
    txs = transmitters((10.0, 40.0), poc)
    frame = r.render(7, pos, txs)
    assert frame.image.shape == (1080, 1920, 3) and frame.image.dtype == np.uint8
    centres, radii = poc.project(pos, 0.12, "paper")
    for truth, c, rad in zip(frame.drones, centres, radii, strict=True):
        assert truth.centre_px == pytest.approx(tuple(c))
        assert truth.body_radius_px == pytest.approx(rad)
        assert truth.in_view
        # The body is drawn dark where the truth says, and the panel shows the transmitter's grid.
        col, row = (int(v) for v in c)
        edge_col = int(c[0] - 0.8 * rad)
        assert frame.image[row, edge_col].mean() < 60
    assert frame.time_s == pytest.approx(7 / 60)
    np.testing.assert_array_equal(frame.drones[0].leds, txs[0].grid_at(frame.time_s + 0.002))
    # Only the drones' crops differ from the cached background (noise off).
    empty = r.render(0, np.zeros((0, 3)), [])
    np.testing.assert_array_equal(empty.image, r.background)
    changed = np.argwhere((frame.image != r.background).any(axis=2))
    assert len(changed) < 40 * 40 * 2


def test_detector_size_frames_640x360(poc: Camera) -> None:
    small = camera_at(poc, 640, 360)
    r = Renderer(small, settings=RenderSettings(seed=2))
    frame = r.render(0, sky_positions((10.0, 20.0)), transmitters((10.0, 20.0), poc))
    assert frame.image.shape == (360, 640, 3)
    found = BlobDetector().detect(frame.image)
    for truth in frame.drones:
        assert any(_matched(d.centre_px, truth.centre_px, truth.body_radius_px) for d in found)


def test_detection_rate_against_distance_10_to_80_m(poc: Camera, renderer: Renderer) -> None:
    """The paper's recognition table runs 91.8 % to 99.6 % from 10 m to 80 m."""
    pos = sky_positions(DISTANCES_M)
    txs = transmitters(DISTANCES_M, poc)
    det = BlobDetector()
    frames = 12
    hits = np.zeros(len(DISTANCES_M))
    false = 0
    for k in range(frames):
        frame = renderer.render(k, pos, txs)
        found = det.detect(frame.image)
        for i, truth in enumerate(frame.drones):
            hits[i] += any(
                _matched(d.centre_px, truth.centre_px, truth.body_radius_px) for d in found
            )
        false += sum(
            not any(_matched(d.centre_px, t.centre_px, t.body_radius_px) for t in frame.drones)
            for d in found
        )
    rate = hits / frames
    assert (rate >= 0.9).all(), dict(zip(DISTANCES_M, rate, strict=True))
    assert false == 0


def test_street_lights_are_not_drones_and_an_empty_sky_is_not_an_error(poc: Camera) -> None:
    r = Renderer(poc, settings=RenderSettings(street_lights=8, seed=5))
    assert len(r.street_lights) == 8
    rx = Receiver()
    for k in range(20):
        result = rx.process(r.render(k, np.zeros((0, 3)), []).image, k)
        assert result.refused is None
        assert result.tracks == ()
        assert result.messages == ()
    assert rx.stats.empty_frames == 20
    assert rx.stats.refused_frames == 0
    # No lamp is even a candidate body.
    lamp_hits = [
        d
        for d in BlobDetector().detect(r.render(0, np.zeros((0, 3)), []).image)
        for lamp in r.street_lights
        if math.dist(d.centre_px, (lamp.col, lamp.row)) < 4 * lamp.radius_px
    ]
    assert lamp_hits == []


def test_tracks_keep_their_ids_while_drones_fly(poc: Camera, renderer: Renderer) -> None:
    start = sky_positions((12.0, 25.0, 45.0))
    velocity = np.array([[1.5, 0.0, 0.3], [-1.0, 0.5, 0.0], [0.8, -1.0, 0.2]])  # m/s
    txs = transmitters((12.0, 25.0, 45.0), poc)
    det, tracker = BlobDetector(), Tracker()
    owner: dict[int, int] = {}
    for k in range(40):
        pos = start + velocity * k / 60
        frame = renderer.render(k, pos, txs, velocities_mps=velocity)
        for tr in tracker.update(det.detect(frame.image), k):
            truth = min(frame.drones, key=lambda t: math.dist(t.centre_px, tr.centre_px))
            assert owner.setdefault(tr.track_id, truth.drone_id) == truth.drone_id
    assert sorted(owner.values()) == [1, 2, 3]
    assert tracker.lost == []


def test_a_track_that_loses_its_drone_says_so(poc: Camera, renderer: Renderer) -> None:
    pos = sky_positions((15.0,))
    txs = transmitters((15.0,), poc)
    det, tracker = BlobDetector(), Tracker(max_missed=5)
    for k in range(10):
        tracker.update(det.detect(renderer.render(k, pos, txs).image), k)
    assert len(tracker.tracks) == 1
    for k in range(10, 20):  # the drone is gone (landed behind the trees)
        tracker.update(det.detect(renderer.render(k, np.zeros((0, 3)), []).image), k)
    assert tracker.tracks == []
    (lost,) = tracker.lost
    assert lost.confirmed and lost.last_seen == 9 and lost.frame == 15
    assert str(lost).startswith("track 1 lost its drone at frame 15: not detected since frame 9")


def test_eight_drones_with_street_lights_give_eight_tracks(poc: Camera) -> None:
    """No lamp, pole or tree-line corner becomes a track, and no drone is followed twice."""
    distances = tuple(float(d) for d in np.linspace(10, 80, 8))
    r = Renderer(poc, settings=RenderSettings(seed=0, street_lights=4))
    pos = sky_positions(distances)
    txs = transmitters(distances, poc)
    rx = Receiver()
    for k in range(70):
        rx.process(r.render(k, pos, txs).image, k)
    assert len([t for t in rx.tracker.tracks if t.confirmed]) == 8
    assert [lost for lost in rx.tracker.lost if lost.confirmed] == []
    assert len(rx.reports()) == 8


def test_harder_scene_detects_most_drones_and_no_lit_false_ones() -> None:
    """Random bearings and heights (far drones against the tree line), flying, 6 street lights."""
    from edge._measure import detection_table

    rows = detection_table(distances=(20.0, 50.0, 80.0), frames=10, drones=3, seed=2)
    for row in rows:
        assert row["drone_frames"] == 30
        assert float(row["detection_rate"]) >= 0.6, row  # type: ignore[arg-type]
        assert row["false_lit_per_frame"] == 0.0, row


@pytest.mark.parametrize("gap_radii", [2.3, 3.0, 5.0])
def test_drones_close_together_but_apart_are_both_found(poc: Camera, gap_radii: float) -> None:
    """Close drones shrink to one candidate at the detector's scale; each body is still found."""
    d = 40.0
    radius_m = 0.12
    a = np.array([0.0, d, 0.15 * d])
    b = a + np.array([gap_radii * radius_m, 0.0, 0.5 * radius_m])
    r = Renderer(poc, settings=RenderSettings(seed=6))
    txs = transmitters((d, d), poc)
    frame = r.render(3, np.stack([a, b]), txs)
    found = BlobDetector().detect(frame.image)
    for truth in frame.drones:
        assert any(_matched(f.centre_px, truth.centre_px, truth.body_radius_px) for f in found)
    assert len(found) == 2
