"""The MQTT backend, on aiomqtt: a background task that connects, reconnects with backoff,
receives every peer's messages and sends this drone's latest state."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import random
import socket
import ssl
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import aiomqtt
from paho.mqtt.client import MQTTv31, MQTTv311
from paho.mqtt.enums import MQTTErrorCode

from flight._state import DroneState
from flight._wire import DEFAULT_SWARM, encode_status
from flight.bus._base import Clock, StateBus
from flight.bus._config import BrokerConfig

_log = logging.getLogger(__name__)


def backoff_delay(attempt: int, initial_s: float, max_s: float, rng: random.Random) -> float:
    """Seconds to wait before reconnection attempt ``attempt`` (0 for the first retry).

    Exponential, capped at ``max_s``, with "equal jitter" (half fixed, half random) so that
    a swarm that lost its broker together does not hammer it together when it returns.
    """
    ceiling = min(max_s, initial_s * 2.0 ** min(attempt, 30))
    return ceiling / 2.0 + rng.uniform(0.0, ceiling / 2.0)


# A PUBLISH of QoS 0, whatever its dup and retain flags: the fixed header's type and QoS bits.
_QOS0_PUBLISH_MASK = 0xF6
_QOS0_PUBLISH = 0x30
_PEEK_BYTES = 65536


def split_qos0_publishes(data: bytes) -> tuple[int, list[tuple[str, bytes, bool]]]:
    """The complete MQTT 3.1.1 PUBLISH packets of QoS 0 at the start of ``data``: how many
    bytes they take and, in order, each one's (topic, payload, retained).

    It stops at the first packet that is anything else (another packet type, a QoS above 0, a
    malformed length, a topic that is not UTF-8) or is not complete in ``data``: paho reads
    that one, as it reads everything when this is not used.
    """
    out: list[tuple[str, bytes, bool]] = []
    pos, n = 0, len(data)
    while pos < n:
        first = data[pos]
        if first & _QOS0_PUBLISH_MASK != _QOS0_PUBLISH:
            break
        length, shift, i = 0, 0, pos + 1
        while True:
            if i >= n or shift > 21:  # not all here yet, or longer than MQTT's 4 bytes
                return pos, out
            byte = data[i]
            i += 1
            length |= (byte & 0x7F) << shift
            shift += 7
            if not byte & 0x80:
                break
        end = i + length
        if end > n or length < 2:
            break
        topic_end = i + 2 + ((data[i] << 8) | data[i + 1])
        if topic_end > end:
            break
        try:
            topic = data[i + 2 : topic_end].decode("utf-8")
        except UnicodeDecodeError:
            break
        out.append((topic, data[topic_end:end], bool(first & 1)))
        pos = end
    return pos, out


class _InlineClient(aiomqtt.Client):
    """aiomqtt's client, with each received message handed to ``deliver`` (topic, payload,
    retained) at once, in the socket's read callback, instead of into its message queue.

    aiomqtt's message iterator spends a task and an ``asyncio.wait`` per message, and its
    ``Message`` (a validated ``Topic`` each) is built for every one; with N drones at 20 Hz
    that was most of the receive cost. Nothing is ever queued, so the iterator in
    ``MqttStateBus._receive_loop`` only waits for the disconnection, which it still reports.

    The states themselves (PUBLISH packets of QoS 0) skip paho too: when the socket is
    readable, everything waiting in it is looked at (``MSG_PEEK``), the complete QoS-0
    PUBLISH packets at its front are taken out with one read and delivered one after the
    other (:func:`split_qos0_publishes`), and whatever comes next (a QoS-1 status, an ack,
    a ping response, a packet not all here yet) is left to paho's own ``loop_read``.
    paho's reader makes three system calls and builds an ``MQTTMessage``, its properties
    and a topic match for every packet, and the event loop wakes once per packet: that
    was about two thirds of a runner's receive cost. Nothing waits longer than before:
    every message is delivered at the first wake-up that finds it, with its arrival time
    taken then, as paho's reader took it. Over TLS (or with a paho without the reader
    state this looks at) every packet goes through paho as before.
    """

    def __init__(
        self, deliver: Callable[[str, object, bool], None], *args: Any, **kwargs: Any
    ) -> None:
        self._deliver = deliver
        super().__init__(*args, **kwargs)
        paho = self._client
        self._writing_now = False
        self._paho_loop_read = paho.loop_read
        self.fast_reads = 0
        """Wake-ups whose states were taken past paho (at least one each)."""
        self.fast_messages = 0
        """States taken past paho."""
        # MQTT 5 PUBLISH packets carry properties (and may alias topics): only 3.1 and 3.1.1
        # are the layout split_qos0_publishes reads.
        self.fast_path = getattr(paho, "_protocol", None) in (MQTTv31, MQTTv311) and all(
            hasattr(paho, name) for name in ("_in_packet", "_msgtime_mutex", "_last_bytes_received")
        )
        """Whether this paho speaks MQTT 3.1.1 and has the reader state the fast path needs
        (tests check it)."""
        if self.fast_path:
            paho.loop_read = self._loop_read  # type: ignore[method-assign] # aiomqtt's socket callback calls it

    def _on_socket_register_write(self, client: Any, userdata: Any, sock: Any) -> None:
        if self._writing_now:
            return  # publish_state writes it itself, right after queueing it
        super()._on_socket_register_write(client, userdata, sock)

    async def publish_state(self, topic_name: str, payload: bytes, timeout_s: float) -> None:
        """Publish ``payload`` retained at QoS 0, written to the socket at once.

        aiomqtt's ``publish`` has paho queue the packet and ask for a writer (a wake-up of the
        loop through ``call_soon_threadsafe``, a writer added, the write, the writer removed)
        and waits for paho's "published" with a task and a timer: several turns of the loop
        for every state. Here paho queues it and writes it in the same call; only when the
        socket does not take it all is aiomqtt's writer added for the rest, and the wait for
        it bounded by ``timeout_s`` as aiomqtt's (MqttError "Operation timed out").
        """
        paho = self._client
        self._writing_now = True
        try:
            info = paho.publish(topic_name, payload, 0, True)
            if info.rc == MQTTErrorCode.MQTT_ERR_SUCCESS and not info.is_published():
                paho.loop_write()
        except Exception as exc:  # as aiomqtt's writer: a broken connection, disconnect
            if not self._disconnected.done():
                self._disconnected.set_exception(exc)
            raise aiomqtt.MqttError(f"could not write: {exc}") from exc
        finally:
            self._writing_now = False
        if info.rc != MQTTErrorCode.MQTT_ERR_SUCCESS:
            raise aiomqtt.MqttCodeError(info.rc, "Could not publish message")
        if info.is_published():
            return
        sock = paho.socket()
        if sock is not None and paho.want_write():
            super()._on_socket_register_write(paho, None, sock)  # the rest when writable
        deadline = time.monotonic() + timeout_s
        while not info.is_published():
            if time.monotonic() > deadline:
                raise aiomqtt.MqttError("Operation timed out")
            await asyncio.sleep(0.005)

    def _on_message(self, client: Any, userdata: Any, message: Any) -> None:
        # paho's on_message (aiomqtt sets its own method as it): paho.mqtt.MQTTMessage
        self._deliver(message.topic, message.payload, bool(message.retain))

    def _loop_read(self, max_packets: int = 1) -> MQTTErrorCode:
        paho = self._client
        sock = paho.socket()
        if (
            not isinstance(sock, socket.socket)
            or isinstance(sock, ssl.SSLSocket)
            or paho._in_packet["command"] != 0  # paho is in the middle of a packet
        ):
            return self._paho_loop_read(max_packets)
        try:
            data = sock.recv(_PEEK_BYTES, socket.MSG_PEEK)
        except BlockingIOError:
            return MQTTErrorCode.MQTT_ERR_SUCCESS  # nothing there after all, as paho
        except OSError:
            return self._paho_loop_read(max_packets)  # paho meets the error and handles it
        taken, messages = split_qos0_publishes(data)
        if taken:
            left = taken
            while left:  # already in the socket's buffer: one read takes them all
                chunk = sock.recv(left)
                if not chunk:
                    break
                left -= len(chunk)
            with paho._msgtime_mutex:  # what paho's keepalive counts as traffic
                paho._last_bytes_received = time.monotonic()
            self.fast_reads += 1
            self.fast_messages += len(messages)
            for topic_name, payload, retained in messages:
                self._deliver(topic_name, payload, retained)
        if taken < len(data) or not data:
            # Another packet next (or the end of the stream, or an error): paho's turn.
            return self._paho_loop_read(max_packets)
        return MQTTErrorCode.MQTT_ERR_SUCCESS


class MqttStateBus(StateBus):
    """The state bus over an MQTT broker (Mosquitto in this project).

    ``publish`` puts the state in a one-slot outbox and returns; a sender task writes it.
    A state still unsent when a newer one arrives is replaced (``stats.publish_replaced``);
    one that waited longer than ``publish_max_age_s`` (a link that was down) is discarded
    (``stats.publish_expired``) so that peers never receive an old position as a live one.

    ``connected`` turns False when the connection drops, and also when our own last state
    has not come back from the broker within ``echo_timeout_s``: a broker that went silent
    without closing the socket is noticed in that time, not after MQTT keepalive.
    """

    def __init__(  # noqa: PLR0913 - keyword-only connection settings, as aiomqtt.Client's
        self,
        drone_id: int,
        host: str = "127.0.0.1",
        port: int = 1883,
        *,
        swarm: str = DEFAULT_SWARM,
        prefix: str | None = None,
        username: str | None = None,
        password: str | None = None,
        tls: bool = False,
        tls_ca: str | Path | None = None,
        keepalive_s: int = 2,
        connect_timeout_s: float = 2.0,
        publish_timeout_s: float = 0.2,
        publish_max_age_s: float = 0.2,
        echo_timeout_s: float = 0.5,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 2.0,
        clock: Clock = time.monotonic,
        wall_clock: Clock = time.time,
        on_state: Callable[[DroneState], None] | None = None,
        rng: random.Random | None = None,
    ) -> None:
        super().__init__(
            drone_id,
            swarm=swarm,
            prefix=prefix,
            clock=clock,
            wall_clock=wall_clock,
            on_state=on_state,
        )
        if not isinstance(port, int) or isinstance(port, bool) or not 1 <= port <= 65535:
            raise ValueError(f"broker port must be an integer from 1 to 65535, got {port!r}")
        if not host:
            raise ValueError(f"broker host must be a non-empty string, got {host!r}")
        if password is not None and username is None:
            raise ValueError("a broker password needs a user name")
        if isinstance(keepalive_s, bool) or not isinstance(keepalive_s, int) or keepalive_s < 1:
            raise ValueError(f"keepalive_s must be an integer >= 1 (MQTT), got {keepalive_s!r}")
        for name, value in (
            ("connect_timeout_s", connect_timeout_s),
            ("publish_timeout_s", publish_timeout_s),
            ("publish_max_age_s", publish_max_age_s),
            ("echo_timeout_s", echo_timeout_s),
            ("backoff_initial_s", backoff_initial_s),
            ("backoff_max_s", backoff_max_s),
        ):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        if backoff_max_s < backoff_initial_s:
            raise ValueError(
                f"backoff_max_s ({backoff_max_s}) must be >= backoff_initial_s "
                f"({backoff_initial_s})"
            )
        self.host = host
        self.port = port
        self._username = username
        self._password = password
        self._tls = tls or tls_ca is not None
        self._tls_ca = None if tls_ca is None else str(tls_ca)
        self._keepalive_s = keepalive_s
        self._connect_timeout_s = float(connect_timeout_s)
        self._publish_timeout_s = float(publish_timeout_s)
        self._publish_max_age_s = float(publish_max_age_s)
        self._echo_timeout_s = float(echo_timeout_s)
        self._backoff_initial_s = float(backoff_initial_s)
        self._backoff_max_s = float(backoff_max_s)
        self._rng = rng or random.Random()

        self._outbox: tuple[bytes, int, float] | None = None
        self._outbox_ready = asyncio.Event()
        self._stop = asyncio.Event()
        self._leave = False
        self._task: asyncio.Task[None] | None = None
        self._session_up = False
        # (seq, monotonic time) of the oldest state sent whose echo has not come back.
        self._unechoed: tuple[int, float] | None = None
        self._current: _InlineClient | None = None

    @classmethod
    def from_config(cls, drone_id: int, config: BrokerConfig, **kwargs: Any) -> MqttStateBus:
        """A bus for the broker of a :class:`BrokerConfig` (``flight run``'s options)."""
        return cls(
            drone_id,
            config.host,
            config.port,
            prefix=config.prefix,
            username=config.username,
            password=config.password,
            tls=config.tls,
            tls_ca=config.tls_ca,
            **kwargs,
        )

    @property
    def read_counts(self) -> tuple[bool, int, int]:
        """Of the current (or last) connection: whether states skip paho's reader, in how many
        wake-ups they were read so, and how many (see ``_InlineClient``)."""
        c = self._current
        return (False, 0, 0) if c is None else (c.fast_path, c.fast_reads, c.fast_messages)

    def describe(self) -> str:
        scheme = "mqtts" if self._tls else "mqtt"
        return f"{scheme}://{self.host}:{self.port}"

    @property
    def connected(self) -> bool:
        if not self._session_up:
            return False
        unechoed = self._unechoed
        return unechoed is None or self._clock() - unechoed[1] <= self._echo_timeout_s

    async def start(self) -> None:
        if self._task is not None:
            raise RuntimeError("this bus was already started")
        self._task = asyncio.get_running_loop().create_task(
            self._run(), name=f"mqtt-state-bus-{self.drone_id}"
        )

    async def publish(self, state: DroneState) -> None:
        payload = self._encode_own(state)
        if self._stop.is_set():
            self.stats.publish_expired += 1  # closed: nobody will send it
            return
        if self._outbox is not None:
            self.stats.publish_replaced += 1
        self._outbox = (payload, state.seq, self._clock())
        self._outbox_ready.set()

    async def close(self, *, leave: bool = False) -> None:
        task = self._task
        if task is None or task.done():
            return
        self._leave = leave
        self._stop.set()
        try:
            # The goodbye is bounded by the publish and disconnect timeouts inside _run; the
            # extra margin only guards against a wedged executor thread.
            await asyncio.wait_for(asyncio.shield(task), 3 * self._connect_timeout_s + 1.0)
        except TimeoutError:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    # --- the connection task ---------------------------------------------------------------

    def _client(self) -> _InlineClient:
        will = aiomqtt.Will(
            self.status_topic,
            encode_status(self.drone_id, self.session, self._wall_clock(), online=False),
            qos=1,
            retain=True,
        )
        self._current = _InlineClient(
            self._deliver,
            self.host,
            self.port,
            username=self._username,
            password=self._password,
            # Unique per run: a second process given the same drone id must not kick this
            # one off the broker (and fire its will) in an endless takeover loop.
            identifier=f"vlc-{self.drone_id}-{self.session}",
            will=will,
            clean_session=True,
            keepalive=self._keepalive_s,
            timeout=self._connect_timeout_s,
            tls_params=aiomqtt.TLSParameters(ca_certs=self._tls_ca) if self._tls else None,
            # Nagle's algorithm holds a small state back until the previous one is acked,
            # and the receiver acks late (delayed ACK): ~40 ms added to a 250-byte message.
            socket_options=[(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)],
        )
        return self._current

    async def _run(self) -> None:
        attempt = 0
        ever_connected = False
        while not self._stop.is_set():
            lost = False
            try:
                async with self._client() as client:
                    await client.subscribe(
                        [(name, 1) for name in self.filters()],
                        timeout=self._connect_timeout_s,
                    )
                    await client.publish(
                        self.status_topic,
                        encode_status(self.drone_id, self.session, self._wall_clock(), online=True),
                        qos=1,
                        retain=True,
                        timeout=self._connect_timeout_s,
                    )
                    self.stats.connects += 1
                    if ever_connected:
                        self.stats.reconnects += 1
                    ever_connected = True
                    attempt = 0
                    self._last_error = None
                    self._unechoed = None
                    self._session_up = True
                    self._link_up.set()
                    _log.info("drone %d connected to %s", self.drone_id, self.describe())
                    lost = True
                    await self._serve(client)
                    lost = False
                    await self._goodbye(client)
            except aiomqtt.MqttError as exc:
                self._last_error = str(exc) or type(exc).__name__
                if lost:
                    self.stats.disconnects += 1
                    _log.warning("drone %d lost the broker: %s", self.drone_id, self._last_error)
                else:
                    self.stats.connect_failures += 1
                    _log.info(
                        "drone %d cannot connect to %s: %s",
                        self.drone_id,
                        self.describe(),
                        self._last_error,
                    )
            except Exception as exc:
                # Whatever went wrong, a bus that stops trying would leave the runner without
                # peers for good; log it loudly and go on reconnecting.
                self._last_error = f"{type(exc).__name__}: {exc}"
                if lost:
                    self.stats.disconnects += 1
                else:
                    self.stats.connect_failures += 1
                _log.exception("drone %d state bus failed", self.drone_id)
            finally:
                self._session_up = False
                self._link_up.clear()
            if self._stop.is_set():
                break
            delay = backoff_delay(attempt, self._backoff_initial_s, self._backoff_max_s, self._rng)
            attempt += 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stop.wait(), delay)

    async def _serve(self, client: _InlineClient) -> None:
        """Receive and send until the link fails (MqttError) or close() is called (returns)."""
        receiver = asyncio.ensure_future(self._receive_loop(client))
        sender = asyncio.ensure_future(self._send_loop(client))
        stopper = asyncio.ensure_future(self._stop.wait())
        tasks = {receiver, sender, stopper}
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        for task in (receiver, sender):
            if task in done:
                failure = task.exception()
                if failure is not None:
                    raise failure
        if stopper not in done:
            raise aiomqtt.MqttError("message stream ended")

    def _deliver(self, topic_name: str, payload: object, retained: bool) -> None:
        self._receive(
            topic_name, payload if isinstance(payload, bytes) else b"\xff", retained=retained
        )

    async def _receive_loop(self, client: aiomqtt.Client) -> None:
        async for _ in client.messages:
            pass  # never reached: messages are handled inline (see _InlineClient)

    async def _send_loop(self, client: _InlineClient) -> None:
        while True:
            await self._outbox_ready.wait()
            self._outbox_ready.clear()
            item, self._outbox = self._outbox, None
            if item is None:
                continue
            payload, seq, queued_at = item
            if self._clock() - queued_at > self._publish_max_age_s:
                self.stats.publish_expired += 1
                continue
            try:
                await client.publish_state(self.state_topic, payload, self._publish_timeout_s)
            except aiomqtt.MqttError as exc:
                self.stats.publish_failed += 1
                _log.warning("drone %d could not publish seq %d: %s", self.drone_id, seq, exc)
                continue
            self.stats.sent += 1
            if self._unechoed is None:
                self._unechoed = (seq, self._clock())

    def _own_echo(self, seq: int) -> None:
        super()._own_echo(seq)
        unechoed = self._unechoed
        if unechoed is not None and seq >= unechoed[0]:
            self._unechoed = None

    async def _goodbye(self, client: aiomqtt.Client) -> None:
        """Leave the shared picture cleanly (no will is fired by a clean DISCONNECT)."""
        try:
            if self._leave:
                # An empty retained payload deletes the retained message: late joiners will
                # not see this drone at all, and current peers forget it.
                # State first: between the two, peers must not see a cleared offline
                # marker beside a still-held state (an online peer that never refreshes).
                await client.publish(
                    self.state_topic, b"", qos=1, retain=True, timeout=self._connect_timeout_s
                )
                await client.publish(
                    self.status_topic, b"", qos=1, retain=True, timeout=self._connect_timeout_s
                )
            else:
                item, self._outbox = self._outbox, None
                if item is not None:
                    # The last state handed over before close(): where the drone stays, as
                    # an offline obstacle. Sent however old, and before the offline marker.
                    await client.publish(
                        self.state_topic, item[0], qos=1, retain=True,
                        timeout=self._connect_timeout_s,
                    )  # fmt: skip
                    self.stats.sent += 1
                await client.publish(
                    self.status_topic,
                    encode_status(self.drone_id, self.session, self._wall_clock(), online=False),
                    qos=1,
                    retain=True,
                    timeout=self._connect_timeout_s,
                )
        except aiomqtt.MqttError as exc:
            _log.warning("drone %d could not say goodbye: %s", self.drone_id, exc)
