"""The planner's first implementation, drone by drone, kept as a reference for the tests.

``flight.planner`` plans the whole swarm as array code; this is the same algorithm written one
drone and one candidate at a time, as it was before it was vectorised. The tests hold the two
together: same modes, rules, opponents and memories, velocities equal to rounding.
"""
# ruff: noqa
# mypy: ignore-errors

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from flight._state import DroneState, Mode, Peer, Vec3
from flight.camera import Camera, FloatArray
from flight.planner import (
    APART_TURNS_DEG, NEAR_PLANE_M, SIDE_MEMORY_S, Command, PlannerMemory, PlannerParams, Reason, Rule,
)

# Only the planner's public names: its private helpers may be restructured at will, so the
# reference has its own (the planner's numpy arithmetic, without its C kernels).

_STATIONARY = frozenset({Mode.WAIT, Mode.ARRIVED, Mode.HOLD, Mode.LANDED})


@dataclass
class _Swarm:
    ids: npt.NDArray[np.int64]
    pos: FloatArray
    vel: FloatArray  # zero when stationary
    dest: FloatArray
    stationary: npt.NDArray[np.bool_]
    offline: npt.NDArray[np.bool_]
    age: FloatArray
    ignore: npt.NDArray[np.bool_]  # landed
    arrived: npt.NDArray[np.bool_]
    holding: npt.NDArray[np.bool_]
    invalid: npt.NDArray[np.bool_]
    reported_vel: FloatArray
    sigma: FloatArray  # max(sigma_h, sigma_v)


def _swarm_from(states, ages):
    n = len(states)
    table = np.array(
        [(*s.position, *s.velocity, *s.destination, s.sigma_h_m, s.sigma_v_m) for s in states],
        dtype=np.float64,
    ).reshape(n, 11)
    ids = np.array([s.drone_id for s in states], dtype=np.int64)
    modes = [s.mode for s in states]
    offline = np.array([not s.online for s in states], dtype=bool)
    pos = table[:, 0:3].copy()
    pos[:, 1] = np.maximum(pos[:, 1], NEAR_PLANE_M)  # seen from the near plane, never nearer
    dest = table[:, 6:9]
    stationary = np.array([m in _STATIONARY for m in modes], dtype=bool) | offline
    vel = np.where(stationary[:, None], 0.0, table[:, 3:6])
    age = np.asarray(ages, np.float64)
    sig = table[:, 9:11]
    invalid = ~(np.isfinite(pos).all(1) & np.isfinite(vel).all(1) & np.isfinite(dest).all(1))
    invalid |= ~np.isfinite(age)
    invalid |= ~(np.isfinite(sig).all(1) & (sig >= 0).all(1))
    sigma = np.maximum(sig[:, 0], sig[:, 1])
    parked = np.array([0.0, 1e9, 0.0])  # far behind every test
    return _Swarm(
        ids=ids,
        pos=np.where(invalid[:, None], parked, pos),
        vel=np.where(invalid[:, None], 0.0, vel),
        dest=np.where(invalid[:, None], parked, dest),
        stationary=stationary,
        offline=offline,
        age=np.where(invalid, 0.0, age),
        ignore=np.array([m is Mode.LANDED for m in modes], dtype=bool),
        arrived=np.array([m is Mode.ARRIVED for m in modes], dtype=bool),
        holding=np.array([m is Mode.HOLD for m in modes], dtype=bool),
        invalid=invalid,
        reported_vel=table[:, 3:6],
        sigma=np.where(invalid, 0.0, sigma),
    )


def _sample_times(params):
    """Now, one control period ahead, then evenly to the horizon."""
    k = np.arange(params.horizon_samples + 1, dtype=np.float64)
    return np.insert(k * (params.horizon_s / params.horizon_samples), 1, params.control_period_s)


