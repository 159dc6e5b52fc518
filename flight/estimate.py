"""The position a drone shares: its GNSS fix corrected by the camera's measurement of it (pure).

The camera measures exactly what the no-overlap constraint is about: where the drone is in the
image. GNSS is off by about a metre, but that error wanders slowly (``sitl.gnss``), so the
*change* of the GNSS position over a fraction of a second is nearly exact. The fusion:

1. At the frame's time ``t_f`` the measured pixel fixes the bearing: the drone lies on the ray
   from the camera through the image centre of its measurement. GNSS fixes the depth: the
   point of that ray nearest the GNSS fix of ``t_f`` (its distance along the ray is GNSS's).
2. The drone has moved since the frame (the edge server's latency): the GNSS displacement from
   ``t_f`` to now is added, which carries the bias's drift over that time and the fixes' white
   noise, but not the bias itself.

So the corrected position's error across the line of sight is the camera's (``sigma_px`` at
the drone's depth) plus the GNSS drift over the measurement's age; its error along the line of
sight (depth) stays GNSS's, and does not move the image. :func:`fuse` returns the position and
that across-the-line uncertainty, which is what :class:`flight.DroneState` shares and the
planner widens no-entry areas by. It falls back to GNSS alone (its wider uncertainty, hence a
wider margin) when the measurement is missing, older than ``max_age_s``, of another drone,
stamped in the future, or disagrees with GNSS by more than the gate (a misidentified drone);
:attr:`Estimate.reason` says which.

The runner's call each tick (it keeps a short history of its own fixes)::

    estimate = fuse(fix_now, fix_at(history, m.stamp) if m else None, m, camera, now, params)
    state = DroneState(..., position=estimate.position, sigma_h_m=estimate.sigma_h_m,
                       sigma_v_m=estimate.sigma_v_m)

**Peers that stopped talking.** A drone whose runner ended leaves its vehicle holding where its
GNSS says, so its truth wanders with its receiver's bias while its last state stands still.
The camera still films it: :func:`corrected_peer` moves such a peer (its state older than the
camera's latest measurement of it, holding: ARRIVED or HOLD) onto the measured ray at the
range it last shared, with the camera's uncertainty plus what a hovering vehicle can move over
the measurement's age (``FusionParams.hold_speed_mps``). The measurement must fall within
``gate_sigmas`` of where the peer can be: its shared sigma and its receiver's bias drift since
its state (the swarm's receivers are taken to be alike: ``FusionParams.receiver``).

All times are on one clock (the drones' and the edge server's, GNSS-disciplined).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from flight._state import CameraMeasurement, DroneState, Mode, Peer, Vec3
from flight.camera import Camera
from sitl.gnss import GnssErrorModel

Source = Literal["camera", "gnss"]


class FusionConfigError(ValueError):
    """Fusion parameters that cannot be used, naming the value and what is allowed."""


@dataclass(frozen=True, slots=True)
class GnssFix:
    """One GNSS position of the drone in the camera frame (m), its 1-sigma horizontal and
    vertical accuracy (m), and when it was measured (s)."""

    position: Vec3
    sigma_h_m: float
    sigma_v_m: float
    stamp: float


@dataclass(frozen=True, slots=True)
class FusionParams:
    """How the fusion trusts its inputs. :meth:`validate` says what is allowed."""

    max_age_s: float = 0.5
    """A measurement older than this (by the drone's clock) is not used: GNSS alone."""
    max_future_s: float = 0.05
    """A measurement stamped more than this ahead of the drone's clock is refused (clocks
    disagree): GNSS alone."""
    gate_sigmas: float = 5.0
    """A measurement whose ray passes farther from the GNSS fix than this many combined sigmas
    is taken for a misidentification: GNSS alone."""
    receiver: GnssErrorModel = GnssErrorModel(bias_sigma_h_m=1.0, bias_sigma_v_m=0.5)
    """What the drone knows of its receiver's error: how fast the bias drifts (its sigma and
    time constant) and the white noise of one fix."""
    hold_speed_mps: float = 0.3
    """1-sigma speed of a vehicle in its position hold (PX4 SIH in HOLD: velocity estimates up
    to 0.46 m/s, BENCHMARKS.md): how far a silent holding peer may have moved since the
    camera's frame of it (:func:`corrected_peer`)."""

    def validate(self) -> FusionParams:
        for name in ("max_age_s", "max_future_s", "gate_sigmas", "hold_speed_mps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                math.isfinite(v) and v > 0
            ):
                raise FusionConfigError(f"{name} must be a finite number > 0, got {v!r}")
        if not isinstance(self.receiver, GnssErrorModel):
            raise FusionConfigError(
                f"receiver must be a sitl.gnss.GnssErrorModel, got {self.receiver!r}"
            )
        return self


@dataclass(frozen=True, slots=True)
class Estimate:
    """The position to share, its 1-sigma error across the line of sight (horizontal,
    vertical; metres), which input made it, and why GNSS alone where it did."""

    position: Vec3
    sigma_h_m: float
    sigma_v_m: float
    source: Source
    reason: str = ""


def _gnss_only(fix: GnssFix, reason: str) -> Estimate:
    return Estimate(fix.position, fix.sigma_h_m, fix.sigma_v_m, "gnss", reason)


def bearing(camera: Camera, centre_px: tuple[float, float]) -> Vec3:
    """The direction (not normalised, y = 1) of the ray through pixel ``centre_px``
    (column, row), in the camera frame: the inverse of :meth:`Camera.to_pixels`."""
    intr = camera.intrinsics
    u = (centre_px[0] - intr.cx) / intr.fx_px
    v = (intr.cy - centre_px[1]) / intr.fy
    return (u, 1.0, v)


def fix_at(history: Sequence[GnssFix], stamp: float) -> GnssFix | None:
    """The drone's GNSS fix at ``stamp``, interpolated linearly between the two fixes of
    ``history`` (sorted by stamp) around it; None outside the history."""
    if not history or not (history[0].stamp <= stamp <= history[-1].stamp):
        return None
    k = bisect.bisect_left([f.stamp for f in history], stamp)
    after = history[k]
    if after.stamp == stamp or k == 0:
        return after
    before = history[k - 1]
    a = (stamp - before.stamp) / (after.stamp - before.stamp)
    p = tuple(b + a * (c - b) for b, c in zip(before.position, after.position, strict=True))
    return GnssFix(
        (p[0], p[1], p[2]),
        max(before.sigma_h_m, after.sigma_h_m),
        max(before.sigma_v_m, after.sigma_v_m),
        stamp,
    )


def fuse(
    fix: GnssFix,
    fix_at_frame: GnssFix | None,
    measurement: CameraMeasurement | None,
    camera: Camera,
    now: float,
    params: FusionParams = FusionParams(),
    drone_id: int | None = None,
) -> Estimate:
    """The position and uncertainty drone ``drone_id`` shares now (see the module docstring).

    ``fix`` is its latest GNSS fix, ``fix_at_frame`` its fix at the measurement's frame time
    (:func:`fix_at`), ``measurement`` the camera's latest measurement of it (or None), ``now``
    its clock. ``drone_id``, if given, must be the measurement's.
    """
    if measurement is None:
        return _gnss_only(fix, "no camera measurement")
    got = _correction(fix, fix_at_frame, measurement, camera, now, params, drone_id)
    if isinstance(got, str):
        return _gnss_only(fix, got)
    correction, sigma_cam = got
    assert fix_at_frame is not None
    position = (fix.position[0] + correction[0], fix.position[1] + correction[1],
                fix.position[2] + correction[2])  # fmt: skip
    rx = params.receiver
    drift_h, drift_v = rx.drift_sigma_m(max(fix.stamp - fix_at_frame.stamp, 0.0))
    sigma_h = math.sqrt(sigma_cam**2 + drift_h**2 + 2 * rx.noise_h_m**2)
    sigma_v = math.sqrt(sigma_cam**2 + drift_v**2 + 2 * rx.noise_v_m**2)
    return _camera_estimate(fix, position, sigma_h, sigma_v)


def fuse_recent(
    fix: GnssFix,
    sightings: Sequence[tuple[CameraMeasurement, GnssFix | None]],
    camera: Camera,
    now: float,
    params: FusionParams = FusionParams(),
    drone_id: int | None = None,
) -> Estimate:
    """Like :func:`fuse`, from every recent measurement of the drone at once: ``sightings``
    are (measurement, GNSS fix at its frame time) pairs, in any order.

    Each usable measurement (the tests of :func:`fuse`) says what the GNSS error across its
    ray was at its frame's time, off by the camera's noise. Those errors are one slowly
    wandering process (``params.receiver``'s bias, a Gauss-Markov process seen through the
    estimator's lag), so the best linear prediction of its value now from them (kriging, with
    that process's autocorrelation) averages the camera's noise over the frames and follows
    the bias's drift since the frame, where the latest measurement alone carries both in
    full. Its error variance is the shared sigma. One sighting gives :func:`fuse`'s position
    and, to first order, its sigma."""
    usable: list[tuple[Vec3, float, float]] = []  # (correction, camera sigma, frame age)
    reason = "no camera measurement"
    for m, then in sorted(sightings, key=lambda mt: -mt[0].stamp):
        got = _correction(fix, then, m, camera, now, params, drone_id)
        if isinstance(got, str):
            if not usable and reason == "no camera measurement":
                reason = got  # the newest one's
            continue
        assert then is not None
        usable.append((got[0], got[1], max(fix.stamp - then.stamp, 0.0)))
    if not usable:
        return _gnss_only(fix, reason)
    rx = params.receiver
    ages = np.array([u[2] for u in usable])
    cam_var = np.array([u[1] ** 2 for u in usable])
    corrections = np.array([u[0] for u in usable])  # (M, 3)
    lam_h, var_h = _krige(rx, rx.bias_sigma_h_m, ages, cam_var + rx.noise_h_m**2)
    lam_v, var_v = _krige(rx, rx.bias_sigma_v_m, ages, cam_var + rx.noise_v_m**2)
    # Camera frame: x across (horizontal), y along the line of sight, z up in the image.
    c = (float(lam_h @ corrections[:, 0]), float(lam_h @ corrections[:, 1]),
         float(lam_v @ corrections[:, 2]))  # fmt: skip
    position = (fix.position[0] + c[0], fix.position[1] + c[1], fix.position[2] + c[2])
    sigma_h = math.sqrt(var_h + rx.noise_h_m**2)  # the latest fix's own white noise on top
    sigma_v = math.sqrt(var_v + rx.noise_v_m**2)
    return _camera_estimate(fix, position, sigma_h, sigma_v)


def _krige(
    rx: GnssErrorModel, sigma_m: float, ages: npt.NDArray[np.float64],
    noise_var: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], float]:
    """Weights of the observations ``e(now - age_i) + n_i`` (``n_i``'s variance
    ``noise_var``) in the best linear prediction of ``e(now)``, and its error variance."""
    if sigma_m == 0:  # no bias on this axis: nothing the camera saw carries over to now
        return np.zeros_like(ages), 0.0
    var = sigma_m * sigma_m
    cov = var * rx.correlation(np.abs(ages[:, None] - ages[None, :]))
    cov[np.diag_indices_from(cov)] += noise_var
    r = var * rx.correlation(ages)
    lam = np.asarray(np.linalg.solve(cov, r), dtype=np.float64)
    return lam, max(float(var * rx.correlation(np.zeros(1))[0] - r @ lam), 0.0)


