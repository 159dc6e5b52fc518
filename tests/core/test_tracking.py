"""The position tracker on a vehicle whose velocity estimate is biased, as PX4 SIH's was.

The vehicle here regulates its estimated velocity to the setpoint through a first-order lag,
so its true velocity is the setpoint minus the estimate's bias; the tracker sees the true
position (PX4 SIH's position estimate stayed close to the truth while its velocity drifted).
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight._state import Vec3
from flight.tracking import PositionTracker, ReferencePoint, TrackerParams

DT = 0.05


def fly(
    commands: list[Vec3], bias: Vec3, tracker: PositionTracker | None, lag_s: float = 0.5
) -> list[Vec3]:
    """True positions of a biased vehicle flying ``commands`` (one per 50 ms tick)."""
    pos: Vec3 = (0.0, 0.0, 0.0)
    vel: Vec3 = (0.0, 0.0, 0.0)
    out = []
    a = 1.0 - math.exp(-DT / lag_s)
    for cmd in commands:
        sent = cmd if tracker is None else tracker.step(cmd, pos, DT)
        want = tuple(s - b for s, b in zip(sent, bias, strict=True))
        vel = tuple(v + (w - v) * a for v, w in zip(vel, want, strict=True))  # type: ignore[assignment]
        pos = tuple(p + v * DT for p, v in zip(pos, vel, strict=True))  # type: ignore[assignment]
        out.append(pos)
    return out


BIAS: Vec3 = (0.4, -0.3, 0.1)


def test_a_hovering_drone_drifts_at_the_bias_without_the_tracker_and_stays_put_with_it() -> None:
    still = [(0.0, 0.0, 0.0)] * 400  # 20 s of "hover"
    drift = fly(still, BIAS, None)
    held = fly(still, BIAS, PositionTracker())
    assert math.dist(drift[-1], (0, 0, 0)) > 8.0  # 0.5 m/s for 20 s
    assert max(math.dist(p, (0, 0, 0)) for p in held) < 0.8
    assert math.dist(held[-1], (0, 0, 0)) < 0.05  # the integral has learnt the bias


def test_a_slow_line_is_followed_within_the_lead_bound() -> None:
    # 0.25 m/s along y for 20 s, slower than the bias: without the tracker it goes sideways.
    line = [(0.0, 0.25, 0.0)] * 400
    free = fly(line, BIAS, None)
    tracked = fly(line, BIAS, PositionTracker())
    for k, p in enumerate(tracked):
        want = (0.0, 0.25 * DT * (k + 1), 0.0)
        assert math.dist(p, want) < 0.8, (k, p)
    assert abs(tracked[-1][0]) < 0.05 and abs(free[-1][0]) > 5.0


def test_an_unbiased_vehicle_flies_the_command_as_given() -> None:
    cmds = [(1.0, 0.0, 0.0)] * 100 + [(0.0, 0.0, 0.0)] * 100
    plain = fly(cmds, (0.0, 0.0, 0.0), None)
    tracked = fly(cmds, (0.0, 0.0, 0.0), PositionTracker())
    # The lag makes the reference run ahead a little; the tracker pulls the end point onto it.
    assert math.dist(tracked[-1], (5.0, 0.0, 0.0)) < 0.05
    assert math.dist(plain[-1], (5.0, 0.0, 0.0)) < 0.05


@settings(max_examples=60, deadline=None)
@given(
    cmd=st.tuples(*[st.floats(-3, 3)] * 3),
    pos=st.tuples(*[st.floats(-1e3, 1e3)] * 3),
    jumps=st.lists(st.tuples(*[st.floats(-50, 50)] * 3), min_size=1, max_size=30),
)
def test_the_correction_never_exceeds_its_bound_whatever_the_positions(
    cmd: Vec3, pos: Vec3, jumps: list[Vec3]
) -> None:
    # A GNSS glitch or a wild position can move the command by at most max_correction_mps.
    tracker = PositionTracker()
    limit = tracker.params.max_correction_mps
    for j in jumps:
        p = (pos[0] + j[0], pos[1] + j[1], pos[2] + j[2])
        sent = tracker.step(cmd, p, DT)
        assert math.dist(sent, cmd) <= limit + 1e-9


def test_a_non_finite_input_sends_the_command_unchanged_and_restarts_the_reference() -> None:
    tracker = PositionTracker()
    tracker.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), DT)
    assert tracker.step((0.1, 0.0, 0.0), (math.nan, 0.0, 0.0), DT) == (0.1, 0.0, 0.0)
    assert tracker.reference is None


@pytest.mark.parametrize(
    ("change", "text"),
    [({"kp_per_s": -1.0}, "kp_per_s"), ({"max_lead_m": math.inf}, "max_lead_m"),
     ({"kp_per_s": 9.0}, "allowed: [0, 5]"), ({"ki_per_s2": True}, "ki_per_s2")],
)  # fmt: skip
def test_bad_gains_are_refused_with_what_is_allowed(change: dict[str, float], text: str) -> None:
    with pytest.raises(ValueError, match=text.replace("[", r"\[").replace("]", r"\]")):
        TrackerParams(**change).validate()  # type: ignore[arg-type]


# -- the reference point for PX4's own position loop -------------------------------------------


def _varying_bias(seed: int, n: int, std: float = 0.4, tau_s: float = 3.0) -> list[Vec3]:
    """PX4 SIH's velocity-estimate error: about 0.4 m/s, changing over seconds (AR(1))."""
    import random

    rng = random.Random(seed)
    a = math.exp(-DT / tau_s)
    b = [0.0, 0.0, 0.0]
    out: list[Vec3] = []
    for _ in range(n):
        b = [a * x + math.sqrt(1 - a * a) * std * rng.gauss(0.0, 1.0) for x in b]
        out.append((b[0], b[1], b[2]))
    return out


