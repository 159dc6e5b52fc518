"""The fusion of GNSS and the camera's measurement: the bearing from the image, the depth from
GNSS, a smaller uncertainty, and GNSS alone (wider) whenever the measurement cannot be used."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight._state import CameraMeasurement, DroneState, Mode, Peer
from flight.camera import Camera
from flight.estimate import (
    FusionConfigError,
    FusionParams,
    GnssFix,
    bearing,
    camera_corrected_peers,
    corrected_peer,
    fix_at,
    fuse,
    fuse_recent,
)
from flight.scenario import Scenario
from sitl.gnss import GnssErrorModel

CAM = Camera.simulation()
P = FusionParams()


def measure(
    p: np.ndarray,
    stamp: float,
    sigma_px: float = 1.0,
    noise: tuple[float, float] = (0, 0),
    drone_id: int = 1,
) -> CameraMeasurement:
    centre = CAM.to_pixels(CAM.normalised(p))
    return CameraMeasurement(
        drone_id,
        "cam0",
        7,
        stamp,
        (float(centre[0] + noise[0]), float(centre[1] + noise[1])),
        (20.0, 20.0),
        sigma_px,
    )


def fix(p: np.ndarray, stamp: float, sigma_h: float = 1.0, sigma_v: float = 0.5) -> GnssFix:
    return GnssFix((float(p[0]), float(p[1]), float(p[2])), sigma_h, sigma_v, stamp)


def across(error: np.ndarray, p: np.ndarray) -> float:
    """The error's part across the line of sight to p."""
    los = p / np.linalg.norm(p)
    return float(np.linalg.norm(error - (error @ los) * los))


coord = st.floats(-4, 4)
depth = st.floats(5, 30)
bias = st.floats(-2, 2)


@settings(max_examples=200, deadline=None)
@given(coord, depth, coord, bias, bias, st.floats(-1, 1), st.floats(-0.5, 0.5), st.floats(0, 0.4))
def test_an_exact_measurement_removes_the_bias_across_the_line_of_sight(
    x: float, y: float, z: float, bx: float, by: float, bz: float, vx: float, age: float
) -> None:
    then = np.array([x, y, z])
    now = then + np.array([vx, 0.3, -vx]) * age  # the drone moved since the frame
    b = np.array([bx, by, bz])  # the same bias at both fixes (it drifts slowly)
    est = fuse(fix(now + b, 10.0 + age), fix(then + b, 10.0), measure(then, 10.0), CAM, 10.0 + age)
    assert est.source == "camera"
    err = np.array(est.position) - now
    assert across(err, then) < 1e-9 + 1e-6 * np.linalg.norm(b)
    # the depth is GNSS's: the error left lies along the line of sight
    assert np.linalg.norm(err) <= np.linalg.norm(b) + 1e-9


def test_the_image_position_of_the_corrected_fix_is_the_measured_one() -> None:
    p = np.array([1.0, 9.0, 2.5])
    m = measure(p, 5.0, noise=(3.0, -2.0))
    est = fuse(fix(p + [0.8, -0.6, 0.3], 5.0), fix(p + [0.8, -0.6, 0.3], 5.0), m, CAM, 5.0)
    assert np.allclose(
        CAM.to_pixels(CAM.normalised(np.array(est.position))), m.centre_px, atol=1e-9
    )


def test_the_depth_comes_from_gnss() -> None:
    p = np.array([1.0, 9.0, 2.5])
    los = p / np.linalg.norm(p)
    m = measure(p, 5.0)
    near = fuse(fix(p - 0.7 * los, 5.0), fix(p - 0.7 * los, 5.0), m, CAM, 5.0)
    far = fuse(fix(p + 0.7 * los, 5.0), fix(p + 0.7 * los, 5.0), m, CAM, 5.0)
    assert np.linalg.norm(far.position) - np.linalg.norm(near.position) == pytest.approx(1.4)


