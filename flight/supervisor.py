"""The runner's decisions, in one pure place: every fault rule and every exit code.

``flight.runner`` is the I/O loop around this module: each control period it reads the vehicle
and the bus into :class:`Inputs`, calls :func:`decide`, and does what the :class:`Decision`
says. Nothing here touches a socket, a clock or a file, so every rule is tested in-process
(``tests/runner/test_supervisor.py``) and read in one file. docs/runner.md lists the faults,
what the drone does and the exit code of each.

The rules, in the order :func:`decide` applies them while flying (phase FLY or HOLD):

1. **Position lost**: no position from the vehicle for ``position_lost_s`` -> fail, exit 8.
2. **No fresh own position** (missing, or older than ``stale_after_s``; the velocity too):
   hover, publish nothing (peers then see this drone stale).
3. **Broker lost** (not connected, or our own state not echoed within 0.5 s): hover; after
   ``link_loss_after_s`` lost *and* silent (nothing at all arrived from the broker: a
   congested broker is late, not gone), the link-loss policy (``hover`` on, ``land``,
   ``rtl``: exit 10 once done).
4. **Broker back**: hover until every online peer's state is fresh, for at most
   ``peer_lost_after_s`` (a peer that stays stale is then flown around, see :func:`select_peers`).
5. **Plan** (``flight.planner.plan_step``) on the peers :func:`select_peers` keeps.
6. **Fence**: the velocity sent is clipped so that no command leaves :class:`Fence`.

Outside the loop: :func:`check_envelope` refuses a mission before arming (exit 2), and any
exception in the loop or a stalled loop is :data:`ExitCode.LOOP_FAILED` (8), made safe at once
by the runner (zero velocity, then HOLD or LAND); a stall of ``watchdog_periods`` periods is
a hover (zero velocity until the loop decides again), one of ``watchdog_fail_s`` the end.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from flight._state import DroneState, Mode, Peer, Vec3
from flight.camera import Camera
from flight.planner import NEAR_PLANE_M, Command, PlannerMemory, PlannerParams, Reason, Rule

__all__ = [
    "LINK_LOSS_POLICIES",
    "Action",
    "Decision",
    "Envelope",
    "ExitCode",
    "Fence",
    "Inputs",
    "LinkLossPolicy",
    "PeerSelection",
    "Phase",
    "SafetyConfig",
    "SupervisorState",
    "check_bounds",
    "check_envelope",
    "decide",
    "select_peers",
    "takeoff_blockers",
    "takeoff_clearances",
]


class ExitCode(enum.IntEnum):
    """``flight run``'s exit status; 0 only when the mission was flown as asked."""

    OK = 0
    REFUSED = 2
    """Bad option or destination, the vehicle not where the camera frame says, the launch
    point or take-off column outside the camera's view, no camera pose."""
    VEHICLE_NOT_FOUND = 3
    """No autopilot answered, or it never reported a global and a home position."""
    BROKER_UNREACHABLE = 4
    VEHICLE_REFUSED = 5
    """The vehicle refused to arm, take off or start offboard."""
    FAILSAFE = 6
    """The vehicle left OFFBOARD by itself: its failsafe took over."""
    INTERRUPTED = 7
    """Stopped (SIGINT/SIGTERM) before the destination was reached."""
    VEHICLE_ERROR = 8
    """The vehicle link failed otherwise (lost telemetry, takeoff timed out), or the control
    loop failed (an error, or no decision for ``watchdog_periods`` periods)."""
    LAND_TIMEOUT = 9
    """Landing was commanded, but the vehicle never reported itself on the ground and
    disarmed within ``land_timeout_s``."""
    LINK_LOST = 10
    """The broker stayed lost for ``link_loss_after_s`` and the link-loss policy (land or
    rtl) ended the mission."""


LOOP_FAILED = ExitCode.VEHICLE_ERROR
"""The exit code of a failed or stalled control loop (8, as the issue asks)."""


class Phase(enum.Enum):
    GROUND = "ground"
    TAKEOFF = "takeoff"
    FLY = "fly"
    HOLD = "hold"  # arrived, holding the destination with the position tracker
    LANDING = "landing"
    DONE = "done"


