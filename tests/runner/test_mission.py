"""The mission runner in-process: ``MissionRunner`` on a ``VirtualVehicle`` and the virtual bus.

The vehicle is the built-in simulator's model (PX4's rules, exact: no noise), stepped faster
than real time; what is judged is the model's ground truth, never what the runner believes.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator

import pytest

from flight.bus import VirtualBus, VirtualStateBus
from flight.camera import Camera
from flight.frames import CameraFrame
from flight.planner import PlannerParams
from flight.runner import (
    FLIGHT_APPROACH,
    SETTLE_SPEED_MPS,
    ExitCode,
    MissionRunner,
    Outcome,
    RunnerConfig,
    flight_params,
)
from flight.scenario import GeodeticPose
from flight.vehicle import VirtualVehicle
from sitl import Geodetic, NoiseSpec

POSE = GeodeticPose(47.397742, 8.545594, 489.0, heading_deg=30.0)
FRAME = CameraFrame(POSE)
CAMERA = Camera.simulation()
START = (0.0, 5.0, 2.0)
DEST = (2.5, 5.0, 3.0)
SPEED = 4.0  # simulated seconds per real second


def _vehicle(**params: float) -> VirtualVehicle:
    lat, lon, alt = FRAME.ground_below(START, 488.0)
    return VirtualVehicle(Geodetic(lat, lon, alt), speed=SPEED, params=params or None)


def _config(**changes: object) -> RunnerConfig:
    base: dict[str, object] = {
        "drone_id": 1,
        "destination": DEST,
        "camera": CAMERA,
        "pose": POSE,
        "params": flight_params(PlannerParams(), 20.0),
        "takeoff_alt_m": 3.0,
        "hold_for_s": 0.5,
    }
    base.update(changes)
    return RunnerConfig(**base)  # type: ignore[arg-type]


class Truth:
    """The vehicle's true camera-frame position and speed, sampled every 20 ms (real time)."""

    def __init__(self, vehicle: VirtualVehicle) -> None:
        self.vehicle = vehicle
        self.samples: list[tuple[tuple[float, float, float], float, bool, bool]] = []
        self.times: list[float] = []
        """``time.monotonic()`` of each sample."""
        self.modes: list[str] = []
        """The vehicle's flight mode at each sample."""

    def now(self) -> tuple[tuple[float, float, float], float]:
        m = self.vehicle.model
        pos, vel = m.true_ned()
        geo = m.to_geodetic(pos)
        cam = FRAME.from_geodetic(geo.lat_deg, geo.lon_deg, geo.alt_amsl_m)
        return cam, math.sqrt(vel.n**2 + vel.e**2 + vel.d**2)

    async def run(self) -> None:
        while True:
            cam, speed = self.now()
            m = self.vehicle.model
            self.samples.append((cam, speed, m.in_air, m.armed))
            self.times.append(time.monotonic())
            self.modes.append(self.vehicle.flight_mode)
            await asyncio.sleep(0.02)


@contextlib.asynccontextmanager
async def flying(vehicle: VirtualVehicle) -> AsyncIterator[Truth]:
    truth = Truth(vehicle)
    task = asyncio.create_task(truth.run())
    try:
        yield truth
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def _fly(config: RunnerConfig, vehicle: VirtualVehicle) -> Outcome:
    bus = VirtualStateBus(VirtualBus(), config.drone_id)
    runner = MissionRunner(config, vehicle, bus)
    return await asyncio.wait_for(runner.run(asyncio.Event()), 60.0)


