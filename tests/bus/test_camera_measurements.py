"""The camera's measurements through a real Mosquitto: published by the replay tool (from the
simulator's camera model and from a recording), received, refused and counted when malformed."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

import aiomqtt

from flight._state import CameraMeasurement
from flight._wire import encode_measurement, encode_state, measurement_subscription
from flight.bus import MeasurementTable
from flight.replay_camera import measurements_from_scenario
from flight.scenario import load_scenario
from tests.mqtt_broker import MosquittoBroker

REPO = Path(__file__).resolve().parents[2]
PREFIX = "vlc/default"


def measurement(drone_id: int, frame: int) -> CameraMeasurement:
    return CameraMeasurement(drone_id, "cam0", frame, 1000.0 + frame, (320.5, 200.0),
                             (12.0, 12.0), 1.0)  # fmt: skip


SHORT = """
[sim]
drones = 3
max_time_s = 1.5
camera_miss_rate = 0.2
"""


async def _collect(
    broker: MosquittoBroker, table: MeasurementTable, command: list[str], quiet_s: float = 1.0
) -> subprocess.CompletedProcess[bytes]:
    """Subscribe, run ``command`` (the publisher), and feed every message to ``table`` until
    none has come for ``quiet_s``."""
    async with aiomqtt.Client(broker.host, broker.port) as client:
        await client.subscribe(measurement_subscription(PREFIX), qos=0)
        proc = await asyncio.create_subprocess_exec(
            *command,
            cwd=REPO,
            env=dict(os.environ, PYTHONPATH=str(REPO)),
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
        messages = client.messages

        async def receive() -> None:
            async for message in messages:
                table.handle(str(message.topic), bytes(message.payload))  # type: ignore[arg-type]

        task = asyncio.create_task(receive())
        out, err = await asyncio.wait_for(proc.communicate(), 60)
        await asyncio.sleep(quiet_s)
        task.cancel()
        assert proc.returncode is not None
        return subprocess.CompletedProcess(command, proc.returncode, out, err)


async def test_the_simulator_s_camera_model_is_replayed_over_mqtt(
    mosquitto: MosquittoBroker, tmp_path: Path
) -> None:
    scenario_path = tmp_path / "short.toml"
    scenario_path.write_text(SHORT, encoding="utf-8")
    made = measurements_from_scenario(load_scenario(scenario_path), seed=3)
    assert {m.drone_id for m in made} == {1, 2, 3}
    table = MeasurementTable(PREFIX)
    proc = await _collect(
        mosquitto,
        table,
        [
            sys.executable,
            "-m",
            "flight.replay_camera",
            "--broker",
            f"mqtt://{mosquitto.host}:{mosquitto.port}",
            "--scenario",
            str(scenario_path),
            "--seed",
            "3",
            "--speed",
            "4",
        ],
    )
    assert proc.returncode == 0, proc.stderr.decode()
    assert f"{len(made)} measurements published" in proc.stdout.decode()
    assert table.stats.received == len(made) and table.stats.dropped == 0
    for drone in (1, 2, 3):
        own = [m for m in made if m.drone_id == drone]
        assert table.latest(drone) == own[-1]
        assert table.recent(drone, 10) == own[-10:]  # what fuse_recent takes, oldest first


async def test_a_recording_is_replayed_and_its_bad_lines_reported(
    mosquitto: MosquittoBroker, tmp_path: Path
) -> None:
    from flight._state import CameraMeasurement

    good = [
        CameraMeasurement(2, "cam0", k, 100.0 + 0.05 * k, (900.0 + k, 500.0), (20.0, 20.0), 1.0)
        for k in range(5)
    ]
    lines = [encode_measurement(m) for m in good]
    lines.insert(2, b'{"v":2,"kind":"measurement","id":2}')  # missing fields
    lines.insert(4, b"not json")
    recording = tmp_path / "frames.jsonl"
    recording.write_bytes(b"\n".join(lines) + b"\n")
    table = MeasurementTable(PREFIX)
    proc = await _collect(
        mosquitto,
        table,
        [
            sys.executable,
            "-m",
            "flight.replay_camera",
            "--broker",
            f"mqtt://{mosquitto.host}:{mosquitto.port}",
            "--file",
            str(recording),
            "--speed",
            "0",
        ],
        quiet_s=0.5,
    )
    assert proc.returncode == 0, proc.stderr.decode()
    err = proc.stderr.decode()
    assert "frames.jsonl:3: malformed" in err and "frames.jsonl:5: malformed" in err
    assert table.stats.received == 5
    assert table.latest(2) == good[-1]


async def test_malformed_measurements_are_refused_and_counted(mosquitto: MosquittoBroker) -> None:
    from flight._state import CameraMeasurement
    from flight.sim import DroneState, Mode

    table = MeasurementTable(PREFIX)
    m = CameraMeasurement(1, "cam0", 9, 50.0, (10.0, 20.0), (5.0, 5.0), 0.5)
    good = json.loads(encode_measurement(m))
    state = DroneState(1, 0, 0.0, (0.0, 8.0, 3.0), (0.0, 0.0, 0.0), (1.0, 8.0, 3.0), Mode.CRUISE)
    bad = [
        ("vlc/default/drones/1/measurement", b"{nope"),
        ("vlc/default/drones/1/measurement", json.dumps({**good, "sigma_px": -1}).encode()),
        ("vlc/default/drones/1/measurement", json.dumps({**good, "px": [1e999, 0]}).encode()),
        ("vlc/default/drones/1/measurement", json.dumps({**good, "v": 9}).encode()),
        ("vlc/default/drones/2/measurement", encode_measurement(m)),  # id mismatch
        ("vlc/default/drones/1/measurement", encode_state(state, "s1")),  # a state, not ours
        ("vlc/default/drones/1/measurement", b" " * 2000),
    ]
    async with aiomqtt.Client(mosquitto.host, mosquitto.port) as client:
        await client.subscribe(measurement_subscription(PREFIX), qos=1)
        for topic, payload in [*bad, ("vlc/default/drones/1/measurement", encode_measurement(m))]:
            await client.publish(topic, payload, qos=1)
        got = 0
        async with asyncio.timeout(10):
            async for message in client.messages:
                table.handle(str(message.topic), bytes(message.payload))  # type: ignore[arg-type]
                got += 1
                if got == len(bad) + 1:
                    break
    s = table.stats
    assert (
        s.dropped_malformed,
        s.dropped_non_finite,
        s.dropped_version,
        s.dropped_id_mismatch,
        s.dropped_oversized,
    ) == (3, 1, 1, 1, 1)
    assert s.received == 1 and table.latest(1) == m
    # an older frame than the one held is not taken
    older = json.dumps({**good, "stamp": 49.0}).encode()
    assert table.handle("vlc/default/drones/1/measurement", older) is None
    assert table.stats.older == 1 and table.latest(1) == m
    assert table.handle("vlc/default/drones/1/state", encode_measurement(m)) is None
    assert table.stats.dropped_bad_topic == 1


async def test_a_state_bus_receives_its_own_drone_s_measurements_only(
    mosquitto: MosquittoBroker,
) -> None:
    # What a runner with camera feedback subscribes to, through a real Mosquitto: its own
    # drone's measurement topic; a malformed payload there is refused and counted; another
    # drone's measurements never arrive.
    from flight.bus import MqttStateBus

    bus = MqttStateBus(1, mosquitto.host, mosquitto.port)
    table = bus.listen_measurements()
    async with bus:
        await bus.wait_connected(5.0)
        async with aiomqtt.Client(mosquitto.host, mosquitto.port) as client:
            await client.publish(f"{PREFIX}/drones/1/measurement", b"{not json", qos=1)
            await client.publish(f"{PREFIX}/drones/2/measurement",
                                 encode_measurement(measurement(2, 1)), qos=1)  # fmt: skip
            await client.publish(f"{PREFIX}/drones/1/measurement",
                                 encode_measurement(measurement(1, 7)), qos=1)  # fmt: skip
            for _ in range(100):
                if table.latest(1) is not None:
                    break
                await asyncio.sleep(0.02)
    assert table.latest(1) == measurement(1, 7)
    assert table.latest(2) is None
    assert table.stats.received == 1 and table.stats.dropped_malformed == 1, table.stats
    assert table.stats.dropped == 1
    assert bus.stats.dropped == 0, bus.stats  # nothing of it went to the peer table


async def test_a_state_bus_that_asked_for_every_drone_receives_every_drone_s_measurements(
    mosquitto: MosquittoBroker,
) -> None:
    # What a runner with camera feedback subscribes to since it places its silent holding
    # peers by the camera (flight.estimate.corrected_peer): every drone's measurements, each
    # checked against its topic; a measurement of drone 3 on drone 2's topic is refused.
    from flight.bus import MqttStateBus

    bus = MqttStateBus(1, mosquitto.host, mosquitto.port)
    table = bus.listen_measurements(every_drone=True)
    assert f"{PREFIX}/drones/+/measurement" in bus.filters()
    async with bus:
        await bus.wait_connected(5.0)
        async with aiomqtt.Client(mosquitto.host, mosquitto.port) as client:
            await client.publish(f"{PREFIX}/drones/2/measurement",
                                 encode_measurement(measurement(3, 2)), qos=1)  # fmt: skip
            await client.publish(f"{PREFIX}/drones/2/measurement",
                                 encode_measurement(measurement(2, 1)), qos=1)  # fmt: skip
            await client.publish(f"{PREFIX}/drones/1/measurement",
                                 encode_measurement(measurement(1, 7)), qos=1)  # fmt: skip
            for _ in range(100):
                if table.latest(1) is not None and table.latest(2) is not None:
                    break
                await asyncio.sleep(0.02)
    assert table.latest(1) == measurement(1, 7)
    assert table.latest(2) == measurement(2, 1)
    assert table.latest(3) is None
    assert table.stats.received == 2 and table.stats.dropped_id_mismatch == 1, table.stats
    assert bus.stats.dropped == 0, bus.stats


async def test_a_state_bus_that_did_not_ask_receives_no_measurements(
    mosquitto: MosquittoBroker,
) -> None:
    from flight.bus import MqttStateBus

    bus = MqttStateBus(1, mosquitto.host, mosquitto.port)
    async with bus:
        await bus.wait_connected(5.0)
        async with aiomqtt.Client(mosquitto.host, mosquitto.port) as client:
            await client.publish(f"{PREFIX}/drones/1/measurement", b"{not json", qos=1)
        await asyncio.sleep(0.3)
    assert bus.measurements.stats.received == 0 and bus.measurements.stats.dropped == 0
    assert bus.stats.dropped == 0, bus.stats