def test_the_shared_uncertainty_is_the_camera_s_and_much_smaller_than_gnss() -> None:
    p = np.array([0.0, 10.0, 3.0])
    est = fuse(fix(p, 1.0), fix(p, 1.0), measure(p, 1.0, sigma_px=2.0), CAM, 1.0)
    cam_m = 2.0 / CAM.intrinsics.fx_px * 10.0  # 2 px at 10 m
    assert est.sigma_h_m == pytest.approx(cam_m, rel=1e-6)
    assert est.sigma_h_m < 0.05 < 1.0
    # an older measurement is less certain: the bias drifted since
    older = fuse(fix(p, 1.4), fix(p, 1.0), measure(p, 1.0, sigma_px=2.0), CAM, 1.4)
    assert est.sigma_h_m < older.sigma_h_m < 1.0


def test_with_pixel_noise_the_error_matches_the_uncertainty_it_claims() -> None:
    rng = np.random.default_rng(1)
    p = np.array([1.5, 8.0, 2.0])
    errors, sigmas = [], []
    for _ in range(2000):
        b = rng.normal(0, [1.0, 1.0, 0.5])
        noise = rng.normal(0, 1.5, 2)
        est = fuse(fix(p + b, 0.0), fix(p + b, 0.0), measure(p, 0.0, 1.5, tuple(noise)), CAM, 0.0)
        errors.append(across(np.array(est.position) - p, p))
        sigmas.append(est.sigma_h_m)
    # the across error is 2-D: its RMS is sqrt(2) sigma per axis
    rms = math.sqrt(np.mean(np.square(errors)) / 2)
    assert rms == pytest.approx(np.mean(sigmas), rel=0.15)
    assert max(errors) < 5 * math.sqrt(2) * max(sigmas)


@pytest.mark.parametrize(
    ("case", "words"),
    [
        ("missing", "no camera measurement"),
        ("old", "measurement 0.80 s old (max 0.5 s)"),
        ("future", "stamped 0.30 s ahead"),
        ("other drone", "the measurement is of drone 2"),
        ("no fix then", "no GNSS fix at the frame's time"),
        ("misidentified", "m off the GNSS fix (gate"),
        ("behind", "behind the camera"),
    ],
)
def test_gnss_alone_with_its_wider_margin_when_the_measurement_cannot_be_used(
    case: str, words: str
) -> None:
    p = np.array([1.0, 9.0, 2.5])
    now_fix, then_fix = fix(p, 10.0), fix(p, 10.0)
    m: CameraMeasurement | None = measure(p, 10.0)
    now = 10.0
    if case == "missing":
        m = None
    elif case == "old":
        now = 10.8
    elif case == "future":
        now = 9.7
    elif case == "other drone":
        m = measure(p, 10.0, drone_id=2)
    elif case == "no fix then":
        then_fix = None  # type: ignore[assignment]
    elif case == "misidentified":
        m = measure(p + [9.0, 0.0, 0.0], 10.0)  # another drone's image, 9 m away
    elif case == "behind":
        then_fix = fix(np.array([-1.0, -9.0, -2.5]), 10.0)
    est = fuse(now_fix, then_fix, m, CAM, now, P, drone_id=1)
    assert est.source == "gnss" and words in est.reason
    assert est.position == now_fix.position
    assert (est.sigma_h_m, est.sigma_v_m) == (1.0, 0.5)


def test_a_receiver_better_than_the_camera_is_kept() -> None:
    p = np.array([0.0, 30.0, 3.0])  # far: 5 px is 0.27 m
    est = fuse(fix(p, 0.0, 0.02, 0.02), fix(p, 0.0, 0.02, 0.02), measure(p, 0.0, 5.0), CAM, 0.0)
    assert est.source == "gnss" and "would not improve" in est.reason


def test_the_bearing_is_the_inverse_of_the_projection() -> None:
    p = np.array([2.0, 8.0, -1.0])
    d = bearing(CAM, tuple(CAM.to_pixels(CAM.normalised(p))))
    assert np.allclose(np.array(d) * 8.0, p)


