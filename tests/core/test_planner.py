"""The positioning algorithm: each decision of ``flight.planner``'s module docstring.

Situations are built by hand in the camera frame of the default (simulation) camera: drone 1
near the camera at y = 8 m, an opponent farther away at y = 10 m whose image lies on drone 1's
path. Properties over random swarms check determinism, the order independence of
``plan_step`` against ``plan_swarm``, and that the waits-for relation never has a cycle.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight import DroneState, Mode, Peer
from flight.camera import Camera
from flight.overlap import overlap_matrix
from flight.planner import (
    SIDE_MEMORY_S,
    Command,
    PlannerConfigError,
    PlannerMemory,
    PlannerParams,
    Rule,
    plan_step,
    plan_swarm,
)
from flight.scenario import DroneSpec, Scenario, SimSettings
from flight.sim import simulate_run
from tests.core import oracle

CAM = Camera.simulation()
P = PlannerParams()
M0 = PlannerMemory()
PROPS = settings(max_examples=40, deadline=None)


def S(  # noqa: N802 - a short constructor keeps the situations readable
    i: int,
    pos: tuple[float, float, float],
    dest: tuple[float, float, float],
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0),
    mode: Mode = Mode.CRUISE,
    online: bool = True,
) -> DroneState:
    return DroneState(i, 0, 0.0, pos, vel, dest, mode, online)


def step(
    own: DroneState,
    *peers: DroneState | Peer,
    memory: PlannerMemory = M0,
    now: float = 0.0,
    params: PlannerParams = P,
) -> tuple[Command, PlannerMemory]:
    wrapped = [p if isinstance(p, Peer) else Peer(p) for p in peers]
    return plan_step(own, wrapped, CAM, params, memory, now)


def _gap_along(p: np.ndarray, v: np.ndarray, q: np.ndarray, params: PlannerParams = P) -> float:
    """The smallest image clearance (oracle) of own path p + v t against a peer standing at q."""
    times = np.linspace(0.0, params.horizon_s, params.horizon_samples + 1)
    margin = params.margin_px / CAM.intrinsics.fx_px
    worst = math.inf
    for t in times:
        a = tuple(float(c) for c in p + v * t)
        worst = min(
            worst,
            oracle._image_gap(
                a,
                tuple(q),
                params.drone_radius_m,  # type: ignore[arg-type]
                params.drone_radius_m,
                margin,
                params.silhouette,
            ),
        )
    return worst


# The standard crossing: drone 1 (nearer) flies +x at y = 8; drone 2 (farther) flies -x at
# y = 10 at the same image height; their images meet within a few tenths of a second.
NEAR = S(1, (-0.3, 8.0, 3.0), (2.0, 8.0, 3.0), (1.0, 0.0, 0.0))
FAR = S(2, (0.375, 10.0, 3.75), (-2.5, 10.0, 3.75), (-1.0, 0.0, 0.0))


# -- straight cruise and arrival ---------------------------------------------------------------


def test_alone_the_drone_flies_straight_at_cruise_speed() -> None:
    own = S(1, (-2.0, 8.0, 3.0), (2.0, 11.0, 4.0))
    cmd, mem = step(own)
    want = np.array([4.0, 3.0, 1.0]) / math.sqrt(26.0) * P.speed_mps
    assert cmd.mode == Mode.CRUISE and cmd.reason.rule == Rule.PATH_CLEAR
    assert cmd.reason.opponent is None
    np.testing.assert_allclose(cmd.velocity, want, rtol=1e-12)
    assert mem == PlannerMemory()


def test_it_slows_so_as_not_to_overshoot_in_one_control_period() -> None:
    params = dataclasses.replace(P, arrival_tolerance_m=0.01)
    own = S(1, (0.0, 8.0, 3.0), (0.03, 8.0, 3.0))
    cmd, _ = step(own, params=params)
    assert cmd.mode == Mode.CRUISE
    assert cmd.velocity[0] == pytest.approx(0.03 / P.control_period_s)
    assert cmd.velocity[0] < P.speed_mps


def test_within_the_arrival_tolerance_it_reports_arrived_and_stops() -> None:
    own = S(1, (0.0, 8.0, 3.0), (0.9 * P.arrival_tolerance_m, 8.0, 3.0))
    cmd, mem = step(own, FAR)
    assert cmd.mode == Mode.ARRIVED and cmd.reason.rule == Rule.ARRIVED
    assert cmd.velocity == (0.0, 0.0, 0.0)
    assert mem == PlannerMemory()


APPROACH = dataclasses.replace(
    P, approach_gain_per_s=0.8, arrival_speed_mps=0.3, arrival_tolerance_m=0.3
)


@pytest.mark.parametrize("left_m", [0.4, 0.8, 1.2, 3.0])
def test_with_an_approach_gain_the_speed_falls_with_the_distance_left(left_m: float) -> None:
    own = S(1, (0.0, 8.0, 3.0), (left_m, 8.0, 3.0), (1.0, 0.0, 0.0))
    cmd, _ = step(own, params=APPROACH)
    assert cmd.mode == Mode.CRUISE
    assert cmd.velocity[0] == pytest.approx(min(P.speed_mps, 0.8 * left_m))
    assert cmd.velocity[1:] == (0.0, 0.0)


def test_the_approach_counts_the_distance_from_where_the_vehicle_s_lag_takes_it() -> None:
    # 1 m/s towards a destination 1.2 m away, with a 0.5 s lag: it will be 0.7 m away.
    params = dataclasses.replace(APPROACH, approach_lag_s=0.5)
    closing = S(1, (0.0, 8.0, 3.0), (1.2, 8.0, 3.0), (1.0, 0.0, 0.0))
    assert step(closing, params=params)[0].velocity[0] == pytest.approx(0.8 * 0.7)
    # Moving away, or across, the lag brings it no nearer: the plain law.
    away = dataclasses.replace(closing, velocity=(-1.0, 0.0, 0.0))
    assert step(away, params=params)[0].velocity[0] == pytest.approx(min(1.0, 0.8 * 1.2))
    across = dataclasses.replace(closing, velocity=(0.0, 0.0, 1.0))
    assert step(across, params=params)[0].velocity[0] == pytest.approx(min(1.0, 0.8 * 1.2))
    # Fast enough to coast past it within the lag: brake (zero command), never reverse.
    coasting = S(1, (0.0, 8.0, 3.0), (0.4, 8.0, 3.0), (1.0, 0.0, 0.0))
    assert step(coasting, params=params)[0].velocity == (0.0, 0.0, 0.0)


def test_it_enters_the_arrival_tolerance_at_a_walking_pace_at_most() -> None:
    # At the edge of the tolerance the commanded speed is below the arrival speed, so the
    # position hold that takes over on arrival never starts from cruise speed.
    edge = S(1, (0.0, 8.0, 3.0), (APPROACH.arrival_tolerance_m + 1e-6, 8.0, 3.0))
    cmd, _ = step(edge, params=APPROACH)
    assert cmd.mode == Mode.CRUISE
    assert math.hypot(*cmd.velocity) <= APPROACH.arrival_speed_mps


def test_within_the_tolerance_but_too_fast_it_keeps_slowing_instead_of_arriving() -> None:
    fast = S(1, (0.0, 8.0, 3.0), (0.2, 8.0, 3.0), (0.6, 0.0, 0.0))
    cmd, _ = step(fast, params=APPROACH)
    assert cmd.mode == Mode.CRUISE and cmd.reason.rule == Rule.PATH_CLEAR
    assert cmd.velocity[0] == pytest.approx(0.8 * 0.2)
    slow = dataclasses.replace(fast, velocity=(0.25, 0.0, 0.0))
    assert step(slow, params=APPROACH)[0].mode == Mode.ARRIVED
    # A drone that reports itself waiting still reports its real speed: it must not arrive.
    waiting = dataclasses.replace(fast, mode=Mode.WAIT)
    assert step(waiting, params=APPROACH)[0].mode != Mode.ARRIVED


def test_without_approach_parameters_the_paper_s_arrival_is_unchanged() -> None:
    # The simulator reproduces the paper: position alone decides, at any speed.
    own = S(1, (0.0, 8.0, 3.0), (0.9 * P.arrival_tolerance_m, 8.0, 3.0), (1.0, 0.0, 0.0))
    assert step(own)[0].mode == Mode.ARRIVED
    far = S(1, (0.0, 8.0, 3.0), (1.2, 8.0, 3.0))
    assert step(far)[0].velocity[0] == pytest.approx(P.speed_mps)


# -- the paper's rule: nearer detours, farther waits --------------------------------------------


def test_nearer_drone_detours_and_names_the_opponent() -> None:
    cmd, mem = step(NEAR, FAR)
    assert cmd.mode == Mode.DETOUR
    assert cmd.reason.rule == Rule.NEARER_DETOURS and cmd.reason.opponent == 2
    assert mem.detour_opponent == 2 and mem.detour_side in (-1, 1)


@pytest.mark.parametrize(("offset", "side"), [(-0.25, +1), (+0.25, -1)])
def test_nearer_drone_detours_by_the_shorter_side_in_its_own_plane(
    offset: float, side: int
) -> None:
    """The opponent's image lies a little below (above) the path: go over (under) it."""
    own = S(1, (-0.3, 8.0, 3.0), (2.0, 8.0, 3.0))
    other = S(2, (0.0, 10.0, 3.75 + offset), (0.0, 10.0, 3.75 + offset))
    cmd, _ = step(own, other)
    assert cmd.mode == Mode.DETOUR and cmd.reason.rule == Rule.NEARER_DETOURS
    vx, vy, vz = cmd.velocity
    assert vy == 0.0  # stays in its own x-z plane: the path had no depth motion
    assert vx > 0.0  # still heading for the destination
    assert math.copysign(1.0, vz) == side
    assert (
        _gap_along(np.array(own.position), np.array(cmd.velocity), np.array(other.position)) > 0.0
    )


