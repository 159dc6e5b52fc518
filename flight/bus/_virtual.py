"""An in-process bus for unit tests of the runner and the planner (python-can's virtual bus).

:class:`VirtualBus` plays the broker, :class:`VirtualStateBus` is one drone's end of it. The
payloads are the real wire bytes and every received message goes through the same
:class:`~flight.bus._peers.PeerTable` as on MQTT, so staleness, offline peers, retained replays
and the drop counters behave alike. Where it differs from Mosquitto, on purpose:

* delivery is immediate, inside the publisher's ``publish`` call (tests need no sleeps);
* the broker is stopped and started by the test (:meth:`VirtualBus.stop_broker`,
  :meth:`VirtualBus.start_broker`); every live bus reconnects at once on start, without
  backoff; a state published while the link is down is never sent
  (``stats.publish_expired``);
* a crash is :meth:`VirtualStateBus.kill`, which fires the last will as the broker would;
  publishing on a killed bus is a test error (RuntimeError).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from aiomqtt import Topic

from flight._state import DroneState
from flight._wire import DEFAULT_SWARM, encode_status
from flight.bus._base import Clock, StateBus


class VirtualBus:
    """The in-process broker. ``keep_retained=False`` matches Mosquitto without persistence:
    a broker restart forgets the retained messages."""

    def __init__(self, *, keep_retained: bool = False) -> None:
        self._keep_retained = keep_retained
        self._retained: dict[str, bytes] = {}
        self._attached: list[VirtualStateBus] = []
        self._members: list[VirtualStateBus] = []
        self._up = True

    @property
    def up(self) -> bool:
        return self._up

    def stop_broker(self) -> None:
        """The broker goes away: every bus loses its link (no wills: nobody is left to send)."""
        self._up = False
        attached, self._attached = self._attached, []
        for bus in attached:
            bus._link_lost()
        if not self._keep_retained:
            self._retained.clear()

    def start_broker(self) -> None:
        """The broker is back: every live bus reconnects and re-subscribes."""
        if self._up:
            return
        self._up = True
        for bus in list(self._members):
            self._attach(bus)

    def inject(self, topic: str, payload: bytes, *, retain: bool = False) -> None:
        """Publish raw bytes as any client could (malformed payloads in tests)."""
        self._route(topic, payload, retain=retain)

    def retained(self, topic: str) -> bytes | None:
        return self._retained.get(topic)

    # --- for VirtualStateBus ---------------------------------------------------------------

    def _join(self, bus: VirtualStateBus) -> None:
        self._members.append(bus)
        if self._up:
            self._attach(bus)

    def _attach(self, bus: VirtualStateBus) -> None:
        bus._connecting()
        self._attached.append(bus)
        filters = bus.filters()
        for name, payload in list(self._retained.items()):
            if any(Topic(name).matches(f) for f in filters):
                bus._receive(name, payload, retained=True)
        bus._link_restored()

    def _leave(self, bus: VirtualStateBus, *, fire_will: bool) -> None:
        if bus in self._members:
            self._members.remove(bus)
        if bus in self._attached:
            self._attached.remove(bus)
            if fire_will and bus._will is not None:
                self._route(bus.status_topic, bus._will, retain=True)

    def _route(self, name: str, payload: bytes, *, retain: bool) -> bool:
        if not self._up:
            return False
        if retain:
            if payload:
                self._retained[name] = payload
            else:
                self._retained.pop(name, None)
        for bus in list(self._attached):
            if any(Topic(name).matches(f) for f in bus.filters()):
                bus._receive(name, payload, retained=False)
        return True


class VirtualStateBus(StateBus):
    """One drone's end of a :class:`VirtualBus`."""

    def __init__(
        self,
        hub: VirtualBus,
        drone_id: int,
        *,
        swarm: str = DEFAULT_SWARM,
        prefix: str | None = None,
        clock: Clock = time.monotonic,
        wall_clock: Clock = time.time,
        on_state: Callable[[DroneState], None] | None = None,
    ) -> None:
        super().__init__(
            drone_id,
            swarm=swarm,
            prefix=prefix,
            clock=clock,
            wall_clock=wall_clock,
            on_state=on_state,
        )
        self._hub = hub
        self._attached = False
        self._started = False
        self._dead = False
        self._killed = False
        self._ever_connected = False
        self._will: bytes | None = None

    @property
    def connected(self) -> bool:
        return self._attached

    def describe(self) -> str:
        return "virtual bus"

    async def start(self) -> None:
        if self._started:
            raise RuntimeError("this bus was already started")
        self._started = True
        self._hub._join(self)

    async def publish(self, state: DroneState) -> None:
        if self._killed:
            raise RuntimeError(f"drone {self.drone_id}'s bus was killed (a crashed process)")
        payload = self._encode_own(state)
        if self._attached and self._hub._route(self.state_topic, payload, retain=True):
            self.stats.sent += 1
        else:
            self.stats.publish_expired += 1

    async def close(self, *, leave: bool = False) -> None:
        if self._dead or not self._started:
            self._dead = True
            return
        if self._attached:
            if leave:
                self._hub._route(self.state_topic, b"", retain=True)
                self._hub._route(self.status_topic, b"", retain=True)
            else:
                self._hub._route(self.status_topic, self._status(online=False), retain=True)
        self._hub._leave(self, fire_will=False)
        self._dead = True
        self._attached = False
        self._link_up.clear()

    def kill(self) -> None:
        """Die without a goodbye, as a killed process: the broker fires the last will."""
        self._hub._leave(self, fire_will=True)
        self._dead = True
        self._killed = True
        self._attached = False
        self._link_up.clear()

    # --- called by the hub -----------------------------------------------------------------

    def _status(self, *, online: bool) -> bytes:
        return encode_status(self.drone_id, self.session, self._wall_clock(), online=online)

    def _connecting(self) -> None:
        # As at an MQTT CONNECT: the will is fixed now, for the whole connection.
        self._will = self._status(online=False)

    def _link_restored(self) -> None:
        self._attached = True
        self.stats.connects += 1
        if self._ever_connected:
            self.stats.reconnects += 1
        self._ever_connected = True
        self._last_error = None
        self._hub._route(self.status_topic, self._status(online=True), retain=True)
        self._link_up.set()

    def _link_lost(self) -> None:
        self._attached = False
        self.stats.disconnects += 1
        self._last_error = "virtual broker stopped"
        self._link_up.clear()