async def test_it_enters_the_arrival_tolerance_at_a_walking_pace_and_holds_there() -> None:
    vehicle = _vehicle()
    async with flying(vehicle) as truth:
        outcome = await _fly(_config(hold_for_s=2.0), vehicle)
    assert outcome.code == ExitCode.OK, outcome.message
    tol = flight_params(PlannerParams(), 20.0).arrival_tolerance_m
    inside = [s for s in truth.samples if math.dist(s[0], DEST) <= tol]
    assert inside, "never came within the arrival tolerance"
    # The first moment inside the tolerance, at the vehicle's true speed.
    assert inside[0][1] <= FLIGHT_APPROACH["arrival_speed_mps"], inside[0]
    # It cruised on the way (the slowdown is near the end only) and never overshot.
    # PX4 SIH flew 0.83 m/s when told 1 by velocity; on this 2.7 m flight, PX4's loop on
    # the moving point (its 0.6 s lag, the vehicle's 1.9 s rise) reaches about 0.67 m/s
    # before the approach (0.8/s times the distance left) slows it: more than a crawl.
    assert max(s[1] for s in truth.samples) > 0.6
    dest_dist = [math.dist(s[0], DEST) for s in truth.samples]
    first_in = dest_dist.index(min(d for d in dest_dist if d <= tol))
    assert max(dest_dist[first_in:]) <= tol, max(dest_dist[first_in:])
    assert vehicle.flight_mode == "HOLD" and vehicle.in_air


async def test_landed_is_reported_only_on_the_ground_and_disarmed() -> None:
    vehicle = _vehicle()
    async with flying(vehicle) as truth:
        outcome = await _fly(_config(on_arrival="land"), vehicle)
        # At the very moment the runner says "landed", the vehicle is landed and disarmed.
        landed_now = (vehicle.model.in_air, vehicle.model.armed)
    assert outcome.code == ExitCode.OK, outcome.message
    assert "landed: on the ground, disarmed" in outcome.message
    assert landed_now == (False, False)
    touchdown = truth.samples[-1][0]
    # x and y: below the destination, within the arrival tolerance where LAND began.
    tol = flight_params(PlannerParams(), 20.0).arrival_tolerance_m
    assert math.dist(touchdown[:2], DEST[:2]) < tol
    # PX4's own HOLD over the destination comes between the offboard hold and the LAND, as in
    # PX4's own landing after a reposition (its LAND then starts from the hold's state).
    changes = [m for k, m in enumerate(truth.modes) if k == 0 or m != truth.modes[k - 1]]
    # (After the touchdown and the disarm the vehicle may report HOLD again.)
    last_offboard = len(changes) - 1 - changes[::-1].index("OFFBOARD")
    assert changes[last_offboard : last_offboard + 3] == ["OFFBOARD", "HOLD", "LAND"], changes


async def test_a_vehicle_that_never_disarms_after_landing_ends_with_the_land_timeout_code() -> None:
    # COM_DISARM_LAND < 0: PX4 does not disarm by itself after touching down.
    vehicle = _vehicle(COM_DISARM_LAND=-1.0)
    async with flying(vehicle):
        outcome = await _fly(_config(on_arrival="land", land_timeout_s=4.0), vehicle)
    assert outcome.code == ExitCode.LAND_TIMEOUT, outcome.message
    assert "on the ground and disarmed within 4 s" in outcome.message
    assert not outcome.arrived or outcome.code != ExitCode.OK


@pytest.mark.parametrize("gain", [0.0, 2.0])
def test_flight_params_fill_in_the_approach_only_where_the_scenario_sets_none(gain: float) -> None:
    flown = flight_params(PlannerParams(approach_gain_per_s=gain), 20.0)
    want = gain if gain else FLIGHT_APPROACH["approach_gain_per_s"]
    assert flown.approach_gain_per_s == want
    assert flown.arrival_speed_mps == FLIGHT_APPROACH["arrival_speed_mps"]


async def test_before_arming_the_runner_makes_an_offboard_loss_a_position_hold() -> None:
    # PX4's default (Position mode) falls back to Descend without RC, which drifts as it lands.
    vehicle = _vehicle()
    assert vehicle.model.params["COM_OBL_RC_ACT"] == 0
    async with flying(vehicle):
        outcome = await _fly(_config(hold_for_s=0.1), vehicle)
    assert outcome.code == ExitCode.OK, outcome.message
    assert vehicle.model.params["COM_OBL_RC_ACT"] == 5


