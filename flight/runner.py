"""The mission runner: one drone flies the positioning algorithm through its autopilot.

:class:`MissionRunner` drives a vehicle link (``flight.vehicle``) and a state bus
(``flight.bus``) and flies the very planner the simulator runs (:func:`flight.planner.plan_step`)
as offboard velocity setpoints; the safety rules it obeys are decided in ``flight.supervisor``.
Its flow, safety rules, exit codes and log are told in docs/runner.md, their one home.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TextIO

from flight._led import LedBeacon
from flight._state import DroneState, Mode, Peer, Vec3
from flight._wire import CameraPoseMessage
from flight.bus import BrokerUnavailable, MeasurementTable, StateBus
from flight.bus._camera import KEPT_PER_DRONE
from flight.camera import Camera
from flight.estimate import (
    Estimate,
    FusionParams,
    GnssFix,
    camera_corrected_peers,
    fix_at,
    fuse,
    fuse_recent,
)
from flight.frames import CameraFrame
from flight.planner import Command, PlannerParams
from flight.scenario import GeodeticPose, camera_with_pose
from flight.supervisor import (
    LINK_LOSS_POLICIES,
    LOOP_FAILED,
    Action,
    Decision,
    Envelope,
    ExitCode,
    Inputs,
    LinkLossPolicy,
    Phase,
    SafetyConfig,
    SupervisorState,
    check_bounds,
    check_envelope,
    decide,
    select_peers,
    takeoff_blockers,
    takeoff_clearances,
)
from flight.tracking import PositionTracker, ReferencePoint
from flight.vehicle import (
    FailsafeTakeover,
    LandingTimeout,
    VehicleError,
    VehicleLink,
    VehicleNotFound,
    VehicleRefused,
)
from sitl.gnss import GnssErrorModel, GnssErrorProcess

__all__ = [
    "FLIGHT_MARGINS",
    "ExitCode",
    "MissionError",
    "MissionRunner",
    "Outcome",
    "RunnerConfig",
    "flight_params",
]

_log = logging.getLogger(__name__)

OnArrival = Literal["hold", "land"]

_POSITION_LOST_S = 3.0  # no position for this long while flying: the link is gone
#: After SIGINT/SIGTERM the runner ends within this, whatever the LED controller, the broker
#: or MAVSDK do (``flight run`` exits hard at the bound: the vehicle then leaves offboard by
#: its own offboard-loss failsafe, as no setpoint follows).
STOP_BOUND_S = 10.0
#: How often a drone waiting on the ground for a clear take-off looks again.
TAKEOFF_CLEAR_POLL_S = 0.5
#: ... and at most this long while the states are fresh: then it takes off to the nearest
#: clear height of its column, in steps of this.
TAKEOFF_WAIT_MAX_S = 10.0
TAKEOFF_HEIGHT_STEP_M = 0.25
#: At the end, the drone's last state is published once the vehicle moves slower than this,
#: or after this long at the most (the stop bound leaves room for it).
LAST_STATE_SPEED_MPS = 0.3
LAST_STATE_WAIT_S = 1.5
#: How long a runner without --camera or a scenario pose waits for the camera's retained
#: pose on the broker (it comes with the subscription, within milliseconds).
CAMERA_POSE_WAIT_S = 2.0
#: With --camera-feedback and --led-port: no measurement of this drone for this long, and its
#: panels send its id alone, not telemetry, until the camera has named it again.
IDENTIFIED_FOR_S = 3.0

#: Margins the runner flies with at the least (the simulator's exact defaults are smaller):
#: a hovering PX4 SIH vehicle wanders about +-0.25 m and its velocity estimate is noisy by
#: about 0.3 m/s, and a peer's state is up to one control period plus the bus latency old.
FLIGHT_MARGINS = {"position_uncertainty_m": 0.3, "margin_px": 4.0, "arrival_tolerance_m": 0.3}

#: How a flying drone approaches its destination, where the scenario leaves it to the runner:
#: PX4 tracks a velocity setpoint with a lag of about half a second, so a drone that cruises up
#: to the arrival tolerance (as the paper's kinematic drones do) overshoots it by a metre and
#: hands over to the position hold at cruise speed. Slowing in proportion to the distance left
#: (0.8/s: 1 m/s from 1.25 m out, 0.24 m/s at the 0.3 m tolerance), counted from where the
#: drone's velocity takes it in PX4's lag (0.5 s; without it the law overshoots), and arriving
#: only at a walking pace on its own estimate lets the hold start where the drone is.
FLIGHT_APPROACH = {"approach_gain_per_s": 0.8, "approach_lag_s": 0.5, "arrival_speed_mps": 0.3}

#: A flying drone moves apart from an overlap at least this fast, whatever its cruise speed:
#: a hovering PX4 vehicle sways at up to about 0.46 m/s, and an ended peer holding on its own
#: GNSS drifts with the receiver's bias, so a drone cruising at 0.05 m/s that moved apart at
#: that speed was overtaken (BENCHMARKS.md, "The closed loop and the drones that ended").
FLIGHT_APART_SPEED_MPS = 0.5

#: Before an on-arrival landing: still within the arrival tolerance and below this speed for
#: this long (or the time limit), so that PX4's LAND starts from a hover above the destination.
SETTLE_SPEED_MPS = 0.15
SETTLE_FOR_S = 1.0
SETTLE_LIMIT_S = 8.0
#: Stopped (SIGINT/SIGTERM) while holding the destination, the runner waits at most this long
#: for such a moment before it hands over to HOLD (within :data:`STOP_BOUND_S`).
STOP_SETTLE_LIMIT_S = 2.0
#: Then in PX4's own HOLD, still (below SETTLE_SPEED_MPS) for this long, at most the limit.
HOLD_BEFORE_LAND_S = 2.0
HOLD_BEFORE_LAND_LIMIT_S = 6.0


def flight_params(
    params: PlannerParams, rate_hz: float, speed_mps: float | None = None
) -> PlannerParams:
    """The planner parameters for flying: at least :data:`FLIGHT_MARGINS`, the approach of
    :data:`FLIGHT_APPROACH` where the scenario sets none, a move-apart speed of at least
    :data:`FLIGHT_APART_SPEED_MPS`, the control period of ``rate_hz`` and, if given, the
    cruise speed."""
    changes: dict[str, Any] = {
        name: max(getattr(params, name), floor) for name, floor in FLIGHT_MARGINS.items()
    }
    for name, default in FLIGHT_APPROACH.items():
        if getattr(params, name) == 0:  # 0: not set (the paper's kinematic drone)
            changes[name] = default
    changes["apart_speed_mps"] = max(params.apart_speed_mps, FLIGHT_APART_SPEED_MPS)
    changes["control_period_s"] = 1.0 / rate_hz
    if speed_mps is not None:
        changes["speed_mps"] = speed_mps
    return dataclasses.replace(params, **changes).validate()


@dataclass(frozen=True)
class Outcome:
    code: ExitCode
    message: str
    arrived: bool = False


def exit_code_of(exc: VehicleError) -> ExitCode:
    """The exit status a mission ends with when the vehicle link raises ``exc``."""
    if isinstance(exc, FailsafeTakeover):
        return ExitCode.FAILSAFE
    if isinstance(exc, LandingTimeout):
        return ExitCode.LAND_TIMEOUT
    if isinstance(exc, VehicleRefused):
        return ExitCode.VEHICLE_REFUSED
    return ExitCode.VEHICLE_ERROR


class MissionError(Exception):
    def __init__(self, code: ExitCode, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class RunnerConfig:
    """Everything one drone's mission needs, checked by :meth:`validate` before connecting."""

    drone_id: int
    destination: Vec3
    camera: Camera
    pose: GeodeticPose | None
    """None: the camera's pose shared on the broker (``flight camera-pose``)."""
    params: PlannerParams
    rate_hz: float = 20.0
    takeoff_alt_m: float | None = None
    """Above home; None: the destination's height above home (at least 1 m)."""
    on_arrival: OnArrival = "hold"
    hold_for_s: float | None = None
    """Hold this long after arrival, then finish; None: until SIGINT/SIGTERM."""
    connect_timeout_s: float = 30.0
    ready_timeout_s: float = 60.0
    broker_timeout_s: float = 10.0
    takeoff_timeout_s: float = 60.0
    land_timeout_s: float = 120.0
    peer_lost_after_s: float = 5.0
    max_home_distance_m: float = 1000.0
    """Refuse to fly a vehicle farther than this from the camera (a wrong --camera pose)."""
    log_path: Path | None = None
    led_port: str | None = None
    """Serial port of the LED controller; None: no LEDs."""
    led_data: str | Path = "telemetry"
    """What the LEDs send: a file's bytes, or "telemetry" (the drone's own state)."""
    led_modulation: str | None = None
    """The LEDs' modulation, "nrz" or "pilot"; None: led_tx's default (NRZ, as ``edge decode``)."""
    link_loss: LinkLossPolicy = "land"
    link_loss_after_s: float = 15.0
    leftover_after_s: float = 600.0
    area: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] | None = None
    """The scenario's area (x, y, height above ground), when a scenario gives one."""
    area_margin_m: float = 2.0
    fence_margin_m: float = 3.0
    ceiling_m: float | None = None
    """The altitude ceiling above home; None: the mission's highest point plus the fence
    margin."""
    watchdog_periods: float = 3.0
    """No decision for this many control periods: zero velocity (hover) at once."""
    watchdog_fail_s: float = 1.0
    """No decision for this long: the mission ends (exit 8, HOLD or LAND)."""
    receiver: GnssErrorModel | None = None
    """What the drone knows of its GNSS receiver's error (sitl.gnss): the sigma of a fix
    goes with every shared state, and the planners widen this drone's no-entry area by it.
    None: no sigma shared (0, as a version-1 peer: the fixed ``position_uncertainty_m`` alone)."""
    camera_feedback: bool = False
    """Fuse the camera's measurements of this drone (``<prefix>/drones/<id>/measurement``)
    with its GNSS (flight.estimate) and share the corrected position and its smaller sigma;
    GNSS alone, with its sigma, while there is no usable measurement. Needs ``receiver``."""
    camera_max_age_s: float = 0.5
    """A measurement older than this (its frame's stamp against this drone's clock) is not
    used: GNSS alone."""
    injected_gnss_error: GnssErrorModel | None = None
    """For SITL on a simulator whose GNSS has no error of its own (PX4 SIH adds white noise
    only): this receiver error (sitl.gnss, seeded by the drone id) is added to every fix the
    vehicle reports, before anything uses it. The vehicle's own estimate, its position hold
    and the recorded truth stay true, as a real drone's truth does. Never for a real flight."""
    camera_frames: int = 10
    """How many of this drone's latest measurements the fusion takes at once
    (``flight.estimate.fuse_recent``: the camera's noise averaged over them, the bias's drift
    since the frame predicted); 1: the latest alone (``fuse``)."""

    def fusion(self) -> FusionParams:
        n = self.camera_frames
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= KEPT_PER_DRONE:
            raise ValueError(
                f"camera frames {n!r} is not allowed: a whole number from 1 to {KEPT_PER_DRONE}"
            )
        return FusionParams(
            max_age_s=self.camera_max_age_s,
            receiver=self.receiver if self.receiver is not None else GnssErrorModel(),
        ).validate()

    def safety(self) -> SafetyConfig:
        return SafetyConfig(
            rate_hz=self.rate_hz,
            stale_after_s=self.params.stale_after_s,
            position_lost_s=_POSITION_LOST_S,
            peer_lost_after_s=self.peer_lost_after_s,
            leftover_after_s=self.leftover_after_s,
            link_loss=self.link_loss,
            link_loss_after_s=self.link_loss_after_s,
            watchdog_periods=self.watchdog_periods,
            watchdog_fail_s=self.watchdog_fail_s,
        )

    def validate(self) -> RunnerConfig:
        from flight._wire import check_drone_id

        check_drone_id(self.drone_id)
        self.safety().validate()
        check_bounds("area_margin_m", self.area_margin_m)
        check_bounds("fence_margin_m", self.fence_margin_m)
        if self.ceiling_m is not None:
            check_bounds("ceiling_m", self.ceiling_m)
        self.fusion()
        if self.camera_feedback and (self.receiver is None or not self.receiver.enabled):
            raise ValueError(
                "camera feedback needs the GNSS receiver's error model (receiver, flight run "
                "--gnss-sigma): the fusion trusts the camera against the fix's sigma and shares "
                "GNSS's sigma when the camera's measurement is missing"
            )
        if self.link_loss not in LINK_LOSS_POLICIES:
            raise ValueError(f"link-loss policy {self.link_loss!r} is not hover, land or rtl")
        if not (math.isfinite(self.rate_hz) and 2.0 < self.rate_hz <= 100.0):
            raise ValueError(
                f"control rate {self.rate_hz!r} Hz is not allowed: PX4 needs more than 2 Hz; "
                "allowed: (2, 100] Hz"
            )
        if self.takeoff_alt_m is not None and not (
            math.isfinite(self.takeoff_alt_m) and 1.0 <= self.takeoff_alt_m <= 120.0
        ):
            raise ValueError(f"takeoff altitude {self.takeoff_alt_m!r} m is not in [1, 120] m")
        if self.on_arrival not in ("hold", "land"):
            raise ValueError(f"on-arrival action {self.on_arrival!r} is not hold or land")
        if self.hold_for_s is not None and not (
            math.isfinite(self.hold_for_s) and self.hold_for_s >= 0
        ):
            raise ValueError(f"hold time {self.hold_for_s!r} s must be a finite number >= 0")
        for name in ("connect_timeout_s", "ready_timeout_s", "broker_timeout_s",
                     "takeoff_timeout_s", "land_timeout_s"):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number of seconds > 0, got {v!r}")
        if self.led_modulation is not None:
            from led_tx.modulations import Modulation

            allowed = [m.value for m in Modulation]
            if self.led_modulation not in allowed:
                raise ValueError(
                    f"LED modulation {self.led_modulation!r} is not one of {', '.join(allowed)}"
                )
        return self