def test_the_detour_keeps_the_depth_motion() -> None:
    own = S(1, (-0.3, 8.0, 3.0), (2.0, 10.0, 3.0))  # moving away from the camera too
    other = S(2, (0.375, 10.0, 3.45), (0.375, 10.0, 3.45))
    straight, _ = step(own)
    cmd, _ = step(own, other)
    assert cmd.mode == Mode.DETOUR
    assert straight.velocity[1] > 0.0
    # Still flying away from the camera, never faster in depth than the straight path.
    assert 0.5 * straight.velocity[1] <= cmd.velocity[1] <= straight.velocity[1] + 1e-12
    assert math.hypot(*cmd.velocity) <= P.speed_mps + 1e-12


def test_farther_drone_waits_for_the_nearer_one() -> None:
    cmd, mem = step(FAR, NEAR, now=5.0)
    assert cmd.mode == Mode.WAIT and cmd.velocity == (0.0, 0.0, 0.0)
    assert cmd.reason.rule == Rule.FARTHER_WAITS and cmd.reason.opponent == 1
    assert mem.wait_started == 5.0
    again, mem2 = step(FAR, NEAR, memory=mem, now=6.0)
    assert again.mode == Mode.WAIT and mem2.wait_started == 5.0  # the wait keeps its start


def test_farther_drone_restarts_when_its_path_is_clear() -> None:
    _, mem = step(FAR, NEAR, now=0.0)
    gone = dataclasses.replace(NEAR, position=(1.5, 8.0, 3.0))  # the nearer drone flew past
    cmd, mem2 = step(FAR, gone, memory=mem, now=1.0)
    assert cmd.mode == Mode.CRUISE and cmd.reason.rule == Rule.PATH_CLEAR
    assert cmd.velocity == pytest.approx((-1.0, 0.0, 0.0))
    assert mem2.wait_started is None


def test_wait_timeout_turns_the_wait_into_a_detour() -> None:
    _, mem = step(FAR, NEAR, now=0.0)
    timeout = P.wait_timeout_s * (1 + 0.15 * (FAR.drone_id % 5))  # per-id, as documented
    before, _ = step(FAR, NEAR, memory=mem, now=timeout - 0.01)
    assert before.mode == Mode.WAIT
    after, mem2 = step(FAR, NEAR, memory=mem, now=timeout + 0.01)
    assert after.mode == Mode.DETOUR and after.reason.rule == Rule.WAIT_TIMEOUT
    assert after.reason.opponent == 1
    assert mem2.forced_detour
    assert (
        _gap_along(np.array(FAR.position), np.array(after.velocity), np.array(NEAR.position)) > 0.0
    )


def test_wait_timeouts_differ_by_drone_id() -> None:
    """Two drones stuck waiting on inconsistent views do not time out at the same instant."""
    starts = {}
    for drone_id in (2, 3):
        far = dataclasses.replace(FAR, drone_id=drone_id)
        _, mem = step(far, NEAR, now=0.0)
        t = 0.0
        while step(far, NEAR, memory=mem, now=t)[0].mode == Mode.WAIT:
            t += 0.05
        starts[drone_id] = t
    assert starts[2] != starts[3]
    assert starts[2] >= P.wait_timeout_s


def test_tie_in_depth_goes_to_the_lower_id() -> None:
    """y_own == y_other: the lower drone id counts as nearer and detours; the other waits."""
    low = S(3, (-0.3, 10.0, 3.75), (2.0, 10.0, 3.75), (1.0, 0.0, 0.0))
    high = S(5, (0.375, 10.0, 3.75), (-2.5, 10.0, 3.75), (-1.0, 0.0, 0.0))
    for order in ((low, high), (high, low)):
        planned = plan_swarm(list(order), CAM, P, [M0, M0], 0.0)
        out = {s.drone_id: c for s, (c, _) in zip(order, planned, strict=True)}
        assert out[3].mode == Mode.DETOUR and out[3].reason.rule == Rule.NEARER_DETOURS
        assert out[5].mode == Mode.WAIT and out[5].reason.opponent == 3


