"""The simulated vehicle's PX4 rules and kinematics, stepped in simulated time (no sockets)."""

from __future__ import annotations

import math
import statistics
from typing import Any

import pytest

from sitl import CommandResult, FlightMode, Geodetic, LandedState, NoiseSpec, VehicleModel
from sitl._modes import decode_custom_mode, encode_custom_mode, requested_mode

HOME = Geodetic(47.397742, 8.545594, 488.0)
DT = 0.02


Triple = tuple[float, float, float]


def make(noise: bool = False, **kw: Any) -> VehicleModel:
    return VehicleModel(1, HOME, noise=None if noise else NoiseSpec.off(), ready_delay_s=1.0, **kw)


def mode(m: VehicleModel) -> FlightMode:
    return m.mode


def landed(m: VehicleModel) -> LandedState:
    return m.landed_state


def run(
    m: VehicleModel,
    seconds: float,
    setpoint: tuple[Triple | None, Triple | None] | None = None,
    rate_hz: float = 50,
) -> None:
    """Step ``seconds``; offer ``setpoint`` (position, velocity) at ``rate_hz`` if given."""
    every = max(1, round(1 / (rate_hz * DT)))
    for i in range(round(seconds / DT)):
        if setpoint is not None and i % every == 0:
            m.offer_setpoint(setpoint[0], setpoint[1], None)
        m.step(DT)


def airborne(
    height: float = 3.0, params: dict[str, float] | None = None, **kw: Any
) -> VehicleModel:
    m = make(params={"MIS_TAKEOFF_ALT": height, **(params or {})}, **kw)
    run(m, 1.1)
    assert m.arm() == CommandResult.ACCEPTED
    assert m.takeoff() == CommandResult.ACCEPTED
    run(m, 16.0)  # PX4-like: spool-up, a 0.7 m/s climb and a slow last half metre
    return m


def test_px4_custom_mode_layout() -> None:
    # px4_custom_mode union: main mode in byte 2, sub mode in byte 3.
    assert encode_custom_mode(FlightMode.OFFBOARD) == 6 << 16
    assert encode_custom_mode(FlightMode.HOLD) == (4 << 16) | (3 << 24)
    assert encode_custom_mode(FlightMode.LAND) == (4 << 16) | (6 << 24)
    assert encode_custom_mode(FlightMode.TAKEOFF) == (4 << 16) | (2 << 24)
    for mode in FlightMode:
        assert requested_mode(*decode_custom_mode(encode_custom_mode(mode))) == mode
    assert requested_mode(3, 0) is None  # POSCTL needs RC, which SITL has not


def test_not_ready_to_arm_right_after_boot() -> None:
    m = make()
    assert not m.ready
    assert m.arm() == CommandResult.TEMPORARILY_REJECTED
    assert not m.armed
    run(m, 1.1)
    assert m.ready
    assert m.arm() == CommandResult.ACCEPTED
    assert m.armed


def test_takeoff_climbs_to_mis_takeoff_alt_then_holds() -> None:
    m = airborne(4.0)
    pos, _ = m.true_ned()
    assert pos.d == pytest.approx(-4.0, abs=0.1)
    assert m.mode == FlightMode.HOLD
    assert m.landed_state == LandedState.IN_AIR


def test_offboard_refused_without_setpoints() -> None:
    m = airborne()
    assert m.set_mode(FlightMode.OFFBOARD) == CommandResult.TEMPORARILY_REJECTED
    assert m.mode == FlightMode.HOLD


def test_offboard_refused_with_a_stream_of_2_hz_or_less() -> None:
    m = airborne()
    run(m, 3.0, (None, (0.0, 0.0, 0.0)), rate_hz=1.0)
    assert m.set_mode(FlightMode.OFFBOARD) == CommandResult.TEMPORARILY_REJECTED


def test_offboard_accepted_with_a_setpoint_stream() -> None:
    m = airborne()
    run(m, 0.5, (None, (0.0, 0.0, 0.0)), rate_hz=10.0)
    assert m.set_mode(FlightMode.OFFBOARD) == CommandResult.ACCEPTED
    assert m.mode == FlightMode.OFFBOARD


