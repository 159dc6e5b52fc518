"""Issue 10's faults, in-process: ``MissionRunner`` on a ``VirtualVehicle`` and the virtual bus,
a fault injected, the outcome judged on the vehicle model's ground truth (tests/runner/
test_mission.py has the harness). Each test names the finding it covers."""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any

import numpy as np
import pytest

from flight import DroneState, Mode
from flight._wire import CameraPoseMessage, camera_topic, encode_camera_pose, encode_status
from flight.bus import VirtualBus, VirtualStateBus
from flight.overlap import overlap_matrix
from flight.runner import ExitCode, MissionRunner, Outcome, RunnerConfig
from flight.supervisor import takeoff_clearances
from flight.vehicle import NedVector, VirtualVehicle
from flight.vehicle._virtual import VirtualVehicle as _VV
from sitl import FlightMode, Geodetic
from tests.flight_sitl._tolerances import STILL_HOVERING_M
from tests.runner.test_mission import CAMERA, DEST, FRAME, POSE, START, _config, flying

PREFIX = "vlc/default"


def _vehicle_at(start: tuple[float, float, float], **kw: Any) -> VirtualVehicle:
    lat, lon, alt = FRAME.ground_below(start, 488.0)
    return VirtualVehicle(Geodetic(lat, lon, alt), **{"speed": 4.0, **kw})


async def _run(
    config: RunnerConfig, vehicle: VirtualVehicle, hub: VirtualBus | None = None,
    timeout_s: float = 40.0, stop: asyncio.Event | None = None,
) -> tuple[Outcome, MissionRunner]:  # fmt: skip
    bus = VirtualStateBus(hub or VirtualBus(), config.drone_id)
    runner = MissionRunner(config, vehicle, bus)
    outcome = await asyncio.wait_for(runner.run(stop or asyncio.Event()), timeout_s)
    return outcome, runner


# -- finding 1: any error in the loop ends safe, at once ----------------------------------------


async def test_an_error_in_the_loop_stops_the_drone_at_once_and_ends_with_code_8() -> None:
    vehicle = _vehicle_at(START)
    fault: dict[str, float] = {}
    publish = _VV._publish

    def poisoned(self: _VV) -> None:
        publish(self)
        if self.model.mode == FlightMode.OFFBOARD and "at" not in fault:
            fault["at"] = time.monotonic()
        if "at" in fault and time.monotonic() - fault["at"] > 0.75:
            # A non-finite velocity sample (the example), at every update from now on.
            v = self.velocity_ned
            assert v is not None
            self.velocity_ned = NedVector(math.nan, v.east, v.down, v.stamp)

    vehicle._publish = poisoned.__get__(vehicle)  # type: ignore[method-assign]
    async with flying(vehicle) as truth:
        outcome, _ = await _run(_config(destination=(-3.5, 5.0, 3.0), hold_for_s=5.0), vehicle)
        await asyncio.sleep(1.0)  # 4 simulated seconds in HOLD
    assert outcome.code == ExitCode.VEHICLE_ERROR == 8, outcome.message
    assert "control loop failed" in outcome.message and "ValueError" in outcome.message
    assert "holding where it stopped" in outcome.message
    # Ground truth: it was moving, then stopped near where the fault came (it did not fly
    # on at cruise speed on the last setpoint), and it is left in HOLD in the air.
    assert vehicle.model.mode == FlightMode.HOLD and vehicle.model.in_air
    assert max(s[1] for s in truth.samples) > 0.4
    # From the fault on it moved no more than braking from cruise and PX4's hover sway (it
    # would have flown 5 simulated metres on the last setpoint in these 1.25 s).
    at_fault = next(k for k, t in enumerate(truth.times) if t >= fault["at"] + 0.75)
    assert math.dist(truth.samples[-1][0], truth.samples[at_fault][0]) < 1.0 + STILL_HOVERING_M
    # Stopped, not arrived (the destination 3.5 m away: it comes to rest about 1.7 m along, once
    # PX4's hold has braked and its slow creep died away; 2.5 m left it 0.93 m short).
    assert math.dist(truth.samples[-1][0], (-3.5, 5.0, 3.0)) > 1.0


