"""One drone through ``flight run``: reaches its destination and holds, or lands; bad input.

Each test runs the real CLI as a process against the built-in simulator through real MAVSDK and
a real Mosquitto broker, and judges by the simulator's ground truth.
"""

from __future__ import annotations

import asyncio
import json
import math
import re
import signal
import time
from pathlib import Path

import aiomqtt
import numpy as np
import pytest

from tests.flight_sitl._harness import Field, distance, modes_flown
from tests.flight_sitl._tolerances import (
    AT_DESTINATION_M,
    FIGURES,
    LANDED_BELOW_M,
    MODE_REPORTED_S,
    STILL_HOVERING_M,
)
from tests.mqtt_broker import MosquittoBroker, free_port
from tests.sitl._helpers import free_udp_ports

pytestmark = pytest.mark.slow

START = (0.0, 5.0, 2.0)
DEST = (2.0, 5.0, 3.0)


async def test_one_drone_reaches_its_destination_and_holds(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    async with Field(mosquitto, tmp_path, [START], backend=backend) as field:
        runner = await field.start_runner(1, DEST, "--hold-for", "2")
        code = await runner.wait(90)
        assert code == 0, runner.output()
        assert "reached its destination and held" in runner.output()
        # Ground truth: left in HOLD (not in offboard), in the air, at the destination.
        assert await field.mode_reported(1, "HOLD", MODE_REPORTED_S) == "HOLD"
        assert distance(field.position(1), DEST) < AT_DESTINATION_M
        assert field.samples[-1].in_air[0]
        # It held there for the time asked, flying position setpoints in offboard.
        ticks = runner.ticks()
        # It arrived at a walking pace on its own estimate, never at cruise speed.
        first_hold = next(t for t in ticks if t["phase"] == "hold")
        assert math.hypot(*first_hold["own"]["vel"]) <= 0.3 + 0.05, first_hold["own"]
        holding = [t for t in ticks if t["phase"] == "hold"]
        assert holding and holding[-1]["mono"] - holding[0]["mono"] >= 1.9
        assert all(t["mode"] == "ARRIVED" for t in holding)
        assert "CRUISE" in modes_flown(runner)
        summary = runner.summary()
        assert summary["exit_code"] == 0 and summary["arrived"]


async def test_one_drone_lands_on_arrival_and_leaves_the_shared_picture(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    async with Field(mosquitto, tmp_path, [START], backend=backend) as field:
        runner = await field.start_runner(1, DEST, "--on-arrival", "land")
        code = await runner.wait(90)
        assert code == 0, runner.output()
        assert "landed: on the ground, disarmed" in runner.output()
        # Ground truth: on the ground and disarmed (the runner waited for both; PX4 reports
        # them on the recorder's link within a heartbeat).
        await field.wait_until(
            lambda: not field.samples[-1].in_air[0] and not field.samples[-1].armed[0],
            MODE_REPORTED_S, "on the ground and disarmed",
        )  # fmt: skip
        pos = field.position(1)
        assert distance(pos[:2], DEST[:2]) < LANDED_BELOW_M  # landed below the destination
        # Landed: its retained state and status are gone from the broker.
        retained = await _retained(mosquitto, "vlc/default/drones/1/#")
        assert retained == {}, retained


async def _retained(broker: MosquittoBroker, topic: str) -> dict[str, bytes]:
    found: dict[str, bytes] = {}
    async with aiomqtt.Client(broker.host, broker.port) as client:
        await client.subscribe(topic)
        try:
            async with asyncio.timeout(1.0):
                async for message in client.messages:
                    if message.retain and isinstance(message.payload, bytes):
                        found[message.topic.value] = message.payload
        except TimeoutError:
            pass
    return found


async def test_a_refused_destination_never_arms_the_vehicle(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    async with Field(mosquitto, tmp_path, [START], backend=backend) as field:
        await field.wait_until(field.ready, 60, "vehicle ready")
        behind = await field.start_runner(1, "0,-5,4")
        assert await behind.wait(30) == 2
        assert "behind the camera" in behind.output() and "-5" in behind.output()
        too_far = await field.start_runner(1, "3,50,4")
        assert await too_far.wait(30) == 2
        assert "outside the detectable range" in too_far.output()
        # A destination fine for the camera model, but the vehicle is nowhere near this camera:
        # refused after connecting, before arming.
        elsewhere = await field.start_runner(1, DEST, "--camera", "35.6833,139.4833,60,0")
        assert await elsewhere.wait(60) == 2
        assert "from the camera" in elsewhere.output() and "Not arming" in elsewhere.output()
        assert field.samples and not field.ever_armed(1)


async def test_an_unreachable_vehicle_gives_a_clear_error_within_the_timeout(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    async with Field(mosquitto, tmp_path, [START], backend=backend) as field:
        (nobody,) = free_udp_ports(1)
        t0 = time.monotonic()
        runner = await field.start_runner(
            1, DEST, "--connect-timeout", "3", connect=f"udpin://127.0.0.1:{nobody}"
        )
        code = await runner.wait(60)
        elapsed = time.monotonic() - t0
        assert code == 3, runner.output()
        assert "no vehicle found" in runner.output()
        assert f"{nobody}" in runner.output()
        # The 3 s timeout plus process start-up, with room for a loaded CI machine.
        assert elapsed < 25, elapsed
        assert not field.ever_armed(1)


async def test_an_unreachable_broker_gives_a_clear_error_and_never_arms(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    async with Field(mosquitto, tmp_path, [START], backend=backend) as field:
        dead = free_port()
        runner = await field.start_runner(
            1, DEST, "--broker-timeout", "2", "--broker", f"mqtt://127.0.0.1:{dead}"
        )
        assert await runner.wait(60) == 4, runner.output()
        assert f"127.0.0.1:{dead}" in runner.output()
        assert "broker" in runner.output()
        assert not field.ever_armed(1)
        summary = runner.summary()
        assert summary["exit_code"] == 4
        json.dumps(summary)


async def test_stopped_before_arrival_leaves_offboard_into_hold(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    async with Field(mosquitto, tmp_path, [START], backend=backend) as field:
        runner = await field.start_runner(1, (-2.0, 5.0, 3.0), "--speed", "0.3")
        await field.wait_until(
            lambda: any(t["phase"] == "fly" for t in runner.ticks()[-3:]), 60, "flying"
        )
        await asyncio.sleep(1.0)
        runner.signal(signal.SIGTERM)
        stopped = time.monotonic()
        assert await runner.wait(30) == 7, runner.output()
        assert time.monotonic() - stopped < 12.0  # the stop bound (10 s) and start-up slack
        assert "stopped before reaching its destination" in runner.output()
        assert "holding" in runner.output()
        assert await field.mode_reported(1, "HOLD", MODE_REPORTED_S) == "HOLD"
        assert field.samples[-1].in_air[0]
        assert distance(field.position(1), (-2.0, 5.0, 3.0)) > 1.0


async def test_a_failsafe_taking_over_ends_the_mission_with_its_own_code(
    mosquitto: MosquittoBroker, tmp_path: Path
) -> None:
    # Fault injection needs the built-in simulator: its link starts losing every setpoint, so
    # the vehicle's offboard-loss failsafe (COM_OF_LOSS_T) puts it in HOLD.
    async with Field(mosquitto, tmp_path, [START]) as field:
        runner = await field.start_runner(1, (-2.0, 5.0, 3.0), "--speed", "0.3")
        # The failsafe must strike a mission under way: the runner confirms offboard itself
        # (it watches the mode for a moment after the switch), and setpoints lost inside that
        # window are a refused start (exit 5), not a takeover.
        await field.wait_until(
            lambda: "offboard, flying to" in runner.output()
            and bool(field.samples) and field.samples[-1].modes[0] == "OFFBOARD",
            60, "the runner flying in offboard",
        )  # fmt: skip
        assert field.swarm is not None
        field.swarm.vehicle(1).drop_setpoints()
        assert await runner.wait(30) == 6, runner.output()
        assert "left OFFBOARD by itself" in runner.output()
        # The runner and the field's ground-station tap each see the mode by the vehicle's
        # heartbeats, not at the same moment: the tap's latest sample may still be the one
        # before the failsafe (2 runs in 9 failed on that alone).
        assert await field.mode_reported(1, "HOLD", MODE_REPORTED_S) == "HOLD"


async def test_an_offboard_switch_the_vehicle_never_takes_ends_the_mission_holding_in_the_air(
    mosquitto: MosquittoBroker, tmp_path: Path
) -> None:
    # Fault injection needs the built-in simulator: it accepts every switch to offboard and
    # stays in HOLD, as PX4 once did after a take-off (the runner then retried and gave up).
    async with Field(mosquitto, tmp_path, [START]) as field:
        assert field.swarm is not None
        vehicle = field.swarm.vehicle(1)
        vehicle.ignore_offboard_switch(99)
        runner = await field.start_runner(1, DEST, "--hold-for", "1")
        assert await runner.wait(90) == 8, runner.output()
        out = runner.output()
        assert out.count("offboard start, try") == 3, out  # each try is logged
        assert "accepted offboard but reports HOLD, 3 tries" in out
        assert "COM_OF_LOSS_T" in out  # what to check
        assert "holding where it stopped" in out
        assert vehicle.model.offboard_switch_requests == 3
        last = field.samples[-1]
        assert last.modes[0] == "HOLD" and last.in_air[0]  # a mode PX4 keeps, in the air
        assert not any(s.modes[0] == "OFFBOARD" for s in field.samples)


async def test_a_first_offboard_switch_refused_is_tried_again_and_the_mission_flies(
    mosquitto: MosquittoBroker, tmp_path: Path
) -> None:
    async with Field(mosquitto, tmp_path, [START]) as field:
        assert field.swarm is not None
        field.swarm.vehicle(1).refuse_offboard()
        runner = await field.start_runner(1, DEST, "--hold-for", "1")
        assert await runner.wait(90) == 0, runner.output()
        assert "try 1 of 3: refused" in runner.output()
        assert distance(field.position(1), DEST) < AT_DESTINATION_M


# -- issue 10 ------------------------------------------------------------------------------------


async def test_the_users_command_flies_on_the_camera_pose_shared_on_the_broker(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    # `flight run --drone-id 1 --dest 2,5,3`: no --camera; the pose comes from the broker.
    async with Field(mosquitto, tmp_path, [START], backend=backend) as field:
        await field.share_camera_pose()
        runner = await field.start_runner(1, DEST, "--hold-for", "1", camera=False)
        assert await runner.wait(90) == 0, runner.output()
        assert "camera pose from the broker" in runner.output()
        assert distance(field.position(1), DEST) < AT_DESTINATION_M


async def test_without_a_camera_pose_anywhere_it_refuses_before_arming(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    async with Field(mosquitto, tmp_path, [START], backend=backend) as field:
        await field.wait_until(field.ready, 60, "vehicle ready")
        runner = await field.start_runner(1, DEST, camera=False)
        assert await runner.wait(60) == 2, runner.output()
        for option in ("--camera", "[camera.geodetic]", "flight camera-pose", "Not arming"):
            assert option in runner.output(), option
        assert not field.ever_armed(1)


async def test_a_launch_point_behind_the_camera_is_refused_before_arming(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    # The take-off column at y = -3 m: behind the camera (the old runner flew it, and the
    # planner, seeing an image disk covering the whole picture, climbed without end).
    async with Field(mosquitto, tmp_path, [(1.0, -3.0, 2.0)], backend=backend) as field:
        await field.wait_until(field.ready, 60, "vehicle ready")
        runner = await field.start_runner(1, DEST)
        assert await runner.wait(60) == 2, runner.output()
        assert "not in front of the camera" in runner.output()
        assert "Not arming" in runner.output()
        # The y it names is the vehicle's own estimate of its launch point: PX4's is off the
        # truth on the ground by up to its recorded horizontal error.
        said = re.search(r"behind the camera: y = (-?[0-9.]+) m", runner.output())
        assert said is not None, runner.output()
        assert float(said.group(1)) == pytest.approx(
            -3.0, abs=0.05 + FIGURES["ground_estimate_error_horizontal_m"]
        )
        assert not field.ever_armed(1)


async def test_a_non_finite_velocity_estimate_stops_the_drone_at_once_with_code_8(
    mosquitto: MosquittoBroker, tmp_path: Path
) -> None:
    # Fault injection needs the built-in simulator: its LOCAL_POSITION_NED starts carrying a
    # NaN velocity. The old runner's loop died of the ValueError and MAVSDK flew the last
    # setpoint on, out of offboard never.
    far = (-2.5, 5.0, 3.0)
    async with Field(mosquitto, tmp_path, [START]) as field:
        runner = await field.start_runner(1, far, "--speed", "0.5")
        await field.wait_until(lambda: field.phase_reached(1, "fly"), 60, "flying")
        await asyncio.sleep(1.0)
        assert field.swarm is not None
        field.swarm.vehicle(1).corrupt_velocity()
        at_fault = field.position(1)
        assert await runner.wait(30) == 8, runner.output()
        assert "control loop failed" in runner.output() and "ValueError" in runner.output()
        assert await field.mode_reported(1, "HOLD", MODE_REPORTED_S) == "HOLD"
        await asyncio.sleep(2.0)
        # It stopped where the fault came (braking and hover sway), not flying on.
        assert distance(field.position(1), at_fault) < 0.5 + STILL_HOVERING_M
        assert field.samples[-1].in_air[0]


async def test_a_broker_lost_longer_than_the_link_loss_timeout_hovers_then_lands(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    far = (-2.5, 5.0, 3.0)
    async with Field(mosquitto, tmp_path, [START], backend=backend) as field:
        runner = await field.start_runner(
            1, far, "--speed", "0.5", "--link-loss", "land", "--link-loss-after", "3"
        )
        await field.wait_until(lambda: field.phase_reached(1, "fly"), 60, "flying")
        await asyncio.sleep(1.0)
        mosquitto.kill()
        killed_at = len(field.samples)
        assert await runner.wait(120) == 10, runner.output()
        assert "--link-loss land" in runner.output() and "landed" in runner.output()
        # Ground truth: it hovered first (from 1.5 s after the loss to the policy's 3 s it
        # did not move more than a hover), then landed, not far from where it hovered.
        hover = field.samples[killed_at + 30 : killed_at + 55]
        xs = np.array([s.positions[0] for s in hover])
        assert np.ptp(xs[:, 0]) < STILL_HOVERING_M, np.ptp(xs[:, 0])
        await field.wait_until(lambda: not field.samples[-1].in_air[0], MODE_REPORTED_S,
                               "on the ground")  # fmt: skip
        assert distance(field.position(1)[:2], xs[-1][:2]) < LANDED_BELOW_M
        lost = [t for t in runner.ticks() if t["phase"] == "fly" and not t["bus_connected"]]
        actions = [t["action"] for t in lost]
        assert actions and set(actions[:-1]) == {"hover"} and actions[-1] == "land", actions