def _camera_estimate(fix: GnssFix, position: Vec3, sigma_h: float, sigma_v: float) -> Estimate:
    if sigma_h >= fix.sigma_h_m and sigma_v >= fix.sigma_v_m:
        return _gnss_only(fix, "the camera would not improve on GNSS")
    return Estimate(position, min(sigma_h, fix.sigma_h_m), min(sigma_v, fix.sigma_v_m), "camera")


def _too_old_or_early(
    measurement: CameraMeasurement, now: float, params: FusionParams, clock: str
) -> str:
    """Why the measurement is too old or stamped too far ahead of ``clock`` (``now``) to use;
    empty if neither."""
    age = now - measurement.stamp
    if age > params.max_age_s:
        return f"measurement {age:.2f} s old (max {params.max_age_s:g} s)"
    if age < -params.max_future_s:
        return f"measurement stamped {-age:.2f} s ahead of {clock} clock"
    return ""


def _camera_sigma_m(camera: Camera, measurement: CameraMeasurement, depth_m: float) -> float:
    """The camera's 1-sigma error across the line of sight at ``depth_m`` (y), in metres."""
    f_min = min(camera.intrinsics.fx_px, camera.intrinsics.fy)
    return measurement.sigma_px / f_min * depth_m


def _correction(
    fix: GnssFix,
    fix_at_frame: GnssFix | None,
    measurement: CameraMeasurement,
    camera: Camera,
    now: float,
    params: FusionParams,
    drone_id: int | None,
) -> tuple[Vec3, float] | str:
    """What the measurement says the GNSS error across its ray was at its frame's time (the
    point of the ray nearest the frame's fix, minus that fix) and the camera's 1-sigma error
    there (m); or why it cannot be used."""
    if drone_id is not None and measurement.drone_id != drone_id:
        return f"the measurement is of drone {measurement.drone_id}"
    stale = _too_old_or_early(measurement, now, params, "the drone's")
    if stale:
        return stale
    if fix_at_frame is None:
        return "no GNSS fix at the frame's time"
    d = bearing(camera, measurement.centre_px)
    q = fix_at_frame.position
    dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    s = (q[0] * d[0] + q[1] * d[1] + q[2] * d[2]) / dd  # along the ray: GNSS's depth
    if not s > 0:
        return "the GNSS fix lies behind the camera on the measured bearing"
    on_ray = (s * d[0], s * d[1], s * d[2])
    sigma_cam = _camera_sigma_m(camera, measurement, s)
    off = math.dist(on_ray, q)
    gate = params.gate_sigmas * math.hypot(
        max(fix_at_frame.sigma_h_m, fix_at_frame.sigma_v_m), sigma_cam
    )
    if off > gate:
        return f"the measurement is {off:.2f} m off the GNSS fix (gate {gate:.2f} m)"
    return (on_ray[0] - q[0], on_ray[1] - q[1], on_ray[2] - q[2]), sigma_cam


