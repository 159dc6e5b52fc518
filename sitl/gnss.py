"""A GNSS position error model: a slowly wandering bias per axis plus white noise (pure).

A consumer receiver with a barometer is off by about a metre, and the error drifts over tens of
seconds rather than jumping from one fix to the next. The model, per axis, is a first-order
Gauss-Markov process (an Ornstein-Uhlenbeck process sampled exactly)::

    b[k+1] = phi * b[k] + sigma * sqrt(1 - phi**2) * n[k],   phi = exp(-dt / tau)

stationary with standard deviation ``sigma`` and correlation time ``tau``, plus white noise of
standard deviation ``noise`` on each fix.

At short time scales this process is rough: over 50 ms a bias of 1 m with tau = 60 s moves by
4 cm per axis (0.8 m/s of apparent velocity), which no flight controller's position estimate
does, as its estimator blends GNSS with the IMU. ``smoothing_s`` models that estimator: the
error it reports follows the receiver's with a first-order lag of this time constant (0: the raw
receiver). The slow wander (what matters for the image) is kept: the variance shrinks by
``tau / (tau + smoothing)`` only. The two horizontal axes share ``bias_sigma_h_m`` and
``noise_h_m``, the vertical axis has its own (``bias_sigma_v_m``, ``noise_v_m``); all three
share ``bias_tau_s``. Each drone has its own independent bias; the initial bias is drawn from the
stationary distribution (the receiver has been on for a while).

Errors are given as (horizontal, horizontal, vertical): east-north-up, or the camera frame
(x, y, z) of a level camera; :func:`to_camera_frame` turns them for a camera pitched up.

This module imports nothing of the project (only ``math`` and ``numpy``): it lives in ``sitl``,
below ``flight``, so that the stand-in vehicle's biased estimate, the swarm simulator
(``flight.sim``) and the runner's receiver model (``flight.estimate``) share one model.
Randomness comes from the caller's ``numpy.random.Generator``: the same generator state gives
the same errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

DEFAULT_TAU_S = 60.0
"""Default correlation time of the bias (s): a consumer receiver's error wanders over minutes."""


class GnssModelError(ValueError):
    """GNSS error parameters that cannot be used, naming the value and what is allowed."""


def _check(name: str, value: object, *, positive: bool = False, unit: str = "m") -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value < 0
        or (positive and value == 0)
    ):
        allowed = "> 0" if positive else ">= 0"
        raise GnssModelError(f"{name} must be a finite number {allowed} ({unit}), got {value!r}")
    return float(value)


