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
* **Chained no-entry areas** (a dead peer's descent column, drones side by side): areas linked
  two by two by gaps the drone's own image cannot pass through are gone around as one. The
  tangents are those to the whole chain, a heading into its angular span costs as much as
  turning back, and the side chosen stays committed while the opponent is any of its areas
  (round one area at a time, the shorter way round each led along the chain and back). The
  side is remembered for ``SIDE_MEMORY_S`` after the detour ends: a drone that backed away from
  a chain until its look-ahead cleared cruised at it again, detoured, chose afresh and, low
  beside a dead peer's column, went down and up beside it for good.
* **Waiting is only for opponents that will move**: an opponent that is itself waiting,
  holding, arrived or offline will not clear the path, so the drone detours at once.
* **Waiting drones that block each other** (possible only through stale or inconsistent
  views): the wait timeout differs by drone id (``wait_timeout_s * (1 + 0.15 (id mod 5))``), so
  one of them moves first and the other sees it move.
* **Drones that start overlapping**: the nearer moves apart in its x-z plane, the farther
  holds (unless the nearer stays put: arrived, holding, waiting or offline; then the farther
  moves apart); the command's reason says so (``Rule.STARTUP_OVERLAP``). The way apart is
  checked against every peer: straight away from the images it touches, or the nearest turn
  from it (:data:`APART_TURNS_DEG`) that deepens none of those overlaps, enters no other
  drone's no-entry area within the horizon and keeps a detectable drone detectable. A drone
  with no such way holds (and so stays put: the farther one then moves apart). So does a
  drone whose image's centre and a peer's lie closer than their shared uncertainties reach:
  which side of the peer it truly is on is then a guess.
* **Destination blocked**: a destination inside the no-entry area of a peer that stays put is
  reported with that opponent (``Rule.DESTINATION_BLOCKED``); the drone holds clear of the
  opponent instead of circling it, and resumes when it leaves. If the opponent has arrived (or
  is offline) it will never leave, and the simulator reports the drone as blocked, not
  deadlocked. Two drones that hold on each other's destinations would wait forever: the one
  with the higher id, or one whose own blocker never leaves, makes way (``Rule.MAKE_WAY``),
  moving off the other's destination so that it can arrive.
* **A state that is not finite** (own or a peer's): the drone holds (``Rule.INVALID_STATE``).
* **Detectable range and field of view**: no command leads the drone, within the horizon, to a
  position that is not detectable (``Camera.detectable_mask``) when it is detectable now; to
  get round the near limit of the range the drone may also change its depth.
* **Stale peers** (state older than ``stale_after_s``): their area is widened by the distance
  they could have flown since, and the drone waits rather than moves toward them.
* **Position uncertainty**: each drone shares the 1-sigma error of its position across the
  camera's line of sight (``DroneState.sigma_h_m``, ``sigma_v_m``). Its no-entry area is widened
  by ``uncertainty_sigmas`` of them in the normalised image: an error ``e`` across the line of
  sight moves the image by at most ``e |p| / y**2``, so ``k max(sigma_h, sigma_v) |p| / y``
  metres are added to its sphere radius (on top of ``position_uncertainty_m``). A drone whose
  own widening exceeds ``max_uncertainty_px`` pixels where it is holds
  (``Rule.POSITION_UNCERTAIN``): the nearer to the camera, the less uncertainty a position
  allows.
* **Sway** (``Peer.sway_m``, given by the runner's supervisor to a peer hovering for safety or
  left holding by a runner that ended): how far a peer's vehicle may stray in a position hold.
  Its no-entry area is widened by it as by a position error of that size (``sway |p| / y``
  metres of sphere radius), whatever ``uncertainty_sigmas`` is; unlike a shared sigma it never
  makes the side a drone is on a guess, nor holds a drone as too uncertain.

The step is a pure function of its inputs: the same own state, peers, camera, parameters,
memory and time give bit-identical outputs, whether one drone's runner calls :func:`plan_step`
or the simulator calls :func:`plan_swarm` for all drones (they share :func:`_plan_rows`).
The hot loops run in C where ``flight._kernels`` is built (``flight/_kernels.c``: the same
arithmetic in the same order, so the same bits as the numpy code here; see
:func:`kernels_backend`).
"""

from __future__ import annotations

import enum
import functools
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from itertools import chain
from types import ModuleType
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from flight._state import DroneState, Mode, Peer, Vec3
from flight.camera import SILHOUETTE_MODELS, Camera, FloatArray, SilhouetteModel, _cos_edge

# Peers in these modes are not going to move on their own soon.
_STATIONARY_MODES = frozenset({Mode.WAIT, Mode.ARRIVED, Mode.HOLD, Mode.LANDED})
_MODE_INDEX = {m: i for i, m in enumerate(Mode)}
_STATIONARY_BY_INDEX = np.array([m in _STATIONARY_MODES for m in Mode], dtype=bool)


NEAR_PLANE_M = 0.5
"""Nearest depth (y, metres) the planner sees a drone at. A drone nearer the camera plane, or
behind it, is outside every detectable range; seen at its true depth its image disk
(d_r / y) would cover the whole image, every other drone would hold and it would "move apart"
for ever. It is planned as if at this depth, with its x and z: a disk of d_r / 0.5 m."""


#: Bounds on the parameters safety depends on (validate refuses a value outside them).
_SAFETY_BOUNDS: dict[str, tuple[float, float]] = {
    "stale_after_s": (1e-3, 5.0),
    "horizon_s": (1e-3, 30.0),
    "position_uncertainty_m": (0.0, 10.0),
    "margin_px": (0.0, 500.0),
    "drone_radius_m": (1e-3, 10.0),
    "speed_mps": (1e-3, 30.0),
    "apart_speed_mps": (0.0, 30.0),
    "wait_timeout_s": (1e-3, 3600.0),
}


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
    MAKE_WAY = "make way for a blocked drone"
    INVALID_STATE = "state not finite: hold"
    DETECTABLE_RANGE = "keep inside detectable range"
    NO_FREE_DIRECTION = "no free direction: hold"
    ESCAPE = "escape a closing opponent"
    POSITION_UNCERTAIN = "position too uncertain: hold"


@dataclass(frozen=True, slots=True)
class Reason:
    rule: Rule
    opponent: int | None = None
    detail: str = ""

    def __str__(self) -> str:
        who = f" (drone {self.opponent})" if self.opponent is not None else ""
        return f"{self.rule.value}{who}{': ' + self.detail if self.detail else ''}"


class Command(NamedTuple):
    """The planner's answer: a velocity in the camera frame (m/s), a mode and why.

    Immutable; a named tuple rather than a frozen dataclass because the simulator makes one
    per drone per step and a tuple is made in a fraction of the time."""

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
    detour_at: float | None = None  # the last step that detoured (the side's age)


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
    approach_gain_per_s: float = 0.0
    """Near the destination fly at most this times the distance left (1/s), so that a real
    vehicle, which tracks a velocity with a lag, slows down instead of overshooting; 0: the
    paper's cruise speed up to the last control period."""
    approach_lag_s: float = 0.0
    """The vehicle's lag in tracking a velocity: the approach counts the distance left from
    where the drone's own velocity takes it in this time. With a lag the law "speed = gain x
    distance" alone overshoots (it is underdamped once gain x lag > 1/4); with this lead the
    drone slows as the distance falls, arriving at gain x tolerance."""
    arrival_speed_mps: float = 0.0
    """Arrive only at or below this speed (the drone's own reported velocity), so that a
    position hold takes over at a walking pace; 0: on position alone (the paper)."""
    stale_after_s: float = 0.5
    tie_epsilon_m: float = 1e-3
    control_period_s: float = 0.05
    detour_directions: int = 32
    min_detour_speed_fraction: float = 0.6
    silhouette: SilhouetteModel = "bounding"
    uncertainty_sigmas: float = 3.0
    """Each drone's no-entry area is widened by this many of the position sigmas it shares (in
    the normalised image: ``k max(sigma_h, sigma_v) |p| / y**2``); 0: shared sigmas ignored."""
    max_uncertainty_px: float = 150.0
    """A drone whose own widening (``k sigma``, in pixels at its distance) exceeds this holds
    and says so (``Rule.POSITION_UNCERTAIN``)."""
    apart_speed_mps: float = 0.0
    """A drone moving apart from an overlap does so at least this fast (m/s), whatever its
    cruise speed; 0: at the cruise speed (the paper). An overlap is closed by where both
    drones truly are, and a real peer sways and drifts on its receiver's bias at a few tenths
    of a m/s (docs/camera_loop.md): a drone cruising at 0.05 m/s that moved apart at that speed
    was overtaken by a drifting ended peer (BENCHMARKS.md, "The closed loop and the drones that
    ended")."""

    @property
    def moving_apart_mps(self) -> float:
        """The speed a drone moves apart at: the cruise speed, or ``apart_speed_mps`` if faster.
        It is also the fastest any way this drone picks goes."""
        return max(self.speed_mps, self.apart_speed_mps)

    def validate(self) -> PlannerParams:  # noqa: C901 - one check per parameter, each with its own error message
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
            "max_uncertainty_px",
        ):
            positive(name)
        for name in (
            "margin_px",
            "position_uncertainty_m",
            "tie_epsilon_m",
            "min_detour_speed_fraction",
            "approach_gain_per_s",
            "approach_lag_s",
            "arrival_speed_mps",
            "uncertainty_sigmas",
            "apart_speed_mps",
        ):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not (math.isfinite(v) and v >= 0)
            ):
                raise PlannerConfigError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (
            isinstance(self.horizon_samples, int)
            and not isinstance(self.horizon_samples, bool)
            and 1 <= self.horizon_samples <= 64
        ):
            raise PlannerConfigError(
                f"horizon_samples must be a whole number in [1, 64], got {self.horizon_samples!r}"
            )
        if not (
            isinstance(self.detour_directions, int)
            and not isinstance(self.detour_directions, bool)
            and 8 <= self.detour_directions <= 256
        ):
            raise PlannerConfigError(
                "detour_directions must be a whole number in [8, 256], got "
                f"{self.detour_directions!r}"
            )
        if not (0 < self.min_detour_speed_fraction <= 1):
            raise PlannerConfigError(
                "min_detour_speed_fraction must be in (0, 1], got "
                f"{self.min_detour_speed_fraction!r}"
            )
        if self.uncertainty_sigmas > 10:
            raise PlannerConfigError(
                f"uncertainty_sigmas must be at most 10 (a multiple of sigma), got "
                f"{self.uncertainty_sigmas!r}"
            )
        for name, (lo, hi) in _SAFETY_BOUNDS.items():
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise PlannerConfigError(
                    f"{name} = {v!r} is out of range; allowed: [{lo:g}, {hi:g}]"
                    + (" (larger switches off the staleness checks)" if "stale" in name else "")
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
    arrived: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    holding: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    invalid: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    reported_vel: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3) unzeroed
    sigma: FloatArray = field(default_factory=lambda: np.zeros(0))  # (N,) max(sigma_h, sigma_v)
    sway: FloatArray = field(default_factory=lambda: np.zeros(0))  # (N,) Peer.sway_m (metres)