@pytest.mark.parametrize("loss_t", [1.0, 2.5])
def test_losing_setpoints_for_com_of_loss_t_falls_back_to_hold(loss_t: float) -> None:
    m = airborne(params={"COM_OF_LOSS_T": loss_t})
    texts: list[str] = []
    m.on_status_text = lambda sev, text: texts.append(text)
    run(m, 0.5, (None, (1.0, 0.0, 0.0)), rate_hz=20.0)
    assert m.set_mode(FlightMode.OFFBOARD) == CommandResult.ACCEPTED
    run(m, 1.0, (None, (1.0, 0.0, 0.0)), rate_hz=20.0)
    run(m, loss_t - 0.1)  # stream stopped, not yet for COM_OF_LOSS_T
    assert m.mode == FlightMode.OFFBOARD
    run(m, 0.2)
    assert mode(m) == FlightMode.HOLD
    assert any("offboard" in t.lower() for t in texts)
    run(m, 5.0)  # Hold brakes to a stop
    _, vel = m.true_ned()
    assert math.hypot(vel.n, vel.e) < 0.05


def test_velocity_setpoints_respect_speed_and_acceleration_limits() -> None:
    m = airborne(params={"MPC_XY_VEL_MAX": 8.0, "MPC_ACC_HOR": 3.0})
    run(m, 0.5, (None, (0.0, 0.0, 0.0)), rate_hz=20.0)
    assert m.set_mode(FlightMode.OFFBOARD) == CommandResult.ACCEPTED
    run(m, 1.0, (None, (20.0, 0.0, 0.0)), rate_hz=20.0)
    _, vel = m.true_ned()
    assert 2.0 < vel.n <= 3.0 * 1.0 + 0.1  # accelerating at no more than MPC_ACC_HOR
    run(m, 6.0, (None, (20.0, 0.0, 0.0)), rate_hz=20.0)
    _, vel = m.true_ned()
    assert vel.n == pytest.approx(8.0, abs=0.05)  # capped at MPC_XY_VEL_MAX
    assert abs(vel.e) < 1e-6


def test_first_order_response_reaches_commanded_velocity() -> None:
    m = airborne()
    run(m, 0.5, (None, (0.0, 0.0, 0.0)), rate_hz=20.0)
    m.set_mode(FlightMode.OFFBOARD)
    run(m, 3.0, (None, (1.0, -0.5, -0.2)), rate_hz=20.0)
    _, vel = m.true_ned()
    assert (vel.n, vel.e, vel.d) == pytest.approx((1.0, -0.5, -0.2), abs=0.01)


def test_position_setpoint_is_reached_and_held() -> None:
    m = airborne()
    run(m, 0.5, ((0.0, 0.0, -3.0), None), rate_hz=20.0)
    m.set_mode(FlightMode.OFFBOARD)
    run(m, 20.0, ((6.0, -4.0, -5.0), None), rate_hz=20.0)
    pos, vel = m.true_ned()
    assert (pos.n, pos.e, pos.d) == pytest.approx((6.0, -4.0, -5.0), abs=0.05)
    assert math.hypot(vel.n, vel.e) < 0.05


def test_land_descends_and_disarms_on_the_ground() -> None:
    m = airborne()
    assert m.land() == CommandResult.ACCEPTED
    run(m, 3.0)
    assert m.landed_state == LandedState.LANDING
    _, vel = m.true_ned()
    assert vel.d == pytest.approx(0.7, abs=0.05)  # MPC_LAND_SPEED
    while landed(m) != LandedState.ON_GROUND:
        run(m, DT)
    run(m, 1.8)
    assert m.armed  # COM_DISARM_LAND = 2 s after touchdown
    run(m, 0.4)
    assert not m.armed
    assert m.true_ned()[0].d == 0.0


def test_disarm_refused_in_the_air() -> None:
    m = airborne()
    assert m.disarm() == CommandResult.TEMPORARILY_REJECTED
    assert m.armed


def test_auto_disarm_without_takeoff() -> None:
    m = make()
    run(m, 1.1)
    m.arm()
    run(m, 9.0)
    assert m.armed
    run(m, 1.5)  # COM_DISARM_PRFLT = 10 s
    assert not m.armed


def test_hovering_vehicle_sways_as_px4_sih() -> None:
    # tests/data/px4: PX4 SIH's estimate swayed 0.30 m (median), 0.44-0.52 m (p95) and at
    # most 0.64 m from its mean in 30 s of HOLD; test_calibration.py compares it closely.
    m = airborne(noise=True)
    run(m, 5.0)
    track, vel_err = [], []
    for _ in range(6000):  # 120 s
        m.step(DT)
        pos, vel = m.estimated_ned()
        track.append((pos.n, pos.e))
        vel_err.append(vel.n - m.true_ned()[1].n)
    mean_n = statistics.fmean(n for n, _ in track)
    mean_e = statistics.fmean(e for _, e in track)
    devs = [math.hypot(n - mean_n, e - mean_e) for n, e in track]
    assert 0.15 < statistics.median(devs) < 0.4
    assert 0.4 < max(devs) <= 1.0
    assert 0.02 < statistics.pstdev(vel_err) < 0.1