@dataclass(frozen=True, slots=True)
class GnssErrorModel:
    """Sigma and time constant of the bias, and the white noise, horizontal and vertical apart.

    All zero (the default) is a perfect receiver: :attr:`enabled` is False and every error is 0.
    """

    bias_sigma_h_m: float = 0.0
    bias_sigma_v_m: float = 0.0
    bias_tau_s: float = DEFAULT_TAU_S
    noise_h_m: float = 0.0
    noise_v_m: float = 0.0
    smoothing_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("bias_sigma_h_m", "bias_sigma_v_m", "noise_h_m", "noise_v_m"):
            _check(name, getattr(self, name))
        _check("bias_tau_s", self.bias_tau_s, positive=True, unit="s")
        _check("smoothing_s", self.smoothing_s, unit="s")
        if self.smoothing_s > self.bias_tau_s / 2:
            raise GnssModelError(
                f"smoothing_s ({self.smoothing_s} s) must be at most half of bias_tau_s "
                f"({self.bias_tau_s} s): the estimator follows the receiver faster than its bias"
            )

    @classmethod
    def from_bias(
        cls,
        sigma_h_m: float,
        sigma_v_m: float | None = None,
        tau_s: float = DEFAULT_TAU_S,
        noise_h_m: float = 0.0,
        noise_v_m: float | None = None,
        smoothing_s: float = 0.0,
    ) -> GnssErrorModel:
        """The model of ``flight simulate --gnss-bias SIGMA_M``: the vertical bias defaults to
        half the horizontal one (a receiver with a barometer), the time constant to 60 s, the
        vertical noise to half the horizontal noise."""
        return cls(
            bias_sigma_h_m=sigma_h_m,
            bias_sigma_v_m=sigma_h_m / 2 if sigma_v_m is None else sigma_v_m,
            bias_tau_s=tau_s,
            noise_h_m=noise_h_m,
            noise_v_m=noise_h_m / 2 if noise_v_m is None else noise_v_m,
            smoothing_s=smoothing_s,
        )

    @property
    def enabled(self) -> bool:
        sigmas = (self.bias_sigma_h_m, self.bias_sigma_v_m, self.noise_h_m, self.noise_v_m)
        return any(v > 0 for v in sigmas)

    @property
    def _smoothed(self) -> float:
        """The factor by which the smoothing shrinks the bias's standard deviation."""
        return math.sqrt(self.bias_tau_s / (self.bias_tau_s + self.smoothing_s))

    @property
    def sigma_h_m(self) -> float:
        """The 1-sigma horizontal error of one fix, per axis (what a receiver reports as its
        horizontal accuracy): bias and noise together."""
        return math.hypot(self.bias_sigma_h_m * self._smoothed, self.noise_h_m)

    @property
    def sigma_v_m(self) -> float:
        """The 1-sigma vertical error of one fix."""
        return math.hypot(self.bias_sigma_v_m * self._smoothed, self.noise_v_m)

    def _bias_sigmas(self) -> FloatArray:
        h, v = self.bias_sigma_h_m, self.bias_sigma_v_m
        return np.array([h, h, v], dtype=np.float64)

    def _noise_sigmas(self) -> FloatArray:
        h, v = self.noise_h_m, self.noise_v_m
        return np.array([h, h, v], dtype=np.float64)

    def initial_bias(self, rng: np.random.Generator, n: int) -> FloatArray:
        """The state (n, 2, 3) of ``n`` receivers that have been running for a while: row 0
        the receiver's bias (stationary), row 1 what the estimator reports (started on it)."""
        b = rng.standard_normal((n, 3)) * self._bias_sigmas()
        return np.asarray(np.stack([b, b], axis=1), dtype=np.float64)

    def step_bias(self, bias: FloatArray, dt_s: float, rng: np.random.Generator) -> FloatArray:
        """The state ``dt_s`` seconds later: the bias by the exact discretisation of the
        Gauss-Markov process, the estimator's error lagging it by ``smoothing_s``."""
        _check("dt_s", dt_s, unit="s")
        phi = math.exp(-dt_s / self.bias_tau_s)
        drive = self._bias_sigmas() * math.sqrt(max(1.0 - phi * phi, 0.0))
        b = phi * bias[:, 0] + rng.standard_normal(bias[:, 0].shape) * drive
        if self.smoothing_s > 0:
            e = bias[:, 1] + (1.0 - math.exp(-dt_s / self.smoothing_s)) * (b - bias[:, 1])
        else:
            e = b
        return np.asarray(np.stack([b, e], axis=1), dtype=np.float64)

    def fix_error(self, bias: FloatArray, rng: np.random.Generator) -> FloatArray:
        """The error (n, 3) of one reported position of each receiver: the (smoothed) bias plus
        white noise."""
        e = bias[:, 1]
        if self.noise_h_m == 0 and self.noise_v_m == 0:
            return np.array(e, dtype=np.float64)
        return np.asarray(e + rng.standard_normal(e.shape) * self._noise_sigmas(), dtype=np.float64)

    def drift_sigma_m(self, dt_s: float) -> tuple[float, float]:
        """How far (1 sigma; horizontal, vertical) one receiver's reported error wanders in
        ``dt_s``, the standard deviation of ``e(t + dt) - e(t)``: ``sqrt(2 (R(0) - R(dt)))``
        with the autocorrelation ``R`` of the (smoothed) Gauss-Markov process,
        ``R(d) = sigma^2 (tau e^(-d/tau) - s e^(-d/s)) tau / (tau^2 - s^2)``."""
        _check("dt_s", dt_s, unit="s")
        tau, s = self.bias_tau_s, self.smoothing_s

        def corr(d: float) -> float:
            if s == 0:
                return math.exp(-d / tau)
            return (tau * math.exp(-d / tau) - s * math.exp(-d / s)) * tau / (tau * tau - s * s)

        f = math.sqrt(max(2.0 * (corr(0.0) - corr(dt_s)), 0.0))
        return self.bias_sigma_h_m * f, self.bias_sigma_v_m * f

    def correlation(self, lag_s: FloatArray) -> FloatArray:
        """``R(lag) / sigma^2`` of the reported (smoothed) bias for lags >= 0 (s), as in
        :meth:`drift_sigma_m`; at lag 0 the variance factor ``tau / (tau + s)``."""
        tau, s = self.bias_tau_s, self.smoothing_s
        d = np.asarray(lag_s, dtype=np.float64)
        if s == 0:
            return np.asarray(np.exp(-d / tau), dtype=np.float64)
        return np.asarray(
            (tau * np.exp(-d / tau) - s * np.exp(-d / s)) * tau / (tau * tau - s * s),
            dtype=np.float64,
        )


def to_camera_frame(error: FloatArray, pitch_deg: float) -> FloatArray:
    """Errors (..., 3) given as (right, forward, up) turned into the camera frame of a camera
    pitched up by ``pitch_deg`` (x right, y along the optical axis, z up in the image). A level
    camera (pitch 0) leaves them as they are; the camera's yaw does not matter, as the
    horizontal error is the same in every direction."""
    e = np.asarray(error, dtype=np.float64)
    if pitch_deg == 0:
        return e
    p = math.radians(pitch_deg)
    c, s = math.cos(p), math.sin(p)
    out = np.empty_like(e)
    out[..., 0] = e[..., 0]
    out[..., 1] = e[..., 1] * c + e[..., 2] * s
    out[..., 2] = -e[..., 1] * s + e[..., 2] * c
    return out


class GnssErrorProcess:
    """The error of ``n`` receivers over time, for a simulator that steps a clock.

    >>> gnss = GnssErrorProcess(GnssErrorModel.from_bias(1.0), n=1, seed=7)
    >>> e = gnss.advance(0.05)   # (1, 3): the error of the fix 0.05 s later

    Holds only its receivers' state and its generator; the clock is the caller's.
    """

    def __init__(self, model: GnssErrorModel, n: int = 1, seed: int | None = None,
                 rng: np.random.Generator | None = None) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise GnssModelError(f"n (receivers) must be a whole number >= 1, got {n!r}")
        self.model = model
        self.rng = rng if rng is not None else np.random.default_rng(seed)
        self.bias = model.initial_bias(self.rng, n)

    def advance(self, dt_s: float) -> FloatArray:
        """Step the biases by ``dt_s`` and return each receiver's fix error (n, 3)."""
        if dt_s > 0:
            self.bias = self.model.step_bias(self.bias, dt_s, self.rng)
        return self.model.fix_error(self.bias, self.rng)