def test_the_fix_at_a_frame_time_is_interpolated_from_the_history() -> None:
    history = [fix(np.array([0.0, 8.0, 3.0]) + [0.1 * k, 0, 0], 0.05 * k) for k in range(10)]
    mid = fix_at(history, 0.125)
    assert mid is not None and mid.position[0] == pytest.approx(0.25)
    assert fix_at(history, 0.1) == history[2]
    assert fix_at(history, -0.01) is None and fix_at(history, 0.5) is None
    assert fix_at([], 0.0) is None


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"max_age_s": 0.0}, "max_age_s must be a finite number > 0, got 0.0"),
        ({"gate_sigmas": math.nan}, "gate_sigmas must be a finite number > 0, got nan"),
        ({"receiver": 1.0}, "receiver must be a sitl.gnss.GnssErrorModel"),
        ({"hold_speed_mps": -0.1}, "hold_speed_mps must be a finite number > 0, got -0.1"),
    ],
)
def test_bad_fusion_parameters_are_refused_naming_the_value(
    change: dict[str, object], words: str
) -> None:
    with pytest.raises(FusionConfigError, match=words.replace("(", r"\(").replace(")", r"\)")):
        dataclasses.replace(P, **change).validate()  # type: ignore[arg-type]


# -- several frames at once (fuse_recent) ------------------------------------------------------


def _hover_under_drifting_gnss(
    steps: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, FusionParams]:
    """A drone hovering at P_HOVER under the simulator's receiver (1 m, 60 s, the estimator's
    1 s lag), 20 Hz: the reported errors (steps, 3) in the camera frame, the camera's pixel
    noise (steps, 2; 1 px) and the fusion parameters that know that receiver."""
    model = Scenario().sim.__class__(gnss_bias_h_m=1.0).gnss()
    rng = np.random.default_rng(seed)
    state = model.initial_bias(rng, 1)
    errors = np.empty((steps, 3))
    for i in range(steps):
        errors[i] = model.fix_error(state, rng)[0]
        state = model.step_bias(state, 0.05, rng)
    return errors, rng.normal(0, 1.0, (steps, 2)), FusionParams(receiver=model).validate()


P_HOVER = np.array([1.0, 9.0, 2.0])


def test_several_frames_average_the_camera_s_noise_and_claim_what_they_achieve() -> None:
    # Frames every 0.05 s arriving 0.1 s late; at each instant fuse (the latest alone) and
    # fuse_recent (the latest 10) against the same GNSS and the same measurements.
    errors, noise, params = _hover_under_drifting_gnss(6000, seed=3)
    latest_err, recent_err, latest_sig, recent_sig = [], [], [], []
    for i in range(40, len(errors), 7):
        now = i * 0.05
        here = fix(P_HOVER + errors[i], now)
        frames = range(i - 2 - 9, i - 1)  # frame j is taken at j * 0.05, known 2 steps later
        sightings = [
            (measure(P_HOVER, j * 0.05, 1.0, tuple(noise[j])), fix(P_HOVER + errors[j], j * 0.05))
            for j in frames
        ]
        one = fuse(here, sightings[-1][1], sightings[-1][0], CAM, now, params, drone_id=1)
        many = fuse_recent(here, sightings, CAM, now, params, drone_id=1)
        assert one.source == many.source == "camera"
        latest_err.append(across(np.array(one.position) - P_HOVER, P_HOVER))
        recent_err.append(across(np.array(many.position) - P_HOVER, P_HOVER))
        latest_sig.append(one.sigma_h_m)
        recent_sig.append(many.sigma_h_m)
    rms_latest = math.sqrt(np.mean(np.square(latest_err)) / 2)  # per axis (2-D across error)
    rms_recent = math.sqrt(np.mean(np.square(recent_err)) / 2)
    assert rms_recent < 0.85 * rms_latest
    assert rms_recent == pytest.approx(np.mean(recent_sig), rel=0.2)
    assert np.mean(recent_sig) < 0.85 * np.mean(latest_sig)


