"""Every message handed to the peer table is accounted for once, and nothing a peer can send
makes it raise (a property test over arbitrary message sequences)."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from flight import DroneState, Mode
from flight._wire import encode_state, encode_status
from flight.bus import BusStats
from flight.bus._peers import PeerTable

OWN_ID, OWN_SESSION, PREFIX = 1, "0wn", "vlc/default"

PER_MESSAGE = (
    "received",
    "retained_replays",
    "status_received",
    "peers_left",
    "ignored",
    "own_echoes",
    "duplicate_id_seen",
    "dropped_malformed",
    "dropped_oversized",
    "dropped_non_finite",
    "dropped_version",
    "dropped_id_mismatch",
    "dropped_bad_topic",
    "dropped_stale_seq",
)

ids = st.integers(1, 4)
sessions = st.sampled_from([OWN_SESSION, "a", "b"])
states = st.builds(
    lambda i, seq, stamp, session: encode_state(
        DroneState(i, seq, stamp, (0.0, 5.0, 3.0), (0.0, 0.0, 0.0), (1.0, 6.0, 3.0), Mode.CRUISE),
        session,
    ),
    ids,
    st.integers(0, 5),
    st.floats(0.0, 10.0),
    sessions,
)
statuses = st.builds(
    lambda i, session, stamp, online: encode_status(i, session, stamp, online=online),
    ids,
    sessions,
    st.floats(0.0, 10.0),
    st.booleans(),
)
payloads = states | statuses | st.just(b"") | st.binary(max_size=64)
topics = st.builds(
    lambda i, kind: f"{PREFIX}/drones/{i}/{kind}", ids, st.sampled_from(["state", "status"])
) | st.sampled_from(["vlc/default/drones/02/state", "vlc/other/drones/2/state", "x"])
messages = st.lists(st.tuples(topics, payloads, st.booleans(), st.floats(0.0, 5.0)), max_size=40)


@given(messages)
def test_every_message_is_counted_once_and_none_raises(
    sequence: list[tuple[str, bytes, bool, float]],
) -> None:
    stats = BusStats()
    table = PeerTable(OWN_ID, OWN_SESSION, PREFIX, stats)
    now = 0.0
    for topic, payload, retained, step in sequence:
        now += step
        table.handle(topic, payload, retained=retained, now=now)
        peers = table.peers(now)
        assert all(p.state.drone_id != OWN_ID for p in peers)
        assert [p.state.drone_id for p in peers] == sorted({p.state.drone_id for p in peers})
        assert all(p.age_s >= 0.0 for p in peers)
    assert sum(getattr(stats, name) for name in PER_MESSAGE) == len(sequence)
