"""The vehicle model behind the built-in simulator: PX4's mode logic and a first-order multicopter.

Pure: numbers in, numbers out. The caller owns the clock (``step(dt)`` advances simulated time)
and the wire (``sitl/_endpoint.py`` turns MAVLink into calls here and the state into telemetry).

What it reproduces of PX4 v1.16, because the mission runner relies on it:

- not ready to arm for ``ready_delay_s`` after boot (no GNSS fix, no home): arming is refused;
- arm / disarm, auto-disarm ``COM_DISARM_PRFLT`` s after arming without a takeoff, and
  ``COM_DISARM_LAND`` s after touching down;
- Takeoff climbs to ``MIS_TAKEOFF_ALT`` above home at ``MPC_TKO_SPEED`` and then holds (Hold is
  PX4's AUTO.LOITER); Land descends at ``MPC_LAND_SPEED`` and disarms on the ground;
- Offboard is refused unless a setpoint stream faster than 2 Hz is arriving; in Offboard,
  no setpoint for ``COM_OF_LOSS_T`` s is a failsafe: the vehicle leaves Offboard into Hold;
- velocity and position setpoints are flown with PX4's speed and acceleration limits through a
  two-part response (a fast one, and a slow tail that makes the vehicle creep on after a stop);
- takeoff, land detection, Hold at speed, the hover sway and the estimate's errors are
  calibrated against PX4 v1.16 SIH's recorded responses (``tests/data/px4``, held to them by
  ``tests/sitl/test_calibration.py``; seeded; ``NoiseSpec.off()`` for exact tests).
"""

from __future__ import annotations

import enum
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field

from sitl._modes import FlightMode
from sitl._params import Params
from sitl.conventions import DRONE_IDS
from sitl.gnss import GnssErrorModel, GnssErrorProcess

GRAVITY = 9.80665

# Calibrated against PX4 v1.16 SIH (tests/data/px4, recorded by flight/record_px4.py; the
# figures are compared by tests/sitl/test_calibration.py):
_WANDER_HZ = ((0.02, 0.05), (0.05, 0.1), (0.15, 0.3))
"""Frequency bands of the hover wander's three sinusoids per axis (slow ones carry the
distance, fast ones the velocity): PX4's sway decorrelates (autocorrelation 0.5) in ~3 s, and
its velocity reaches 0.39 m/s (p95)."""
_WANDER_VERTICAL = 0.55
"""Vertical wander relative to horizontal: PX4 swayed 0.17 m (p95) vertically, 0.43-0.52 m
horizontally."""
SLOW_FRACTION = 0.22
SLOW_TAU_UP_S = 0.6
SLOW_TAU_DOWN_S = 30.0
SLOW_TAU_HOLD_S = 2.0
"""PX4 SIH keeps creeping at ~0.15 m/s in the old direction for many seconds after a stop or a
turn (and in HOLD after being stopped at speed): a part (0.22) of the horizontal velocity
response builds up within ~0.6 s but dies away only over ~30 s in velocity-only offboard
flight, over ~2 s where a position is held (after HOLD at speed PX4 crept on for ~2.5 s)."""
HOLD_BRAKE_ACC = 0.38
"""HOLD entered at speed: PX4 comes to rest 0.8 m past where HOLD was commanded at 0.85 m/s,
and holds there (not where it was commanded): as if braking at 0.38 m/s^2."""
TAKEOFF_SPOOLUP_S = 1.5
"""From the takeoff command to lifting off (PX4: motors spool up, then a smooth ramp)."""
TAKEOFF_SPEED_SCALE = 0.45
"""PX4 SIH climbed at ~0.7 m/s with MPC_TKO_SPEED = 1.5."""
TAKEOFF_RAMP_S = 3.0
TAKEOFF_GAIN = 0.6
"""Vertical position gain near the takeoff height: PX4 takes ~4 s for its last half metre."""
_VERTICAL_TAU_S = 0.3
"""Vertical velocity response (PX4's LAND descended at MPC_LAND_SPEED on its estimate)."""
LAND_DETECT_S = 4.8
"""From touching the ground to PX4's land detector saying ON_GROUND (4.4 and 5.2 s recorded);
COM_DISARM_LAND counts from then."""
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


