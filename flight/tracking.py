"""Fly the planner's velocities on a vehicle whose velocity estimate is biased.

A vehicle in offboard velocity control regulates its *estimated* velocity to the setpoint. On
PX4 SIH that estimate was recorded off the true velocity by up to about 0.5 m/s for seconds
at a time, while its position estimate stayed close to the truth (tests/data/px4, docs/sitl.md):
a drone told to hover drifts at that bias, and one told to fly 0.25 m/s along a line can end
metres to the side of it. The planner's decisions assume the drone flies what it commands.

:class:`PositionTracker` closes the loop on position: it integrates the commanded velocities
into a reference point that moves as the drone should, and adds a proportional-integral
correction of the drone's position error from that point to the velocity it sends. The
integral learns the bias, so a hovering drone stays put and a moving one follows its line.
Pure: numbers in, numbers out; the runner calls :meth:`PositionTracker.step` once per tick.

:class:`ReferencePoint` is the same reference without the runner's correction: the point and
its velocity go to PX4 together (a position setpoint with a velocity feed-forward), and PX4's
own position loop, on its own estimate at its own rate, closes the loop. That is how the
runner flies wherever the vehicle reports a local position. The runner's PI correction, in
its 20 Hz loop and bounded, could not hold against PX4 SIH's velocity-estimate bias (about
0.4 m/s, changing over seconds): with the correction saturated the reference was dragged
along, and a drone told to fly 0.05 m/s drifted 5 m in 10 s on PX4 (a model of that bias
flown for 200 s: 2.5 m median error for the tracker, 0.45 m for a position loop like PX4's,
which is its hover sway). :class:`PositionTracker` remains for a vehicle without a local
position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flight._state import Vec3

__all__ = ["PositionTracker", "ReferencePoint", "TrackerParams"]


@dataclass(frozen=True)
class TrackerParams:
    """Gains and bounds of the position tracker. :meth:`validate` says what is allowed."""

    lag_s: float = 0.6
    """How the reference point moves: the commanded velocity through a first-order lag of
    this time constant, the vehicle's own response (PX4 SIH took 1.9 s to reach 90 % of a
    velocity step), so that the error the correction sees is the bias, not the lag."""
    kp_per_s: float = 0.8
    """Proportional gain: m/s of correction per metre of error."""
    ki_per_s2: float = 0.3
    """Integral gain: how fast the correction learns a steady velocity bias."""
    max_lead_m: float = 0.6
    """The reference point never runs farther than this ahead of the drone: a drone that
    cannot follow (braking, a limit) drags it along instead of winding up the correction."""
    max_correction_mps: float = 0.6
    """The correction, integral included, never exceeds this (PX4 SIH's bias stayed below
    0.5 m/s): a bad position sample can move the command by at most this much."""

    def validate(self) -> TrackerParams:
        for name in ("lag_s", "kp_per_s", "ki_per_s2", "max_lead_m", "max_correction_mps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                math.isfinite(v) and v >= 0
            ):
                raise ValueError(f"tracker {name} must be a finite number >= 0, got {v!r}")
        if self.kp_per_s > 5.0:
            raise ValueError(
                f"tracker kp_per_s {self.kp_per_s} is above 5/s, more than a 20 Hz loop through "
                "PX4's velocity control can take; allowed: [0, 5]"
            )
        return self


def _norm(v: Vec3) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _clip(v: Vec3, limit: float) -> Vec3:
    n = _norm(v)
    if n <= limit or n == 0.0:
        return v
    k = limit / n
    return (v[0] * k, v[1] * k, v[2] * k)


class PositionTracker:
    """One drone's position tracker (camera frame, metres, m/s)."""

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = (params or TrackerParams()).validate()
        self.reference: Vec3 | None = None
        self.reference_velocity: Vec3 = (0.0, 0.0, 0.0)
        self.integral: Vec3 = (0.0, 0.0, 0.0)

    def reset(self, position: Vec3 | None = None, *, keep_bias: bool = True) -> None:
        """Start the reference at ``position`` (None: at the next step's position), at rest.
        The learnt bias is kept unless ``keep_bias`` is False: it belongs to the vehicle."""
        self.reference = position
        self.reference_velocity = (0.0, 0.0, 0.0)  # pinned there, not coasting past it
        if not keep_bias:
            self.integral = (0.0, 0.0, 0.0)

    def step(self, commanded: Vec3, position: Vec3, dt_s: float) -> Vec3:
        """The velocity to send so that the drone flies ``commanded`` from where it is.

        ``dt_s`` is the time since the last step (the control period); a non-finite input
        resets the reference and sends the command as it is."""
        p = self.params
        if not (
            math.isfinite(dt_s)
            and dt_s >= 0
            and all(math.isfinite(c) for c in (*commanded, *position))
        ):
            self.reference = None
            return commanded
        dt = min(dt_s, 0.5)  # a stalled loop must not integrate a long gap at once
        ref = position if self.reference is None else self.reference
        a = 1.0 - math.exp(-dt / p.lag_s) if p.lag_s > 0 else 1.0
        rv = self.reference_velocity
        rv = (rv[0] + (commanded[0] - rv[0]) * a, rv[1] + (commanded[1] - rv[1]) * a,
              rv[2] + (commanded[2] - rv[2]) * a)  # fmt: skip
        self.reference_velocity = rv
        ref = (ref[0] + rv[0] * dt, ref[1] + rv[1] * dt, ref[2] + rv[2] * dt)
        err = (ref[0] - position[0], ref[1] - position[1], ref[2] - position[2])
        clamped = _norm(err) > p.max_lead_m
        if clamped:
            err = _clip(err, p.max_lead_m)
            ref = (position[0] + err[0], position[1] + err[1], position[2] + err[2])
        self.reference = ref
        if not clamped:  # no wind-up while the drone cannot follow
            i = self.integral
            self.integral = _clip(
                (i[0] + p.ki_per_s2 * err[0] * dt, i[1] + p.ki_per_s2 * err[1] * dt,
                 i[2] + p.ki_per_s2 * err[2] * dt),
                p.max_correction_mps,
            )  # fmt: skip
        i = self.integral
        corr = _clip(
            (p.kp_per_s * err[0] + i[0], p.kp_per_s * err[1] + i[1], p.kp_per_s * err[2] + i[2]),
            p.max_correction_mps,
        )
        return (commanded[0] + corr[0], commanded[1] + corr[1], commanded[2] + corr[2])