def fly_px4(commands: list[Vec3], biases: list[Vec3], how: str) -> list[Vec3]:
    """True positions of a vehicle whose velocity loop regulates a biased estimate, flown by
    the runner's tracker (velocity setpoints) or by a position loop like PX4's (P 0.95/s on
    its position estimate plus the feed-forward) on the runner's :class:`ReferencePoint`."""
    tracker, ref = PositionTracker(), ReferencePoint()
    pos: Vec3 = (0.0, 0.0, 0.0)
    vel: Vec3 = (0.0, 0.0, 0.0)
    a = 1.0 - math.exp(-DT / 0.5)
    out = []
    for cmd, bias in zip(commands, biases, strict=True):
        if how == "tracker":
            sent = tracker.step(cmd, pos, DT)
        else:
            point, ff = ref.step(cmd, pos, DT)
            assert math.dist(point, pos) <= ref.max_lead_m + 1e-9
            sent = tuple(f + 0.95 * (q - p) for f, q, p in zip(ff, point, pos, strict=True))  # type: ignore[assignment]
        want = tuple(s - b for s, b in zip(sent, bias, strict=True))
        vel = tuple(v + (w - v) * a for v, w in zip(vel, want, strict=True))  # type: ignore[assignment]
        pos = tuple(p + v * DT for p, v in zip(pos, vel, strict=True))  # type: ignore[assignment]
        out.append(pos)
    return out


def test_a_hold_on_the_reference_point_sways_like_px4_where_the_tracker_wandered_off() -> None:
    # 200 s of "stay here" under a bias that changes: the PI tracker's bounded correction
    # saturates and its reference is dragged along (on PX4: 5 m in 10 s at 0.05 m/s
    # commanded); PX4's position loop on the reference point sways by the bias over its gain.
    n = 4000
    still = [(0.0, 0.0, 0.0)] * n
    worst = {"tracker": [], "reference": []}  # type: dict[str, list[float]]
    for seed in range(6):
        biases = _varying_bias(seed, n)
        for how in worst:
            path = fly_px4(still, biases, how)
            worst[how].append(max(math.hypot(p[0], p[1]) for p in path))
    assert max(worst["reference"]) < 2.2, worst["reference"]
    assert sorted(worst["reference"])[3] < 1.6, worst["reference"]
    assert sorted(worst["tracker"])[3] > 2 * sorted(worst["reference"])[3], worst


def test_a_slow_line_on_the_reference_point_stays_on_it_under_a_changing_bias() -> None:
    n = 1200  # 60 s at 0.05 m/s: the edge server's test flight
    line = [(0.0, 0.05, 0.0)] * n
    for seed in range(4):
        path = fly_px4(line, _varying_bias(seed + 10, n), "reference")
        for k in range(0, n, 20):
            want = (0.0, 0.05 * DT * (k + 1), 0.0)
            assert math.dist(path[k][:2], want[:2]) < 2.0, (seed, k, path[k])


def test_the_reference_point_restarts_at_the_vehicle_on_a_non_finite_input() -> None:
    ref = ReferencePoint()
    ref.step((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), DT)
    point, ff = ref.step((math.nan, 0.0, 0.0), (5.0, 5.0, -2.0), DT)
    assert point == (5.0, 5.0, -2.0) and ff == (0.0, 0.0, 0.0)
    point, _ = ref.step((0.0, 0.0, 0.0), (5.0, 5.0, -2.0), DT)
    assert point == (5.0, 5.0, -2.0)  # from the vehicle, not from the point before
    with pytest.raises(ValueError, match=r"max_lead_m must be in \(0, 3\]"):
        ReferencePoint(max_lead_m=0.0)
