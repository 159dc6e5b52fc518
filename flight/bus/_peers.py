"""What a receiving drone believes about its peers, fed with raw (topic, payload) messages.

Both backends hand every received message to one :class:`PeerTable`, so that the MQTT bus and
the virtual bus refuse, count and age messages by the very same rules.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from flight._state import DroneState, Peer
from flight._wire import (
    DropReason,
    MeasurementMessage,
    StateMessage,
    StatusMessage,
    TopicKind,
    WireError,
    decode,
    parse_topic,
)

_log = logging.getLogger(__name__)


@dataclass(slots=True)
class BusStats:
    """Counters of one bus since it was made. Every dropped message is counted once."""

    received: int = 0
    """Peer states accepted (live or retained)."""
    retained_received: int = 0
    """Of those, retained replays carrying a state newer than the one held (aged as unknown)."""
    retained_replays: int = 0
    """Retained replays of a state already held, ignored without touching its age."""
    status_received: int = 0
    """Online/offline markers accepted (including last wills) or cleared."""
    peers_left: int = 0
    """Peers removed by an empty retained payload (a clean ``close(leave=True)``)."""
    dropped_malformed: int = 0
    dropped_oversized: int = 0
    dropped_non_finite: int = 0
    dropped_version: int = 0
    dropped_id_mismatch: int = 0
    dropped_bad_topic: int = 0
    dropped_stale_seq: int = 0
    callback_errors: int = 0
    """``on_state`` callbacks that raised (logged, and the message still counted received)."""
    ignored: int = 0
    """Harmless messages with no effect: our own previous run's retained messages and will,
    empty payloads with nothing to clear."""
    own_echoes: int = 0
    """Our own messages coming back from the broker (ignored as peers; prove the link)."""
    duplicate_id_seen: int = 0
    """Live messages on our own topic from another run: two drones share our id."""
    published: int = 0
    """States handed to ``publish``."""
    sent: int = 0
    """States written to the broker."""
    publish_replaced: int = 0
    """States replaced by a newer one before they could be sent (drop-oldest)."""
    publish_expired: int = 0
    """States discarded unsent because they waited longer than the bus's publish age limit."""
    publish_failed: int = 0
    """Sends that raised or timed out."""
    connects: int = 0
    """Successful connections to the broker (the first one included)."""
    reconnects: int = 0
    """Successful connections after a lost one."""
    connect_failures: int = 0
    """Connection attempts that failed (refused, timed out, not authorised...)."""
    disconnects: int = 0
    """Connections lost (not counting a clean close)."""

    def count_drop(self, reason: DropReason) -> None:
        field = f"dropped_{reason.value}"
        setattr(self, field, getattr(self, field) + 1)

    @property
    def dropped(self) -> int:
        """All dropped incoming messages, whatever the reason."""
        return sum(getattr(self, f"dropped_{reason.value}") for reason in DropReason)

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


class ClockOffset:
    """The smallest arrival-minus-stamp of one peer over a sliding window (seconds).

    The sender stamps each state with its own clock, the receiver notes its own wall clock at
    arrival; the difference is the clocks' offset plus the time the state spent travelling.
    Over a window some state travels fast, so the smallest difference estimates the offset (plus
    the fastest delivery), and a state's excess over it is time it spent queued: counted as age.
    A monotonic deque keeps the minimum at O(1) per state.
    """

    __slots__ = ("_window_s", "_q")

    def __init__(self, window_s: float = 30.0) -> None:
        self._window_s = window_s
        self._q: deque[tuple[float, float]] = deque()

    def add(self, now: float, value: float) -> None:
        q = self._q
        while q and q[-1][1] >= value:
            q.pop()
        q.append((now, value))
        while q[0][0] < now - self._window_s:
            q.popleft()

    @property
    def minimum(self) -> float | None:
        return self._q[0][1] if self._q else None


