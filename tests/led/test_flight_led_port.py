"""``flight run --led-port``: the drone streams data on its LED panels while it flies.

The real runner flies the built-in vehicle through real MAVSDK and Mosquitto while the real
firmware runs in simavr behind a pty; the LED frames the emulated UNO clocked out decode back
to the file's bytes, in the default modulation (NRZ, what ``edge decode`` expects by default)
and with ``--led-modulation pilot``, and a controller that is not there never stops the flight.
"""

from __future__ import annotations

import asyncio
import signal
from pathlib import Path

import pytest

from led_tx import Demodulator, Keying, NrzDemodulator, PanelLayout
from led_tx._simavr import SimulatedUno
from tests.flight_sitl._harness import Field, distance
from tests.flight_sitl._tolerances import AT_DESTINATION_M, MODE_REPORTED_S
from tests.led._camera import camera_samples
from tests.mqtt_broker import MosquittoBroker

pytestmark = pytest.mark.slow

#: flight run's stop bound (10 s, flight._run_cli.STOP_BOUND_S) and process start-up slack.
STOP_WITHIN_S = 12.0

START = (0.0, 5.0, 2.0)
DEST = (2.0, 5.0, 3.0)


@pytest.mark.parametrize("modulation", [None, "pilot"], ids=["default-nrz", "pilot"])
async def test_a_flying_drone_streams_a_file_that_decodes_back(
    uno: SimulatedUno, mosquitto: MosquittoBroker, tmp_path: Path, modulation: str | None
) -> None:
    payload = b"status report from drone 1: all systems nominal. " * 2  # 100 bytes: 3 messages
    data = tmp_path / "report.txt"
    data.write_bytes(payload)
    chunks = [payload[i : i + 48] for i in range(0, len(payload), 48)]
    layout = PanelLayout()

    def decoded() -> tuple[list[bytes], object]:
        # A camera at two samples per symbol (the NRZ receiver needs them), or one for pilot;
        # the panels show all-off from the firmware's boot frame until the first message.
        if modulation is None:
            nrz = NrzDemodulator(layout, keying=Keying.OOK, samples_per_symbol=2)
            return nrz.feed(camera_samples(uno.frames(), per_symbol=2)), nrz.stats
        demod = Demodulator(layout, keying=Keying.OOK, samples_per_symbol=1)
        return demod.feed(camera_samples(uno.frames(), per_symbol=1)), demod.stats

    options = ["--led-port", uno.port, "--led-data", str(data)]
    if modulation is not None:
        options += ["--led-modulation", modulation]
    async with Field(mosquitto, tmp_path, [START], backend="builtin") as field:
        # Holds until stopped: the test stops it once it has arrived and the panels have shown
        # the whole file (on a loaded machine the emulated UNO runs slower than a real one;
        # NRZ shows the file before the drone arrives, the pilot modulation after).
        runner = await field.start_runner(1, DEST, *options)
        deadline = asyncio.get_running_loop().time() + 150
        # Decoded in a thread: the whole recording is decoded again each time (0.8 s of CPU
        # after a minute under load), and in this event loop it stalled the built-in vehicle
        # next to it; the runner then saw no fresh position, hovered, and after 3 s ended
        # with exit 8 (1 run in 3 failed so).
        got, stats = await asyncio.to_thread(decoded)
        while (
            got[:3] != chunks or "arrived at" not in runner.output()
        ) and asyncio.get_running_loop().time() < deadline:
            assert runner.process.returncode is None, runner.output()
            await asyncio.sleep(1.0)
            got, stats = await asyncio.to_thread(decoded)
        runner.signal(signal.SIGINT)
        # Ctrl-C ends the runner within a bound whatever the LED controller does (issue 10,
        # finding 7: it sometimes never exited), out of offboard into HOLD.
        stopped = asyncio.get_running_loop().time()
        code = await runner.wait(60)
        assert asyncio.get_running_loop().time() - stopped < STOP_WITHIN_S, runner.output()
        assert code == 0, runner.output()
        assert await field.mode_reported(1, "HOLD", MODE_REPORTED_S) == "HOLD"
        assert distance(field.position(1), DEST) < AT_DESTINATION_M
    assert got[:3] == chunks, stats
    led = runner.summary()["led"]
    assert led["errors"] == 0 and led["messages"] >= 3, led
    assert led["modulation"] == (modulation or "nrz"), led
    frames = uno.frames()
    assert frames and not uno.lost_bytes()
    assert all(not f.violations for f in frames)


async def test_a_missing_led_controller_never_stops_the_flight(
    mosquitto: MosquittoBroker, tmp_path: Path
) -> None:
    async with Field(mosquitto, tmp_path, [START], backend="builtin") as field:
        runner = await field.start_runner(
            1, DEST, "--hold-for", "1", "--led-port", str(tmp_path / "no-such-port")
        )
        code = await runner.wait(90)
        assert code == 0, runner.output()
        assert distance(field.position(1), DEST) < AT_DESTINATION_M
    led = runner.summary()["led"]
    assert led["messages"] == 0 and led["errors"] >= 1 and "no-such-port" in led["last_error"]