def test_noise_is_seeded() -> None:
    def trace(seed: int) -> list[float]:
        m = airborne(noise=True, seed=seed)
        out = []
        for _ in range(200):
            m.step(DT)
            out.append(m.estimated_ned()[1].n)
        return out

    assert trace(3) == trace(3)
    assert trace(3) != trace(4)


def test_noise_off_is_exact() -> None:
    m = airborne()
    pos, vel = m.true_ned()
    est_pos, est_vel = m.estimated_ned()
    assert (pos, vel) == (est_pos, est_vel)


def test_geodetic_of_spawn_point_is_the_start() -> None:
    m = make()
    geo = m.to_geodetic(m.true_ned()[0])
    assert (geo.lat_deg, geo.lon_deg, geo.alt_amsl_m) == pytest.approx(
        (HOME.lat_deg, HOME.lon_deg, HOME.alt_amsl_m), abs=1e-9
    )


def test_bad_setpoints_are_refused_and_counted() -> None:
    m = airborne()
    assert not m.offer_setpoint(None, (math.nan, 0.0, 0.0), None)
    assert not m.offer_setpoint(None, None, None)
    assert m.setpoints_rejected == 2
    assert m.setpoint is None


@pytest.mark.parametrize("bad", [(91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (0.0, 0.0, math.inf)])
def test_start_position_must_be_on_earth(bad: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError, match="not in"):
        Geodetic(*bad)


def test_home_moves_to_where_the_vehicle_arms() -> None:
    m = airborne()
    run(m, 0.5, (None, (0.0, 0.0, 0.0)), rate_hz=20.0)
    m.set_mode(FlightMode.OFFBOARD)
    run(m, 12.0, ((10.0, 0.0, -3.0), None), rate_hz=20.0)
    m.land()
    while landed(m) != LandedState.ON_GROUND:
        run(m, DT)
    assert m.home == HOME  # set when it first armed, at the spawn point
    run(m, 3.0)
    assert m.arm() == CommandResult.ACCEPTED
    assert m.home_ned.n == pytest.approx(10.0, abs=0.05)
    assert m.home.lat_deg > HOME.lat_deg
    assert m.home.alt_amsl_m == HOME.alt_amsl_m


def test_gnss_bias_moves_the_reported_position_and_the_hold_not_the_truth_s_meaning() -> None:
    # Issue 11: the stand-in's GNSS biased by sitl.gnss's model. The vehicle holds what it
    # believes, so in a hover its estimate stays put and its truth sits off by the bias;
    # without the model nothing changes (the same draws as always).
    from sitl.gnss import GnssErrorModel

    model = GnssErrorModel.from_bias(1.0, smoothing_s=1.0)
    m = airborne(3.0, gnss=model)
    offsets = []
    for _ in range(40):  # 20 s of hover, every 0.5 s
        run(m, 0.5)
        est, true = m.estimated_ned()[0], m.true_ned()[0]
        offsets.append((est.n - true.n, est.e - true.e, est.d - true.d))
    horizontal = [math.hypot(o[0], o[1]) for o in offsets]
    assert statistics.mean(horizontal) > 0.1  # a receiver of 1 m is off (seeded draw)
    # The error wanders slowly (a 1 m, 60 s bias moves about 0.1 m per axis in 0.5 s),
    # never jumps by its size.
    steps = [math.dist(a, b) for a, b in zip(offsets, offsets[1:], strict=False)]
    assert max(steps) < 0.3, max(steps)
    assert max(horizontal) - min(horizontal) > 0.01
    # The estimate holds its point: what moves is the truth.
    est0 = airborne(3.0, gnss=model).estimated_ned()[0]
    assert est0.d == pytest.approx(-3.0, abs=0.15)
    plain, exact = airborne(3.0), airborne(3.0, gnss=GnssErrorModel())
    assert plain.true_ned()[0] == exact.true_ned()[0]
    assert plain.estimated_ned()[0] == exact.estimated_ned()[0]
