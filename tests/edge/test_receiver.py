"""The receiver end to end on rendered frames of modulated panels (priority 2 of issue 5)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge import Receiver
from edge._measure import distance_table, run_scene
from edge._pipeline import _window_means
from flight.camera import Camera
from led_tx import Keying
from tests.edge.conftest import sky_positions, transmitters


@pytest.mark.parametrize("keying", [Keying.OOK, Keying.COLOUR])
def test_bits_sent_are_bits_received_at_10_m_panels(poc: Camera, keying: Keying) -> None:
    distances = (10.0, 12.0)
    frames = 240
    positions = np.repeat(sky_positions(distances)[None], frames, axis=0)
    txs = transmitters(distances, poc, keying, message_bytes=8)
    rx = Receiver(keying=keying)
    tallies = run_scene(poc, positions, txs, keying, receiver=rx)
    for tally, tx in zip(tallies, txs, strict=True):
        assert tx.modulator.cell_layout.value == "panels"
        assert tally.messages_sent >= 2
        assert tally.messages_received == tally.messages_sent
        assert tally.bit_errors == 0 and tally.bits_compared > 0
    # Every payload received came out of one of the transmitters, byte for byte.
    sent = {m.payload for tx in txs for m in tx.sent}
    got = [p for rep in rx.reports() for _, p in rep.messages]
    assert got and all(p in sent for p in got)
    assert all(rep.demod.crc_failures == 0 for rep in rx.reports())


def test_whole_array_decodes_at_80_m(poc: Camera) -> None:
    rows = distance_table((40.0, 80.0), Keying.COLOUR, seconds=3.0, message_bytes=4, camera=poc)
    for row in rows:
        assert row["cell_layout"] == "whole"
        assert row["messages_sent"] >= 1
        assert row["messages_received"] == row["messages_sent"]
        assert row["ber"] == 0.0
        assert row["goodput_bps"] > 0


def test_corrupt_frames_are_refused_counted_and_decoding_goes_on(poc: Camera) -> None:
    distances = (10.0,)
    frames = 150
    positions = np.repeat(sky_positions(distances)[None], frames, axis=0)
    txs = transmitters(distances, poc, Keying.OOK, message_bytes=4)
    from edge import Renderer, RenderSettings

    r = Renderer(poc, settings=RenderSettings(seed=9))
    rx = Receiver()
    bad = {
        20: None,
        30: np.zeros((1080, 1920, 3), dtype=np.float32),
        40: np.zeros((480, 640, 3), dtype=np.uint8),
        50: np.zeros((1080, 1920), dtype=np.uint8),
    }
    refusals = {}
    for k in range(frames):
        frame = bad.get(k, r.render(k, positions[k], txs).image)
        result = rx.process(frame, k)
        if k in bad:
            refusals[k] = result.refused
    assert refusals[20] == "frame 20 is a NoneType, not a numpy image"
    assert refusals[30] == "frame 30 has dtype float32, a uint8 BGR image is needed"
    assert refusals[40] == "frame 40 is 640x480, the stream's frames are 1920x1080"
    assert refusals[50] is not None and "(height, width, 3)" in refusals[50]
    assert rx.stats.refused_frames == 4
    assert dict(rx.stats.refused) == {
        "not an image": 1,
        "not uint8": 1,
        "640x480, not 1920x1080": 1,
        "not (height, width, 3)": 1,
    }
    assert rx.stats.filled_frames == 4  # each refused frame's sample repeated for its track
    received = [p for rep in rx.reports() for _, p in rep.messages]
    sent = {m.payload for m in txs[0].sent}
    assert len(received) >= 2 and all(p in sent for p in received)


def test_bad_receiver_configuration_is_refused() -> None:
    with pytest.raises(ValueError, match=r"frame_size must be \(width, height\)"):
        Receiver(frame_size=(0, 10))


@pytest.mark.parametrize("keying", [Keying.OOK, Keying.COLOUR])
def test_single_leds_decode_at_3_m(poc: Camera, keying: Keying) -> None:
    """Closer than 3.7 m the PoC camera resolves single LEDs: 12x12 cells."""
    distances = (3.0,)
    frames = 90
    positions = np.repeat(sky_positions(distances)[None], frames, axis=0)
    txs = transmitters(distances, poc, keying, message_bytes=16)
    assert txs[0].modulator.cell_layout.value == "leds"
    (tally,) = run_scene(poc, positions, txs, keying)
    assert tally.messages_sent >= 10
    assert tally.messages_received == tally.messages_sent
    assert tally.bit_errors == 0 and tally.bits_compared > 0


def test_tiny_and_strided_frames(poc: Camera) -> None:
    from edge import Renderer, RenderSettings

    rx = Receiver()
    tiny = rx.process(np.zeros((4, 4, 3), dtype=np.uint8), 0)
    assert tiny.refused == "frame 0 is 4x4, at least 16x16 is needed"
    frame = Renderer(poc, settings=RenderSettings(seed=1)).render(
        0, sky_positions((10.0,)), transmitters((10.0,), poc)
    )
    wide = np.zeros((1080, 3840, 3), dtype=np.uint8)
    wide[:, ::2] = frame.image
    result = rx.process(wide[:, ::2], 1)  # a strided view, as slicing gives
    assert result.refused is None and len(result.detections) == 1
    assert dict(rx.stats.refused) == {"smaller than 16x16": 1}


def test_a_detector_failing_on_one_frame_costs_that_frame_only(poc: Camera) -> None:
    from edge import BlobDetector, Detection, Renderer, RenderSettings

    class FailsOnFrame3(BlobDetector):
        """A plugged-in detector that raises once, as a model might on an odd input."""

        calls = 0

        def detect(self, frame: np.ndarray) -> list[Detection]:
            self.calls += 1
            if self.calls == 3:
                raise RuntimeError("model output has 0 rows")
            return super().detect(frame)

    r = Renderer(poc, settings=RenderSettings(seed=1))
    pos, txs = sky_positions((10.0,)), transmitters((10.0,), poc)
    rx = Receiver(detector=FailsOnFrame3(), full_detect_every=1)  # detect() on every frame
    results = [rx.process(r.render(k, pos, txs).image, k) for k in range(6)]
    assert results[2].refused == "frame 2: the detector failed: model output has 0 rows"
    assert all(res.refused is None for i, res in enumerate(results) if i != 2)
    assert dict(rx.stats.refused) == {"detector failed": 1}
    assert len(results[5].tracks) == 1


@settings(max_examples=200, deadline=None)
@given(
    h=st.integers(1, 40),
    w=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    n_rows=st.integers(1, 6),
    n_cols=st.integers(1, 6),
)
def test_the_leds_window_means_are_each_windows_mean_to_the_bit(
    h: int, w: int, seed: int, n_rows: int, n_cols: int
) -> None:
    # The LED sampler's means come from one summed-area table: each must be np.mean of its
    # window exactly (the decoder's thresholds compare them), windows with no pixel (empty or
    # off the region) the given colour.
    rng = np.random.default_rng(seed)
    near = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    oy, ox = int(rng.integers(0, 50)), int(rng.integers(0, 50))

    def windows(n: int, size: int, origin: int) -> list[tuple[int, int]]:
        lo = rng.integers(origin - 3, origin + size + 3, n)
        return [(int(a), int(a + rng.integers(-2, 8))) for a in lo]

    rows, cols = windows(n_rows, h, oy), windows(n_cols, w, ox)
    empty = np.array([1.5, 2.5, 3.5])
    got = _window_means(near, rows, cols, oy, ox, empty)
    for i, (r0, r1) in enumerate(rows):
        for j, (c0, c1) in enumerate(cols):
            a0, a1 = max(r0 - oy, 0), min(r1 - oy, h)
            b0, b1 = max(c0 - ox, 0), min(c1 - ox, w)
            if a1 <= a0 or b1 <= b0:
                assert (got[i, j] == empty).all()
            else:
                want = near[a0:a1, b0:b1].reshape(-1, 3).mean(axis=0)
                assert (got[i, j] == want).all(), (i, j, got[i, j], want)
