"""The in-process virtual vehicle link: what only it shows (its model's switches). The contract
every link keeps is tests/sitl/test_link_contract.py's, run over this link too."""

from __future__ import annotations

import asyncio

import pytest

from flight.vehicle import FailsafeTakeover, VehicleRefused, VirtualVehicle
from tests.sitl._helpers import ORIGIN


async def flying(speed: float = 5.0) -> VirtualVehicle:
    v = VirtualVehicle(ORIGIN, speed=speed)
    await v.connect(1.0)
    await v.wait_ready(5.0)
    await v.arm()
    await v.takeoff(3.0, 20.0)
    return v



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




async def test_the_virtual_vehicles_home_is_the_one_it_was_given() -> None:
    v = await flying()
    try:
        home = await v.wait_ready(1.0)
        assert (home.lat_deg, home.lon_deg) == (ORIGIN.lat_deg, ORIGIN.lon_deg)
    finally:
        await v.close()
