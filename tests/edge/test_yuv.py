"""Raw I420 frames (a raw camera's or capture card's stream) read where the receiver reads them:
the regions are the whole frame's conversion, and the receiver finds, tracks and decodes on
them exactly what it does on the whole frame converted (issue 12, live at 4K)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge import BlobDetector, Receiver, Renderer, RenderSettings, camera_at
from edge._detect import Detection
from edge._search import SearchWorker
from edge._yuv import BgrFrame, Frame, I420Frame, region, to_bgr
from flight.camera import Camera
from led_tx import Keying, Modulation
from tests.edge.conftest import sky_positions
from tests.edge.test_nrz_receiver import nrz_transmitters

SIZE = (1280, 720)


def _i420(bgr: BgrFrame) -> I420Frame:
    h, w = bgr.shape[:2]
    return I420Frame(cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_I420).reshape(-1), w, h)


def _random_i420(w: int, h: int, data: st.DataObject) -> I420Frame:
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    return I420Frame(rng.integers(0, 256, w * h * 3 // 2, dtype=np.uint8), w, h)


def _whole(frame: I420Frame) -> BgrFrame:
    return np.asarray(cv2.cvtColor(frame.planar, cv2.COLOR_YUV2BGR_I420), dtype=np.uint8)


@settings(max_examples=300, deadline=None)
@given(
    st.integers(1, 24).map(lambda k: 2 * k),
    st.integers(1, 24).map(lambda k: 2 * k),
    st.data(),
)
def test_a_region_is_bit_for_bit_the_whole_frames_conversion_there(
    w: int, h: int, data: st.DataObject
) -> None:
    frame = _random_i420(w, h, data)
    whole = _whole(frame)
    y0, y1 = sorted(data.draw(st.lists(st.integers(0, h + 3), min_size=2, max_size=2)))
    x0, x1 = sorted(data.draw(st.lists(st.integers(0, w + 3), min_size=2, max_size=2)))
    got = frame.region(y0, y1, x0, x1)
    want = whole[y0:y1, x0:x1]
    assert got.shape == want.shape or (got.size == 0 and want.size == 0)
    assert np.array_equal(got.reshape(-1), want.reshape(-1))
    assert np.array_equal(to_bgr(frame), whole)
    assert np.array_equal(frame.region(y0, y1, x0, x1).reshape(-1), want.reshape(-1))  # cached


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 20).map(lambda k: 2 * k), st.integers(2, 20).map(lambda k: 2 * k), st.data())
def test_regions_read_again_inside_converted_ones_are_still_the_whole_frames_pixels(
    w: int, h: int, data: st.DataObject
) -> None:
    # The receiver reads a drone's crop, then its panel and LEDs inside it: those come from
    # the crop's conversion, and must be what the whole frame's conversion holds there.
    frame = _random_i420(w, h, data)
    whole = _whole(frame)
    boxes = data.draw(
        st.lists(
            st.tuples(st.integers(0, h), st.integers(0, h), st.integers(0, w), st.integers(0, w)),
            min_size=1,
            max_size=40,
        )
    )
    for a, b, c, d in boxes:
        y0, y1, x0, x1 = min(a, b), max(a, b), min(c, d), max(c, d)
        got = frame.region(y0, y1, x0, x1)
        assert np.array_equal(got.reshape(-1), whole[y0:y1, x0:x1].reshape(-1))
        # Handed out again in later slices: nobody may write to it.
        assert got.size == 0 or not got.flags.writeable


def test_a_frame_of_the_wrong_size_or_layout_is_refused_saying_what_it_needs() -> None:
    with pytest.raises(ValueError, match="even width and height, got 5x4"):
        I420Frame(np.zeros(30, np.uint8), 5, 4)
    with pytest.raises(ValueError, match="of 4x4 holds 24 bytes, got 23"):
        I420Frame(np.zeros(23, np.uint8), 4, 4)
    bgr = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    assert np.array_equal(region(bgr, 1, 3, 2, 5), bgr[1:3, 2:5])
    assert to_bgr(bgr) is bgr


DISTANCES = (6.0, 8.0, 12.0)


def _scene(n: int, keying: Keying = Keying.OOK) -> list[BgrFrame]:
    """Drones at DISTANCES, in colour (the chroma matters) or on-off keyed NRZ."""
    cam = camera_at(Camera.poc(), *SIZE)
    txs = nrz_transmitters(DISTANCES, cam, keying, message_bytes=4)
    r = Renderer(cam, settings=RenderSettings(seed=5, street_lights=2))
    return [r.render(k, sky_positions(DISTANCES), txs).image for k in range(n)]


def _run(rx: Receiver, frames: list[Frame]) -> list[object]:
    out: list[object] = []
    try:
        assert rx.wait_ready(60.0)
        for k, frame in enumerate(frames):
            res = rx.process(frame, k)
            out.append(
                (
                    res.refused,
                    res.detections,
                    [(t.track_id, t.centre_px, t.radius_px, t.detected) for t in res.tracks],
                    res.messages,
                    {i: g.tobytes() for i, g in res.grids.items()},
                )
            )
            # Each search's result joins the next frame, whatever the machine's load.
            assert rx.wait_search(60.0)
    finally:
        rx.close()
    return out


@pytest.mark.parametrize(
    ("search", "keying"), [("inline", Keying.COLOUR), ("background", Keying.OOK)]
)
def test_the_receiver_on_i420_frames_finds_tracks_and_decodes_what_it_does_on_them_converted(
    search: str, keying: Keying
) -> None:
    raw = [_i420(f) for f in _scene(240, keying)]
    converted: list[Frame] = [_whole(f) for f in raw]

    def receiver() -> Receiver:
        return Receiver(
            frame_size=SIZE,
            keying=keying,
            modulation=Modulation.NRZ,
            background_search=search == "background",
        )

    on_raw = _run(receiver(), list(raw))
    on_bgr = _run(receiver(), converted)
    assert on_raw == on_bgr
    assert all(len(r[1]) == len(DISTANCES) for r in on_bgr)  # type: ignore[index]  # each frame
    assert sum(len(r[3]) for r in on_bgr) >= 10  # type: ignore[index]  # messages decoded


def test_a_detector_that_reads_bgr_only_is_given_the_frame_converted() -> None:
    seen: list[type] = []

    class BgrOnly(BlobDetector):
        reads_i420 = False

        def detect(self, frame: Frame) -> list[Detection]:
            seen.append(type(frame))
            return super().detect(frame)

        def detect_regions(
            self, frame: Frame, boxes: list[tuple[int, int, int, int]]
        ) -> list[Detection] | None:
            seen.append(type(frame))
            return super().detect_regions(frame, boxes)

    frames = _scene(8)
    rx = Receiver(frame_size=SIZE, detector=BgrOnly(), modulation=Modulation.NRZ)
    got = [rx.process(_i420(f), k) for k, f in enumerate(frames)]
    rx.close()
    assert seen and set(seen) == {np.ndarray}
    assert all(r.refused is None and len(r.detections) == len(DISTANCES) for r in got)


def test_an_i420_frame_of_another_size_than_the_streams_is_refused_and_counted() -> None:
    rx = Receiver(frame_size=SIZE)
    res = rx.process(I420Frame(np.zeros(64 * 48 * 3 // 2, np.uint8), 64, 48), 0)
    rx.close()
    assert res.refused is not None and "64x48" in res.refused
    assert sum(rx.stats.refused.values()) == 1


def test_the_search_worker_searches_an_i420_frame_as_the_whole_frame_converted() -> None:
    raw = [_i420(f) for f in _scene(3)]
    detector = BlobDetector()
    worker = SearchWorker(detector, (SIZE[1], SIZE[0], 3))
    try:
        assert worker.wait_ready(60.0)
        # A BGR frame between two raw ones: each search reads what it was handed.
        for frame in [raw[0], _whole(raw[1]), raw[2]]:
            worker.submit(frame)
            assert worker.wait_done(60.0)
            found = worker.result()
            assert found == detector.detect(to_bgr(frame))
            assert len(found) == len(DISTANCES)
    finally:
        worker.close()
