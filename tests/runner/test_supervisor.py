"""Each rule of ``flight.supervisor``, pure: inputs in, decision out (no vehicle, no bus)."""

from __future__ import annotations

import math

import pytest

from flight import DroneState, Mode, Peer
from flight.camera import Camera
from flight.planner import PlannerParams
from flight.supervisor import (
    COLUMN_ID_BASE,
    Action,
    ExitCode,
    Fence,
    Inputs,
    Phase,
    SafetyConfig,
    SupervisorState,
    check_bounds,
    check_envelope,
    decide,
    select_peers,
    takeoff_blockers,
)

CAM = Camera.simulation()
P = PlannerParams(arrival_tolerance_m=0.3, position_uncertainty_m=0.3, margin_px=4.0)
CFG = SafetyConfig(link_loss_after_s=2.0)
FLY = SupervisorState(phase=Phase.FLY)


def own(pos: tuple[float, float, float] = (0.0, 6.0, 2.0)) -> DroneState:
    return DroneState(1, 1, 0.0, pos, (0.0, 0.0, 0.0), (2.0, 6.0, 2.0), Mode.CRUISE)


def peer(drone_id: int, pos: tuple[float, float, float], *, mode: Mode = Mode.CRUISE,
         online: bool = True, age: float = 0.0, silent: float | None = None,
         replayed: bool = False) -> Peer:  # fmt: skip
    s = DroneState(drone_id, 1, 0.0, pos, (0.5, 0.0, 0.0), pos, mode, online)
    return Peer(s, age, silent, replayed)


def step(state: SupervisorState, now: float, **kw: object) -> object:
    inputs = Inputs(now=now, **{"own": own(), "position_silent_s": 0.0, "bus_connected": True,
                                "peers": [], **kw})  # type: ignore[arg-type]  # fmt: skip
    return decide(state, inputs, CFG, drone_id=1, camera=CAM, params=P)


def test_not_flying_means_no_command() -> None:
    d = step(SupervisorState(), 0.0)
    assert d.action == Action.NONE  # type: ignore[attr-defined]


def test_no_fresh_own_state_hovers_then_fails_with_code_8() -> None:
    d = step(FLY, 0.0, own=None, position_silent_s=1.0)
    assert d.action == Action.HOVER  # type: ignore[attr-defined]
    d = step(FLY, 0.0, own=None, position_silent_s=3.5)
    assert d.action == Action.FAIL and d.exit_code == ExitCode.VEHICLE_ERROR  # type: ignore[attr-defined]


def test_a_congested_broker_is_a_hover_not_a_link_loss() -> None:
    # Not connected (our echo is late) but states still arrive: late, not lost.
    state = SupervisorState(phase=Phase.FLY, link_lost_since=0.0)
    d = step(state, 100.0, bus_connected=False, bus_silent_s=0.3)
    assert d.action == Action.HOVER  # type: ignore[attr-defined]


def test_broker_lost_hovers_then_applies_the_link_loss_policy() -> None:
    d = step(FLY, 10.0, bus_connected=False)
    assert d.action == Action.HOVER and d.notes  # type: ignore[attr-defined]
    state = d.state  # type: ignore[attr-defined]
    d = step(state, 11.9, bus_connected=False)
    assert d.action == Action.HOVER  # type: ignore[attr-defined]
    d = step(d.state, 12.0, bus_connected=False)  # type: ignore[attr-defined]
    assert d.action == Action.LAND and d.exit_code == ExitCode.LINK_LOST  # type: ignore[attr-defined]
    assert "2.0 s" in d.message  # type: ignore[attr-defined]


def test_hover_policy_hovers_on() -> None:
    cfg = SafetyConfig(link_loss="hover", link_loss_after_s=1.0)
    inputs = Inputs(now=100.0, own=own(), position_silent_s=0.0, bus_connected=False, peers=[])
    state = SupervisorState(phase=Phase.FLY, link_lost_since=0.0)
    d = decide(state, inputs, cfg, drone_id=1, camera=CAM, params=P)
    assert d.action == Action.HOVER


def test_broker_back_waits_for_fresh_peers_but_not_for_ever() -> None:
    lost = SupervisorState(phase=Phase.FLY, link_lost_since=5.0)
    stale = [peer(2, (-3.0, 9.0, 2.0), age=2.0)]
    d = step(lost, 10.0, peers=stale)
    assert d.action == Action.HOVER and "waiting for fresh" in str(d.command.reason)  # type: ignore[attr-defined]
    d = step(d.state, 14.9, peers=stale)  # type: ignore[attr-defined]
    assert d.action == Action.HOVER  # type: ignore[attr-defined]
    d = step(d.state, 15.1, peers=stale)  # type: ignore[attr-defined]
    assert d.action == Action.FLY  # type: ignore[attr-defined]