def test_tie_within_the_epsilon_also_goes_to_the_lower_id() -> None:
    eps = P.tie_epsilon_m
    low = S(3, (-0.3, 10.0 + 0.5 * eps, 3.75), (2.0, 10.0, 3.75), (1.0, 0.0, 0.0))
    high = S(5, (0.375, 10.0, 3.75), (-2.5, 10.0, 3.75), (-1.0, 0.0, 0.0))
    (c_low, _), (c_high, _) = plan_swarm([low, high], CAM, P, [M0, M0], 0.0)
    assert c_low.mode == Mode.DETOUR and c_high.mode == Mode.WAIT


# -- what the paper leaves open ------------------------------------------------------------------


def test_several_opponents_one_detour_clear_of_all_of_them() -> None:
    above = S(2, (0.3, 10.0, 3.95), (0.3, 10.0, 3.95))
    below = S(3, (0.3, 12.0, 4.26), (0.3, 12.0, 4.26))
    alone_above, _ = step(NEAR, above)
    alone_below, _ = step(NEAR, below)
    cmd, _ = step(NEAR, above, below)
    assert cmd.mode == Mode.DETOUR and cmd.reason.opponent in (2, 3)
    assert cmd.velocity != alone_above.velocity and cmd.velocity != alone_below.velocity
    v = np.array(cmd.velocity)
    for q in (above, below):
        assert _gap_along(np.array(NEAR.position), v, np.array(q.position)) > 0.0
    # Each alone would have been passed on its own shorter side, which the other blocks.
    assert (
        _gap_along(
            np.array(NEAR.position), np.array(alone_above.velocity), np.array(below.position)
        )
        <= 0.0
        or _gap_along(
            np.array(NEAR.position), np.array(alone_below.velocity), np.array(above.position)
        )
        <= 0.0
    )


def test_with_several_opponents_it_waits_if_any_nearer_one_moves() -> None:
    middle = S(9, (0.375, 10.0, 3.75), (-2.5, 10.0, 3.75))
    farther = S(4, (-0.2, 14.0, 5.25), (-0.2, 14.0, 5.25))
    cmd, _ = step(middle, NEAR, farther)
    assert cmd.mode == Mode.WAIT and cmd.reason.opponent == 1


@pytest.mark.parametrize("mode", [Mode.WAIT, Mode.HOLD, Mode.ARRIVED])
def test_no_waiting_for_an_opponent_that_will_not_move(mode: Mode) -> None:
    """Waiting drones never wait for each other: a stopped nearer drone is passed around."""
    stopped = dataclasses.replace(NEAR, mode=mode, velocity=(0.0, 0.0, 0.0))
    cmd, _ = step(FAR, stopped)
    assert cmd.mode == Mode.DETOUR and cmd.reason.rule == Rule.OPPONENT_STATIONARY
    assert cmd.reason.opponent == 1


def test_an_offline_peer_is_treated_as_standing_still() -> None:
    offline = dataclasses.replace(NEAR, online=False)
    cmd, _ = step(FAR, offline)
    assert cmd.mode == Mode.DETOUR and cmd.reason.rule == Rule.OPPONENT_STATIONARY


def test_a_landed_peer_is_ignored() -> None:
    landed = dataclasses.replace(NEAR, mode=Mode.LANDED, velocity=(0.0, 0.0, 0.0))
    cmd, _ = step(FAR, landed)
    assert cmd.mode == Mode.CRUISE


@st.composite
def fresh_swarms(draw: st.DrawFn) -> tuple[list[DroneState], list[float]]:
    """Random swarms in the paper's area, moving toward random destinations; depths often
    tie (drawn from a coarse grid) and some drones are waiting, holding or arrived."""
    n = draw(st.integers(2, 9))
    ids = draw(st.lists(st.integers(1, 40), min_size=n, max_size=n, unique=True))
    states = []
    for i in ids:
        y = draw(st.sampled_from([7.0, 8.0, 9.0, 10.0, 11.0, 12.0]) | st.floats(6.5, 12.5))
        pos = (draw(st.floats(-3, 3)), y, draw(st.floats(2.0, 6.0)))
        dest = (draw(st.floats(-3, 3)), draw(st.floats(6.5, 12.5)), draw(st.floats(2.0, 6.0)))
        mode = draw(
            st.sampled_from([Mode.CRUISE] * 4 + [Mode.DETOUR, Mode.WAIT, Mode.HOLD, Mode.ARRIVED])
        )
        d = np.subtract(dest, pos)
        norm = float(np.linalg.norm(d))
        vel = (
            (0.0, 0.0, 0.0)
            if mode in (Mode.WAIT, Mode.HOLD, Mode.ARRIVED) or norm == 0
            else tuple(float(c) for c in d / norm)
        )
        states.append(S(i, pos, dest, vel, mode))  # type: ignore[arg-type]
    ages = [0.0] * n
    return states, ages


def _waits_for(
    states: Sequence[DroneState], out: Sequence[tuple[Command, PlannerMemory]]
) -> dict[int, int]:
    return {
        s.drone_id: c.reason.opponent
        for s, (c, _) in zip(states, out, strict=True)
        if c.mode == Mode.WAIT and c.reason.opponent is not None
    }


def _has_cycle(edges: dict[int, int]) -> bool:
    for start in edges:
        seen = {start}
        node = edges[start]
        while node in edges:
            if node in seen:
                return True
            seen.add(node)
            node = edges[node]
        if node in seen:
            return True
    return False


def test_cycle_finder_finds_cycles() -> None:
    assert _has_cycle({1: 2, 2: 1}) and _has_cycle({1: 2, 2: 3, 3: 1})
    assert _has_cycle({4: 1, 1: 2, 2: 1})
    assert not _has_cycle({1: 2, 2: 3}) and not _has_cycle({})


@PROPS
@given(swarm=fresh_swarms())
def test_the_waits_for_relation_never_has_a_cycle(
    swarm: tuple[list[DroneState], list[float]],
) -> None:
    states, ages = swarm
    out = plan_swarm(states, CAM, P, [M0] * len(states), 0.0, ages)
    edges = _waits_for(states, out)
    assert not _has_cycle(edges)
    by_id = {s.drone_id: s for s in states}
    for waiter, opp in edges.items():
        # It waits only for a moving drone nearer the camera (ties: the lower id).
        a, b = by_id[waiter], by_id[opp]
        assert b.mode not in (Mode.WAIT, Mode.HOLD, Mode.ARRIVED)
        assert b.position[1] < a.position[1] - P.tie_epsilon_m or (
            abs(b.position[1] - a.position[1]) <= P.tie_epsilon_m and opp < waiter
        )


