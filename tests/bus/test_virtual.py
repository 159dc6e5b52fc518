"""The receive rules of the in-process virtual bus, driven with a test clock.

What every bus does is tests/bus/test_contract.py's (run over this bus and MQTT); here what
the virtual bus's hand-moved clock and broker switch make testable: ages by the receiver's
clock, stale and duplicate messages dropped, outages that never make an old state look fresh.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from flight import DroneState, Mode
from flight._wire import encode_state, encode_status
from flight.bus import BrokerUnavailable, StateBus, VirtualBus, VirtualStateBus, WireError


class Clock:
    """A clock the test moves by hand (monotonic and wall time alike)."""

    def __init__(self, start: float = 1000.0) -> None:
        self.now = start

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def hub() -> VirtualBus:
    return VirtualBus()


def state(
    drone_id: int,
    seq: int,
    *,
    pos: tuple[float, float, float] = (0.0, 5.0, 3.0),
    stamp: float | None = None,
    **changes: Any,
) -> DroneState:
    fields: dict[str, Any] = {
        "drone_id": drone_id,
        "seq": seq,
        "stamp": 1_765_000_000.0 + seq * 0.05 if stamp is None else stamp,
        "position": pos,
        "velocity": (0.0, 0.0, 0.0),
        "destination": (3.0, 5.0, 4.0),
        "mode": Mode.CRUISE,
    }
    fields.update(changes)
    return DroneState(**fields)


async def make(hub: VirtualBus, drone_id: int, clock: Clock, **kwargs: Any) -> VirtualStateBus:
    bus = VirtualStateBus(hub, drone_id, clock=clock, wall_clock=clock, **kwargs)
    await bus.start()
    return bus


def only_peer(bus: StateBus) -> Any:
    peers = bus.peers()
    assert len(peers) == 1, peers
    return peers[0]



async def test_age_is_by_the_receivers_clock_not_the_senders_stamp(
    hub: VirtualBus, clock: Clock
) -> None:
    a, b = await make(hub, 1, clock), await make(hub, 2, clock)
    await a.publish(state(1, 0, stamp=5.0))  # a sender clock far off from ours
    clock.advance(0.3)
    assert only_peer(b).age_s == pytest.approx(0.3)
    assert b.stale_peers(0.5) == []
    clock.advance(0.3)
    assert [p.state.drone_id for p in b.stale_peers(0.5)] == [1]
    await a.publish(state(1, 1, stamp=5.6))  # stamped as it arrives: no time in transit
    assert b.stale_peers(0.5) == []
    assert only_peer(b).age_s == 0.0


async def test_old_and_duplicate_seq_are_dropped_and_counted(hub: VirtualBus, clock: Clock) -> None:
    a, b = await make(hub, 1, clock), await make(hub, 2, clock)
    await a.publish(state(1, 5, pos=(1.0, 5.0, 3.0)))
    clock.advance(0.2)
    hub.inject(a.state_topic, encode_state(state(1, 5, pos=(9.0, 9.0, 9.0)), a.session))
    hub.inject(a.state_topic, encode_state(state(1, 4, pos=(9.0, 9.0, 9.0)), a.session))
    assert b.stats.dropped_stale_seq == 2
    peer = only_peer(b)
    assert peer.state.position == (1.0, 5.0, 3.0)
    assert peer.age_s == pytest.approx(0.2)  # a replay does not refresh the state



async def test_a_retained_state_is_of_unknown_age(hub: VirtualBus, clock: Clock) -> None:
    # Replayed, so stale (the contract, tests/bus/test_contract.py); the virtual bus knows no
    # transit time for it at all.
    a = await make(hub, 1, clock)
    await a.publish(state(1, 3, pos=(1.0, 6.0, 2.0)))
    clock.advance(10.0)
    late = await make(hub, 2, clock)
    assert only_peer(late).age_s == math.inf  # where it was, not when: never fresh
    await a.publish(state(1, 4))
    assert only_peer(late).age_s == 0.0


async def test_an_offline_peer_returns(hub: VirtualBus, clock: Clock) -> None:
    a, b = await make(hub, 1, clock), await make(hub, 2, clock)
    await a.publish(state(1, 0))
    a.kill()
    clock.advance(1.0)
    back = await make(hub, 1, clock)
    # Online again, but only its old position is known: stale, so waited for.
    assert only_peer(b).state.online
    assert [p.state.drone_id for p in b.stale_peers(0.5)] == [1]
    await back.publish(state(1, 0, stamp=clock.now, pos=(2.0, 6.0, 3.0)))
    assert only_peer(b).state.position == (2.0, 6.0, 3.0)
    assert b.stale_peers(0.5) == []


async def test_a_late_will_of_an_older_run_does_not_mark_the_new_run_offline(
    hub: VirtualBus, clock: Clock
) -> None:
    a, b = await make(hub, 1, clock), await make(hub, 2, clock)
    await a.publish(state(1, 0, stamp=2000.0))
    old_will = encode_status(1, "0ldrun", 1500.0, online=False)
    hub.inject(a.status_topic, old_will, retain=True)
    assert only_peer(b).state.online


async def test_an_offline_marker_newer_than_the_state_applies_whatever_its_run(
    hub: VirtualBus, clock: Clock
) -> None:
    # The peer restarted and died again before its first state: its new will is newer.
    a, b = await make(hub, 1, clock), await make(hub, 2, clock)
    await a.publish(state(1, 0, stamp=2000.0))
    hub.inject(a.status_topic, encode_status(1, "newrun", 2100.0, online=False), retain=True)
    assert not only_peer(b).state.online



async def test_broker_outage_and_return(clock: Clock) -> None:
    hub = VirtualBus(keep_retained=True)
    a, b = await make(hub, 1, clock), await make(hub, 2, clock)
    await a.publish(state(1, 0, pos=(1.0, 5.0, 3.0)))
    hub.stop_broker()
    assert not a.connected and not b.connected
    await a.publish(state(1, 1))  # lost with the link, counted
    assert a.stats.publish_expired == 1
    clock.advance(2.0)
    hub.start_broker()
    assert a.connected and b.connected
    assert b.stats.reconnects == 1
    # The retained replay of the state held before the outage does not refresh it.
    peer = only_peer(b)
    assert peer.age_s == pytest.approx(2.0)
    assert b.stats.retained_replays == 1
    assert [p.state.drone_id for p in b.stale_peers(0.5)] == [1]
    await a.publish(state(1, 2, stamp=1_765_000_002.0))  # stamped now, by its clock
    assert b.stale_peers(0.5) == []


async def test_outage_without_persistence_forgets_retained(clock: Clock) -> None:
    hub = VirtualBus()
    a = await make(hub, 1, clock)
    await a.publish(state(1, 0))
    hub.stop_broker()
    hub.start_broker()
    late = await make(hub, 2, clock)
    assert late.peers() == []


async def test_wait_connected_names_the_cause(hub: VirtualBus, clock: Clock) -> None:
    hub.stop_broker()
    bus = await make(hub, 1, clock)
    with pytest.raises(BrokerUnavailable, match="virtual bus within 0.01 s"):
        await bus.wait_connected(0.01)
    hub.start_broker()
    await bus.wait_connected(0.01)



async def test_another_drone_with_our_id_is_noticed(hub: VirtualBus, clock: Clock) -> None:
    a = await make(hub, 1, clock)
    twin = await make(hub, 1, clock)
    assert a.stats.duplicate_id_seen == 1  # its online marker
    await twin.publish(state(1, 0))
    assert a.stats.duplicate_id_seen == 2
    assert a.peers() == []


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (state(2, 0), "publishes for drone 1"),
        (state(1, 0, position=(math.nan, 0.0, 0.0)), "position"),
    ],
)
async def test_publish_refuses_what_it_cannot_send(
    hub: VirtualBus, clock: Clock, bad: DroneState, message: str
) -> None:
    a = await make(hub, 1, clock)
    with pytest.raises(ValueError, match=message):
        await a.publish(bad)


async def test_publish_refuses_a_seq_that_does_not_increase(hub: VirtualBus, clock: Clock) -> None:
    a = await make(hub, 1, clock)
    await a.publish(state(1, 4))
    with pytest.raises(ValueError, match="got 4 after 4"):
        await a.publish(state(1, 4))
    with pytest.raises(WireError):
        await a.publish(state(1, 5, mode="FLYING"))


async def test_on_state_sees_every_accepted_state(hub: VirtualBus, clock: Clock) -> None:
    seen: list[int] = []
    a = await make(hub, 1, clock)
    await make(hub, 2, clock, on_state=lambda s: seen.append(s.seq))
    for seq in range(3):
        await a.publish(state(1, seq))
    hub.inject(a.state_topic, encode_state(state(1, 1), a.session))
    assert seen == [0, 1, 2]


async def test_swarms_are_separated_by_prefix(hub: VirtualBus, clock: Clock) -> None:
    a = await make(hub, 1, clock, swarm="red")
    b = await make(hub, 2, clock, swarm="blue")
    c = await make(hub, 3, clock, swarm="red")
    await a.publish(state(1, 0))
    assert b.peers() == [] and b.stats.dropped == 0
    assert [p.state.drone_id for p in c.peers()] == [1]


async def test_a_failing_on_state_callback_does_not_break_the_bus(
    hub: VirtualBus, clock: Clock
) -> None:
    def explode(_: DroneState) -> None:
        raise RuntimeError("runner bug")

    a = await make(hub, 1, clock)
    b = await make(hub, 2, clock, on_state=explode)
    await a.publish(state(1, 0))
    await a.publish(state(1, 1, pos=(2.0, 5.0, 3.0)))
    assert b.stats.callback_errors == 2
    assert only_peer(b).state.position == (2.0, 5.0, 3.0)
    assert b.connected


async def test_publishing_after_close_is_counted_not_sent(hub: VirtualBus, clock: Clock) -> None:
    a, b = await make(hub, 1, clock), await make(hub, 2, clock)
    await a.close()
    await a.publish(state(1, 0))
    assert a.stats.publish_expired == 1 and a.stats.sent == 0
    assert b.peers() == []


async def test_a_state_that_spent_time_travelling_is_that_much_older(
    hub: VirtualBus, clock: Clock
) -> None:
    # Issue 10, finding 4: the age includes the transit time beyond the fastest delivery
    # seen from that peer (its clock is 1000 s off ours: only differences count).
    a, b = await make(hub, 1, clock), await make(hub, 2, clock)
    for k in range(5):  # fast deliveries: the offset is learnt
        await a.publish(state(1, k, stamp=clock.now + 1000.0))
        clock.advance(0.05)
    assert only_peer(b).age_s == pytest.approx(0.05)  # since it arrived, nothing more
    # A state measured 3 s ago that arrives only now (queued on an overloaded machine).
    await a.publish(state(1, 5, stamp=clock.now + 1000.0 - 3.0))
    assert only_peer(b).age_s == pytest.approx(3.0)
    assert [p.state.drone_id for p in b.stale_peers(0.5)] == [1]
    assert only_peer(b).silent_s == 0.0  # it does talk: late, not silent
