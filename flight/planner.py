"""The positioning algorithm (paper section "Algorithm"), one deterministic step at a time.

Every drone flies the straight line to its destination. When that path, looked ahead over a
horizon, enters a no-entry area (the image disks of this drone and an opponent would touch,
``flight.overlap``), the drone identifies the opponent: if ``y_own < y_other`` it moves around
the no-entry area by the shorter side in its own x-z plane, keeping its depth motion; otherwise
it stops and waits, restarts when its path is clear, and after a wait timeout moves around the
area too.

What the paper leaves open is decided here (each has a test in ``tests/core/test_planner.py``):

* **"About to enter"**: the straight path is checked at ``horizon_samples + 1`` instants over
  ``horizon_s`` against every peer's predicted motion (its reported velocity, stopped at its
  destination; zero for a peer that is waiting, holding, arrived or offline).
* **Ties** ``y_own == y_other`` (within ``tie_epsilon_m``): the lower drone id counts as nearer.
  The nearer-than relation is then a strict total order, so the waits-for graph has no cycle:
  two drones never wait for each other and three-drone cycles cannot form.
* **Several opponents**: the detour is chosen among candidate velocities checked against *all*
  peers over the horizon; the drone waits if any conflicting opponent is nearer and moving.
* **Waiting is only for opponents that will move**: an opponent that is itself waiting,
  holding, arrived or offline will not clear the path, so the drone detours at once.
* **Waiting drones that block each other** (possible only through stale or inconsistent
  views): the wait timeout differs by drone id (``wait_timeout_s * (1 + 0.15 (id mod 5))``), so
  one of them moves first and the other sees it move.
* **Drones that start overlapping**: the nearer moves straight apart in its x-z plane, the
  farther holds; the command's reason says so (``Rule.STARTUP_OVERLAP``).
* **Destination blocked**: a destination inside the no-entry area of a peer that stays put
  (arrived, holding or offline) is reported with that opponent (``Rule.DESTINATION_BLOCKED``);
  the drone holds clear of the opponent instead of circling it, and resumes when it leaves.
* **Detectable range and field of view**: no command leads the drone, within the horizon, to a
  position that is not detectable (``Camera.detectable_mask``) when it is detectable now.
* **Stale peers** (state older than ``stale_after_s``): their area is widened by the distance
  they could have flown since, and the drone waits rather than moves toward them.

The step is a pure function of its inputs: the same own state, peers, camera, parameters,
memory and time give bit-identical outputs, whether one drone's runner calls :func:`plan_step`
or the simulator calls :func:`plan_swarm` for all drones (they share :func:`_plan_rows`).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from flight._state import DroneState, Mode, Peer, Vec3
from flight.camera import SILHOUETTE_MODELS, Camera, FloatArray, SilhouetteModel, _cos_edge

# Peers in these modes are not going to move on their own soon.
_STATIONARY_MODES = frozenset({Mode.WAIT, Mode.ARRIVED, Mode.HOLD, Mode.LANDED})


class PlannerConfigError(ValueError):
    """Planner parameters that cannot work together, with what is allowed."""


class Rule(enum.StrEnum):
    """Which rule decided a command."""

    PATH_CLEAR = "path clear"
    ARRIVED = "arrived"
    NEARER_DETOURS = "nearer drone detours"
    FARTHER_WAITS = "farther drone waits"
    WAIT_TIMEOUT = "wait timeout: detour"
    OPPONENT_STATIONARY = "opponent will not move: detour"
    STALE_PEER = "peer state stale: wait"
    STARTUP_OVERLAP = "start-up overlap: resolve"
    DESTINATION_BLOCKED = "destination blocked"
    DETECTABLE_RANGE = "keep inside detectable range"
    NO_FREE_DIRECTION = "no free direction: hold"
    ESCAPE = "escape a closing opponent"


@dataclass(frozen=True, slots=True)
class Reason:
    rule: Rule
    opponent: int | None = None
    detail: str = ""

    def __str__(self) -> str:
        who = f" (drone {self.opponent})" if self.opponent is not None else ""
        return f"{self.rule.value}{who}{': ' + self.detail if self.detail else ''}"


@dataclass(frozen=True, slots=True)
class Command:
    """The planner's answer: a velocity in the camera frame (m/s), a mode and why."""

    velocity: Vec3
    mode: Mode
    reason: Reason


