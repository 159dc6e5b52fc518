"""The MQTT payload format: round trips, and strict refusal of everything else."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flight import DroneState, Mode
from flight._state import CameraMeasurement
from flight._wire import (
    MAX_PAYLOAD_BYTES,
    WIRE_VERSION,
    DropReason,
    MeasurementMessage,
    StateMessage,
    StatusMessage,
    WireError,
    _compact_state,
    _decode_json,
    check_prefix,
    decode,
    decode_measurement,
    default_prefix,
    encode_measurement,
    encode_state,
    encode_status,
    measurement_subscription,
    measurement_topic,
    parse_measurement_topic,
    parse_topic,
    topic,
)

finite = st.floats(allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite)
sessions = st.from_regex(r"[0-9A-Za-z_-]{1,32}", fullmatch=True)
states = st.builds(
    DroneState,
    drone_id=st.integers(1, 255),
    seq=st.integers(0, 2**53 - 1),
    stamp=st.floats(min_value=0.0, allow_nan=False, allow_infinity=False),
    position=vec3,
    velocity=vec3,
    destination=vec3,
    mode=st.sampled_from(list(Mode)),
    online=st.booleans(),
    sigma_h_m=st.floats(0.0, 1e4),
    sigma_v_m=st.floats(0.0, 1e4),
)

SESSION = "0123456789abcdef"


def a_state(**changes: Any) -> DroneState:
    fields: dict[str, Any] = {
        "drone_id": 3,
        "seq": 7,
        "stamp": 1765432100.125,
        "position": (1.0, 5.0, 4.0),
        "velocity": (0.0, 0.5, 0.0),
        "destination": (3.0, 5.0, 4.0),
        "mode": Mode.CRUISE,
        "online": True,
    }
    fields.update(changes)
    return DroneState(**fields)


def payload_with(**changes: Any) -> bytes:
    obj = json.loads(encode_state(a_state(), SESSION))
    for key, value in changes.items():
        if value is ...:
            del obj[key]
        else:
            obj[key] = value
    return json.dumps(obj).encode()


def refusal(payload: bytes) -> WireError:
    with pytest.raises(WireError) as info:
        decode(payload)
    return info.value


@given(states, sessions)
def test_state_round_trip(state: DroneState, session: str) -> None:
    payload = encode_state(state, session)
    assert len(payload) <= MAX_PAYLOAD_BYTES
    assert decode(payload) == StateMessage(state=state, session=session)


@given(st.integers(1, 255), sessions, st.floats(0.0, 1e12), st.booleans())
def test_status_round_trip(drone_id: int, session: str, stamp: float, online: bool) -> None:
    payload = encode_status(drone_id, session, stamp, online=online)
    assert decode(payload) == StatusMessage(drone_id, session, stamp, online)


def _check_valid(message: StateMessage | StatusMessage | MeasurementMessage) -> None:
    if isinstance(message, MeasurementMessage):
        m = message.measurement
        assert 1 <= m.drone_id <= 255 and m.sigma_px > 0 and min(m.size_px) > 0
    elif isinstance(message, StateMessage):
        state = message.state
        assert 1 <= state.drone_id <= 255
        assert 0 <= state.seq <= 2**53 - 1
        assert math.isfinite(state.stamp) and state.stamp >= 0
        for vector in (state.position, state.velocity, state.destination):
            assert len(vector) == 3 and all(math.isfinite(x) for x in vector)
        assert isinstance(state.mode, Mode)
        assert isinstance(state.online, bool)
        assert 0 <= state.sigma_h_m <= 1e4 and 0 <= state.sigma_v_m <= 1e4
    else:
        assert isinstance(message, StatusMessage)
        assert 1 <= message.drone_id <= 255
        assert isinstance(message.online, bool)


@given(st.binary(max_size=MAX_PAYLOAD_BYTES + 64))
def test_any_bytes_decode_or_are_refused_with_a_reason(payload: bytes) -> None:
    try:
        message = decode(payload)
    except WireError as exc:
        assert isinstance(exc.reason, DropReason)
        assert exc.detail
    else:
        _check_valid(message)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=8,
)
state_keys = st.sampled_from(
    ["v", "kind", "id", "session", "seq", "stamp", "pos", "vel", "dest", "mode", "online", "x"]
)


@given(st.dictionaries(state_keys, json_values, max_size=4))
def test_valid_payloads_with_any_fields_changed_decode_or_are_refused(
    changes: dict[str, Any],
) -> None:
    obj = json.loads(encode_state(a_state(), SESSION))
    obj.update(changes)
    payload = json.dumps(obj).encode()  # NaN and Infinity included, as a sloppy sender would
    try:
        message = decode(payload)
    except WireError as exc:
        assert isinstance(exc.reason, DropReason)
    else:
        _check_valid(message)


def test_example_payload_decodes() -> None:
    payload = (
        b'{"v":1,"kind":"state","id":1,"session":"3f9a0c1d2e4b5a69","seq":42,'
        b'"stamp":1765432100.125,"pos":[1.0,5.0,4.0],"vel":[0.0,0.5,0.0],'
        b'"dest":[3.0,5.0,4.0],"mode":"CRUISE","online":true}'
    )
    message = decode(payload)
    assert isinstance(message, StateMessage)
    assert message.session == "3f9a0c1d2e4b5a69"
    assert message.state == DroneState(
        1, 42, 1765432100.125, (1.0, 5.0, 4.0), (0.0, 0.5, 0.0), (3.0, 5.0, 4.0), Mode.CRUISE
    )


def _compact(obj: dict[str, Any], token: tuple[str, int | None, str] | None = None) -> bytes:
    """``obj`` written as encode_state writes it (key order, no spaces, floats by repr), with
    the value at (key, index) replaced by the raw text ``token[2]``."""

    def value(key: str, index: int | None, v: Any) -> str:
        if token is not None and token[:2] == (key, index):
            return token[2]
        return json.dumps(v)

    parts = []
    for key, v in obj.items():
        if isinstance(v, list):
            text = "[" + ",".join(value(key, i, x) for i, x in enumerate(v)) + "]"
        else:
            text = value(key, None, v)
        parts.append(f"{json.dumps(key)}:{text}")
    return ("{" + ",".join(parts) + "}").encode()


def _outcome(decoder: Any, payload: bytes) -> tuple[Any, ...]:
    try:
        return ("decoded", decoder(payload))
    except WireError as exc:
        return ("refused", exc.reason, str(exc))


NUMBER_FIELDS = [("id", None), ("seq", None), ("stamp", None), ("sigma", 0), ("sigma", 1)] + [
    (key, i) for key in ("pos", "vel", "dest") for i in range(3)
]
EDGE_VALUES = ["0", "-0", "-0.0", "0.0", "1e999", "-1e999", "1E5", "2", "255", "256",
               "9007199254740991", "9007199254740992", "-1.0", "-1e-300", "01", "1.", ".5",
               "1e+2", "10000.0", "10000.000001", "NaN", "true", '"1.0"', "[1.0]"]  # fmt: skip


def _same_as_json(state: DroneState, session: str, field: tuple[str, int | None], raw: str) -> None:
    payload = encode_state(state, session)
    obj = json.loads(payload)
    assert _compact(obj) == payload  # the form the shortcut reads
    assert _compact_state(payload) is not None
    changed = _compact(obj, (*field, raw))
    assert _outcome(decode, changed) == _outcome(_decode_json, changed)


@pytest.mark.parametrize("field", NUMBER_FIELDS)
@pytest.mark.parametrize("raw", EDGE_VALUES)
def test_the_compact_form_decodes_edge_values_exactly_as_the_json_path(
    field: tuple[str, int | None], raw: str
) -> None:
    """decode() reads encode_state's own form without the JSON parser; whatever a number
    field holds there, it must decode (or be refused, for the same reason) as JSON would."""
    _same_as_json(a_state(sigma_h_m=0.5, sigma_v_m=0.25), SESSION, field, raw)


@given(
    states, sessions, st.sampled_from(NUMBER_FIELDS),
    st.floats(allow_nan=False).map(repr) | st.integers(-(2**64), 2**64).map(str),
)  # fmt: skip
def test_the_compact_form_decodes_any_number_exactly_as_the_json_path(
    state: DroneState, session: str, field: tuple[str, int | None], raw: str
) -> None:
    _same_as_json(state, session, field, raw)


def test_integers_are_accepted_as_coordinates() -> None:
    message = decode(payload_with(pos=[1, 5, 4]))
    assert isinstance(message, StateMessage)
    assert message.state.position == (1.0, 5.0, 4.0)


@pytest.mark.parametrize(
    ("payload", "reason", "names"),
    [
        (b"x" * (MAX_PAYLOAD_BYTES + 1), DropReason.OVERSIZED, "1025 bytes"),
        (b"\xff\xfe{}", DropReason.MALFORMED, "UTF-8"),
        (b"{not json", DropReason.MALFORMED, "not JSON"),
        (b"[" * MAX_PAYLOAD_BYTES, DropReason.MALFORMED, "not JSON"),
        (b"[1, 2, 3]", DropReason.MALFORMED, "JSON object"),
        (b"{}", DropReason.MALFORMED, "version field"),
        (payload_with(v=3), DropReason.VERSION, "version 3 is not one of 1, 2"),
        (payload_with(v=0), DropReason.VERSION, "version 0"),
        (payload_with(sigma=...), DropReason.MALFORMED, "missing ['sigma']"),
        (payload_with(v=1), DropReason.MALFORMED, "unknown ['sigma']"),
        (payload_with(sigma=[1.0]), DropReason.MALFORMED, "sigma must be a list of 2"),
        (payload_with(sigma=[-0.1, 0.5]), DropReason.MALFORMED, "sigma[0] must be from 0"),
        (payload_with(sigma=[0.1, 2e4]), DropReason.MALFORMED, "sigma[1] must be from 0"),
        (payload_with(sigma=[0.1, "a"]), DropReason.MALFORMED, "sigma[1] must be a number"),
        (payload_with(sigma=[float("nan"), 0.5]), DropReason.NON_FINITE, "NaN"),
        (payload_with(v="1"), DropReason.VERSION, "'1'"),
        (payload_with(v=True), DropReason.VERSION, "True"),
        (payload_with(kind="measurement"), DropReason.MALFORMED, "measurement payload: missing"),
        (payload_with(kind="hello"), DropReason.MALFORMED, "'hello'"),
        (payload_with(seq=...), DropReason.MALFORMED, "missing ['seq']"),
        (payload_with(extra=1), DropReason.MALFORMED, "unknown ['extra']"),
        (payload_with(id=0), DropReason.MALFORMED, "got 0"),
        (payload_with(id=256), DropReason.MALFORMED, "got 256"),
        (payload_with(id=True), DropReason.MALFORMED, "got True"),
        (payload_with(seq=-1), DropReason.MALFORMED, "seq"),
        (payload_with(seq=2**53), DropReason.MALFORMED, "seq"),
        (payload_with(stamp=-1.0), DropReason.MALFORMED, "stamp"),
        (payload_with(pos=[1.0, 2.0]), DropReason.MALFORMED, "pos"),
        (payload_with(vel=[1.0, "2", 3.0]), DropReason.MALFORMED, "vel[1]"),
        (payload_with(dest=[True, 0, 0]), DropReason.MALFORMED, "dest[0]"),
        (payload_with(pos=[float("nan"), 0.0, 0.0]), DropReason.NON_FINITE, "NaN"),
        (payload_with(vel=[0.0, float("inf"), 0.0]), DropReason.NON_FINITE, "Infinity"),
        (payload_with(stamp=float("-inf")), DropReason.NON_FINITE, "-Infinity"),
        (payload_with(dest=[10**400, 0, 0]), DropReason.NON_FINITE, "too large"),
        (payload_with(mode="FLYING"), DropReason.MALFORMED, "'FLYING'"),
        (payload_with(online=1), DropReason.MALFORMED, "online"),
        (payload_with(session=""), DropReason.MALFORMED, "session"),
        (payload_with(session="a/b"), DropReason.MALFORMED, "session"),
        (b'{"v":1,"v":1}', DropReason.MALFORMED, "twice"),
    ],
)
def test_refusals_name_their_reason(payload: bytes, reason: DropReason, names: str) -> None:
    exc = refusal(payload)
    assert exc.reason is reason
    assert names in str(exc)


def test_json_number_overflow_is_refused() -> None:
    base = encode_state(a_state(), SESSION)
    huge_stamp = base.replace(b'"stamp":1765432100.125', b'"stamp":1e999')
    assert refusal(huge_stamp).reason is DropReason.NON_FINITE
    # 1e999 reads as a float, and a sequence number must be an integer
    assert refusal(base.replace(b'"seq":7', b'"seq":1e999')).reason is DropReason.MALFORMED


def test_status_payload_with_state_fields_is_refused() -> None:
    obj = json.loads(encode_status(3, SESSION, 1.0, online=False))
    obj["pos"] = [0, 0, 0]
    assert refusal(json.dumps(obj).encode()).reason is DropReason.MALFORMED


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"position": (math.nan, 0.0, 0.0)}, "position[0]"),
        ({"velocity": (0.0, 0.0, math.inf)}, "velocity[2]"),
        ({"stamp": math.nan}, "stamp"),
        ({"drone_id": 0}, "drone id"),
        ({"seq": -3}, "seq"),
        ({"mode": "FLYING"}, "mode"),
    ],
)
def test_encode_refuses_what_decode_would_refuse(changes: dict[str, Any], field: str) -> None:
    with pytest.raises(WireError, match=field.replace("[", r"\[").replace("]", r"\]")):
        encode_state(a_state(**changes), SESSION)


def test_encode_refuses_a_bad_session() -> None:
    with pytest.raises(WireError, match="session"):
        encode_state(a_state(), "not a session!")


def test_version_field_is_the_current_one() -> None:
    assert json.loads(encode_state(a_state(), SESSION))["v"] == WIRE_VERSION


def test_topics() -> None:
    prefix = default_prefix()
    assert prefix == "vlc/default"
    assert topic(prefix, 4, "state") == "vlc/default/drones/4/state"
    assert parse_topic(prefix, "vlc/default/drones/4/state") == (4, "state")
    assert parse_topic(prefix, "vlc/default/drones/255/status") == (255, "status")
    assert default_prefix("field-a") == "vlc/field-a"


@pytest.mark.parametrize(
    "name",
    [
        "vlc/other/drones/4/state",
        "vlc/default/drones/04/state",
        "vlc/default/drones/+4/state",
        "vlc/default/drones/0/state",
        "vlc/default/drones/256/state",
        "vlc/default/drones/x/state",
        "vlc/default/drones/4/pose",
        "vlc/default/drones/4/state/extra",
    ],
)
def test_bad_topics_are_refused(name: str) -> None:
    with pytest.raises(WireError) as info:
        parse_topic("vlc/default", name)
    assert info.value.reason is DropReason.BAD_TOPIC
    assert repr(name) in str(info.value)


@pytest.mark.parametrize("prefix", ["", "/vlc", "vlc/", "vlc//a", "vlc/+", "vlc/#"])
def test_bad_prefixes_are_refused(prefix: str) -> None:
    with pytest.raises(ValueError, match="prefix"):
        check_prefix(prefix)


@pytest.mark.parametrize("swarm", ["", "a/b", "+", "#"])
def test_bad_swarm_names_are_refused(swarm: str) -> None:
    with pytest.raises(ValueError, match="swarm name"):
        default_prefix(swarm)


def test_the_sigma_travels_with_the_state() -> None:
    message = decode(encode_state(a_state(sigma_h_m=1.25, sigma_v_m=0.5), SESSION))
    assert isinstance(message, StateMessage)
    assert (message.state.sigma_h_m, message.state.sigma_v_m) == (1.25, 0.5)


def test_a_version_1_state_still_decodes_with_an_unknown_sigma() -> None:
    obj = json.loads(encode_state(a_state(sigma_h_m=1.0), SESSION))
    del obj["sigma"]
    obj["v"] = 1
    message = decode(json.dumps(obj).encode())
    assert isinstance(message, StateMessage)
    assert message.state == a_state()  # sigma 0: not known
    assert (message.state.sigma_h_m, message.state.sigma_v_m) == (0.0, 0.0)


def test_example_version_2_payload_decodes() -> None:
    payload = (
        b'{"v":2,"kind":"state","id":1,"session":"3f9a0c1d2e4b5a69","seq":42,'
        b'"stamp":1765432100.125,"pos":[1.0,5.0,4.0],"vel":[0.0,0.5,0.0],'
        b'"dest":[3.0,5.0,4.0],"mode":"CRUISE","online":true,"sigma":[1.0,0.5]}'
    )
    message = decode(payload)
    assert isinstance(message, StateMessage)
    assert message.state.sigma_h_m == 1.0 and message.state.sigma_v_m == 0.5


# --- camera measurements ---------------------------------------------------------------------

pixels = st.floats(-1e5, 1e5, allow_nan=False)
measurements = st.builds(
    CameraMeasurement,
    drone_id=st.integers(1, 255),
    camera_id=sessions,
    frame=st.integers(0, 2**53 - 1),
    stamp=st.floats(min_value=0.0, max_value=1e12),
    centre_px=st.tuples(pixels, pixels),
    size_px=st.tuples(st.floats(0.01, 1e4), st.floats(0.01, 1e4)),
    sigma_px=st.floats(0.001, 1e3),
)


def a_measurement(**changes: Any) -> CameraMeasurement:
    fields: dict[str, Any] = {
        "drone_id": 3,
        "camera_id": "cam0",
        "frame": 1234,
        "stamp": 1765432100.1,
        "centre_px": (1012.5, 433.0),
        "size_px": (24.0, 23.5),
        "sigma_px": 1.0,
    }
    fields.update(changes)
    return CameraMeasurement(**fields)


def measurement_with(**changes: Any) -> bytes:
    obj = json.loads(encode_measurement(a_measurement()))
    for key, value in changes.items():
        if value is ...:
            del obj[key]
        else:
            obj[key] = value
    return json.dumps(obj).encode()


@given(measurements)
def test_measurement_round_trip(m: CameraMeasurement) -> None:
    payload = encode_measurement(m)
    assert len(payload) <= MAX_PAYLOAD_BYTES
    assert decode(payload) == MeasurementMessage(m)
    assert decode_measurement(payload) == m


def test_example_measurement_payload_decodes() -> None:
    payload = (
        b'{"v":2,"kind":"measurement","id":1,"camera":"cam0","frame":1234,'
        b'"stamp":1765432100.100,"px":[1012.5,433.0],"size":[24.0,23.5],"sigma_px":1.0}'
    )
    m = decode_measurement(payload)
    assert m == CameraMeasurement(1, "cam0", 1234, 1765432100.1, (1012.5, 433.0), (24.0, 23.5), 1.0)


@pytest.mark.parametrize(
    ("payload", "reason", "names"),
    [
        (measurement_with(v=1), DropReason.MALFORMED, "from version 2"),
        (measurement_with(v=3), DropReason.VERSION, "version 3"),
        (measurement_with(frame=-1), DropReason.MALFORMED, "frame must be an integer"),
        (measurement_with(frame=1.5), DropReason.MALFORMED, "frame must be an integer"),
        (measurement_with(camera="a b"), DropReason.MALFORMED, "camera must be"),
        (measurement_with(px=[1.0]), DropReason.MALFORMED, "px must be a list of 2"),
        (measurement_with(px=[float("inf"), 1.0]), DropReason.NON_FINITE, "Infinity"),
        (measurement_with(px=[10**400, 1.0]), DropReason.NON_FINITE, "px[0] is too large"),
        (measurement_with(size=[0.0, 3.0]), DropReason.MALFORMED, "size must be > 0"),
        (measurement_with(sigma_px=0.0), DropReason.MALFORMED, "sigma_px must be > 0"),
        (measurement_with(sigma_px=True), DropReason.MALFORMED, "sigma_px must be a number"),
        (measurement_with(stamp=-2.0), DropReason.MALFORMED, "stamp"),
        (measurement_with(id=0), DropReason.MALFORMED, "got 0"),
        (measurement_with(extra=1), DropReason.MALFORMED, "unknown ['extra']"),
        (measurement_with(frame=...), DropReason.MALFORMED, "missing ['frame']"),
    ],
)
def test_measurement_refusals_name_their_reason(
    payload: bytes, reason: DropReason, names: str
) -> None:
    exc = refusal(payload)
    assert exc.reason is reason
    assert names in str(exc)


def test_a_state_on_a_measurement_topic_is_refused() -> None:
    with pytest.raises(WireError, match="a state payload on a measurement topic"):
        decode_measurement(encode_state(a_state(), SESSION))


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"sigma_px": -1.0}, "sigma_px"),
        ({"centre_px": (math.nan, 0.0)}, "px"),
        ({"camera_id": ""}, "camera"),
        ({"drone_id": 300}, "drone id"),
    ],
)
def test_encode_measurement_refuses_what_decode_would_refuse(
    changes: dict[str, Any], field: str
) -> None:
    with pytest.raises(WireError, match=field):
        encode_measurement(a_measurement(**changes))


def test_measurement_topics() -> None:
    prefix = default_prefix()
    assert measurement_topic(prefix, 4) == "vlc/default/drones/4/measurement"
    assert measurement_subscription(prefix, 4) == "vlc/default/drones/4/measurement"
    assert measurement_subscription(prefix) == "vlc/default/drones/+/measurement"
    assert parse_measurement_topic(prefix, "vlc/default/drones/4/measurement") == 4
    for bad in (
        "vlc/default/drones/4/state",
        "vlc/default/drones/04/measurement",
        "vlc/other/drones/4/measurement",
    ):
        with pytest.raises(WireError) as info:
            parse_measurement_topic(prefix, bad)
        assert info.value.reason is DropReason.BAD_TOPIC
