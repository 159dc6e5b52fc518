"""Random swarms for the planner's equality tests: every mode, stale and offline peers, and
memories of waits and detours, in the paper's area in front of the simulation camera."""

from __future__ import annotations

import dataclasses

import numpy as np

from flight import DroneState, Mode
from flight.planner import PlannerMemory

MODES = [Mode.CRUISE, Mode.DETOUR, Mode.WAIT, Mode.ARRIVED, Mode.HOLD, Mode.LANDED]

Swarm = tuple[list[DroneState], list[float], list[PlannerMemory]]


def random_swarm(
    seed: int, max_drones: int = 24, crowded: bool = False, uncertain: bool = False
) -> Swarm:
    """2 to ``max_drones`` drones with random states, ages and memories; ``crowded`` packs
    their starts into a small box, where most drones conflict or overlap; ``uncertain`` gives
    the drones position sigmas from none to more than their position allows (drawn after
    everything else, so the swarm is otherwise the same)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, max_drones))
    s = 0.6 if crowded else 2.0
    pos = np.c_[rng.uniform(-s, s, n), rng.uniform(6.5, 9, n), rng.uniform(2, 2 + 1.5 * s, n)]
    dest = np.c_[rng.uniform(-2, 2, n), rng.uniform(6.5, 9, n), rng.uniform(2, 5, n)]
    vel = rng.normal(0, 0.6, (n, 3))
    states = [
        DroneState(
            k + 1,
            0,
            0.0,
            tuple(pos[k]),
            tuple(vel[k]),
            tuple(dest[k]),
            MODES[int(rng.integers(0, len(MODES)))],
            online=bool(rng.random() > 0.1),
        )
        for k in range(n)
    ]
    ages = [float(a) for a in rng.choice([0.0, 0.1, 0.7, 3.0], n)]
    memories = [
        PlannerMemory(
            wait_started=float(rng.uniform(-5, 2)) if rng.random() < 0.5 else None,
            forced_detour=bool(rng.random() < 0.2),
            detour_side=int(rng.integers(-1, 2)),
            detour_opponent=int(rng.integers(1, n + 1)),
        )
        for _ in range(n)
    ]
    if uncertain:
        sig = rng.choice([0.0, 0.0, 0.0, 0.0, 0.005, 0.02, 0.05, 0.5], n)
        ratio = rng.choice([0.5, 1.0, 2.0], n)
        states = [
            dataclasses.replace(s, sigma_h_m=float(sig[k]), sigma_v_m=float(sig[k] * ratio[k]))
            for k, s in enumerate(states)
        ]
    return states, ages, memories