class CommandResult(enum.IntEnum):
    """``MAV_RESULT``."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class LandedState(enum.IntEnum):
    """``MAV_LANDED_STATE``."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class Geodetic:
    """A point on the WGS-84 ellipsoid; altitude in metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0):
            raise ValueError(f"latitude {self.lat_deg!r} is not in [-90, 90] degrees")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"longitude {self.lon_deg!r} is not in [-180, 180] degrees")
        if not (math.isfinite(self.alt_amsl_m) and -500.0 <= self.alt_amsl_m <= 9000.0):
            raise ValueError(f"altitude {self.alt_amsl_m!r} m AMSL is not in [-500, 9000] m")


@dataclass(frozen=True)
class NoiseSpec:
    """How far the simulated vehicle departs from the ideal one.

    The defaults are calibrated against PX4 v1.16 SIH as recorded in ``tests/data/px4``
    (``tests/sitl/test_calibration.py`` holds them to it).
    """

    wander_m: float = 0.66
    """Peak horizontal wander of a hovering vehicle about its setpoint (vertical: 0.35 of it)."""
    velocity_std_m_s: float = 0.05
    """Standard deviation of the velocity estimate's error per horizontal axis (vertical: half),
    correlated over 1 s."""
    position_std_m: float = 0.03
    """Standard deviation of the position estimate's fast error per axis (0.2 s)."""
    drift_m: float = 0.07
    """Standard deviation of the position estimate's slow horizontal error per axis (10 s); the
    vehicle holds its estimate, so this error moves the true vehicle."""
    ground_bias_m: float = 0.22
    """Mean vertical error of the position estimate (down, so the estimate is below the
    truth: PX4 SIH reported 0.2 to 0.3 m below the ground before taking off)."""
    ground_bias_std_m: float = 0.03
    """Its slow variation (30 s)."""

    @classmethod
    def off(cls) -> NoiseSpec:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass
class Setpoint:
    """The latest offboard setpoint, in the vehicle's local NED frame."""

    position: tuple[float, float, float] | None
    velocity: tuple[float, float, float] | None
    yaw_rad: float | None
    received_at: float


@dataclass
class Vec:
    n: float = 0.0
    e: float = 0.0
    d: float = 0.0

    def tup(self) -> tuple[float, float, float]:
        return (self.n, self.e, self.d)


@dataclass
class _Wander:
    """Smooth, bounded, seeded wander: a sum of slow sinusoids per axis."""

    amplitudes: list[tuple[float, float, float]] = field(default_factory=list)
    freqs: list[tuple[float, float, float]] = field(default_factory=list)
    phases: list[tuple[float, float, float]] = field(default_factory=list)

    @classmethod
    def make(cls, rng: random.Random, peak_m: float) -> _Wander:
        wander = cls()
        weights = (0.45, 0.33, 0.22)  # sums to 1: the peak never exceeds peak_m
        for w, band in zip(weights, _WANDER_HZ, strict=True):
            a = peak_m * w / math.sqrt(2.0)  # per axis, so the horizontal norm stays <= peak
            wander.amplitudes.append((a, a, a * _WANDER_VERTICAL))
            wander.freqs.append(tuple(rng.uniform(*band) for _ in range(3)))  # type: ignore[arg-type]
            wander.phases.append(tuple(rng.uniform(0.0, 2 * math.pi) for _ in range(3)))  # type: ignore[arg-type]
        return wander

    def at(self, t: float) -> tuple[Vec, Vec]:
        pos, vel = Vec(), Vec()
        for amp, freq, phase in zip(self.amplitudes, self.freqs, self.phases, strict=True):
            for axis in range(3):
                w = 2 * math.pi * freq[axis]
                p = amp[axis] * math.sin(w * t + phase[axis])
                v = amp[axis] * w * math.cos(w * t + phase[axis])
                name = "ned"[axis]
                setattr(pos, name, getattr(pos, name) + p)
                setattr(vel, name, getattr(vel, name) + v)
        return pos, vel


def _slow_step(x: float, target: float, dt: float, tau_down: float) -> float:
    """The slow part's change: quick to build up, slow to die away."""
    building = target * x >= 0.0 and abs(target) > abs(x)
    tau = SLOW_TAU_UP_S if building else tau_down
    return (target - x) * (1.0 - math.exp(-dt / tau))


