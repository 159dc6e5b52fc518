"""Scenario files (TOML): camera, area, planner parameters, simulator settings and drones.

One format for ``flight simulate``, ``flight demo``, ``flight run`` and the tests. Every table
and key is checked: an unknown key is refused with its name and the keys that are allowed, and
a value of the wrong kind or out of range is refused with what is allowed. Example::

    [camera]
    preset = "simulation"        # or "poc"; the keys below override the preset
    hfov_deg = 120.0
    height_m = 1.0
    [camera.detectable]
    r_min_m = 2.0
    r_max_m = 40.0
    [camera.geodetic]            # only for flying: where the camera stands on Earth
    lat_deg = 35.68
    lon_deg = 139.76
    alt_amsl_m = 40.0
    heading_deg = 0.0

    [area]                       # the paper's 6 m square area, heights 3 m to 7 m
    x_m = [-3.0, 3.0]
    y_m = [6.5, 12.5]
    height_m = [3.0, 7.0]

    [planner]
    speed_mps = 1.0
    wait_timeout_s = 3.0

    [sim]
    dt_s = 0.05
    drones = 8
    gnss_bias_h_m = 1.0          # GNSS error (sitl.gnss): Gauss-Markov bias, 1 sigma per axis
    gnss_bias_v_m = 0.5          #   vertical; default half the horizontal
    gnss_tau_s = 60.0            #   its time constant
    share_uncertainty = true     # drones share their sigma; the planner widens by it
    camera_feedback = true       # the camera's measurements correct the shared positions

    [[drones]]                   # optional: fixed drones instead of random ones
    id = 1
    start = [-2.0, 8.0, 3.0]
    destination = [2.0, 9.0, 4.0]
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flight._state import Vec3
from flight.camera import Camera, CameraModelError, CameraPose, DetectableRange, Intrinsics
from flight.errors import UsageError
from flight.overlap import overlap_matrix
from flight.planner import PlannerConfigError, PlannerParams
from sitl.gnss import DEFAULT_TAU_S, GnssErrorModel, GnssModelError


class ScenarioError(UsageError):
    """A scenario that cannot be used, with where and why."""


@dataclass(frozen=True, slots=True)
class Area:
    """Where random starts and destinations are drawn: x and y bounds in the camera frame,
    heights above ground. The default is the paper's 6 m square area with heights 3 m to 7 m,
    centred on the optical axis and beginning 6.5 m in front of the camera: the nearest
    distance at which the default camera sees the area's highest corner whole. The paper does
    not state the placement; this is our documented choice (see README)."""

    x_m: tuple[float, float] = (-3.0, 3.0)
    y_m: tuple[float, float] = (6.5, 12.5)
    height_m: tuple[float, float] = (3.0, 7.0)

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "height_m"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ScenarioError(
                    f"area.{name} must be [low, high] with low < high, got [{lo}, {hi}]"
                )
        if self.y_m[0] <= 0:
            raise ScenarioError(
                f"area.y_m must lie in front of the camera (> 0), got {list(self.y_m)}"
            )


@dataclass(frozen=True, slots=True)
class GeodeticPose:
    """The camera's place on Earth, for flying: optical centre and optical-axis heading."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    heading_deg: float = 0.0  # optical axis, degrees clockwise from north
    pitch_deg: float = 0.0  # optical axis up

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90 <= self.lat_deg <= 90):
            raise ScenarioError(
                f"camera latitude must be in [-90, 90] degrees, got {self.lat_deg!r}"
            )
        if not (math.isfinite(self.lon_deg) and -180 <= self.lon_deg <= 180):
            raise ScenarioError(
                f"camera longitude must be in [-180, 180] degrees, got {self.lon_deg!r}"
            )
        if not (math.isfinite(self.alt_amsl_m) and -500 < self.alt_amsl_m < 9000):
            raise ScenarioError(
                f"camera altitude must be in (-500, 9000) m AMSL, got {self.alt_amsl_m!r}"
            )
        if not math.isfinite(self.heading_deg):
            raise ScenarioError(f"camera heading must be finite, got {self.heading_deg!r}")
        if not (math.isfinite(self.pitch_deg) and -90 < self.pitch_deg < 90):
            raise ScenarioError(
                f"camera pitch must be in (-90, 90) degrees, got {self.pitch_deg!r}"
            )


