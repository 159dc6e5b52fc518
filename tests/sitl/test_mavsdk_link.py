"""The vehicle link through the real MAVSDK library against the built-in simulator.

Outcomes are judged by the simulator's ground truth, not by what the link believes.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable

import pytest

from flight.vehicle import (
    FailsafeTakeover,
    MavsdkVehicle,
    VehicleError,
    VehicleNotFound,
    VehicleRefused,
    default_connection_url,
)
from flight.vehicle._mavsdk import OFFBOARD_START_TRIES
from sitl import NoiseSpec, SimSwarm, build_specs, client_url
from tests.sitl._helpers import (
    CountingRelay,
    free_port_block,
    free_udp_ports,
    specs_on_free_ports,
    started_swarm,
    url_of,
)

SPEED = 2.0  # simulated time runs twice as fast: nothing asserted here depends on wall time

Factory = Callable[..., Awaitable[tuple[SimSwarm, list[MavsdkVehicle]]]]


@pytest.fixture
async def flight() -> AsyncIterator[Factory]:
    swarms: list[SimSwarm] = []
    links: list[MavsdkVehicle] = []

    async def make(count: int = 1, **kwargs: object) -> tuple[SimSwarm, list[MavsdkVehicle]]:
        specs = specs_on_free_ports(count)
        # A starved MAVSDK thread on a loaded 2-core machine must not look like a lost link:
        # tests that are not about setpoint loss allow 3 s (PX4's default is 1 s).
        opts: dict[str, object] = {
            "speed": SPEED,
            "ready_delay_s": 0.5,
            "params": {"COM_OF_LOSS_T": 3.0},
            **kwargs,
        }
        swarm = await started_swarm(specs, **opts)
        swarms.append(swarm)
        made = []
        for spec in specs:
            link = MavsdkVehicle(url_of(spec), system_id=spec.sys_id)
            links.append(link)
            await link.connect(timeout_s=10.0)
            made.append(link)
        return swarm, made

    yield make
    for link in links:
        await link.close()
    for swarm in swarms:
        await swarm.stop()


async def airborne(
    make: Factory, height: float = 3.0, **kw: object
) -> tuple[SimSwarm, MavsdkVehicle]:
    swarm, (link,) = await make(**kw)
    await link.wait_ready(timeout_s=10.0)
    await link.arm()
    await link.takeoff(height, timeout_s=20.0)
    await link.wait_until(lambda: link.flight_mode == "HOLD", 10.0)  # takeoff complete
    return swarm, link


async def test_connect_reports_health_and_home(flight: Factory) -> None:
    swarm, (link,) = await flight()
    home = await link.wait_ready(timeout_s=10.0)
    start = swarm.vehicles[0].spec.start
    assert home.lat_deg == pytest.approx(start.lat_deg, abs=1e-7)
    assert home.lon_deg == pytest.approx(start.lon_deg, abs=1e-7)
    assert home.alt_amsl_m == pytest.approx(start.alt_amsl_m, abs=0.01)
    assert link.health.global_position_ok and link.health.home_position_ok
    assert link.position is not None
    # The estimate errs by ~5 cm (1 deg of latitude is 111 km): well inside half a metre.
    assert link.position.lat_deg == pytest.approx(start.lat_deg, abs=5e-6)
    assert link.flight_mode == "HOLD"
    assert not link.armed and not link.in_air


async def test_arm_and_take_off_to_altitude(flight: Factory) -> None:
    swarm, link = await airborne(flight, 4.0, noise=NoiseSpec.off())
    truth = swarm.vehicles[0].truth()
    assert truth.armed
    assert truth.alt_amsl_m - swarm.vehicles[0].spec.start.alt_amsl_m == pytest.approx(4.0, abs=0.5)
    assert link.armed and link.in_air


async def test_a_take_off_counts_its_climb_from_where_the_vehicle_armed_not_the_origin(
    flight: Factory,
) -> None:
    # A consumer receiver's vertical bias puts the vehicle's estimate on the ground a metre
    # off its local frame's origin; PX4 climbs to the altitude above home (its estimate when
    # it armed). Counted from the origin, the climb reads 1.2 m short: the take-off that had
    # ended was not seen to (in the closed-loop test a runner waited 23 s more for it).
    noise = dataclasses.replace(NoiseSpec.off(), ground_bias_m=1.2)
    swarm, (link,) = await flight(noise=noise)
    await link.wait_ready(timeout_s=10.0)
    await link.arm()
    await link.takeoff(3.0, timeout_s=15.0)
    assert link.position_ned is not None and -link.position_ned.down < 2.0  # the origin's view
    truth = swarm.vehicles[0].truth()
    assert truth.alt_amsl_m - swarm.vehicles[0].spec.start.alt_amsl_m == pytest.approx(3.0, abs=0.5)
    assert link.in_air


async def test_arm_refused_before_the_vehicle_is_ready(flight: Factory) -> None:
    swarm, (link,) = await flight(ready_delay_s=600.0)
    with pytest.raises(VehicleRefused, match="arm") as err:
        await link.arm()
    assert "health" in str(err.value)  # the vehicle's own reason is passed on
    assert not swarm.vehicles[0].truth().armed


async def test_offboard_velocity_moves_the_vehicle_the_commanded_way(flight: Factory) -> None:
    swarm, link = await airborne(flight)
    await link.start_offboard()
    assert link.flight_mode == "OFFBOARD"
    assert swarm.vehicles[0].truth().mode == "OFFBOARD"
    before = swarm.vehicles[0].truth()
    for _ in range(40):  # 2 s at 20 Hz, like the runner's loop
        await link.set_velocity_ned(2.0, 0.0, 0.0)
        await asyncio.sleep(0.05)
    mid = swarm.vehicles[0].truth()
    assert mid.north_m - before.north_m > 3.0
    assert abs(mid.east_m - before.east_m) < 0.6
    for _ in range(40):
        await link.set_velocity_ned(0.0, -2.0, 0.0)
        await asyncio.sleep(0.05)
    after = swarm.vehicles[0].truth()
    assert mid.east_m - after.east_m > 3.0
    assert after.v_east < -1.0
    await link.hold()
    await link.wait_until(lambda: link.flight_mode == "HOLD", 5.0)
    assert swarm.vehicles[0].truth().mode == "HOLD"
    assert link.failsafe is None  # asked for: not a failsafe


async def test_offboard_refused_by_the_vehicle_without_setpoints_accepted_with_them(
    flight: Factory,
) -> None:
    swarm, link = await airborne(flight)
    vehicle = swarm.vehicles[0]
    # MAVSDK itself refuses to start offboard before a setpoint was set; to see the vehicle's
    # own rule, let every setpoint get lost on the way so only the mode request arrives.
    vehicle.drop_setpoints()
    with pytest.raises(VehicleRefused, match="start offboard") as err:
        await link.start_offboard()
    assert "Offboard is currently not available" in str(err.value)
    assert "left in HOLD" in str(err.value)
    assert vehicle.model.offboard_switch_requests == OFFBOARD_START_TRIES
    assert vehicle.truth().mode == "HOLD"
    vehicle.drop_setpoints(False)
    await link.start_offboard()
    assert vehicle.truth().mode == "OFFBOARD"


# PX4 v1.16 SIH once accepted offboard after its take-off and still reported HOLD 3 s later
# (BENCHMARKS.md, "The PX4 suite, session 6"): the start tries again, bounded.


async def test_offboard_start_tries_again_when_the_vehicle_accepted_but_stayed_in_hold(
    flight: Factory, caplog: pytest.LogCaptureFixture
) -> None:
    swarm, link = await airborne(flight)
    vehicle = swarm.vehicles[0]
    vehicle.ignore_offboard_switch()
    with caplog.at_level(logging.WARNING, logger="flight.vehicle._mavsdk"):
        await link.start_offboard()
    assert vehicle.truth().mode == "OFFBOARD" and link.flight_mode == "OFFBOARD"
    assert vehicle.model.offboard_switch_requests == 2
    assert "try 1 of 3: accepted, but it still reports HOLD; trying again" in caplog.text
    assert link.failsafe is None
    before = vehicle.truth()
    for _ in range(30):  # and it flies what it is told
        await link.set_velocity_ned(2.0, 0.0, 0.0)
        await asyncio.sleep(0.05)
    assert vehicle.truth().north_m - before.north_m > 1.0


async def test_offboard_start_tries_again_after_a_refused_switch(
    flight: Factory, caplog: pytest.LogCaptureFixture
) -> None:
    swarm, link = await airborne(flight)
    vehicle = swarm.vehicles[0]
    vehicle.refuse_offboard()
    with caplog.at_level(logging.WARNING, logger="flight.vehicle._mavsdk"):
        await link.start_offboard()
    assert vehicle.truth().mode == "OFFBOARD"
    assert vehicle.model.offboard_switch_requests == 2
    # Each try is logged with what the vehicle said about it.
    assert (
        "try 1 of 3: refused (COMMAND_DENIED); vehicle says: Switching to Offboard is currently"
        " not available; trying again" in caplog.text
    )


async def test_offboard_start_gives_up_after_its_tries_leaving_the_vehicle_in_hold(
    flight: Factory,
) -> None:
    swarm, link = await airborne(flight)
    vehicle = swarm.vehicles[0]
    vehicle.ignore_offboard_switch(99)
    with pytest.raises(VehicleError) as err:
        await link.start_offboard()
    assert type(err.value) is VehicleError  # accepted each time: not a refusal
    message = str(err.value)
    assert "accepted offboard but reports HOLD, 3 tries" in message
    assert "left in HOLD" in message and "COM_OF_LOSS_T" in message  # what to check
    assert vehicle.model.offboard_switch_requests == OFFBOARD_START_TRIES
    truth = vehicle.truth()
    assert truth.mode == "HOLD" and truth.landed_state == "IN_AIR"
    # Nothing streams on: MAVSDK's resend was stopped, so no stale setpoint can fly later.
    received = vehicle.model.setpoints_received
    await asyncio.sleep(0.5)
    assert vehicle.model.setpoints_received == received
    assert link.failsafe is None


async def test_mavsdk_refuses_offboard_before_any_setpoint(flight: Factory) -> None:
    from mavsdk.asyncio.plugins.offboard import OffboardError, OffboardResult

    swarm, link = await airborne(flight)
    with pytest.raises(OffboardError) as err:
        await link._offboard.start()
    assert err.value.result == OffboardResult.NO_SETPOINT_SET
    assert swarm.vehicles[0].truth().mode == "HOLD"


async def test_position_setpoint_is_flown(flight: Factory) -> None:
    swarm, link = await airborne(flight, noise=NoiseSpec.off())
    await link.start_offboard()
    for _ in range(100):
        await link.set_position_ned(3.0, 2.0, -5.0)
        await asyncio.sleep(0.05)
    truth = swarm.vehicles[0].truth()
    assert (truth.north_m, truth.east_m, truth.down_m) == pytest.approx((3.0, 2.0, -5.0), abs=0.3)


async def test_setpoint_loss_is_a_failsafe_takeover(flight: Factory) -> None:
    swarm, link = await airborne(flight, params={})  # PX4's COM_OF_LOSS_T of 1 s
    await link.start_offboard()
    noticed: list[str] = []
    link.on_failsafe(lambda ev: noticed.append(ev.flight_mode))
    events = link.failsafes()
    swarm.vehicles[0].drop_setpoints()  # the link to the vehicle loses every setpoint
    event = await asyncio.wait_for(anext(events), timeout=10.0)
    assert event.flight_mode == "HOLD"
    assert "offboard" in event.reason.lower()
    assert noticed == ["HOLD"]
    assert swarm.vehicles[0].truth().mode == "HOLD"
    with pytest.raises(FailsafeTakeover, match="left OFFBOARD by itself"):
        await link.set_velocity_ned(1.0, 0.0, 0.0)
    await events.aclose()


async def test_offboard_loss_hold_is_set_through_the_parameter_protocol(flight: Factory) -> None:
    swarm, (link,) = await flight()
    await link.wait_ready(timeout_s=10.0)
    assert swarm.vehicles[0].model.params["COM_OBL_RC_ACT"] == 0  # PX4's default
    await link.hold_on_offboard_loss()
    assert swarm.vehicles[0].model.params["COM_OBL_RC_ACT"] == 5  # Hold
    with pytest.raises(VehicleRefused, match="COM_OBL_RC_ACT"):
        await link.set_param_int("COM_OBL_RC_ACT", 99)  # outside PX4's range [0, 7]


async def test_land_and_disarm(flight: Factory) -> None:
    swarm, link = await airborne(flight, 2.0)
    await link.land()
    await link.wait_landed(timeout_s=30.0)
    await link.wait_until(lambda: not link.armed, 10.0)
    truth = swarm.vehicles[0].truth()
    assert not truth.armed
    assert truth.alt_amsl_m == pytest.approx(swarm.vehicles[0].spec.start.alt_amsl_m, abs=0.3)
    assert truth.landed_state == "ON_GROUND"


@pytest.mark.parametrize("rate_hz", [None, 10.0])
async def test_link_asks_the_position_streams_at_its_telemetry_rate(rate_hz: float | None) -> None:
    # The simulator, like PX4, sends GLOBAL_POSITION_INT and LOCAL_POSITION_NED at rates of
    # its own (25 Hz; PX4's onboard link 50 and 30 Hz); a runner needs them at its control
    # rate only, and asks for that (MAV_CMD_SET_MESSAGE_INTERVAL) when it connects.
    (spec,) = specs_on_free_ports(1)
    swarm = await started_swarm([spec], speed=1.0, ready_delay_s=0.5)  # wall time = sim time
    relay = await CountingRelay.open(spec)
    link = MavsdkVehicle(relay.client_url, system_id=spec.sys_id, telemetry_rate_hz=rate_hz)
    try:
        await link.connect(timeout_s=10.0)
        await link.wait_ready(timeout_s=10.0)
        await asyncio.sleep(0.5)
        since = time.monotonic()
        await asyncio.sleep(3.0)
        fix_age = time.monotonic() - link.position.stamp if link.position else math.inf
        expected = 25.0 if rate_hz is None else rate_hz
        for kind in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"):
            assert relay.rate_hz(kind, since) == pytest.approx(expected, rel=0.2), kind
        assert link.telemetry_rates_hz == (
            {} if rate_hz is None else {"position": rate_hz, "local": rate_hz}
        )
        # The samples still reach the link (stored by MAVSDK's thread, no loop wake-up).
        assert fix_age < 3.0 / expected
        assert link.position_ned is not None and link.velocity_ned is not None
    finally:
        await link.close()
        relay.close()
        await swarm.stop()


async def test_two_vehicles_two_links_do_not_collide(flight: Factory) -> None:
    swarm, (one, two) = await flight(2)
    assert (one.system_id, two.system_id) == (1, 2)
    await asyncio.gather(one.wait_ready(10.0), two.wait_ready(10.0))
    await two.arm()
    await asyncio.sleep(0.5)
    assert [v.truth().armed for v in swarm.vehicles] == [False, True]
    await one.arm()
    await asyncio.gather(one.takeoff(2.0, 20.0), two.takeoff(4.0, 20.0))
    alts = [v.truth().alt_amsl_m - v.spec.start.alt_amsl_m for v in swarm.vehicles]
    assert alts == pytest.approx([2.0, 4.0], abs=0.5)
    # Each link sees its own vehicle: positions differ by the start spacing.
    assert one.position is not None and two.position is not None
    assert not math.isclose(one.position.lon_deg, two.position.lon_deg, abs_tol=1e-6)


async def test_missing_vehicle_is_not_found_within_the_timeout() -> None:
    (port,) = free_udp_ports(1)
    link = MavsdkVehicle(f"udpin://127.0.0.1:{port}")
    async with asyncio.timeout(10.0):  # guards against a hang, no timing claim
        with pytest.raises(VehicleNotFound, match=f"{port}.*2 s"):
            await link.connect(timeout_s=2.0)
    await link.close()


async def test_port_already_taken_is_a_clear_error() -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        link = MavsdkVehicle(f"udpin://127.0.0.1:{port}")
        with pytest.raises(VehicleError, match="another runner already listening"):
            await link.connect(timeout_s=2.0)
        await link.close()


async def test_mavsdk_logs_go_to_python_logging(
    flight: Factory, caplog: pytest.LogCaptureFixture
) -> None:
    import logging

    from mavsdk.logging import log_unsubscribe

    from flight.vehicle import forward_mavsdk_logs

    forward_mavsdk_logs(logging.getLogger("test.mavsdk"))
    try:
        with caplog.at_level(logging.DEBUG, logger="test.mavsdk"):
            await flight()
            await asyncio.sleep(0.2)
        assert any("system" in r.getMessage().lower() for r in caplog.records)
    finally:
        log_unsubscribe()


def test_malformed_url_is_refused_before_connecting() -> None:
    with pytest.raises(ValueError, match="not a MAVSDK URL"):
        MavsdkVehicle("14540")


async def test_wrong_system_on_the_port_is_an_error(flight: Factory) -> None:
    swarm, _ = await flight()
    # A second client reaches the same vehicle the way PX4 allows: sending to its port.
    link = MavsdkVehicle(f"udpout://127.0.0.1:{swarm.vehicles[0].spec.local_port}", system_id=7)
    with pytest.raises(VehicleError, match=r"system\(s\) 1, not 7"):
        await link.connect(timeout_s=5.0)
    await link.close()


def test_default_urls_follow_px4_sitl_ports() -> None:
    assert default_connection_url(1) == "udpin://0.0.0.0:14540"
    assert default_connection_url(10) == "udpin://0.0.0.0:14549"
    assert default_connection_url(11) == "udpout://127.0.0.1:14590"
    with pytest.raises(ValueError, match="drone id 0"):
        default_connection_url(0)


async def test_instances_from_ten_on_share_a_port_and_are_reached_by_udpout() -> None:
    # PX4 sends every instance from k = 10 on to one port; clients send first (udpout) and
    # each instance answers the client that spoke to it.
    local, remote = free_port_block(12), free_port_block(10)
    specs = build_specs(2, first_instance=10, local_port_base=local, remote_port_base=remote)
    assert [s.remote_port for s in specs] == [remote + 9, remote + 9]
    assert [s.sys_id for s in specs] == [11, 12]
    swarm = await started_swarm(specs, speed=SPEED, ready_delay_s=0.5)
    links = [MavsdkVehicle(f"udpout://127.0.0.1:{s.local_port}", system_id=s.sys_id) for s in specs]
    try:
        for link in links:
            await link.connect(timeout_s=10.0)
        await asyncio.gather(*(link.wait_ready(10.0) for link in links))
        await links[1].arm()
        assert [v.truth().armed for v in swarm.vehicles] == [False, True]
        await links[1].wait_until(lambda: links[1].armed, 5.0)  # seen at its next heartbeat
        assert not links[0].armed
    finally:
        for link in links:
            await link.close()
        await swarm.stop()
    assert client_url(10) == "udpout://127.0.0.1:14590"
    assert client_url(9) == "udpin://0.0.0.0:14549"


async def test_a_link_picks_its_own_vehicle_among_several_on_one_port() -> None:
    # Instances 9, 10 and 11 all send to the same port (PX4: 14549).
    local, remote = free_port_block(12), free_port_block(10)
    specs = build_specs(3, first_instance=9, local_port_base=local, remote_port_base=remote)
    assert {s.remote_port for s in specs} == {remote + 9}
    swarm = await started_swarm(specs, speed=SPEED, ready_delay_s=0.5)
    shared = f"udpin://127.0.0.1:{remote + 9}"
    try:
        link = MavsdkVehicle(shared, system_id=11)
        await link.connect(timeout_s=10.0)
        try:
            assert link.system_id == 11
            await link.wait_ready(10.0)
            assert link.home is not None
            assert link.home.lon_deg == pytest.approx(specs[1].start.lon_deg, abs=1e-7)
        finally:
            await link.close()
        stranger = MavsdkVehicle(shared, system_id=7)
        with pytest.raises(VehicleError, match=r"system\(s\) 10, 11, 12, not 7"):
            await stranger.connect(timeout_s=3.0)
        await stranger.close()
    finally:
        await swarm.stop()


def test_drone_ten_of_a_larger_swarm_is_reached_by_udpout() -> None:
    assert default_connection_url(10, swarm_size=10) == "udpin://0.0.0.0:14549"
    assert default_connection_url(10, swarm_size=12) == "udpout://127.0.0.1:14589"
    assert client_url(9, 12) == "udpout://127.0.0.1:14589"
    with pytest.raises(ValueError, match="swarm size 5"):
        default_connection_url(10, swarm_size=5)