async def test_a_stalled_loop_is_caught_by_the_watchdog() -> None:
    vehicle = _vehicle_at(START)
    hub = VirtualBus()
    bus = VirtualStateBus(hub, 1)
    real_publish = bus.publish
    stall = asyncio.Event()
    stalled_at: list[float] = []

    async def hanging_publish(state: DroneState) -> None:
        if vehicle.model.mode == FlightMode.OFFBOARD and vehicle.setpoints_sent > 10:
            stall.set()
            stalled_at.append(time.monotonic())
            await asyncio.sleep(3600)  # a call that never returns
        await real_publish(state)

    bus.publish = hanging_publish  # type: ignore[method-assign]
    config = _config(destination=(-2.5, 5.0, 3.0), hold_for_s=5.0)
    runner = MissionRunner(config, vehicle, bus)
    async with flying(vehicle) as truth:
        outcome = await asyncio.wait_for(runner.run(asyncio.Event()), 40.0)
        await asyncio.sleep(1.0)
    assert stall.is_set()
    assert outcome.code == ExitCode.VEHICLE_ERROR, outcome.message
    assert "stalled" in outcome.message
    assert vehicle.model.mode == FlightMode.HOLD and vehicle.model.in_air
    at_stall = next(k for k, t in enumerate(truth.times) if t >= stalled_at[0])
    assert math.dist(truth.samples[-1][0], truth.samples[at_stall][0]) < 1.0 + STILL_HOVERING_M
    assert math.dist(truth.samples[-1][0], (-2.5, 5.0, 3.0)) > 1.0


async def test_a_blocked_event_loop_gets_a_zero_setpoint_from_the_thread_watchdog() -> None:
    # A synchronous call that blocks the whole event loop for 0.6 s (12 periods): no asyncio
    # task can run, MAVSDK would resend the last setpoint; the watchdog thread zeroes it. A
    # stall shorter than watchdog_fail_s (1 s) is a hover: the mission then goes on. (Real
    # time: the virtual vehicle lives in the blocked loop too, and 0.6 s at 4x would be an
    # offboard loss to it.)
    vehicle = _vehicle_at(START, speed=1.0)
    bus = VirtualStateBus(VirtualBus(), 1)
    real_publish = bus.publish
    seen: list[object] = []

    async def blocking_publish(state: DroneState) -> None:
        if vehicle.model.mode == FlightMode.OFFBOARD and vehicle.setpoints_sent > 30 and not seen:
            time.sleep(0.6)
            seen.append(vehicle._stream)  # what the vehicle was left to fly, meanwhile
        await real_publish(state)

    bus.publish = blocking_publish  # type: ignore[method-assign]
    runner = MissionRunner(_config(destination=(-2.5, 5.0, 3.0), hold_for_s=0.5), vehicle, bus)
    outcome = await asyncio.wait_for(runner.run(asyncio.Event()), 40.0)
    assert seen and seen[0] is not None and seen[0][1] == (0.0, 0.0, 0.0), seen
    assert runner.stall_zeroes >= 1
    assert outcome.code == ExitCode.OK, outcome.message


# -- finding 2: leftover retained states --------------------------------------------------------


def _state_payload(drone_id: int, pos: tuple[float, float, float], mode: Mode, stamp: float,
                   session: str) -> bytes:  # fmt: skip
    from flight._wire import encode_state

    return encode_state(DroneState(drone_id, 5, stamp, pos, (0.0, 0.0, 0.0), pos, mode), session)


