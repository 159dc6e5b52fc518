"""The in-process virtual vehicle link: same interface, same PX4 rules, no sockets."""

from __future__ import annotations

import asyncio

import pytest

from flight.vehicle import FailsafeTakeover, VehicleNotFound, VehicleRefused, VirtualVehicle
from tests.sitl._helpers import ORIGIN


async def flying(speed: float = 5.0) -> VirtualVehicle:
    v = VirtualVehicle(ORIGIN, speed=speed)
    await v.connect(1.0)
    await v.wait_ready(5.0)
    await v.arm()
    await v.takeoff(3.0, 20.0)
    return v


async def test_virtual_flight_offboard_hold_land() -> None:
    v = await flying()
    try:
        home = await v.wait_ready(1.0)
        assert (home.lat_deg, home.lon_deg) == (ORIGIN.lat_deg, ORIGIN.lon_deg)
        await v.start_offboard()
        assert v.flight_mode == "OFFBOARD"
        for _ in range(20):
            await v.set_velocity_ned(0.0, 2.0, 0.0)
            await asyncio.sleep(0.05)
        assert v.position_ned is not None and v.position_ned.east > 2.0
        await v.hold()
        assert v.flight_mode == "HOLD"
        await v.land()
        await v.wait_landed(30.0)
        assert not v.in_air
    finally:
        await v.close()


async def test_virtual_offboard_refused_without_setpoints_stream() -> None:
    v = await flying()
    try:
        # Bypass start_offboard's warm-up: ask for the mode straight away.
        from sitl import CommandResult, FlightMode

        assert v.model.set_mode(FlightMode.OFFBOARD) == CommandResult.TEMPORARILY_REJECTED
    finally:
        await v.close()


async def test_virtual_failsafe_on_setpoint_loss() -> None:
    v = await flying()
    try:
        await v.start_offboard()
        v.model.setpoint_drop = True
        event = await asyncio.wait_for(anext(v.failsafes()), 10.0)
        assert event.flight_mode == "HOLD"
        with pytest.raises(FailsafeTakeover):
            await v.set_velocity_ned(1.0, 0.0, 0.0)
    finally:
        await v.close()


async def test_virtual_arm_refused_until_ready() -> None:
    v = VirtualVehicle(ORIGIN, ready_delay_s=100.0)
    await v.connect(1.0)
    try:
        with pytest.raises(VehicleRefused, match="arm"):
            await v.arm()
    finally:
        await v.close()


async def test_absent_virtual_vehicle_is_not_found() -> None:
    v = VirtualVehicle(ORIGIN, present=False)
    with pytest.raises(VehicleNotFound):
        await v.connect(0.2)