class VehicleModel:
    """One simulated PX4 multicopter. All times are simulated seconds since its boot."""

    def __init__(  # noqa: PLR0913 - keyword-only settings of the simulated vehicle
        self,
        sys_id: int,
        spawn: Geodetic,
        *,
        params: dict[str, float] | None = None,
        noise: NoiseSpec | None = None,
        seed: int = 0,
        ready_delay_s: float = 5.0,
        velocity_tau_s: float = 0.35,
        slow_fraction: float = SLOW_FRACTION,
        gnss: GnssErrorModel | None = None,
    ) -> None:
        low, high = DRONE_IDS
        if not low <= sys_id <= high:
            raise ValueError(f"MAVLink system id {sys_id} is not in [{low}, {high}]")
        if not (math.isfinite(ready_delay_s) and ready_delay_s >= 0.0):
            raise ValueError(f"ready_delay_s {ready_delay_s!r} must be a finite number >= 0")
        self.sys_id = sys_id
        self.spawn = spawn
        self.home = spawn
        """Home: the spawn point until the vehicle arms, then where it armed (as PX4)."""
        self.home_ned = Vec()
        self.params = Params({**(params or {}), "MAV_SYS_ID": float(sys_id)})
        self.noise = noise if noise is not None else NoiseSpec()
        self.ready_delay_s = ready_delay_s
        self.velocity_tau_s = velocity_tau_s
        self.slow_fraction = slow_fraction
        self._rng = random.Random(seed * 7919 + sys_id)
        phi = math.radians(spawn.lat_deg)
        w = math.sqrt(1.0 - _WGS84_E2 * math.sin(phi) ** 2)
        self._r_north = _WGS84_A * (1.0 - _WGS84_E2) / w**3 + spawn.alt_amsl_m
        self._r_east = max((_WGS84_A / w + spawn.alt_amsl_m) * math.cos(phi), 1e-3)
        self._cache_at = -1.0
        self._cache: tuple[Vec, Vec, Vec, Vec] | None = None
        self._wander = _Wander.make(self._rng, self.noise.wander_m)
        nz = self.noise
        self._drift_init = Vec(
            self._rng.gauss(0.0, 1.0) * nz.drift_m,
            self._rng.gauss(0.0, 1.0) * nz.drift_m,
            nz.ground_bias_m + self._rng.gauss(0.0, 1.0) * nz.ground_bias_std_m,
        )
        self.time = 0.0

        self.mode = FlightMode.HOLD
        self.armed = False
        self.landed_state = LandedState.ON_GROUND
        self.yaw_rad = 0.0

        # The ideal vehicle (what the controller flies) and its estimate errors.
        self._pos = Vec()
        self._vel = Vec()
        self._acc = Vec()
        self._vel_err = Vec()
        self._pos_err = Vec()
        self._drift = self._drift_init
        """Slow estimate error: the controller holds the estimate, so it moves the truth."""
        self.gnss = gnss if gnss is not None and gnss.enabled else None
        """The receiver's error model (sitl.gnss), or None: no GNSS bias (the default)."""
        # A generator of its own, so that a vehicle without GNSS bias draws what it always drew.
        self._gnss = (
            None if self.gnss is None else GnssErrorProcess(self.gnss, 1, seed=seed * 7919 + sys_id)
        )
        self._gnss_err = self._gnss_ned(0.0)
        """The GNSS error in the estimate (NED), like the drift: held, so it moves the truth."""
        self._vel_slow = Vec()
        """The slow part of the horizontal velocity response."""
        self._takeoff_at: float | None = None
        self._touchdown_at: float | None = None
        self._wander_gain = 0.0  # 0 on the ground, 1 in the air: a landed vehicle does not wander

        self._hold_point = Vec()
        self._takeoff_target_d = 0.0
        self._armed_at: float | None = None
        self._landed_at: float | None = None
        self._rtl_phase = 0
        self.setpoint: Setpoint | None = None
        self._previous_setpoint_at: float | None = None
        self.setpoint_drop = False
        """Fault injection: setpoints are lost on the way in (a link fault), as if never sent."""
        self.velocity_fault = False
        """Fault injection: LOCAL_POSITION_NED carries a NaN north velocity."""
        self.offboard_refusals = 0
        """Fault injection: refuse this many more switches to Offboard (TEMPORARILY_REJECTED,
        PX4's text), as PX4 does while its offboard check fails, setpoints arriving or not."""
        self.offboard_switches_ignored = 0
        """Fault injection: accept this many more switches to Offboard but stay in the mode, as
        PX4 v1.16 SIH once did after a take-off (accepted, still HOLD 3 s later)."""
        self.offboard_switch_requests = 0
        """How many switches to Offboard were asked for (MAV_CMD_DO_SET_MODE or SET_MODE)."""
        self.setpoints_received = 0
        self.setpoints_rejected = 0
        self.on_status_text: Callable[[int, str], None] | None = None
        """Called with (MAV_SEVERITY, text) where PX4 would send a STATUSTEXT."""

    # -- what the vehicle knows --------------------------------------------------------------

    @property
    def ready(self) -> bool:
        """GNSS fix, position estimate and home all valid: PX4 is ready to arm."""
        return self.time >= self.ready_delay_s

    @property
    def in_air(self) -> bool:
        return self.landed_state != LandedState.ON_GROUND

    def _snapshot(self) -> tuple[Vec, Vec, Vec, Vec]:
        # Telemetry asks many times per step; compute once per simulated instant.
        if self._cache is None or self._cache_at != self.time:
            pos, vel = self._true_ned()
            e, f = self._pos_err, self._slow_error()
            est = (
                Vec(pos.n + e.n + f.n, pos.e + e.e + f.e, pos.d + e.d + f.d),
                Vec(vel.n + self._vel_err.n, vel.e + self._vel_err.e, vel.d + self._vel_err.d),
            )
            self._cache = (pos, vel, *est)
            self._cache_at = self.time
        return self._cache

    def true_ned(self) -> tuple[Vec, Vec]:
        """Ground truth position and velocity in the local NED frame (origin: spawn point)."""
        pos, vel, _, _ = self._snapshot()
        return Vec(pos.n, pos.e, pos.d), Vec(vel.n, vel.e, vel.d)

    def _true_ned(self) -> tuple[Vec, Vec]:
        wp, wv = self._wander.at(self.time)
        g = self._wander_gain
        pos = Vec(self._pos.n + g * wp.n, self._pos.e + g * wp.e, self._pos.d + g * wp.d)
        pos.d = min(pos.d, 0.0)
        vel = Vec(self._vel.n + g * wv.n, self._vel.e + g * wv.e, self._vel.d + g * wv.d)
        return pos, vel

    def _ctl(self) -> Vec:
        """Where the controller believes the vehicle is: the estimate without its wander and
        fast noise (the ideal vehicle plus the estimate's slow error)."""
        f = self._slow_error()
        return Vec(self._pos.n + f.n, self._pos.e + f.e, self._pos.d + f.d)

    def _slow_error(self) -> Vec:
        """The estimate's slow error: the drift plus the GNSS bias."""
        d, g = self._drift, self._gnss_err
        return Vec(d.n + g.n, d.e + g.e, d.d + g.d)

    def _gnss_ned(self, dt: float) -> Vec:
        if self._gnss is None:
            return Vec()
        east, north, up = (float(x) for x in self._gnss.advance(dt)[0])
        return Vec(north, east, -up)

    def estimated_ned(self) -> tuple[Vec, Vec]:
        """What the vehicle reports: ground truth plus estimate error."""
        _, _, pos, vel = self._snapshot()
        return Vec(pos.n, pos.e, pos.d), Vec(vel.n, vel.e, vel.d)

    def to_geodetic(self, ned: Vec) -> Geodetic:
        """A point of the local NED frame on the globe.

        Linearised about the spawn point with WGS-84's radii of curvature there: over the few
        hundred metres a vehicle flies it matches ``pymap3d.ned2geodetic`` to a few millimetres
        at a small fraction of the cost (64 vehicles send ~4000 positions a second).
        """
        s = self.spawn
        return Geodetic(
            s.lat_deg + math.degrees(ned.n / self._r_north),
            s.lon_deg + math.degrees(ned.e / self._r_east),
            s.alt_amsl_m - ned.d,
        )

    @property
    def acceleration(self) -> Vec:
        return self._acc

    # -- commands ----------------------------------------------------------------------------

    def _say(self, severity: int, text: str) -> None:
        if self.on_status_text is not None:
            self.on_status_text(severity, text)

    def arm(self, force: bool = False) -> CommandResult:
        if self.armed:
            return CommandResult.ACCEPTED
        if not force:
            if not self.ready:
                self._say(2, "Arming denied: Resolve system health failures first")
                return CommandResult.TEMPORARILY_REJECTED
            if self.mode == FlightMode.OFFBOARD and not self._offboard_stream_ok():
                self._say(2, "Arming denied: offboard mode without setpoints")
                return CommandResult.TEMPORARILY_REJECTED
        self.armed = True
        self._armed_at = self.time
        if not self.in_air:
            # PX4 sets home where the vehicle arms on the ground, by its estimate (whose height
            # errs by ground_bias_m there: the takeoff height counts from it).
            pos = self._ctl()
            self.home_ned = Vec(pos.n, pos.e, pos.d)
            self.home = self.to_geodetic(Vec(pos.n, pos.e, 0.0))
        self._landed_at = None
        self._hold_point = self._ctl()
        self._say(6, "Armed by external command")
        return CommandResult.ACCEPTED

    def disarm(self, force: bool = False) -> CommandResult:
        if not self.armed:
            return CommandResult.ACCEPTED
        if self.in_air and not force:
            self._say(2, "Disarming denied: not landed")
            return CommandResult.TEMPORARILY_REJECTED
        self._disarm()
        return CommandResult.ACCEPTED

    def _disarm(self) -> None:
        self.armed = False
        self._armed_at = None
        self._say(6, "Disarmed by external command" if not self._landed_at else "Disarmed")

    def takeoff(self) -> CommandResult:
        if not self.ready:
            self._say(2, "Takeoff denied: no valid position estimate")
            return CommandResult.TEMPORARILY_REJECTED
        height = self.params["MIS_TAKEOFF_ALT"]
        ctl = self._ctl()
        self._hold_point = ctl
        target = self.home_ned.d - height
        self._takeoff_target_d = min(ctl.d, target) if self.in_air else target
        self._takeoff_at = self.time
        self.mode = FlightMode.TAKEOFF
        return CommandResult.ACCEPTED

    def land(self) -> CommandResult:
        if not self.ready:
            return CommandResult.TEMPORARILY_REJECTED
        self._hold_point = self._ctl()
        self.mode = FlightMode.LAND
        return CommandResult.ACCEPTED

    def set_mode(self, mode: FlightMode) -> CommandResult:
        """``MAV_CMD_DO_SET_MODE``; PX4 answers TEMPORARILY_REJECTED where the mode cannot run."""
        if mode == FlightMode.OFFBOARD:
            self.offboard_switch_requests += 1
        if mode == self.mode:
            return CommandResult.ACCEPTED
        if not self.ready:
            self._say(2, f"Switching to {mode.value} is currently not available")
            return CommandResult.TEMPORARILY_REJECTED
        if mode == FlightMode.OFFBOARD and not self._offboard_stream_ok():
            self._say(2, "Switching to Offboard is currently not available")
            return CommandResult.TEMPORARILY_REJECTED
        if mode == FlightMode.OFFBOARD and self.offboard_refusals > 0:
            self.offboard_refusals -= 1
            self._say(2, "Switching to Offboard is currently not available")
            return CommandResult.TEMPORARILY_REJECTED
        if mode == FlightMode.OFFBOARD and self.offboard_switches_ignored > 0:
            self.offboard_switches_ignored -= 1
            return CommandResult.ACCEPTED
        if mode == FlightMode.TAKEOFF:
            return self.takeoff()
        if mode == FlightMode.LAND:
            return self.land()
        if mode == FlightMode.HOLD:
            self._enter_hold()
            return CommandResult.ACCEPTED
        if mode == FlightMode.RETURN_TO_LAUNCH:
            self._rtl_phase = 0
        self.mode = mode
        return CommandResult.ACCEPTED

    def _enter_hold(self) -> None:
        # PX4 brakes and loiters where it came to rest, beyond the point where it was told.
        ctl = self._ctl()
        vn, ve = self._vel.n, self._vel.e
        reach = math.hypot(vn, ve) / (2.0 * HOLD_BRAKE_ACC) if self.in_air else 0.0
        self._hold_point = Vec(ctl.n + vn * reach, ctl.e + ve * reach, ctl.d)
        self.mode = FlightMode.HOLD

    # -- setpoints ---------------------------------------------------------------------------

    def offer_setpoint(
        self,
        position: tuple[float, float, float] | None,
        velocity: tuple[float, float, float] | None,
        yaw_rad: float | None,
    ) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED that reached the vehicle. False if refused."""
        if self.setpoint_drop:
            return False
        values = [*(position or ()), *(velocity or ())]
        if (position is None and velocity is None) or not all(math.isfinite(v) for v in values):
            self.setpoints_rejected += 1
            return False
        if yaw_rad is not None and not math.isfinite(yaw_rad):
            yaw_rad = None
        self._previous_setpoint_at = self.setpoint.received_at if self.setpoint else None
        self.setpoint = Setpoint(position, velocity, yaw_rad, self.time)
        self.setpoints_received += 1
        return True

    def _offboard_stream_ok(self) -> bool:
        """A setpoint stream faster than 2 Hz: the last two arrived within 0.5 s of each other
        and the last is less than 0.5 s old."""
        sp = self.setpoint
        if sp is None or self._previous_setpoint_at is None:
            return False
        return (self.time - sp.received_at) < 0.5 and (
            sp.received_at - self._previous_setpoint_at
        ) < 0.5

    # -- time --------------------------------------------------------------------------------

    def step(self, dt: float) -> None:
        """Advance simulated time by ``dt`` seconds."""
        if dt <= 0.0:
            return
        # Sub-step so that large speed factors still integrate smoothly.
        n = max(1, math.ceil(dt / 0.02))
        for _ in range(n):
            self._step(dt / n)

    def _step(self, dt: float) -> None:
        self.time += dt
        self._check_failsafes()
        v_sp = self._velocity_setpoint(dt)
        self._integrate(v_sp, dt)
        self._update_landed(dt)
        self._update_noise(dt)
        if self._gnss is not None:
            self._gnss_err = self._gnss_ned(dt)

    def _check_failsafes(self) -> None:
        if self.mode == FlightMode.OFFBOARD:
            sp = self.setpoint
            loss_t = self.params["COM_OF_LOSS_T"]
            if sp is None or self.time - sp.received_at > loss_t:
                self._enter_hold()
                self._say(2, "Failsafe: no offboard signal, switching to Hold")
        if (
            self.armed
            and self._armed_at is not None
            and not self.in_air
            and self.params["COM_DISARM_PRFLT"] > 0
            and self.time - self._armed_at > self.params["COM_DISARM_PRFLT"]
            and self._landed_at is None
        ):
            self._say(4, "Disarmed: no takeoff after arming")
            self._disarm()

    def _velocity_setpoint(self, dt: float) -> Vec:
        if not self.armed:
            return Vec()
        p = self._params_cache()
        if self.mode == FlightMode.OFFBOARD and self.setpoint is not None:
            sp = self.setpoint
            if sp.yaw_rad is not None:
                self.yaw_rad = sp.yaw_rad
            ff = Vec(*sp.velocity) if sp.velocity is not None else Vec()
            if sp.position is not None:
                return self._position_control(Vec(*sp.position), ff, p)
            return ff
        if self.mode == FlightMode.TAKEOFF:
            if (
                not self.in_air
                and self._takeoff_at is not None
                and self.time - self._takeoff_at < TAKEOFF_SPOOLUP_S
            ):
                return Vec()
            target = Vec(self._hold_point.n, self._hold_point.e, self._takeoff_target_d)
            v = self._position_control(target, Vec(), p, kd=TAKEOFF_GAIN)
            # PX4's smooth takeoff ramps the climb speed up over MPC_TKO_RAMP_T (3 s).
            ramp = (self.time - (self._takeoff_at or 0.0) - TAKEOFF_SPOOLUP_S) / TAKEOFF_RAMP_S
            v.d = max(v.d, -p["tko"] * TAKEOFF_SPEED_SCALE * min(1.0, max(ramp, 0.1)))
            if abs(self._ctl().d - self._takeoff_target_d) < 0.1 and abs(self._vel.d) < 0.2:
                self._hold_point = target
                self.mode = FlightMode.HOLD
            return v
        if self.mode == FlightMode.LAND:
            v = self._position_control(
                Vec(self._hold_point.n, self._hold_point.e, self._ctl().d), Vec(), p
            )
            v.d = p["land"]
            return v
        if self.mode == FlightMode.RETURN_TO_LAUNCH:
            return self._rtl(p)
        # HOLD
        if not self.in_air:
            return Vec()
        return self._position_control(self._hold_point, Vec(), p)

    def _rtl(self, p: dict[str, float]) -> Vec:
        ctl = self._ctl()
        if self._rtl_phase == 0:
            target = Vec(0.0, 0.0, ctl.d)
            if math.hypot(ctl.n, ctl.e) < 0.5:
                self._rtl_phase = 1
                self._hold_point = Vec(0.0, 0.0, ctl.d)
            v = self._position_control(target, Vec(), p)
            h = math.hypot(v.n, v.e)
            if h > p["cruise"]:
                v.n, v.e = v.n * p["cruise"] / h, v.e * p["cruise"] / h
            return v
        v = self._position_control(Vec(0.0, 0.0, ctl.d), Vec(), p)
        v.d = p["land"]
        return v

    def _params_cache(self) -> dict[str, float]:
        pr = self.params
        return {
            "xy": pr["MPC_XY_VEL_MAX"],
            "up": pr["MPC_Z_VEL_MAX_UP"],
            "dn": pr["MPC_Z_VEL_MAX_DN"],
            "acc_h": pr["MPC_ACC_HOR"],
            "acc_v": pr["MPC_ACC_UP_MAX"],
            "tko": pr["MPC_TKO_SPEED"],
            "land": pr["MPC_LAND_SPEED"],
            "cruise": pr["MPC_XY_CRUISE"],
        }

    def _position_control(self, target: Vec, ff: Vec, p: dict[str, float], kd: float = 1.0) -> Vec:
        """P controller with a braking limit so the accel-limited vehicle stops on the point."""
        ctl = self._ctl()
        en, ee, ed = target.n - ctl.n, target.e - ctl.e, target.d - ctl.d
        v = Vec(ff.n + 0.95 * en, ff.e + 0.95 * ee, ff.d + kd * ed)
        if ff.n or ff.e or ff.d:
            # A moving point with its velocity (offboard position + velocity): PX4's position
            # loop adds its correction to the feed-forward; the braking below is for stopping
            # on a fixed point, and capped on a moving one it would hold the vehicle back.
            return v
        dist_h = math.hypot(en, ee)
        brake_h = math.sqrt(2.0 * p["acc_h"] * 0.7 * dist_h)
        h = math.hypot(v.n, v.e)
        if h > brake_h and h > 0:
            v.n, v.e = v.n * brake_h / h, v.e * brake_h / h
        brake_v = math.sqrt(2.0 * p["acc_v"] * 0.7 * abs(ed))
        if abs(v.d) > brake_v:
            v.d = math.copysign(brake_v, v.d)
        return v

    def _integrate(self, v_sp: Vec, dt: float) -> None:
        p = self._params_cache()
        if not self.armed:
            if self.in_air:
                # Motors off in the air (kill): it falls.
                self._acc = Vec(0.0, 0.0, GRAVITY)
                self._vel.d += GRAVITY * dt
                self._pos.d += self._vel.d * dt
            else:
                self._acc = Vec()
                self._vel = Vec()
            self._clamp_ground()
            return
        h = math.hypot(v_sp.n, v_sp.e)
        if h > p["xy"]:
            v_sp.n, v_sp.e = v_sp.n * p["xy"] / h, v_sp.e * p["xy"] / h
        v_sp.d = min(max(v_sp.d, -p["up"]), p["dn"])
        if not self.in_air and v_sp.d >= 0.0:
            # On the ground and not asked to climb: PX4 keeps the vehicle sitting there.
            self._acc = Vec()
            self._vel = Vec()
            return
        # Horizontally a fast part (velocity_tau_s, acceleration-limited) carries
        # 1 - slow_fraction of the setpoint and a slow part (SLOW_TAU_S) the rest.
        k = self.slow_fraction
        slow = self._vel_slow
        sp = self.setpoint
        velocity_only = self.mode == FlightMode.OFFBOARD and sp is not None and sp.position is None
        down = SLOW_TAU_DOWN_S if velocity_only else SLOW_TAU_HOLD_S
        dsn, dse = (
            _slow_step(slow.n, k * v_sp.n, dt, down),
            _slow_step(slow.e, k * v_sp.e, dt, down),
        )
        alpha = 1.0 - math.exp(-dt / self.velocity_tau_s)
        alpha_v = 1.0 - math.exp(-dt / _VERTICAL_TAU_S)
        dvn, dve, dvd = (
            ((1.0 - k) * v_sp.n - (self._vel.n - slow.n)) * alpha,
            ((1.0 - k) * v_sp.e - (self._vel.e - slow.e)) * alpha,
            (v_sp.d - self._vel.d) * alpha_v,
        )
        dvn, dve = dvn + dsn, dve + dse
        dh = math.hypot(dvn, dve)
        max_dh = p["acc_h"] * dt
        if dh > max_dh:  # the acceleration limit holds for the whole response
            scale = max_dh / dh
            dvn, dve, dsn, dse = dvn * scale, dve * scale, dsn * scale, dse * scale
        max_dv = p["acc_v"] * dt
        dvd = min(max(dvd, -max_dv), max_dv)
        slow.n += dsn
        slow.e += dse
        self._acc = Vec(dvn / dt, dve / dt, dvd / dt)
        self._vel.n += dvn
        self._vel.e += dve
        self._vel.d += dvd
        self._pos.n += self._vel.n * dt
        self._pos.e += self._vel.e * dt
        self._pos.d += self._vel.d * dt
        self._clamp_ground()

    def _clamp_ground(self) -> None:
        if self._pos.d >= 0.0:
            self._pos.d = 0.0
            if self._vel.d > 0.0:
                self._vel.d = 0.0
            self._vel.n *= 0.5
            self._vel.e *= 0.5
            self._vel_slow.n *= 0.5
            self._vel_slow.e *= 0.5

    def _update_landed(self, dt: float) -> None:
        height = -self._pos.d
        touching = height <= 0.01 and self._vel.d >= -0.01
        if self.landed_state == LandedState.ON_GROUND:
            if self.armed and height > 0.05:
                self.landed_state = LandedState.TAKEOFF
                self._landed_at = None
                self._touchdown_at = None
                self._say(6, "Takeoff detected")
        elif touching and self._touchdown_at is None:
            # On the ground; PX4's land detector says so LAND_DETECT_S later.
            self._touchdown_at = self.time
        elif touching and self.time - (self._touchdown_at or self.time) >= LAND_DETECT_S:
            self.landed_state = LandedState.ON_GROUND
            self._vel = Vec()
            self._vel_slow = Vec()
            self._landed_at = self.time
            if self.mode in (FlightMode.LAND, FlightMode.RETURN_TO_LAUNCH):
                self._say(6, "Landing detected")
        elif self.mode in (FlightMode.LAND,) or (
            self.mode == FlightMode.RETURN_TO_LAUNCH and self._rtl_phase == 1
        ):
            self.landed_state = LandedState.LANDING
        elif self.mode == FlightMode.TAKEOFF:
            self.landed_state = LandedState.TAKEOFF
        else:
            self.landed_state = LandedState.IN_AIR
        if not touching and self.landed_state != LandedState.ON_GROUND:
            self._touchdown_at = None
        # The wander is a position controller's sway (PX4's velocity-only offboard flight is
        # smooth): only in the air and holding a position. Eased in and out so that the
        # ground truth stays continuous.
        holding = self.mode != FlightMode.OFFBOARD or (
            self.setpoint is not None and self.setpoint.position is not None
        )
        airborne = self.landed_state != LandedState.ON_GROUND and not touching
        target = 1.0 if airborne and holding else 0.0
        self._wander_gain += (target - self._wander_gain) * min(1.0, dt / 2.0)
        if (
            self.armed
            and self._landed_at is not None
            and self.landed_state == LandedState.ON_GROUND
            and self.params["COM_DISARM_LAND"] >= 0
            and self.time - self._landed_at >= self.params["COM_DISARM_LAND"]
        ):
            self._disarm()
            if self.mode in (FlightMode.LAND, FlightMode.RETURN_TO_LAUNCH):
                # PX4 v1.16 reports Hold once it has disarmed after landing.
                self.mode = FlightMode.HOLD
                self._hold_point = self._ctl()

    def _update_noise(self, dt: float) -> None:
        # First-order (AR(1)) errors, correlated like an EKF's output, not white: the
        # position's fast error over 0.2 s, the velocity's over 1 s, the slow drift over 10 s
        # (horizontal) and 30 s (vertical, about its mean ground_bias_m).
        nz = self.noise
        g = self._rng.gauss

        def ar(x: float, tau: float, std: float, mean: float = 0.0) -> float:
            a = math.exp(-dt / tau)
            return mean + a * (x - mean) + math.sqrt(1.0 - a * a) * std * g(0.0, 1.0)

        s_v, s_p = nz.velocity_std_m_s, nz.position_std_m
        ve, pe, dr = self._vel_err, self._pos_err, self._drift
        self._vel_err = Vec(ar(ve.n, 1.0, s_v), ar(ve.e, 1.0, s_v), ar(ve.d, 1.0, 0.5 * s_v))
        self._pos_err = Vec(ar(pe.n, 0.2, s_p), ar(pe.e, 0.2, s_p), ar(pe.d, 0.2, s_p))
        self._drift = Vec(
            ar(dr.n, 10.0, nz.drift_m),
            ar(dr.e, 10.0, nz.drift_m),
            ar(dr.d, 30.0, nz.ground_bias_std_m, nz.ground_bias_m),
        )
