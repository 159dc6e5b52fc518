"""The GNSS error model: a Gauss-Markov bias with the sigma and time constant asked for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.gnss import GnssErrorModel, GnssErrorProcess, GnssModelError, to_camera_frame


def _series(model: GnssErrorModel, n: int, steps: int, dt: float, seed: int = 0) -> np.ndarray:
    gnss = GnssErrorProcess(model, n=n, seed=seed)
    out = np.empty((steps, n, 3))
    for k in range(steps):
        out[k] = gnss.advance(dt)
    return out


def test_the_bias_has_the_asked_sigma_per_axis_horizontal_and_vertical_apart() -> None:
    model = GnssErrorModel.from_bias(1.0)  # vertical: half
    assert model.bias_sigma_v_m == 0.5 and model.bias_tau_s == 60.0
    e = _series(model, n=2000, steps=20, dt=5.0)
    std = e.reshape(-1, 3).std(axis=0)
    assert std[0] == pytest.approx(1.0, rel=0.03)
    assert std[1] == pytest.approx(1.0, rel=0.03)
    assert std[2] == pytest.approx(0.5, rel=0.03)


def test_the_bias_wanders_slowly_with_the_asked_time_constant() -> None:
    model = GnssErrorModel.from_bias(1.0, tau_s=20.0)
    e = _series(model, n=3000, steps=41, dt=0.5)[..., 0]  # x, 20 s
    corr_tau = np.corrcoef(e[0], e[40])[0, 1]  # lag 20 s = tau
    corr_step = np.corrcoef(e[0], e[1])[0, 1]  # lag 0.5 s
    assert corr_tau == pytest.approx(math.exp(-1), abs=0.05)
    assert corr_step > 0.97  # not white noise: a fix is close to the one before
    # and the drift the fusion assumes is the one the process makes
    drift = (e[1] - e[0]).std()
    assert drift == pytest.approx(model.drift_sigma_m(0.5)[0], rel=0.05)


def test_the_estimator_smooths_the_short_term_roughness_and_keeps_the_wander() -> None:
    raw = GnssErrorModel.from_bias(1.0)
    smooth = GnssErrorModel.from_bias(1.0, smoothing_s=1.0)
    e_raw = _series(raw, n=2000, steps=401, dt=0.05, seed=3)[..., 0]
    e_smooth = _series(smooth, n=2000, steps=401, dt=0.05, seed=3)[..., 0]
    step_raw = (e_raw[301] - e_raw[300]).std()
    step_smooth = (e_smooth[301] - e_smooth[300]).std()
    assert step_raw == pytest.approx(raw.drift_sigma_m(0.05)[0], rel=0.06)  # about 4 cm
    assert step_smooth == pytest.approx(smooth.drift_sigma_m(0.05)[0], rel=0.06)
    assert step_smooth < step_raw / 5  # 6 mm against 41 mm
    # over 20 s both wander alike
    wander_raw = (e_raw[400] - e_raw[0]).std()
    wander_smooth = (e_smooth[400] - e_smooth[0]).std()
    assert wander_smooth == pytest.approx(wander_raw, rel=0.08)
    assert wander_smooth == pytest.approx(smooth.drift_sigma_m(20.0)[0], rel=0.06)
    assert e_smooth[-1].std() == pytest.approx(smooth.sigma_h_m, rel=0.05)
    with pytest.raises(GnssModelError, match="smoothing_s .* must be at most half"):
        GnssErrorModel.from_bias(1.0, tau_s=10.0, smoothing_s=6.0)


def test_white_noise_adds_to_the_bias_and_to_the_reported_sigma() -> None:
    model = GnssErrorModel(bias_sigma_h_m=0.0, noise_h_m=0.3, noise_v_m=0.1)
    e = _series(model, n=1000, steps=10, dt=0.05)
    assert np.corrcoef(e[0, :, 0], e[1, :, 0])[0, 1] == pytest.approx(0.0, abs=0.1)
    assert e[..., 0].std() == pytest.approx(0.3, rel=0.05)
    assert GnssErrorModel(1.0, 0.5, 60.0, 0.3, 0.1).sigma_h_m == pytest.approx(math.hypot(1, 0.3))


def test_a_perfect_receiver_has_no_error() -> None:
    model = GnssErrorModel()
    assert not model.enabled
    assert not _series(model, n=3, steps=5, dt=0.1).any()


def test_the_same_seed_gives_the_same_errors() -> None:
    model = GnssErrorModel.from_bias(1.0, noise_h_m=0.1)
    assert np.array_equal(_series(model, 4, 30, 0.05, seed=5), _series(model, 4, 30, 0.05, seed=5))
    assert not np.array_equal(_series(model, 4, 30, 0.05, 5), _series(model, 4, 30, 0.05, 6))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"bias_sigma_h_m": -1.0}, "bias_sigma_h_m must be a finite number >= 0"),
        ({"bias_sigma_v_m": math.nan}, "bias_sigma_v_m must be a finite number >= 0"),
        ({"bias_tau_s": 0.0}, "bias_tau_s must be a finite number > 0"),
        ({"noise_h_m": True}, "noise_h_m must be a finite number >= 0"),
    ],
)
def test_bad_parameters_are_refused_naming_the_value(
    kwargs: dict[str, float], message: str
) -> None:
    with pytest.raises(GnssModelError, match=message):
        GnssErrorModel(**kwargs)


def test_errors_turn_with_the_camera_pitch_and_not_when_level() -> None:
    e = np.array([[0.3, 1.0, 0.5]])
    assert np.array_equal(to_camera_frame(e, 0.0), e)
    t = to_camera_frame(e, 30.0)
    assert np.linalg.norm(t) == pytest.approx(np.linalg.norm(e))
    # a purely vertical error, seen from a camera pitched up 30 degrees, has a forward part
    up = to_camera_frame(np.array([0.0, 0.0, 1.0]), 30.0)
    assert up[1] == pytest.approx(0.5) and up[2] == pytest.approx(math.sqrt(3) / 2)