def test_one_sighting_gives_what_fuse_gives() -> None:
    b = np.array([0.7, -0.4, 0.3])
    m = measure(P_HOVER, 10.0, 1.0, (0.6, -0.3))
    one = fuse(fix(P_HOVER + b, 10.1), fix(P_HOVER + b, 10.0), m, CAM, 10.1)
    same = fuse_recent(fix(P_HOVER + b, 10.1), [(m, fix(P_HOVER + b, 10.0))], CAM, 10.1)
    assert same.source == "camera"
    # The prediction shrinks the measured correction toward the bias's mean (0) by the
    # drift's share of its variance: millimetres, far inside the sigma either claims.
    assert math.dist(same.position, one.position) < 0.05 * one.sigma_h_m
    assert same.sigma_h_m == pytest.approx(one.sigma_h_m, rel=0.05)


def test_sightings_that_cannot_be_used_are_left_out_and_none_falls_back_to_gnss() -> None:
    b = np.array([0.7, -0.4, 0.3])
    now_fix = fix(P_HOVER + b, 10.0)
    good = (measure(P_HOVER, 9.9), fix(P_HOVER + b, 9.9))
    old = (measure(P_HOVER + [0.3, 0, 0], 9.2), fix(P_HOVER + b, 9.2))  # 0.8 s: too old
    other = (measure(P_HOVER + [0.3, 0, 0], 9.95, drone_id=2), fix(P_HOVER + b, 9.95))
    est = fuse_recent(now_fix, [old, good, other], CAM, 10.0, P, drone_id=1)
    alone = fuse_recent(now_fix, [good], CAM, 10.0, P, drone_id=1)
    assert est.source == "camera" and est.position == alone.position
    gnss = fuse_recent(now_fix, [old, other], CAM, 10.0, P, drone_id=1)
    assert gnss.source == "gnss" and "of drone 2" in gnss.reason  # the newest one's reason
    assert gnss.position == now_fix.position and (gnss.sigma_h_m, gnss.sigma_v_m) == (1.0, 0.5)
    none = fuse_recent(now_fix, [], CAM, 10.0, P, drone_id=1)
    assert none.source == "gnss" and none.reason == "no camera measurement"


def test_the_receiver_s_correlation_gives_its_drift() -> None:
    model = GnssErrorModel(bias_sigma_h_m=1.0, bias_sigma_v_m=0.5)
    for lag in (0.05, 0.3, 2.0, 30.0):
        c = model.correlation(np.array([0.0, lag]))
        assert math.sqrt(2 * (c[0] - c[1])) == pytest.approx(model.drift_sigma_m(lag)[0])


# -- silent holding peers (corrected_peer) -----------------------------------------------------


def _ended(p: np.ndarray, stamp: float, sigma: float = 1.0, mode: Mode = Mode.ARRIVED,
           drone_id: int = 2) -> DroneState:  # fmt: skip
    pos = (float(p[0]), float(p[1]), float(p[2]))
    return DroneState(drone_id, 40, stamp, pos, (0.0, 0.0, 0.0), pos, mode, online=False,
                      sigma_h_m=sigma, sigma_v_m=sigma / 2)  # fmt: skip


def _image_gap_px(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.hypot(*(CAM.to_pixels(CAM.normalised(a)) - CAM.to_pixels(CAM.normalised(b)))))