# json.dumps with options builds a new encoder for every call (every tick's record).
_encode_record = json.JSONEncoder(separators=(",", ":")).encode


class JsonLinesLog:
    """A JSON-lines file written by a thread, so that the control loop never waits for a disk.

    Records are serialised at once but handed to the writer thread in batches: when the
    oldest unhanded line is ``batch_s`` old (checked at each write), at :meth:`flush` (the
    runner flushes at every change of phase, so that a reader following the file sees a new
    phase at once) and at :meth:`close`. The thread writes and flushes each batch with one
    system call, so what was handed over is on disk even if the process is then killed;
    a SIGKILL loses at most the last ``batch_s`` of records. Handing over every line instead
    woke the thread (and moved the GIL) 20 times a second for a few hundred bytes.
    """

    def __init__(
        self, path: Path, *, batch_s: float = 0.25, clock: Callable[[], float] = time.monotonic
    ) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file: TextIO = path.open("w", encoding="utf-8")
        self._queue: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._pending: list[str] = []
        self._batch_s = batch_s
        self._clock = clock
        self._oldest = 0.0
        self._thread = threading.Thread(target=self._drain, name="runner-log", daemon=True)
        self._thread.start()

    def write(self, record: dict[str, Any]) -> None:
        now = self._clock()
        if not self._pending:
            self._oldest = now
        self._pending.append(_encode_record(record))
        if now - self._oldest >= self._batch_s:
            self.flush()

    def flush(self) -> None:
        """Hand every line written so far to the writer thread."""
        if self._pending:
            self._pending.append("")  # the last line's newline
            self._queue.put("\n".join(self._pending))
            self._pending = []

    def _drain(self) -> None:
        while (chunk := self._queue.get()) is not None:
            self._file.write(chunk)
            self._file.flush()
        self._file.close()

    async def close(self) -> None:
        self.flush()
        self._queue.put(None)
        await asyncio.get_running_loop().run_in_executor(None, self._thread.join, 5.0)


def _r(v: Sequence[float], nd: int = 4) -> list[float]:
    return [round(float(x), nd) for x in v]


def _planner_stop(d: Decision) -> bool:
    """The planner stopped the drone where it is (WAIT, or a HOLD without a move apart)."""
    return (
        d.action == Action.FLY
        and d.command is not None
        and d.command.mode in (Mode.HOLD, Mode.WAIT)
        and not any(d.velocity)
    )


