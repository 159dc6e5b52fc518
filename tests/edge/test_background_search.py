"""The whole-frame search off the frame path (issue 12): the receiver's background worker."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from edge import BlobDetector, Receiver, Renderer, RenderSettings, camera_at
from edge._detect import BgrFrame, Detection
from flight.camera import Camera
from led_tx import Keying, Modulation
from tests.edge.conftest import sky_positions, transmitters

SIZE = (960, 540)


class GatedDetector(BlobDetector):
    """A BlobDetector whose whole-frame search waits until a file exists: a search that takes
    as long as the test wants (it runs in the worker process, so the gate is a file)."""

    def __init__(self, gate: Path) -> None:
        super().__init__()
        self.gate = gate

    def detect(self, frame: BgrFrame) -> list[Detection]:
        while not self.gate.exists():
            time.sleep(0.01)
        return super().detect(frame)


def _frames(poc: Camera, n: int, distances: tuple[float, ...]) -> list[BgrFrame]:
    cam = camera_at(poc, *SIZE)
    positions = sky_positions(distances)
    txs = transmitters(distances, cam, Keying.OOK, message_bytes=4)
    r = Renderer(cam, settings=RenderSettings(seed=3, street_lights=2))
    return [r.render(k, positions, txs).image for k in range(n)]


def test_background_search_samples_the_grids_the_inline_search_does(poc: Camera) -> None:
    distances = (10.0, 25.0, 40.0, 60.0)
    frames = _frames(poc, 40, distances)
    inline = Receiver(frame_size=SIZE, modulation=Modulation.NRZ)
    background = Receiver(frame_size=SIZE, modulation=Modulation.NRZ, background_search=True)
    try:
        assert background.wait_ready(60.0)
        grids_in: list[list[tuple[float, float, bytes]]] = []
        grids_bg: list[list[tuple[float, float, bytes]]] = []
        found_bg: list[int] = []
        for k, frame in enumerate(frames):
            for rx, out in ((inline, grids_in), (background, grids_bg)):
                res = rx.process(frame, k)
                if rx is background:
                    found_bg.append(len(res.detections))
                out.append(
                    sorted(
                        (
                            round(t.centre_px[0], 3),
                            round(t.centre_px[1], 3),
                            res.grids[t.track_id].tobytes(),
                        )
                        for t in res.tracks
                    )
                )
            # Let each search finish before the next frame, so the run does not depend on the
            # machine's load: its result joins the very next frame.
            assert background.wait_search(60.0)
        # The first frame is searched whole on the frame path (no track waits for it); later
        # searches run in the worker and join the next frame; every frame finds every drone,
        # and the same tracks are confirmed and the same grids sampled as with the search on
        # the frame path.
        assert found_bg == [len(distances)] * len(frames)
        assert any(grids_in)
        assert grids_bg == grids_in
        assert background.stats.full_detections == inline.stats.full_detections
        assert background.stats.full_detect_overdue == 0
        assert background.stats.full_detect_lag_frames == 1
    finally:
        background.close()


def test_frames_go_on_while_a_slow_search_runs_and_nothing_queues(
    poc: Camera, tmp_path: Path
) -> None:
    distances = (10.0, 30.0)
    frames = _frames(poc, 30, distances)
    gate = tmp_path / "go"
    gate.touch()
    rx = Receiver(
        frame_size=SIZE,
        detector=GatedDetector(gate),
        modulation=Modulation.NRZ,
        background_search=True,
    )
    try:
        assert rx.wait_ready(60.0)
        for k in range(3):  # tracks found and confirmed with the gate open
            rx.process(frames[k], k)
            assert rx.wait_search(60.0)
        gate.unlink()  # from now on a whole-frame search takes until the gate opens
        searches = rx.stats.full_detections
        for k in range(3, 25):
            res = rx.process(frames[k], k)
            # Without a search result the tracks' regions still find both drones every frame.
            assert len(res.tracks) == len(distances)
            assert all(t.detected for t in res.tracks)
        # One search in flight, the ones falling due meanwhile counted, not queued.
        assert rx.stats.full_detections == searches + 1
        # frame 6 handed its search over; the next fell due at frame 12 and waits until 24
        assert rx.stats.full_detect_overdue == 25 - 12
        gate.touch()
        assert rx.wait_search(60.0)
        rx.process(frames[25], 25)
        assert rx.stats.full_detect_lag_frames == 25 - 6
        assert rx.stats.full_detections == searches + 2  # the next one handed over at once
    finally:
        rx.close()


def test_a_dead_worker_leaves_the_search_inline_and_is_counted(poc: Camera) -> None:
    frames = _frames(poc, 14, (10.0,))
    rx = Receiver(frame_size=SIZE, modulation=Modulation.NRZ, background_search=True)
    try:
        assert rx.wait_ready(60.0)
        rx.process(frames[0], 0)
        assert rx.wait_search(60.0)
        worker = rx._worker
        assert worker is not None
        worker._proc.kill()
        worker._proc.join(10)
        for k in range(1, 14):
            res = rx.process(frames[k], k)
        assert rx.stats.full_detect_failures >= 1
        assert not rx.background_search
        assert len(res.tracks) == 1  # found by the inline search after the worker died
    finally:
        rx.close()


def test_a_detector_without_regions_searches_inline() -> None:
    class WholeOnly(BlobDetector):
        def detect_regions(
            self, frame: BgrFrame, boxes: list[tuple[int, int, int, int]]
        ) -> list[Detection] | None:
            return None

    rx = Receiver(frame_size=SIZE, detector=WholeOnly(), background_search=True)
    assert not rx.background_search
    rx.process(np.zeros((SIZE[1], SIZE[0], 3), np.uint8), 0)
    assert rx.stats.full_detections == 1
    rx.close()


@pytest.mark.parametrize("every", [0, 1001])
def test_bad_search_interval_is_refused(every: int) -> None:
    with pytest.raises(ValueError, match="full_detect_every"):
        Receiver(full_detect_every=every, background_search=True)
