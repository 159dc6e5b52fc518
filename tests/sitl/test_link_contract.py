"""The VehicleLink contract, one suite run over every backend (python-can's back-to-back style).

What the mission runner depends on from any vehicle: the in-process ``VirtualVehicle``, the
real MAVSDK library against the built-in stand-in simulator, and MAVSDK against PX4 SITL where
``PX4_DIR`` points to a PX4 build (marked ``px4``; skipped, with that reason, otherwise). What
only one backend can show (the stand-in's ground truth, fault switches, ports) stays in
tests/sitl/test_virtual_link.py and tests/sitl/test_mavsdk_link.py.
"""

from __future__ import annotations

import asyncio
import math
import os
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from flight.vehicle import MavsdkVehicle, VehicleLink, VehicleNotFound, VirtualVehicle
from sitl.launch import NO_PX4_REASON
from tests.sitl._helpers import ORIGIN, free_udp_ports, specs_on_free_ports, started_swarm, url_of

SPEED = 2.0  # the simulators' time runs twice as fast; PX4's runs at its own
BACKENDS = ["virtual", "mavsdk", pytest.param("px4", marks=pytest.mark.px4)]


@pytest.fixture(params=BACKENDS)
async def vehicle(request: pytest.FixtureRequest, tmp_path: Path) -> AsyncIterator[VehicleLink]:
    """A connected link to one vehicle on the ground at its start, ready soon."""
    if request.param == "virtual":
        virtual = VirtualVehicle(ORIGIN, speed=SPEED, ready_delay_s=0.5)
        await virtual.connect(10.0)
        try:
            yield virtual
        finally:
            await virtual.close()
    elif request.param == "mavsdk":
        specs = specs_on_free_ports(1)
        # A starved MAVSDK thread on a loaded machine must not look like a lost link: 3 s
        # (PX4's default is 1 s).
        swarm = await started_swarm(
            specs, speed=SPEED, ready_delay_s=0.5, params={"COM_OF_LOSS_T": 3.0}
        )
        link = MavsdkVehicle(url_of(specs[0]), system_id=specs[0].sys_id)
        try:
            await link.connect(10.0)
            yield link
        finally:
            await link.close()
            await swarm.stop()
    else:
        if not os.environ.get("PX4_DIR"):
            pytest.skip(NO_PX4_REASON)
        from sitl import launch, px4_remote_port

        run_dir = tmp_path / "px4"
        await asyncio.to_thread(launch.up_px4, 1, starts=[ORIGIN], run_dir=run_dir)
        link = MavsdkVehicle(f"udpin://127.0.0.1:{px4_remote_port(0)}", system_id=1)
        try:
            await link.connect(60.0)
            yield link
        finally:
            await link.close()
            await asyncio.to_thread(launch.down, run_dir)


async def airborne(link: VehicleLink, height: float = 3.0) -> None:
    await link.wait_ready(60.0)
    await link.arm()
    await link.takeoff(height, 60.0)


async def test_a_connected_vehicle_reports_its_home_and_stands_on_the_ground(
    vehicle: VehicleLink,
) -> None:
    home = await vehicle.wait_ready(60.0)
    assert vehicle.health.global_position_ok and vehicle.health.home_position_ok
    assert vehicle.position is not None
    # Its estimate is where home is, within half a metre (1 deg of latitude is 111 km).
    assert vehicle.position.lat_deg == pytest.approx(home.lat_deg, abs=5e-6)
    assert vehicle.position.lon_deg == pytest.approx(home.lon_deg, abs=7e-6)
    assert not vehicle.armed and not vehicle.in_air


@pytest.mark.parametrize("altitude_m", [0.2, 121.0, math.nan])
async def test_a_take_off_altitude_out_of_range_is_refused_before_anything_is_sent(
    vehicle: VehicleLink, altitude_m: float
) -> None:
    with pytest.raises(ValueError, match="takeoff altitude"):
        await vehicle.takeoff(altitude_m, 5.0)
    await asyncio.sleep(0.5)
    assert not vehicle.in_air


async def test_a_take_off_returns_at_the_altitude_asked(vehicle: VehicleLink) -> None:
    await airborne(vehicle, 4.0)
    assert vehicle.armed and vehicle.in_air
    assert vehicle.position_ned is not None
    # Within the margin, or PX4's own word that it is done (at most 1 m short).
    assert -vehicle.position_ned.down == pytest.approx(4.0, abs=1.0)


async def test_offboard_velocity_moves_the_vehicle_then_hold_and_land_end_the_flight(
    vehicle: VehicleLink,
) -> None:
    await airborne(vehicle)
    await vehicle.start_offboard()
    assert vehicle.flight_mode == "OFFBOARD"
    assert vehicle.position_ned is not None
    east_before = vehicle.position_ned.east
    for _ in range(40):  # 2 s at 20 Hz, like the runner's loop
        await vehicle.set_velocity_ned(0.0, 1.0, 0.0)
        await asyncio.sleep(0.05)
    assert vehicle.position_ned.east - east_before > 0.5
    await vehicle.hold()
    await vehicle.wait_until(lambda: vehicle.flight_mode == "HOLD", 10.0)
    assert vehicle.failsafe is None  # asked for: not a failsafe
    await vehicle.land()
    await vehicle.wait_landed(60.0)
    assert not vehicle.in_air


async def test_a_moving_point_with_its_velocity_is_followed_and_held_where_it_stops(
    vehicle: VehicleLink,
) -> None:
    # How the runner flies (flight.tracking.ReferencePoint): a position-velocity setpoint.
    await airborne(vehicle)
    await vehicle.start_offboard()
    here = vehicle.position_ned
    assert here is not None
    start = (here.north, here.east, here.down)
    point = start
    for _ in range(60):  # 3 s at 0.5 m/s east, at 20 Hz
        point = (point[0], point[1] + 0.5 * 0.05, point[2])
        await vehicle.set_position_velocity_ned(point, (0.0, 0.5, 0.0))
        await asyncio.sleep(0.05)
    for _ in range(60):  # the point stays: held there
        await vehicle.set_position_velocity_ned(point, (0.0, 0.0, 0.0))
        await asyncio.sleep(0.05)
    p = vehicle.position_ned
    assert p is not None
    # PX4 SIH: 0.24 m (median) behind the moving point, 0.46 m off it once it stood
    # (tests/data/px4/point_line.csv); at most its recorded sway and a margin here.
    assert math.dist((p.north, p.east), point[:2]) < 0.8, (p, point)
    assert p.east - start[1] > 1.0
    await vehicle.hold()
    await vehicle.land()
    await vehicle.wait_landed(60.0)


@pytest.mark.parametrize("kind", ["virtual", "mavsdk"])
async def test_a_vehicle_that_is_not_there_is_not_found(kind: str) -> None:
    # (On PX4's ports nothing differs from the MAVSDK case: nobody answers.)
    link: VehicleLink
    if kind == "virtual":
        link = VirtualVehicle(ORIGIN, present=False)
    else:
        (port,) = free_udp_ports(1)
        link = MavsdkVehicle(f"udpin://127.0.0.1:{port}")
    async with asyncio.timeout(10.0):  # guards against a hang, no timing claim
        with pytest.raises(VehicleNotFound):
            await link.connect(1.0)
    await link.close()