# A field near Tokyo University of Agriculture and Technology; any open field works.
DEFAULT_GEODETIC = GeodeticPose(lat_deg=35.6833, lon_deg=139.4833, alt_amsl_m=60.0, heading_deg=0.0)


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


_GNSS_KEYS = {
    "bias_sigma_h_m": "gnss_bias_h_m",
    "bias_sigma_v_m": "gnss_bias_v_m",
    "bias_tau_s": "gnss_tau_s",
    "noise_h_m": "gnss_noise_h_m",
    "noise_v_m": "gnss_noise_v_m",
    "smoothing_s": "gnss_smoothing_s",
}


MAX_CAMERA_FRAMES = 100
"""The most measurements of one drone the fusion takes at once (a 100 x 100 solve)."""


@dataclass(frozen=True, slots=True)
class SimSettings:
    """The simulator's settings (``[sim]``). Position error: ``position_noise_m`` is white noise
    on the shared positions; the ``gnss_*`` keys are a GNSS receiver's error (``sitl.gnss``:
    a Gauss-Markov bias per axis with its sigma and time constant, plus white noise; the
    vertical ones default to half the horizontal; ``gnss_smoothing_s``, default 1 s, is the
    flight controller's estimator following the receiver). Either way the truth judges every
    overlap.

    How the drones deal with it: by default they share no uncertainty and the planner flies as
    without error (a); ``share_uncertainty`` makes them share their GNSS sigma, by which the
    planner widens their no-entry areas (b); ``camera_feedback`` corrects the shared positions
    with the camera's measurements (``flight.estimate``; c). The camera model: a frame every
    ``1 / camera_rate_hz`` s, a drone measured only while detectable and not missed
    (``camera_miss_rate``), its image centre off by ``camera_sigma_px`` (1 sigma per axis),
    delivered ``camera_latency_s`` after the frame, used while younger than
    ``camera_max_age_s``; the fusion takes a drone's ``camera_frames`` latest measurements
    (``flight.estimate.fuse_recent``; 1: the latest alone, ``fuse``).
    """

    dt_s: float = 0.05
    max_time_s: float = 120.0
    drones: int = 8
    accel_limit_mps2: float | None = None
    position_noise_m: float = 0.0  # noise on the positions drones share (not the truth)
    allow_start_overlap: bool = False
    gnss_bias_h_m: float = 0.0
    gnss_bias_v_m: float | None = None
    gnss_tau_s: float = DEFAULT_TAU_S
    gnss_noise_h_m: float = 0.0
    gnss_noise_v_m: float | None = None
    gnss_smoothing_s: float = 1.0
    share_uncertainty: bool = False
    camera_feedback: bool = False
    camera_rate_hz: float = 20.0
    camera_sigma_px: float = 1.0
    camera_latency_s: float = 0.1
    camera_miss_rate: float = 0.05
    camera_max_age_s: float = 0.5
    camera_frames: int = 10

    def gnss(self) -> GnssErrorModel:
        """The GNSS error model these settings describe."""
        return GnssErrorModel.from_bias(
            self.gnss_bias_h_m, self.gnss_bias_v_m, self.gnss_tau_s, self.gnss_noise_h_m,
            self.gnss_noise_v_m, self.gnss_smoothing_s,
        )

    def __post_init__(self) -> None:  # noqa: C901 - one range check per field, each with its own error message
        for name in ("share_uncertainty", "camera_feedback"):
            if not isinstance(getattr(self, name), bool):
                raise ScenarioError(
                    f"sim.{name} must be true or false, got {getattr(self, name)!r}"
                )
        for name, low, high, what in (
            ("camera_rate_hz", 0.0, 1000.0, "Hz"),
            ("camera_sigma_px", 0.0, 1000.0, "pixels"),
        ):
            v = getattr(self, name)
            if not (_is_number(v) and math.isfinite(v) and low < v <= high):
                raise ScenarioError(f"sim.{name} must be in ({low:g}, {high:g}] {what}, got {v!r}")
        for name, high, what in (
            ("camera_latency_s", 10.0, "s"),
            ("camera_miss_rate", 0.99, "(a fraction of the frames)"),
        ):
            v = getattr(self, name)
            if not (_is_number(v) and math.isfinite(v) and 0 <= v <= high):
                raise ScenarioError(f"sim.{name} must be in [0, {high:g}] {what}, got {v!r}")
        v = self.camera_max_age_s
        if not (_is_number(v) and math.isfinite(v) and v > 0):
            raise ScenarioError(f"sim.camera_max_age_s must be > 0 s, got {v!r}")
        v = self.camera_frames
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_CAMERA_FRAMES:
            raise ScenarioError(
                f"sim.camera_frames must be a whole number from 1 to {MAX_CAMERA_FRAMES}, "
                f"got {v!r}"
            )
        for name in ("gnss_bias_h_m", "gnss_bias_v_m", "gnss_tau_s", "gnss_noise_h_m",
                     "gnss_noise_v_m", "gnss_smoothing_s"):
            v = getattr(self, name)
            if v is not None and not _is_number(v):
                raise ScenarioError(f"sim.{name} must be a number, got {v!r}")
        try:
            self.gnss()
        except GnssModelError as e:
            text = str(e)
            for model_name, key in _GNSS_KEYS.items():
                text = text.replace(model_name, key)
            raise ScenarioError(f"sim.{text}") from None
        for name in ("dt_s", "max_time_s", "position_noise_m"):
            if not _is_number(getattr(self, name)):
                raise ScenarioError(f"sim.{name} must be a number, got {getattr(self, name)!r}")
        if self.accel_limit_mps2 is not None and not _is_number(self.accel_limit_mps2):
            raise ScenarioError(
                f"sim.accel_limit_mps2 must be a number, got {self.accel_limit_mps2!r}"
            )
        if not isinstance(self.allow_start_overlap, bool):
            raise ScenarioError(
                f"sim.allow_start_overlap must be true or false, got {self.allow_start_overlap!r}"
            )
        if not (math.isfinite(self.dt_s) and 0 < self.dt_s <= 1):
            raise ScenarioError(f"sim.dt_s must be in (0, 1] s, got {self.dt_s!r}")
        if not (math.isfinite(self.max_time_s) and self.max_time_s > 0):
            raise ScenarioError(f"sim.max_time_s must be > 0, got {self.max_time_s!r}")
        if not (isinstance(self.drones, int) and 1 <= self.drones <= 4096):
            raise ScenarioError(
                f"sim.drones must be a whole number in [1, 4096], got {self.drones!r}"
            )
        if self.accel_limit_mps2 is not None and not (
            math.isfinite(self.accel_limit_mps2) and self.accel_limit_mps2 > 0
        ):
            raise ScenarioError(f"sim.accel_limit_mps2 must be > 0, got {self.accel_limit_mps2!r}")
        if not (math.isfinite(self.position_noise_m) and self.position_noise_m >= 0):
            raise ScenarioError(f"sim.position_noise_m must be >= 0, got {self.position_noise_m!r}")