class ReferencePoint:
    """Where the drone should be now, in the vehicle's local NED frame, for PX4's own position
    loop: the commanded velocity integrated through the vehicle's lag (:attr:`TrackerParams.
    lag_s`), never more than ``max_lead_m`` from the vehicle (a drone that cannot follow drags
    it along rather than sprinting after it later). The lead is wide, 2 m: PX4's loop lets the
    drone lag the point by the velocity bias over its gain (0.45 m typical, up to about 2 m in
    200 s of the bias model in tests/core/test_tracking.py), and a point dragged by that sway
    drifts off with it (over 6 such runs: at 1 m the hold wandered up to 2.9 m, at 2 m up to
    1.7 m, the tracker 10 to 20 m); a catch-up after a stall is then at most PX4's gain times
    the lead, about 1.9 m/s. Pure; the runner calls :meth:`step` once per tick and sends both
    values."""

    def __init__(self, params: TrackerParams | None = None, max_lead_m: float = 2.0) -> None:
        self.params = (params or TrackerParams()).validate()
        if not (math.isfinite(max_lead_m) and 0.0 < max_lead_m <= 3.0):
            raise ValueError(f"max_lead_m must be in (0, 3] m, got {max_lead_m!r}")
        self.max_lead_m = max_lead_m
        self.point: Vec3 | None = None
        self.velocity: Vec3 = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        """Start afresh from the vehicle's position at the next step, at rest."""
        self.point = None
        self.velocity = (0.0, 0.0, 0.0)

    def step(self, commanded: Vec3, position: Vec3, dt_s: float) -> tuple[Vec3, Vec3]:
        """The point and its velocity (the feed-forward) for ``commanded`` from ``position``
        (both NED); a non-finite input restarts from ``position`` at rest."""
        if not (
            math.isfinite(dt_s)
            and dt_s >= 0
            and all(math.isfinite(c) for c in (*commanded, *position))
        ):
            self.reset()
            return position, (0.0, 0.0, 0.0)
        dt = min(dt_s, 0.5)  # a stalled loop must not carry the point far at once
        lag = self.params.lag_s
        a = 1.0 - math.exp(-dt / lag) if lag > 0 else 1.0
        v = self.velocity
        v = (v[0] + (commanded[0] - v[0]) * a, v[1] + (commanded[1] - v[1]) * a,
             v[2] + (commanded[2] - v[2]) * a)  # fmt: skip
        ref = position if self.point is None else self.point
        ref = (ref[0] + v[0] * dt, ref[1] + v[1] * dt, ref[2] + v[2] * dt)
        lead = (ref[0] - position[0], ref[1] - position[1], ref[2] - position[2])
        if _norm(lead) > self.max_lead_m:
            lead = _clip(lead, self.max_lead_m)
            ref = (position[0] + lead[0], position[1] + lead[1], position[2] + lead[2])
        self.point, self.velocity = ref, v
        return ref, v
