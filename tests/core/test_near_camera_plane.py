"""Finding 3 of issue 10: a drone at or behind the camera plane must not freeze the swarm nor
climb for ever. Seen at its true depth its image disk (d_r / y) covers the whole image; the
planner sees it at ``NEAR_PLANE_M`` instead (flight.planner)."""

from __future__ import annotations

import math

import pytest

from flight import DroneState, Mode
from flight.camera import Camera
from flight.planner import NEAR_PLANE_M, PlannerMemory, PlannerParams, Rule, plan_swarm

CAM = Camera.simulation()
P = PlannerParams()


V3 = tuple[float, float, float]


def _fly(
    starts: list[V3], dests: list[V3], seconds: float
) -> tuple[list[list[V3]], list[list[Rule]]]:
    """Kinematic flight of every drone on plan_swarm's velocities (dt = one control period)."""
    dt = P.control_period_s
    pos = [tuple(s) for s in starts]
    memories = [PlannerMemory() for _ in starts]
    track: list[list[V3]] = [[] for _ in starts]
    rules: list[list[Rule]] = [[] for _ in starts]
    t = 0.0
    while t < seconds:
        states = [
            DroneState(k + 1, 1, t, pos[k], (0.0, 0.0, 0.0), dests[k], Mode.CRUISE)
            for k in range(len(pos))
        ]
        out = plan_swarm(states, CAM, P, memories, t)
        memories = [m for _, m in out]
        for k, (cmd, _) in enumerate(out):
            v = cmd.velocity
            pos[k] = (pos[k][0] + v[0] * dt, pos[k][1] + v[1] * dt, pos[k][2] + v[2] * dt)
            track[k].append(pos[k])
            rules[k].append(cmd.reason.rule)
        t += dt
    return track, rules


@pytest.mark.parametrize("y0", [0.0, -1.0, 1e-3])
def test_a_drone_at_or_behind_the_camera_plane_neither_climbs_nor_freezes_the_others(
    y0: float,
) -> None:
    starts = [(0.0, y0, 1.0), (0.5, 6.0, 2.0)]
    dests = [(1.0, 5.0, 1.5), (-2.0, 8.0, 2.5)]
    track, rules = _fly(starts, dests, 20.0)
    near, far = track
    # It does not climb away: its height stays between its start and its destination's.
    assert max(p[2] for p in near) < 2.5, max(p[2] for p in near)
    # It gets into the camera's view and to its destination.
    assert math.dist(near[-1], dests[0]) < 0.1, near[-1]
    # The other drone is not frozen: it arrives.
    assert math.dist(far[-1], dests[1]) < 0.1, far[-1]
    assert rules[1].count(Rule.STARTUP_OVERLAP) + rules[1].count(Rule.NO_FREE_DIRECTION) < 20


def test_the_near_plane_bounds_the_image_disk() -> None:
    # d_r / NEAR_PLANE_M is a fraction of the image, not all of it.
    assert P.drone_radius_m / NEAR_PLANE_M < 0.5
