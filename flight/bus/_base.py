"""The interface every state bus backend implements (the python-can way: one ABC, one module
per backend, an in-process virtual backend for tests)."""

from __future__ import annotations

import abc
import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from types import TracebackType
from typing import Self

from flight._state import DroneState, Peer
from flight._wire import (
    DEFAULT_SWARM,
    CameraPoseMessage,
    WireError,
    camera_topic,
    check_drone_id,
    check_prefix,
    decode_camera_pose,
    default_prefix,
    encode_state,
    measurement_subscription,
    measurement_topic,
    new_session_id,
    subscriptions,
    topic,
)
from flight.bus._camera import MeasurementTable
from flight.bus._peers import BusStats, PeerTable

Clock = Callable[[], float]


class BusError(Exception):
    """A state bus failure the runner must act on."""


class BrokerUnavailable(BusError, TimeoutError):
    """No connection to the broker within the time allowed; the message says why."""


class StateBus(abc.ABC):
    """Shares this drone's state with its peers and keeps the peers' latest states.

    Use it as an async context manager::

        async with MqttStateBus(1, "127.0.0.1", 1883) as bus:
            await bus.wait_connected(5.0)
            await bus.publish(state)          # never blocks for long
            for peer in bus.peers():          # peer.age_s by our own monotonic clock
                ...

    ``connected`` turns False as soon as the link to the broker is known lost; the backend
    then reconnects by itself. Peer ages keep growing while the link is down, and nothing
    received on reconnection makes an old state look fresh, so "all peers fresh again" is
    the signal to resume.
    """

    def __init__(
        self,
        drone_id: int,
        *,
        swarm: str = DEFAULT_SWARM,
        prefix: str | None = None,
        clock: Clock = time.monotonic,
        wall_clock: Clock = time.time,
        on_state: Callable[[DroneState], None] | None = None,
    ) -> None:
        self.drone_id = check_drone_id(drone_id)
        self.prefix = default_prefix(swarm) if prefix is None else check_prefix(prefix)
        self.session = new_session_id()
        """Names this run of the bus on the wire, so peers tell a restart from a replay."""
        self.state_topic = topic(self.prefix, self.drone_id, "state")
        self.status_topic = topic(self.prefix, self.drone_id, "status")
        self.camera_topic = camera_topic(self.prefix)
        self.camera_pose: CameraPoseMessage | None = None
        """The camera's pose as last shared on the broker (retained), if any."""
        self.measurement_topic = measurement_topic(self.prefix, self.drone_id)
        self.measurements = MeasurementTable(self.prefix)
        """The camera's measurements of this drone, once :meth:`listen_measurements` asked."""
        self._listening = False
        self._listening_all = False
        self._camera_pose_event = asyncio.Event()
        self.stats = BusStats()
        self._clock = clock
        self._wall_clock = wall_clock
        self._table = PeerTable(
            self.drone_id,
            self.session,
            self.prefix,
            self.stats,
            on_state=on_state,
            on_own_echo=self._own_echo,
        )
        self._link_up = asyncio.Event()
        self._heard_at = -math.inf
        self._last_seq: int | None = None
        self._last_error: str | None = None
        self._echoed_seq: int | None = None

    # --- what the runner uses --------------------------------------------------------------

    @property
    @abc.abstractmethod
    def connected(self) -> bool:
        """True while states can be exchanged through the broker."""

    @property
    def last_error(self) -> str | None:
        """Why the last connection attempt failed or the last link was lost, if it was."""
        return self._last_error

    @abc.abstractmethod
    async def start(self) -> None:
        """Begin connecting in the background (returns at once; see :meth:`wait_connected`)."""

    @abc.abstractmethod
    async def publish(self, state: DroneState) -> None:
        """Hand over this drone's latest state; returns without waiting for the network.

        Raises ValueError (a :class:`flight._wire.WireError`) if the state is not this drone's,
        its seq does not increase, or a value cannot go on the wire (not finite...).
        """

    @abc.abstractmethod
    async def close(self, *, leave: bool = False) -> None:
        """Say goodbye and disconnect.

        ``leave=False`` (default): peers keep this drone as an offline obstacle at its last
        position. ``leave=True`` (a landed drone): its retained state is cleared and peers
        forget it.
        """

    def peers(self, now: float | None = None) -> list[Peer]:
        """The latest state of every known peer, by drone id, aged by our monotonic clock.

        Offline peers are included (``state.online`` False) at their last known position:
        they stay obstacles. A state known only from a retained replay is marked ``replayed``
        (never fresh: :meth:`stale_peers` lists it) and aged by its sender's stamp against our
        wall clock (infinite if the stamp lies in our future).
        """
        return self._table.peers(self._clock() if now is None else now)

    def stale_peers(self, max_age_s: float, now: float | None = None) -> list[Peer]:
        """Online peers whose state is older than ``max_age_s`` (the runner waits for these).

        Offline peers are not listed: they will not refresh, they are static obstacles.
        """
        if not max_age_s > 0.0 or not math.isfinite(max_age_s):
            raise ValueError(f"max_age_s must be a positive finite number, got {max_age_s!r}")
        return [
            p for p in self.peers(now) if p.state.online and (p.age_s > max_age_s or p.replayed)
        ]

    async def wait_connected(self, timeout_s: float) -> None:
        """Wait until connected; raise :class:`BrokerUnavailable` naming the cause otherwise."""
        if self._link_up.is_set():
            return
        try:
            await asyncio.wait_for(self._link_up.wait(), timeout_s)
        except TimeoutError:
            cause = f": {self._last_error}" if self._last_error else ""
            raise BrokerUnavailable(
                f"no connection to the MQTT broker at {self.describe()} within "
                f"{timeout_s:g} s{cause}"
            ) from None

    def describe(self) -> str:
        """Where this bus connects to, for messages a field operator reads."""
        return type(self).__name__

    def listen_measurements(self, *, every_drone: bool = False) -> MeasurementTable:
        """Also receive the camera's measurements of this drone
        (``<prefix>/drones/<own id>/measurement``) into :attr:`measurements`, or with
        ``every_drone`` those of every drone (``<prefix>/drones/+/measurement``: a runner
        corrects its silent holding peers by them, ``flight.estimate.corrected_peer``). Call it
        before :meth:`start`: the subscription is made with every connection."""
        self._listening = True
        self._listening_all = self._listening_all or every_drone
        return self.measurements

    def filters(self) -> tuple[str, ...]:
        """The topic filters this bus subscribes to on every connection."""
        if not self._listening:
            return (*subscriptions(self.prefix), self.camera_topic)
        own = measurement_subscription(self.prefix, None if self._listening_all else self.drone_id)
        return (*subscriptions(self.prefix), self.camera_topic, own)

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    # --- for the backends -----------------------------------------------------------------

    def _encode_own(self, state: DroneState) -> bytes:
        if state.drone_id != self.drone_id:
            raise ValueError(
                f"this bus publishes for drone {self.drone_id}, got a state of drone "
                f"{state.drone_id!r}"
            )
        if self._last_seq is not None and state.seq <= self._last_seq:
            raise ValueError(
                f"seq must increase with every publication: got {state.seq!r} after "
                f"{self._last_seq}"
            )
        payload = encode_state(state, self.session)
        self._last_seq = state.seq
        self.stats.published += 1
        return payload

    def silent_s(self, now: float | None = None) -> float:
        """Seconds since anything last arrived from the broker (our own echo included); inf
        before the first message. A congested link is late, not silent: the link-loss policy
        counts this, not :attr:`connected`."""
        return (self._clock() if now is None else now) - self._heard_at

    def _receive(self, topic_name: str, payload: bytes, *, retained: bool) -> None:
        self._heard_at = self._clock()
        if topic_name == self.camera_topic:
            self._camera_pose_received(payload)
            return
        if topic_name.endswith("/measurement"):
            if self._listening and (self._listening_all or topic_name == self.measurement_topic):
                self.measurements.handle(topic_name, payload)
            return
        self._table.handle(
            topic_name, payload, retained=retained, now=self._clock(), wall=self._wall_clock()
        )

    def _camera_pose_received(self, payload: bytes) -> None:
        if not payload:
            self.camera_pose = None  # cleared
            return
        try:
            self.camera_pose = decode_camera_pose(payload)
        except WireError as exc:
            self.stats.count_drop(exc.reason)
            return
        self._camera_pose_event.set()

    async def wait_camera_pose(self, timeout_s: float) -> CameraPoseMessage | None:
        """The camera's shared pose, waiting up to ``timeout_s`` for it; None if none came."""
        if self.camera_pose is None:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._camera_pose_event.wait(), timeout_s)
        return self.camera_pose

    def _own_echo(self, seq: int) -> None:
        """Our own state came back from the broker (the MQTT backend uses it as a watchdog)."""
        self._echoed_seq = seq