def _swarm_from(
    states: Sequence[DroneState], ages: Sequence[float], sways: Sequence[float] | None = None
) -> _Swarm:
    n = len(states)
    # Flat arrays straight from the states: per-field list comprehensions and arrays of
    # tuples cost more than the planning itself for large swarms.
    try:
        flat = np.fromiter(
            chain.from_iterable(
                s.position + s.velocity + s.destination + (s.sigma_h_m, s.sigma_v_m)
                for s in states
            ),
            dtype=np.float64,
            count=11 * n,
        )
    except (TypeError, ValueError):  # not all tuples (lists, arrays): the general way
        flat = np.array(
            [(*s.position, *s.velocity, *s.destination, s.sigma_h_m, s.sigma_v_m)
             for s in states],
            dtype=np.float64,
        )
    table = flat.reshape(n, 11)
    tags = np.fromiter(
        chain.from_iterable((s.drone_id, _MODE_INDEX[s.mode], bool(s.online)) for s in states),
        dtype=np.int64,
        count=3 * n,
    ).reshape(n, 3)
    ids = tags[:, 0].copy()
    code = tags[:, 1]
    offline = tags[:, 2] == 0
    pos = table[:, 0:3]
    if (pos[:, 1] < NEAR_PLANE_M).any():
        # At or behind the camera plane a drone's image disk (d_r / y) would grow without
        # bound and cover the whole image: seen from the near plane instead, its disk stays
        # the size it has there (docs: NEAR_PLANE_M).
        pos = pos.copy()
        pos[:, 1] = np.maximum(pos[:, 1], NEAR_PLANE_M)
    dest = table[:, 6:9]
    stationary = _STATIONARY_BY_INDEX[code] | offline
    vel = np.where(stationary[:, None], 0.0, table[:, 3:6])
    ignore = code == _MODE_INDEX[Mode.LANDED]
    arrived = code == _MODE_INDEX[Mode.ARRIVED]
    holding = code == _MODE_INDEX[Mode.HOLD]
    age = np.asarray(ages, np.float64)
    # A state that is not finite cannot be placed: it is parked far behind the camera, out of
    # every test, and every drone that sees it holds (safety first, see _plan_rows).
    invalid = ~(np.isfinite(pos).all(1) & np.isfinite(vel).all(1) & np.isfinite(dest).all(1))
    invalid |= ~np.isfinite(age)
    sigma = np.maximum(table[:, 9], table[:, 10])
    # An uncertainty that is not a finite number >= 0 cannot be honoured either.
    invalid |= ~(np.isfinite(table[:, 9:11]).all(1) & (table[:, 9:11] >= 0).all(1))
    sway = np.zeros(n) if sways is None else np.asarray(sways, np.float64).reshape(n)
    if sways is not None:
        # So is a sway bound that is not a finite number >= 0.
        invalid |= ~(np.isfinite(sway) & (sway >= 0))
    if invalid.any():
        pos = np.where(invalid[:, None], np.array([0.0, 1e9, 0.0]), pos)
        dest = np.where(invalid[:, None], np.array([0.0, 1e9, 0.0]), dest)
        vel = np.where(invalid[:, None], 0.0, vel)
        age = np.where(invalid, 0.0, age)
        sigma = np.where(invalid, 0.0, sigma)
        sway = np.where(invalid, 0.0, sway)
    reported_vel = table[:, 3:6]
    return _Swarm(
        ids, pos, vel, dest, stationary, offline, age, ignore, arrived, holding, invalid,
        reported_vel, sigma, sway,
    )


def _off_axis_factor(pos: FloatArray) -> FloatArray:
    """``|p| / y`` per drone (N,): metres of sphere radius per metre of displacement across the
    line of sight, for the image to grow by the most that displacement can move it. Behind
    the camera (y <= 0; never detectable) the factor is 1."""
    y = pos[:, 1]
    r = np.sqrt(_dot3(pos, pos))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(np.where(y > 1e-6, r / y, 1.0), dtype=np.float64)


def _widening_m(swarm: _Swarm, params: PlannerParams) -> FloatArray:
    """Metres added to each drone's sphere radius for its shared uncertainty (N,):
    ``k sigma |p| / y``, so that in the normalised image the area grows by ``k sigma |p| / y**2``,
    the most an error ``k sigma`` across the line of sight can move the image."""
    if not swarm.sigma.any():
        return np.zeros(swarm.ids.size)
    factor = _off_axis_factor(swarm.pos)
    return np.asarray(params.uncertainty_sigmas * swarm.sigma * factor, dtype=np.float64)


def _sway_widening_m(swarm: _Swarm) -> FloatArray | None:
    """Metres added to each drone's sphere radius for how far its vehicle may stray while it
    holds (``Peer.sway_m``, ``sway |p| / y``): the geometry of a position error across the line
    of sight, but a bound on where the drone may go, not an uncertainty about where it is. It
    widens the no-entry area and nothing else: which side of a peer a drone is on, and its own
    ``Rule.POSITION_UNCERTAIN`` test, take the shared sigmas alone (a hovering peer's sway
    counted as uncertainty once held a drone that was moving apart from it, and the two
    hovered into each other on PX4). None where no drone carries one."""
    if not swarm.sway.size or not swarm.sway.any():
        return None
    return np.asarray(swarm.sway * _off_axis_factor(swarm.pos), dtype=np.float64)


def _sample_times(params: PlannerParams) -> FloatArray:
    return _sample_times_cached(params.horizon_s, params.horizon_samples, params.control_period_s)


@functools.lru_cache(maxsize=64)
def _sample_times_cached(horizon_s: float, samples: int, period_s: float) -> FloatArray:
    """The look-ahead instants: now, one control period ahead, then evenly to the horizon.

    The instant one control period ahead is where the drone will really be at the next step:
    checking it at every step leaves no gap between the evenly spaced samples (0.25 s apart,
    18 px of image motion at 1 m/s and 8 m) through which a crossing could slip.
    """
    k = np.arange(samples + 1, dtype=np.float64)
    even = k * (horizon_s / samples)
    out = np.asarray(np.insert(even, 1, period_s), dtype=np.float64)
    out.flags.writeable = False  # shared by every call: nobody may change it
    return out


def _predict(pos: FloatArray, vel: FloatArray, dest: FloatArray, t: FloatArray) -> FloatArray:
    """Positions (..., K, 3) along straight motion that stops at the destination."""
    if _C is not None and pos.ndim == 2 and t.ndim == 1:
        m, k = pos.shape[0], t.size
        out = np.empty((m, k, 3))
        _C.predict(
            m,
            k,
            np.ascontiguousarray(pos, dtype=np.float64),
            np.ascontiguousarray(vel, dtype=np.float64),
            np.ascontiguousarray(dest, dtype=np.float64),
            np.ascontiguousarray(t, dtype=np.float64),
            out,
        )
        return out
    speed = np.sqrt(_dot3(vel, vel))
    to_go = dest - pos
    remaining = np.sqrt(_dot3(to_go, to_go))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_stop = np.where(speed > 0, remaining / speed, 0.0)
    tt = np.minimum(t[None, :] if pos.ndim == 2 else t, t_stop[..., None])
    return np.asarray(pos[..., None, :] + vel[..., None, :] * tt[..., None], dtype=np.float64)


def _lead(
    swarm: _Swarm, rows: npt.NDArray[np.int64], to_go: FloatArray, dist: FloatArray, lag_s: float
) -> FloatArray:
    """The distance left counted from where each drone's own velocity takes it in ``lag_s``
    (never below 0; a drone moving away counts the distance it has)."""
    if lag_s <= 0:
        return dist
    with np.errstate(divide="ignore", invalid="ignore"):
        closing = np.where(dist > 0, _dot3(swarm.reported_vel[rows], to_go) / dist, 0.0)
    return np.asarray(np.maximum(dist - lag_s * np.maximum(closing, 0.0), 0.0), dtype=np.float64)


def _dot3(a: FloatArray, b: FloatArray) -> FloatArray:
    """Dot products over the last axis (3), summed in a fixed order (as the C kernels do)."""
    return np.asarray(
        a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2], dtype=np.float64
    )


def _gap(
    a: FloatArray,
    b: FloatArray,
    ra_m: FloatArray | float,
    rb_m: FloatArray | float,
    params: PlannerParams,
    margin: float,
) -> FloatArray:
    """Image clearance between drones at positions a and b (..., 3); <= 0 means overlap."""
    ya = np.maximum(a[..., 1], 1e-6)
    yb = np.maximum(b[..., 1], 1e-6)
    du = a[..., 0] / ya - b[..., 0] / yb
    dv = a[..., 2] / ya - b[..., 2] / yb
    rho_a = _radius(a, ra_m, params)
    rho_b = _radius(b, rb_m, params)
    return np.asarray(np.sqrt(du * du + dv * dv) - (rho_a + rho_b + margin), dtype=np.float64)


def _image(
    p: FloatArray, radius_m: FloatArray | float, params: PlannerParams
) -> tuple[FloatArray, FloatArray]:
    """Normalised image centres (..., 2) and radii (...) of drones at ``p`` (..., 3)."""
    radii = _radii_for_kernel(p, radius_m)
    if radii is not None and _C is not None:
        m = p.size // 3
        w = np.empty(p.shape[:-1] + (2,))
        rho = np.empty(p.shape[:-1])
        _C.images(
            m, radii.size, np.ascontiguousarray(p, dtype=np.float64), radii,
            params.silhouette == "paper", w, rho,
        )
        return w, rho
    y = np.maximum(p[..., 1], 1e-6)
    w = np.stack([p[..., 0] / y, p[..., 2] / y], axis=-1)
    return w, _radius(p, radius_m, params)


def _radii_for_kernel(p: FloatArray, radius_m: FloatArray | float) -> FloatArray | None:
    """The radii as the C kernel takes them (one per leading index of ``p``, or one for all),
    or None where their shape does not fit that pattern (numpy then broadcasts)."""
    if _C is None or p.ndim < 1 or p.shape[-1] != 3 or p.size == 0:
        return None
    r = np.asarray(radius_m, dtype=np.float64)
    if r.ndim > p.ndim - 1:  # numpy would broadcast it against the points' shape
        return None
    shape = r.shape
    while shape and shape[-1] == 1:
        shape = shape[:-1]
    if p.shape[: len(shape)] != shape:
        return None
    return np.ascontiguousarray(r.reshape(-1))


def _clearance(
    wa: FloatArray, ra: FloatArray, wb: FloatArray, rb: FloatArray, margin: float
) -> FloatArray:
    """Image clearance from precomputed centres and radii (the same arithmetic as _gap)."""
    du = wa[..., 0] - wb[..., 0]
    dv = wa[..., 1] - wb[..., 1]
    return np.asarray(np.sqrt(du * du + dv * dv) - (ra + rb + margin), dtype=np.float64)


def _radius(p: FloatArray, radius_m: FloatArray | float, params: PlannerParams) -> FloatArray:
    """Normalised image radius (the camera's silhouette model) with per-drone sphere radii."""
    radii = _radii_for_kernel(p, radius_m)
    if radii is not None and _C is not None:
        return _image(p, radius_m, params)[1]
    y = np.maximum(p[..., 1], 1e-6)
    r = np.asarray(radius_m, dtype=np.float64)
    if params.silhouette == "paper":
        return np.asarray(r / y, dtype=np.float64)
    safe = np.where((p[..., 1] > 1e-6)[..., None], p, np.array([0.0, 1e-6, 0.0]))
    return np.asarray(r / (y * _cos_edge(safe, r)), dtype=np.float64)


# --------------------------------------------------------------------------------------------
# One step in the paper's flowchart order. First the look-ahead (each drone's straight line
# against every neighbour's predicted motion), then the rules, each deciding the drones still
# open: invalid state, too uncertain, overlapping now, arrived, path clear, destination blocked,
# wait for a nearer drone, go around; then the detours, all at once; then commands and memories.
# --------------------------------------------------------------------------------------------