LinkLossPolicy = Literal["hover", "land", "rtl"]
LINK_LOSS_POLICIES: tuple[LinkLossPolicy, ...] = ("hover", "land", "rtl")

#: Field-operator defaults (docs/runner.md): a drone that cannot see its peers hovers, and
#: lands straight down (where its peers expect an orphan to go: its descent column) after
#: 15 s without the broker: long enough for a broker restart, short enough for a battery.
DEFAULT_LINK_LOSS: LinkLossPolicy = "land"
DEFAULT_LINK_LOSS_AFTER_S = 15.0

#: How far a vehicle held by its autopilot's position hold (PX4's Hold, the end of its
#: Takeoff, an offboard position setpoint) strays from the held point: PX4 v1.16 SIH's
#: largest recorded horizontal sway in Hold, 0.635 m from its mean (tests/data/px4/figures.json,
#: ``hover_sway_max_m``; docs/sitl.md, "Calibration"), which the stand-in reproduces
#: (``sitl`` ``NoiseSpec.wander_m``, 0.66 m peak). It is more than the runner's margins
#: (0.3 m position uncertainty, 4 px): two held drones that those margins just kept apart
#: overlapped in the 32-drone benchmark.
HOLD_SWAY_M = 0.64

#: Allowed ranges of every safety parameter: (low, high, unit).
BOUNDS: dict[str, tuple[float, float, str]] = {
    "stale_after_s": (0.05, 5.0, "s"),
    "position_lost_s": (0.5, 30.0, "s"),
    "peer_lost_after_s": (0.5, 60.0, "s"),
    "leftover_after_s": (5.0, 86400.0, "s"),
    "link_loss_after_s": (1.0, 600.0, "s"),
    "watchdog_periods": (2.0, 20.0, "periods"),
    "watchdog_fail_s": (0.1, 10.0, "s"),
    "fence_margin_m": (0.5, 100.0, "m"),
    "ceiling_m": (1.0, 120.0, "m above home"),
    "area_margin_m": (0.0, 100.0, "m"),
    "clock_window_s": (1.0, 600.0, "s"),
    "hold_sway_m": (0.0, 5.0, "m"),
}


def check_bounds(name: str, value: float) -> float:
    """``value`` if it is a finite number within ``BOUNDS[name]``, else ValueError naming both."""
    lo, hi, unit = BOUNDS[name]
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or not lo <= value <= hi
    ):
        raise ValueError(f"{name} = {value!r} is out of range; allowed: [{lo:g}, {hi:g}] {unit}")
    return float(value)


@dataclass(frozen=True)
class SafetyConfig:
    """The supervisor's parameters; :meth:`validate` checks each against :data:`BOUNDS`."""

    rate_hz: float = 20.0
    stale_after_s: float = 0.5
    """Own position (and velocity) older than this: hover."""
    position_lost_s: float = 3.0
    peer_lost_after_s: float = 5.0
    leftover_after_s: float = 600.0
    """A peer state older than this (by its sender's stamp) that nobody refreshes is a
    leftover of another mission: ignored and counted."""
    link_loss: LinkLossPolicy = DEFAULT_LINK_LOSS
    link_loss_after_s: float = DEFAULT_LINK_LOSS_AFTER_S
    watchdog_periods: float = 3.0
    """No decision for this many periods: the watchdog zeroes the velocity (a hover)."""
    watchdog_fail_s: float = 1.0
    """No decision for this long: the watchdog ends the mission (exit 8)."""
    hold_sway_m: float = HOLD_SWAY_M
    """How far a vehicle in a position hold strays from the held point (:data:`HOLD_SWAY_M`):
    the take-off waits with it and flying drones keep it from hovering peers."""

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def validate(self) -> SafetyConfig:
        for name in ("stale_after_s", "position_lost_s", "peer_lost_after_s",
                     "leftover_after_s", "link_loss_after_s", "watchdog_periods",
                     "watchdog_fail_s", "hold_sway_m"):  # fmt: skip
            check_bounds(name, getattr(self, name))
        if self.link_loss not in LINK_LOSS_POLICIES:
            raise ValueError(
                f"link-loss policy {self.link_loss!r} is not one of {', '.join(LINK_LOSS_POLICIES)}"
            )
        if self.position_lost_s <= self.stale_after_s:
            raise ValueError(
                f"position_lost_s ({self.position_lost_s:g} s) must exceed stale_after_s "
                f"({self.stale_after_s:g} s)"
            )
        return self


