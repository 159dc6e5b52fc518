"""The built-in simulator on the wire, seen by a bare pymavlink peer: PX4's protocol behaviour."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl import FlightMode, InstanceSpec, SimSwarm, decode_custom_mode
from sitl._modes import MainMode
from tests.sitl._helpers import ORIGIN, WireClient, free_udp_ports, started_swarm

ACCEPTED, TEMPORARILY_REJECTED, UNSUPPORTED = 0, 1, 3
VEL_ONLY = 0b0000_1101_1100_0111  # ignore position, acceleration and yaw rate


@pytest.fixture
async def sim() -> AsyncIterator[tuple[SimSwarm, WireClient]]:
    local, remote = free_udp_ports(2)
    swarm = await started_swarm(
        [InstanceSpec(2, ORIGIN, local, remote)], speed=2.0, ready_delay_s=0.2
    )
    client = await WireClient.open(remote, local)
    await client.wait_for("SYS_STATUS", lambda m: m.onboard_control_sensors_health & 0x10000000)
    yield swarm, client
    client.close()
    await swarm.stop()


def mode_of(hb: object) -> tuple[int, int]:
    return decode_custom_mode(hb.custom_mode)  # type: ignore[attr-defined]


async def take_off(client: WireClient) -> None:
    assert (await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=3)).result == 0
    assert (await client.command(mavlink.MAV_CMD_NAV_TAKEOFF, target=3)).result == 0
    await client.wait_for(
        "EXTENDED_SYS_STATE", lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, 10
    )


def velocity_setpoint(client: WireClient, vn: float, target: int = 3) -> None:
    client.send(
        client.mav.set_position_target_local_ned_encode(
            0, target, 1, mavlink.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0, vn, 0, 0, 0, 0, 0, 0, 0
        )
    )


async def test_heartbeat_is_px4s(sim: tuple[SimSwarm, WireClient]) -> None:
    _, client = sim
    hb = await client.wait_for("HEARTBEAT")
    assert hb.get_srcSystem() == 3  # instance 2 -> MAV_SYS_ID 3
    assert hb.get_srcComponent() == 1
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert mode_of(hb) == (4, 3)  # AUTO.LOITER: Hold


async def test_offboard_needs_a_setpoint_stream_and_falls_back_to_hold_without_it(
    sim: tuple[SimSwarm, WireClient],
) -> None:
    swarm, client = sim
    await take_off(client)
    ack = await client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MainMode.OFFBOARD, 0, target=3)
    assert ack.result == TEMPORARILY_REJECTED
    assert ack.target_system == 245 and ack.target_component == 190

    streaming = True

    async def stream() -> None:
        while streaming:
            velocity_setpoint(client, 1.0)
            await asyncio.sleep(0.05)

    task = asyncio.create_task(stream())
    await asyncio.sleep(0.3)
    ack = await client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MainMode.OFFBOARD, 0, target=3)
    assert ack.result == ACCEPTED
    await client.wait_for("HEARTBEAT", lambda m: mode_of(m) == (MainMode.OFFBOARD, 0))
    await asyncio.sleep(0.5)
    north_before = swarm.vehicle(3).truth().north_m
    assert swarm.vehicle(3).truth().v_north > 0.3  # it flies the setpoints

    mark = client.mark()
    streaming = False
    await task
    text = await client.wait_for("STATUSTEXT", lambda m: "offboard" in m.text.lower(), since=mark)
    assert "Hold" in text.text
    await client.wait_for("HEARTBEAT", lambda m: mode_of(m) == (4, 3))
    assert swarm.vehicle(3).model.mode == FlightMode.HOLD
    assert swarm.vehicle(3).truth().north_m > north_before


async def test_unknown_command_is_unsupported(sim: tuple[SimSwarm, WireClient]) -> None:
    _, client = sim
    ack = await client.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500, target=3)
    assert ack.result == UNSUPPORTED


async def test_autopilot_version_on_request(sim: tuple[SimSwarm, WireClient]) -> None:
    _, client = sim
    mark = client.mark()
    ack = await client.command(
        mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target=3
    )
    assert ack.result == ACCEPTED
    ver = await client.wait_for("AUTOPILOT_VERSION", since=mark)
    assert ver.flight_sw_version >> 16 == (1 << 8) | 16  # v1.16
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2


async def test_home_position_is_the_start(sim: tuple[SimSwarm, WireClient]) -> None:
    _, client = sim
    mark = client.mark()
    ack = await client.command(
        mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION, target=3
    )
    assert ack.result == ACCEPTED
    home = await client.wait_for("HOME_POSITION", since=mark)
    assert home.latitude == round(ORIGIN.lat_deg * 1e7)
    assert home.longitude == round(ORIGIN.lon_deg * 1e7)
    assert home.altitude == round(ORIGIN.alt_amsl_m * 1000)


async def test_parameter_read_and_set(sim: tuple[SimSwarm, WireClient]) -> None:
    _, client = sim
    client.send(client.mav.param_request_read_encode(3, 1, b"COM_OF_LOSS_T", -1))
    value = await client.wait_for("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T")
    assert value.param_value == pytest.approx(1.0)
    assert value.param_type == mavlink.MAV_PARAM_TYPE_REAL32
    client.send(
        client.mav.param_set_encode(3, 1, b"MIS_TAKEOFF_ALT", 7.5, mavlink.MAV_PARAM_TYPE_REAL32)
    )
    echo = await client.wait_for("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert echo.param_value == pytest.approx(7.5)


async def test_malformed_input_is_dropped_and_counted(sim: tuple[SimSwarm, WireClient]) -> None:
    swarm, client = sim
    good = client.mav.command_long_encode(3, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, *[0.0] * 7)
    raw = bytearray(good.pack(client.mav))
    raw[-1] ^= 0xFF  # break the CRC
    client.send_raw(bytes(raw))
    client.send_raw(b"\xfd\x00garbage that is no MAVLink at all")
    # NaN velocity: decodes, but is no setpoint a vehicle can fly.
    client.send(
        client.mav.set_position_target_local_ned_encode(
            0, 3, 1, 1, VEL_ONLY, 0, 0, 0, math.nan, 0, 0, 0, 0, 0, 0, 0
        )
    )
    # A setpoint for another vehicle is not ours to fly.
    velocity_setpoint(client, 1.0, target=9)
    ack = await client.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500, target=3)
    assert ack.result == UNSUPPORTED  # still answering
    link = swarm.vehicle(3).links[0]
    assert link.counters.bad_data >= 2
    assert link.counters.not_for_us == 1
    assert swarm.vehicle(3).model.setpoints_rejected == 1
    assert swarm.vehicle(3).model.setpoint is None


async def test_answers_whoever_spoke_last(sim: tuple[SimSwarm, WireClient]) -> None:
    swarm, client = sim
    (other_port,) = free_udp_ports(1)
    other = await WireClient.open(other_port, swarm.vehicle(3).spec.local_port)
    try:
        other.send_raw(b"\xfd\x09 not mavlink")  # garbage does not redirect the telemetry
        await asyncio.sleep(0.1)
        await client.wait_for("HEARTBEAT")
        other.send(other.mav.heartbeat_encode(6, 8, 0, 0, 0))
        await other.wait_for("HEARTBEAT")  # like PX4 on UDP: telemetry follows the client
    finally:
        other.close()


async def test_message_interval_can_stop_a_stream(sim: tuple[SimSwarm, WireClient]) -> None:
    _, client = sim
    gpi = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    await client.wait_for("GLOBAL_POSITION_INT")
    ack = await client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1, target=3)
    assert ack.result == ACCEPTED
    await asyncio.sleep(0.1)
    with pytest.raises(TimeoutError):
        await client.wait_for("GLOBAL_POSITION_INT", timeout=1.0)
    ack = await client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0, target=3)
    await client.wait_for("GLOBAL_POSITION_INT")


async def test_ground_station_link_sees_the_vehicle_too() -> None:
    local, remote, gcs_local, gcs = free_udp_ports(4)
    spec = InstanceSpec(0, ORIGIN, local, remote, gcs=True, gcs_local_port=gcs_local, gcs_port=gcs)
    swarm = await started_swarm([spec], speed=2.0, ready_delay_s=0.2)
    station = await WireClient.open(gcs, gcs_local)
    onboard = await WireClient.open(remote, local)
    try:
        hb = await station.wait_for("HEARTBEAT")
        assert hb.get_srcSystem() == 1 and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        await onboard.wait_for("HEARTBEAT")
        # A command on the ground-station link acts on the same vehicle.
        ack = await station.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=1)
        assert ack.result == ACCEPTED
        assert swarm.vehicle(1).truth().armed
        await onboard.wait_for(
            "HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        )
    finally:
        station.close()
        onboard.close()
        await swarm.stop()


def test_ground_truth_is_sampled_at_a_fixed_rate_of_simulated_time() -> None:
    specs = [InstanceSpec(k, ORIGIN, 0, 0) for k in range(3)]
    swarm = SimSwarm(specs, truth_hz=10.0, keep_truth=1000)
    for _ in range(200):  # 4 s in steps of 20 ms, without the network
        swarm.step(0.02)
    history = swarm.truth_history()
    assert len(history) == 41  # t = 0 (first tick), 0.1, ..., 4.0
    gaps = [b.t - a.t for a, b in zip(history[1:], history[2:], strict=False)]
    assert all(0.099 < g < 0.121 for g in gaps)  # on the first tick at or after each 0.1 s
    last = history[-1].vehicles
    assert [v.sys_id for v in last] == [1, 2, 3]
    assert all(v.mode == "HOLD" and not v.armed for v in last)
    assert (last[0].lat_deg, last[0].lon_deg, last[0].alt_amsl_m) == pytest.approx(
        (ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_amsl_m)
    )


async def test_command_int_is_understood_like_command_long(
    sim: tuple[SimSwarm, WireClient],
) -> None:
    swarm, client = sim
    await take_off(client)
    client.send(
        client.mav.command_int_encode(
            3, 1, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    ack = await client.wait_for("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_NAV_LAND)
    assert ack.result == ACCEPTED
    await client.wait_for("HEARTBEAT", lambda m: mode_of(m) == (4, 6))  # AUTO.LAND
    assert swarm.vehicle(3).model.mode == FlightMode.LAND
