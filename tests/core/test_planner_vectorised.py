"""The array planner against its drone-by-drone reference, and plan_step against plan_swarm.

``flight.planner`` decides the whole swarm in array code; ``planner_reference`` is the same
algorithm one drone and one candidate at a time. Both must give the same modes, rules,
opponents and memories (velocities to rounding), on swarms the simulator really flies and on
random swarms with stale, offline and landed peers; and one drone's ``plan_step`` must give
exactly the bits ``plan_swarm`` gives it, whatever the order of its peers.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flight import DroneState, Peer
from flight.camera import Camera
from flight.planner import PlannerMemory, PlannerParams, plan_step, plan_swarm
from flight.scenario import Scenario
from flight.sim import simulate_run
from tests.core.planner_reference import plan_swarm_reference
from tests.core.swarms import random_swarm


def _same(a, b):  # type: ignore[no-untyped-def]
    (ca, ma), (cb, mb) = a, b
    return (
        ca.mode == cb.mode
        and ca.reason == cb.reason
        and np.allclose(ca.velocity, cb.velocity, rtol=0, atol=1e-9)
        and ma == mb
    )


@pytest.mark.parametrize("seed", range(60))
def test_array_planner_equals_reference_on_random_swarms(seed: int) -> None:
    states, ages, memories = random_swarm(seed)
    cam, params = Camera.simulation(), PlannerParams()
    if seed % 2:  # as flown: slowing near the destination, arriving only at a walking pace
        params = dataclasses.replace(
            params,
            approach_gain_per_s=0.8,
            approach_lag_s=0.5,
            arrival_speed_mps=0.3,
            arrival_tolerance_m=0.3,
        )
    if seed % 4 == 3:  # as flown slowly: moving apart faster than cruising
        params = dataclasses.replace(params, speed_mps=0.3, apart_speed_mps=0.5)
    fast = plan_swarm(states, cam, params, memories, 2.0, ages)
    slow = plan_swarm_reference(states, cam, params, memories, 2.0, ages)
    mismatched = [k for k in range(len(states)) if not _same(fast[k], slow[k])]
    assert not mismatched, [(fast[k], slow[k]) for k in mismatched[:3]]


@pytest.mark.parametrize("seed", range(40))
def test_array_planner_equals_reference_with_uncertain_positions(seed: int) -> None:
    states, ages, memories = random_swarm(300 + seed, uncertain=True)
    cam, params = Camera.simulation(), PlannerParams()
    fast = plan_swarm(states, cam, params, memories, 2.0, ages)
    slow = plan_swarm_reference(states, cam, params, memories, 2.0, ages)
    mismatched = [k for k in range(len(states)) if not _same(fast[k], slow[k])]
    assert not mismatched, [(fast[k], slow[k]) for k in mismatched[:3]]


@pytest.mark.parametrize("sigma_m", [0.0, 0.03])
@pytest.mark.parametrize("seed", range(4))
def test_array_planner_equals_reference_along_simulated_flights(seed: int, sigma_m: float) -> None:
    scenario = Scenario()
    params = dataclasses.replace(scenario.planner, control_period_s=scenario.sim.dt_s)
    run = simulate_run(scenario, seed, "paper")
    checked = 0
    for ti in range(0, len(run.times) - 1, 5):
        pos = run.positions[ti]
        vel = (run.positions[ti + 1] - pos) / run.dt_s
        states = [
            DroneState(
                d.drone_id,
                ti,
                0.0,
                tuple(pos[k]),
                tuple(vel[k]),
                d.destination,
                run.modes[ti][k],
                sigma_h_m=sigma_m * (1 + k % 3),
                sigma_v_m=sigma_m * (k % 2),
            )
            for k, d in enumerate(run.drones)
        ]
        memories = [
            PlannerMemory(
                wait_started=0.0 if k % 3 == 0 else None,
                forced_detour=k % 5 == 0,
                detour_side=k % 3 - 1,
                detour_opponent=k % len(states) + 1,
            )
            for k in range(len(states))
        ]
        fast = plan_swarm(states, scenario.camera, params, memories, 2.0)
        slow = plan_swarm_reference(states, scenario.camera, params, memories, 2.0)
        assert all(_same(a, b) for a, b in zip(fast, slow, strict=True)), ti
        checked += len(states)
    assert checked > 50


@pytest.mark.parametrize("side", [-1, 0, 1])
def test_array_planner_equals_reference_beside_a_chain_of_stationary_areas(side: int) -> None:
    # A dead peer's descent column (offline areas 0.2 m apart, ids above the wire's) and an
    # arrived drone beside it: drone 1 approaches along its path, a memory committed to either
    # side of one of the areas or to none.
    from flight import Mode

    cam, params = Camera.simulation(), PlannerParams()
    column = [
        DroneState(1200 + k, 1, 0.0, (0.55, 7.08, 3.79 - 0.2 * k), (0.0, 0.0, 0.0),
                   (0.55, 7.08, 3.79 - 0.2 * k), Mode.LANDING, online=False)
        for k in range(20)
    ]  # fmt: skip
    beside = DroneState(3, 1, 0.0, (1.1, 7.2, 3.7), (0.0, 0.0, 0.0), (1.1, 7.2, 3.7), Mode.ARRIVED)
    checked = 0
    for x in np.linspace(-2.5, -0.3, 12):
        for z in (1.0, 2.1, 3.0):
            own = DroneState(1, 1, 0.0, (float(x), 5.0, z), (0.4, 0.0, 0.0), (3.0, 5.0, 2.5),
                             Mode.DETOUR)  # fmt: skip
            states = [own, beside, *column]
            memories = [PlannerMemory(detour_side=side, detour_opponent=1205)] + [
                PlannerMemory() for _ in states[1:]
            ]
            fast = plan_swarm(states, cam, params, memories, 2.0)[0]
            slow = plan_swarm_reference(states, cam, params, memories, 2.0)[0]
            assert _same(fast, slow), (x, z, fast, slow)
            checked += fast[0].mode == Mode.DETOUR
    assert checked > 10


@pytest.mark.parametrize("seed", range(30))
def test_plan_step_gives_the_bits_of_plan_swarm_in_any_peer_order(seed: int) -> None:
    states, _, memories = random_swarm(1000 + seed, uncertain=seed % 2 == 1)
    ages = [0.0] * len(states)  # one clock for all, as the simulator has
    cam, params = Camera.simulation(), PlannerParams()
    swarm = plan_swarm(states, cam, params, memories, 2.0, ages)
    rng = np.random.default_rng(seed)
    for k, own in enumerate(states):
        others = [j for j in range(len(states)) if j != k]
        peers = [Peer(states[j], ages[j]) for j in rng.permutation(others)]
        assert plan_step(own, peers, cam, params, memories[k], 2.0) == swarm[k]