@dataclass(frozen=True, slots=True)
class DroneSpec:
    drone_id: int
    start: Vec3
    destination: Vec3


@dataclass(frozen=True)
class Scenario:
    camera: Camera = field(default_factory=Camera.simulation)
    area: Area = field(default_factory=Area)
    planner: PlannerParams = field(default_factory=PlannerParams)
    sim: SimSettings = field(default_factory=SimSettings)
    drones: tuple[DroneSpec, ...] = ()
    geodetic: GeodeticPose = DEFAULT_GEODETIC
    geodetic_given: bool = False
    """True when the file has a [camera.geodetic] table (``flight run`` uses only a given
    pose; the default is for the simulator's pictures)."""
    area_given: bool = False
    """True when the file has an [area] table (``flight run`` then fences the destination)."""

    def validate(self) -> Scenario:
        """Check the drones' starts and destinations against the camera before anything moves."""
        try:
            self.planner.validate()
        except PlannerConfigError as e:
            raise ScenarioError(f"[planner] {e}") from None
        ids = [d.drone_id for d in self.drones]
        if len(set(ids)) != len(ids):
            raise ScenarioError(f"drone ids must be unique, got {ids}")
        for d in self.drones:
            for what, point in (("start", d.start), ("destination", d.destination)):
                verdict = self.camera.check(
                    point,
                    self.planner.drone_radius_m,
                    self.planner.silhouette,
                    what=f"drone {d.drone_id} {what}",
                )
                if not verdict:
                    raise ScenarioError("; ".join(verdict.reasons))
        return self


