"""A drone's bus in a process of its own, for tests that kill it without a goodbye.

Run as ``python -m tests.bus._peer_process --port P --drone-id N --pos X,Y,Z``: it connects,
publishes its state at 20 Hz, prints ``ready`` once its own state came back from the broker,
and runs until killed.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time

from flight import DroneState, Mode
from flight.bus import MqttStateBus


async def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--drone-id", type=int, required=True)
    parser.add_argument("--pos", required=True)
    args = parser.parse_args(argv)
    x, y, z = (float(v) for v in args.pos.split(","))
    async with MqttStateBus(args.drone_id, "127.0.0.1", args.port) as bus:
        await bus.wait_connected(10.0)
        seq = 0
        announced = False
        while True:
            state = DroneState(
                args.drone_id, seq, time.time(), (x, y, z), (0.0, 0.0, 0.0), (x, y, z), Mode.HOLD
            )
            await bus.publish(state)
            seq += 1
            if not announced and bus.stats.own_echoes >= 2:
                print("ready", flush=True)
                announced = True
            await asyncio.sleep(0.05)


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1:]))