def _triangle() -> tuple[DroneSpec, ...]:
    """Three drones whose images chase each other round a small circle: each one's straight
    path runs through the next one's start, a three-drone cycle if each waited for the next."""
    centre, radius, depths = np.array([0.0, 0.35]), 0.06, (8.0, 10.0, 12.0)
    out = []
    for k, y in enumerate(depths):
        a0, a1 = 2 * math.pi * k / 3, 2 * math.pi * (k + 1) / 3
        w0 = centre + radius * np.array([math.cos(a0), math.sin(a0)])
        w1 = centre + radius * np.array([math.cos(a1), math.sin(a1)])
        out.append(DroneSpec(k + 1, (w0[0] * y, y, w0[1] * y), (w1[0] * y, y, w1[1] * y)))
    return tuple(out)


def test_three_drone_configuration_resolves() -> None:
    drones = _triangle()
    states = [S(d.drone_id, d.start, d.destination) for d in drones]
    out = plan_swarm(states, CAM, P, [M0] * 3, 0.0)
    assert not _has_cycle(_waits_for(states, out))
    assert any(c.mode in (Mode.CRUISE, Mode.DETOUR) for c, _ in out)
    run = simulate_run(Scenario(drones=drones, sim=SimSettings(max_time_s=30.0)).validate(), 0)
    assert run.arrived.all() and not run.deadlock
    assert run.overlap_frames == 0 and run.startup_overlaps == []


def test_startup_overlap_nearer_moves_apart_farther_holds() -> None:
    near = S(1, (0.0, 8.0, 3.0), (2.0, 8.0, 3.0))
    far = S(2, (0.05, 10.0, 3.75), (-2.5, 10.0, 3.75))
    assert overlap_matrix(np.array([near.position, far.position]), CAM, 0.12)[0, 1]
    (c_near, _), (c_far, _) = plan_swarm([near, far], CAM, P, [M0, M0], 0.0)
    assert c_near.reason.rule == Rule.STARTUP_OVERLAP and c_near.reason.opponent == 2
    assert c_near.mode == Mode.DETOUR
    assert c_far.reason.rule == Rule.STARTUP_OVERLAP and c_far.reason.opponent == 1
    assert c_far.mode == Mode.HOLD and c_far.velocity == (0.0, 0.0, 0.0)
    assert c_near.velocity[1] == 0.0  # apart in its own x-z plane
    moved = np.array(near.position) + 0.1 * np.array(c_near.velocity)
    before = oracle.clearance(near.position, far.position, 0.12, silhouette="bounding")
    after = oracle.clearance(
        (moved[0], moved[1], moved[2]), far.position, 0.12, silhouette="bounding"
    )
    assert after > before


@pytest.mark.parametrize("cruise", [0.05, 0.3, 2.0])
def test_a_slow_drone_moves_apart_at_the_apart_speed_not_its_cruise_speed(cruise: float) -> None:
    # An overlap closes at the speed the two drones truly move, and a held peer sways and
    # drifts whatever its runner says: a drone cruising at 0.05 m/s that moved apart at that
    # speed was overtaken by an ended peer drifting on its GNSS (BENCHMARKS.md, session 8).
    near = S(1, (0.0, 8.0, 3.0), (2.0, 8.0, 3.0))
    far = S(2, (0.05, 10.0, 3.75), (-2.5, 10.0, 3.75), mode=Mode.ARRIVED)
    params = dataclasses.replace(P, speed_mps=cruise, apart_speed_mps=0.5)
    cmd, _ = plan_swarm([near, far], CAM, params, [M0, M0], 0.0)[0]
    assert cmd.mode == Mode.DETOUR and cmd.reason.rule == Rule.STARTUP_OVERLAP
    assert math.hypot(*cmd.velocity) == pytest.approx(max(cruise, 0.5))
    # Without an apart speed: the cruise speed, as in the paper.
    as_paper = dataclasses.replace(P, speed_mps=cruise)
    paper, _ = plan_swarm([near, far], CAM, as_paper, [M0, M0], 0.0)[0]
    assert math.hypot(*paper.velocity) == pytest.approx(cruise)
    # Apart is away: the gap grows along the faster way too.
    moved = np.array(near.position) + 0.1 * np.array(cmd.velocity)
    before = oracle.clearance(near.position, far.position, 0.12, silhouette="bounding")
    after = oracle.clearance(
        (moved[0], moved[1], moved[2]), far.position, 0.12, silhouette="bounding"
    )
    assert after > before


def test_the_apart_speed_is_checked_like_the_cruise_speed() -> None:
    for bad in (-0.1, math.nan, math.inf, 31.0, True):
        with pytest.raises(PlannerConfigError, match="apart_speed_mps"):
            dataclasses.replace(P, apart_speed_mps=bad).validate()


def test_a_drone_moving_apart_turns_away_from_an_arrived_neighbour_in_its_way() -> None:
    # Straight away from drone 2 is -x, where drone 3 has arrived 0.8 m off: the way apart
    # must keep clear of drone 3 as well (seen on the stand-in: a drone moved apart from one
    # peer straight into an arrived one).
    near = S(1, (0.0, 8.0, 3.0), (2.0, 8.0, 3.0))
    far = S(2, (0.05, 10.0, 3.75), (-2.5, 10.0, 3.75))
    parked = S(3, (-0.8, 8.0, 3.0), (-0.8, 8.0, 3.0), mode=Mode.ARRIVED)
    straight, _ = plan_swarm([near, far], CAM, P, [M0, M0], 0.0)[0]
    p0, q = np.array(near.position), np.array(parked.position)
    assert _gap_along(p0, np.array(straight.velocity), q) <= 0
    cmd, _ = plan_swarm([near, far, parked], CAM, P, [M0] * 3, 0.0)[0]
    assert cmd.mode == Mode.DETOUR and cmd.reason.rule == Rule.STARTUP_OVERLAP
    assert cmd.velocity[1] == 0.0
    v = np.array(cmd.velocity)
    assert _gap_along(p0, v, q) > 0
    moved = np.array(near.position) + 0.1 * v
    before = oracle.clearance(near.position, far.position, 0.12, silhouette="bounding")
    after = oracle.clearance(
        (moved[0], moved[1], moved[2]), far.position, 0.12, silhouette="bounding"
    )
    assert after > before  # still apart from drone 2
    drones = (
        DroneSpec(1, near.position, near.destination),
        DroneSpec(2, far.position, far.destination),
        DroneSpec(3, parked.position, parked.destination),
    )
    sc = Scenario(drones=drones, sim=SimSettings(max_time_s=30.0, allow_start_overlap=True))
    run = simulate_run(sc.validate(), 0)
    assert run.startup_overlaps == [(1, 2)]
    assert not run.overlap_pairs[:, 0, 2].any() and not run.overlap_pairs[:, 2, 0].any()
    assert run.overlap_frames == 0


