"""The receiver with the NRZ modulation: timing recovered per track, on the synthetic camera."""

from __future__ import annotations

import numpy as np
import pytest

from edge import PanelTransmitter, Receiver, Renderer, RenderSettings
from edge._measure import run_scene
from flight.camera import Camera
from led_tx import (
    CellLayout,
    Keying,
    Modulation,
    NrzDemodulator,
    NrzModulator,
    PanelLayout,
    choose_cell_layout,
)
from led_tx.nrz import bits_per_symbol
from tests.edge.conftest import sky_positions


def nrz_transmitters(
    distances: tuple[float, ...], camera: Camera, keying: Keying, message_bytes: int
) -> list[PanelTransmitter]:
    layout = PanelLayout()
    rng = np.random.default_rng(5)
    out = []
    for i, d in enumerate(distances):
        cl = choose_cell_layout(d, camera.intrinsics.fx_px, layout)
        out.append(
            PanelTransmitter(
                i + 1,
                NrzModulator(layout, cl, keying),
                message_bytes=message_bytes,
                seed=i,
                start_s=-float(rng.uniform(0, 0.5)),  # a random phase and place in the stream
                clock_ppm=float(rng.uniform(-200, 200)),
            )
        )
    return out


@pytest.mark.parametrize(
    ("keying", "distances"), [(Keying.COLOUR, (10.0, 40.0)), (Keying.OOK, (10.0,))]
)
def test_bits_sent_are_bits_received_panels_and_whole(
    poc: Camera, keying: Keying, distances: tuple[float, ...]
) -> None:
    positions = np.repeat(sky_positions(distances)[None], 360, axis=0)
    txs = nrz_transmitters(distances, poc, keying, message_bytes=8)
    layouts = [CellLayout.PANELS, CellLayout.WHOLE][: len(distances)]
    assert [tx.modulator.cell_layout for tx in txs] == layouts
    rx = Receiver(keying=keying, modulation=Modulation.NRZ)
    tallies = run_scene(poc, positions, txs, keying, receiver=rx)
    for tally, tx in zip(tallies, txs, strict=True):
        # Every message shown whole after the warm-up arrived, and every symbol read (nearly
        # all of the 180 shown, less the acquisition) was right.
        assert tally.steady_sent >= 2
        assert tally.steady_received == tally.steady_sent
        per_symbol = bits_per_symbol(tx.modulator.cell_layout, keying, PanelLayout())
        assert tally.bits_compared >= 0.9 * 180 * per_symbol
        assert tally.bit_errors == 0
    for rep in rx.reports():
        assert isinstance(rep.demod, type(NrzDemodulator().stats))
        assert rep.demod.crc_failures == rep.demod.timing_slips == 0


def test_frames_missing_from_the_stream_keep_the_timing(poc: Camera) -> None:
    """Gaps in the frame indices are told to the decoder as lost samples, not as repeats."""
    distances = (10.0,)
    txs = nrz_transmitters(distances, poc, Keying.COLOUR, message_bytes=16)
    renderer = Renderer(poc, settings=RenderSettings(seed=1))
    pos = sky_positions(distances)
    rx = Receiver(keying=Keying.COLOUR, modulation=Modulation.NRZ)
    got: list[bytes] = []
    for k in range(300):
        frame = renderer.render(k, pos, txs)
        if k % 23 == 11:
            continue  # the camera lost this frame
        got += [p for _, p in rx.process(frame.image, k).messages]
    tx = txs[0]
    # Messages shown after the receiver locked on and before the decoding delay at the end.
    first, last = tx.symbol_index(0.2), tx.symbol_index(300 / 60 - 0.2)
    sent = [m.payload for m in tx.sent if first <= m.first_symbol and m.end_symbol <= last]
    (rep,) = rx.reports()
    st = rep.demod
    assert rx.stats.filled_frames == len(range(11, 300, 23))
    assert st.missing_samples == rx.stats.filled_frames  # type: ignore[attr-defined]
    # Each symbol is shown for two frames and this panel's phase leaves both clean: losing one
    # of them costs nothing (were they repeated instead, the timing would shift).
    assert len(sent) >= 12 and set(sent) <= set(got)
    assert st.timing_slips == st.missed_symbols == st.crc_failures == 0  # type: ignore[attr-defined]


def test_the_panel_clock_runs_off_the_camera(poc: Camera) -> None:
    mod = NrzModulator(cell_layout=CellLayout.WHOLE, keying=Keying.COLOUR)
    fast = PanelTransmitter(1, mod, clock_ppm=1000.0)
    assert fast.symbol_rate_hz == pytest.approx(30.03)
    assert fast.symbol_index(1000 / 30) == 1001  # a symbol ahead after 1000 symbols
    with pytest.raises(ValueError, match="clock_ppm"):
        PanelTransmitter(1, mod, clock_ppm=2e5)