# --------------------------------------------------------------------------------------------
# The envelope: checked before arming, and the fence no command leaves
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Fence:
    """A camera-frame box (and a sphere of radius ``r_max_m`` around the camera) that no
    command leaves: the velocity towards a wall is cut so that the drone stops at it, within
    ``lookahead_s`` of braking, and one outside is brought back at a walking pace."""

    lo: Vec3
    hi: Vec3
    r_max_m: float
    lookahead_s: float = 1.0
    return_speed_mps: float = 0.3

    def contains(self, p: Vec3, slack_m: float = 0.0) -> bool:
        return all(
            lo - slack_m <= c <= hi + slack_m for c, lo, hi in zip(p, self.lo, self.hi, strict=True)
        ) and math.hypot(*p) <= self.r_max_m + slack_m

    def clip(self, p: Vec3, v: Vec3) -> tuple[Vec3, bool]:
        """The velocity ``v`` at ``p`` with every component that would leave the fence cut;
        True if anything was cut (the drone holds at the fence on that axis)."""
        out = list(v)
        cut = False
        t = self.lookahead_s
        for k in range(3):
            top = (self.hi[k] - p[k]) / t
            bottom = (self.lo[k] - p[k]) / t
            # Outside: come back at most at return_speed; inside: brake to stop at the wall.
            top = max(top, -self.return_speed_mps) if p[k] > self.hi[k] else max(top, 0.0)
            bottom = (
                min(bottom, self.return_speed_mps) if p[k] < self.lo[k] else min(bottom, 0.0)
            )
            if out[k] > top:
                out[k], cut = top, True
            elif out[k] < bottom:
                out[k], cut = bottom, True
        r = math.hypot(*p)
        if r > 1e-9:
            radial = sum(c * o for c, o in zip(p, out, strict=True)) / r
            room = (self.r_max_m - r) / t
            limit = max(room, -self.return_speed_mps) if room < 0 else room
            if radial > limit:
                excess = radial - limit
                out = [o - excess * c / r for o, c in zip(out, p, strict=True)]
                cut = True
        return (out[0], out[1], out[2]), cut


@dataclass(frozen=True)
class Envelope:
    """Where one mission may fly: built by :func:`check_envelope` before arming."""

    fence: Fence
    ceiling_z: float
    """The highest camera-frame z any command may reach (the altitude ceiling)."""


