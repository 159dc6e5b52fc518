"""The MQTT bus against a real Mosquitto broker on a free loopback port: what only MQTT does
(latency through a broker, reconnects, a hung broker). The contract every bus keeps is
tests/bus/test_contract.py's, run over this bus too."""

from __future__ import annotations

import asyncio
import statistics
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest

from flight import DroneState, Mode
from flight.bus import BrokerUnavailable, MqttStateBus
from tests.mqtt_broker import BrokerFactory, MosquittoBroker, free_port

REPO = Path(__file__).resolve().parents[2]


def state(drone_id: int, seq: int, pos: tuple[float, float, float] = (0.0, 5.0, 3.0)) -> DroneState:
    return DroneState(
        drone_id, seq, time.time(), pos, (0.0, 0.0, 0.0), (3.0, 5.0, 4.0), Mode.CRUISE
    )


async def eventually(predicate: Callable[[], bool], what: str, timeout_s: float = 5.0) -> None:
    """Wait for a condition; the timeout only bounds a failing test, it is no speed target."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"gave up after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.01)


def peer_of(bus: MqttStateBus, drone_id: int) -> Any:
    for peer in bus.peers():
        if peer.state.drone_id == drone_id:
            return peer
    return None


class Buses:
    """Opens buses on one broker and closes them all at the end of the test."""

    def __init__(self, broker: MosquittoBroker) -> None:
        self.broker = broker
        self.open: list[MqttStateBus] = []

    async def __call__(self, drone_id: int, **kwargs: Any) -> MqttStateBus:
        bus = MqttStateBus(drone_id, self.broker.host, self.broker.port, **kwargs)
        await bus.start()
        self.open.append(bus)
        await bus.wait_connected(10.0)
        return bus


@pytest.fixture
async def buses(mosquitto: MosquittoBroker) -> AsyncIterator[Buses]:
    made = Buses(mosquitto)
    yield made
    for bus in made.open:
        await bus.close()


async def test_a_state_arrives_within_a_control_period(buses: Buses) -> None:
    # What the states are and who sees them is the contract (tests/bus/test_contract.py);
    # here only how long they take through a real broker.
    latencies: list[float] = []
    a = await buses(1)
    b = await buses(2, on_state=lambda s: latencies.append(time.time() - s.stamp))
    for seq in range(40):
        await a.publish(state(1, seq, pos=(1.0, 5.0 + seq * 0.01, 3.0)))
        await asyncio.sleep(0.05)
    await eventually(lambda: b.stats.received == 40, "all 40 states of drone 1 at drone 2")
    # Publish to receive through the broker, well inside one 20 Hz control period (50 ms);
    # benchmarks/bus_latency.py measures it properly.
    assert statistics.median(latencies) < 0.05


async def test_a_retained_state_is_aged_by_its_stamp(buses: Buses) -> None:
    a = await buses(1)
    await a.publish(state(1, 0, pos=(2.0, 8.0, 3.0)))
    await eventually(lambda: a.stats.own_echoes >= 2, "drone 1's own state back")
    late = await buses(2)
    await eventually(lambda: peer_of(late, 1) is not None, "the retained state of drone 1")
    # Replayed, so stale whatever its age (the contract); the age is the sender's stamp's.
    assert 0.0 <= peer_of(late, 1).age_s < 5.0


@pytest.mark.parametrize("how", ["stop", "kill"])
async def test_broker_stopped_and_restarted_on_the_same_port(
    buses: Buses, mosquitto: MosquittoBroker, how: str
) -> None:
    a = await buses(1, backoff_max_s=0.5)
    b = await buses(2, backoff_max_s=0.5)
    await a.publish(state(1, 0))
    await eventually(lambda: peer_of(b, 1) is not None, "drone 1 before the outage")
    port = mosquitto.port
    if how == "stop":
        mosquitto.stop()
    else:
        mosquitto.kill()  # no goodbye from the broker: the kernel resets the connections
    await eventually(lambda: not a.connected and not b.connected, "both buses to notice", 2.0)
    await asyncio.sleep(0.6)
    mosquitto.start()
    assert mosquitto.port == port
    await a.wait_connected(10.0)
    await b.wait_connected(10.0)
    assert a.stats.reconnects == 1 and b.stats.reconnects == 1
    assert a.stats.disconnects == 1
    assert peer_of(b, 1).age_s > 0.6  # the pre-outage state is not fresh
    await a.publish(state(1, 1, pos=(1.0, 7.0, 3.0)))
    await eventually(lambda: peer_of(b, 1).state.seq == 1, "drone 1 after the restart")
    assert peer_of(b, 1).age_s < 1.0
    assert peer_of(b, 1).state.online


async def test_retained_replay_after_reconnect_does_not_refresh_a_state(
    mosquitto_factory: BrokerFactory, tmp_path: Path
) -> None:
    broker = mosquitto_factory(
        config=f"allow_anonymous true\npersistence true\npersistence_location {tmp_path}/\n"
    )
    a = MqttStateBus(1, broker.host, broker.port, backoff_max_s=0.5)
    b = MqttStateBus(2, broker.host, broker.port, backoff_max_s=0.5)
    async with a, b:
        await a.wait_connected(10.0)
        await b.wait_connected(10.0)
        await a.publish(state(1, 5))
        await eventually(lambda: peer_of(b, 1) is not None, "drone 1 before the outage")
        broker.stop()  # persistence keeps the retained state across the restart
        await asyncio.sleep(0.5)
        broker.start()
        await b.wait_connected(10.0)
        await eventually(lambda: b.stats.retained_replays >= 1, "the retained replay")
        assert peer_of(b, 1).state.seq == 5
        assert peer_of(b, 1).age_s > 0.5


async def test_a_hung_broker_is_noticed_by_the_missing_echo(
    buses: Buses, mosquitto: MosquittoBroker
) -> None:
    # With a 10 s keepalive MQTT itself would take 10 to 20 s to notice.
    a = await buses(1, echo_timeout_s=0.3, keepalive_s=10)
    seq = 0
    mosquitto.pause()
    try:
        deadline = time.monotonic() + 3.0
        while a.connected and time.monotonic() < deadline:
            await a.publish(state(1, seq))
            seq += 1
            await asyncio.sleep(0.05)
        assert not a.connected  # the socket is still open: only the echo tells
    finally:
        mosquitto.resume()
    await a.publish(state(1, seq))
    await eventually(lambda: a.connected, "the link to come back once the broker answers")


async def test_states_waiting_through_an_outage_are_not_sent_late(
    buses: Buses, mosquitto: MosquittoBroker
) -> None:
    a = await buses(1, backoff_initial_s=0.5, backoff_max_s=0.5)
    mosquitto.stop()
    await eventually(lambda: not a.connected, "the outage")
    for seq in range(3):
        await a.publish(state(1, seq))  # returns at once: nothing to send to
    assert a.stats.publish_replaced == 2
    await asyncio.sleep(0.3)
    mosquitto.start()
    b = await buses(2)
    await a.wait_connected(10.0)
    await eventually(lambda: a.stats.publish_expired == 1, "the old state to expire")
    assert a.stats.sent == 0
    assert peer_of(b, 1) is None



async def test_unreachable_broker_gives_a_clear_error() -> None:
    port = free_port()
    bus = MqttStateBus(1, "127.0.0.1", port)
    async with bus:
        with pytest.raises(BrokerUnavailable) as info:
            await bus.wait_connected(1.0)
    message = str(info.value)
    assert f"mqtt://127.0.0.1:{port}" in message
    assert "within 1 s" in message
    assert "refused" in message.lower()
    assert bus.stats.connect_failures >= 1