class MissionRunner:
    """Flies one mission: ``await MissionRunner(config, vehicle, bus).run(stop)``.

    ``stop`` is set by the caller on SIGINT/SIGTERM. :meth:`run` never raises for anything
    the field can cause; it returns an :class:`Outcome` with the exit code and a message.
    The decisions are :mod:`flight.supervisor`'s; this class reads, sends and waits.
    """

    def __init__(
        self,
        config: RunnerConfig,
        vehicle: VehicleLink,
        bus: StateBus,
        *,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config.validate()
        self.vehicle = vehicle
        self.bus = bus
        self._frame: CameraFrame | None = None
        self.camera = config.camera
        if config.pose is not None:
            self._set_pose(config.pose)
        self.params = config.params
        self.safety = config.safety()
        self._clock = clock
        self._wall = wall_clock
        self._say = say or (lambda text: _log.info("%s", text))
        self._sup = SupervisorState()
        self._seq = 0
        self._mode = Mode.LANDED
        self._hold_target_ned: Vec3 | None = None
        self._hover_pin_ned: Vec3 | None = None
        """Where the current hover began (vehicle NED), held by PX4's position control."""
        self._tracker = PositionTracker()
        self._reference = ReferencePoint()
        """Where PX4's own position loop flies the drone (flight.tracking); the tracker only
        without a local position."""
        self._tracked_at: float | None = None
        self._arrived = asyncio.Event()
        self._fatal: MissionError | None = None
        self._fatal_event = asyncio.Event()
        self._log: JsonLinesLog | None = None
        self._logged_phase: Phase | None = None
        self._tick_task: asyncio.Task[None] | None = None
        self._thread_watchdog_stop = threading.Event()
        self.stall_zeroes = 0
        """Times the thread watchdog zeroed the setpoint of a blocked loop."""
        self._last_own: DroneState | None = None
        self._fresh_at: float | None = None
        """When the last fresh own state (position and velocity) was read."""
        self._last_decision_at: float | None = None
        self._envelope: Envelope | None = None
        self._takeoff_top: Vec3 | None = None
        self._home_geo: tuple[float, float, float] | None = None
        self._link_action: Action | None = None
        self.led: LedBeacon | None = None
        self._led_task: asyncio.Task[None] | None = None
        self.ticks = 0
        self.setpoints_sent = 0
        self.hover_ticks = 0
        """Ticks on which the loop hovered for safety (broker lost, peers not fresh, no fix)."""
        self.wait_ticks = 0
        """Ticks on which the planner held or waited (a peer in the way, a stale peer...)."""
        self.fence_ticks = 0
        """Ticks on which the fence cut the velocity."""
        self.late_ticks = 0
        self.leftovers: set[int] = set()
        """Peers ignored as leftovers of another mission (docs/mqtt.md)."""
        self._fusion = config.fusion()
        self._fixes: list[GnssFix] = []
        """The GNSS fixes of the last moments (camera frame, stamps on the wall clock), to
        find the fix of a measurement's frame time."""
        self.measurements: MeasurementTable | None = None
        self.estimate: Estimate | None = None
        """How the last shared position was made (camera feedback only)."""
        self._gnss_position: Vec3 | None = None
        """This tick's GNSS position (camera frame), before the camera's correction."""
        self._injected = (
            None if config.injected_gnss_error is None
            else GnssErrorProcess(config.injected_gnss_error, 1, seed=config.drone_id)
        )  # fmt: skip
        self._injected_error: Vec3 = (0.0, 0.0, 0.0)
        self._injected_at: float | None = None
        self._camera_peers: set[int] = set()
        """Peers ever placed by the camera's measurements of them."""
        self.camera_placed: list[int] = []
        """Peers placed by the camera's measurements of them on the last look."""
        self.camera_ticks = 0
        """States shared corrected by the camera."""
        self.gnss_ticks = 0
        """States shared from GNSS alone while camera feedback was on."""

    @property
    def phase(self) -> Phase:
        return self._sup.phase

    @property
    def _phase(self) -> Phase:
        return self._sup.phase

    @_phase.setter
    def _phase(self, phase: Phase) -> None:
        self._sup = dataclasses.replace(self._sup, phase=phase)

    @property
    def frame(self) -> CameraFrame:
        if self._frame is None:
            raise MissionError(ExitCode.REFUSED, "no camera pose yet")
        return self._frame

    def _set_pose(self, pose: GeodeticPose) -> None:
        try:
            self.camera, pose = camera_with_pose(self.config.camera, pose)
        except ValueError as exc:
            raise MissionError(ExitCode.REFUSED, f"{exc}. Not arming.") from None
        self.pose = pose
        self._frame = CameraFrame(pose)

    # -- the mission -------------------------------------------------------------------------

    async def run(self, stop: asyncio.Event) -> Outcome:
        if self.config.log_path is not None:
            self._log = JsonLinesLog(self.config.log_path)
        outcome = Outcome(ExitCode.VEHICLE_ERROR, "the runner ended unexpectedly")
        try:
            if self.config.camera_feedback:
                self.measurements = self.bus.listen_measurements(every_drone=True)
            await self.bus.start()
            if self.config.led_port is not None:
                self.led = LedBeacon(
                    self.config.led_port, self.config.led_data, self.camera,
                    lambda: self._last_own, modulation=self.config.led_modulation,
                    identified=self._camera_sees_us if self.measurements is not None else None,
                )  # fmt: skip
                self._led_task = asyncio.create_task(self.led.run(), name="led")
            mission = asyncio.create_task(self._mission(), name="mission")
            stopper = asyncio.create_task(stop.wait(), name="stop")
            try:
                await asyncio.wait({mission, stopper}, return_when=asyncio.FIRST_COMPLETED)
            finally:
                stopper.cancel()
            if mission.done():
                outcome = mission.result()
            else:
                mission.cancel()
                await _settle_task(mission, 1.0)
                try:
                    async with asyncio.timeout(STOP_BOUND_S - 3.0):
                        outcome = await self._stop_requested()
                except TimeoutError:
                    outcome = Outcome(
                        ExitCode.INTERRUPTED,
                        f"drone {self.config.drone_id}: stopped, but the vehicle did not confirm "
                        f"leaving offboard within {STOP_BOUND_S - 3.0:g} s; no more setpoints are "
                        "sent, so its offboard-loss failsafe takes over: check it",
                    )
        finally:
            await self._shutdown(outcome)
        return outcome

    async def _mission(self) -> Outcome:  # noqa: C901 - the mission's phases in order, each mapping its errors to an exit code
        cfg = self.config
        v = self.vehicle
        try:
            try:
                await v.connect(cfg.connect_timeout_s)
            except VehicleNotFound as exc:
                raise MissionError(ExitCode.VEHICLE_NOT_FOUND, str(exc)) from None
            except VehicleError as exc:
                raise MissionError(ExitCode.VEHICLE_NOT_FOUND, str(exc)) from None
            self._say(f"drone {cfg.drone_id}: vehicle found, waiting for GNSS and home position")
            try:
                home = await v.wait_ready(cfg.ready_timeout_s)
            except VehicleError as exc:
                raise MissionError(ExitCode.VEHICLE_NOT_FOUND, str(exc)) from None
            try:
                await self.bus.wait_connected(cfg.broker_timeout_s)
            except BrokerUnavailable as exc:
                raise MissionError(ExitCode.BROKER_UNREACHABLE, str(exc)) from None
            if self._frame is None:
                await self._pose_from_bus()
            takeoff_alt = self._check_before_arming(home.lat_deg, home.lon_deg, home.alt_amsl_m)
            # Should this runner die, its vehicle holds where it is: the peers avoid it there.
            try:
                await v.hold_on_offboard_loss()
            except VehicleError as exc:
                raise MissionError(
                    ExitCode.VEHICLE_REFUSED,
                    f"{exc}; without a position hold on offboard loss a dead runner's vehicle "
                    "could wander among its peers. Not arming.",
                ) from None
            self._tick_task = asyncio.create_task(self._control_loop(), name="control-loop")
            self._tick_task.add_done_callback(self._loop_ended)
            self._start_thread_watchdog()
            v.on_failsafe(lambda ev: self._fail(ExitCode.FAILSAFE, ev.describe()))
            takeoff_alt = await self._wait_until_takeoff_is_clear(takeoff_alt)
            self._say(f"drone {cfg.drone_id}: arming, taking off to {takeoff_alt:.1f} m")
            await v.arm()
            self._phase = Phase.TAKEOFF
            await v.takeoff(takeoff_alt, cfg.takeoff_timeout_s)
            await v.start_offboard()
            self._last_decision_at = self._clock()
            self._phase = Phase.FLY
            self._say(f"drone {cfg.drone_id}: offboard, flying to {_fmt(cfg.destination)}")
            await self._until(self._arrived)
            self._say(f"drone {cfg.drone_id}: arrived at {_fmt(cfg.destination)}")
            if cfg.on_arrival == "land":
                await self._settle()
                await self._land(from_hold=True)
                return Outcome(ExitCode.OK, f"drone {cfg.drone_id} reached its destination and "
                               "landed: on the ground, disarmed", arrived=True)  # fmt: skip
            if cfg.hold_for_s is not None:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._until_fatal(), cfg.hold_for_s)
                # PX4's HOLD holds wherever the vehicle is when it takes over: hand over at
                # the destination, not while still swinging past it (seen on PX4: 0.5 m away
                # after a 1 s hold, then 1.1 m after PX4's own wander). At a moment the
                # drone is there and slow, not after a second of it: PX4's position hold
                # sways about 0.7 m and 0.3 m/s, and rarely stays within the tolerance a
                # whole second (seen: not settled in 8 s, then handed over moving 0.3 m/s).
                await self._settle(then="leaving it in HOLD where it is", for_s=0.0)
            else:
                await self._until_fatal()
            try:
                await self._leave_offboard_into_hold()
            except VehicleError as exc:
                raise MissionError(ExitCode.VEHICLE_ERROR, f"could not leave offboard into "
                                   f"HOLD after holding: {exc}") from None  # fmt: skip
            return Outcome(
                ExitCode.OK,
                f"drone {cfg.drone_id} reached its destination and held for {cfg.hold_for_s:g} s;"
                " vehicle left in HOLD",
                arrived=True,
            )
        except MissionError as exc:
            return await self._abort(exc)
        except VehicleError as exc:
            return await self._abort(MissionError(exit_code_of(exc), str(exc)))
        except Exception as exc:  # a bug must not leave the vehicle flying on
            _log.exception("mission failed")
            return await self._abort(
                MissionError(LOOP_FAILED, f"the runner failed: {type(exc).__name__}: {exc}")
            )

    async def _pose_from_bus(self) -> None:
        shared = await self.bus.wait_camera_pose(CAMERA_POSE_WAIT_S)
        if shared is None:
            raise MissionError(
                ExitCode.REFUSED,
                f"no camera pose: give --camera LAT,LON,ALT,HEADING[,PITCH], a --scenario with "
                f"a [camera.geodetic] table, or share it on the broker ({self.bus.camera_topic}, "
                "retained) with `flight camera-pose --camera LAT,LON,ALT,HEADING[,PITCH]`. "
                "Not arming.",
            )
        pose = _pose_of(shared)
        self._set_pose(pose)
        self._say(
            f"drone {self.config.drone_id}: camera pose from the broker: {pose.lat_deg:.6f}, "
            f"{pose.lon_deg:.6f}, {pose.alt_amsl_m:g} m, heading {pose.heading_deg:g} deg"
        )

    def _check_before_arming(self, lat: float, lon: float, alt: float) -> float:
        """Refuse a mission the camera frame cannot support, before anything is armed."""
        cfg = self.config
        home_cam = self.frame.from_geodetic(lat, lon, alt)
        dist = math.dist(home_cam, (0.0, 0.0, 0.0))
        if dist > cfg.max_home_distance_m:
            raise MissionError(
                ExitCode.REFUSED,
                f"the vehicle is {dist:.0f} m from the camera (at {lat:.6f}, {lon:.6f}), more than "
                f"{cfg.max_home_distance_m:g} m allowed: is --camera right? Not arming.",
            )
        verdict = self.camera.check(
            cfg.destination, self.params.drone_radius_m, self.params.silhouette, what="destination"
        )
        if not verdict:
            raise MissionError(ExitCode.REFUSED, "; ".join(verdict.reasons) + ". Not arming.")
        if cfg.takeoff_alt_m is not None:
            takeoff = cfg.takeoff_alt_m
        else:
            _, _, dest_alt = self.frame.to_geodetic(cfg.destination)
            above_home = dest_alt - alt
            if above_home > 120.0:
                raise MissionError(
                    ExitCode.REFUSED,
                    f"the destination is {above_home:.0f} m above the vehicle's home, more than "
                    "120 m allowed. Not arming.",
                )
            takeoff = max(1.0, above_home)
        top = self.frame.from_geodetic(lat, lon, alt + takeoff)
        self._takeoff_top = top
        self._home_geo = (lat, lon, alt)
        envelope, reasons = check_envelope(
            self.camera, self.params, home_cam, top, cfg.destination, area=cfg.area,
            area_margin_m=cfg.area_margin_m, fence_margin_m=cfg.fence_margin_m,
            ceiling_m=cfg.ceiling_m,
        )  # fmt: skip
        if envelope is None:
            raise MissionError(ExitCode.REFUSED, "; ".join(reasons) + ". Not arming.")
        self._envelope = envelope
        return takeoff

    async def _wait_until_takeoff_is_clear(self, takeoff_alt: float) -> float:
        """On the ground, not armed, while a peer is in the image where the take-off ends
        (:func:`flight.supervisor.takeoff_blockers`); a stop meanwhile leaves it unarmed.
        Returns the take-off height above home to fly.

        Bounded by ``TAKEOFF_WAIT_MAX_S`` of waiting while the swarm's picture is fresh (the
        broker connected, no talking peer's state stale): a peer that stays there (one holding
        its destination, or one that ended holding) must not keep this drone on the ground for
        good. It then takes off to the nearest height of its column whose top is clear
        (:meth:`_clear_takeoff_height`), never into the peer: a drone that took off into a
        holding peer's image and then hovered there (with late states the supervisor hovers)
        was pinned by PX4's position hold beside it, and the two swayed into each other's
        image for minutes (the 32-drone benchmark). With no clear height it waits on."""
        if self._takeoff_top is None:
            return takeoff_alt
        said: list[int] = []
        fresh_waited = 0.0
        last = self._clock()
        while True:
            now = self._clock()
            peers = self._peers(now)
            blockers = self._takeoff_blockers(self._takeoff_top, peers)
            if not blockers:
                if said:
                    self._say(f"drone {self.config.drone_id}: the take-off is clear")
                return takeoff_alt
            sel = select_peers(
                peers, self.safety, ground_z=-self.camera.pose.height_m,
                own_id=self.config.drone_id,
            )  # fmt: skip
            fresh = self.bus.connected and not sel.stale
            if fresh:
                fresh_waited += now - last
            last = now
            if fresh_waited >= TAKEOFF_WAIT_MAX_S:
                height = self._clear_takeoff_height(takeoff_alt, peers)
                if height is not None:
                    self._say(
                        f"drone {self.config.drone_id}: still not clear after "
                        f"{TAKEOFF_WAIT_MAX_S:g} s; taking off to {height:.2f} m instead of "
                        f"{takeoff_alt:.2f} m, where the top is clear"
                    )
                    return height
                ended = set(sel.static) | set(sel.columns)
                if fresh and ended.issuperset(blockers):
                    # Only peers that ended are in the way, at every height: nobody will move
                    # them, so waiting cannot help; with fresh states the planner can move
                    # apart once up (a live peer in the way is waited for instead). The climb
                    # is PX4's own and both vehicles sway in their holds, so it goes where its
                    # image keeps the most room from them, not to its nominal height (on PX4
                    # that climbed into an ended drone's image: 11 samples of overlap).
                    height, room = self._roomiest_takeoff_height(takeoff_alt, peers)
                    fx = self.camera.intrinsics.fx_px
                    self._say(
                        f"drone {self.config.drone_id}: no clear take-off height; taking off to "
                        f"{height:.2f} m, where its image keeps the most room from drone "
                        + ", ".join(str(i) for i in blockers)
                        + f" (ended there; {-room * fx:.0f} px short of the margins and sways):"
                        " the planner moves apart once up"
                    )
                    return height
            if blockers != said:
                ids = ", ".join(str(i) for i in blockers)
                self._say(
                    f"drone {self.config.drone_id}: waiting on the ground: drone {ids} is in the "
                    "image where the take-off ends, at ("
                    + ", ".join(f"{c:.2f}" for c in self._takeoff_top) + ")"
                )
                said = blockers
            await asyncio.sleep(TAKEOFF_CLEAR_POLL_S)

    def _takeoff_blockers(self, top: Vec3, peers: Sequence[Peer]) -> list[int]:
        return takeoff_blockers(
            top, peers, self.safety, self.camera, self.params,
            ground_z=-self.camera.pose.height_m, own_id=self.config.drone_id,
        )  # fmt: skip

    def _clear_takeoff_height(self, takeoff_alt: float, peers: Sequence[Peer]) -> float | None:
        """The take-off height nearest ``takeoff_alt`` (:meth:`_takeoff_heights`) whose top is
        clear of every peer; None if there is none."""
        for height, top in self._takeoff_heights(takeoff_alt):
            if not self._takeoff_blockers(top, peers):
                return height
        return None

    def _roomiest_takeoff_height(
        self, takeoff_alt: float, peers: Sequence[Peer]
    ) -> tuple[float, float]:
        """The take-off height (:meth:`_takeoff_heights`, ``takeoff_alt`` first) whose top
        keeps the largest image clearance from every peer, and that clearance (normalised)."""
        best = (takeoff_alt, -math.inf)
        nominal = self._top_at(takeoff_alt)  # checked before arming: inside the envelope
        heights = [(takeoff_alt, nominal)] if nominal is not None else []
        for height, top in heights + self._takeoff_heights(takeoff_alt):
            gaps = takeoff_clearances(
                top, peers, self.safety, self.camera, self.params,
                ground_z=-self.camera.pose.height_m, own_id=self.config.drone_id,
            )  # fmt: skip
            room = min(gaps.values(), default=math.inf)
            if room > best[1]:
                best = (height, room)
        return best

    def _top_at(self, height: float) -> Vec3 | None:
        if self._home_geo is None:
            return None
        lat, lon, alt = self._home_geo
        return self.frame.from_geodetic(lat, lon, alt + height)

    def _takeoff_heights(self, takeoff_alt: float) -> list[tuple[float, Vec3]]:
        """The other take-off heights (and their tops), nearest ``takeoff_alt`` first: steps of
        TAKEOFF_HEIGHT_STEP_M, at least 1 m above home, with the top inside the envelope (the
        fence, below the ceiling, in the image)."""
        if self._home_geo is None or self._envelope is None:
            return []
        fence, ceiling_z = self._envelope.fence, self._envelope.ceiling_z
        steps = int(fence.hi[2] - fence.lo[2]) * 4 + 8
        out: list[tuple[float, Vec3]] = []
        for k in range(1, steps):
            dh = (k + 1) // 2 * TAKEOFF_HEIGHT_STEP_M * (1 if k % 2 else -1)
            height = takeoff_alt + dh
            top = self._top_at(height)
            if height < 1.0 or top is None:
                continue
            if top[2] > ceiling_z or not fence.contains(top):
                continue
            if self.camera.check(top, self.params.drone_radius_m, self.params.silhouette):
                out.append((height, top))
        return out

    async def _until(self, event: asyncio.Event) -> None:
        """Wait for ``event``; raise the loop's fatal error if one comes first."""
        waiter = asyncio.create_task(event.wait())
        fatal = asyncio.create_task(self._fatal_event.wait())
        try:
            await asyncio.wait({waiter, fatal}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiter.cancel()
            fatal.cancel()
        if self._fatal is not None:
            raise self._fatal

    async def _until_fatal(self) -> None:
        await self._fatal_event.wait()
        assert self._fatal is not None
        raise self._fatal

    def _fail(self, code: ExitCode, message: str) -> None:
        if self._fatal is None:
            self._fatal = MissionError(code, message)
            self._fatal_event.set()

    def _loop_ended(self, task: asyncio.Task[None]) -> None:
        """The control loop's done-callback: a loop that ends while flying is a failure."""
        if task.cancelled():
            reason = "it was cancelled"
        elif (exc := task.exception()) is not None:
            reason = f"{type(exc).__name__}: {exc}"
        else:
            reason = "it returned"
        if self._phase in (Phase.TAKEOFF, Phase.FLY, Phase.HOLD) and self._fatal is None:
            self.vehicle.zero_velocity_now()
            self._fail(LOOP_FAILED, f"the control loop ended while flying ({reason})")

    def _start_thread_watchdog(self) -> None:
        """The watchdog: a thread, so that it also catches an event loop that is blocked (not
        merely awaiting). No decision for ``watchdog_periods`` control periods while flying:
        it replaces the setpoint MAVSDK keeps resending with zero velocity at once (the drone
        hovers until the loop decides again); no decision for ``watchdog_fail_s``: it ends the
        mission (exit 8, then HOLD or LAND) as soon as the event loop runs. A loaded machine
        delays a tick by a few periods now and then (seen: 0.2 s with 32 runners on 2 cores);
        that is a hover, not the end of a mission."""
        period = 1.0 / self.config.rate_hz
        zero_after = self.safety.watchdog_periods * period
        fail_after = max(self.safety.watchdog_fail_s, zero_after)
        stop = self._thread_watchdog_stop
        loop = asyncio.get_running_loop()

        def stalled(for_s: float) -> None:
            if self._fatal is None and self._sup.phase in (Phase.FLY, Phase.HOLD):
                self.vehicle.zero_velocity_now()
                self._fail(
                    LOOP_FAILED,
                    f"the control loop stalled: no decision for {for_s:.2f} s (more than "
                    f"{fail_after:g} s; control period {period * 1000:.0f} ms)",
                )

        def watch() -> None:
            zeroed_for: float | None = None
            while not stop.wait(period):
                last = self._last_decision_at
                if self._sup.phase not in (Phase.FLY, Phase.HOLD) or last is None:
                    continue
                for_s = self._clock() - last
                if for_s > zero_after and zeroed_for != last:
                    self.vehicle.zero_velocity_now()
                    self.stall_zeroes += 1
                    zeroed_for = last
                if for_s > fail_after and self._fatal is None:
                    with contextlib.suppress(RuntimeError):  # the loop is closing
                        loop.call_soon_threadsafe(stalled, for_s)
                    return

        threading.Thread(target=watch, name="runner-watchdog", daemon=True).start()

    async def _abort(self, exc: MissionError) -> Outcome:
        """Make the vehicle safe after a failure, then report it."""
        if exc.code == ExitCode.LINK_LOST and self._link_action is not None:
            where = await self._link_loss_action(self._link_action)
            return Outcome(exc.code, f"drone {self.config.drone_id}: {exc}; {where}")
        if exc.code != ExitCode.FAILSAFE and self._phase in (
            Phase.TAKEOFF,
            Phase.FLY,
            Phase.HOLD,
        ):
            if exc.code == LOOP_FAILED:
                self.vehicle.zero_velocity_now()
            where = await self._make_safe()
            return Outcome(exc.code, f"drone {self.config.drone_id}: {exc}; {where}")
        return Outcome(exc.code, f"drone {self.config.drone_id}: {exc}")

    async def _link_loss_action(self, action: Action) -> str:
        try:
            if action == Action.LAND:
                await self._land()
                return "the vehicle landed"
            self._phase = Phase.DONE
            await self.vehicle.return_to_launch()
            return "the vehicle is returning to launch (RTL)"
        except (VehicleError, MissionError) as exc:
            return f"could not make the vehicle safe ({exc}): take over manually"

    async def _stop_requested(self) -> Outcome:
        cfg = self.config
        if self._fatal is not None:
            # A failure came first (or with the stop): its outcome, not "stopped".
            return await self._abort(self._fatal)
        if self._phase == Phase.HOLD and cfg.on_arrival == "hold":
            # As after --hold-for: PX4's HOLD holds wherever it takes over (seen on PX4: stopped
            # 0.56 m off its destination mid-sway, the vehicle ended 1.1 m away).
            await self._settle(
                then="leaving it in HOLD where it is", for_s=0.0, limit_s=STOP_SETTLE_LIMIT_S,
                raise_fatal=False,
            )  # fmt: skip
            if self._fatal is not None:
                return await self._abort(self._fatal)
            try:
                await self._leave_offboard_into_hold()
            except VehicleError as exc:
                return Outcome(ExitCode.VEHICLE_ERROR, f"drone {cfg.drone_id} reached its "
                               f"destination, but could not leave offboard into HOLD ({exc}): "
                               "take over manually", arrived=True)  # fmt: skip
            return Outcome(ExitCode.OK, f"drone {cfg.drone_id} reached its destination and held "
                           "until stopped; vehicle left in HOLD", arrived=True)  # fmt: skip
        if self._phase == Phase.LANDING and self._arrived.is_set():
            try:
                await self._finish_landing()
            except LandingTimeout as exc:
                return Outcome(ExitCode.LAND_TIMEOUT, f"drone {cfg.drone_id}: {exc}")
            return Outcome(ExitCode.OK, f"drone {cfg.drone_id} reached its destination and "
                           "landed: on the ground, disarmed", arrived=True)  # fmt: skip
        if self._phase == Phase.GROUND:
            return Outcome(ExitCode.INTERRUPTED, f"drone {cfg.drone_id}: stopped before take-off;"
                           " the vehicle was not armed")  # fmt: skip
        where = await self._make_safe()
        return Outcome(ExitCode.INTERRUPTED, f"drone {cfg.drone_id}: stopped before reaching its "
                       f"destination; {where}")  # fmt: skip

    async def _make_safe(self) -> str:
        """Leave offboard into HOLD, or land (``on_arrival="land"``). Returns what was done."""
        try:
            if self.config.on_arrival == "land":
                await self._land()
                return "the vehicle landed"
            await self._leave_offboard_into_hold()
            return "the vehicle is holding where it stopped"
        except (VehicleError, MissionError) as exc:
            return f"could not make the vehicle safe ({exc}): take over manually"

    async def _leave_offboard_into_hold(self) -> None:
        phase, self._phase = self._phase, Phase.DONE  # no more setpoints after this
        if phase == Phase.GROUND:
            return
        try:
            await self.vehicle.hold()
        except VehicleError:
            self._phase = phase
            raise

    async def _settle(
        self, then: str = "landing anyway", for_s: float = SETTLE_FOR_S,
        limit_s: float = SETTLE_LIMIT_S, *, raise_fatal: bool = True,
    ) -> None:  # fmt: skip
        """Hold the destination until the drone hovers there (within the arrival tolerance,
        below :data:`SETTLE_SPEED_MPS`, for ``for_s``), for at most ``limit_s`` (then it says
        so and goes on: ``then``); the control loop flies the hold meanwhile. With
        ``raise_fatal`` a failure meanwhile is raised."""
        if not await self._until_still(self._settled, for_s, limit_s, raise_fatal=raise_fatal):
            self._say(
                f"drone {self.config.drone_id}: not settled above the destination within "
                f"{limit_s:g} s; {then}"
            )

    def _settled(self, own: DroneState) -> bool:
        """Over the destination: within the arrival tolerance, below SETTLE_SPEED_MPS."""
        return (
            math.dist(own.position, self.config.destination) <= self.params.arrival_tolerance_m
            and math.hypot(*own.velocity) <= SETTLE_SPEED_MPS
        )

    async def _until_still(
        self, still: Callable[[DroneState], bool], for_s: float, limit_s: float, *,
        raise_fatal: bool,
    ) -> bool:  # fmt: skip
        """True once ``still`` has held of the drone's own state for ``for_s`` (polled every
        control period), False after ``limit_s``; with ``raise_fatal``, a failure meanwhile
        is raised."""
        period = 1.0 / self.config.rate_hz
        start = self._clock()
        still_since: float | None = None
        while (now := self._clock()) - start < limit_s:
            if raise_fatal and self._fatal is not None:
                raise self._fatal
            own = self._last_own
            if own is None or not still(own):
                still_since = None
            elif still_since is None:
                still_since = now
            elif now - still_since >= for_s:
                return True
            await asyncio.sleep(period)
        return False

    async def _land(self, *, from_hold: bool = False) -> None:
        self._phase = Phase.LANDING
        if from_hold:
            await self._hold_before_landing()
        await self.vehicle.land()
        self._say(f"drone {self.config.drone_id}: landing")
        await self._finish_landing()

    async def _hold_before_landing(self) -> None:
        """Hand the hover over the destination to PX4's own HOLD before its LAND, as PX4's own
        landing after a reposition does, until the drone is still there again (at most
        :data:`HOLD_BEFORE_LAND_LIMIT_S`). PX4 plans its LAND's descent from the hold's own
        state; from OFFBOARD the LAND took over the offboard hold's state instead, and on PX4
        SIH touched down farther off (BENCHMARKS.md, "Arrival, hold and landing")."""
        try:
            await self.vehicle.hold()
        except VehicleError as exc:
            self._say(f"drone {self.config.drone_id}: HOLD before landing refused ({exc}); "
                      "landing from offboard")  # fmt: skip
            return
        await self._until_still(
            lambda own: math.hypot(*own.velocity) <= SETTLE_SPEED_MPS,
            HOLD_BEFORE_LAND_S, HOLD_BEFORE_LAND_LIMIT_S, raise_fatal=False,
        )  # fmt: skip

    async def _finish_landing(self) -> None:
        await self.vehicle.wait_landed(self.config.land_timeout_s)
        self._phase = Phase.DONE
        self._mode = Mode.LANDED

    async def _shutdown(self, outcome: Outcome) -> None:
        """Release everything, each step bounded: nothing here may hang the exit."""
        self._thread_watchdog_stop.set()
        await _settle_task(self._tick_task, 1.0)
        await _settle_task(self._led_task, 1.0)
        landed = self._mode == Mode.LANDED and not self.vehicle.in_air
        if not landed and self._phase != Phase.GROUND and self.vehicle.in_air:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._publish_last_state(), LAST_STATE_WAIT_S + 0.5)
        with contextlib.suppress(Exception):
            # A landed drone leaves the shared picture; one still in the air stays an obstacle.
            await asyncio.wait_for(asyncio.shield(self.bus.close(leave=landed)), 3.0)
        with contextlib.suppress(Exception):
            await asyncio.wait_for(asyncio.shield(self.vehicle.close()), 4.0)
        if self._log is not None:
            self._log.write(
                {
                    "kind": "summary",
                    "t": round(self._wall(), 4),
                    "drone": self.config.drone_id,
                    "exit_code": int(outcome.code),
                    "message": outcome.message,
                    "arrived": outcome.arrived,
                    "ticks": self.ticks,
                    "setpoints_sent": self.setpoints_sent,
                    "hover_ticks": self.hover_ticks,
                    "hover_s": round(self.hover_ticks / self.config.rate_hz, 3),
                    "wait_ticks": self.wait_ticks,
                    "fence_ticks": self.fence_ticks,
                    "late_ticks": self.late_ticks,
                    "stall_zeroes": self.stall_zeroes,
                    "leftovers_ignored": sorted(self.leftovers),
                    "bus": self.bus.stats.as_dict(),
                    "camera": None if self.measurements is None else {
                        "corrected_ticks": self.camera_ticks,
                        "gnss_ticks": self.gnss_ticks,
                        "measurements": self.measurements.stats.as_dict(),
                    },
                    "led": None if self.led is None else self.led.stats.as_dict(),
                }
            )
            await self._log.close()

    async def _publish_last_state(self) -> None:
        """Where the vehicle stays, once it has come to rest (at most LAST_STATE_WAIT_S), as
        the drone's last state: peers keep clear of an offline drone's last position. After a
        stalled loop or with setpoints arriving late, the vehicle went on for seconds after
        the last state the loop published (seen: 1.4 m, in the 32-drone benchmark), and a
        peer then flew into the image of a drone that was not where it had said."""
        period = 1.0 / self.config.rate_hz
        deadline = self._clock() + LAST_STATE_WAIT_S
        while self._clock() < deadline:
            v = self.vehicle.velocity_ned
            if v is not None and math.hypot(v.north, v.east, v.down) < LAST_STATE_SPEED_MPS:
                break
            await asyncio.sleep(period)
        # With camera feedback the last state is GNSS's alone: from here on the vehicle holds
        # where its GNSS says and nothing corrects that, so its truth wanders with the bias.
        # GNSS's position and sigma bound it for ever; the camera-corrected one did only for
        # the moment (seen: 0.4 m off the truth 30 s after the runner ended, its sigma 8 mm).
        own = self._own_state(self._clock(), camera=False)
        if own is None:
            return
        self._last_own = own
        if self.config.camera_feedback:
            self.gnss_ticks += 1
            self.estimate = Estimate(
                own.position, own.sigma_h_m, own.sigma_v_m, "gnss",
                "the runner ends: its vehicle holds on GNSS alone",
            )  # fmt: skip
        await self.bus.publish(dataclasses.replace(own, mode=self._mode))

    # -- the control loop --------------------------------------------------------------------

    async def _control_loop(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.config.rate_hz
        next_at = loop.time()
        while self._phase != Phase.DONE:
            try:
                await self._tick()
            except VehicleError as exc:
                if not isinstance(exc, FailsafeTakeover):  # the failsafe flies the vehicle now
                    self.vehicle.zero_velocity_now()
                self._fail(exit_code_of(exc), str(exc))
                return
            except Exception as exc:
                # Whatever it is, the vehicle must not fly on on the last setpoint: zero at
                # once (within this period), then HOLD or LAND in _abort.
                self.vehicle.zero_velocity_now()
                _log.exception("control loop failed")
                self._fail(
                    LOOP_FAILED, f"the control loop failed: {type(exc).__name__}: {exc}"
                )
                return
            next_at += period
            delay = next_at - loop.time()
            if delay < -period:
                self.late_ticks += 1
                next_at = loop.time()  # a stall: do not burst to catch up
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))

    def _own_state(self, now: float, *, camera: bool = True) -> DroneState | None:
        """The state to share now (None without a fresh position and velocity): with camera
        feedback and ``camera``, corrected by the camera; otherwise GNSS's and its sigma."""
        fix = self.vehicle.position
        stale = self.params.stale_after_s
        if fix is None or now - fix.stamp > stale:
            return None
        pos = self.frame.from_geodetic(fix.lat_deg, fix.lon_deg, fix.alt_amsl_m)
        if self._injected is not None:
            pos = self._with_injected_error(pos, fix.stamp)
        vel_ned = self.vehicle.velocity_ned
        if vel_ned is None or now - vel_ned.stamp > stale:
            # PX4 stops LOCAL_POSITION_NED when its estimate is invalid: no velocity, no flying.
            return None
        vel = self.frame.vector_from_ned(vel_ned.north, vel_ned.east, vel_ned.down)
        wall = self._wall()
        stamp = wall - (now - fix.stamp)
        rx = self.config.receiver
        sigma_h, sigma_v = (0.0, 0.0) if rx is None else (rx.sigma_h_m, rx.sigma_v_m)
        self._gnss_position = pos
        if self.config.camera_feedback and camera:
            est = self._fused(GnssFix(pos, sigma_h, sigma_v, stamp), wall)
            pos, sigma_h, sigma_v = est.position, est.sigma_h_m, est.sigma_v_m
        self._seq += 1
        return DroneState(
            self.config.drone_id,
            self._seq,
            stamp,
            pos,
            vel,
            self.config.destination,
            self._mode,
            sigma_h_m=sigma_h,
            sigma_v_m=sigma_v,
        )

    def _with_injected_error(self, pos: Vec3, stamp: float) -> Vec3:
        """``pos`` plus the injected receiver error (:attr:`RunnerConfig.injected_gnss_error`),
        stepped once per new fix."""
        assert self._injected is not None
        if self._injected_at is None or stamp > self._injected_at:
            dt = 0.0 if self._injected_at is None else stamp - self._injected_at
            self._injected_at = stamp
            east, north, up = (float(v) for v in self._injected.advance(dt)[0])
            self._injected_error = self.frame.vector_from_ned(north, east, -up)
        e = self._injected_error
        return (pos[0] + e[0], pos[1] + e[1], pos[2] + e[2])

    @staticmethod
    def _fix_at_frame(fixes: list[GnssFix], stamp: float, wall: float) -> GnssFix | None:
        then = fix_at(fixes, stamp)
        if then is None and fixes and fixes[-1].stamp < stamp <= wall:
            # A frame newer than the newest fix (the fix is as old as the telemetry's delay):
            # the drone has moved at most one fix interval since, as good as none.
            then = fixes[-1]
        return then

    def _camera_sees_us(self) -> bool:
        """The camera has measured this drone in the last :data:`IDENTIFIED_FOR_S`: the edge
        server knows its id (it publishes a measurement only for a confirmed id)."""
        m = None if self.measurements is None else self.measurements.latest(self.config.drone_id)
        return m is not None and self._wall() - m.stamp <= IDENTIFIED_FOR_S

    def _fused(self, fix: GnssFix, wall: float) -> Estimate:
        """The GNSS fix corrected by the camera's latest measurement of this drone (GNSS
        alone without a usable one); says so when the source changes."""
        fixes = self._fixes
        if not fixes or fix.stamp > fixes[-1].stamp:
            fixes.append(fix)
        keep_from = wall - self._fusion.max_age_s - 1.0
        while len(fixes) > 2 and fixes[1].stamp < keep_from:
            fixes.pop(0)
        own_id = self.config.drone_id
        frames = self.config.camera_frames
        if frames > 1:
            recent = [] if self.measurements is None else self.measurements.recent(own_id, frames)
            sightings = [(r, self._fix_at_frame(fixes, r.stamp, wall)) for r in recent]
            est = fuse_recent(fix, sightings, self.camera, wall, self._fusion, own_id)
        else:
            m = None if self.measurements is None else self.measurements.latest(own_id)
            then = None if m is None else self._fix_at_frame(fixes, m.stamp, wall)
            est = fuse(fix, then, m, self.camera, wall, self._fusion, own_id)
        previous = self.estimate
        self.estimate = est
        if est.source == "camera":
            self.camera_ticks += 1
        else:
            self.gnss_ticks += 1
        if previous is None or previous.source != est.source:
            if est.source == "camera":
                self._say(f"drone {self.config.drone_id}: position corrected by the camera "
                          f"(sigma {est.sigma_h_m:.3f} m across the line of sight)")  # fmt: skip
            elif previous is not None:
                self._say(f"drone {self.config.drone_id}: GNSS alone ({est.reason}); sigma "
                          f"{est.sigma_h_m:.2f} m, so a wider margin")  # fmt: skip
        return est

    def _peers(self, now: float) -> list[Peer]:
        """The bus's peers, with camera feedback every holding one whose state is older than
        the camera's latest measurement of it moved to where the camera saw it
        (``flight.estimate.corrected_peer``): above all one whose runner ended, its vehicle
        holding on its own GNSS, which wanders, while its last state stands still."""
        peers = self.bus.peers(now)
        if self.measurements is None:
            return peers
        peers, corrected = camera_corrected_peers(
            peers, self.measurements.latest, self.camera, self._wall(), self._fusion
        )
        for i in corrected:
            if i not in self._camera_peers:
                self._say(
                    f"drone {self.config.drone_id}: drone {i} (holding) placed by the camera's "
                    "measurements of it when they are newer than its state"
                )
        self._camera_peers.update(corrected)
        self.camera_placed = corrected
        return peers

    async def _tick(self) -> None:
        now = self._clock()
        self.ticks += 1
        phase = self._phase
        own = self._own_state(now)
        if own is not None:
            self._last_own = own
            self._fresh_at = now
        published_at: float | None = None
        if own is not None and phase != Phase.GROUND:
            published_at = self._wall()
            await self.bus.publish(own)
            # Let the bus's sender write it now, before this tick plans: peers get it sooner.
            await asyncio.sleep(0)
        inputs = Inputs(
            now=now,
            own=own,
            position_silent_s=math.inf if self._fresh_at is None else now - self._fresh_at,
            bus_connected=self.bus.connected,
            peers=self._peers(now),
            bus_silent_s=self.bus.silent_s(now),
            ground_z=-self.camera.pose.height_m,
        )
        if self._fatal is not None:
            # Failing: the vehicle keeps the zero velocity set with the failure until the
            # mission makes it safe (HOLD or LAND); nothing new is decided meanwhile.
            self._last_decision_at = now
            return
        decision = decide(
            self._sup, inputs, self.safety, drone_id=self.config.drone_id, camera=self.camera,
            params=self.params,
        )  # fmt: skip
        self._last_decision_at = now
        sent = await self._execute(decision, own, now)
        if phase == Phase.TAKEOFF:
            self._mode = Mode.TAKEOFF
        elif phase == Phase.LANDING:
            self._mode = Mode.LANDING
        if self._log is not None:
            self._write_log(now, phase, own, decision, sent, published_at, inputs.peers)
            if phase != self._logged_phase:
                self._log.flush()  # a reader following the log sees a new phase at once
                self._logged_phase = phase

    async def _execute(  # noqa: C901 - one branch per action the supervisor can decide
        self, d: Decision, own: DroneState | None, now: float
    ) -> Vec3 | None:
        """Do what the supervisor decided; returns the NED velocity sent, if any."""
        for note in d.notes:
            self._say(note)
        if d.selection is not None:
            self.leftovers.update(d.selection.leftovers)
        if d.action == Action.NONE:
            return None
        if d.action == Action.FAIL:
            assert d.exit_code is not None
            self.vehicle.zero_velocity_now()
            self._fail(d.exit_code, d.message)
            return None
        if d.action in (Action.LAND, Action.RTL):
            assert d.exit_code is not None
            self._sup = d.state
            self._link_action = d.action
            self._mode = Mode.LANDING if d.action == Action.LAND else Mode.HOLD
            self._fail(d.exit_code, d.message)
            return None
        entering_hold = d.state.phase == Phase.HOLD and self._phase == Phase.FLY
        self._sup = d.state
        if entering_hold and own is not None:
            self._start_holding(own)
        assert d.command is not None
        if d.action == Action.HOVER:
            self.hover_ticks += 1
        elif d.action == Action.FLY and d.command.mode in (Mode.HOLD, Mode.WAIT):
            self.wait_ticks += 1
        self._mode = Mode.ARRIVED if d.action == Action.HOLD_DESTINATION else d.command.mode
        if d.action == Action.HOLD_DESTINATION and self._hold_target_ned is not None:
            # PX4's own position hold, on its own estimate: in a minute-long hold on PX4 SIH
            # the tracker's bounded correction saturated and the drone drifted 2 to 3 m.
            self._hover_pin_ned = None
            await self.vehicle.set_position_ned(*self._hold_target_ned)
            self.setpoints_sent += 1
            return None
        if d.action == Action.HOVER or _planner_stop(d):
            pin = self._hover_pin()
            if pin is not None:
                # PX4's own position hold at the point where the hover began, not the tracker:
                # the tracker closes its loop through the runner, and on an overloaded machine
                # (setpoints reaching the vehicle seconds late) that loop wandered by metres
                # into the peers. A late setpoint of a fixed point still holds that point.
                # The planner's own stops (a wait, "position too uncertain") likewise: on PX4
                # SIH a drone the planner held for 200 s on the tracker wandered 2 to 3 m (the
                # bias of PX4's velocity estimate outran the tracker's bounded lead).
                await self.vehicle.set_position_ned(*pin)
                self.setpoints_sent += 1
                return None
        elif self._hover_pin_ned is not None:
            # Flying again: the tracker starts from where the drone is, not from a reference
            # it left behind when the hover began.
            self._hover_pin_ned = None
            self._tracker.reset()
            self._reference.reset()
        velocity = d.velocity
        if own is not None and self._envelope is not None:
            velocity, cut = self._envelope.fence.clip(own.position, velocity)
            if cut:
                self.fence_ticks += 1
        here = self.vehicle.position_ned
        dt = 0.0 if self._tracked_at is None else now - self._tracked_at
        self._tracked_at = now
        if own is not None and here is not None:
            # PX4's own position loop on a point that moves as the planner commands, with
            # that velocity as its feed-forward (flight.tracking.ReferencePoint).
            point, sent = self._reference.step(
                self.frame.vector_to_ned(velocity), (here.north, here.east, here.down), dt
            )
            await self.vehicle.set_position_velocity_ned(point, sent)
            self.setpoints_sent += 1
            return sent
        self._reference.reset()
        if own is not None:
            velocity = self._tracker.step(velocity, self._tracker_position(own), dt)
        sent = self.frame.vector_to_ned(velocity)
        await self.vehicle.set_velocity_ned(*sent)
        self.setpoints_sent += 1
        return sent

    def _tracker_position(self, own: DroneState) -> Vec3:
        return own.position if self._gnss_position is None else self._gnss_position

    def _hover_pin(self) -> Vec3 | None:
        """Where this hover holds, in the vehicle's NED frame: the destination once arrived,
        else where the vehicle was when the hover began; None without a local position."""
        if self._phase == Phase.HOLD and self._hold_target_ned is not None:
            return self._hold_target_ned
        if self._hover_pin_ned is None:
            here = self.vehicle.position_ned
            if here is None:
                return None
            self._hover_pin_ned = (here.north, here.east, here.down)
        return self._hover_pin_ned

    def _start_holding(self, own: DroneState) -> None:
        # The destination in the vehicle's own NED frame: its NED origin is wherever it booted,
        # so go through the displacement from where it is now.
        here = self.vehicle.position_ned
        if here is not None:
            d = self.frame.vector_to_ned(
                tuple(
                    a - b
                    for a, b in zip(  # type: ignore[arg-type]
                        self.config.destination, own.position, strict=True
                    )
                )
            )
            self._hold_target_ned = (here.north + d[0], here.east + d[1], here.down + d[2])
        # Without a local position the hold falls back to the tracker pinned to the destination
        # (in the tracker's GNSS terms: moved by what the camera's correction moved).
        g = self._tracker_position(own)
        self._tracker.reset(tuple(  # type: ignore[arg-type]
            d - (o - a) for d, o, a in zip(self.config.destination, own.position, g, strict=True)
        ))
        self._arrived.set()

    def _write_log(
        self, now: float, phase: Phase, own: DroneState | None, d: Decision,
        sent: Vec3 | None, published_at: float | None, peers: Sequence[Peer],
    ) -> None:  # fmt: skip
        assert self._log is not None
        cmd: Command | None = d.command
        self._log.write({
            "t": round(self._wall(), 4),
            "mono": round(now, 4),
            "pub_t": None if published_at is None else round(published_at, 6),
            "drone": self.config.drone_id,
            "phase": phase.value,
            "mode": self._mode.value,
            "action": d.action.value,
            "own": None if own is None else {
                "seq": own.seq, "pos": _r(own.position), "vel": _r(own.velocity),
                "sigma": [round(own.sigma_h_m, 4), round(own.sigma_v_m, 4)]},
            "source": None if self.estimate is None or own is None else self.estimate.source,
            "peers": [
                {"id": p.state.drone_id, "pos": _r(p.state.position), "mode": p.state.mode.value,
                 "online": p.state.online,
                 "age": round(p.age_s, 4) if math.isfinite(p.age_s) else None}
                for p in peers
            ],
            "ignored": [] if d.selection is None else d.selection.leftovers,
            "camera_placed": self.camera_placed,
            "bus_connected": self.bus.connected,
            "reason": None if cmd is None else str(cmd.reason),
            "cmd_camera": None if cmd is None else _r(cmd.velocity),
            "cmd_ned": None if sent is None else _r(sent),
            "hold_ned": None if self._hold_target_ned is None else _r(self._hold_target_ned),
        })  # fmt: skip


async def _settle_task(task: asyncio.Task[Any] | None, timeout_s: float) -> None:
    """Cancel ``task`` and give it ``timeout_s`` to end; never waits longer, never raises."""
    if task is None:
        return
    task.cancel()
    with contextlib.suppress(BaseException):
        await asyncio.wait({task}, timeout=timeout_s)


def _pose_of(shared: CameraPoseMessage) -> GeodeticPose:
    return GeodeticPose(
        shared.lat_deg, shared.lon_deg, shared.alt_amsl_m, shared.heading_deg, shared.pitch_deg
    )


def _fmt(p: Vec3) -> str:
    return "(" + ", ".join(f"{c:g}" for c in p) + ")"