def check_envelope(  # noqa: PLR0913 - the envelope's inputs; the optional ones are keyword-only
    camera: Camera,
    params: PlannerParams,
    launch: Vec3,
    takeoff_top: Vec3,
    destination: Vec3,
    *,
    area: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] | None = None,
    area_margin_m: float = 2.0,
    fence_margin_m: float = 3.0,
    ceiling_m: float | None = None,
) -> tuple[Envelope | None, list[str]]:
    """Check a mission before arming; returns (the envelope, []) or (None, the reasons).

    ``launch`` is the vehicle's home and ``takeoff_top`` the top of its take-off column, in the
    camera frame; ``area`` the scenario's (x, y, height above ground) bounds when a scenario
    gives them. Refused: a launch point or take-off column not in front of the camera or
    outside its detectable range, the top of the column outside the image, a destination
    outside the area plus ``area_margin_m``, or one above the ceiling. Every reason has the
    numbers. ``ceiling_m`` is the ceiling's height above the launch point; None: the higher of
    the column top and the destination plus ``fence_margin_m``.
    """
    reasons: list[str] = []
    rng = camera.detectable
    for what, p in (("launch point", launch), ("take-off column top", takeoff_top)):
        r = math.hypot(*p)
        if p[1] < NEAR_PLANE_M:
            reasons.append(
                f"the {what} {_fmt(p)} is not in front of the camera: y = {p[1]:.2f} m, must be "
                f">= {NEAR_PLANE_M:g} m"
            )
        elif r > rng.r_max_m:
            reasons.append(
                f"the {what} {_fmt(p)} is {r:.1f} m from the camera, beyond its detectable "
                f"range [{rng.r_min_m:g}, {rng.r_max_m:g}] m"
            )
    verdict = camera.check(
        takeoff_top, params.drone_radius_m, params.silhouette, what="take-off column top"
    )
    if not verdict:
        reasons.extend(verdict.reasons)
    if area is not None:
        height = float(camera.height_above_ground(np.array(destination, dtype=float)))
        for axis, value, (lo, hi) in (("x", destination[0], area[0]),
                                      ("y", destination[1], area[1]),
                                      ("height", height, area[2])):  # fmt: skip
            if not lo - area_margin_m <= value <= hi + area_margin_m:
                reasons.append(
                    f"the destination {_fmt(destination)} is outside the scenario's area: "
                    f"{axis} = {value:.2f} m, allowed [{lo - area_margin_m:g}, "
                    f"{hi + area_margin_m:g}] m (area [{lo:g}, {hi:g}] plus {area_margin_m:g} m)"
                )
    top_z = max(takeoff_top[2], destination[2]) + fence_margin_m
    if ceiling_m is not None:
        ceiling_z = launch[2] + ceiling_m
        if destination[2] > ceiling_z or takeoff_top[2] > ceiling_z:
            reasons.append(
                f"the destination {_fmt(destination)} or the take-off height is above the "
                f"ceiling of {ceiling_m:g} m above the launch point (z <= {ceiling_z:.2f} m)"
            )
    else:
        ceiling_z = top_z
    if reasons:
        return None, reasons
    pts = (takeoff_top, destination)
    low: Vec3 = (
        min(p[0] for p in pts) - fence_margin_m,
        max(NEAR_PLANE_M * 2.0, min(p[1] for p in pts) - fence_margin_m),
        launch[2] + 0.5,  # never commanded into the ground
    )
    high: Vec3 = (
        max(p[0] for p in pts) + fence_margin_m,
        max(p[1] for p in pts) + fence_margin_m,
        ceiling_z,
    )
    fence = Fence(low, high, max(rng.r_max_m, math.hypot(*destination)) + fence_margin_m)
    return Envelope(fence, ceiling_z), []


# --------------------------------------------------------------------------------------------
# Which peers count, and as what
# --------------------------------------------------------------------------------------------

_ZERO: Vec3 = (0.0, 0.0, 0.0)

#: Vertical spacing of the obstacles that stand for a dead peer's descent column: PX4 lands a
#: vehicle that lost offboard without RC a few seconds later, straight down.
COLUMN_STEP_M = 0.2
#: Synthetic obstacle ids (the column below peer n) start here: above every wire id (255).
COLUMN_ID_BASE = 1000


@dataclass(frozen=True)
class PeerSelection:
    peers: list[Peer]
    """What the planner sees (columns included)."""
    leftovers: list[int] = field(default_factory=list)
    """Ignored: states older than ``leftover_after_s`` that nobody refreshes."""
    static: list[int] = field(default_factory=list)
    """Offline peers that ended holding (ARRIVED or HOLD): static obstacles."""
    columns: list[int] = field(default_factory=list)
    """Offline or silent peers that did not end holding: flown around with their descent
    column (PX4 lands such an orphan)."""
    stale: list[int] = field(default_factory=list)
    """Online peers whose state is older than ``stale_after_s``."""


def _column(state: DroneState, ground_z: float, age_s: float) -> list[Peer]:
    """Obstacles every COLUMN_STEP_M (at most 99) below ``state`` down to the ground."""
    x, y, z = state.position
    height = z - ground_z
    if height <= 0:
        return []
    n = min(99, max(1, math.ceil(height / COLUMN_STEP_M)))
    step = height / n
    out = []
    for k in range(1, n + 1):
        p = (x, y, z - k * step)
        s = DroneState(COLUMN_ID_BASE + 100 * state.drone_id + k, state.seq, state.stamp, p,
                       _ZERO, p, Mode.LANDING, online=False)  # fmt: skip
        out.append(Peer(s, age_s))
    return out