def test_arrival_switches_to_holding_the_destination() -> None:
    d = step(FLY, 0.0, own=own((2.0, 6.0, 2.0)))
    assert d.action == Action.HOLD_DESTINATION and d.state.phase == Phase.HOLD  # type: ignore[attr-defined]


def test_peer_selection_by_what_each_peer_said() -> None:
    peers = [
        peer(2, (1.0, 8.0, 2.0)),  # live, fresh
        peer(3, (2.0, 8.0, 2.0), age=3600.0, replayed=True),  # an hour-old leftover
        peer(4, (3.0, 8.0, 2.0), mode=Mode.ARRIVED, online=False, age=math.inf),  # ended holding
        peer(5, (4.0, 8.0, 2.0), online=False, age=7.0),  # died flying
        peer(6, (5.0, 8.0, 2.0), age=9.0, silent=9.0),  # silent without a will
        peer(7, (6.0, 8.0, 2.0), age=1e9, silent=0.0),  # talks, but says it is ancient
        peer(8, (7.0, 8.0, 2.0), mode=Mode.LANDED),
    ]
    sel = select_peers(peers, CFG, ground_z=-1.0, own_id=1)
    assert sel.leftovers == [3]
    assert sel.static == [4]
    assert sel.columns == [5, 6]
    assert sel.stale == [7]
    by_id = {p.state.drone_id: p for p in sel.peers}
    assert 8 not in by_id and 3 not in by_id
    assert by_id[4].age_s == 0.0 and not by_id[4].state.online
    assert by_id[7].age_s == CFG.peer_lost_after_s  # no peer widens its area without bound
    column = [p for p in sel.peers if p.state.drone_id // 100 == (COLUMN_ID_BASE + 500) // 100]
    zs = sorted(p.state.position[2] for p in column)
    assert zs[0] == pytest.approx(-1.0) and zs[-1] < 2.0 and len(zs) == 15


def test_the_fence_cuts_the_velocity_that_would_leave_it() -> None:
    fence = Fence((-5.0, 1.0, -0.5), (5.0, 20.0, 4.0), 30.0)
    v, cut = fence.clip((0.0, 10.0, 3.9), (0.0, 0.0, 1.0))
    assert cut and v[2] == pytest.approx(0.1)  # brakes to stop at the ceiling within 1 s
    v, cut = fence.clip((0.0, 10.0, 4.5), (0.0, 0.0, 1.0))
    assert cut and v[2] == pytest.approx(-0.3)  # outside: back at a walking pace
    v, cut = fence.clip((0.0, 10.0, 2.0), (0.3, -0.2, 0.1))
    assert not cut and v == (0.3, -0.2, 0.1)
    v, cut = fence.clip((0.0, 29.9, 2.0), (0.0, 1.0, 0.0))
    assert cut and v[1] < 0.2  # the sphere of the detectable range


def test_the_envelope_refuses_with_numbers() -> None:
    env, reasons = check_envelope(CAM, P, (0.0, -2.0, -1.0), (0.0, -2.0, 2.0), (2.0, 6.0, 2.0))
    assert env is None and any("y = -2.00 m" in r for r in reasons)
    env, reasons = check_envelope(CAM, P, (0.0, 5.0, -1.0), (0.0, 5.0, 2.0), (2.0, 6.0, 2.0))
    assert env is not None and not reasons
    assert env.ceiling_z == pytest.approx(5.0)
    env, reasons = check_envelope(CAM, P, (0.0, 5.0, -1.0), (0.0, 5.0, 2.0), (2.0, 6.0, 2.0),
                                  ceiling_m=2.0)  # fmt: skip
    assert env is None and "ceiling of 2 m" in reasons[0]


def test_bounds_name_the_value_and_the_range() -> None:
    with pytest.raises(ValueError, match=r"stale_after_s = 1e\+300 is out of range; allowed: "
                                         r"\[0.05, 5\] s"):  # fmt: skip
        check_bounds("stale_after_s", 1e300)
    with pytest.raises(ValueError, match="out of range"):
        check_bounds("peer_lost_after_s", True)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="link-loss policy 'fly on'"):
        SafetyConfig(link_loss="fly on").validate()  # type: ignore[arg-type]


# -- a dead peer's descent column is flown around as one area -------------------------------