@pytest.mark.parametrize("seed", [0, 3])
async def test_a_drone_stopped_while_holding_is_left_in_hold_at_a_moment_it_is_slow(
    seed: int,
) -> None:
    # Seen on PX4 (flight demo, session 13): three runners holding until stopped were sent
    # SIGTERM and handed over to HOLD at once, one of them 0.56 m off its destination
    # mid-sway; PX4's HOLD kept that and more (1.1 m on the truth). Stopped the moment it
    # arrives (0.24 to 0.28 m/s on these seeds, as above), it waits for a slow moment first.
    from flight.supervisor import Phase

    lat, lon, alt = FRAME.ground_below(START, 488.0)
    vehicle = VirtualVehicle(Geodetic(lat, lon, alt), speed=SPEED, noise=NoiseSpec(), seed=seed)
    config = _config(hold_for_s=None)
    runner = MissionRunner(config, vehicle, VirtualStateBus(VirtualBus(), config.drone_id))
    stop = asyncio.Event()

    async def stop_once_holding() -> None:
        while runner._phase != Phase.HOLD:
            await asyncio.sleep(0.005)
        stop.set()

    async with flying(vehicle) as truth:
        stopper = asyncio.create_task(stop_once_holding())
        outcome = await asyncio.wait_for(runner.run(stop), 60.0)
        await stopper
    assert outcome.code == ExitCode.OK, outcome.message
    assert "held until stopped" in outcome.message
    assert vehicle.flight_mode == "HOLD" and vehicle.in_air
    handover = max(k for k, m in enumerate(truth.modes) if m == "OFFBOARD")
    at, speed = truth.samples[handover][0], truth.samples[handover][1]
    tol = flight_params(PlannerParams(), 20.0).arrival_tolerance_m
    assert math.dist(at, DEST) <= tol + 0.3, (at, math.dist(at, DEST))  # as above
    assert speed <= SETTLE_SPEED_MPS + 0.05, speed


@pytest.mark.parametrize("seed", [0, 3])
async def test_a_drone_is_left_in_hold_at_a_moment_it_is_slow_at_its_destination(seed: int) -> None:
    # PX4's HOLD holds wherever the vehicle is when it takes over, braking from where it was
    # going. With PX4's recorded hold sway and estimator error (the stand-in's calibrated
    # noise), a drone handed over the moment it arrived (no hold time) moved at 0.24 to
    # 0.28 m/s on these seeds; the runner waits for a moment it is within the tolerance and
    # below the settling speed on its own estimate (0.10 and 0.05 m/s then, on the truth).
    lat, lon, alt = FRAME.ground_below(START, 488.0)
    vehicle = VirtualVehicle(Geodetic(lat, lon, alt), speed=SPEED, noise=NoiseSpec(), seed=seed)
    async with flying(vehicle) as truth:
        outcome = await _fly(_config(hold_for_s=0.0), vehicle)
    assert outcome.code == ExitCode.OK, outcome.message
    assert vehicle.flight_mode == "HOLD" and vehicle.in_air
    handover = max(k for k, m in enumerate(truth.modes) if m == "OFFBOARD")
    at, speed = truth.samples[handover][0], truth.samples[handover][1]
    tol = flight_params(PlannerParams(), 20.0).arrival_tolerance_m
    # On the truth: the tolerance is on the estimate, off the truth by up to about 0.3 m
    # (three sigma of the stand-in's drift and fast error), and the speed within what a
    # truth sample (20 ms) and the estimate's error (0.05 m/s) add.
    assert math.dist(at, DEST) <= tol + 0.3, (at, math.dist(at, DEST))
    assert speed <= SETTLE_SPEED_MPS + 0.05, speed