def select_peers(
    peers: Sequence[Peer], cfg: SafetyConfig, *, ground_z: float, own_id: int
) -> PeerSelection:
    """What the planner flies around, from the bus's peers (pure; docs/mqtt.md, "What a
    peer's state may do").

    * LANDED: forgotten. A state older than ``leftover_after_s`` that is not live (a retained
      leftover, or an offline peer's last word): ignored and counted.
    * offline (its will or goodbye) in ARRIVED or HOLD: a static obstacle, age 0.
    * offline otherwise, or online but silent (no message) for ``peer_lost_after_s``: an
      obstacle at its last position and its descent column down to the ground.
    * online and talking: as it is, its age capped at ``peer_lost_after_s`` so that no peer
      widens its no-entry area without bound, however old its stamps say it is.

    A peer pinned by its vehicle's position hold away from its destination, hovering for
    safety (HOLD) or offline there (its vehicle left holding where its runner ended), carries
    the hold sway, ``Peer.sway_m = cfg.hold_sway_m``, by which the planner widens its no-entry
    area (a bound on where it may go, not an uncertainty about where it is: it never makes the
    side a drone is on a guess). A flying drone then keeps the sway from it, so that it may
    itself begin to hover there (any tick may be the start of a hover) without the two held
    drones swaying into each other's image. A peer ARRIVED (holding its destination, online or
    offline) is not widened: the destinations are drawn at the planner's margins (the paper's
    density), and a neighbour whose destination lies within the sway could never arrive. Nor
    is a flying one (CRUISE, DETOUR, WAIT): widened, two drones flying to neighbouring
    destinations each found its own inside the other's area and made way for each other for
    minutes on PX4 (the demo's paper scenario, seed 1).
    """
    sway = cfg.hold_sway_m
    sel = PeerSelection([])
    for peer in peers:
        s = peer.state
        if s.drone_id == own_id or s.mode == Mode.LANDED:
            continue
        silent = peer.age_s if peer.silent_s is None else peer.silent_s
        live = not peer.replayed
        # An infinite age is an unknown one (a stamp in our future), not an old one.
        old = math.isfinite(peer.age_s) and peer.age_s > cfg.leftover_after_s
        if old and (not s.online or not live):
            sel.leftovers.append(s.drone_id)
            continue
        if not s.online or silent > cfg.peer_lost_after_s:
            frozen = dataclasses.replace(s, online=False, velocity=(0.0, 0.0, 0.0))
            sel.peers.append(Peer(frozen, 0.0, sway_m=0.0 if s.mode == Mode.ARRIVED else sway))
            if s.mode in (Mode.ARRIVED, Mode.HOLD):
                sel.static.append(s.drone_id)
            else:
                sel.columns.append(s.drone_id)
                sel.peers.extend(_column(frozen, ground_z, 0.0))
            continue
        age = min(peer.age_s, cfg.peer_lost_after_s)
        if peer.age_s > cfg.stale_after_s:
            sel.stale.append(s.drone_id)
        sel.peers.append(
            Peer(s, age, peer.silent_s, peer.replayed, sway if s.mode == Mode.HOLD else 0.0)
        )
    return sel


def takeoff_blockers(
    top: Vec3, peers: Sequence[Peer], cfg: SafetyConfig, camera: Camera, params: PlannerParams,
    *, ground_z: float, own_id: int,
) -> list[int]:  # fmt: skip
    """The peers (ids) in the image where the take-off ends (:func:`takeoff_clearances`
    not above 0): the drone waits on the ground while there is any."""
    gaps = takeoff_clearances(
        top, peers, cfg, camera, params, ground_z=ground_z, own_id=own_id
    )  # fmt: skip
    return sorted(i for i, g in gaps.items() if g <= 0.0)