class MemoryOutcome(enum.IntEnum):
    """What a step does with a drone's :class:`PlannerMemory` (decided with its command)."""

    RESET = 0  # nothing to remember: a fresh memory
    START_WAIT = 1  # keep it, the wait's start set (now, or when the wait began)
    CLEAR_WAIT = 2  # keep it, with no wait going on
    DETOUR = 3  # a detour in a free direction: remember its side and opponent, to keep to them
    HOVER = 4  # nowhere free: hover, remembering whether the detour was forced
    ESCAPE = 5  # nowhere free nor safe to hover: back away, the same


# The outcomes as plain ints where the step is hot: each access to an IntEnum member costs
# about 150 ns (Python 3.11), and numpy takes a slow path for one; the names are the enum's.
_RESET, _START_WAIT, _CLEAR_WAIT, _DETOUR, _HOVER, _ESCAPE = (int(o) for o in MemoryOutcome)


@dataclass(slots=True)  # not frozen: its 33 fields are set once, and frozen costs a call each
class _Situation:
    """What one step sees before it decides anything. Rows are the planning drones (R), columns
    the swarm (N); pairs are (row ``pr``, neighbour column ``pc``), sorted by row, then by the
    neighbour's drone id. Peers are predicted under two hypotheses side by side on the time
    axis (2K samples): they keep their reported velocity, or they stop where they are."""

    rows: npt.NDArray[np.int64]
    swarm: _Swarm
    margin: float  # the safety margin in the normalised image
    t_single: FloatArray  # (K,) the look-ahead instants
    t: FloatArray  # (2K,) the instants of both hypotheses
    widen: FloatArray  # (N,) metres each sphere is widened by for its shared uncertainty
    base_r: FloatArray  # (R,) the planning drones' own sphere radii
    peer_r: FloatArray  # (N,) every drone's radius as a peer (a stale one's grown)
    moving: FloatArray  # (N, K, 3) every drone's predicted path
    w_peer: FloatArray  # (N, 2K, 2) image centres under both hypotheses
    rho_peer: FloatArray  # (N, 2K) image radii under both hypotheses
    own: FloatArray  # (R, 3)
    own_ids: npt.NDArray[np.int64]  # (R,)
    dest: FloatArray  # (R, 3)
    dist: FloatArray  # (R,) distance to the destination
    v_straight: FloatArray  # (R, 3) the straight line's velocity
    interior: npt.NDArray[np.bool_]  # (R,) detectable whatever it does within the horizon
    detectable_now: npt.NDArray[np.bool_]  # (R,)
    range_ok: npt.NDArray[np.bool_]  # (R,) the straight path keeps a detectable drone so
    arrived: npt.NDArray[np.bool_]  # (R,)
    pr: npt.NDArray[np.int64]  # (P,)
    pc: npt.NDArray[np.int64]  # (P,)
    p_ids: npt.NDArray[np.int64]  # (P,) the neighbour's drone id
    g_now: FloatArray  # (P,) image clearance now
    conf_pair: npt.NDArray[np.bool_]  # (P,) the straight path enters its no-entry area
    first_k: FloatArray  # (P,) the first conflicting sample (K if none)
    ov_pair: npt.NDArray[np.bool_]  # (P,) the images touch now
    nearer_pair: npt.NDArray[np.bool_]  # (P,) the neighbour is nearer the camera (ties by id)
    moving_pair: npt.NDArray[np.bool_]  # (P,) the neighbour will move on its own
    stale_pair: npt.NDArray[np.bool_]  # (P,) the neighbour's state is stale

    n_rows: int = 0  # rows.size

    def __post_init__(self) -> None:
        self.n_rows = int(self.rows.size)

    def any_per_row(self, mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        """Per row, whether any of its pairs is in ``mask``."""
        return np.bincount(self.pr[mask], minlength=self.rows.size) > 0


@dataclass(slots=True)
class _Decisions:
    """The decisions so far, per row. A rule decides only rows still open (``mode < 0``)."""

    mode: npt.NDArray[np.int64]  # index into _MODES; -1: open
    rule: npt.NDArray[np.int64]  # index into _RULES
    opp_pair: npt.NDArray[np.int64]  # the opponent's pair index; -1: none
    opp_override: npt.NDArray[np.int64]  # an opponent's drone id given directly; -1: none
    vel: FloatArray  # (R, 3)
    detail: dict[int, str]  # row -> the detail of its reason (few rows have one)
    outcome: npt.NDArray[np.int64]  # a MemoryOutcome per row
    wait_started: FloatArray  # when the remembered wait began; now where none did
    forced_memory: npt.NDArray[np.bool_]  # a wait timed out before: the forced detour goes on
    make_way_from: FloatArray  # (R, 3) the destination a drone makes way from; NaN: none
    side: npt.NDArray[np.int64]  # the side a detour goes round (+1, -1), 0: none

    @classmethod
    def open(cls, memories: Sequence[PlannerMemory], now: float) -> _Decisions:
        n_rows = len(memories)
        remembered = np.array(
            [(np.nan if m.wait_started is None else m.wait_started, m.forced_detour)
             for m in memories],
            dtype=np.float64,
        ).reshape(n_rows, 2)
        wait_started = remembered[:, 0]
        return cls(
            mode=np.full(n_rows, -1, dtype=np.int64),
            rule=np.full(n_rows, -1, dtype=np.int64),
            opp_pair=np.full(n_rows, -1, dtype=np.int64),
            opp_override=np.full(n_rows, -1, dtype=np.int64),
            vel=np.zeros((n_rows, 3)),
            detail={},
            outcome=np.zeros(n_rows, dtype=np.int64),
            wait_started=np.where(np.isnan(wait_started), now, wait_started),
            forced_memory=remembered[:, 1] != 0.0,
            make_way_from=np.full((n_rows, 3), np.nan),
            side=np.zeros(n_rows, dtype=np.int64),
        )

    def undecided(self) -> npt.NDArray[np.bool_]:
        return self.mode < 0

    def decide(self, which: npt.NDArray[np.bool_] | int, mode: Mode, rule: Rule) -> None:
        self.mode[which], self.rule[which] = _M[mode], _R[rule]


def _plan_rows(
    rows: npt.NDArray[np.int64],
    swarm: _Swarm,
    memories: Sequence[PlannerMemory],
    camera: Camera,
    params: PlannerParams,
    now: float,
) -> list[tuple[Command, PlannerMemory]]:
    """Plan for the drones at ``rows`` of ``swarm``; each sees every other column as a peer.

    The whole step is array code over all planning drones and their (row, peer) pairs. Every
    quantity of a pair is computed elementwise, and every reduction over a drone's peers is
    either exact (min, any) or runs over its pairs in drone-id order, with ties broken by id;
    so a drone's result does not depend on which other rows are planned in the same call, nor
    on the order of its peers: :func:`plan_step` and :func:`plan_swarm` agree bit for bit.
    """
    s = _look_ahead(rows, swarm, camera, params)
    d = _Decisions.open(memories, now)
    _hold_on_invalid_state(s, d)
    _hold_when_too_uncertain(s, d, camera, params)
    _resolve_overlap_now(s, d, camera, params)
    _arrive_or_cruise(s, d)
    detour_rows = _resolve_conflicts(s, d, params, now)
    # Known before a detour may turn a timed-out wait into a hover or an escape.
    forced = d.rule == _R[Rule.WAIT_TIMEOUT]
    if detour_rows.any():
        _detour(s, d, np.nonzero(detour_rows)[0], memories, camera, params)
    return _commands_and_memories(s, d, memories, forced, now)


def _look_ahead(
    rows: npt.NDArray[np.int64], swarm: _Swarm, camera: Camera, params: PlannerParams
) -> _Situation:
    """Every planning drone's straight line, checked against each neighbour now and ahead."""
    t_single = _sample_times(params)
    margin = params.margin_px / camera.intrinsics.fx_px
    widen = _widening_m(swarm, params)
    # Every drone's sphere radius, widened by its own uncertainty (exactly the fixed radius
    # where it shares none: x + 0.0 is x).
    col_r = (params.drone_radius_m + params.position_uncertainty_m) + widen
    sway_r = _sway_widening_m(swarm)
    if sway_r is not None:
        col_r = col_r + sway_r
    base_r = col_r[rows]
    stale = (swarm.age > params.stale_after_s) & ~swarm.offline
    # A stale peer could have flown this far since its state was measured.
    peer_r = col_r + np.where(
        stale, np.minimum(swarm.age - params.stale_after_s, 2.0) * params.speed_mps, 0.0
    )
    # A peer may change its mind at any tick (it plans too): a path must be clear under both
    # hypotheses for this drone to take it.
    k_half = t_single.size
    moving = _predict(swarm.pos, swarm.vel, swarm.dest, t_single)  # (N, K, 3)
    w_peer, rho_peer, peer_reach = _peer_images(swarm, moving, peer_r, params)
    own = swarm.pos[rows]
    # The broad phase covers the fastest way this drone may pick: moving apart.
    own_reach, interior = _reach(
        own, w_peer[:, 0][rows], params.moving_apart_mps * params.horizon_s, base_r, camera, params
    )
    dest = swarm.dest[rows]
    dist, v_straight = _straight_line(swarm, rows, own, dest, params)
    own_paths = _predict(own, v_straight, dest, t_single)  # (R, K, 3); the same for both halves
    w_half, rho_half = _image(own_paths, base_r[:, None], params)
    w_path = np.concatenate([w_half, w_half], axis=1)
    rho_path = np.concatenate([rho_half, rho_half], axis=1)
    pr, pc, g_now, conf_pair, first_k = _scan_pairs(
        rows, swarm, w_peer, rho_peer, peer_reach, own_reach, w_path, rho_path, margin, k_half
    )
    p_ids = swarm.ids[pc]
    own_ids = swarm.ids[rows]
    y_r, y_c = own[pr, 1], swarm.pos[pc, 1]
    eps = params.tie_epsilon_m
    detectable_now, path_inside = _detectable_along(own_paths, interior, camera, params)
    return _Situation(
        rows=rows, swarm=swarm, margin=margin, t_single=t_single,
        t=np.concatenate([t_single, t_single]), widen=widen, base_r=base_r, peer_r=peer_r,
        moving=moving, w_peer=w_peer, rho_peer=rho_peer, own=own, own_ids=own_ids, dest=dest,
        dist=dist, v_straight=v_straight, interior=interior, detectable_now=detectable_now,
        range_ok=~detectable_now | path_inside, arrived=_arrived(swarm, rows, dist, params),
        pr=pr, pc=pc, p_ids=p_ids, g_now=g_now, conf_pair=conf_pair, first_k=first_k,
        ov_pair=g_now <= 0.0,
        nearer_pair=(y_c < y_r - eps) | ((np.abs(y_c - y_r) <= eps) & (p_ids < own_ids[pr])),
        moving_pair=~swarm.stationary[pc], stale_pair=stale[pc],
    )


def _peer_images(
    swarm: _Swarm, moving: FloatArray, peer_r: FloatArray, params: PlannerParams
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Every drone's image as a peer under both hypotheses, (N, 2K, 2) and (N, 2K), and how far
    it reaches from its image now over the horizon (N,), for the broad phase: a peer is a
    neighbour of a planning drone if their images could come within reach, whatever velocity
    (up to the cruise speed) the drone picks; only neighbours can conflict."""
    k_half = moving.shape[1]
    w_move, rho_move = _image(moving, peer_r[:, None], params)
    # A stopped peer's image is computed once.
    w_stop, rho_stop = _image(swarm.pos, peer_r, params)
    w_peer = np.concatenate([w_move, np.repeat(w_stop[:, None, :], k_half, 1)], axis=1)
    rho_peer = np.concatenate([rho_move, np.repeat(rho_stop[:, None], k_half, 1)], axis=1)
    w_all = w_peer[:, 0]  # the first sample is now
    # (The stopped hypothesis adds no displacement and repeats the radius now.)
    # (sqrt of the largest square: sqrt is monotonic and correctly rounded, the same bits.)
    d_u = w_move[..., 0] - w_all[:, None, 0]
    d_v = w_move[..., 1] - w_all[:, None, 1]
    peer_reach = np.sqrt((d_u * d_u + d_v * d_v).max(1)) + rho_move.max(1)
    return w_peer, rho_peer, peer_reach


def _straight_line(
    swarm: _Swarm,
    rows: npt.NDArray[np.int64],
    own: FloatArray,
    dest: FloatArray,
    params: PlannerParams,
) -> tuple[FloatArray, FloatArray]:
    """The distance to the destination (R,) and the straight line's velocity (R, 3): cruise
    speed, slowed to arrive within a control period and by the approach gain."""
    to_go = dest - own
    dist = np.sqrt((to_go**2).sum(1))
    speed = np.minimum(params.speed_mps, dist / params.control_period_s)
    if params.approach_gain_per_s > 0:
        speed = np.minimum(speed, params.approach_gain_per_s * _lead(swarm, rows, to_go, dist,
                                                                    params.approach_lag_s))
    v_straight = np.where(
        (dist > 0)[:, None], to_go / np.maximum(dist, 1e-12)[:, None] * speed[:, None], 0.0
    )
    return dist, v_straight


def _detectable_along(
    own_paths: FloatArray, interior: npt.NDArray[np.bool_], camera: Camera, params: PlannerParams
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Per row, whether the drone is detectable now and along its whole straight path."""
    # A drone whose whole reach is inside the detectable region is detectable now, too.
    detectable_now = interior.copy()
    path_inside = interior.copy()
    if not interior.all():
        # The path's first sample is the position now (exactly: t = 0).
        edge = ~interior
        along = camera.detectable_mask(own_paths[edge], params.drone_radius_m, params.silhouette)
        detectable_now[edge] = along[:, 0]
        path_inside[edge] = along.all(1)
    return detectable_now, path_inside


def _arrived(
    swarm: _Swarm, rows: npt.NDArray[np.int64], dist: FloatArray, params: PlannerParams
) -> npt.NDArray[np.bool_]:
    arrived = dist <= params.arrival_tolerance_m
    if params.arrival_speed_mps > 0:
        own_vel = swarm.reported_vel[rows]
        # (A NaN speed is not slow: an invalid own state never arrives.)
        arrived &= ~(np.sqrt(_dot3(own_vel, own_vel)) > params.arrival_speed_mps)
    return arrived


def _hold_on_invalid_state(s: _Situation, d: _Decisions) -> None:
    """A state that is not finite, own or a peer's: hold (it is parked out of every test)."""
    swarm = s.swarm
    if not swarm.invalid.any():
        return
    bad_cols = np.nonzero(swarm.invalid & ~swarm.ignore)[0]
    bad_ids = swarm.ids[bad_cols]
    for k, row in enumerate(s.rows.tolist()):
        others_bad = bad_ids[bad_cols != row]
        if swarm.invalid[row] or others_bad.size:
            d.decide(k, Mode.HOLD, Rule.INVALID_STATE)
            d.opp_override[k] = -1 if swarm.invalid[row] else int(others_bad.min())
            d.detail[k] = "own state" if swarm.invalid[row] else "a peer's state"
            d.outcome[k] = _CLEAR_WAIT


def _hold_when_too_uncertain(
    s: _Situation, d: _Decisions, camera: Camera, params: PlannerParams
) -> None:
    """A drone whose own uncertainty is more than its position allows: hold, saying why."""
    if not s.widen.any():
        return
    y_own = np.maximum(s.own[:, 1], 1e-6)
    widen_px = camera.intrinsics.fx_px * s.widen[s.rows] / y_own
    too_uncertain = d.undecided() & (widen_px > params.max_uncertainty_px)
    for k in np.nonzero(too_uncertain)[0].tolist():
        d.decide(k, Mode.HOLD, Rule.POSITION_UNCERTAIN)
        d.outcome[k] = _CLEAR_WAIT
        k_sigma = params.uncertainty_sigmas * float(s.swarm.sigma[s.rows[k]])
        d.detail[k] = (
            f"{params.uncertainty_sigmas:g} sigma ({k_sigma:.2f} m) widens its area by "
            f"{widen_px[k]:.0f} px at {s.own[k, 1]:.1f} m from the camera; allowed "
            f"{params.max_uncertainty_px:g} px (max_uncertainty_px)"
        )


def _resolve_overlap_now(
    s: _Situation, d: _Decisions, camera: Camera, params: PlannerParams
) -> None:
    """Drones whose images touch now (start-up overlap, or closer than the margin): the
    farther holds for a nearer drone that will move apart itself; one that stays put
    (arrived, holding, waiting, offline) never will, so the farther moves apart instead."""
    overlap_now = s.any_per_row(s.ov_pair) & d.undecided()
    if not overlap_now.any():
        return
    deepest = _lexmin_per_row(s.ov_pair, s.g_now, s.p_ids, s.pr, s.n_rows)
    holds = s.any_per_row(s.ov_pair & s.nearer_pair & s.moving_pair)
    rows_hold = overlap_now & holds
    rows_apart = overlap_now & ~holds
    d.decide(rows_hold, Mode.HOLD, Rule.STARTUP_OVERLAP)
    d.decide(rows_apart, Mode.DETOUR, Rule.STARTUP_OVERLAP)
    d.opp_pair[overlap_now] = deepest[overlap_now]
    for i in np.nonzero(rows_hold)[0].tolist():
        d.detail[i] = "farther drone holds"
    for i in np.nonzero(rows_apart)[0].tolist():
        d.detail[i] = "nearer drone moves apart"
    d.outcome[overlap_now] = _CLEAR_WAIT
    if not rows_apart.any():
        return
    vel, boxed, unsure = _ways_apart(s, rows_apart, camera, params)
    d.vel[rows_apart] = vel
    drows = np.nonzero(rows_apart)[0]
    boxed_rows = drows[boxed | unsure]
    d.mode[boxed_rows] = _M[Mode.HOLD]
    d.vel[boxed_rows] = 0.0
    for i in drows[boxed & ~unsure].tolist():
        d.detail[i] = (
            "no way apart: each enters another drone's area, deepens the overlap or leaves "
            "the detectable range"
        )
    for i in drows[unsure].tolist():
        d.detail[i] = "no way apart known: the images lie within their shared uncertainty"


APART_TURNS_DEG = (0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 120.0, -120.0, 150.0, -150.0, 180.0)
"""The directions a drone moving apart tries, in degrees from straight away from the images it
touches (in its x-z plane), in order. The first that deepens none of those overlaps and keeps
clear of every other drone over the horizon is taken. Moving apart from one drone without
looking at the others flew a drone from one overlap into an arrived neighbour (docs/sitl.md)."""

_APART_TURNS_RAD = np.radians(np.array(APART_TURNS_DEG))


def _ways_apart(
    s: _Situation, rows_apart: npt.NDArray[np.bool_], camera: Camera, params: PlannerParams
) -> tuple[FloatArray, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """For the rows moving apart (D of them): the velocity of the first clear turn from straight
    away (:data:`APART_TURNS_DEG`), (D, 3); whether none is clear (D,); and whether the way
    apart is not known (D,): an overlap whose images' centres lie closer than the two drones'
    shared uncertainties reach in the image. Which side of the peer the drone truly is on is
    then a guess, and a guess that moved a drone "apart" from a held peer flew it into that
    peer on the truth (the simulator's case (b), seed 17: 1.7 m of GNSS bias). A turn that
    leads a drone detectable now out of the detectable range within the horizon is no way
    apart either (as for every other command): on PX4 a drone moving apart upward, near the
    top of the image, left the camera's view, lost its camera measurements and, on GNSS alone
    too uncertain to fly, hovered there out of view for minutes."""
    sel = s.ov_pair & rows_apart[s.pr]
    away = _away_per_row(s.own, s.swarm.pos, s.pr, s.pc, sel, s.n_rows)
    drows = np.nonzero(rows_apart)[0]
    ux, uz = away[drows, 0][:, None], away[drows, 2][:, None]
    cos, sin = np.cos(_APART_TURNS_RAD), np.sin(_APART_TURNS_RAD)
    n_turns = cos.size
    dirs = np.stack([ux * cos - uz * sin, np.zeros((drows.size, n_turns)), ux * sin + uz * cos], -1)
    vel = dirs * params.moving_apart_mps  # (D, A, 3)
    t = s.t_single
    k_half = t.size
    paths = s.own[drows][:, None, None, :] + vel[:, :, None, :] * t[None, None, :, None]
    w, rho = _image(paths, s.base_r[drows][:, None, None], params)
    # Every pair of these rows, each candidate against both hypotheses of the peer.
    pairs = np.nonzero(rows_apart[s.pr])[0]
    di = np.searchsorted(drows, s.pr[pairs])
    pcol = s.pc[pairs]
    w2 = np.concatenate([w, w], axis=2)[di]  # (P', A, 2K, 2)
    rho2 = np.concatenate([rho, rho], axis=2)[di]
    gap = _clearance(w2, rho2, s.w_peer[pcol][:, None], s.rho_peer[pcol][:, None], s.margin)
    ov = s.ov_pair[pairs]
    # The samples now (k = 0 of each half) are left out: the drone is where it is.
    later = np.ones(2 * k_half, dtype=bool)
    later[[0, k_half]] = False
    # An overlap it is in must not deepen, were that peer to stop; every other peer's area stays
    # clear whether it keeps its velocity or stops.
    deepens = (gap[:, :, k_half + 1 :] < s.g_now[pairs][:, None, None] - 1e-12).any(-1)
    enters = (gap[:, :, later] <= 0.0).any(-1)
    bad_pair = np.where(ov[:, None], deepens, enters)  # (P', A)
    bad = np.zeros((drows.size, n_turns), dtype=np.int64)
    np.add.at(bad, di, bad_pair.astype(np.int64))
    edge = s.detectable_now[drows] & ~s.interior[drows]
    if edge.any():
        inside = camera.detectable_mask(paths[edge], params.drone_radius_m, params.silhouette)
        bad[edge] += ~inside.all(-1)
    ok = bad == 0
    first = np.argmax(ok, axis=1)
    boxed = ~ok.any(axis=1)
    chosen = vel[np.arange(drows.size), first]
    unsure = np.zeros(drows.size, dtype=bool)
    if s.widen.any():
        own_cols = s.rows[s.pr[pairs]]
        du = s.w_peer[own_cols, 0, 0] - s.w_peer[pcol, 0, 0]
        dv = s.w_peer[own_cols, 0, 1] - s.w_peer[pcol, 0, 1]
        reach = _radius(s.own[s.pr[pairs]], s.widen[own_cols], params) + _radius(
            s.swarm.pos[pcol], s.widen[pcol], params
        )
        guess = ov & (reach > 0.0) & (np.sqrt(du * du + dv * dv) < reach)
        unsure[di[guess]] = True
    return np.where((boxed | unsure)[:, None], 0.0, chosen), boxed, unsure


def _arrive_or_cruise(s: _Situation, d: _Decisions) -> None:
    """Arrived; else the straight line, where it is clear and keeps the drone detectable."""
    done = d.undecided() & s.arrived
    d.decide(done, Mode.ARRIVED, Rule.ARRIVED)
    done = d.undecided() & ~s.any_per_row(s.conf_pair) & s.range_ok
    d.decide(done, Mode.CRUISE, Rule.PATH_CLEAR)
    d.vel[done] = s.v_straight[done]


def _resolve_conflicts(
    s: _Situation, d: _Decisions, params: PlannerParams, now: float
) -> npt.NDArray[np.bool_]:
    """Conflicts ahead: the paper's rule and the decisions of the module docstring. Returns the
    rows that must detour."""
    todo = d.undecided()
    if not todo.any():
        return np.zeros(s.n_rows, dtype=bool)
    live = todo[s.pr]
    opp_all = _lexmin_per_row(s.conf_pair & live, s.first_k, s.p_ids, s.pr, s.n_rows)
    held, make_way = _blocked_destination(s, d, params, todo, live, opp_all)
    todo = todo & ~held & ~make_way
    _wait_or_go_around(s, d, params, now, todo, opp_all)
    return (todo & d.undecided()) | make_way


def _blocked_destination(
    s: _Situation,
    d: _Decisions,
    params: PlannerParams,
    todo: npt.NDArray[np.bool_],
    live: npt.NDArray[np.bool_],
    opp_all: npt.NDArray[np.int64],
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """A destination inside the no-entry area of a peer that stays put: hold clear of it. A
    blocked drone that sits on the destination of a holding peer makes way instead when its
    own blocker will never leave (arrived or offline), or when the two block each other and
    the peer has the lower id: one gives way, the other gets home. Returns (held, make way)."""
    swarm, pr, pc, p_ids, n_rows = s.swarm, s.pr, s.pc, s.p_ids, s.n_rows
    still = live & swarm.stationary[pc]
    g_dest = np.full(pr.size, np.inf)
    if still.any():
        g_dest[still] = _gap(
            s.dest[pr[still]], swarm.pos[pc[still]], s.base_r[pr[still]], s.peer_r[pc[still]],
            params, s.margin,
        )
    blocker = _lexmin_per_row(still & (g_dest <= 0.0), g_dest, p_ids, pr, n_rows)
    near_dest = s.dist < 4 * (params.drone_radius_m + s.base_r) + 0.5
    # opp_all == blocker compares pair indices: both are pairs of the same row.
    blocked = todo & (blocker >= 0) & ((opp_all == blocker) | near_dest)
    sits = live & swarm.holding[pc]
    g_sit = np.full(pr.size, np.inf)
    if sits.any():
        g_sit[sits] = _gap(
            swarm.dest[pc[sits]], s.own[pr[sits]], s.peer_r[pc[sits]], s.base_r[pr[sits]],
            params, s.margin,
        )
    target = _lexmin_per_row(sits & (g_sit <= 0.0), g_sit, p_ids, pr, n_rows)
    b_col = pc[np.maximum(blocker, 0)] if pc.size else np.zeros(n_rows, dtype=np.intp)
    genuine = (blocker >= 0) & (swarm.arrived[b_col] | swarm.offline[b_col])
    t_ids = np.where(target >= 0, p_ids[np.maximum(target, 0)] if pc.size else -1, -1)
    make_way = blocked & (target >= 0) & (genuine | (t_ids < s.own_ids))
    d.rule[make_way], d.opp_pair[make_way] = _R[Rule.MAKE_WAY], target[make_way]
    if make_way.any():
        d.make_way_from[make_way] = swarm.dest[pc[target[make_way]]]
    held = blocked & ~make_way
    d.decide(held, Mode.HOLD, Rule.DESTINATION_BLOCKED)
    d.opp_pair[held] = blocker[held]
    d.outcome[held] = _CLEAR_WAIT
    for i in np.nonzero(held)[0].tolist():
        d.detail[i] = "destination lies in its no-entry area"
    return held, make_way


def _wait_or_go_around(
    s: _Situation,
    d: _Decisions,
    params: PlannerParams,
    now: float,
    todo: npt.NDArray[np.bool_],
    opp_all: npt.NDArray[np.int64],
) -> None:
    """The farther drone waits for a nearer one that will move (or for a stale one) if the
    conflict comes within the wait horizon, until its wait times out; a forced detour goes on;
    otherwise it goes around (:func:`_go_around`)."""
    pr, p_ids, n_rows = s.pr, s.p_ids, s.n_rows
    yield_pair = s.conf_pair & ((s.nearer_pair & s.moving_pair) | s.stale_pair)
    t_first = np.append(s.t_single, np.inf)[s.first_k.astype(np.int64)]
    soon_pair = t_first <= params.wait_horizon_s + 1e-12
    wait_pair = yield_pair & soon_pair & todo[pr]
    has_wait = s.any_per_row(wait_pair)
    timeout = params.wait_timeout_s * (1 + 0.15 * (s.own_ids % 5))
    forced = todo & d.forced_memory
    d.rule[forced], d.opp_pair[forced] = _R[Rule.WAIT_TIMEOUT], opp_all[forced]
    w_rows = todo & ~d.forced_memory & has_wait
    waiting = w_rows & (now - d.wait_started < timeout)
    waited_for = _lexmin_per_row(wait_pair, s.first_k, p_ids, pr, n_rows)
    d.mode[waiting] = _M[Mode.WAIT]
    d.opp_pair[waiting] = waited_for[waiting]
    stale_opp = np.zeros(n_rows, dtype=bool)
    stale_opp[waiting] = s.stale_pair[waited_for[waiting]]
    d.rule[waiting] = np.where(
        stale_opp[waiting], _R[Rule.STALE_PEER], _R[Rule.FARTHER_WAITS]
    )
    d.outcome[waiting] = _START_WAIT
    timed_out = w_rows & ~waiting
    d.rule[timed_out], d.opp_pair[timed_out] = _R[Rule.WAIT_TIMEOUT], opp_all[timed_out]
    _go_around(s, d, todo & ~d.forced_memory & ~has_wait, yield_pair, opp_all)


def _go_around(
    s: _Situation,
    d: _Decisions,
    rest: npt.NDArray[np.bool_],
    yield_pair: npt.NDArray[np.bool_],
    opp_all: npt.NDArray[np.int64],
) -> None:
    """The nearer drone (or one whose opponent stays put) goes around; with only conflicts
    beyond the wait horizon, with nearer drones that will detour, it cruises on; a drone the
    straight line would take out of the detectable range detours to stay in it."""
    around_pair = s.conf_pair & ~yield_pair & rest[s.pr]
    around = _lexmin_per_row(around_pair, s.first_k, s.p_ids, s.pr, s.n_rows)
    r_around = rest & (around >= 0)
    d.opp_pair[r_around] = around[r_around]
    mv = np.zeros(s.n_rows, dtype=bool)
    mv[r_around] = s.moving_pair[around[r_around]]
    d.rule[r_around] = np.where(
        mv[r_around], _R[Rule.NEARER_DETOURS], _R[Rule.OPPONENT_STATIONARY]
    )
    r_ahead = rest & (around < 0) & s.range_ok
    d.decide(r_ahead, Mode.CRUISE, Rule.PATH_CLEAR)
    d.opp_pair[r_ahead] = opp_all[r_ahead]
    d.vel[r_ahead] = s.v_straight[r_ahead]
    for i in np.nonzero(r_ahead)[0].tolist():
        d.detail[i] = "the nearer drone detours ahead"
    r_range = rest & (around < 0) & ~s.range_ok
    d.rule[r_range], d.opp_pair[r_range] = _R[Rule.DETECTABLE_RANGE], opp_all[r_range]


class _Headings(NamedTuple):
    """The image directions the detouring drones (D rows) may take, (D, A)."""

    p: FloatArray  # (D, 3) the drones' positions
    w: FloatArray  # (D, 2) their images
    base: FloatArray  # (D,) the goal's direction in the image (or away, or +x)
    angles: FloatArray  # (D, A) two tangents, then a ring of directions from ``base``
    tangent_ok: npt.NDArray[np.bool_]  # (D,) the tangents exist (an opponent, not touching)
    has_opp: npt.NDArray[np.bool_]  # (D,)
    opp_col: npt.NDArray[np.intp]  # (D,) the opponent's column (a placeholder where none)
    chains: dict[int, npt.NDArray[np.intp]]  # row -> columns of its opponent's chain (2 or more)
    shadow: npt.NDArray[np.bool_]  # (D, A) headings into a chain of two or more areas


def _detour(
    s: _Situation,
    d: _Decisions,
    drows: npt.NDArray[np.intp],
    memories: Sequence[PlannerMemory],
    camera: Camera,
    params: PlannerParams,
) -> None:
    """Move around the no-entry areas in the own x-z plane, keeping the depth motion.

    Moving in the x-z plane at a given depth speed is moving the drone's image: with
    ``w = (x, z) / y``, ``dw/dt = (v_xz - w v_y) / y``. The candidates are therefore image
    directions around the drone's image, converted back to x-z velocities; the straight path's
    image is the segment from ``w`` to the destination's image, so the free direction that
    turns least from that segment goes the shorter way around the no-entry area. Candidates
    are tried cheapest first, a few at a time, which picks the same one as trying them all.
    """
    base_r = s.base_r[drows]  # the detouring drones' own radii (their widened spheres)
    h = _detour_headings(s, d, drows, base_r, params)
    cand = _candidate_velocities(s, drows, h, params)
    cost, side, mem_side = _candidate_costs(s, d, drows, h, memories, params)
    # The drones' pairs (their neighbours), grouped by detour row.
    nd = drows.size
    slot = np.full(s.n_rows, -1, dtype=np.int64)
    slot[drows] = np.arange(nd)
    in_d = slot[s.pr] >= 0
    dpr, dpc = slot[s.pr[in_d]], s.pc[in_d]  # sorted by detour row (pairs were sorted by row)
    ranked = np.argsort(cost, axis=1, kind="stable")
    near_edge = s.detectable_now[drows] & ~s.interior[drows]
    # The opponent's pair in each row, tested first (where most candidates fail).
    first_pair = np.full(nd, -1, dtype=np.int64)
    is_opp = h.has_opp[dpr] & (dpc == h.opp_col[dpr])
    first_pair[dpr[is_opp]] = np.nonzero(is_opp)[0]
    chosen, worst = _search_detours(
        _DetourSearch(h.p, cand, cost, ranked, near_edge, dpr, dpc, first_pair, s.w_peer,
                      s.rho_peer, s.t, base_r, s.margin),
        camera, params,
    )
    rows_ok = chosen >= 0
    k_rows = drows[rows_ok]
    ch = chosen[rows_ok]
    d.vel[k_rows] = cand[np.nonzero(rows_ok)[0], ch]
    d.mode[k_rows] = _M[Mode.DETOUR]
    s_ch = side[np.nonzero(rows_ok)[0], ch].astype(np.int64)
    d.side[k_rows] = np.where(
        s_ch != 0, s_ch, np.where(mem_side[rows_ok] != 0, mem_side[rows_ok], 1)
    )
    d.outcome[k_rows] = _DETOUR
    for i in np.nonzero(~rows_ok)[0]:
        _nowhere_free(s, d, int(drows[i]), h.p[i], base_r[i], dpc[dpr == i], cand[i],
                      cost[i], worst[i], params)


def _detour_headings(
    s: _Situation,
    d: _Decisions,
    drows: npt.NDArray[np.intp],
    base_r: FloatArray,
    params: PlannerParams,
) -> _Headings:
    """The exact image tangents to the opponent's disk, widened a little (the shorter way
    around), and a ring of directions starting at the goal's direction."""
    nd = drows.size
    p = s.own[drows]
    y = p[:, 1]
    w = p[:, [0, 2]] / y[:, None]
    d_img = s.dest[drows]
    w_dest = d_img[:, [0, 2]] / np.maximum(d_img[:, 1], 1e-6)[:, None]
    to_goal = w_dest - w
    has_opp = d.opp_pair[drows] >= 0
    # Rows without an opponent (a detour only to stay detectable) carry a placeholder column,
    # masked by has_opp wherever it matters.
    opp_col = s.pc[np.maximum(d.opp_pair[drows], 0)] if s.pc.size else np.zeros(nd, np.intp)
    q = s.swarm.pos[opp_col]
    wq = q[:, [0, 2]] / np.maximum(q[:, 1], 1e-6)[:, None]
    # Degenerate goal direction: away from the opponent (or +x).
    away = p[:, [0, 2]] - q[:, [0, 2]] * (y / np.maximum(q[:, 1], 1e-6))[:, None]
    n_away = np.hypot(away[:, 0], away[:, 1])
    away_angle = np.where(n_away > 1e-9, np.arctan2(away[:, 1], away[:, 0]), 0.0)
    goal_ok = np.hypot(to_goal[:, 0], to_goal[:, 1]) > 1e-9
    base = np.where(
        goal_ok, np.arctan2(to_goal[:, 1], to_goal[:, 0]), np.where(has_opp, away_angle, 0.0)
    )
    # Making way: away from the image of the destination being freed.
    mw = np.isfinite(d.make_way_from[drows, 0])
    if mw.any():
        fr = d.make_way_from[drows[mw]]
        off = w[mw] - fr[:, [0, 2]] / np.maximum(fr[:, 1], 1e-6)[:, None]
        base[mw] = np.where(
            np.hypot(off[:, 0], off[:, 1]) > 1e-9, np.arctan2(off[:, 1], off[:, 0]), 0.0
        )
    n_dir = params.detour_directions
    ring = base[:, None] + 2 * math.pi * np.arange(n_dir)[None, :] / n_dir
    own_rho = _radius(p, base_r, params)
    reach = (own_rho + _radius(q, s.peer_r[opp_col], params) + s.margin) * 1.1
    dq = wq - w
    dn = np.hypot(dq[:, 0], dq[:, 1])
    a0 = np.arctan2(dq[:, 1], dq[:, 0])
    da = np.arcsin(np.clip(reach / np.maximum(dn, 1e-12), 0.0, 1.0))
    lo, hi = -da, da
    # The tangents to the whole chain: around a dead peer's descent column, say, not around
    # whichever of its areas is the opponent this tick (the shorter way round one of them
    # leads along the column, and the next one's shorter way back: a drone went to and fro
    # beside such a column for 110 s on PX4).
    chains: dict[int, npt.NDArray[np.intp]] = {}
    spans = _opponent_chains(s, drows, opp_col, has_opp, w, a0, own_rho, params)
    for r, (members, lo_r, hi_r) in spans.items():
        chains[r], lo[r], hi[r] = members, lo_r, hi_r
    angles = np.concatenate([(a0 + hi)[:, None], (a0 + lo)[:, None], ring], axis=1)  # (D, A)
    tangent_ok = has_opp & (dn > reach) & (hi - lo < 2 * math.pi - 1e-6)
    # A heading into the angular span of a chain hits one of its areas, however far off it
    # is; beyond the look-ahead that would be found only once it was too late to turn the
    # other way round.
    shadow = np.zeros(angles.shape, dtype=bool)
    for r in chains:
        if tangent_ok[r]:
            rel = np.angle(np.exp(1j * (ring[r] - a0[r])))
            shadow[r, 2:] = ((rel > lo[r]) & (rel < hi[r])) | (rel - 2 * math.pi > lo[r])
            shadow[r, 2:] |= rel + 2 * math.pi < hi[r]
    return _Headings(p, w, base, angles, tangent_ok, has_opp, opp_col, chains, shadow)


def _opponent_chains(
    s: _Situation,
    drows: npt.NDArray[np.intp],
    opp_col: npt.NDArray[np.intp],
    has_opp: npt.NDArray[np.bool_],
    w: FloatArray,
    a0: FloatArray,
    own_rho: FloatArray,
    params: PlannerParams,
) -> dict[int, tuple[npt.NDArray[np.intp], float, float]]:
    """Per detouring drone (index into ``drows``) whose opponent has no-entry areas chained to
    its own: the chain's columns, linked two by two by gaps the drone's own image cannot pass
    through (the reach the tangents keep from each), and the angles (lo, hi) from the
    opponent's direction ``a0`` within which the drone's image (at ``w``) would run into the
    chain, the union of each member's tangent interval (a member the image touches adds
    nothing: no tangents exist to it). Only drones that will not move on their own make a
    chain (two flying drones close together part again). Rows whose opponent stands alone are
    left out."""
    chains: dict[int, tuple[npt.NDArray[np.intp], float, float]] = {}
    still = s.swarm.stationary & ~s.swarm.ignore
    cols = np.nonzero(still)[0]  # the columns a chain can hold, in order
    rows_c = np.nonzero(has_opp & still[opp_col])[0]  # the rows whose opponent can chain
    if rows_c.size == 0 or cols.size < 2:
        return chains
    q = s.swarm.pos[cols]
    wq = q[:, [0, 2]] / np.maximum(q[:, 1], 1e-6)[:, None]
    rho = _radius(q, s.peer_r[cols], params)
    sep = np.hypot(wq[:, None, 0] - wq[None, :, 0], wq[:, None, 1] - wq[None, :, 1])
    # One row at a time (few detour round a drone that stays put): S x S, not D x N x N.
    for r in rows_c.tolist():
        reach = (own_rho[r] + rho + s.margin) * 1.1
        ok = cols != s.rows[drows[r]]
        linked = (sep < reach[:, None] + reach[None, :]) & ok[:, None] & ok[None, :]
        member = cols == opp_col[r]
        frontier = member.copy()
        while True:
            grown = linked[frontier].any(axis=0) & ~member
            if not grown.any():
                break
            member |= grown
            frontier = grown
        if member.sum() < 2:
            continue
        du, dv = wq[member, 0] - w[r, 0], wq[member, 1] - w[r, 1]
        dn = np.hypot(du, dv)
        da = np.arcsin(np.clip(reach[member] / np.maximum(dn, 1e-12), 0.0, 1.0))
        rel = np.angle(np.exp(1j * (np.arctan2(dv, du) - a0[r])))
        usable = dn > reach[member]
        if usable.any():
            span = float((rel - da)[usable].min()), float((rel + da)[usable].max())
        else:
            span = 0.0, 0.0
        chains[r] = (cols[member], *span)
    return chains


def _candidate_velocities(
    s: _Situation, drows: npt.NDArray[np.intp], h: _Headings, params: PlannerParams
) -> FloatArray:
    """The candidate velocities (D, 4A, 3): each heading at four depth speeds (the straight
    line's, keeping the depth motion around no-entry areas as the paper does; none; away from
    and toward the camera, to stay detectable), within the cruise speed."""
    speed = params.speed_mps
    nd = drows.size
    y = h.p[:, 1]
    n_a = h.angles.shape[1]
    v_y = s.v_straight[drows, 1]
    s_img = np.hypot(*((s.v_straight[drows][:, [0, 2]] - h.w * v_y[:, None]) / y[:, None]).T)
    img_speed = np.maximum(s_img, params.min_detour_speed_fraction * speed / y)
    cos_a, sin_a = np.cos(h.angles), np.sin(h.angles)  # image directions (D, A)
    depth = params.min_detour_speed_fraction * speed
    # Four groups of candidates by depth speed, (D, 4, A) at once, component by component.
    vy = np.stack([v_y, np.zeros(nd), np.full(nd, depth), np.full(nd, -depth)], axis=1)[
        :, :, None
    ]
    a_img = y * img_speed
    if _C is not None:
        cand = np.empty((nd, 4 * n_a, 3))
        _C.detour_candidates(
            nd, 4, n_a, a_img, np.ascontiguousarray(h.w), np.ascontiguousarray(vy[:, :, 0]),
            cos_a, sin_a, float(speed), cand,
        )
        return cand
    w = h.w
    cx = a_img[:, None, None] * cos_a[:, None, :] + w[:, None, None, 0] * vy
    cz = a_img[:, None, None] * sin_a[:, None, :] + w[:, None, None, 1] * vy
    cy = np.broadcast_to(vy, cx.shape)
    sp = np.sqrt(cx * cx + cy * cy + cz * cz)
    scale = np.where(sp > speed, speed / np.maximum(sp, 1e-12), 1.0)
    return np.stack([cx * scale, cy * scale, cz * scale], axis=-1).reshape(nd, 4 * n_a, 3)


def _candidate_costs(
    s: _Situation,
    d: _Decisions,
    drows: npt.NDArray[np.intp],
    h: _Headings,
    memories: Sequence[PlannerMemory],
    params: PlannerParams,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64]]:
    """Each candidate's cost (D, 4A; inf where it may not be taken): its turn away from the
    goal's direction, a penalty for leaving the side committed to, and a little for dropping
    the depth motion. Also each candidate's side (+1, -1, 0) and each row's committed side."""
    nd = drows.size
    n_a = h.angles.shape[1]
    n_c = 4 * n_a
    n_dir = params.detour_directions
    valid = np.concatenate(
        [h.tangent_ok[:, None], h.tangent_ok[:, None], np.ones((nd, n_dir), bool)], 1
    )
    # Moving in depth only to stay detectable.
    for_range = (d.rule[drows] == _R[Rule.DETECTABLE_RANGE])[:, None]
    valid = np.concatenate([valid, valid, valid & for_range, valid & for_range], axis=1)
    dev = np.tile(np.angle(np.exp(1j * (h.angles - h.base[:, None]))), (1, 4))
    side = np.sign(dev)
    group = np.arange(n_c) // n_a
    cost = np.abs(dev) + 0.05 * (group >= 1)[None, :] + 0.1 * (group >= 2)[None, :]
    cost = cost + np.where(np.tile(h.shadow, (1, 4)), math.pi, 0.0)
    mem_side = np.array([memories[k].detour_side for k in drows], dtype=np.int64)
    mem_opp = np.array(
        [-1 if memories[k].detour_opponent is None else memories[k].detour_opponent for k in drows],
        dtype=np.int64,
    )
    # The side stays committed while the opponent is any area of the chain the memory's
    # opponent belongs to.
    opp_id = np.where(h.has_opp, s.swarm.ids[h.opp_col], -2)
    in_chain = mem_opp == opp_id
    for r, members in h.chains.items():
        in_chain[r] = bool((s.swarm.ids[members] == mem_opp[r]).any())
    committed = (mem_side != 0) & h.has_opp & in_chain
    cost = cost + np.where(committed[:, None] & (side == -mem_side[:, None]), math.pi, 0.0)
    return np.where(valid, cost, np.inf), side, mem_side


def _nowhere_free(  # noqa: PLR0913 - one detouring drone's share of _detour's arrays
    s: _Situation,
    d: _Decisions,
    k: int,
    p: FloatArray,
    radius_m: float,
    cols: npt.NDArray[np.int64],
    cand: FloatArray,
    cost: FloatArray,
    worst: FloatArray,
    params: PlannerParams,
) -> None:
    """No free direction (rare: a drone boxed in): hover if hovering is safe against the
    neighbours ``cols``, else back away along the candidate whose worst clearance is largest."""
    if cols.size:
        # Only here are the peers' two hypotheses put together as positions.
        still = np.repeat(s.swarm.pos[cols][:, None, :], s.moving.shape[1], 1)
        hover = _gap(
            p[None, None, :],
            np.concatenate([s.moving[cols], still], axis=1),
            radius_m,
            s.peer_r[cols][:, None],
            params,
            s.margin,
        )
        safe = bool(hover.min() > 0.0)
    else:
        safe = True
    if safe:
        d.decide(k, Mode.HOLD, Rule.NO_FREE_DIRECTION)
        d.vel[k] = 0.0
        d.outcome[k] = _HOVER
    else:
        wv = np.where(np.isfinite(cost) & np.isfinite(worst), worst, -np.inf)
        d.decide(k, Mode.DETOUR, Rule.ESCAPE)
        d.vel[k] = cand[int(np.argmax(wv))]
        d.outcome[k] = _ESCAPE


def _commands_and_memories(
    s: _Situation,
    d: _Decisions,
    memories: Sequence[PlannerMemory],
    forced: npt.NDArray[np.bool_],
    now: float,
) -> list[tuple[Command, PlannerMemory]]:
    """The decisions as a command and a new memory per row. ``forced``: the row's detour
    (or hover or escape) is forced by a wait that timed out."""
    if s.pc.size:
        opp_id = np.where(d.opp_pair >= 0, s.p_ids[np.maximum(d.opp_pair, 0)], -1)
    else:
        opp_id = np.full(s.n_rows, -1, dtype=np.int64)
    opp_id = np.where(d.opp_override >= 0, d.opp_override, opp_id)
    # Plain Python values once for all rows: per-row numpy scalar access is slow.
    vels, modes_l, rules_l = d.vel.tolist(), d.mode.tolist(), d.rule.tolist()
    # Most drones cruise with a plain reason and a fresh memory: built in one pass.
    make = tuple.__new__  # Command's own constructor, without its Python-level wrapper
    results: list[tuple[Command, PlannerMemory]] = [
        (make(Command, ((v[0], v[1], v[2]), _MODES[m_k], _PLAIN_BY_INDEX[r_k])), _FRESH)
        for v, m_k, r_k in zip(vels, modes_l, rules_l, strict=True)
    ]
    special = (opp_id >= 0) | (d.outcome != _RESET)
    if d.detail:
        special[list(d.detail)] = True
    opp_l, kind_l, forced_l, side_l, started_l = (
        opp_id.tolist(), d.outcome.tolist(), forced.tolist(), d.side.tolist(),
        d.wait_started.tolist(),
    )
    for k in np.nonzero(special)[0].tolist():
        o_k = opp_l[k]
        opponent: int | None = o_k if o_k >= 0 else None
        r = _RULES[rules_l[k]]
        reason = (
            _PLAIN_REASONS[r]
            if opponent is None and k not in d.detail
            else Reason(r, opponent, d.detail.get(k, ""))
        )
        v = vels[k]
        command = Command((v[0], v[1], v[2]), _MODES[modes_l[k]], reason)
        memory = _new_memory(
            kind_l[k], memories[k], started_l[k], forced_l[k], side_l[k], opponent, now
        )
        results[k] = (command, memory)
    # The plain rows (special ones went through _new_memory) keep a recent detour's side.
    special_l = special.tolist()
    for k, m in enumerate(memories):
        if m.detour_side != 0 and not special_l[k]:
            results[k] = (results[k][0], _carried_memory(m, now))
    return results


def _new_memory(
    outcome: int,
    memory: PlannerMemory,
    wait_started: float,
    forced: bool,
    side: int,
    opponent: int | None,
    now: float,
) -> PlannerMemory:
    if outcome == _RESET:
        return _carried_memory(memory, now)
    if outcome == _START_WAIT:
        return replace(memory, wait_started=wait_started)
    if outcome == _CLEAR_WAIT:
        return memory if memory.wait_started is None else replace(memory, wait_started=None)
    if outcome == _DETOUR:
        return PlannerMemory(None, forced, side, opponent, now)
    if outcome == _HOVER:
        return replace(memory, forced_detour=forced, wait_started=memory.wait_started or None)
    return replace(memory, forced_detour=forced)  # ESCAPE


_MODES: tuple[Mode, ...] = tuple(Mode)
_M = {m: i for i, m in enumerate(_MODES)}
_RULES: tuple[Rule, ...] = tuple(Rule)
_R = {r: i for i, r in enumerate(_RULES)}
_PLAIN_REASONS = {r: Reason(r) for r in Rule}
_PLAIN_BY_INDEX = tuple(_PLAIN_REASONS[r] for r in _RULES)
_FRESH = PlannerMemory()
SIDE_MEMORY_S = 2.0
"""For this long after its last detouring step a drone that cruises (or arrives) keeps the side
and the opponent it detoured round; a detour round that opponent or its chain within it goes
on on the same side (``Chained no-entry areas`` in the module's docstring)."""


def _carried_memory(memory: PlannerMemory, now: float) -> PlannerMemory:
    """The memory of a step that needs none of its own: the detour's side while it is recent."""
    at = memory.detour_at
    if memory.detour_side == 0 or at is None or not now - at <= SIDE_MEMORY_S:
        return _FRESH
    if memory.wait_started is None and not memory.forced_detour:
        return memory
    return PlannerMemory(None, False, memory.detour_side, memory.detour_opponent, at)


def _reach(
    own: FloatArray,
    w_own: FloatArray,
    travel: float,
    radius_m: FloatArray,
    camera: Camera,
    params: PlannerParams,
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """How far each drone's image can reach over the horizon, whatever it does.

    For any point q within ``travel`` of p: ``|w(q) - w(p)| <= travel (1 + |w(p)|) / (y - travel)``,
    and the image radius is at most ``d / ((y - travel) cos(theta + asin(travel / r) +
    asin(d / (r - travel))))`` (depth, angle off-axis and angular size all at their worst).
    Returns that reach (inf where the bound does not hold, e.g. too near the camera) and
    ``interior``: rows that stay detectable whatever they do within the horizon, so their
    candidate paths need no detectable-range test.
    """
    y = own[:, 1]
    r = np.sqrt((own**2).sum(1))
    y_low = y - travel
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = (y_low > 1e-3) & (r > travel + radius_m)
        if params.silhouette == "paper":
            rho_max = radius_m / y_low
        else:
            theta = np.arccos(np.clip(y / r, -1.0, 1.0))
            edge = (
                theta
                + np.arcsin(np.clip(travel / r, 0.0, 1.0))
                + np.arcsin(np.clip(radius_m / (r - travel), 0.0, 1.0))
            )
            ok &= edge < math.pi / 2 - 1e-6
            rho_max = radius_m / (y_low * np.cos(np.minimum(edge, math.pi / 2 - 1e-6)))
        disp = travel * (1 + np.sqrt((w_own**2).sum(1))) / y_low
        reach = np.where(ok, disp + rho_max, np.inf)
        (u_lo, u_hi), (v_lo, v_hi) = camera.intrinsics.u_bounds, camera.intrinsics.v_bounds
        rng = camera.detectable
        interior = (
            ok
            & (w_own[:, 0] - reach >= u_lo)
            & (w_own[:, 0] + reach <= u_hi)
            & (w_own[:, 1] - reach >= v_lo)
            & (w_own[:, 1] + reach <= v_hi)
            & (r - travel >= rng.r_min_m)
            & (r + travel <= rng.r_max_m)
            & (camera.height_above_ground(own) - travel > params.drone_radius_m)
        )
        if rng.min_diameter_px is not None:
            interior &= (
                2 * camera.intrinsics.fx_px * params.drone_radius_m / (y + travel)
                >= rng.min_diameter_px
            )
    return np.asarray(reach, dtype=np.float64), np.asarray(interior, dtype=bool)


def _lexmin_per_row(
    mask: npt.NDArray[np.bool_],
    primary: FloatArray,
    ids: npt.NDArray[np.int64],
    pr: npt.NDArray[np.intp],
    n_rows: int,
) -> npt.NDArray[np.int64]:
    """Per row, the pair (index) with the smallest ``primary`` among ``mask``, ties to the
    lowest id; -1 where the row has none."""
    out = np.full(n_rows, -1, dtype=np.int64)
    sel = np.nonzero(mask)[0]
    if sel.size == 0:
        return out
    order = sel[np.lexsort((ids[sel], primary[sel], pr[sel]))]
    rows_sorted = pr[order]
    first = np.ones(order.size, dtype=bool)
    first[1:] = rows_sorted[1:] != rows_sorted[:-1]
    out[rows_sorted[first]] = order[first]
    return out


def _away_per_row(
    own: FloatArray,
    pos: FloatArray,
    pr: npt.NDArray[np.intp],
    pc: npt.NDArray[np.intp],
    sel: npt.NDArray[np.bool_],
    n_rows: int,
) -> FloatArray:
    """Unit x-z directions that move each drone's image away from the peers of ``sel``
    (summed in the pairs' drone-id order); +x where they cancel."""
    p = own[pr[sel]]
    q = pos[pc[sel]]
    c = q[:, [0, 2]] * (p[:, 1] / np.maximum(q[:, 1], 1e-6))[:, None]
    d = p[:, [0, 2]] - c
    nd = np.hypot(d[:, 0], d[:, 1])
    unit = np.where((nd > 1e-9)[:, None], d / np.maximum(nd, 1e-300)[:, None], np.array([1.0, 0.0]))
    push = np.stack(
        [np.bincount(pr[sel], unit[:, 0], n_rows), np.bincount(pr[sel], unit[:, 1], n_rows)], 1
    )
    npush = np.hypot(push[:, 0], push[:, 1])
    u = np.where(
        (npush > 1e-9)[:, None], push / np.maximum(npush, 1e-300)[:, None], np.array([1.0, 0.0])
    )
    return np.stack([u[:, 0], np.zeros(n_rows), u[:, 1]], axis=1)


# --------------------------------------------------------------------------------------------
# The two hot loops, in numpy and in C (flight/_kernels.c). Both compute every value with the
# same operations in the same order, so they agree bit for bit (tests/core/test_kernels.py);
# C adds early exit. The C module is built on install; without it numpy does the work.
# --------------------------------------------------------------------------------------------

KERNELS_ENV = "FLIGHT_PLANNER_KERNELS"


def _load_kernels(choice: str) -> ModuleType | None:
    """The C kernels for ``choice`` (auto: if built; c: or fail saying why), or None."""
    if choice == "numpy":
        return None
    try:
        from flight import _kernels  # type: ignore[attr-defined]
    except ImportError as exc:
        if choice == "c":
            raise ImportError(
                f"{KERNELS_ENV}=c but the planner's C kernels are not built ({exc}); "
                "reinstall the package with a C compiler (pip install -e .)"
            ) from exc
        return None
    return _kernels  # type: ignore[no-any-return]


def _kernels_from_environment() -> ModuleType | None:
    choice = os.environ.get(KERNELS_ENV, "auto")
    if choice not in ("auto", "c", "numpy"):
        raise PlannerConfigError(f"{KERNELS_ENV} must be auto, c or numpy, got {choice!r}")
    return _load_kernels(choice)


_C: ModuleType | None = _kernels_from_environment()


def kernels_backend() -> str:
    """Which implementation of the planner's hot loops runs: ``"c"`` or ``"numpy"``."""
    return "numpy" if _C is None else "c"


def use_kernels(backend: str) -> None:
    """Switch the hot loops' implementation (``"c"`` or ``"numpy"``); for tests and benchmarks.
    Both give identical results."""
    global _C
    if backend not in ("c", "numpy"):
        raise ValueError(f"backend must be 'c' or 'numpy', got {backend!r}")
    _C = _load_kernels(backend)


_PairScan = tuple[
    npt.NDArray[np.int64],
    npt.NDArray[np.int64],
    FloatArray,
    npt.NDArray[np.bool_],
    FloatArray,
]


def _scan_pairs(  # noqa: PLR0913 - the C kernel pair_scan's inputs, which its numpy twin takes too
    rows: npt.NDArray[np.int64],
    swarm: _Swarm,
    w_peer: FloatArray,
    rho_peer: FloatArray,
    peer_reach: FloatArray,
    own_reach: FloatArray,
    w_path: FloatArray,
    rho_path: FloatArray,
    margin: float,
    k_half: int,
) -> _PairScan:
    """The broad phase and each neighbour pair's straight-path test.

    Returns the pairs (row, peer column) sorted by row, then by the peer's drone id; per pair
    the clearance now, whether the straight path conflicts within the horizon under either
    hypothesis, and the first conflicting sample (``k_half`` if none).
    """
    if _C is not None:
        n_rows = rows.size
        col_order = np.argsort(swarm.ids, kind="stable")
        rows64 = np.ascontiguousarray(rows, dtype=np.int64)
        args = (
            rows64,
            col_order,
            swarm.ids.size,
            np.ascontiguousarray(w_peer),
            np.ascontiguousarray(rho_peer),
            np.ascontiguousarray(peer_reach),
            np.ascontiguousarray(own_reach),
            np.ascontiguousarray(swarm.ignore),
            np.ascontiguousarray(w_path),
            np.ascontiguousarray(rho_path),
            float(margin),
            int(k_half),
        )
        cap = 16 * n_rows + 64
        while True:
            out = (
                np.empty(cap, np.int64),
                np.empty(cap, np.int64),
                np.empty(cap),
                np.empty(cap, np.bool_),
                np.empty(cap),
            )
            count = _C.pair_scan(*args, cap, *out)
            if count <= cap:
                return (out[0][:count], out[1][:count], out[2][:count], out[3][:count],
                        out[4][:count])
            cap = count

    n_rows = rows.size
    w_all = w_peer[:, 0]
    w_own = w_all[rows]
    du = w_own[:, None, 0] - w_all[None, :, 0]
    dv = w_own[:, None, 1] - w_all[None, :, 1]
    reach = own_reach[:, None] + peer_reach[None, :] + margin
    neighbour = du * du + dv * dv <= reach * reach
    neighbour &= ~swarm.ignore[None, :]
    neighbour[np.arange(n_rows), rows] = False
    pr, pc = np.nonzero(neighbour)
    order = np.lexsort((swarm.ids[pc], pr))  # pairs by row, then by the peer's drone id
    pr, pc = pr[order], pc[order]
    g_now = _clearance(w_path[pr, 0], rho_path[pr, 0], w_peer[pc, 0], rho_peer[pc, 0], margin)
    g_path = _clearance(w_path[pr], rho_path[pr], w_peer[pc], rho_peer[pc], margin)
    hit = g_path <= 0.0
    conf_pair: npt.NDArray[np.bool_] = np.asarray(hit.any(1), dtype=bool)
    first_k = np.minimum(
        np.where(hit[:, :k_half].any(1), np.argmax(hit[:, :k_half], axis=1), k_half),
        np.where(hit[:, k_half:].any(1), np.argmax(hit[:, k_half:], axis=1), k_half),
    ).astype(np.float64)
    return pr.astype(np.int64), pc.astype(np.int64), g_now, conf_pair, first_k


class _DetourSearch(NamedTuple):
    """One detour search: the detouring drones (D rows), their candidates (C each) and their
    neighbours' images."""

    p: FloatArray  # (D, 3) the drones' positions
    cand: FloatArray  # (D, C, 3) candidate velocities
    cost: FloatArray  # (D, C); inf where one may not be taken
    ranked: npt.NDArray[np.int64]  # (D, C) the candidates, cheapest first
    near_edge: npt.NDArray[np.bool_]  # (D,) near the edge of the detectable region
    dpr: npt.NDArray[np.int64]  # (P,) the neighbour pairs' detour rows, grouped by row ...
    dpc: npt.NDArray[np.int64]  # (P,) ... and neighbour columns
    first_pair: npt.NDArray[np.int64]  # (D,) the opponent's pair (or -1), tested first in C
    w_peer: FloatArray  # (N, 2K, 2) the peers' images under both hypotheses
    rho_peer: FloatArray  # (N, 2K)
    t: FloatArray  # (2K,) the instants of both hypotheses
    base_r: FloatArray  # (D,) the drones' own radii
    margin: float


def _search_detours(
    job: _DetourSearch, camera: Camera, params: PlannerParams
) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """Per detouring drone, the cheapest candidate (in ``ranked`` order) with a finite cost,
    inside the detectable region where the drone is near its edge (``near_edge``), whose path
    keeps clear of every neighbour (pairs ``dpr``, ``dpc``, grouped by detour row) under both
    hypotheses; -1 where none is. ``worst`` is each candidate's worst clearance, valid in the
    rows with no choice (for the escape rule). ``first_pair`` (per row, a pair index or -1)
    only orders the C code's tests."""
    p, cand, cost, ranked, near_edge, dpr, dpc, first_pair, w_peer, rho_peer, t, base_r, margin = (
        job
    )
    nd, n_c = cost.shape
    k_half = t.size // 2
    if _C is not None:
        inside = np.ones((nd, n_c), dtype=np.bool_)
        # Only candidates that can be chosen (finite cost) of drones near the edge of the range.
        test = near_edge[:, None] & np.isfinite(cost)
        if test.any():
            i_row, i_cand = np.nonzero(test)
            paths = p[i_row, None, :] + cand[i_row, i_cand][:, None, :] * t[None, :k_half, None]
            inside[i_row, i_cand] = camera.detectable_mask(
                paths, params.drone_radius_m, params.silhouette
            ).all(-1)
        row_start = np.searchsorted(dpr, np.arange(nd + 1)).astype(np.int64)
        chosen = np.empty(nd, np.int64)
        worst = np.full((nd, n_c), np.inf)
        _C.detour_search(
            nd,
            n_c,
            w_peer.shape[0],
            np.ascontiguousarray(p),
            np.ascontiguousarray(cand),
            np.ascontiguousarray(ranked, dtype=np.int64),
            np.ascontiguousarray(cost),
            inside,
            row_start,
            np.ascontiguousarray(dpc, dtype=np.int64),
            first_pair,
            np.ascontiguousarray(w_peer),
            np.ascontiguousarray(rho_peer),
            np.ascontiguousarray(t),
            k_half,
            np.ascontiguousarray(base_r, dtype=np.float64),
            params.silhouette == "paper",
            float(margin),
            chosen,
            worst,
        )
        return chosen, worst
    return _search_detours_numpy(job, camera, params)


def _search_detours_numpy(
    job: _DetourSearch, camera: Camera, params: PlannerParams
) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """:func:`_search_detours` in numpy: candidates a block at a time, cheapest first (the same
    choice as one by one)."""
    p, cand, cost, ranked, near_edge, dpr, dpc, _, w_peer, rho_peer, t, base_r, margin = job
    nd, n_c = cost.shape
    k_half = t.size // 2
    worst = np.full((nd, n_c), np.inf)
    inside = np.ones((nd, n_c), dtype=bool)
    chosen = np.full(nd, -1, dtype=np.int64)
    n_finite = int(np.isfinite(cost).sum(1).max())
    for lo, hi in ((0, 8), (8, 24), (24, n_finite)):
        if lo >= hi:
            break
        pending = np.nonzero(chosen < 0)[0]
        if pending.size == 0:
            break
        idx = ranked[pending, lo:hi]  # (Pn, B)
        paths = (
            p[pending, None, None, :]
            + cand[pending[:, None], idx][:, :, None, :] * t[None, None, :, None]
        )
        edge = near_edge[pending]
        if edge.any():
            ins = np.ones(idx.shape, dtype=bool)
            ins[edge] = camera.detectable_mask(
                paths[edge, :, :k_half], params.drone_radius_m, params.silhouette
            ).all(-1)
            inside[pending[:, None], idx] = ins
        slot_p = np.full(nd, -1, dtype=np.int64)
        slot_p[pending] = np.arange(pending.size)
        mine = slot_p[dpr] >= 0
        wb = np.full((pending.size, idx.shape[1]), np.inf)
        if mine.any():
            a_rows = slot_p[dpr[mine]]
            # Once per candidate, not per pair; the second half of the time axis repeats the first.
            w_h, rho_h = _image(paths[:, :, :k_half], base_r[pending][:, None, None], params)
            w_c = np.concatenate([w_h, w_h], axis=2)
            rho_c = np.concatenate([rho_h, rho_h], axis=2)
            g = _clearance(
                w_c[a_rows],
                rho_c[a_rows],
                w_peer[dpc[mine]][:, None],
                rho_peer[dpc[mine]][:, None],
                margin,
            ).min(-1)  # (Pm, B)
            starts = np.nonzero(np.r_[True, a_rows[1:] != a_rows[:-1]])[0]
            wb[a_rows[starts]] = np.minimum.reduceat(g, starts, axis=0)
        worst[pending[:, None], idx] = wb
        ok = (wb > 0.0) & inside[pending[:, None], idx] & np.isfinite(cost[pending[:, None], idx])
        first = np.where(ok.any(1), np.argmax(ok, axis=1), -1)
        got = first >= 0
        chosen[pending[got]] = idx[got, first[got]]
    return chosen, worst


def _limit_rows(v: FloatArray, limit: float) -> FloatArray:
    s = np.sqrt(np.einsum("ij,ij->i", v, v))
    return np.asarray(v * np.where(s > limit, limit / np.maximum(s, 1e-12), 1.0)[:, None])


def _vec(v: npt.ArrayLike) -> Vec3:
    a = np.asarray(v, dtype=np.float64)
    return (float(a[0]), float(a[1]), float(a[2]))


# --------------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------------


_last_valid: list[PlannerParams] = []


def _validated(params: PlannerParams) -> None:
    """``params.validate()``, once for the parameters a runner passes every tick (frozen, so
    the same object stays valid): the checks cost as much as a tenth of a plan step."""
    if not _last_valid or _last_valid[0] is not params:
        params.validate()
        _last_valid[:] = [params]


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
    _validated(params)
    others = [pe for pe in peers if pe.state.drone_id != own.drone_id]
    states = [own] + [pe.state for pe in others]
    ages = [0.0] + [pe.age_s for pe in others]
    sways = [0.0] + [pe.sway_m for pe in others] if any(pe.sway_m for pe in others) else None
    swarm = _swarm_from(states, ages, sways)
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
    params.validate()
    swarm = _swarm_from(states, ages if ages is not None else [0.0] * len(states))
    return _plan_rows(np.arange(len(states)), swarm, memories, camera, params, now)