@dataclass(slots=True)
class _Record:
    state: DroneState | None = None
    session: str | None = None
    received_at: float = -math.inf
    """When the held state arrived (monotonic); -inf: a retained replay without a wall clock."""
    status: StatusMessage | None = None
    transit: float | None = None
    """Arrival (our wall clock) minus the held state's stamp; None: no wall clock given."""
    replayed: bool = False
    """The held state is known only from a retained replay."""
    heard_at: float = -math.inf
    """When the last state message of this peer arrived (monotonic), replays included."""
    offset: ClockOffset = field(default_factory=ClockOffset)
    offset_session: str | None = None
    """The run the offset was measured on."""


class PeerTable:
    """The latest state of every peer, aged by the receiver's monotonic clock.

    Rules (docs/mqtt.md explains why):

    * a state of a known run (same session) is accepted only if its seq is higher than the
      one held; a new session (the peer restarted) is always accepted;
    * a retained replay never makes a state fresh: a newer one is kept with an infinite age
      (its position is known, its age is not), an already held one is ignored;
    * a peer is offline when its latest status says so and that status belongs to the
      state's run or is newer than it; it stays in :meth:`peers` at its last position;
    * an empty payload on the state topic (the MQTT way to clear a retained message) means
      the peer left the swarm: it is forgotten.
    """

    def __init__(
        self,
        own_id: int,
        own_session: str,
        prefix: str,
        stats: BusStats,
        *,
        on_state: Callable[[DroneState], None] | None = None,
        on_own_echo: Callable[[int], None] | None = None,
    ) -> None:
        self._own_id = own_id
        self._own_session = own_session
        self._prefix = prefix
        self._stats = stats
        self._on_state = on_state
        self._on_own_echo = on_own_echo
        self._records: dict[int, _Record] = {}
        self._topics: dict[str, tuple[int, TopicKind]] = {}
        """Topics already parsed (only valid ones: at most 255 ids times 2 kinds): the same
        few topics come 160 times a second in an 8-drone swarm."""
        self._twins_warned: set[str] = set()

    def handle(
        self, topic: str, payload: bytes, *, retained: bool, now: float, wall: float | None = None
    ) -> None:
        """Take one received message; never raises for anything a peer can send."""
        parsed = self._topics.get(topic)
        if parsed is None:
            try:
                parsed = parse_topic(self._prefix, topic)
            except WireError as exc:
                self._drop(exc, topic)
                return
            self._topics[topic] = parsed
        drone_id, kind = parsed
        if not payload:
            if drone_id == self._own_id:
                self._stats.ignored += 1
            else:
                self._clear(drone_id, kind)
            return
        try:
            message = decode(payload)
        except WireError as exc:
            self._drop(exc, topic)
            return
        if isinstance(message, MeasurementMessage):
            self._drop(
                WireError(DropReason.MALFORMED, f"a measurement payload on a {kind} topic"), topic
            )
            return
        if isinstance(message, StateMessage):
            message_id = message.state.drone_id
        else:
            message_id = message.drone_id
        if message_id != drone_id:
            self._drop(
                WireError(
                    DropReason.ID_MISMATCH,
                    f"payload of drone {message_id} on the topic of drone {drone_id}",
                ),
                topic,
            )
            return
        message_kind = "state" if isinstance(message, StateMessage) else "status"
        if message_kind != kind:
            self._drop(
                WireError(DropReason.MALFORMED, f"a {message_kind} payload on a {kind} topic"),
                topic,
            )
            return
        if drone_id == self._own_id:
            self._own(message, retained=retained)
        elif isinstance(message, StateMessage):
            self._state(message, retained=retained, now=now, wall=wall)
        else:
            self._status(message)

    def peers(self, now: float) -> list[Peer]:
        """Every known peer, by drone id; offline peers included (``state.online`` False)."""
        out: list[Peer] = []
        for drone_id in sorted(self._records):
            record = self._records[drone_id]
            if record.state is None:
                continue
            state = record.state
            if state.online and self._offline_by_status(record):
                state = dataclasses.replace(state, online=False)
            age = max(0.0, now - record.received_at)
            transit = record.transit
            if transit is not None:
                # Time spent travelling beyond the fastest delivery seen from this run; a
                # replay of a run never heard live assumes synchronised clocks (GNSS time).
                fastest = record.offset.minimum if record.offset_session == record.session else None
                if fastest is None:
                    fastest = 0.0 if record.replayed else transit
                if record.replayed and transit < fastest:
                    age = math.inf  # stamped in our future: its age cannot be told
                else:
                    age += transit - fastest
            out.append(
                Peer(state=state, age_s=age, silent_s=max(0.0, now - record.heard_at),
                     replayed=record.replayed)
            )  # fmt: skip
        return out

    # --- rules ---------------------------------------------------------------------------

    def _drop(self, exc: WireError, topic: str) -> None:
        self._stats.count_drop(exc.reason)
        _log.debug("dropped a message on %r: %s", topic, exc)

    def _own(self, message: StateMessage | StatusMessage, *, retained: bool) -> None:
        if message.session == self._own_session:
            self._stats.own_echoes += 1
            if isinstance(message, StateMessage) and not retained and self._on_own_echo is not None:
                self._on_own_echo(message.state.seq)
        elif not retained and not (isinstance(message, StatusMessage) and not message.online):
            # A retained message or a will on our topic is our own previous run; anything
            # else live means another running drone was given our id.
            self._stats.duplicate_id_seen += 1
            if message.session not in self._twins_warned:
                self._twins_warned.add(message.session)
                _log.warning(
                    "another sender (session %s) publishes as drone %d: two drones share this id",
                    message.session,
                    self._own_id,
                )
        else:
            self._stats.ignored += 1

    def _state(
        self, message: StateMessage, *, retained: bool, now: float, wall: float | None
    ) -> None:
        record = self._records.setdefault(message.state.drone_id, _Record())
        if not retained or record.heard_at == -math.inf:
            record.heard_at = now  # a replay says nothing of liveness, only of existence
        if wall is not None and not retained:
            if record.offset_session != message.session:
                record.offset = ClockOffset()  # a new run: perhaps another clock
                record.offset_session = message.session
            record.offset.add(now, wall - message.state.stamp)
        held = record.state
        if held is not None and record.session == message.session and message.state.seq <= held.seq:
            if retained:
                self._stats.retained_replays += 1
            else:
                self._stats.count_drop(DropReason.STALE_SEQ)
            return
        record.state = message.state
        record.session = message.session
        # The broker keeps a retained message for as long as it likes: it tells where the
        # peer was, never when, so it must not pass for a fresh state.
        # With our wall clock at arrival its age is told by its stamp (see peers()); without,
        # it is infinite.
        record.received_at = -math.inf if retained and wall is None else now
        record.transit = None if wall is None else wall - message.state.stamp
        record.replayed = retained
        self._stats.received += 1
        if retained:
            self._stats.retained_received += 1
        if self._on_state is not None:
            try:
                self._on_state(message.state)
            except Exception:
                # The callback runs inside the socket's read handler: letting it raise
                # would tear the connection down on every message.
                self._stats.callback_errors += 1
                _log.exception("on_state callback failed for drone %d", message.state.drone_id)

    def _status(self, message: StatusMessage) -> None:
        record = self._records.setdefault(message.drone_id, _Record())
        record.status = message
        self._stats.status_received += 1

    def _clear(self, drone_id: int, kind: str) -> None:
        record = self._records.get(drone_id)
        if kind == "state" and record is not None and record.state is not None:
            self._stats.peers_left += 1
            del self._records[drone_id]
        elif kind == "status" and record is not None and record.status is not None:
            self._stats.status_received += 1
            record.status = None
        else:
            self._stats.ignored += 1

    @staticmethod
    def _offline_by_status(record: _Record) -> bool:
        status = record.status
        if status is None or status.online or record.state is None:
            return False
        # A will is made at connect time, so its stamp precedes that run's states; a marker
        # of the same run therefore always applies, one of another run only if it is newer.
        return status.session == record.session or status.stamp >= record.state.stamp