def corrected_peer(
    state: DroneState,
    measurement: CameraMeasurement | None,
    camera: Camera,
    now: float,
    params: FusionParams = FusionParams(),
) -> tuple[DroneState, str]:
    """A silent holding peer's ``state`` moved onto the camera's measured ray of it (see the
    module docstring), with the reason; ``state`` itself, and why, where the measurement
    cannot be used or would not improve on it. ``now`` is the receiver's clock (the wall
    clock, like the stamps)."""
    if measurement is None:
        return state, "no camera measurement"
    if measurement.drone_id != state.drone_id:
        return state, f"the measurement is of drone {measurement.drone_id}"
    if state.mode not in (Mode.ARRIVED, Mode.HOLD):
        return state, f"{state.mode.value}: not holding"
    if measurement.stamp <= state.stamp:
        return state, "its own state is newer"
    stale = _too_old_or_early(measurement, now, params, "the receiver's")
    if stale:
        return state, stale
    age = now - measurement.stamp
    d = bearing(camera, measurement.centre_px)
    q = state.position
    if not q[1] > 0:
        return state, "its state lies behind the camera"
    # At the range it shared (its image's size is the range's), not the ray's nearest point
    # to it: a peer that wandered far across the line of sight keeps its distance.
    s = math.hypot(*q) / math.hypot(*d)
    on_ray = (s * d[0], s * d[1], s * d[2])
    sigma_cam = _camera_sigma_m(camera, measurement, s)
    shared = max(state.sigma_h_m, state.sigma_v_m)
    drift = max(params.receiver.drift_sigma_m(measurement.stamp - state.stamp))
    off = math.dist(on_ray, q)
    gate = params.gate_sigmas * math.sqrt(shared**2 + drift**2 + sigma_cam**2)
    if off > gate:
        return state, f"the measurement is {off:.2f} m off its state (gate {gate:.2f} m)"
    sigma = math.hypot(sigma_cam, params.hold_speed_mps * max(age, 0.0))
    # Its state is as uncertain now as its sigma and the drift since it was shared.
    prior = math.hypot(shared, max(params.receiver.drift_sigma_m(max(now - state.stamp, 0.0))))
    if sigma >= prior:
        return state, "the camera would not improve on its state"
    return dataclasses.replace(
        state, position=on_ray, sigma_h_m=sigma, sigma_v_m=sigma
    ), "corrected by the camera"


def camera_corrected_peers(
    peers: Sequence[Peer],
    latest: Callable[[int], CameraMeasurement | None],
    camera: Camera,
    now: float,
    params: FusionParams = FusionParams(),
) -> tuple[list[Peer], list[int]]:
    """``peers`` with every silent holding one :func:`corrected_peer` by its latest
    measurement (``latest(drone_id)``), and the ids of those corrected."""
    out: list[Peer] = []
    corrected: list[int] = []
    for peer in peers:
        s = peer.state
        fixed, _ = corrected_peer(s, latest(s.drone_id), camera, now, params)
        if fixed is s:
            out.append(peer)
        else:
            out.append(dataclasses.replace(peer, state=fixed))
            corrected.append(s.drone_id)
    return out, corrected