def _fly_past_a_column(
    start: tuple[float, float, float], dest: tuple[float, float, float],
    dead: tuple[float, float, float], lag_s: float, seconds: float,
) -> tuple[float | None, list[tuple[float, float, float]], list[Peer]]:  # fmt: skip
    """Drone 1 flown as the runner plans it (its flight parameters, 0.4 m/s), the vehicle
    following each command with a first-order lag, past drone 2 that died flying at ``dead``.
    Returns when it arrived (None: not within ``seconds``), its track and what it flew around."""
    from flight.planner import PlannerMemory, plan_step
    from flight.runner import flight_params

    params = flight_params(PlannerParams(), CFG.rate_hz, 0.4)
    dt = params.control_period_s
    died = DroneState(2, 9, 0.0, dead, (0.0, 0.0, 0.0), (0.2, 7.0, 3.8), Mode.CRUISE, False)
    sel = select_peers([Peer(died, 3.0)], CFG, ground_z=-1.0, own_id=1)
    pos, vel, memory, t = list(start), [0.0, 0.0, 0.0], PlannerMemory(), 0.0
    track: list[tuple[float, float, float]] = []
    follow = 1.0 - math.exp(-dt / lag_s)
    while t < seconds:
        me = DroneState(1, len(track) + 1, t, tuple(pos), tuple(vel), dest, Mode.CRUISE)  # type: ignore[arg-type]
        cmd, memory = plan_step(me, sel.peers, CAM, params, memory, t)
        if cmd.mode == Mode.ARRIVED:
            return t, track, sel.peers
        vel = [v + (c - v) * follow for v, c in zip(vel, cmd.velocity, strict=True)]
        pos = [x + v * dt for x, v in zip(pos, vel, strict=True)]
        track.append((pos[0], pos[1], pos[2]))
        t += dt
    return None, track, sel.peers


def _worst_clearance(track: list[tuple[float, float, float]], obstacles: list[Peer]) -> float:
    """The smallest image clearance (normalised) of the track against what it flew around."""
    from flight.overlap import separation_matrix

    column = [o.state.position for o in obstacles]
    return min(
        float(separation_matrix([p, *column], CAM, P.drone_radius_m)[0, 1:].min())
        for p in track
    )


@pytest.mark.parametrize(("dead_z", "lag_s"), [(3.65, 0.3), (3.79, 0.3), (3.65, 0.6), (3.79, 0.6)])
def test_a_drone_goes_over_a_dead_peer_s_descent_column_not_to_and_fro_beside_it(
    dead_z: float, lag_s: float
) -> None:
    # Seen on PX4 (test_one_runner_killed...): drone 2 died climbing in drone 1's path; drone 1
    # detoured round each area of its descent column by turns, the shorter way round one
    # leading along the column and the next one's back, for 110 s beside it. The column goes
    # down to the ground, so the way past it is over the top.
    start, dest = (-2.5, 5.0, 2.1), (3.0, 5.0, 2.5)
    arrived, track, obstacles = _fly_past_a_column(
        start, dest, (0.55, 7.08, dead_z), lag_s, 60.0
    )  # fmt: skip
    assert arrived is not None and arrived < 30.0, track[-1]
    assert len(obstacles) > 20  # the peer and the obstacles of its way down
    worst = _worst_clearance(track, obstacles)
    assert worst > 0.0, worst * CAM.intrinsics.fx_px
    # It went over the top: its image rose above the dead peer's.
    assert max(p[2] / p[1] for p in track) > dead_z / 7.08


@pytest.mark.parametrize(
    ("start_z", "dest_z"), [(0.0, 0.2), (-0.3, -0.2), (0.5, 0.6), (-0.5, -0.5)]
)
def test_a_drone_low_beside_a_tall_column_goes_over_it_not_down_and_up_beside_it(
    start_z: float, dest_z: float
) -> None:
    # Low beside a column that reaches the ground, the shorter way round its nearest area was
    # down; at the ground it turned up, backed away until its look-ahead cleared, cruised at
    # the column again and chose afresh, down: down and up beside it for good (none of the
    # four arrived in 90 s). The detour's side now outlives a moment of cruising.
    dead_z = 3.65
    arrived, track, obstacles = _fly_past_a_column(
        (-2.5, 5.0, start_z), (3.0, 5.0, dest_z), (0.55, 7.08, dead_z), 0.3, 90.0
    )  # fmt: skip
    assert arrived is not None and arrived < 60.0, track[-1]
    worst = _worst_clearance(track, obstacles)
    assert worst > 0.0, worst * CAM.intrinsics.fx_px
    assert max(p[2] / p[1] for p in track) > dead_z / 7.08


# -- the take-off waits for a clear top of its column ------------------------------------------


