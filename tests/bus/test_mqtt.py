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




# --- the states' read past paho (flight/bus/_mqtt.py, split_qos0_publishes) -----------------


def _remaining_length(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def publish_packet(
    topic_name: bytes, payload: bytes, *, qos: int = 0, retain: bool = False, mid: int = 1
) -> bytes:
    """An MQTT 3.1.1 PUBLISH packet as a broker sends it."""
    body = len(topic_name).to_bytes(2, "big") + topic_name
    if qos:
        body += mid.to_bytes(2, "big")
    body += payload
    return bytes([0x30 | qos << 1 | int(retain)]) + _remaining_length(len(body)) + body


def test_complete_qos0_publishes_are_split_as_paho_reads_them() -> None:
    from paho.mqtt._packet import decode_publish
    from paho.mqtt.enums import MQTTProtocolVersion

    from flight.bus._mqtt import split_qos0_publishes

    packets = [
        publish_packet(b"vlc/default/drones/2/state", b'{"v":2}'),
        publish_packet(b"vlc/default/drones/3/state", b"x" * 300, retain=True),  # 2-byte length
        publish_packet(b"vlc/default/drones/4/state", b""),  # an empty payload: a peer left
        publish_packet("vlc/d\u00e9faut/drones/5/state".encode(), b"\x00\xff" * 9000),  # 3 bytes
    ]
    taken, messages = split_qos0_publishes(b"".join(packets))
    assert taken == sum(map(len, packets))
    for packet, (topic_name, payload, retained) in zip(packets, messages, strict=True):
        header_len = 1 + len(_remaining_length(len(packet) - 1))
        while len(_remaining_length(len(packet) - header_len)) + 1 != header_len:
            header_len += 1
        paho = decode_publish(packet[0], packet[header_len:], MQTTProtocolVersion.MQTTv311)
        assert (topic_name, payload, retained) == (paho.topic.decode(), paho.payload, paho.retain)


@pytest.mark.parametrize(
    ("odd", "at_end"),
    [
        (publish_packet(b"vlc/default/drones/2/status", b"{}", qos=1), False),  # paho acks it
        (b"\xd0\x00", False),  # a ping response
        (publish_packet(b"vlc/\xff/state", b"{}"), False),  # a topic that is not UTF-8
        (b"\x30\xff\xff\xff\xff\x01", False),  # a length of 5 bytes: malformed
        (b"\x30\x01\x00", False),  # too short for its topic's length
        (b"\x30\x03\x00\x05a", False),  # a topic longer than the packet
        (publish_packet(b"vlc/default/drones/2/state", b"{}")[:-1], True),  # not all here yet
        (b"\x30", True),  # only the first byte here
        (b"\x30\xff\xff", True),  # the length not all here
    ],
    ids=["qos1", "pingresp", "topic-not-utf8", "length-5-bytes", "no-topic-length",
         "topic-too-long", "incomplete", "header-only", "length-incomplete"],
)  # fmt: skip
def test_the_split_stops_where_paho_must_read(odd: bytes, at_end: bool) -> None:
    from flight.bus._mqtt import split_qos0_publishes

    head = publish_packet(b"vlc/default/drones/2/state", b'{"v":2}')
    after = b"" if at_end else publish_packet(b"vlc/default/drones/3/state", b"later")
    taken, messages = split_qos0_publishes(head + odd + after)
    # The packet at the front is taken; from the odd one on, nothing (paho reads it next).
    assert taken == len(head)
    assert messages == [("vlc/default/drones/2/state", b'{"v":2}', False)]
    assert split_qos0_publishes(odd + after) == (0, [])


async def test_a_burst_waiting_in_the_socket_is_delivered_whole_and_in_order(
    buses: Buses, mosquitto: MosquittoBroker
) -> None:
    # 7 peers' states (QoS 0) and status markers (QoS 1: paho's part) sent while this drone's
    # event loop is blocked: they wait in its socket and are read in a few wake-ups.
    import paho.mqtt.client as mqtt

    from flight._wire import encode_state, encode_status, topic

    b = await buses(1)
    await b.publish(state(1, 0))
    await eventually(lambda: b.stats.own_echoes >= 1, "drone 1's own state back")
    assert b.read_counts[0], "this paho lacks what the fast read needs: it reads as before"
    sender = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
    sender.connect(mosquitto.host, mosquitto.port)
    sender.loop_start()
    received_before, reads_before = b.stats.received, b.read_counts
    try:
        infos = []
        for seq in range(60):
            for drone_id in range(2, 9):
                payload = encode_state(state(drone_id, seq), "s" + str(drone_id))
                infos.append(sender.publish(topic(b.prefix, drone_id, "state"), payload, 0))
            if seq % 20 == 0:
                for drone_id in range(2, 9):
                    status = encode_status(drone_id, "s" + str(drone_id), time.time(), online=True)
                    infos.append(sender.publish(topic(b.prefix, drone_id, "status"), status, 1))
        for info in infos:
            info.wait_for_publish(5.0)
        time.sleep(0.3)  # block this loop: the broker's deliveries wait in the socket
    finally:
        sender.loop_stop()
        sender.disconnect()
    await eventually(lambda: b.stats.received - received_before == 7 * 60, "all 420 states")
    assert b.stats.status_received == 7 * 3
    assert b.stats.dropped == 0 and b.stats.dropped_stale_seq == 0  # in order, none lost
    assert [p.state.seq for p in b.peers()] == [59] * 7
    _, reads, messages = b.read_counts
    assert messages - reads_before[2] >= 7 * 60
    assert reads - reads_before[1] < (messages - reads_before[2]) / 2  # batched wake-ups
    # The own echo still comes (the silent-broker watchdog), through the same read.
    echoes = b.stats.own_echoes
    await b.publish(state(1, 1))
    await eventually(lambda: b.stats.own_echoes > echoes, "drone 1's next echo")
    assert b.connected


async def test_a_state_the_socket_takes_only_in_part_is_finished_when_it_is_writable(
    buses: Buses,
) -> None:
    # publish_state writes a state in the call that queues it; a socket that takes only part
    # of it (full) leaves the rest to aiomqtt's writer, and the state is still sent whole.
    a = await buses(1)
    b = await buses(2)
    client = a._current
    assert client is not None
    paho = client._client
    real_send = paho._sock_send
    short: list[int] = []

    def send_part(buf: Any) -> int:
        if not short:
            short.append(len(buf))
            return real_send(buf[:7])
        return real_send(buf)

    paho._sock_send = send_part  # type: ignore[method-assign]
    try:
        await a.publish(state(1, 0, pos=(1.5, 6.0, 3.0)))
        await eventually(lambda: peer_of(b, 1) is not None, "drone 1's state at drone 2")
    finally:
        paho._sock_send = real_send  # type: ignore[method-assign]
    assert short, "the state was not written in the publishing call"
    assert peer_of(b, 1).state.position == (1.5, 6.0, 3.0)
    assert (a.stats.sent, a.stats.publish_failed) == (1, 0)
    await a.publish(state(1, 1))
    await eventually(lambda: a.stats.sent == 2, "the next state")
    assert not paho.want_write()


async def test_a_state_the_socket_never_takes_fails_after_the_publish_timeout(
    buses: Buses,
) -> None:
    a = await buses(1, publish_timeout_s=0.2)
    client = a._current
    assert client is not None
    paho = client._client
    real_send = paho._sock_send

    def full(buf: Any) -> int:
        raise BlockingIOError

    paho._sock_send = full  # type: ignore[method-assign]
    try:
        await a.publish(state(1, 0))
        await eventually(lambda: a.stats.publish_failed == 1, "the publish to time out")
    finally:
        paho._sock_send = real_send  # type: ignore[method-assign]
    assert a.stats.sent == 0
    # Once the socket takes it, the queued packet goes out and the link carries on.
    await a.publish(state(1, 1))
    await eventually(lambda: a.stats.sent == 1, "the next state once the socket takes it")
    assert a.connected


async def test_the_read_past_paho_is_for_mqtt_3_only() -> None:
    # MQTT 5 PUBLISH packets carry properties after the topic: read as 3.1.1 they would give
    # wrong payloads, so such a client reads every packet through paho.
    from aiomqtt import ProtocolVersion

    from flight.bus._mqtt import _InlineClient

    def deliver(_t: str, _p: object, _r: bool) -> None:
        pass

    assert _InlineClient(deliver, "127.0.0.1").fast_path
    v5 = _InlineClient(deliver, "127.0.0.1", protocol=ProtocolVersion.V5)
    assert not v5.fast_path
