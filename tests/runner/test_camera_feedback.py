"""The runner uses the camera (issue 11): ``MissionRunner`` on a ``VirtualVehicle`` whose GNSS is
biased (sitl.gnss in the vehicle model, its ground truth true), the camera's measurements of
the vehicle's truth published on the virtual bus as the edge server publishes them, judged on
the truth: where the shared position puts the drone in the image, and what it shares as sigma.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

import numpy as np
import pytest

from flight import DroneState, Mode
from flight._state import CameraMeasurement, Vec3
from flight._wire import encode_measurement, measurement_topic
from flight.bus import VirtualBus, VirtualStateBus
from flight.camera import Camera
from flight.overlap import separation_matrix
from flight.planner import PlannerParams
from flight.runner import ExitCode, MissionRunner, Outcome, RunnerConfig, flight_params
from flight.supervisor import Phase
from flight.vehicle import VirtualVehicle
from sitl import Geodetic
from sitl.gnss import GnssErrorModel
from tests.runner.test_mission import FRAME, START, _config

PREFIX = "vlc/default"
RECEIVER = GnssErrorModel.from_bias(1.0, smoothing_s=1.0)
SPEED = 2.0


def _biased_vehicle() -> VirtualVehicle:
    lat, lon, alt = FRAME.ground_below(START, 488.0)
    return VirtualVehicle(Geodetic(lat, lon, alt), speed=SPEED, gnss=RECEIVER)


def _truth(vehicle: VirtualVehicle) -> Vec3:
    m = vehicle.model
    geo = m.to_geodetic(m.true_ned()[0])
    return FRAME.from_geodetic(geo.lat_deg, geo.lon_deg, geo.alt_amsl_m)


def _px(camera: Camera, p: Vec3) -> np.ndarray:
    return np.asarray(camera.to_pixels(camera.normalised(np.array(p))), dtype=np.float64)


@dataclass
class Shared:
    """Every state the runner shared, with the truth and the GNSS fix of that moment."""

    states: list[DroneState] = field(default_factory=list)
    truth: list[Vec3] = field(default_factory=list)
    gnss: list[Vec3] = field(default_factory=list)
    sources: list[str | None] = field(default_factory=list)
    at: list[float] = field(default_factory=list)

    def image_error_px(self, camera: Camera, k: int, which: str = "shared") -> float:
        p = self.states[k].position if which == "shared" else self.gnss[k]
        return float(np.hypot(*(_px(camera, p) - _px(camera, self.truth[k]))))


class Camera_:
    """The edge server: every 50 ms (real time) a measurement of the vehicle's true position,
    1 px of noise per axis, stamped with the frame's time on the drones' clock."""

    def __init__(self, hub: VirtualBus, vehicle: VirtualVehicle, camera: Camera) -> None:
        self.hub, self.vehicle, self.camera = hub, vehicle, camera
        self.rng = np.random.default_rng(11)
        self.on = asyncio.Event()
        self.on.set()
        self.frame = 0

    async def run(self) -> None:
        while True:
            await asyncio.sleep(0.05)
            fix = self.vehicle.position
            if not self.on.is_set() or fix is None:
                continue
            # The truth of the vehicle's last step, stamped with that step's time.
            stamp = time.time() - (time.monotonic() - fix.stamp)
            centre, radius = self.camera.project(np.array(_truth(self.vehicle)), 0.12)
            noise = self.rng.normal(0.0, 1.0, 2)
            self.frame += 1
            m = CameraMeasurement(
                1, "cam0", self.frame, stamp,
                (float(centre[0] + noise[0]), float(centre[1] + noise[1])),
                (float(2 * radius), float(2 * radius)), 1.0,
            )  # fmt: skip
            self.hub.inject(measurement_topic(PREFIX, 1), encode_measurement(m))


@contextlib.asynccontextmanager
async def filming(cam: Camera_) -> AsyncIterator[Camera_]:
    task = asyncio.create_task(cam.run())
    try:
        yield cam
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def _recording(runner: MissionRunner, vehicle: VirtualVehicle, shared: Shared) -> None:
    publish = runner.bus.publish

    async def recorded(state: DroneState) -> None:
        # Nothing yields between the runner's reading of the fix and this call, so the
        # vehicle's model is still at that fix's instant.
        shared.states.append(state)
        shared.truth.append(_truth(vehicle))
        shared.gnss.append(runner._fixes[-1].position if runner._fixes else state.position)
        shared.sources.append(None if runner.estimate is None else runner.estimate.source)
        shared.at.append(time.monotonic())
        await publish(state)

    runner.bus.publish = recorded  # type: ignore[method-assign]


def _feedback_config(**changes: object) -> RunnerConfig:
    base: dict[str, object] = {
        "receiver": RECEIVER, "camera_feedback": True, "hold_for_s": 1.0,
        "params": flight_params(PlannerParams(), 20.0),
    }  # fmt: skip
    base.update(changes)
    return _config(**base)


async def _start(config: RunnerConfig, vehicle: VirtualVehicle, hub: VirtualBus
                 ) -> tuple[MissionRunner, Shared, Camera_]:  # fmt: skip
    notes: list[str] = []
    runner = MissionRunner(config, vehicle, VirtualStateBus(hub, 1), say=notes.append)
    runner.notes = notes  # type: ignore[attr-defined]
    shared = Shared()
    _recording(runner, vehicle, shared)
    return runner, shared, Camera_(hub, vehicle, runner.camera)


@pytest.mark.parametrize("frames", [10, 1])  # the latest 10 at once (default), the latest alone
async def test_the_camera_corrects_the_shared_position_and_its_sigma_on_the_truth(
    frames: int,
) -> None:
    vehicle = _biased_vehicle()
    hub = VirtualBus()
    runner, shared, cam = await _start(_feedback_config(camera_frames=frames), vehicle, hub)
    async with filming(cam):
        outcome = await asyncio.wait_for(runner.run(asyncio.Event()), 90.0)
    assert outcome.code == ExitCode.OK, outcome.message
    fused = [k for k, s in enumerate(shared.sources) if s == "camera"]
    assert len(fused) > 0.9 * len(shared.states), (len(fused), len(shared.states))
    errors = [shared.image_error_px(runner.camera, k) for k in fused]
    gnss_errors = [shared.image_error_px(runner.camera, k, "gnss") for k in fused]
    # GNSS alone puts the drone tens of pixels off its true image (a 1 m bias at 5 m); the
    # fused position is within the camera's noise of it.
    assert float(np.median(gnss_errors)) > 20.0, float(np.median(gnss_errors))
    assert float(np.median(errors)) < 2.0, float(np.median(errors))
    # The tail: the camera's 3-sigma noise, and on a loaded machine a stalled step of the
    # vehicle between the frame and the fix (seen: 7.5 px once at load average 30).
    assert float(np.percentile(errors, 95)) < 4.0, float(np.percentile(errors, 95))
    assert max(errors) < 12.0, max(errors)
    # The shared sigma is the camera's at the drone's depth (1 px at 5 m: 1 cm) plus the
    # drift over the measurement's age, not the receiver's metre.
    sigmas = [shared.states[k].sigma_h_m for k in fused]
    assert max(sigmas) < 0.05, max(sigmas)
    assert runner.measurements is not None and runner.measurements.stats.dropped == 0
    assert runner.camera_ticks == len(fused)


async def test_without_measurements_it_shares_gnss_and_its_sigma_and_holds_until_they_return(
) -> None:  # fmt: skip
    # A 1 m sigma widens the drone's area by 3 sigma: far beyond what its position allows
    # (max_uncertainty_px), so on GNSS alone it hovers, saying why; once the camera's
    # measurements come back it flies on and arrives.
    vehicle = _biased_vehicle()
    hub = VirtualBus()
    dest = (3.0, 6.0, 3.0)
    runner, shared, cam = await _start(_feedback_config(destination=dest), vehicle, hub)
    async with filming(cam):
        task = asyncio.create_task(runner.run(asyncio.Event()))
        async with asyncio.timeout(60.0):
            while runner.phase != Phase.FLY:
                await asyncio.sleep(0.02)
        await asyncio.sleep(0.3)  # under way, corrected by the camera
        assert runner.estimate is not None and runner.estimate.source == "camera"
        assert math.dist(_truth(vehicle), dest) > 1.5
        assert runner._camera_sees_us()  # its LEDs would send telemetry and the id by turns
        cam.on.clear()
        cut_at = time.monotonic()
        await asyncio.sleep(3.0)  # 6 simulated seconds without the camera (3 of its clock)
        # IDENTIFIED_FOR_S without a measurement: its LEDs would send the id alone.
        assert not runner._camera_sees_us()
        # The planner's stop is held by the vehicle's own position control, where the stop
        # began, not by velocity commands through the tracker: on PX4 SIH a drone held so for
        # 200 s wandered 2 to 3 m.
        setpoint = vehicle.model.setpoint
        assert setpoint is not None and setpoint.position is not None, setpoint
        cam.on.set()
        outcome = await asyncio.wait_for(task, 90.0)
    assert outcome.code == ExitCode.OK, outcome.message
    max_age = runner.config.camera_max_age_s
    # From max_age (the drones' clock, real time; plus a frame and a tick) after the cut:
    # GNSS alone.
    late = [k for k, t in enumerate(shared.at) if cut_at + max_age + 0.15 < t < cut_at + 3.0]
    assert late
    for k in late:
        assert shared.sources[k] == "gnss", k
        assert shared.states[k].sigma_h_m == RECEIVER.sigma_h_m
        assert shared.states[k].position == shared.gnss[k]
    # ...and the drone stopped: it did not fly on into the unknown (at cruise speed it would
    # have flown 2 m in these 2 simulated seconds; what is left is the braking's slow tail
    # and the GNSS bias's wander, which the vehicle's hold follows).
    held = [shared.truth[k] for k in late if shared.at[k] > shared.at[late[0]] + 1.0]
    assert len(held) > 10
    assert max(math.dist(p, held[0]) for p in held) < 0.5
    notes = runner.notes  # type: ignore[attr-defined]
    assert any("GNSS alone" in n and "old" in n for n in notes), notes
    # After the camera is back it is corrected again and arrives (the last state, shared as
    # the runner ends, is GNSS's: test_the_last_state_...).
    assert shared.sources[-2] == "camera"


async def test_malformed_measurements_are_dropped_and_counted_and_the_flight_goes_on() -> None:
    vehicle = _biased_vehicle()
    hub = VirtualBus()
    runner, shared, cam = await _start(_feedback_config(), vehicle, hub)
    topic = measurement_topic(PREFIX, 1)
    good = CameraMeasurement(1, "cam0", 1, time.time(), (320.0, 240.0), (10.0, 10.0), 1.0)
    of_another = encode_measurement(CameraMeasurement(2, "cam0", 1, time.time(), (320.0, 240.0),
                                                      (10.0, 10.0), 1.0))  # fmt: skip
    bad = [
        b"not json",
        b'{"v":2,"kind":"measurement","id":1}',
        encode_measurement(good).replace(b'"sigma_px":1.0', b'"sigma_px":NaN'),
        b"x" * 5000,
        of_another,
    ]

    async def spoil() -> None:
        while True:
            await asyncio.sleep(0.1)
            for payload in bad:
                hub.inject(topic, payload)
            # Another drone's measurements are not this runner's business: not even received.
            hub.inject(measurement_topic(PREFIX, 2), of_another)

    async with filming(cam):
        spoiler = asyncio.create_task(spoil())
        try:
            outcome = await asyncio.wait_for(runner.run(asyncio.Event()), 90.0)
        finally:
            spoiler.cancel()
    assert outcome.code == ExitCode.OK, outcome.message
    assert runner.measurements is not None
    stats = runner.measurements.stats
    # Each round is injected at once, so a round is counted whole or not at all.
    rounds = stats.dropped_id_mismatch
    assert rounds > 10
    assert stats.dropped_malformed == 2 * rounds, stats
    assert stats.dropped_non_finite == rounds, stats
    assert stats.dropped_oversized == rounds, stats
    assert stats.dropped == 5 * rounds, stats
    fused = [k for k, s in enumerate(shared.sources) if s == "camera"]
    assert len(fused) > 0.9 * len(shared.states)
    errors = [shared.image_error_px(runner.camera, k) for k in fused]
    assert float(np.median(errors)) < 2.0


async def test_camera_feedback_without_a_receiver_model_is_refused_naming_what_is_needed(
) -> None:  # fmt: skip
    try:
        _config(camera_feedback=True).validate()
    except ValueError as exc:
        assert "receiver" in str(exc) and "--gnss-sigma" in str(exc)
    else:
        raise AssertionError("camera feedback without a receiver model was accepted")


@pytest.mark.parametrize("frames", [0, 101, 2.5, True])
async def test_a_camera_frame_count_out_of_range_is_refused_naming_what_is_allowed(
    frames: object,
) -> None:
    with pytest.raises(ValueError, match="a whole number from 1 to 100"):
        _feedback_config(camera_frames=frames).validate()


async def test_without_camera_feedback_the_runner_shares_the_receiver_sigma_and_gnss() -> None:
    vehicle = _biased_vehicle()
    hub = VirtualBus()
    # A receiver of 2 cm: the widening stays within what the positions allow.
    receiver = GnssErrorModel.from_bias(0.02)
    runner, shared, _ = await _start(_config(receiver=receiver), vehicle, hub)
    outcome: Outcome = await asyncio.wait_for(runner.run(asyncio.Event()), 90.0)
    assert outcome.code == ExitCode.OK, outcome.message
    assert shared.states and all(s.sigma_h_m == receiver.sigma_h_m for s in shared.states)
    assert all(s.sigma_v_m == receiver.sigma_v_m for s in shared.states)
    assert runner.measurements is None and runner.estimate is None


async def test_an_injected_gnss_error_is_what_the_camera_corrects_on_a_vehicle_without_one(
) -> None:  # fmt: skip
    # PX4 SIH's GNSS has white noise only; on it a SITL flight adds the receiver's bias in
    # the runner (--inject-gnss-error): the fixes the runner uses are off the truth by about
    # the bias, the vehicle and its truth are not, and the camera corrects it as it corrects
    # the stand-in's biased receiver.
    lat, lon, alt = FRAME.ground_below(START, 488.0)
    vehicle = VirtualVehicle(Geodetic(lat, lon, alt), speed=SPEED)  # a perfect receiver
    hub = VirtualBus()
    config = _feedback_config(injected_gnss_error=RECEIVER)
    runner, shared, cam = await _start(config, vehicle, hub)
    async with filming(cam):
        outcome = await asyncio.wait_for(runner.run(asyncio.Event()), 90.0)
    assert outcome.code == ExitCode.OK, outcome.message
    fused = [k for k, s in enumerate(shared.sources) if s == "camera"]
    assert len(fused) > 0.9 * len(shared.states), (len(fused), len(shared.states))
    gnss_off = [math.dist(shared.gnss[k], shared.truth[k]) for k in fused]
    assert float(np.median(gnss_off)) > 0.3, float(np.median(gnss_off))  # drone 1's bias
    # It wanders slowly, as a receiver's bias does, not from fix to fix.
    off = [np.subtract(shared.gnss[k], shared.truth[k]) for k in fused]
    steps = [math.dist(a, b) for a, b in zip(off, off[1:], strict=False)]
    assert float(np.median(steps)) < 0.05, float(np.median(steps))
    errors = [shared.image_error_px(runner.camera, k) for k in fused]
    assert float(np.median(errors)) < 2.0, float(np.median(errors))


# -- peers that stopped talking ----------------------------------------------------------------


class _Filmed:
    """The camera's measurements of a hovering drone that says nothing (its runner ended),
    every 50 ms, 1 px of noise, stamped now."""

    def __init__(self, hub: VirtualBus, camera: Camera, drone_id: int, truth: Vec3) -> None:
        self.hub, self.camera, self.drone_id, self.truth = hub, camera, drone_id, truth
        self.rng = np.random.default_rng(5)

    async def run(self) -> None:
        frame = 0
        while True:
            await asyncio.sleep(0.05)
            centre, radius = self.camera.project(np.array(self.truth), 0.12)
            noise = self.rng.normal(0.0, 1.0, 2)
            frame += 1
            m = CameraMeasurement(
                self.drone_id, "cam0", frame, time.time(),
                (float(centre[0] + noise[0]), float(centre[1] + noise[1])),
                (float(2 * radius), float(2 * radius)), 1.0,
            )  # fmt: skip
            self.hub.inject(measurement_topic(PREFIX, self.drone_id), encode_measurement(m))


async def test_a_silent_holding_peer_is_flown_around_where_the_camera_sees_it() -> None:
    # Drone 2's runner ended 30 s ago, sharing a camera-corrected position with 1 cm of sigma
    # (what runners shared before they shared GNSS's as their last word). Its vehicle has
    # since held on its GNSS, whose bias wandered: it truly hovers 2.5 m aside, on drone 1's
    # straight path, and the camera sees it there. Drone 1 flies around the truth.
    from flight._wire import encode_state, encode_status

    hub = VirtualBus(keep_retained=True)
    truth_2 = (1.25, 5.0, 2.5)
    said_2 = (3.75, 5.0, 2.5)
    stamp = time.time() - 30.0
    last = DroneState(2, 900, stamp, said_2, (0.0, 0.0, 0.0), said_2, Mode.ARRIVED,
                      sigma_h_m=0.01, sigma_v_m=0.01)  # fmt: skip
    hub.inject(f"{PREFIX}/drones/2/state", encode_state(last, "old2"), retain=True)
    hub.inject(f"{PREFIX}/drones/2/status", encode_status(2, "old2", stamp + 0.1, online=False),
               retain=True)  # fmt: skip
    vehicle = _biased_vehicle()
    runner, shared, cam = await _start(_feedback_config(), vehicle, hub)
    filmed = _Filmed(hub, runner.camera, 2, truth_2)
    film_2 = asyncio.create_task(filmed.run())
    try:
        async with filming(cam):
            outcome = await asyncio.wait_for(runner.run(asyncio.Event()), 90.0)
    finally:
        film_2.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await film_2
    assert outcome.code == ExitCode.OK, outcome.message
    flown = [p for p, s in zip(shared.truth, shared.states, strict=True)
             if s.mode in (Mode.CRUISE, Mode.DETOUR, Mode.WAIT, Mode.HOLD)]  # fmt: skip
    assert len(flown) > 20
    gaps = [float(separation_matrix(np.array([p, truth_2]), runner.camera, 0.12, 0.0)[0, 1])
            for p in flown]  # fmt: skip
    notes = runner.notes  # type: ignore[attr-defined]
    assert min(gaps) > 0.0, (min(gaps), notes, runner.camera_placed)
    assert any("drone 2 (holding) placed by the camera" in n for n in notes), notes
    assert runner.camera_placed == [2]
    assert runner.measurements is not None and runner.measurements.stats.dropped == 0
