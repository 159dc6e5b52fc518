"""On the wire, sniffed with pymavlink between the runner and its vehicle: the offboard setpoint
stream arrives at the rate asked (at least 90 % of it) with no gap over three control periods."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.flight_sitl._harness import Field, MavlinkTap
from tests.mqtt_broker import MosquittoBroker

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("rate_hz", [20.0, 40.0])
async def test_setpoints_arrive_at_the_requested_rate(
    mosquitto: MosquittoBroker, tmp_path: Path, rate_hz: float, backend: str
) -> None:
    async with Field(mosquitto, tmp_path, [(-2.5, 5.0, 2.0)], backend=backend) as field:
        spec = field.specs[0]
        tap = await MavlinkTap.open(spec.remote_port, ("127.0.0.1", spec.local_port))
        try:
            runner = await field.start_runner(
                1, (2.5, 5.0, 2.5), "--hold-for", "0.5", "--rate", f"{rate_hz:g}",
                connect=tap.runner_url,
            )  # fmt: skip
            assert await runner.wait(90) == 0, runner.output()
        finally:
            tap.close()
        fly = [t["mono"] for t in runner.ticks() if t["phase"] == "fly"]
        assert len(fly) > 3 * rate_hz, len(fly)  # at least 3 s of planned flight
        t0, t1 = fly[0], fly[-1]
        # The runner's setpoints while it flew the planner (its clock is ours: CLOCK_MONOTONIC
        # is system-wide): a moving point with its velocity (flight.tracking.ReferencePoint:
        # position and velocity both set), and position alone where it stopped.
        flown = [(t, m) for t, m in tap.setpoints if t0 <= t <= t1]
        # Until the first tick's setpoint is on the wire, MAVSDK may still repeat the zero
        # velocity that started offboard (velocity alone: PX4 asks for a setpoint stream before
        # the switch); seen once on PX4 in session 7. From then on every velocity has its point.
        first = next((k for k, (_, m) in enumerate(flown) if m.type_mask & 0b111 == 0), 0)
        moving = [m for _, m in flown[first:] if (m.type_mask & 0b111000) == 0]
        assert len(moving) > 2, "no position-velocity setpoint seen on the wire"
        assert all(m.type_mask & 0b111 == 0 for m in moving), "a velocity without its point"
        period = 1.0 / rate_hz
        # Everything that reached the vehicle: what PX4's offboard watchdog sees.
        times = np.array([t for t, _ in flown])
        _check(times, rate_hz, period, "all setpoints")
        # MAVSDK also repeats the last setpoint by itself, at 20 Hz when nothing new came, so
        # at 20 Hz the wire alone cannot tell the runner's ticks from MAVSDK's repeats: the
        # runner's own tick times (its log) must keep the rate too. At 40 Hz the wire is proof
        # enough: MAVSDK's repeats alone would give 20 Hz.
        _check(np.array(fly), rate_hz, period, "the runner's control ticks")


def _check(times: np.ndarray, rate_hz: float, period: float, what: str) -> None:
    achieved = (times.size - 1) / (times[-1] - times[0])
    gaps = np.diff(times)
    print(
        f"\n{what} at {rate_hz:g} Hz asked: {achieved:.1f} Hz achieved, largest gap "
        f"{gaps.max() * 1e3:.0f} ms, p99 {np.percentile(gaps, 99) * 1e3:.0f} ms, {times.size} seen"
    )
    assert achieved >= 0.9 * rate_hz, (what, achieved)
    assert gaps.max() <= 3 * period, (what, gaps.max())