@dataclass(frozen=True, slots=True)
class PlannerMemory:
    """What a drone remembers between steps (all of it, so steps stay pure)."""

    wait_started: float | None = None  # time the current wait began
    forced_detour: bool = False  # detouring because the wait timed out
    detour_side: int = 0  # +1 / -1: the side of the goal direction the detour keeps to
    detour_opponent: int | None = None


@dataclass(frozen=True, slots=True)
class PlannerParams:
    """Parameters of the algorithm. :meth:`validate` explains what is allowed."""

    speed_mps: float = 1.0
    drone_radius_m: float = 0.12
    horizon_s: float = 1.5
    horizon_samples: int = 6
    wait_horizon_s: float = 0.3  # the farther drone stops only for a conflict this close
    margin_px: float = 2.0
    position_uncertainty_m: float = 0.0  # added to d_r on both sides (GNSS/hover wander)
    wait_timeout_s: float = 3.0
    arrival_tolerance_m: float = 0.05
    stale_after_s: float = 0.5
    tie_epsilon_m: float = 1e-3
    control_period_s: float = 0.05
    detour_directions: int = 32
    min_detour_speed_fraction: float = 0.6
    silhouette: SilhouetteModel = "bounding"

    def validate(self) -> PlannerParams:
        def positive(name: str) -> None:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise PlannerConfigError(f"{name} must be a finite number > 0, got {v!r}")

        for name in (
            "speed_mps",
            "drone_radius_m",
            "horizon_s",
            "wait_horizon_s",
            "wait_timeout_s",
            "arrival_tolerance_m",
            "stale_after_s",
            "control_period_s",
        ):
            positive(name)
        for name in ("margin_px", "position_uncertainty_m", "tie_epsilon_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise PlannerConfigError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.horizon_samples, int) and 1 <= self.horizon_samples <= 64):
            raise PlannerConfigError(
                f"horizon_samples must be a whole number in [1, 64], got {self.horizon_samples!r}"
            )
        if not (isinstance(self.detour_directions, int) and 8 <= self.detour_directions <= 256):
            raise PlannerConfigError(
                f"detour_directions must be a whole number in [8, 256], got {self.detour_directions!r}"
            )
        if not (0 < self.min_detour_speed_fraction <= 1):
            raise PlannerConfigError(
                "min_detour_speed_fraction must be in (0, 1], got "
                f"{self.min_detour_speed_fraction!r}"
            )
        if self.silhouette not in SILHOUETTE_MODELS:
            raise PlannerConfigError(
                f"silhouette must be one of {SILHOUETTE_MODELS}, got {self.silhouette!r}"
            )
        if self.control_period_s > self.horizon_s:
            raise PlannerConfigError(
                f"control_period_s ({self.control_period_s} s) must not exceed horizon_s "
                f"({self.horizon_s} s): the look-ahead must cover at least one control period"
            )
        if self.arrival_tolerance_m > 10 * self.drone_radius_m + 1:
            raise PlannerConfigError(
                f"arrival_tolerance_m ({self.arrival_tolerance_m} m) is larger than a drone's "
                "no-entry area could ever be; allowed: at most 10 d_r + 1 m"
            )
        return self


# --------------------------------------------------------------------------------------------
# The swarm as arrays. Row r of a batch is one planning drone; columns are the drones it sees.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Swarm:
    ids: npt.NDArray[np.int64]  # (N,)
    pos: FloatArray  # (N, 3)
    vel: FloatArray  # (N, 3) predicted velocity (zero when stationary)
    dest: FloatArray  # (N, 3)
    stationary: npt.NDArray[np.bool_]  # (N,) will not move on its own
    offline: npt.NDArray[np.bool_]  # (N,)
    age: FloatArray  # (N,) age of the state as the planning drone sees it
    ignore: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))  # landed