def _arrived_around(
    centre: tuple[float, float, float], radius_m: float, degrees: Sequence[float]
) -> list[DroneState]:
    """Arrived drones (ids 3, 4, ...) around ``centre`` in its x-z plane."""
    out = []
    for k, a in enumerate(np.radians(np.asarray(degrees, dtype=float))):
        p = (centre[0] + radius_m * math.cos(a), centre[1], centre[2] + radius_m * math.sin(a))
        out.append(S(3 + k, p, p, mode=Mode.ARRIVED))
    return out


def test_a_drone_with_no_way_apart_holds() -> None:
    near = S(1, (0.0, 8.0, 3.0), (2.0, 8.0, 3.0))
    far = S(2, (0.05, 10.0, 3.75), (-2.5, 10.0, 3.75))
    ring = _arrived_around(near.position, 0.6, range(0, 360, 45))
    (c_near, _), (c_far, _) = plan_swarm([near, far, *ring], CAM, P, [M0] * 10, 0.0)[:2]
    assert c_near.mode == Mode.HOLD and c_near.velocity == (0.0, 0.0, 0.0)
    assert c_near.reason.rule == Rule.STARTUP_OVERLAP and "no way apart" in str(c_near.reason)
    assert c_far.mode == Mode.HOLD and c_far.velocity == (0.0, 0.0, 0.0)
    # Drone 2's image is inside the ring too: with drone 1 holding it has no way apart either.
    held = dataclasses.replace(near, mode=Mode.HOLD)
    c_far, _ = plan_swarm([held, far, *ring], CAM, P, [M0] * 10, 0.0)[1]
    assert c_far.mode == Mode.HOLD and "no way apart" in str(c_far.reason)


def test_the_farther_drone_moves_apart_clear_of_others_when_the_nearer_holds() -> None:
    near = S(1, (0.0, 8.0, 3.0), (2.0, 8.0, 3.0), mode=Mode.HOLD)
    far = S(2, (0.05, 10.0, 3.75), (-2.5, 10.0, 3.75))
    # Arrived drones beside drone 2's image on the side straight away from drone 1 (+x).
    side = _arrived_around((0.8, 10.0, 3.75), 0.2, (0.0, 90.0, 270.0))
    c_far, _ = plan_swarm([near, far, *side], CAM, P, [M0] * 5, 0.0)[1]
    assert c_far.mode == Mode.DETOUR and c_far.reason.rule == Rule.STARTUP_OVERLAP
    v = np.array(c_far.velocity)
    assert not (v[0] > 0.99 * P.speed_mps)  # not straight on into them
    for peer in side:
        assert _gap_along(np.array(far.position), v, np.array(peer.position)) > 0


def test_a_drone_does_not_move_apart_when_the_side_it_is_on_is_within_the_uncertainty() -> None:
    # The simulator's case (b), seed 17: drone 5 "moved apart" from an overlap in its widened
    # area, away from where drone 7 (held) was believed, and so into where drone 7 truly was,
    # 1.7 m of GNSS bias off. Their images' centres lay closer than 3 sigma of both.
    moving = dataclasses.replace(S(5, (-3.32, 12.79, 5.0), (3.0, 12.79, 5.0)), sigma_h_m=0.3,
                                 sigma_v_m=0.3)  # fmt: skip
    held = dataclasses.replace(S(7, (-1.25, 8.71, 3.24), (2.0, 8.71, 3.24), mode=Mode.HOLD),
                               sigma_h_m=0.3, sigma_v_m=0.3)  # fmt: skip
    cmd, _ = plan_swarm([moving, held], CAM, P, [M0, M0], 0.0)[0]
    assert cmd.reason.rule == Rule.STARTUP_OVERLAP and cmd.reason.opponent == 7
    assert cmd.mode == Mode.HOLD and cmd.velocity == (0.0, 0.0, 0.0)
    assert "no way apart known" in str(cmd.reason)
    # Known exactly (no shared sigma) and as far apart, it is no overlap at all: it flies.
    exact = [dataclasses.replace(x, sigma_h_m=0.0, sigma_v_m=0.0) for x in (moving, held)]
    cmd, _ = plan_swarm(exact, CAM, P, [M0, M0], 0.0)[0]
    assert cmd.mode in (Mode.CRUISE, Mode.DETOUR) and cmd.reason.rule != Rule.STARTUP_OVERLAP


def test_a_drone_moving_apart_near_the_edge_of_the_image_stays_detectable() -> None:
    # On PX4 a drone near the top of the image moved apart from a peer below it straight up,
    # out of the camera's view: it lost its camera measurements and, on GNSS alone too
    # uncertain to fly, hovered out of view. The way apart keeps it inside, as every command.
    y = 8.0
    z = (CAM.intrinsics.v_bounds[1] - 0.045) * y  # its disk some 16 px below the top edge
    own = S(1, (0.0, y, z), (2.0, y, z))
    below = S(2, (0.0, y, z - 0.15), (0.0, y, z - 0.15), mode=Mode.HOLD)
    assert CAM.check(own.position, P.drone_radius_m)
    assert not CAM.check((0.0, y, z + P.speed_mps * P.horizon_s), P.drone_radius_m)
    cmd, _ = step(own, below)
    assert cmd.reason.rule == Rule.STARTUP_OVERLAP and cmd.mode == Mode.DETOUR
    v = np.array(cmd.velocity)
    assert np.linalg.norm(v) > 0.5 * P.speed_mps
    for t in np.linspace(0.0, P.horizon_s, P.horizon_samples + 1):
        assert CAM.check(tuple(np.array(own.position) + v * t), P.drone_radius_m), t
    # Still apart: the overlap does not deepen.
    g0 = oracle.clearance(own.position, below.position, P.drone_radius_m, silhouette="bounding")
    after = tuple(np.array(own.position) + v * 0.5)
    assert oracle.clearance(after, below.position, P.drone_radius_m, silhouette="bounding") > g0


def test_uncertainty_widened_planning_keeps_a_held_drone_clear_on_the_truth() -> None:
    sc = Scenario()
    sim = dataclasses.replace(sc.sim, gnss_bias_h_m=1.0, gnss_tau_s=60.0, share_uncertainty=True)
    run = simulate_run(dataclasses.replace(sc, sim=sim).validate(), 17)
    assert run.overlap_frames == 0  # 39 before (a drone moved "apart" into a held one)