def test_a_drone_waits_on_the_ground_while_a_peer_hovers_where_its_take_off_ends() -> None:
    top = (0.0, 6.0, 2.0)

    def blockers(*peers: Peer) -> list[int]:
        return takeoff_blockers(top, peers, CFG, CAM, P, ground_z=-1.0, own_id=1)

    # A runner that ended mid-flight left its vehicle holding right there (offline, CRUISE):
    assert blockers(peer(2, (0.1, 6.0, 2.1), online=False)) == [2]
    # ... or a live peer passes in front of it, nearer the camera (same image place):
    assert blockers(peer(3, (0.0, 3.0, 1.0))) == [3]
    # Clear: a peer elsewhere in the image, one that landed, a leftover of another mission,
    # one at or behind the camera plane (out of the image), and our own retained state.
    assert blockers(peer(2, (3.0, 6.0, 2.0))) == []
    assert blockers(peer(2, (0.1, 6.0, 2.1), mode=Mode.LANDED)) == []
    assert blockers(peer(2, (0.1, 6.0, 2.1), online=False, age=3600.0, replayed=True)) == []
    assert blockers(peer(2, (0.0, -1.0, 2.0))) == []
    assert blockers(peer(1, top)) == []
    # The column below a dead peer is its way down, not in the way of this take-off's top:
    assert blockers(peer(2, (0.0, 6.0, 5.0), online=False)) == []


def test_the_take_off_waits_with_the_hold_sway_of_both_drones() -> None:
    # The 32-drone benchmark (run 3): a peer held its destination 0.75 m beside where this
    # drone's take-off ends, within the planner's margins (0.3 m, 4 px); its PX4 position hold
    # swayed its published position clear for a moment, this drone took off, and the two held
    # drones, each swaying up to 0.64 m, overlapped on the truth for minutes.
    top = (0.0, 6.0, 2.0)
    dest = (0.75, 6.0, 2.0)

    def holding(at: tuple[float, float, float], mode: Mode = Mode.ARRIVED) -> Peer:
        s = DroneState(2, 1, 0.0, at, (0.0, 0.0, 0.0), dest, mode)
        return Peer(s, 0.0)

    def blockers(p: Peer, cfg: SafetyConfig = CFG) -> list[int]:
        return takeoff_blockers(top, [p], cfg, CAM, P, ground_z=-1.0, own_id=1)

    # Swayed 0.3 m away from its destination: it still holds there, and comes back.
    assert blockers(holding((1.05, 6.0, 2.0))) == [2]
    # Clear with the margins alone, not with both drones' sway: a held peer 1.2 m away.
    assert blockers(holding((1.2, 6.0, 2.0), Mode.HOLD)) == [2]
    assert blockers(holding((1.2, 6.0, 2.0), Mode.HOLD), SafetyConfig(hold_sway_m=0.0)) == []
    # Beyond both sways and the margins: clear.
    assert blockers(holding((2.8, 6.0, 2.0), Mode.HOLD)) == []
    with pytest.raises(ValueError, match=r"hold_sway_m = 6 is out of range; allowed: \[0, 5\] m"):
        SafetyConfig(hold_sway_m=6).validate()


def test_a_hovering_peer_is_flown_around_with_its_sway() -> None:
    # A peer hovering for safety is pinned by PX4's position hold and sways, and so is a dead
    # runner's vehicle, left holding where the runner ended; this drone may itself begin to
    # hover at any tick. One that holds its destination is not widened: the destinations are
    # drawn at the margins, and a neighbour's could then never be reached. Nor is a flying
    # one: two drones flying to neighbouring destinations made way for each other for minutes.
    peers = [peer(2, (1.0, 6.0, 2.0), mode=Mode.HOLD), peer(3, (1.0, 6.0, 2.0)),
             peer(4, (-1.0, 6.0, 2.0), online=False),
             peer(5, (-1.0, 6.0, 4.0), mode=Mode.ARRIVED, online=False),
             peer(6, (-1.0, 6.0, 4.0), mode=Mode.ARRIVED),
             peer(7, (2.0, 6.0, 2.0), mode=Mode.WAIT), peer(8, (3.0, 6.0, 2.0), mode=Mode.DETOUR),
             peer(9, (3.0, 6.0, 3.0), mode=Mode.HOLD, silent=CFG.peer_lost_after_s + 1),
             ]  # fmt: skip
    sel = select_peers(peers, CFG, ground_z=-1.0, own_id=1)
    sway = {p.state.drone_id: p.sway_m for p in sel.peers if p.state.drone_id < COLUMN_ID_BASE}
    assert sway == {2: CFG.hold_sway_m, 3: 0.0, 4: CFG.hold_sway_m, 5: 0.0, 6: 0.0,
                    7: 0.0, 8: 0.0, 9: CFG.hold_sway_m}  # fmt: skip
    # The sway is a bound on where the peer may go, not an uncertainty about where it is: the
    # shared sigmas pass unchanged.
    assert all(p.state.sigma_h_m == p.state.sigma_v_m == 0.0 for p in sel.peers)
    none = select_peers(peers, SafetyConfig(hold_sway_m=0.0), ground_z=-1.0, own_id=1)
    assert all(p.sway_m == 0.0 for p in none.peers)