def test_a_silent_holding_peer_is_put_where_the_camera_sees_it_at_the_range_it_shared() -> None:
    # Its runner ended 30 s ago at `said`; its vehicle's hold followed its GNSS's bias 0.8 m
    # across the line of sight: the camera sees it at `truth`.
    said = np.array([0.5, 6.0, 2.5])
    truth = said + [0.8, 0.0, -0.3]
    state = _ended(said, 100.0)
    fixed, why = corrected_peer(state, measure(truth, 130.0, drone_id=2), CAM, 130.1, P)
    assert why == "corrected by the camera"
    q = np.array(fixed.position)
    assert _image_gap_px(q, truth) < 0.01  # on the measured ray
    assert _image_gap_px(np.array(state.position), truth) > 50  # where its state said: far off
    assert np.linalg.norm(q) == pytest.approx(np.linalg.norm(said))  # the range it shared
    # The camera's 1 px at 6 m (1 cm) and 0.1 s of a hovering vehicle's sway, not GNSS's metre.
    assert fixed.sigma_h_m == fixed.sigma_v_m
    assert fixed.sigma_h_m == pytest.approx(math.hypot(6.0 / CAM.intrinsics.fy, 0.03), rel=0.05)
    assert (fixed.drone_id, fixed.mode, fixed.online, fixed.destination) == (
        state.drone_id, state.mode, state.online, state.destination)  # fmt: skip


@pytest.mark.parametrize(
    ("case", "words"),
    [
        ("missing", "no camera measurement"),
        ("other drone", "of drone 3"),
        ("flying", "not holding"),
        ("own state newer", "its own state is newer"),
        ("old", "s old"),
        ("future", "ahead of the receiver's clock"),
        ("misidentified", "off its state"),
        ("behind", "behind the camera"),
        ("no better", "would not improve"),
    ],
)
def test_a_peer_is_kept_as_it_said_when_the_measurement_cannot_be_used(
    case: str, words: str
) -> None:
    said = np.array([0.5, 6.0, 2.5])
    truth = said + [0.4, 0.0, 0.0]
    state = _ended(said, 100.0)
    m: CameraMeasurement | None = measure(truth, 130.0, drone_id=2)
    now = 130.1
    if case == "missing":
        m = None
    elif case == "other drone":
        m = measure(truth, 130.0, drone_id=3)
    elif case == "flying":
        state = dataclasses.replace(state, mode=Mode.CRUISE)
    elif case == "own state newer":
        state = dataclasses.replace(state, stamp=130.05)
    elif case == "old":
        now = 131.0
    elif case == "future":
        now = 129.8
    elif case == "misidentified":
        # Another drone's image, 4 m off one that shared 0.2 m of sigma 5 s ago: farther than
        # its GNSS can have wandered since (0.4 m, 1 sigma).
        state = _ended(said, 125.0, sigma=0.2)
        m = measure(said + [4.0, 0.0, 0.0], 130.0, drone_id=2)
    elif case == "behind":
        state = _ended(np.array([0.5, -1.0, 2.5]), 100.0)
    elif case == "no better":
        # A state of 1 cm shared 0.1 s before a frame with 20 px of noise (10 cm at 6 m).
        state = _ended(said, 129.9, sigma=0.01)
        m = measure(said, 130.0, sigma_px=20.0, drone_id=2)
    fixed, why = corrected_peer(state, m, CAM, now, P)
    assert fixed is state
    assert words in why, why


def test_only_silent_holding_peers_are_corrected_in_a_swarm() -> None:
    said = np.array([0.5, 6.0, 2.5])
    ended = Peer(_ended(said, 100.0), 30.0)
    hovering = Peer(_ended(said + [3, 4, 0], 100.0, mode=Mode.HOLD, drone_id=3), 30.0)
    flying = Peer(_ended(said + [-3, 4, 0], 100.0, mode=Mode.CRUISE, drone_id=4), 30.0)
    seen = {i: measure(np.array(p.state.position) + [0.3, 0, 0], 130.0, drone_id=i)
            for i, p in ((2, ended), (3, hovering), (4, flying))}  # fmt: skip
    out, corrected = camera_corrected_peers([ended, hovering, flying], seen.get, CAM, 130.1, P)
    assert corrected == [2, 3]
    assert out[2] is flying
    assert [p.age_s for p in out] == [30.0, 30.0, 30.0]
    assert out[0].state.position != ended.state.position
