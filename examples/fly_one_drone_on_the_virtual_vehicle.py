"""Fly one drone on the in-process virtual vehicle: connect, take off, fly east, land.

    .venv/bin/python examples/fly_one_drone_on_the_virtual_vehicle.py [--speed 5]

The same calls fly a real PX4 through MAVSDK: swap ``VirtualVehicle(home)`` for
``MavsdkVehicle(default_connection_url(1))`` (docs/sitl.md).
"""

from __future__ import annotations

import argparse
import asyncio

from flight.vehicle import VirtualVehicle
from sitl import Geodetic


async def main(speed: float) -> None:
    home = Geodetic(47.397742, 8.545594, 488.0)  # PX4's default SITL home (Zurich)
    vehicle = VirtualVehicle(home, speed=speed)  # simulated time runs `speed` times as fast
    async with vehicle:
        await vehicle.connect(timeout_s=5.0)
        fix = await vehicle.wait_ready(timeout_s=30.0)
        print(f"ready at {fix.lat_deg:.6f}, {fix.lon_deg:.6f}")
        await vehicle.arm()
        await vehicle.takeoff(3.0, timeout_s=60.0)
        print(f"took off: {-vehicle.position_ned.down:.1f} m up" if vehicle.position_ned else "")
        # Offboard needs a stream of setpoints, 20 per second here as the runner sends them.
        await vehicle.start_offboard()
        for _ in range(40):
            await vehicle.set_velocity_ned(0.0, 1.0, 0.0)  # north, east, down in m/s
            await asyncio.sleep(0.05)
        await vehicle.hold()
        east = vehicle.position_ned.east if vehicle.position_ned else float("nan")
        print(f"flew east: {east:.1f} m")
        await vehicle.land()
        await vehicle.wait_landed(timeout_s=60.0)
        print("landed")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speed", type=float, default=5.0, help="simulated time factor")
    asyncio.run(main(parser.parse_args().speed))