def test_startup_overlap_is_resolved_and_reported_by_the_simulator() -> None:
    drones = (
        DroneSpec(1, (0.0, 8.0, 3.0), (2.0, 8.0, 3.0)),
        DroneSpec(2, (0.05, 10.0, 3.75), (-2.5, 10.0, 3.75)),
    )
    sc = Scenario(drones=drones, sim=SimSettings(max_time_s=20.0, allow_start_overlap=True))
    run = simulate_run(sc.validate(), 0)
    assert run.startup_overlaps == [(1, 2)]
    assert run.arrived.all() and run.overlap_frames == 0
    assert run.overlap_pairs[0, 0, 1] and not run.overlap_pairs[-1].any()


def test_destination_in_a_stopped_drones_no_entry_area_is_reported() -> None:
    parked = S(2, (0.0, 10.0, 3.75), (0.0, 10.0, 3.75), mode=Mode.ARRIVED)
    own = S(1, (-0.6, 8.0, 3.0), (0.0, 8.0, 3.0))  # its destination hides behind drone 2
    cmd, _ = step(own, parked)
    assert cmd.mode == Mode.HOLD and cmd.velocity == (0.0, 0.0, 0.0)
    assert cmd.reason.rule == Rule.DESTINATION_BLOCKED and cmd.reason.opponent == 2
    assert "drone 2" in str(cmd.reason)
    # Held clear of the opponent, not circling it: and it resumes once the opponent leaves.
    assert oracle.clearance(own.position, parked.position, 0.12, silhouette="bounding") > 0
    left = dataclasses.replace(parked, position=(2.5, 10.0, 3.75))
    resumed, _ = step(own, left)
    assert resumed.mode == Mode.CRUISE


def test_simulator_reports_a_blocked_destination_with_the_opponent() -> None:
    drones = (
        DroneSpec(1, (-2.0, 8.0, 3.0), (0.0, 8.0, 3.0)),
        DroneSpec(2, (1.0, 10.0, 3.75), (0.0, 10.0, 3.75)),
    )
    run = simulate_run(Scenario(drones=drones, sim=SimSettings(max_time_s=10.0)).validate(), 0)
    assert run.arrived.tolist() == [False, True]
    assert run.blocked.tolist() == [True, False] and not run.deadlock
    assert run.last_reasons[0].rule == Rule.DESTINATION_BLOCKED
    assert run.last_reasons[0].opponent == 2
    assert run.overlap_frames == 0


def test_stale_peer_makes_even_the_nearer_drone_wait() -> None:
    fresh, _ = step(NEAR, Peer(FAR, age_s=0.0))
    assert fresh.mode == Mode.DETOUR
    stale, _ = step(NEAR, Peer(FAR, age_s=P.stale_after_s + 0.1))
    assert stale.mode == Mode.WAIT and stale.reason.rule == Rule.STALE_PEER
    assert stale.reason.opponent == 2


def test_a_stale_peers_area_grows_with_its_age() -> None:
    """Far enough from the path when fresh, inside it once it could have flown here."""
    beside = S(2, (0.5, 10.0, 3.75 + 0.45), (0.5, 10.0, 4.2))
    assert step(NEAR, Peer(beside, age_s=0.0))[0].mode == Mode.CRUISE
    old = step(NEAR, Peer(beside, age_s=P.stale_after_s + 1.5))[0]
    assert old.mode != Mode.CRUISE and old.reason.opponent == 2


# -- position uncertainty -------------------------------------------------------------------


def _sigma(state: DroneState, h: float, v: float | None = None) -> DroneState:
    return dataclasses.replace(state, sigma_h_m=h, sigma_v_m=h if v is None else v)


def test_a_peer_clear_of_the_path_is_in_the_way_once_its_uncertainty_is_counted() -> None:
    beside = S(2, (0.5, 10.0, 3.75 + 0.45), (0.5, 10.0, 4.2))
    assert step(NEAR, beside)[0].mode == Mode.CRUISE
    # 3 sigma of 0.15 m widen its area by about 0.45 m: the straight path would touch it
    cmd, _ = step(NEAR, _sigma(beside, 0.15, 0.05))
    assert cmd.mode != Mode.CRUISE and cmd.reason.opponent == 2
    # the same sigma counted 0 times is ignored
    ignore = dataclasses.replace(P, uncertainty_sigmas=0.0)
    assert step(NEAR, _sigma(beside, 0.15), params=ignore)[0].mode == Mode.CRUISE


def test_its_own_uncertainty_widens_the_drone_s_own_area_too() -> None:
    beside = S(2, (0.5, 10.0, 3.75 + 0.45), (0.5, 10.0, 4.2))
    assert step(NEAR, beside)[0].mode == Mode.CRUISE
    cmd, _ = step(_sigma(NEAR, 0.15), beside)
    assert cmd.mode != Mode.CRUISE and cmd.reason.opponent == 2


def test_the_widening_counts_the_larger_of_the_horizontal_and_vertical_sigma() -> None:
    beside = S(2, (0.5, 10.0, 3.75 + 0.45), (0.5, 10.0, 4.2))
    h_only, _ = step(NEAR, _sigma(beside, 0.15, 0.0))
    v_only, _ = step(NEAR, _sigma(beside, 0.0, 0.15))
    assert h_only == v_only and h_only.mode != Mode.CRUISE


def test_a_drone_whose_uncertainty_exceeds_what_its_position_allows_holds_and_says_why() -> None:
    # 3 x 1 m at 8 m: about 3 m / 8 m x 554 px = 210 px, more than the 150 px allowed
    alone = _sigma(S(1, (-2.0, 8.0, 3.0), (2.0, 11.0, 4.0)), 1.0, 0.5)
    cmd, _ = step(alone)
    assert cmd.mode == Mode.HOLD and cmd.velocity == (0.0, 0.0, 0.0)
    assert cmd.reason.rule == Rule.POSITION_UNCERTAIN
    assert "3 sigma (3.00 m) widens its area by 2" in cmd.reason.detail
    assert "allowed 150 px (max_uncertainty_px)" in cmd.reason.detail
    # farther from the camera the same uncertainty is allowed: it flies
    far = _sigma(S(1, (-2.0, 30.0, 3.0), (2.0, 31.0, 4.0)), 1.0, 0.5)
    assert step(far)[0].mode == Mode.CRUISE
    # and with a looser bound it flies where it is too
    loose = dataclasses.replace(P, max_uncertainty_px=400.0)
    assert step(alone, params=loose)[0].mode == Mode.CRUISE


def test_a_peer_s_sway_widens_its_area_as_a_position_error_of_that_size_would() -> None:
    beside = S(2, (0.5, 10.0, 3.75 + 0.45), (0.5, 10.0, 4.2))
    assert step(NEAR, Peer(beside))[0].mode == Mode.CRUISE
    swaying, _ = step(NEAR, Peer(beside, sway_m=0.45))
    assert swaying.mode != Mode.CRUISE and swaying.reason.opponent == 2
    # The same metres as 3 sigma of a shared error: the same decision.
    assert swaying == step(NEAR, _sigma(beside, 0.15))[0]
    # Counted whatever uncertainty_sigmas is: it is a bound on where the peer may go.
    ignore = dataclasses.replace(P, uncertainty_sigmas=0.0)
    assert step(NEAR, Peer(beside, sway_m=0.45), params=ignore)[0].mode != Mode.CRUISE


