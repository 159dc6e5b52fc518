"""docs/mqtt.md's Mosquitto configuration, run as written: credentials and a per-drone ACL."""

from __future__ import annotations

import asyncio
import re
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import aiomqtt
import pytest

from flight import DroneState, Mode
from flight._wire import encode_state
from flight.bus import BrokerUnavailable, MqttStateBus
from tests.mqtt_broker import BrokerFactory, MosquittoBroker

DOC = Path(__file__).resolve().parents[2] / "docs" / "mqtt.md"
PASSWORDS = {"drone1": "pw-one", "drone2": "pw-two", "drone3": "pw-three", "ground": "pw-g"}


def doc_file(name: str) -> str:
    """The fenced block that follows ``<!-- file: NAME -->`` in docs/mqtt.md."""
    found = re.search(
        rf"<!-- file: {re.escape(name)} -->\n```[^\n]*\n(.*?)```", DOC.read_text(), re.DOTALL
    )
    assert found, f"docs/mqtt.md has no block marked <!-- file: {name} -->"
    return found.group(1)


def passwd_binary() -> str:
    for candidate in ("/usr/bin/mosquitto_passwd", "/usr/sbin/mosquitto_passwd"):
        if Path(candidate).exists():
            return candidate
    raise RuntimeError("mosquitto_passwd is missing: apt-get install mosquitto")


@pytest.fixture
def secured(mosquitto_factory: BrokerFactory, tmp_path: Path) -> MosquittoBroker:
    config = doc_file("mosquitto.conf")
    acl = tmp_path / "vlc.acl"
    acl.write_text(doc_file("vlc.acl"))
    passwd = tmp_path / "vlc.passwd"
    passwd.touch(mode=0o600)
    for user, password in PASSWORDS.items():
        subprocess.run([passwd_binary(), "-b", str(passwd), user, password], check=True)
    # Only where it listens, the file locations and the logging differ from the document.
    assert "listener 1883\n" in config
    config = config.replace("listener 1883\n", "")
    config = config.replace("/etc/mosquitto/vlc.passwd", str(passwd))
    config = config.replace("/etc/mosquitto/vlc.acl", str(acl))
    return mosquitto_factory(config=config)


def state(drone_id: int, seq: int, pos: tuple[float, float, float]) -> DroneState:
    return DroneState(drone_id, seq, time.time(), pos, (0.0, 0.0, 0.0), pos, Mode.HOLD)


async def eventually(predicate: Callable[[], bool], what: str, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"gave up after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.01)


def bus(
    broker: MosquittoBroker, drone_id: int, user: str | None, password: str | None
) -> MqttStateBus:
    return MqttStateBus(
        drone_id,
        broker.host,
        broker.port,
        username=user,
        password=password,
        backoff_initial_s=0.2,
        backoff_max_s=0.5,
    )


async def test_drone_2_cannot_publish_on_drone_1s_topic(secured: MosquittoBroker) -> None:
    one = bus(secured, 1, "drone1", PASSWORDS["drone1"])
    async with one:
        await one.wait_connected(10.0)
        async with aiomqtt.Client(
            secured.host, secured.port, username="drone2", password=PASSWORDS["drone2"]
        ) as two:
            forged = encode_state(state(1, 999, (0.0, 1.0, 0.0)), "f0rged")
            await two.publish("vlc/default/drones/1/state", forged, qos=1)
            await two.publish("vlc/default/drones/1/status", b"", qos=1, retain=True)
            # Drone 2's own topic is allowed; it is sent after the forgeries on the same
            # connection, so once it has arrived the forgeries would have too.
            own = encode_state(state(2, 0, (1.0, 6.0, 3.0)), "g3nuine")
            await two.publish("vlc/default/drones/2/state", own, qos=1)
        await eventually(lambda: any(p.state.drone_id == 2 for p in one.peers()), "drone 2")
        assert [p.state.drone_id for p in one.peers()] == [2]
        assert one.stats.duplicate_id_seen == 0 and one.stats.dropped == 0
        assert "Denied PUBLISH" in secured.log()  # the broker refused it, not chance


async def test_drones_with_their_own_credentials_exchange_states(
    secured: MosquittoBroker,
) -> None:
    one = bus(secured, 1, "drone1", PASSWORDS["drone1"])
    two = bus(secured, 2, "drone2", PASSWORDS["drone2"])
    async with one, two:
        await one.wait_connected(10.0)
        await two.wait_connected(10.0)
        for seq in range(3):
            await one.publish(state(1, seq, (1.0, 5.0, 3.0)))
            await two.publish(state(2, seq, (-1.0, 5.0, 3.0)))
            await asyncio.sleep(0.05)
        await eventually(lambda: len(one.peers()) == 1 and len(two.peers()) == 1, "exchange")
        assert one.connected and two.connected
        ground = MqttStateBus(
            9, secured.host, secured.port, username="ground", password=PASSWORDS["ground"]
        )
        async with ground:
            await ground.wait_connected(10.0)
            await eventually(lambda: len(ground.peers()) == 2, "the ground station's view")


async def test_a_drone_flying_under_another_drones_name_is_not_connected(
    secured: MosquittoBroker,
) -> None:
    # Drone 1's software given drone 2's credentials: its states are denied, never echoed.
    wrong = bus(secured, 1, "drone2", PASSWORDS["drone2"])
    async with wrong:
        # Mosquitto 2.0 accepts the connection (and would deny the will when it fires).
        await wrong.wait_connected(10.0)
        seq = 0
        deadline = time.monotonic() + 5.0
        while wrong.connected and time.monotonic() < deadline:
            await wrong.publish(state(1, seq, (0.0, 5.0, 3.0)))
            seq += 1
            await asyncio.sleep(0.05)
        assert not wrong.connected
        assert wrong.stats.sent > 0


@pytest.mark.parametrize(
    ("user", "password"),
    [(None, None), ("drone1", "wrong"), ("nobody", "pw-one")],
    ids=["anonymous", "wrong-password", "unknown-user"],
)
async def test_credentials_are_required(
    secured: MosquittoBroker, user: str | None, password: str | None
) -> None:
    intruder = bus(secured, 1, user, password)
    async with intruder:
        with pytest.raises(BrokerUnavailable, match="[Nn]ot authori[sz]ed"):
            await intruder.wait_connected(2.0)
        assert intruder.stats.connect_failures >= 1
        assert intruder.stats.connects == 0