def _predict(pos, vel, dest, t):
    """Positions (..., K, 3) along straight motion that stops at the destination."""
    to_go = dest - pos
    speed = np.sqrt(vel[..., 0] * vel[..., 0] + vel[..., 1] * vel[..., 1] + vel[..., 2] * vel[..., 2])
    remaining = np.sqrt(
        to_go[..., 0] * to_go[..., 0] + to_go[..., 1] * to_go[..., 1] + to_go[..., 2] * to_go[..., 2]
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        t_stop = np.where(speed > 0, remaining / speed, 0.0)
    tt = np.minimum(t[None, :] if pos.ndim == 2 else t, t_stop[..., None])
    return pos[..., None, :] + vel[..., None, :] * tt[..., None]


def _cos_edge(p, r):
    """cos(theta + alpha): theta off the optical axis, alpha the sphere's angular radius."""
    lateral2 = p[..., 0] ** 2 + p[..., 2] ** 2
    r2 = lateral2 + p[..., 1] ** 2
    sin_a2 = np.minimum(np.asarray(r) ** 2 / r2, 1.0)
    cos = (p[..., 1] * np.sqrt(1.0 - sin_a2) - np.sqrt(lateral2) * np.sqrt(sin_a2)) / np.sqrt(r2)
    return np.maximum(cos, 1e-9)


def _radius(p, radius_m, params):
    """Normalised image radius: d_r / y (the paper's silhouette) or the sphere's bounding
    disk, d_r / (y cos(theta + alpha))."""
    y = np.maximum(p[..., 1], 1e-6)
    r = np.asarray(radius_m, dtype=np.float64)
    if params.silhouette == "paper":
        return r / y
    safe = np.where((p[..., 1] > 1e-6)[..., None], p, np.array([0.0, 1e-6, 0.0]))
    return r / (y * _cos_edge(safe, r))


def _gap(a, b, ra_m, rb_m, params, margin):
    """Image clearance between drones at a and b (..., 3); <= 0 means overlap."""
    ya = np.maximum(a[..., 1], 1e-6)
    yb = np.maximum(b[..., 1], 1e-6)
    du = a[..., 0] / ya - b[..., 0] / yb
    dv = a[..., 2] / ya - b[..., 2] / yb
    return np.sqrt(du * du + dv * dv) - (_radius(a, ra_m, params) + _radius(b, rb_m, params) + margin)


def _limit_rows(v, limit):
    s = np.sqrt(np.einsum("ij,ij->i", v, v))
    return v * np.where(s > limit, limit / np.maximum(s, 1e-12), 1.0)[:, None]


def _kept(memory, now):
    """A step with no memory of its own keeps only a recent detour's side and opponent."""
    if memory.detour_side != 0 and memory.detour_at is not None and now - memory.detour_at <= SIDE_MEMORY_S:
        return PlannerMemory(detour_side=memory.detour_side, detour_opponent=memory.detour_opponent,
                             detour_at=memory.detour_at)
    return PlannerMemory()


def _vec(v):
    a = np.asarray(v, dtype=np.float64)
    return (float(a[0]), float(a[1]), float(a[2]))


def plan_step_reference(own, peers, camera, params, memory, now):
    states = [own] + [pe.state for pe in peers if pe.state.drone_id != own.drone_id]
    ages = [0.0] + [pe.age_s for pe in peers if pe.state.drone_id != own.drone_id]
    return _plan_rows(np.array([0]), _swarm_from(states, ages), [memory], camera, params, now)[0]


def plan_swarm_reference(states, camera, params, memories, now, ages=None):
    swarm = _swarm_from(states, ages if ages is not None else [0.0] * len(states))
    return _plan_rows(np.arange(len(states)), swarm, memories, camera, params, now)


def _plan_rows(
    rows: npt.NDArray[np.int64],
    swarm: _Swarm,
    memories: Sequence[PlannerMemory],
    camera: Camera,
    params: PlannerParams,
    now: float,
) -> list[tuple[Command, PlannerMemory]]:
    """Plan for the drones at ``rows`` of ``swarm``; each sees every other column as a peer.

    Everything per pair (row, column) is elementwise, and reductions over columns are order
    independent (ties broken by drone id), so a drone's result does not depend on which other
    rows are planned in the same call, nor on the order of its peers.
    """
    t = _sample_times(params)
    margin = params.margin_px / camera.intrinsics.fx_px
    # Each drone's radius, widened by k sigma |p| / y for the uncertainty it shares.
    sigma = np.maximum(swarm.sigma, 0.0) if swarm.sigma.size else np.zeros(swarm.ids.size)
    dist_cam = np.linalg.norm(swarm.pos, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(swarm.pos[:, 1] > 1e-6, dist_cam / swarm.pos[:, 1], 1.0)
    widen = params.uncertainty_sigmas * sigma * factor
    col_r = params.drone_radius_m + params.position_uncertainty_m + widen
    base_r = col_r[rows]
    stale = (swarm.age > params.stale_after_s) & ~swarm.offline
    # A stale peer could have flown this far since its state was measured.
    peer_r = col_r + np.where(
        stale, np.minimum(swarm.age - params.stale_after_s, 2.0) * params.speed_mps, 0.0
    )
    # Two hypotheses per peer, side by side on the time axis: it keeps its reported velocity,
    # or it stops where it is. A peer may change its mind at any tick (it plans too), and a
    # path must be clear under both for this drone to take it.
    k_half = t.size
    peer_paths = np.concatenate(
        [_predict(swarm.pos, swarm.vel, swarm.dest, t), np.repeat(swarm.pos[:, None, :], k_half, 1)],
        axis=1,
    )  # (N, 2K, 3)
    t = np.concatenate([t, t])

    # Broad phase: a peer is a neighbour of a planning drone if their images could come
    # within reach over the horizon, whatever velocity (up to the cruise speed) the drone
    # picks. Only neighbours can conflict, so the rest is left out of every later test.
    w_all = swarm.pos[:, [0, 2]] / np.maximum(swarm.pos[:, 1:2], 1e-6)
    w_paths = peer_paths[..., [0, 2]] / np.maximum(peer_paths[..., 1:2], 1e-6)
    peer_reach = np.sqrt(((w_paths - w_all[:, None, :]) ** 2).sum(-1)).max(1) + _radius(
        peer_paths, peer_r[:, None], params
    ).max(1)
    own = swarm.pos[rows]
    travel = params.moving_apart_mps * params.horizon_s
    y_low = own[:, 1] - travel
    w_own = w_all[rows]
    rho_own = _radius(own, base_r, params)
    with np.errstate(divide="ignore", invalid="ignore"):
        own_reach = np.where(
            (y_low > 0.1 * own[:, 1]) & (_cos_edge(own, base_r) > 0.3),
            travel * (1 + np.sqrt((w_own**2).sum(1))) / y_low + 2.0 * rho_own * own[:, 1] / y_low,
            np.inf,
        )
    sep = np.sqrt(((w_own[:, None, :] - w_all[None, :, :]) ** 2).sum(-1))
    neighbour = sep <= own_reach[:, None] + peer_reach[None, :] + margin
    neighbour &= ~swarm.ignore[None, :]
    neighbour[np.arange(rows.size), rows] = False

    # Vectorised pass over all planning drones: who simply cruises or has arrived.
    dest = swarm.dest[rows]
    to_go = dest - own
    dist = np.sqrt((to_go**2).sum(1))
    speed = np.minimum(params.speed_mps, dist / params.control_period_s)
    if params.approach_gain_per_s > 0:
        closing = np.where(dist > 0, (swarm.reported_vel[rows] * to_go).sum(1) / np.maximum(dist, 1e-300), 0.0)
        lead = np.maximum(dist - params.approach_lag_s * np.maximum(closing, 0.0), 0.0)
        speed = np.minimum(speed, params.approach_gain_per_s * lead)
    v_straight = np.where(
        (dist > 0)[:, None], to_go / np.maximum(dist, 1e-12)[:, None] * speed[:, None], 0.0
    )
    own_paths = _predict(own, v_straight, dest, t)  # (R, 2K, 3)
    r_idx, c_idx = np.nonzero(neighbour)
    overlap_now = np.zeros(rows.size, dtype=bool)
    conflict = np.zeros(rows.size, dtype=bool)
    if r_idx.size:
        g_now = _gap(own[r_idx], swarm.pos[c_idx], base_r[r_idx], peer_r[c_idx], params, margin)
        overlap_now[r_idx[g_now <= 0.0]] = True
        g_path = _gap(own_paths[r_idx], peer_paths[c_idx], base_r[r_idx][:, None],
                      peer_r[c_idx][:, None], params, margin)
        conflict[r_idx[(g_path <= 0.0).any(1)]] = True
    detectable_now = camera.detectable_mask(own, params.drone_radius_m, params.silhouette)
    path_inside = camera.detectable_mask(own_paths, params.drone_radius_m, params.silhouette).all(1)
    range_ok = ~detectable_now | path_inside
    arrived = dist <= params.arrival_tolerance_m
    if params.arrival_speed_mps > 0:
        arrived &= ~(np.linalg.norm(swarm.reported_vel[rows], axis=1) > params.arrival_speed_mps)
    simple_arrived = ~overlap_now & arrived
    simple_cruise = ~overlap_now & ~arrived & ~conflict & range_ok

    widen_px = camera.intrinsics.fx_px * widen[rows] / np.maximum(own[:, 1], 1e-6)
    results: list[tuple[Command, PlannerMemory]] = []
    for k, (row, memory) in enumerate(zip(rows.tolist(), memories, strict=True)):
        if widen_px[k] > params.max_uncertainty_px:
            k_sigma = params.uncertainty_sigmas * float(sigma[row])
            why = (f"{params.uncertainty_sigmas:g} sigma ({k_sigma:.2f} m) widens its area by "
                   f"{widen_px[k]:.0f} px at {own[k, 1]:.1f} m from the camera; allowed "
                   f"{params.max_uncertainty_px:g} px (max_uncertainty_px)")
            results.append((Command((0.0, 0.0, 0.0), Mode.HOLD,
                                    Reason(Rule.POSITION_UNCERTAIN, None, why)),
                            replace(memory, wait_started=None)))
            continue
        if simple_arrived[k]:
            results.append((Command((0.0, 0.0, 0.0), Mode.ARRIVED, Reason(Rule.ARRIVED)), _kept(memory, now)))
            continue
        if simple_cruise[k]:
            results.append(
                (Command(_vec(v_straight[k]), Mode.CRUISE, Reason(Rule.PATH_CLEAR)), _kept(memory, now))
            )
            continue
        cols = np.nonzero(neighbour[k])[0]
        cols = cols[np.argsort(swarm.ids[cols], kind="stable")]  # peer order never matters
        results.append(
            _plan_one(int(swarm.ids[row]), swarm.pos[row], swarm.dest[row], memory, swarm, cols,
                      peer_paths, peer_r, stale, t, margin, float(base_r[k]), camera, params, now,
                      widen, row)
        )
    return results


def _nearer(y_a: float, id_a: int, y_b: npt.NDArray[np.float64], id_b: npt.NDArray[np.int64],
            eps: float) -> npt.NDArray[np.bool_]:
    """Is b nearer the camera than a? Ties (within eps) go to the lower drone id."""
    return np.asarray((y_b < y_a - eps) | ((np.abs(y_b - y_a) <= eps) & (id_b < id_a)), bool)


def _first_by_time_then_id(times: FloatArray, ids: npt.NDArray[np.int64]) -> int:
    """Index of the earliest entry, ties broken by the lowest id (order independent)."""
    best = np.min(times)
    candidates = np.nonzero(times == best)[0]
    return int(candidates[np.argmin(ids[candidates])])


def _plan_one(
    own_id: int, p: FloatArray, dest: FloatArray, memory: PlannerMemory, swarm: _Swarm,
    cols: npt.NDArray[np.intp], peer_paths: FloatArray, peer_r: FloatArray,
    stale: npt.NDArray[np.bool_], t: FloatArray, margin: float, base_r: float,
    camera: Camera, params: PlannerParams, now: float, widen: FloatArray, row: int,
) -> tuple[Command, PlannerMemory]:
    zero: Vec3 = (0.0, 0.0, 0.0)
    to_go = dest - p
    dist = float(math.sqrt(float(to_go @ to_go)))
    ids = swarm.ids[cols]

    # The drone's image against each peer, now.
    gap_now = _gap(p[None, :], swarm.pos[cols], base_r, peer_r[cols], params, margin)
    overlapping = gap_now <= 0.0
    if overlapping.any():
        j = _first_by_time_then_id(gap_now, ids)  # the deepest overlap
        opp = int(ids[j])
        nearer = _nearer(float(p[1]), own_id, swarm.pos[cols][overlapping, 1], ids[overlapping],
                         params.tie_epsilon_m)
        nearer &= ~swarm.stationary[cols][overlapping]  # one that stays put will not move apart
        if nearer.any():
            return (
                Command(zero, Mode.HOLD, Reason(Rule.STARTUP_OVERLAP, opp, "farther drone holds")),
                replace(memory, wait_started=None),
            )
        # Which side of an overlapping peer this drone is on is a guess where their images'
        # centres lie within the reach of their shared uncertainties: it holds.
        q = swarm.pos[cols][overlapping]
        yp, yq = max(p[1], 1e-6), np.maximum(q[:, 1], 1e-6)
        sep = np.hypot(p[0] / yp - q[:, 0] / yq, p[2] / yp - q[:, 2] / yq)
        reach = _radius(p, widen[row], params) + _radius(q, widen[cols][overlapping], params)
        if ((reach > 0.0) & (sep < reach)).any():
            why = "no way apart known: the images lie within their shared uncertainty"
            return (
                Command(zero, Mode.HOLD, Reason(Rule.STARTUP_OVERLAP, opp, why)),
                replace(memory, wait_started=None),
            )
        away = _away_direction(p, swarm.pos[cols][overlapping], swarm.ids[cols][overlapping])
        inside_now = bool(camera.detectable_mask(p, params.drone_radius_m, params.silhouette))
        v = _way_apart(p, away, gap_now, overlapping, peer_paths[cols], peer_r[cols], t, margin,
                       base_r, params, camera if inside_now else None)
        if v is None:
            why = ("no way apart: each enters another drone's area, deepens the overlap or leaves "
                   "the detectable range")
            return (
                Command(zero, Mode.HOLD, Reason(Rule.STARTUP_OVERLAP, opp, why)),
                replace(memory, wait_started=None),
            )
        return (
            Command(_vec(v), Mode.DETOUR, Reason(Rule.STARTUP_OVERLAP, opp, "nearer drone moves apart")),
            replace(memory, wait_started=None),
        )

    own_vel = swarm.reported_vel[int(np.nonzero(swarm.ids == own_id)[0][0])]
    slow_enough = params.arrival_speed_mps <= 0 or not (
        float(np.linalg.norm(own_vel)) > params.arrival_speed_mps
    )
    if dist <= params.arrival_tolerance_m and slow_enough:
        return Command(zero, Mode.ARRIVED, Reason(Rule.ARRIVED)), _kept(memory, now)

    # Straight velocity, slowing so as not to overshoot within one control period.
    speed = min(params.speed_mps, dist / params.control_period_s)
    if params.approach_gain_per_s > 0:
        closing = max(float(own_vel @ to_go) / dist, 0.0)
        speed = min(speed, params.approach_gain_per_s * max(dist - params.approach_lag_s * closing, 0.0))
    v_straight = to_go / dist * speed
    own_path = _predict(p[None, :], v_straight[None, :], dest[None, :], t)[0]  # (K, 3)
    gaps = _gap(own_path[None, :, :], peer_paths[cols], base_r, peer_r[cols][:, None], params, margin)
    conflict_k = gaps <= 0.0  # (M, K)
    conflicting = conflict_k.any(axis=1)
    detectable_now = bool(camera.detectable_mask(p, params.drone_radius_m, params.silhouette))

    range_ok = True
    if detectable_now:
        range_ok = bool(camera.detectable_mask(own_path, params.drone_radius_m, params.silhouette).all())

    if not conflicting.any() and range_ok:
        return (
            Command(_vec(v_straight), Mode.CRUISE, Reason(Rule.PATH_CLEAR)),
            _kept(memory, now),
        )

    # Who is the opponent: the earliest conflict (then lowest id).
    k_half = t.size // 2
    first_k = np.minimum(
        np.where(conflict_k[:, :k_half].any(1), np.argmax(conflict_k[:, :k_half], axis=1), k_half),
        np.where(conflict_k[:, k_half:].any(1), np.argmax(conflict_k[:, k_half:], axis=1), k_half),
    )
    first_t = np.where(conflicting, first_k.astype(np.float64), np.inf)
    if conflicting.any():
        j = _first_by_time_then_id(first_t, ids)
        opponent: int | None = int(ids[j])
    else:
        j, opponent = -1, None

    peers_conf = cols[conflicting]
    dest_blocked = _destination_blocked(dest, swarm, cols, peer_r, base_r, params, margin)
    if dest_blocked is not None and (
        opponent == dest_blocked or dist < 4 * (params.drone_radius_m + base_r) + 0.5
    ):
        b_col = cols[swarm.ids[cols] == dest_blocked][0]
        genuine = bool(swarm.arrived[b_col] or swarm.offline[b_col])
        sits = cols[swarm.holding[cols]]
        if sits.size:
            g = _gap(swarm.dest[sits], p[None, :], peer_r[sits], base_r, params, margin)
            if (g <= 0).any():
                on = sits[g <= 0]
                g_on = g[g <= 0]
                t_col = on[_first_by_time_then_id(g_on, swarm.ids[on])]
                t_id = int(swarm.ids[t_col])
                if genuine or t_id < own_id:
                    t_j = int(np.nonzero(cols == t_col)[0][0])
                    return _detour(own_id, p, dest, v_straight, memory, swarm, cols, peer_paths,
                                   peer_r, t, margin, base_r, camera, params, Rule.MAKE_WAY,
                                   t_id, t_j, detectable_now, now, make_way_from=swarm.dest[t_col])
        return (
            Command(zero, Mode.HOLD, Reason(Rule.DESTINATION_BLOCKED, dest_blocked,
                                            "destination lies in its no-entry area")),
            replace(memory, wait_started=None),
        )

    rule = Rule.DETECTABLE_RANGE
    if conflicting.any():
        conf_ids = swarm.ids[peers_conf]
        conf_t = np.append(_sample_times(params), np.inf)[first_t[conflicting].astype(np.int64)]
        nearer = _nearer(float(p[1]), own_id, swarm.pos[peers_conf, 1], conf_ids,
                         params.tie_epsilon_m)
        moving = ~swarm.stationary[peers_conf]
        stale_conf = stale[peers_conf]
        # The paper's rule: the farther drone waits for a nearer one that is moving (it will
        # detour), and for a peer whose state is stale (it may be anywhere near).
        yield_to = (nearer & moving) | stale_conf
        soon = conf_t <= params.wait_horizon_s + 1e-12
        wait_started = memory.wait_started if memory.wait_started is not None else now
        timeout = params.wait_timeout_s * (1 + 0.15 * (own_id % 5))
        if memory.forced_detour:
            rule = Rule.WAIT_TIMEOUT
        elif (yield_to & soon).any():
            if now - wait_started < timeout:
                sel = yield_to & soon
                k = _first_by_time_then_id(conf_t[sel], conf_ids[sel])
                why = Rule.STALE_PEER if stale_conf[sel][k] else Rule.FARTHER_WAITS
                return (
                    Command(zero, Mode.WAIT, Reason(why, int(conf_ids[sel][k]))),
                    replace(memory, wait_started=wait_started),
                )
            rule = Rule.WAIT_TIMEOUT
        elif (~yield_to).any():
            sel = ~yield_to
            k = _first_by_time_then_id(conf_t[sel], conf_ids[sel])
            opponent = int(conf_ids[sel][k])
            j = int(np.nonzero(cols == peers_conf[sel][k])[0][0])
            rule = Rule.NEARER_DETOURS if moving[sel][k] else Rule.OPPONENT_STATIONARY
        elif range_ok:
            # Only conflicts beyond the wait horizon, with nearer drones that will detour.
            k = _first_by_time_then_id(conf_t, conf_ids)
            return (
                Command(_vec(v_straight), Mode.CRUISE,
                        Reason(Rule.PATH_CLEAR, int(conf_ids[k]), "the nearer drone detours ahead")),
                _kept(memory, now),
            )

    return _detour(own_id, p, dest, v_straight, memory, swarm, cols, peer_paths, peer_r, t,
                   margin, base_r, camera, params, rule, opponent, j, detectable_now, now)


def _destination_blocked(
    dest: FloatArray, swarm: _Swarm, cols: npt.NDArray[np.intp], peer_r: FloatArray,
    base_r: float, params: PlannerParams, margin: float,
) -> int | None:
    still = cols[swarm.stationary[cols]]
    if still.size == 0:
        return None
    g = _gap(dest[None, :], swarm.pos[still], base_r, peer_r[still], params, margin)
    if not (g <= 0).any():
        return None
    return int(swarm.ids[still][_first_by_time_then_id(g, swarm.ids[still])])


def _away_direction(p: FloatArray, others: FloatArray, other_ids: npt.NDArray[np.int64]) -> FloatArray:
    """Unit x-z direction that moves p's image away from the others' (start-up overlap)."""
    y = p[1]
    push = np.zeros(2)
    for q in others:
        c = q[[0, 2]] * (y / max(q[1], 1e-6))  # its no-entry centre in our plane
        d = p[[0, 2]] - c
        n = math.hypot(d[0], d[1])
        push += d / n if n > 1e-9 else np.array([1.0, 0.0])
    n = math.hypot(push[0], push[1])
    u = push / n if n > 1e-9 else np.array([1.0, 0.0])
    return np.array([u[0], 0.0, u[1]])


def _way_apart(p, away, gap_now, overlapping, peer_paths, peer_r, t, margin, base_r, params,
               camera=None):
    """The first turn from straight away (APART_TURNS_DEG) that deepens none of the overlaps
    (were those peers to stop), enters no other peer's area over the horizon and, given the
    camera (the drone detectable now), stays detectable; None if none."""
    k_half = t.size // 2
    for turn in APART_TURNS_DEG:
        a = math.radians(turn)
        c, sn = math.cos(a), math.sin(a)
        v = np.array([away[0] * c - away[2] * sn, 0.0, away[0] * sn + away[2] * c])
        v = v * params.moving_apart_mps
        path = p[None, :] + v[None, :] * t[:, None]  # (2K, 3): both halves at the same instants
        gaps = _gap(path[None, :, :], peer_paths, base_r, peer_r[:, None], params, margin)
        deepens = (gaps[overlapping][:, k_half + 1 :] < gap_now[overlapping][:, None] - 1e-12).any()
        later = np.concatenate([gaps[~overlapping][:, 1:k_half], gaps[~overlapping][:, k_half + 1 :]], 1)
        if camera is not None and not camera.detectable_mask(
            path[:k_half], params.drone_radius_m, params.silhouette
        ).all():
            continue
        if not deepens and not (later <= 0.0).any():
            return v
    return None


def _chain(own_id, start, swarm, peer_r, own_rho, margin, params):
    """The columns whose areas are linked to column ``start``'s, two by two, by gaps a disk of
    image radius ``own_rho`` cannot pass through; only drones that will not move chain."""
    if not swarm.stationary[start]:
        return [start]
    others = [j for j in range(swarm.ids.size)
              if swarm.ids[j] != own_id and not swarm.ignore[j] and swarm.stationary[j]]
    w = {j: swarm.pos[j][[0, 2]] / max(float(swarm.pos[j][1]), 1e-6) for j in others + [start]}
    r = {j: (own_rho + float(_radius(swarm.pos[j], float(peer_r[j]), params)) + margin) * 1.1
         for j in others + [start]}
    members, todo = [start], [start]
    while todo:
        i = todo.pop()
        for j in others:
            if j not in members and math.hypot(*(w[i] - w[j])) < r[i] + r[j]:
                members.append(j)
                todo.append(j)
    return members


def _detour(
    own_id: int, p: FloatArray, dest: FloatArray, v_straight: FloatArray, memory: PlannerMemory,
    swarm: _Swarm, cols: npt.NDArray[np.intp], peer_paths: FloatArray, peer_r: FloatArray,
    t: FloatArray, margin: float, base_r: float, camera: Camera, params: PlannerParams,
    rule: Rule, opponent: int | None, opp_col: int, detectable_now: bool, now: float,
    make_way_from: FloatArray | None = None,
) -> tuple[Command, PlannerMemory]:
    """Move around the no-entry areas in the own x-z plane, keeping the depth motion.

    Moving in the x-z plane at a given depth speed is moving the drone's image: with
    ``w = (x, z) / y``, ``dw/dt = (v_xz - w v_y) / y``. The candidates are therefore image
    directions around the drone's image, converted back to x-z velocities; the straight path's
    image is the segment from ``w`` to the destination's image, so the detour that turns least
    from that segment is the shorter way around the no-entry area.
    """
    speed = params.speed_mps
    y = float(p[1])
    w = p[[0, 2]] / y
    w_dest = dest[[0, 2]] / max(float(dest[1]), 1e-6)
    to_goal = w_dest - w
    if math.hypot(to_goal[0], to_goal[1]) > 1e-9:
        base_angle = math.atan2(to_goal[1], to_goal[0])
    elif opp_col >= 0:
        away = _away_direction(p, swarm.pos[cols][opp_col:opp_col + 1], swarm.ids[cols][opp_col:opp_col + 1])
        base_angle = math.atan2(away[2], away[0])
    else:
        base_angle = 0.0
    if make_way_from is not None:
        off = w - make_way_from[[0, 2]] / max(float(make_way_from[1]), 1e-6)
        base_angle = math.atan2(off[1], off[0]) if math.hypot(off[0], off[1]) > 1e-9 else 0.0
    n_dir = params.detour_directions
    angles = base_angle + 2 * math.pi * np.arange(n_dir) / n_dir
    # Exact image tangents to the opponent's chain (its disk, and those linked to it by gaps
    # this drone's disk cannot pass through), widened a little: the shorter way around.
    shadow = np.zeros(n_dir, dtype=bool)
    chain_ids: set[int] = set()
    if opp_col >= 0:
        q = swarm.pos[cols][opp_col]
        wq = q[[0, 2]] / max(float(q[1]), 1e-6)
        own_rho = float(_radius(p, base_r, params))
        reach = float(own_rho + _radius(q, float(peer_r[cols][opp_col]), params))
        reach = (reach + margin) * 1.1
        d = wq - w
        dn = math.hypot(d[0], d[1])
        a0 = math.atan2(d[1], d[0])
        members = _chain(own_id, int(cols[opp_col]), swarm, peer_r, own_rho, margin, params)
        chain_ids = {int(swarm.ids[j]) for j in members}
        lo, hi, any_usable = 0.0, 0.0, False
        for j in members:
            qj = swarm.pos[j]
            wj = qj[[0, 2]] / max(float(qj[1]), 1e-6)
            rj = (own_rho + float(_radius(qj, float(peer_r[j]), params)) + margin) * 1.1
            dj = math.hypot(wj[0] - w[0], wj[1] - w[1])
            if dj <= rj:
                continue
            rel = math.atan2(math.sin(math.atan2(wj[1] - w[1], wj[0] - w[0]) - a0),
                             math.cos(math.atan2(wj[1] - w[1], wj[0] - w[0]) - a0))
            daj = math.asin(min(rj / dj, 1.0))
            lo = min(lo, rel - daj) if any_usable else rel - daj
            hi = max(hi, rel + daj) if any_usable else rel + daj
            any_usable = True
        if dn > reach and hi - lo < 2 * math.pi - 1e-6:
            if len(members) >= 2:
                rel = np.angle(np.exp(1j * (angles - a0)))
                shadow = ((rel > lo) & (rel < hi)) | (rel - 2 * math.pi > lo) | (rel + 2 * math.pi < hi)
            angles = np.concatenate([np.array([a0 + hi, a0 + lo]), angles])
            shadow = np.concatenate([np.zeros(2, dtype=bool), shadow])
    v_y = float(v_straight[1])
    # Image speed: that of the straight path, but at least a fraction of the cruise speed.
    img_speed = max(float(np.hypot(*((v_straight[[0, 2]] - w * v_y) / y))),
                    params.min_detour_speed_fraction * speed / y)
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    depth = params.min_detour_speed_fraction * speed
    groups = (v_y, 0.0, depth, -depth) if rule == Rule.DETECTABLE_RANGE else (v_y, 0.0)
    cands = []
    for vy in groups:
        v_xz = y * img_speed * dirs + w[None, :] * vy
        c = np.stack([v_xz[:, 0], np.full(len(angles), vy), v_xz[:, 1]], axis=1)
        cands.append(_limit_rows(c, speed))  # scaling keeps the image direction
    cand = np.concatenate(cands)
    n_c = cand.shape[0]
    paths = p[None, None, :] + cand[:, None, :] * t[None, :, None]  # (C, K, 3)
    gaps = _gap(paths[:, None, :, :], peer_paths[cols][None, :, :, :], base_r,
                peer_r[cols][None, :, None], params, margin)  # (C, M, K)
    worst = gaps.min(axis=(1, 2)) if cols.size else np.full(n_c, np.inf)
    free = worst > 0.0
    if detectable_now:
        inside = camera.detectable_mask(paths, params.drone_radius_m, params.silhouette).all(axis=1)
        free &= inside
    # Cost: turn away from the goal direction, a penalty for leaving the committed side,
    # and a little for dropping the depth motion.
    all_angles = np.concatenate([angles] * len(groups))
    dev = np.angle(np.exp(1j * (all_angles - base_angle)))
    side = np.sign(dev)
    group = np.arange(n_c) // len(angles)
    cost = np.abs(dev) + 0.05 * (group >= 1) + 0.1 * (group >= 2)
    cost = cost + np.where(np.concatenate([shadow] * len(groups)), math.pi, 0.0)
    same_opp = opponent is not None and memory.detour_opponent in chain_ids
    if memory.detour_side != 0 and same_opp:
        cost = cost + np.where(side == -memory.detour_side, math.pi, 0.0)
    forced = rule == Rule.WAIT_TIMEOUT
    if free.any():
        cost_free = np.where(free, cost, np.inf)
        k = int(np.argmin(cost_free))  # first minimum: deterministic
        chosen_side = int(side[k]) if side[k] != 0 else (memory.detour_side or 1)
        mem = PlannerMemory(
            wait_started=None, forced_detour=forced, detour_side=chosen_side,
            detour_opponent=opponent, detour_at=now,
        )
        return Command(_vec(cand[k]), Mode.DETOUR, Reason(rule, opponent)), mem
    # Nowhere free: hover if hovering is safe, else back away from whatever closes in.
    hover = p[None, None, :] + np.zeros((1, t.size, 3))
    hover_gap = _gap(hover, peer_paths[cols], base_r, peer_r[cols][:, None], params, margin)
    if cols.size == 0 or hover_gap.min() > 0.0:
        return (
            Command((0.0, 0.0, 0.0), Mode.HOLD, Reason(Rule.NO_FREE_DIRECTION, opponent)),
            replace(memory, forced_detour=forced, wait_started=memory.wait_started or None),
        )
    k = int(np.argmax(np.where(np.isfinite(worst), worst, -np.inf)))
    return (
        Command(_vec(cand[k]), Mode.DETOUR, Reason(Rule.ESCAPE, opponent)),
        replace(memory, forced_detour=forced),
    )