def _leave_behind(hub: VirtualBus, drone_id: int, pos: tuple[float, float, float], mode: Mode,
                  age_s: float) -> None:  # fmt: skip
    """What a drone that ended its mission leaves on the broker: its retained state and its
    offline status (goodbye), ``age_s`` old by its own clock."""
    stamp = time.time() - age_s
    session = f"old{drone_id}"
    hub.inject(f"{PREFIX}/drones/{drone_id}/state",
               _state_payload(drone_id, pos, mode, stamp, session), retain=True)  # fmt: skip
    status = encode_status(drone_id, session, stamp + 0.1, online=False)
    hub.inject(f"{PREFIX}/drones/{drone_id}/status", status, retain=True)


async def test_an_hour_old_leftover_state_is_ignored_and_counted() -> None:
    hub = VirtualBus(keep_retained=True)
    _leave_behind(hub, 9, (30.0, 20.0, 3.0), Mode.CRUISE, 3600.0)
    vehicle = _vehicle_at(START)
    outcome, runner = await _run(_config(drone_id=2, hold_for_s=0.5), vehicle, hub)
    assert outcome.code == ExitCode.OK, outcome.message
    assert runner.leftovers == {9}


async def test_a_drone_that_ended_holding_is_a_static_obstacle_not_a_freeze() -> None:
    # Drone 1 ended its mission with --on-arrival hold: it still hovers on drone 2's path.
    hub = VirtualBus(keep_retained=True)
    obstacle = (1.25, 5.0, 2.5)
    _leave_behind(hub, 1, obstacle, Mode.ARRIVED, 5.0)
    vehicle = _vehicle_at(START)
    async with flying(vehicle) as truth:
        outcome, runner = await _run(_config(drone_id=2, hold_for_s=0.5), vehicle, hub)
    assert outcome.code == ExitCode.OK, outcome.message
    assert runner.leftovers == set()
    # It flew around drone 1's image: no overlap on the truth, once up in the air.
    airborne = [s for s in truth.samples if s[2] and s[0][2] > START[2] - 0.3]
    pos = np.array([[*s[0]] for s in airborne])
    for p in pos:
        both = np.array([p, obstacle])
        assert not np.triu(overlap_matrix(both, CAMERA, 0.12, 0.0), 1).any(), p


# -- finding 3: the envelope --------------------------------------------------------------------


async def test_a_launch_point_behind_the_camera_is_refused_before_arming() -> None:
    vehicle = _vehicle_at((0.0, -3.0, 2.0))
    outcome, _ = await _run(_config(), vehicle)
    assert outcome.code == ExitCode.REFUSED, outcome.message
    assert "launch point" in outcome.message and "not in front of the camera" in outcome.message
    assert "y = -3.00 m" in outcome.message and "Not arming" in outcome.message
    assert not vehicle.model.armed


async def test_a_destination_outside_the_scenario_area_is_refused_before_arming() -> None:
    vehicle = _vehicle_at(START)
    area = ((-3.0, 3.0), (6.5, 12.5), (3.0, 7.0))
    outcome, _ = await _run(_config(area=area), vehicle)  # DEST y = 5: inside 6.5 - 2
    assert outcome.code == ExitCode.OK, outcome.message
    far = _vehicle_at(START)
    outcome, _ = await _run(_config(destination=(2.5, 5.0, 3.0), area=area, area_margin_m=0.5),
                            far)  # fmt: skip
    assert outcome.code == ExitCode.REFUSED, outcome.message
    assert "outside the scenario's area: y = 5.00 m, allowed [6, 13] m" in outcome.message
    assert not far.model.armed