def camera_with_pose(camera: Camera, pose: GeodeticPose) -> tuple[Camera, GeodeticPose]:
    """The camera model and its geodetic pose with one pitch: the camera model's pitch and
    the geodetic pose's are one fact; the one given (not 0) is taken for both.

    Raises ScenarioError if both are given and differ."""
    if (
        pose.pitch_deg != 0.0
        and camera.pose.pitch_deg != 0.0
        and (abs(pose.pitch_deg - camera.pose.pitch_deg) > 1e-9)
    ):
        raise ScenarioError(
            f"camera pitch {camera.pose.pitch_deg:g} deg (scenario) contradicts the geodetic "
            f"pitch {pose.pitch_deg:g} deg; give one of them"
        )
    if pose.pitch_deg != 0.0:
        camera = dataclasses.replace(
            camera, pose=dataclasses.replace(camera.pose, pitch_deg=pose.pitch_deg)
        )
    elif camera.pose.pitch_deg != 0.0:
        pose = dataclasses.replace(pose, pitch_deg=camera.pose.pitch_deg)
    return camera, pose


def check_destination(camera: Camera, params: PlannerParams, text: str) -> Vec3:
    """Parse ``x,y,z`` (metres, camera frame) and check it is a detectable destination.

    Raises ScenarioError naming the value and the allowed range; used before anything connects.
    """
    parts = text.split(",")
    if len(parts) != 3:
        raise ScenarioError(
            f"destination {text!r} must be three numbers x,y,z in metres (camera frame), e.g. 3,5,4"
        )
    try:
        point = tuple(float(p) for p in parts)
    except ValueError:
        raise ScenarioError(
            f"destination {text!r} must be three numbers x,y,z in metres (camera frame), e.g. 3,5,4"
        ) from None
    verdict = camera.check(point, params.drone_radius_m, params.silhouette, what="destination")
    if not verdict:
        raise ScenarioError("; ".join(verdict.reasons))
    return (point[0], point[1], point[2])


# --------------------------------------------------------------------------------------------
# Random drones, as in the paper's evaluation
# --------------------------------------------------------------------------------------------


def random_drones(scenario: Scenario, n: int, rng: np.random.Generator) -> tuple[DroneSpec, ...]:
    """``n`` drones with random starts and destinations in the area, as the paper draws them.

    Each point is drawn uniformly in the area (x, y, height) and redrawn until it is detectable.
    Destinations are redrawn until no two overlap in the image (with the planner's margin):
    overlapping destinations can never all be reached, so such a draw is not a fair test of any
    algorithm. Starts likewise, unless ``sim.allow_start_overlap``.
    """
    cam, params, area = scenario.camera, scenario.planner, scenario.area

    def draw(k: int, distinct: bool) -> np.ndarray:
        pts = np.empty((0, 3))
        for _ in range(10_000):
            x = rng.uniform(*area.x_m)
            y = rng.uniform(*area.y_m)
            h = rng.uniform(*area.height_m)
            p = np.array([[x, y, h - cam.pose.height_m]])
            if not cam.detectable_mask(p, params.drone_radius_m, params.silhouette)[0]:
                continue
            if distinct and len(pts):
                both = np.vstack([pts, p])
                reach = params.drone_radius_m + params.position_uncertainty_m
                if overlap_matrix(both, cam, reach, params.margin_px * 2, params.silhouette)[
                    -1
                ].any():
                    continue
            pts = np.vstack([pts, p])
            if len(pts) == k:
                return pts
        raise ScenarioError(
            f"could not place {k} detectable, non-overlapping drones in the area {area}; "
            "widen the area or use fewer drones"
        )

    starts = draw(n, distinct=not scenario.sim.allow_start_overlap)
    dests = draw(n, distinct=True)
    return tuple(DroneSpec(i + 1, _v(starts[i]), _v(dests[i])) for i in range(n))