def _swarm_from(states: Sequence[DroneState], ages: Sequence[float]) -> _Swarm:
    n = len(states)
    ids = np.fromiter((s.drone_id for s in states), dtype=np.int64, count=n)
    pos = np.array([s.position for s in states], dtype=np.float64).reshape(n, 3)
    vel = np.array([s.velocity for s in states], dtype=np.float64).reshape(n, 3)
    dest = np.array([s.destination for s in states], dtype=np.float64).reshape(n, 3)
    modes = [s.mode for s in states]
    offline = np.array([not s.online for s in states], dtype=bool)
    stationary = np.array([m in _STATIONARY_MODES for m in modes], dtype=bool) | offline
    vel = np.where(stationary[:, None], 0.0, vel)
    ignore = np.array([m == Mode.LANDED for m in modes], dtype=bool)
    return _Swarm(ids, pos, vel, dest, stationary, offline, np.asarray(ages, np.float64), ignore)


def _sample_times(params: PlannerParams) -> FloatArray:
    k = np.arange(params.horizon_samples + 1, dtype=np.float64)
    return np.asarray(k * (params.horizon_s / params.horizon_samples), dtype=np.float64)


def _predict(pos: FloatArray, vel: FloatArray, dest: FloatArray, t: FloatArray) -> FloatArray:
    """Positions (..., K, 3) along straight motion that stops at the destination."""
    speed = np.sqrt(np.einsum("...i,...i->...", vel, vel))
    remaining = np.sqrt(np.einsum("...i,...i->...", dest - pos, dest - pos))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_stop = np.where(speed > 0, remaining / speed, 0.0)
    tt = np.minimum(t[None, :] if pos.ndim == 2 else t, t_stop[..., None])
    return np.asarray(pos[..., None, :] + vel[..., None, :] * tt[..., None], dtype=np.float64)


def _gap(
    a: FloatArray, b: FloatArray, ra_m: FloatArray | float, rb_m: FloatArray | float,
    params: PlannerParams, margin: float,
) -> FloatArray:
    """Image clearance between drones at positions a and b (..., 3); <= 0 means overlap."""
    ya = np.maximum(a[..., 1], 1e-6)
    yb = np.maximum(b[..., 1], 1e-6)
    du = a[..., 0] / ya - b[..., 0] / yb
    dv = a[..., 2] / ya - b[..., 2] / yb
    rho_a = _radius(a, ra_m, params)
    rho_b = _radius(b, rb_m, params)
    return np.asarray(np.sqrt(du * du + dv * dv) - (rho_a + rho_b + margin), dtype=np.float64)