def test_a_peer_s_sway_does_not_make_the_side_it_is_on_a_guess() -> None:
    # On PX4 a drone moving apart from a hovering peer held "no way apart known" within 0.6 s,
    # because the peer's sway counted as uncertainty about where it was; both then hovered,
    # and their holds swayed them into each other. The sway widens the area; the side is
    # known from the states.
    moving = S(5, (-3.32, 12.79, 5.0), (3.0, 12.79, 5.0))
    held = S(7, (-1.25, 8.71, 3.24), (2.0, 8.71, 3.24), mode=Mode.HOLD)
    as_sigma, _ = step(moving, _sigma(held, 0.3))
    assert as_sigma.mode == Mode.HOLD and "no way apart known" in str(as_sigma.reason)
    cmd, _ = step(moving, Peer(held, sway_m=0.9))
    assert cmd.reason.rule == Rule.STARTUP_OVERLAP and cmd.reason.opponent == 7
    assert cmd.mode == Mode.DETOUR and cmd.velocity != (0.0, 0.0, 0.0)
    # Away from the held peer: its image grows apart from the peer's.
    v = np.array(cmd.velocity)
    g0 = oracle.clearance(moving.position, held.position, 0.6, silhouette="bounding")
    after = tuple(float(c) for c in np.array(moving.position) + v * 0.5)
    assert oracle.clearance(after, held.position, 0.6, silhouette="bounding") > g0


@pytest.mark.parametrize("bad", [math.nan, -0.1, math.inf])
def test_a_sway_that_is_not_a_number_from_0_holds_the_drone(bad: float) -> None:
    cmd, _ = step(NEAR, Peer(FAR, sway_m=bad))
    assert cmd.mode == Mode.HOLD and cmd.reason.rule == Rule.INVALID_STATE


@pytest.mark.parametrize("bad", [math.nan, -0.1, math.inf])
def test_an_uncertainty_that_is_not_a_number_from_0_holds_the_drone(bad: float) -> None:
    cmd, _ = step(_sigma(NEAR, bad), FAR)
    assert cmd.mode == Mode.HOLD and cmd.reason.rule == Rule.INVALID_STATE
    cmd, _ = step(NEAR, _sigma(FAR, bad))
    assert cmd.mode == Mode.HOLD and cmd.reason.rule == Rule.INVALID_STATE


def test_commands_keep_a_detectable_drone_detectable() -> None:
    """The straight path passes closer than r_min (2 m): the drone leaves it to stay seen."""
    own = S(1, (-2.0, 1.5, 0.0), (2.0, 1.5, 0.0))
    assert CAM.check(own.position, 0.12) and CAM.check(own.destination, 0.12)
    assert not CAM.check((0.0, 1.5, 0.0), 0.12)
    cmd, _ = step(own)
    assert cmd.mode == Mode.DETOUR and cmd.reason.rule == Rule.DETECTABLE_RANGE
    t = np.linspace(0.0, P.horizon_s, P.horizon_samples + 1)[:, None]
    path = np.array(own.position) + t * np.array(cmd.velocity)
    assert CAM.detectable_mask(path, 0.12).all()


def test_simulated_flights_stay_detectable() -> None:
    drones = (DroneSpec(1, (-2.0, 1.5, 0.0), (2.0, 1.5, 0.0)),)
    run = simulate_run(Scenario(drones=drones, sim=SimSettings(max_time_s=5.0)).validate(), 0)
    assert CAM.detectable_mask(run.positions[:, 0, :], 0.12).all()
    for seed in range(3):
        run = simulate_run(Scenario(), seed)
        flat = run.positions.reshape(-1, 3)
        assert CAM.detectable_mask(flat, 0.12).all()


def test_a_path_past_the_near_limit_still_arrives() -> None:
    """Start and destination are detectable, and so is a way round (over the top, or further
    from the camera): a detour that kept its depth would hold here for ever."""
    drones = (DroneSpec(1, (-2.0, 1.5, 0.0), (2.0, 1.5, 0.0)),)
    run = simulate_run(Scenario(drones=drones, sim=SimSettings(max_time_s=30.0)).validate(), 0)
    assert run.arrived.all(), run.last_reasons


def test_a_peer_with_a_non_finite_position_is_not_ignored() -> None:
    ghost = dataclasses.replace(FAR, position=(math.nan, 10.0, 3.75))
    try:
        cmd, _ = step(NEAR, ghost)
    except ValueError as e:
        assert "nan" in str(e).lower()
        return
    assert cmd.mode in (Mode.WAIT, Mode.HOLD)


# -- determinism: identical inputs, identical outputs -----------------------------------------


def _bits(out: tuple[Command, PlannerMemory]) -> tuple[object, ...]:
    cmd, mem = out
    return (tuple(float(v).hex() for v in cmd.velocity), cmd.mode, cmd.reason, mem)


@st.composite
def planning_inputs(
    draw: st.DrawFn,
) -> tuple[list[DroneState], list[float], list[PlannerMemory], float]:
    states, _ = draw(fresh_swarms())
    n = len(states)
    ages = draw(st.lists(st.sampled_from([0.0, 0.1, 0.6, 1.5]), min_size=n, max_size=n))
    mems = [
        PlannerMemory(
            wait_started=draw(st.none() | st.floats(0.0, 9.0)),
            forced_detour=draw(st.booleans()),
            detour_side=draw(st.sampled_from([-1, 0, 1])),
            detour_opponent=draw(st.none() | st.sampled_from([s.drone_id for s in states])),
        )
        for _ in range(n)
    ]
    return states, ages, mems, draw(st.floats(0.0, 10.0))


@PROPS
@given(inputs=planning_inputs(), data=st.data())
def test_plan_step_equals_plan_swarm_bit_for_bit_in_any_peer_order(
    inputs: tuple[list[DroneState], list[float], list[PlannerMemory], float], data: st.DataObject
) -> None:
    states, ages, mems, now = inputs
    swarm = plan_swarm(states, CAM, P, mems, now, ages)
    again = plan_swarm(states, CAM, P, mems, now, ages)
    assert [_bits(o) for o in swarm] == [_bits(o) for o in again]
    for i, own in enumerate(states):
        peers = [
            Peer(s, age_s=a) for k, (s, a) in enumerate(zip(states, ages, strict=True)) if k != i
        ]
        shuffled = data.draw(st.permutations(peers))
        one = plan_step(own, shuffled, CAM, P, mems[i], now)
        assert _bits(one) == _bits(swarm[i]), (i, own.drone_id)