def _v(a: np.ndarray) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


# --------------------------------------------------------------------------------------------
# TOML
# --------------------------------------------------------------------------------------------

_CAMERA_KEYS = {
    "preset",
    "width_px",
    "height_px",
    "hfov_deg",
    "fx_px",
    "fy_px",
    "height_m",
    "yaw_deg",
    "pitch_deg",
    "detectable",
    "geodetic",
}
_DETECTABLE_KEYS = {"r_min_m", "r_max_m", "lens", "physical"}
_LENS_KEYS = {"focal_m", "magnification", "half_width_m"}
_PHYSICAL_KEYS = {"min_diameter_px", "r_min_m"}
_GEODETIC_KEYS = {"lat_deg", "lon_deg", "alt_amsl_m", "heading_deg", "pitch_deg"}
_AREA_KEYS = {"x_m", "y_m", "height_m"}
_SIM_KEYS = {f.name for f in dataclasses.fields(SimSettings)}
_PLANNER_KEYS = {f.name for f in dataclasses.fields(PlannerParams)}
_DRONE_KEYS = {"id", "start", "destination"}
_TOP_KEYS = {"camera", "area", "planner", "sim", "drones"}


def _check_keys(where: str, table: Mapping[str, Any], allowed: set[str]) -> None:
    if not isinstance(table, Mapping):
        raise ScenarioError(f"{where} must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ScenarioError(
            f"unknown key {', '.join(repr(k) for k in unknown)} in {where}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )


def _num(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _pair(where: str, value: Any) -> tuple[float, float]:
    if not (isinstance(value, list) and len(value) == 2):
        raise ScenarioError(f"{where} must be [low, high], got {value!r}")
    return (_num(where, value[0]), _num(where, value[1]))


def _vec3(where: str, value: Any) -> Vec3:
    if not (isinstance(value, list) and len(value) == 3):
        raise ScenarioError(f"{where} must be [x, y, z] in metres, got {value!r}")
    return (_num(where, value[0]), _num(where, value[1]), _num(where, value[2]))


def scenario_from_dict(data: Mapping[str, Any], source: str = "scenario") -> Scenario:
    _check_keys(source, data, _TOP_KEYS)
    try:
        planner = PlannerParams(**_table(data, "planner", _PLANNER_KEYS, source))
        camera, geodetic = _camera_from(data.get("camera", {}), source, planner.drone_radius_m)
        area_table = _table(data, "area", _AREA_KEYS, source)
        area = Area(**{k: _pair(f"area.{k}", v) for k, v in area_table.items()})
        sim_table = _table(data, "sim", _SIM_KEYS, source)
        sim = SimSettings(**sim_table)
    except (CameraModelError, PlannerConfigError, TypeError) as e:
        raise ScenarioError(f"{source}: {e}") from None
    drones = []
    raw = data.get("drones", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{source}: drones must be an array of tables ([[drones]])")
    for k, d in enumerate(raw):
        _check_keys(f"{source} drones[{k}]", d, _DRONE_KEYS)
        missing = _DRONE_KEYS - set(d)
        if missing:
            raise ScenarioError(f"{source} drones[{k}] lacks {', '.join(sorted(missing))}")
        if isinstance(d["id"], bool) or not isinstance(d["id"], int) or not 1 <= d["id"] <= 255:
            raise ScenarioError(
                f"{source} drones[{k}].id must be a whole number from 1 to 255 (a MAVLink "
                f"system id, as on the wire), got {d['id']!r}"
            )
        drones.append(
            DroneSpec(
                d["id"],
                _vec3(f"drones[{k}].start", d["start"]),
                _vec3(f"drones[{k}].destination", d["destination"]),
            )
        )
    cam_table = data.get("camera", {})
    scenario = Scenario(
        camera=camera, area=area, planner=planner, sim=sim, drones=tuple(drones), geodetic=geodetic,
        geodetic_given=isinstance(cam_table, Mapping) and "geodetic" in cam_table,
        area_given="area" in data,
    )  # fmt: skip
    try:
        return scenario.validate()
    except ScenarioError as e:
        raise ScenarioError(f"{source}: {e}") from None


def _table(data: Mapping[str, Any], name: str, allowed: set[str], source: str) -> dict[str, Any]:
    table = data.get(name, {})
    _check_keys(f"{source} [{name}]", table, allowed)
    return dict(table)


def _camera_from(
    table: Mapping[str, Any], source: str, drone_radius_m: float
) -> tuple[Camera, GeodeticPose]:
    _check_keys(f"{source} [camera]", table, _CAMERA_KEYS)
    preset = table.get("preset", "simulation")
    presets = {"simulation": Camera.simulation, "poc": Camera.poc}
    if preset not in presets:
        raise ScenarioError(
            f"{source} camera.preset must be one of {sorted(presets)}, got {preset!r}"
        )
    cam = presets[preset]()
    intr = cam.intrinsics
    width = table.get("width_px", intr.width_px)
    height = table.get("height_px", intr.height_px)
    if "hfov_deg" in table and "fx_px" in table:
        raise ScenarioError(
            f"{source} [camera]: give hfov_deg or fx_px, not both (they contradict)"
        )
    if "hfov_deg" in table:
        intr = Intrinsics.from_fov(width, height, _num("camera.hfov_deg", table["hfov_deg"]))
    elif "fx_px" in table or "width_px" in table or "height_px" in table:
        fx = _num("camera.fx_px", table.get("fx_px", intr.fx_px))
        intr = Intrinsics(width_px=width, height_px=height, fx_px=fx, fy_px=table.get("fy_px"))
    pose = CameraPose(
        height_m=_num("camera.height_m", table.get("height_m", cam.pose.height_m)),
        yaw_deg=_num("camera.yaw_deg", table.get("yaw_deg", cam.pose.yaw_deg)),
        pitch_deg=_num("camera.pitch_deg", table.get("pitch_deg", cam.pose.pitch_deg)),
    )
    detectable = cam.detectable
    if "detectable" in table:
        dt = table["detectable"]
        _check_keys(f"{source} [camera.detectable]", dt, _DETECTABLE_KEYS)
        forms = [k for k in ("lens", "physical") if k in dt] + (
            ["explicit"] if "r_max_m" in dt or "r_min_m" in dt else []
        )
        if len(forms) > 1:
            raise ScenarioError(
                f"{source} [camera.detectable]: give one form (explicit r_min_m/r_max_m, lens or "
                f"physical), got {forms}"
            )
        if "lens" in dt:
            _check_keys(f"{source} [camera.detectable.lens]", dt["lens"], _LENS_KEYS)
            detectable = DetectableRange.lens(**{k: _num(k, v) for k, v in dt["lens"].items()})
        elif "physical" in dt:
            _check_keys(f"{source} [camera.detectable.physical]", dt["physical"], _PHYSICAL_KEYS)
            phys = {k: _num(k, v) for k, v in dt["physical"].items()}
            detectable = DetectableRange.physical(intr, drone_radius_m, **phys)
        else:
            detectable = DetectableRange.explicit(
                _num("r_min_m", dt.get("r_min_m", detectable.r_min_m)),
                _num("r_max_m", dt.get("r_max_m", detectable.r_max_m)),
            )
    geodetic = DEFAULT_GEODETIC
    if "geodetic" in table:
        gt = table["geodetic"]
        _check_keys(f"{source} [camera.geodetic]", gt, _GEODETIC_KEYS)
        missing = {"lat_deg", "lon_deg", "alt_amsl_m"} - set(gt)
        if missing:
            raise ScenarioError(f"{source} [camera.geodetic] lacks {', '.join(sorted(missing))}")
        geodetic = GeodeticPose(**{k: _num(f"camera.geodetic.{k}", v) for k, v in gt.items()})
    return Camera(intrinsics=intr, pose=pose, detectable=detectable, name=str(preset)), geodetic


def load_scenario(path: str | Path) -> Scenario:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ScenarioError(f"cannot read scenario file {p}: {e.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario file {p} is not valid TOML: {e}") from None
    return scenario_from_dict(data, source=str(p))