def takeoff_clearances(
    top: Vec3, peers: Sequence[Peer], cfg: SafetyConfig, camera: Camera, params: PlannerParams,
    *, ground_z: float, own_id: int,
) -> dict[int, float]:  # fmt: skip
    """Per peer (id), the image clearance (normalised; <= 0: in the way) between it and this
    drone at the top of its take-off column, with the planner's margins and the hold sway. The
    climb is PX4's own and plans nothing, so a drone that took off into a
    peer hovering there (a runner that had ended, its vehicle holding mid-flight) overlapped it
    until the planner took over and moved apart. Peers as :func:`select_peers` counts them,
    without the columns below the dead ones (the take-off column is its own).

    The top is where PX4's Takeoff ends in its position hold (and where a hover right after
    it pins the drone), so this drone sways there by ``cfg.hold_sway_m``; so may the peer (it
    holds, or may begin to hover where it is). Both radii carry the sway. An ARRIVED peer holds
    its destination, which its state carries: it counts there as well as where its sway has it
    now. (Without the sway, in the 32-drone benchmark, drones took off at a moment when a
    holding peer's published position had swayed just clear, and two held drones overlapped
    for minutes.)"""
    from flight.overlap import image_disks, margin_normalised

    sel = select_peers(peers, cfg, ground_z=ground_z, own_id=own_id)
    points: list[tuple[int, Vec3]] = []
    for p in sel.peers:
        s = p.state
        if s.drone_id >= COLUMN_ID_BASE:
            continue
        points.append((s.drone_id, s.position))
        if s.mode == Mode.ARRIVED:
            points.append((s.drone_id, s.destination))
    points = [(i, q) for i, q in points if q[1] > NEAR_PLANE_M]
    if not points or top[1] <= NEAR_PLANE_M:
        return {}
    radius = params.drone_radius_m + params.position_uncertainty_m + cfg.hold_sway_m
    uv, rho = image_disks(
        np.array([top, *(q for _, q in points)], dtype=float), radius, params.silhouette
    )
    gap = np.hypot(*(uv[1:] - uv[0]).T) - (rho[1:] + rho[0] + margin_normalised(
        camera, params.margin_px
    ))  # fmt: skip
    out: dict[int, float] = {}
    for (i, _), g in zip(points, gap.tolist(), strict=True):
        out[i] = min(out.get(i, math.inf), g)
    return out


# --------------------------------------------------------------------------------------------
# One decision per control period
# --------------------------------------------------------------------------------------------


class Action(enum.Enum):
    FLY = "fly"
    """Send ``Decision.velocity`` (camera frame) through the position tracker."""
    HOVER = "hover"
    """Hold where the hover began (once arrived: the destination), by the vehicle's own
    position hold: a late setpoint of a fixed point still holds it."""
    HOLD_DESTINATION = "hold destination"
    """Arrived: hold the destination with the tracker."""
    LAND = "land"
    RTL = "rtl"
    FAIL = "fail"
    """End the mission with ``Decision.exit_code``; the runner makes the vehicle safe."""
    NONE = "none"
    """Nothing to send (not flying)."""


@dataclass(frozen=True)
class SupervisorState:
    phase: Phase = Phase.GROUND
    memory: PlannerMemory = PlannerMemory()
    link_lost_since: float | None = None
    waiting_fresh_since: float | None = None
    link_policy_done: bool = False


@dataclass(frozen=True)
class Inputs:
    """What the runner read this period (all times on its monotonic clock)."""

    now: float
    own: DroneState | None
    """This drone's fresh state (position and velocity younger than ``stale_after_s``)."""
    position_silent_s: float
    """Time since the last fresh own state, position and velocity (inf if none yet)."""
    bus_connected: bool
    peers: Sequence[Peer]
    bus_silent_s: float = math.inf
    """Time since anything last arrived from the broker: a congested link is late, not
    silent, and only silence is a link loss."""
    ground_z: float = -1.0


@dataclass(frozen=True)
class Decision:
    state: SupervisorState
    action: Action
    command: Command | None = None
    selection: PeerSelection | None = None
    exit_code: ExitCode | None = None
    message: str = ""
    notes: tuple[str, ...] = ()
    """Operator messages, said once at the transition that produced them."""

    @property
    def velocity(self) -> Vec3:
        return (0.0, 0.0, 0.0) if self.command is None else self.command.velocity