def _radius(p: FloatArray, radius_m: FloatArray | float, params: PlannerParams) -> FloatArray:
    """Normalised image radius (the camera's silhouette model) with per-drone sphere radii."""
    y = np.maximum(p[..., 1], 1e-6)
    r = np.asarray(radius_m, dtype=np.float64)
    if params.silhouette == "paper":
        return np.asarray(r / y, dtype=np.float64)
    safe = np.where((p[..., 1] > 1e-6)[..., None], p, np.array([0.0, 1e-6, 0.0]))
    return np.asarray(r / (y * _cos_edge(safe, r)), dtype=np.float64)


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
    base_r = params.drone_radius_m + params.position_uncertainty_m
    stale = (swarm.age > params.stale_after_s) & ~swarm.offline
    # A stale peer could have flown this far since its state was measured.
    peer_r = base_r + np.where(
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
    travel = params.speed_mps * params.horizon_s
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
    v_straight = np.where(
        (dist > 0)[:, None], to_go / np.maximum(dist, 1e-12)[:, None] * speed[:, None], 0.0
    )
    own_paths = _predict(own, v_straight, dest, t)  # (R, 2K, 3)
    r_idx, c_idx = np.nonzero(neighbour)
    overlap_now = np.zeros(rows.size, dtype=bool)
    conflict = np.zeros(rows.size, dtype=bool)
    if r_idx.size:
        g_now = _gap(own[r_idx], swarm.pos[c_idx], base_r, peer_r[c_idx], params, margin)
        overlap_now[r_idx[g_now <= 0.0]] = True
        g_path = _gap(own_paths[r_idx], peer_paths[c_idx], base_r, peer_r[c_idx][:, None],
                      params, margin)
        conflict[r_idx[(g_path <= 0.0).any(1)]] = True
    detectable_now = camera.detectable_mask(own, params.drone_radius_m, params.silhouette)
    path_inside = camera.detectable_mask(own_paths, params.drone_radius_m, params.silhouette).all(1)
    range_ok = ~detectable_now | path_inside
    arrived = dist <= params.arrival_tolerance_m
    simple_arrived = ~overlap_now & arrived
    simple_cruise = ~overlap_now & ~arrived & ~conflict & range_ok

    results: list[tuple[Command, PlannerMemory]] = []
    for k, (row, memory) in enumerate(zip(rows.tolist(), memories, strict=True)):
        if simple_arrived[k]:
            results.append((Command((0.0, 0.0, 0.0), Mode.ARRIVED, Reason(Rule.ARRIVED)), PlannerMemory()))
            continue
        if simple_cruise[k]:
            results.append(
                (Command(_vec(v_straight[k]), Mode.CRUISE, Reason(Rule.PATH_CLEAR)), PlannerMemory())
            )
            continue
        cols = np.nonzero(neighbour[k])[0]
        cols = cols[np.argsort(swarm.ids[cols], kind="stable")]  # peer order never matters
        results.append(
            _plan_one(int(swarm.ids[row]), swarm.pos[row], swarm.dest[row], memory, swarm, cols,
                      peer_paths, peer_r, stale, t, margin, base_r, camera, params, now)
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
    camera: Camera, params: PlannerParams, now: float,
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
        if nearer.any():
            return (
                Command(zero, Mode.HOLD, Reason(Rule.STARTUP_OVERLAP, opp, "farther drone holds")),
                replace(memory, wait_started=None),
            )
        away = _away_direction(p, swarm.pos[cols][overlapping], swarm.ids[cols][overlapping])
        v = away * params.speed_mps
        return (
            Command(_vec(v), Mode.DETOUR, Reason(Rule.STARTUP_OVERLAP, opp, "nearer drone moves apart")),
            replace(memory, wait_started=None),
        )

    if dist <= params.arrival_tolerance_m:
        return Command(zero, Mode.ARRIVED, Reason(Rule.ARRIVED)), PlannerMemory()

    # Straight velocity, slowing so as not to overshoot within one control period.
    speed = min(params.speed_mps, dist / params.control_period_s)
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
            PlannerMemory(),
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
        return (
            Command(zero, Mode.HOLD, Reason(Rule.DESTINATION_BLOCKED, dest_blocked,
                                            "destination lies in its no-entry area")),
            replace(memory, wait_started=None),
        )

    rule = Rule.DETECTABLE_RANGE
    if conflicting.any():
        conf_ids = swarm.ids[peers_conf]
        conf_t = first_t[conflicting] * (params.horizon_s / params.horizon_samples)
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
                PlannerMemory(),
            )

    return _detour(own_id, p, dest, v_straight, memory, swarm, cols, peer_paths, peer_r, t,
                   margin, base_r, camera, params, rule, opponent, j, detectable_now)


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


def _detour(
    own_id: int, p: FloatArray, dest: FloatArray, v_straight: FloatArray, memory: PlannerMemory,
    swarm: _Swarm, cols: npt.NDArray[np.intp], peer_paths: FloatArray, peer_r: FloatArray,
    t: FloatArray, margin: float, base_r: float, camera: Camera, params: PlannerParams,
    rule: Rule, opponent: int | None, opp_col: int, detectable_now: bool,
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
    n_dir = params.detour_directions
    angles = base_angle + 2 * math.pi * np.arange(n_dir) / n_dir
    # Exact image tangents to the opponent's disk, widened a little: the shorter way around.
    if opp_col >= 0:
        q = swarm.pos[cols][opp_col]
        wq = q[[0, 2]] / max(float(q[1]), 1e-6)
        reach = float(_radius(p, base_r, params) + _radius(q, float(peer_r[cols][opp_col]), params))
        reach = (reach + margin) * 1.1
        d = wq - w
        dn = math.hypot(d[0], d[1])
        if dn > reach:
            a0, da = math.atan2(d[1], d[0]), math.asin(reach / dn)
            angles = np.concatenate([np.array([a0 + da, a0 - da]), angles])
    v_y = float(v_straight[1])
    # Image speed: that of the straight path, but at least a fraction of the cruise speed.
    img_speed = max(float(np.hypot(*((v_straight[[0, 2]] - w * v_y) / y))),
                    params.min_detour_speed_fraction * speed / y)
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    cands = []
    for vy in (v_y, 0.0):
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
    all_angles = np.concatenate([angles, angles])
    dev = np.angle(np.exp(1j * (all_angles - base_angle)))
    side = np.sign(dev)
    cost = np.abs(dev) + 0.05 * (np.arange(n_c) >= len(angles))
    same_opp = memory.detour_opponent == opponent and opponent is not None
    if memory.detour_side != 0 and same_opp:
        cost = cost + np.where(side == -memory.detour_side, math.pi, 0.0)
    forced = rule == Rule.WAIT_TIMEOUT
    if free.any():
        cost_free = np.where(free, cost, np.inf)
        k = int(np.argmin(cost_free))  # first minimum: deterministic
        chosen_side = int(side[k]) if side[k] != 0 else (memory.detour_side or 1)
        mem = PlannerMemory(
            wait_started=None, forced_detour=forced, detour_side=chosen_side,
            detour_opponent=opponent,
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


def _limit_rows(v: FloatArray, limit: float) -> FloatArray:
    s = np.sqrt(np.einsum("ij,ij->i", v, v))
    return np.asarray(v * np.where(s > limit, limit / np.maximum(s, 1e-12), 1.0)[:, None])


def _vec(v: npt.ArrayLike) -> Vec3:
    a = np.asarray(v, dtype=np.float64)
    return (float(a[0]), float(a[1]), float(a[2]))


# --------------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------------


def plan_step(
    own: DroneState,
    peers: Sequence[Peer],
    camera: Camera,
    params: PlannerParams,
    memory: PlannerMemory,
    now: float,
) -> tuple[Command, PlannerMemory]:
    """One planner step for one drone (what each drone's runner calls every control period).

    ``own.position`` and ``own.destination`` are used (its velocity and mode are not);
    ``peers`` are the latest states of the others with their ages; ``now`` is the drone's
    own clock, used only for the wait timeout. Returns the command and the memory to pass
    to the next step.
    """
    states = [own] + [pe.state for pe in peers if pe.state.drone_id != own.drone_id]
    ages = [0.0] + [pe.age_s for pe in peers if pe.state.drone_id != own.drone_id]
    swarm = _swarm_from(states, ages)
    return _plan_rows(np.array([0]), swarm, [memory], camera, params, now)[0]


def plan_swarm(
    states: Sequence[DroneState],
    camera: Camera,
    params: PlannerParams,
    memories: Sequence[PlannerMemory],
    now: float,
    ages: Sequence[float] | None = None,
) -> list[tuple[Command, PlannerMemory]]:
    """One planner step for every drone at once, each seeing all the others (the simulator).

    Gives exactly what :func:`plan_step` gives each drone with the others as its peers.
    """
    swarm = _swarm_from(states, ages if ages is not None else [0.0] * len(states))
    return _plan_rows(np.arange(len(states)), swarm, memories, camera, params, now)