async def test_no_command_leaves_the_fence_not_even_a_climb_without_end(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The planner gone mad: climb at 1 m/s for ever (what a drone at the camera plane did).
    import flight.runner
    from flight.planner import Command, Reason, Rule

    def climb(own: DroneState, *a: object, **k: object) -> tuple[Command, object]:
        return Command((0.0, 0.0, 1.0), Mode.DETOUR, Reason(Rule.STARTUP_OVERLAP)), a[3]

    monkeypatch.setattr("flight.planner.plan_step", climb)
    monkeypatch.setattr(flight.runner, "plan_step", climb, raising=False)  # where it was
    vehicle = _vehicle_at(START)
    stop = asyncio.Event()
    config = _config()  # the default ceiling: the mission's highest point plus 3 m
    bus = VirtualStateBus(VirtualBus(), 1)
    runner = MissionRunner(config, vehicle, bus)
    async with flying(vehicle) as truth:
        task = asyncio.create_task(runner.run(stop))
        await asyncio.sleep(8.0)  # 32 simulated seconds
        stop.set()
        outcome = await asyncio.wait_for(task, 20.0)
    assert outcome.code == ExitCode.INTERRUPTED, outcome.message
    ceiling = max(DEST[2], START[2]) + 3.0
    top = max(s[0][2] for s in truth.samples)
    assert top <= ceiling + 0.3, top
    assert top > ceiling - 0.5  # it did go up to it
    assert getattr(runner, "fence_ticks", 0) > 20


# -- finding 5: link loss -----------------------------------------------------------------------


@pytest.mark.parametrize("policy", ["land", "rtl"])
async def test_a_lost_broker_means_hover_then_the_link_loss_policy(policy: str) -> None:
    vehicle = _vehicle_at(START)
    hub = VirtualBus()
    config = _config(destination=(-2.5, 5.0, 3.0), link_loss=policy, link_loss_after_s=2.0,
                     hold_for_s=30.0, land_timeout_s=30.0)  # fmt: skip
    bus = VirtualStateBus(hub, 1)
    runner = MissionRunner(config, vehicle, bus)
    async with flying(vehicle):
        task = asyncio.create_task(runner.run(asyncio.Event()))
        while not (vehicle.model.mode == FlightMode.OFFBOARD and vehicle.setpoints_sent > 20):
            await asyncio.sleep(0.02)
        hub.stop_broker()
        outcome = await asyncio.wait_for(task, 40.0)
    assert outcome.code == ExitCode.LINK_LOST == 10, outcome.message
    assert "--link-loss" in outcome.message
    # Hovered first: within the first 1.5 s after the loss (0.4 s real), then the policy.
    assert runner.hover_ticks > 0
    if policy == "land":
        assert not vehicle.model.in_air and "landed" in outcome.message
    else:
        assert vehicle.model.mode == FlightMode.RETURN_TO_LAUNCH


# -- finding 6: inputs to safety ----------------------------------------------------------------


def test_safety_parameters_out_of_range_are_refused_naming_the_range() -> None:
    with pytest.raises(ValueError, match=r"peer_lost_after_s = 1e\+300 is out of range; allowed"):
        _config(peer_lost_after_s=1e300).validate()
    with pytest.raises(ValueError, match=r"link_loss_after_s = 0.1 is out of range"):
        _config(link_loss_after_s=0.1).validate()
    with pytest.raises(ValueError, match="drone id must be an integer from 1 to 255"):
        _config(drone_id=300).validate()


async def test_without_a_camera_pose_anywhere_it_refuses_before_arming_naming_the_options() -> None:
    vehicle = _vehicle_at(START)
    outcome, _ = await _run(_config(pose=None), vehicle)
    assert outcome.code == ExitCode.REFUSED, outcome.message
    for option in ("--camera", "[camera.geodetic]", "flight camera-pose"):
        assert option in outcome.message
    assert not vehicle.model.armed


async def test_without_a_camera_option_it_flies_on_the_pose_shared_on_the_broker() -> None:
    hub = VirtualBus(keep_retained=True)
    shared = CameraPoseMessage(POSE.lat_deg, POSE.lon_deg, POSE.alt_amsl_m, POSE.heading_deg,
                               POSE.pitch_deg, time.time())  # fmt: skip
    hub.inject(camera_topic(PREFIX), encode_camera_pose(shared), retain=True)
    vehicle = _vehicle_at(START)
    async with flying(vehicle) as truth:
        outcome, _ = await _run(_config(pose=None), vehicle, hub)
    assert outcome.code == ExitCode.OK, outcome.message
    assert math.dist(truth.samples[-1][0], DEST) < 0.5


async def test_an_old_velocity_sample_is_not_flown_on() -> None:
    # PX4 stops LOCAL_POSITION_NED when its estimate is invalid: the last velocity ages.
    vehicle = _vehicle_at(START)
    publish = _VV._publish

    def frozen_velocity(self: _VV) -> None:
        old = self.velocity_ned
        publish(self)
        if self.model.mode == FlightMode.OFFBOARD and old is not None and self.setpoints_sent > 20:
            self.velocity_ned = old  # no new sample: its stamp stays where it was

    vehicle._publish = frozen_velocity.__get__(vehicle)  # type: ignore[method-assign]
    config = _config(destination=(-2.5, 5.0, 3.0))
    outcome, runner = await _run(config, vehicle, timeout_s=40.0)
    # Own state not fresh: it hovered, then, with no fresh state for 3 s, gave up (exit 8).
    assert outcome.code == ExitCode.VEHICLE_ERROR, outcome.message
    assert runner.hover_ticks > 10


# -- finding 4 under overload: a hover that holds however late the setpoints arrive -----------


async def test_a_hover_holds_its_place_even_when_setpoints_reach_the_vehicle_late() -> None:
    # The 32-drone benchmark on 2 cores: the simulators read their sockets seconds behind, so
    # every setpoint reached its vehicle seconds late, and the runners (their own states
    # echoed late: "broker lost") hovered. Hovering by correcting the position from the
    # runner closed a loop through that delay: the drones wandered by metres, into each other
    # (425 overlap frames, every one between two hovering drones). A hover is the vehicle's
    # own position hold at the point where it began: a late setpoint of a fixed point still
    # holds that point.
    vehicle = _vehicle_at(START, speed=1.0)  # real time: the delay is against the runner's
    hub = VirtualBus()
    config = _config(destination=(-3.0, 6.0, 3.5), link_loss="hover", hold_for_s=30.0)
    bus = VirtualStateBus(hub, 1)
    runner = MissionRunner(config, vehicle, bus)
    stop = asyncio.Event()
    async with flying(vehicle) as truth:
        task = asyncio.create_task(runner.run(stop))
        while not (vehicle.model.mode == FlightMode.OFFBOARD and truth.samples
                   and truth.samples[-1][1] > 0.5):  # fmt: skip
            assert not task.done(), task.result()
            await asyncio.sleep(0.02)
        vehicle.setpoint_delay_s = 1.5
        hub.stop_broker()
        lost = len(truth.samples)
        await asyncio.sleep(14.0)
        stop.set()
        outcome = await asyncio.wait_for(task, 15.0)
    began = truth.samples[lost][0]
    path = [s[0] for s in truth.samples[lost:]]
    assert runner.hover_ticks > 100, outcome.message
    # It flew on for the delay (at most about 1 m/s for 1.5 s, then braking), then came back
    # to where the hover began and stayed there: it did not wander.
    assert max(math.dist(p, began) for p in path) < 1.5 * 1.0 + 1.0
    settled = [s[0] for s, t in zip(truth.samples, truth.times, strict=True)
               if t >= truth.times[lost] + 8.0 and s[2]]  # fmt: skip
    assert settled and max(math.dist(p, began) for p in settled) < 0.5, (began, settled[-1])
    assert outcome.code == ExitCode.INTERRUPTED, outcome.message


async def test_a_drone_that_ends_leaves_its_last_state_where_its_vehicle_stays() -> None:
    # The 32-drone benchmark: a runner's loop stalled, and with setpoints reaching the vehicle
    # late it flew on for seconds after the last state the loop published; it ended (exit 8)
    # 1.4 m from where its peers believed it, and a peer flew into its image. The last state
    # is published once the vehicle is at rest, where it stays.
    from flight._wire import StateMessage, decode

    vehicle = _vehicle_at(START, speed=1.0)
    hub = VirtualBus()
    bus = VirtualStateBus(hub, 1)
    real_publish = bus.publish

    async def hanging_publish(state: DroneState) -> None:
        if vehicle.model.mode == FlightMode.OFFBOARD and vehicle.setpoints_sent > 60:
            vehicle.setpoint_delay_s = 1.5  # from now on every setpoint comes 1.5 s late
            await asyncio.sleep(3600)  # the loop stalls on this call: the watchdog ends it
        await real_publish(state)

    bus.publish = hanging_publish  # type: ignore[method-assign]
    runner = MissionRunner(_config(destination=(-3.0, 6.0, 3.5), hold_for_s=5.0), vehicle, bus)
    async with flying(vehicle) as truth:
        outcome = await asyncio.wait_for(runner.run(asyncio.Event()), 40.0)
        await asyncio.sleep(1.0)
    assert outcome.code == ExitCode.VEHICLE_ERROR and "stalled" in outcome.message
    assert vehicle.model.mode == FlightMode.HOLD and vehicle.model.in_air
    payload = hub.retained(f"{PREFIX}/drones/1/state")
    assert payload is not None
    message = decode(payload)
    assert isinstance(message, StateMessage)
    # Where the vehicle is, not where the stalled loop last saw it (it moved on ~1 m since).
    assert math.dist(message.state.position, truth.samples[-1][0]) < 0.5


async def test_a_drone_does_not_take_off_into_a_peer_hovering_where_its_take_off_ends() -> None:
    # The 32-drone benchmark: two runners ended mid-flight (their vehicles holding there), and
    # two drones later took off, PX4's own climb, into their images. It waits on the ground.
    hub = VirtualBus(keep_retained=True)
    lat, lon, alt = FRAME.ground_below(START, 488.0)
    top = FRAME.from_geodetic(lat, lon, alt + 3.0)  # _config's take-off height
    _leave_behind(hub, 2, top, Mode.CRUISE, 5.0)
    vehicle = _vehicle_at(START)
    said: list[str] = []
    bus = VirtualStateBus(hub, 1)
    runner = MissionRunner(_config(), vehicle, bus, say=said.append)
    task = asyncio.create_task(runner.run(asyncio.Event()))
    await asyncio.sleep(2.0)
    assert not vehicle.model.armed and not task.done()
    assert any("waiting on the ground: drone 2" in s for s in said), said
    hub.inject(f"{PREFIX}/drones/2/state", b"", retain=True)  # it landed and left
    outcome = await asyncio.wait_for(task, 40.0)
    assert outcome.code == ExitCode.OK, outcome.message
    assert any("take-off is clear" in s for s in said), said


async def test_with_no_clear_height_it_takes_off_where_its_image_keeps_the_most_room() -> None:
    # PX4 suite, session 6: with only ended drones in the way at every height, drone 2 took off
    # to its nominal height, PX4's own climb, and its image overlapped an ended drone's on the
    # truth (11 samples, -8.6 px) before the planner moved it apart. It now climbs to the height
    # of its column where its image keeps the most room from them.
    hub = VirtualBus(keep_retained=True)
    lat, lon, alt = FRAME.ground_below(START, 488.0)
    tops = {h: FRAME.from_geodetic(lat, lon, alt + h) for h in (1.0, 2.5, 3.0, 5.0, 7.0, 9.0)}
    for k, h in enumerate((1.0, 3.0, 5.0, 7.0, 9.0)):  # ended, holding; one at the nominal top
        x, y, z = tops[h]
        _leave_behind(hub, 2 + k, (x + 0.5, y, z), Mode.HOLD, 5.0)
    vehicle = _vehicle_at(START)
    said: list[str] = []
    runner = MissionRunner(_config(), vehicle, VirtualStateBus(hub, 1), say=said.append)
    stop = asyncio.Event()
    task = asyncio.create_task(runner.run(stop))
    try:
        deadline = time.monotonic() + 20.0
        while not vehicle.model.armed and time.monotonic() < deadline and not task.done():
            await asyncio.sleep(0.1)
        assert vehicle.model.armed, said
        chosen = [s for s in said if "no clear take-off height; taking off to" in s]
        assert chosen and "most room" in chosen[0], said
        height = float(chosen[0].split("taking off to ")[1].split(" m")[0])
        peers = runner.bus.peers(time.monotonic())
        room = {
            h: min(takeoff_clearances(
                FRAME.from_geodetic(lat, lon, alt + h), peers, runner.safety, CAMERA,
                runner.params, ground_z=-POSE.alt_amsl_m + 488.0, own_id=1,
            ).values())
            for h in (height, 3.0)
        }  # fmt: skip
        assert height != 3.0 and room[height] > room[3.0], (height, room)
    finally:
        stop.set()
        await asyncio.wait_for(task, 30.0)


async def test_the_take_off_waits_for_fresh_states_before_it_gives_up_waiting() -> None:
    # The 32-drone benchmark on an overloaded machine: a drone whose take-off top was in a
    # holding peer's image took off anyway after the bounded wait, hovered at the top (its
    # peers' states late, so the supervisor hovers), pinned there by PX4's position hold beside
    # the peer, and the two swayed into each other's image for minutes. The bound counts only
    # the time waited with fresh states; with late ones the drone stays on the ground.
    hub = VirtualBus(keep_retained=True)
    lat, lon, alt = FRAME.ground_below(START, 488.0)
    top = FRAME.from_geodetic(lat, lon, alt + 3.0)  # _config's take-off height
    held = (top[0] + 0.6, top[1], top[2] + 0.5)  # beside and above the top: below it is clear
    fresh = asyncio.Event()

    async def holding_peer() -> None:
        # Drone 2 holds its destination by the top, its runner alive; its states arrive
        # late (queued: the same stamp for 12 s), then fresh again.
        seq, queued_since = 1, time.time()
        while True:
            seq += 1
            stamp = time.time() if fresh.is_set() or seq < 5 else queued_since
            state = DroneState(2, seq, stamp, held, (0.0, 0.0, 0.0), held, Mode.ARRIVED)
            from flight._wire import encode_state

            hub.inject(f"{PREFIX}/drones/2/state", encode_state(state, "s2"), retain=True)
            await asyncio.sleep(0.1)

    vehicle = _vehicle_at(START)
    said: list[str] = []
    runner = MissionRunner(_config(), vehicle, VirtualStateBus(hub, 1), say=said.append)
    peer_task = asyncio.create_task(holding_peer())
    stop = asyncio.Event()
    task = asyncio.create_task(runner.run(stop))
    try:
        await asyncio.sleep(13.0)  # more than the bound (10 s), with late states throughout
        assert not vehicle.model.armed and not task.done(), said
        assert any("waiting on the ground: drone 2" in s for s in said), said
        assert not any("taking off" in s for s in said), said
        fresh.set()  # fresh again: after the bound it takes off, to a height clear of drone 2
        deadline = time.monotonic() + 15.0
        while not vehicle.model.armed and time.monotonic() < deadline:
            await asyncio.sleep(0.1)
        assert vehicle.model.armed, said
        assert any("still not clear after 10 s; taking off to" in s and "instead of 3.00 m" in s
                   for s in said), said  # fmt: skip
        while vehicle.model.mode != FlightMode.OFFBOARD and time.monotonic() < deadline + 20:
            await asyncio.sleep(0.1)
        # Where its take-off ended, it is clear of the held peer by the margins and both sways.
        pos, _ = vehicle.model.true_ned()
        lat, lon, alt_now = FRAME.ground_below(START, 488.0)
        here = FRAME.from_geodetic(lat, lon, alt_now - pos.d)
        assert runner._takeoff_blockers(here, runner.bus.peers(time.monotonic())) == [], here
    finally:
        stop.set()
        await asyncio.wait_for(task, 30.0)
        peer_task.cancel()