@PROPS
@given(inputs=planning_inputs(), data=st.data())
def test_plan_swarm_does_not_depend_on_the_order_of_the_drones(
    inputs: tuple[list[DroneState], list[float], list[PlannerMemory], float], data: st.DataObject
) -> None:
    states, ages, mems, now = inputs
    order = data.draw(st.permutations(list(range(len(states)))))
    base = plan_swarm(states, CAM, P, mems, now, ages)
    perm = plan_swarm(
        [states[k] for k in order], CAM, P, [mems[k] for k in order], now, [ages[k] for k in order]
    )
    for pos, k in enumerate(order):
        assert _bits(perm[pos]) == _bits(base[k])


@PROPS
@given(swarm=fresh_swarms())
def test_the_scalar_oracle_agrees_on_which_paths_are_clear(
    swarm: tuple[list[DroneState], list[float]],
) -> None:
    """Where the oracle's look-ahead finds no conflict (and the path stays detectable) the
    planner cruises straight; where the planner says 'path clear' with no opponent, the oracle
    finds no conflict."""
    states, _ = swarm
    stationary = (Mode.WAIT, Mode.HOLD, Mode.ARRIVED)
    scalar = [
        oracle.ScalarDrone(s.drone_id, s.position, s.velocity, s.destination, s.mode in stationary)
        for s in states
    ]
    conflicts = oracle.planner_conflicts(
        scalar,
        speed_mps=P.speed_mps,
        drone_radius_m=P.drone_radius_m,
        horizon_s=P.horizon_s,
        horizon_samples=P.horizon_samples,
        margin_px=P.margin_px,
        fx_px=CAM.intrinsics.fx_px,
        control_period_s=P.control_period_s,
        stale_after_s=P.stale_after_s,
        silhouette=P.silhouette,
    )
    out = plan_swarm(states, CAM, P, [M0] * len(states), 0.0)
    t = np.linspace(0.0, P.horizon_s, P.horizon_samples + 1)[:, None]
    for s, found, (cmd, _) in zip(states, conflicts, out, strict=True):
        if cmd.mode == Mode.ARRIVED:
            continue
        said_clear = cmd.reason.rule == Rule.PATH_CLEAR and cmd.reason.opponent is None
        if cmd.mode == Mode.CRUISE and said_clear:
            assert not found, (s.drone_id, found)
        if not found:
            d = np.subtract(s.destination, s.position)
            dist = float(np.linalg.norm(d))
            v = d / dist * min(P.speed_mps, dist / P.control_period_s)
            stop = dist / float(np.linalg.norm(v))
            path = np.array(s.position) + np.minimum(t, stop) * v
            if CAM.detectable_mask(path, P.drone_radius_m).all() or not CAM.check(
                s.position, P.drone_radius_m
            ):
                assert cmd.mode == Mode.CRUISE, (s.drone_id, cmd)


# -- bad parameters ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"drone_radius_m": 0.0}, "drone_radius_m must be a finite number > 0, got 0.0"),
        ({"drone_radius_m": -0.12}, "drone_radius_m must be a finite number > 0, got -0.12"),
        ({"wait_timeout_s": 0.0}, "wait_timeout_s must be a finite number > 0, got 0.0"),
        ({"wait_timeout_s": -1.0}, "wait_timeout_s must be a finite number > 0, got -1.0"),
        ({"speed_mps": math.nan}, "speed_mps must be a finite number > 0, got nan"),
        ({"horizon_s": math.inf}, "horizon_s must be a finite number > 0, got inf"),
        ({"margin_px": -1.0}, "margin_px must be a finite number >= 0, got -1.0"),
        ({"horizon_samples": 0}, "horizon_samples must be a whole number in [1, 64], got 0"),
        ({"detour_directions": 4}, "detour_directions must be a whole number in [8, 256], got 4"),
        (
            {"min_detour_speed_fraction": 1.5},
            "min_detour_speed_fraction must be in (0, 1], got 1.5",
        ),
        (
            {"silhouette": "ellipse"},
            "silhouette must be one of ('paper', 'bounding'), got 'ellipse'",
        ),
        (
            {"control_period_s": 2.0, "horizon_s": 1.5},
            "control_period_s (2.0 s) must not exceed horizon_s",
        ),
        ({"arrival_tolerance_m": 5.0}, "arrival_tolerance_m (5.0 m) is larger than"),
        ({"uncertainty_sigmas": -1.0}, "uncertainty_sigmas must be a finite number >= 0, got -1.0"),
        ({"uncertainty_sigmas": 12.0}, "uncertainty_sigmas must be at most 10"),
        ({"max_uncertainty_px": 0.0}, "max_uncertainty_px must be a finite number > 0, got 0.0"),
    ],
)
def test_bad_parameters_are_refused_with_the_value_and_what_is_allowed(
    change: dict[str, object], words: str
) -> None:
    with pytest.raises(PlannerConfigError) as err:
        dataclasses.replace(P, **change).validate()  # type: ignore[arg-type]
    assert words in str(err.value)


def test_default_parameters_are_valid() -> None:
    assert PlannerParams().validate() == PlannerParams()


@pytest.mark.parametrize("change", [{"drone_radius_m": -0.12}, {"wait_timeout_s": 0.0}])
def test_planning_with_bad_parameters_is_refused(change: dict[str, float]) -> None:
    bad = dataclasses.replace(P, **change)  # type: ignore[arg-type]
    with pytest.raises(PlannerConfigError):
        step(NEAR, FAR, params=bad)


def test_a_detour_s_side_outlives_a_moment_of_cruising_and_no_more() -> None:
    # A drone that backed away from a chain until its look-ahead cleared came back, detoured
    # and chose its side afresh (tests/runner/test_supervisor.py, the low drone beside a
    # column): the side it went round by is kept for SIDE_MEMORY_S after its last detour.
    me = DroneState(1, 1, 10.0, (0.0, 6.0, 2.0), (0.0, 0.0, 0.0), (2.0, 6.0, 2.0), Mode.CRUISE)
    detoured = PlannerMemory(detour_side=-1, detour_opponent=5, detour_at=10.0 - SIDE_MEMORY_S / 2)
    cmd, memory = plan_step(me, [], CAM, P, detoured, 10.0)
    assert cmd.mode == Mode.CRUISE
    assert (memory.detour_side, memory.detour_opponent) == (-1, 5)
    assert memory.detour_at == detoured.detour_at  # its age runs from the detour, not renewed
    later = dataclasses.replace(me, stamp=10.0 + SIDE_MEMORY_S)
    _, memory = plan_step(later, [], CAM, P, memory, 10.0 + SIDE_MEMORY_S)
    assert memory == PlannerMemory()
