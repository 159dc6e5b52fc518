"""The StateBus contract, one suite run over every backend (python-can's back-to-back style).

Each scenario is what the runner depends on whatever carries the states: the in-process
``VirtualStateBus`` with a test clock, and ``MqttStateBus`` through a real Mosquitto broker
on a free loopback port. What only one backend does (the virtual bus's hand-moved clock and
outages, MQTT's latency, reconnects and last will from a killed process) stays in
tests/bus/test_virtual.py and tests/bus/test_mqtt.py.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import aiomqtt
import pytest

from flight import DroneState, Mode
from flight._state import CameraMeasurement
from flight._wire import encode_measurement, encode_state
from flight.bus import MqttStateBus, StateBus, VirtualBus, VirtualStateBus
from tests.mqtt_broker import MosquittoBroker

REPO = Path(__file__).resolve().parents[2]


class Backend:
    """Opens started, connected buses of one kind and closes them after the test."""

    name = ""

    def __init__(self) -> None:
        self.open: list[StateBus] = []

    async def bus(self, drone_id: int, **kwargs: Any) -> StateBus:
        raise NotImplementedError

    def wall(self) -> float:
        """Now by the senders' wall clock (their states' stamps)."""
        return time.time()

    async def until(self, predicate: Callable[[], bool], what: str) -> None:
        """Wait for a condition; the timeout only bounds a failing test, it is no speed target."""
        deadline = time.monotonic() + 5.0
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"gave up after 5 s waiting for {what}")
            await asyncio.sleep(0.01)

    async def pace(self) -> None:
        """Between two states of one drone: the control period where delivery takes time."""

    async def inject(self, topic: str, payload: bytes) -> None:
        """Publish a raw payload, as a foreign client would."""
        raise NotImplementedError

    async def killed_peer(self, drone_id: int, pos: tuple[float, float, float],
                          seen_by: StateBus) -> None:
        """A drone holding at ``pos``, seen online by ``seen_by``, then gone without goodbye."""
        raise NotImplementedError

    async def close_all(self) -> None:
        for bus in self.open:
            await bus.close()


class Virtual(Backend):
    name = "virtual"

    def __init__(self) -> None:
        super().__init__()
        self.hub = VirtualBus()
        self.now = 1000.0

    def clock(self) -> float:
        return self.now

    def wall(self) -> float:
        return self.now

    async def bus(self, drone_id: int, **kwargs: Any) -> StateBus:
        bus = VirtualStateBus(self.hub, drone_id, clock=self.clock, wall_clock=self.clock,
                              **kwargs)
        await bus.start()
        self.open.append(bus)
        return bus

    async def inject(self, topic: str, payload: bytes) -> None:
        self.hub.inject(topic, payload)

    async def killed_peer(self, drone_id: int, pos: tuple[float, float, float],
                          seen_by: StateBus) -> None:
        peer = await self.bus(drone_id)
        await peer.publish(state(drone_id, 0, self.wall(), pos=pos, mode=Mode.HOLD))
        assert peer_of(seen_by, drone_id).state.online
        assert isinstance(peer, VirtualStateBus)
        peer.kill()
        self.open.remove(peer)


class Mqtt(Backend):
    name = "mqtt"

    def __init__(self, broker: MosquittoBroker) -> None:
        super().__init__()
        self.broker = broker

    async def bus(self, drone_id: int, **kwargs: Any) -> StateBus:
        bus = MqttStateBus(drone_id, self.broker.host, self.broker.port, **kwargs)
        await bus.start()
        self.open.append(bus)
        await bus.wait_connected(10.0)
        return bus

    async def pace(self) -> None:
        # At the control rate: back to back, the outbox keeps only the newest state.
        await asyncio.sleep(0.05)

    async def inject(self, topic: str, payload: bytes) -> None:
        async with aiomqtt.Client(self.broker.host, self.broker.port) as raw:
            await raw.publish(topic, payload, qos=1)

    async def killed_peer(self, drone_id: int, pos: tuple[float, float, float],
                          seen_by: StateBus) -> None:
        # A process of its own, so that it can die without a DISCONNECT: the broker sees the
        # socket close and publishes the drone's last will.
        process = subprocess.Popen(
            [sys.executable, "-m", "tests.bus._peer_process", "--port", str(self.broker.port),
             "--drone-id", str(drone_id), "--pos", ",".join(str(v) for v in pos)],
            cwd=REPO, stdout=subprocess.PIPE, text=True,
        )
        try:
            assert process.stdout is not None
            line = await asyncio.wait_for(asyncio.to_thread(process.stdout.readline), 20.0)
            assert line.strip() == "ready"
            await self.until(lambda: peer_of(seen_by, drone_id) is not None, "the drone's state")
            assert peer_of(seen_by, drone_id).state.online
        finally:
            process.kill()  # SIGKILL
            process.wait(10.0)


@pytest.fixture(params=["virtual", "mqtt"])
async def backend(request: pytest.FixtureRequest) -> AsyncIterator[Backend]:
    made: Backend = (
        Virtual() if request.param == "virtual" else Mqtt(request.getfixturevalue("mosquitto"))
    )
    yield made
    await made.close_all()


def state(
    drone_id: int,
    seq: int,
    stamp: float,
    *,
    pos: tuple[float, float, float] = (0.0, 5.0, 3.0),
    mode: Mode = Mode.CRUISE,
) -> DroneState:
    return DroneState(drone_id, seq, stamp, pos, (0.0, 0.0, 0.0), (3.0, 5.0, 4.0), mode)


def peer_of(bus: StateBus, drone_id: int) -> Any:
    for peer in bus.peers():
        if peer.state.drone_id == drone_id:
            return peer
    return None


async def test_states_are_exchanged_and_own_ones_ignored(backend: Backend) -> None:
    a, b = await backend.bus(1), await backend.bus(2)
    for seq in range(10):
        await a.publish(state(1, seq, backend.wall(), pos=(1.0, 5.0 + seq * 0.01, 3.0)))
        await b.publish(state(2, seq, backend.wall()))
        await backend.pace()
    await backend.until(lambda: b.stats.received == 10, "all 10 states of drone 1 at drone 2")
    await backend.until(lambda: a.stats.received == 10, "all 10 states of drone 2 at drone 1")
    assert [p.state.drone_id for p in a.peers()] == [2]
    assert [p.state.drone_id for p in b.peers()] == [1]
    assert peer_of(b, 1).state.position == pytest.approx((1.0, 5.09, 3.0))
    assert a.stats.own_echoes >= 1
    assert a.stats.sent == 10 and a.stats.dropped == 0 and b.stats.dropped == 0


async def test_a_late_joiner_gets_the_retained_state_but_never_as_fresh(
    backend: Backend,
) -> None:
    a = await backend.bus(1)
    await a.publish(state(1, 3, backend.wall(), pos=(2.0, 8.0, 3.0)))
    await backend.until(lambda: a.stats.own_echoes >= 1, "drone 1's own state back")
    late = await backend.bus(2)
    await backend.until(lambda: peer_of(late, 1) is not None, "the retained state of drone 1")
    peer = peer_of(late, 1)
    assert peer.state.position == (2.0, 8.0, 3.0)
    # Known only from a replay: where it was, not when, so waited for as stale.
    assert peer.replayed and [p.state.drone_id for p in late.stale_peers(0.5)] == [1]
    assert late.stats.retained_received == 1
    await a.publish(state(1, 4, backend.wall(), pos=(2.0, 8.1, 3.0)))
    await backend.until(lambda: peer_of(late, 1).state.seq == 4, "a live state of drone 1")
    assert peer_of(late, 1).age_s < 1.0 and late.stale_peers(0.5) == []


async def test_a_killed_drone_stays_an_obstacle_offline_at_its_last_position(
    backend: Backend,
) -> None:
    b = await backend.bus(2)
    await backend.killed_peer(1, (1.5, 6.0, 3.0), seen_by=b)
    await backend.until(lambda: not peer_of(b, 1).state.online, "drone 1's last will")
    assert peer_of(b, 1).state.position == (1.5, 6.0, 3.0)
    assert b.stale_peers(0.5) == []  # offline: not waited for, but still in peers()
    # A drone joining later learns both its last position and that it is offline.
    late = await backend.bus(3)
    await backend.until(lambda: peer_of(late, 1) is not None, "retained state for a late joiner")
    await backend.until(lambda: not peer_of(late, 1).state.online, "the will for a late joiner")
    assert peer_of(late, 1).state.position == (1.5, 6.0, 3.0)


def raw_state(**changes: Any) -> bytes:
    obj = json.loads(encode_state(state(1, 50, 1_765_000_000.0), "1nject"))
    obj.update(changes)
    return json.dumps(obj).encode()


@pytest.mark.parametrize(
    ("topic", "payload", "counter"),
    [
        ("vlc/default/drones/1/state", b"{garbage", "dropped_malformed"),
        ("vlc/default/drones/1/state", b"{" + b" " * 2000 + b"}", "dropped_oversized"),
        ("vlc/default/drones/1/state", raw_state(v=3), "dropped_version"),
        ("vlc/default/drones/1/state", raw_state(pos=[float("nan"), 0, 0]), "dropped_non_finite"),
        ("vlc/default/drones/1/state", raw_state(vel=[float("nan"), 0, 0]), "dropped_non_finite"),
        ("vlc/default/drones/1/state", raw_state(id=7), "dropped_id_mismatch"),
        ("vlc/default/drones/01/state", raw_state(), "dropped_bad_topic"),
        ("vlc/default/drones/007/state", raw_state(), "dropped_bad_topic"),
        ("vlc/default/drones/1/status", raw_state(), "dropped_malformed"),
        ("vlc/default/drones/1/state", raw_state(sigma=[-1.0, 0.0]), "dropped_malformed"),
        ("vlc/default/drones/1/state", raw_state(sigma=[float("nan"), 0]), "dropped_non_finite"),
        (
            "vlc/default/drones/1/state",
            encode_measurement(CameraMeasurement(1, "cam0", 1, 1.0, (1.0, 2.0), (3.0, 3.0), 1.0)),
            "dropped_malformed",
        ),
    ],
)
async def test_bad_payloads_are_dropped_counted_and_harmless(
    backend: Backend, topic: str, payload: bytes, counter: str
) -> None:
    a, b = await backend.bus(1), await backend.bus(2)
    await a.publish(state(1, 0, backend.wall(), pos=(1.0, 5.0, 3.0)))
    await backend.until(lambda: peer_of(b, 1) is not None, "a good state first")
    await backend.inject(topic, payload)
    await backend.until(lambda: b.stats.dropped == 1, "the bad payload dropped")
    assert getattr(b.stats, counter) == 1
    assert peer_of(b, 1).state.position == (1.0, 5.0, 3.0)
    await backend.pace()
    await a.publish(state(1, 1, backend.wall(), pos=(1.1, 5.0, 3.0)))
    await backend.until(lambda: peer_of(b, 1).state.position == (1.1, 5.0, 3.0),
                        "a good state after the bad one")
    assert b.connected and [p.state.drone_id for p in b.peers()] == [1]


async def test_a_clean_close_leaves_an_offline_obstacle_and_leaving_forgets(
    backend: Backend,
) -> None:
    a, c, b = await backend.bus(1), await backend.bus(3), await backend.bus(2)
    await a.publish(state(1, 0, backend.wall(), pos=(1.0, 5.0, 3.0), mode=Mode.HOLD))
    await c.publish(state(3, 0, backend.wall(), pos=(-1.0, 5.0, 3.0), mode=Mode.LANDED))
    await backend.until(lambda: len(b.peers()) == 2, "both peers")
    await a.close()
    await c.close(leave=True)
    assert not a.connected
    await backend.until(lambda: not peer_of(b, 1).state.online, "drone 1's goodbye")
    await backend.until(lambda: peer_of(b, 3) is None, "drone 3 leaving")
    assert peer_of(b, 1).state.position == (1.0, 5.0, 3.0)
    assert b.stats.peers_left == 1
    late = await backend.bus(4)
    await backend.until(lambda: peer_of(late, 1) is not None, "drone 1's retained state")
    await asyncio.sleep(0.2)  # long enough for a wrongly kept retained state of drone 3
    assert [p.state.drone_id for p in late.peers()] == [1]
    assert not peer_of(late, 1).state.online


async def test_a_restarted_peer_counting_from_zero_again_is_accepted(backend: Backend) -> None:
    b = await backend.bus(2)
    first = await backend.bus(1)
    for seq in range(5):
        await first.publish(state(1, seq, backend.wall(), pos=(1.0, 5.0, 3.0)))
        await backend.pace()
    await backend.until(lambda: b.stats.received == 5, "the first run's states")
    await first.close()
    again = await backend.bus(1)
    await again.publish(state(1, 0, backend.wall(), pos=(2.0, 6.0, 3.0)))
    await backend.until(lambda: peer_of(b, 1).state.position == (2.0, 6.0, 3.0), "the new run")
    assert peer_of(b, 1).state.seq == 0
    assert peer_of(b, 1).state.online  # the old run's goodbye does not mark the new run offline
    assert b.stats.dropped_stale_seq == 0