def _hover(state: SupervisorState, rule: Rule, detail: str, **kw: object) -> Decision:
    return Decision(
        state, Action.HOVER, Command(_ZERO, Mode.HOLD, Reason(rule, detail=detail)), **kw  # type: ignore[arg-type]
    )


def decide(
    state: SupervisorState,
    inputs: Inputs,
    cfg: SafetyConfig,
    *,
    drone_id: int,
    camera: Camera,
    params: PlannerParams,
) -> Decision:
    """The next phase, the command and why, for one control period (module docstring)."""
    from flight.planner import plan_step

    if state.phase not in (Phase.FLY, Phase.HOLD):
        return Decision(state, Action.NONE)
    now = inputs.now
    notes: list[str] = []
    # 1, 2: own position
    if inputs.own is None:
        if inputs.position_silent_s > cfg.position_lost_s:
            return Decision(
                state, Action.FAIL, exit_code=ExitCode.VEHICLE_ERROR,
                message=f"no fresh position and velocity from the vehicle for "
                f"{inputs.position_silent_s:.1f} s: telemetry link lost, or its estimate invalid?",
            )  # fmt: skip
        return _hover(state, Rule.NO_FREE_DIRECTION, "no fresh position of our own")
    own = inputs.own
    # 3: broker lost, and the link-loss policy
    if not inputs.bus_connected:
        since = state.link_lost_since if state.link_lost_since is not None else now
        if state.link_lost_since is None:
            notes.append(f"drone {drone_id}: broker lost, hovering")
        state = dataclasses.replace(state, link_lost_since=since, waiting_fresh_since=None)
        lost_for = min(now - since, inputs.bus_silent_s)
        if lost_for >= cfg.link_loss_after_s and cfg.link_loss != "hover":
            action = Action.LAND if cfg.link_loss == "land" else Action.RTL
            what = "landing" if action == Action.LAND else "returning to launch"
            return Decision(
                dataclasses.replace(state, link_policy_done=True), action,
                Command(_ZERO, Mode.LANDING, Reason(Rule.STALE_PEER, detail="link lost")),
                exit_code=ExitCode.LINK_LOST,
                message=f"the broker was lost for {lost_for:.1f} s (--link-loss-after "
                f"{cfg.link_loss_after_s:g}): {what} (--link-loss {cfg.link_loss})",
                notes=tuple(notes),
            )  # fmt: skip
        return _hover(
            state, Rule.STALE_PEER, f"broker lost {lost_for:.1f} s ago, hovering",
            notes=tuple(notes),
        )  # fmt: skip
    if state.link_lost_since is not None:
        state = dataclasses.replace(state, link_lost_since=None, waiting_fresh_since=now)
    selection = select_peers(inputs.peers, cfg, ground_z=inputs.ground_z, own_id=drone_id)
    # 4: broker back: wait (bounded) until every talking peer is fresh again
    if state.waiting_fresh_since is not None:
        waited = now - state.waiting_fresh_since
        if selection.stale and waited < cfg.peer_lost_after_s:
            ids = ", ".join(str(i) for i in selection.stale)
            return _hover(
                state, Rule.STALE_PEER, f"broker back, waiting for fresh states of {ids}",
                selection=selection,
            )  # fmt: skip
        state = dataclasses.replace(state, waiting_fresh_since=None)
        notes.append(f"drone {drone_id}: peers fresh again, resuming")
    # 5: plan
    if state.phase == Phase.HOLD:
        return Decision(
            state, Action.HOLD_DESTINATION, Command(_ZERO, Mode.ARRIVED, Reason(Rule.ARRIVED)),
            selection=selection, notes=tuple(notes),
        )  # fmt: skip
    cmd, memory = plan_step(own, selection.peers, camera, params, state.memory, now)
    state = dataclasses.replace(state, memory=memory)
    if cmd.mode == Mode.ARRIVED:
        state = dataclasses.replace(state, phase=Phase.HOLD)
        return Decision(state, Action.HOLD_DESTINATION, cmd, selection, notes=tuple(notes))
    return Decision(state, Action.FLY, cmd, selection, notes=tuple(notes))


def _fmt(p: Sequence[float]) -> str:
    return "(" + ", ".join(f"{c:.2f}" for c in p) + ")"
