"""The paper's scenario in SITL: 8 drones with random starts and destinations in a 6 m square,
3 m to 7 m high, one ``flight run`` each: all arrive and no two ever overlap in the image,
judged from the vehicles' ground truth."""

from __future__ import annotations

import dataclasses
import signal
from pathlib import Path

import numpy as np
import pytest

from flight.runner import flight_params
from flight.scenario import Scenario, random_drones
from tests.flight_sitl._harness import Field, distance
from tests.flight_sitl._tolerances import AT_DESTINATION_M, MODE_REPORTED_S
from tests.mqtt_broker import MosquittoBroker

pytestmark = pytest.mark.slow


def paper_drones(
    n: int, seed: int
) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    scenario = Scenario()
    scenario = dataclasses.replace(scenario, planner=flight_params(scenario.planner, 20.0))
    drones = random_drones(scenario, n, np.random.default_rng(seed))
    return [(d.start, d.destination) for d in drones]


async def test_eight_drones_all_arrive_with_zero_overlap(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    drones = paper_drones(8, seed=0)
    async with Field(mosquitto, tmp_path, [s for s, _ in drones], backend=backend) as field:
        runners = [await field.start_runner(k + 1, d) for k, (_, d) in enumerate(drones)]

        def all_holding() -> bool:
            return all(any(t["phase"] == "hold" for t in r.ticks()[-5:]) for r in runners)

        # The bound catches a stalemate, not a slow swarm: 8 PX4 SIH instances and their 8
        # runners saturate 2 cores, a runner whose own state comes back late hovers ("broker
        # lost", as designed), and on PX4 the swarm then took 150 s or more (about 50 s alone).
        await field.wait_until(all_holding, 300, "all 8 drones at their destinations")
        for r in runners:
            r.signal(signal.SIGTERM)  # the operator ends the mission: leave offboard into HOLD
        for r in runners:
            assert await r.wait(30) == 0, r.output()
        # At least 2 s (20 Hz) with all 8 in the air past take-off: the overlap check is not
        # vacuous. (Take-offs as slow as PX4's, 7 to 13 s, overlap the first arrivals.)
        assert len(field.flying_samples()) > 40
        assert field.overlap_frames() == [], field.min_clearance_px()
        for k, (_, dest) in enumerate(drones):
            assert await field.mode_reported(k + 1, "HOLD", MODE_REPORTED_S) == "HOLD", k + 1
            assert distance(field.position(k + 1), dest) < AT_DESTINATION_M, k + 1
