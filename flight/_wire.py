"""The MQTT wire format of the swarm's shared state and of the camera's measurements.

This module is the one place that knows how a :class:`flight.DroneState` and a
:class:`flight._state.CameraMeasurement` look on the wire; the sending and the receiving end both
use it. Nothing here touches a socket or a clock.

Topics (``<prefix>`` defaults to ``vlc/<swarm>``, the swarm defaults to ``default``)::

    <prefix>/drones/<id>/state        retained, QoS 0: the drone's latest state
    <prefix>/drones/<id>/status       retained, QoS 1: online/offline marker, also the last will
    <prefix>/drones/<id>/measurement  not retained, QoS 0: the edge server's measurement of the
                                      drone in one camera frame

Payloads are UTF-8 JSON objects of at most :data:`MAX_PAYLOAD_BYTES` bytes. Version 2 (what is
sent; version 1 states, without ``sigma``, are still decoded, with an unknown uncertainty)::

    {"v":2,"kind":"state","id":1,"session":"3f9a0c1d2e4b5a69","seq":42,
     "stamp":1765432100.125,"pos":[1.0,5.0,4.0],"vel":[0.0,0.5,0.0],
     "dest":[3.0,5.0,4.0],"mode":"CRUISE","online":true,"sigma":[1.0,0.5]}
    {"v":2,"kind":"status","id":1,"session":"3f9a0c1d2e4b5a69","stamp":1765432090.0,
     "online":false}
    {"v":2,"kind":"measurement","id":1,"camera":"cam0","frame":1234,
     "stamp":1765432100.100,"px":[1012.5,433.0],"size":[24.0,23.5],"sigma_px":1.0}

``session`` names one run of a sender (chosen at random when its bus is made), so that a peer
that restarts and counts ``seq`` from 0 again is told apart from a replay of old messages.
Decoding is strict: every refusal raises :class:`WireError` with a :class:`DropReason` and a
sentence naming the offending value; no other exception leaves :func:`decode`.
"""

from __future__ import annotations

import enum
import json
import math
import re
import secrets
from dataclasses import dataclass
from typing import Any, Final, Literal

from flight._state import CameraMeasurement, DroneState, Mode, Vec3
from sitl.conventions import MAVLINK_SYSTEM_IDS

WIRE_VERSION: Final = 2
"""Version of the payload format that is sent. Version 2 added the state's ``sigma`` and the
camera's measurements."""

DECODED_VERSIONS: Final = (1, 2)
"""Versions a receiver decodes; every other one is dropped (``DropReason.VERSION``). A version-1
state has no ``sigma``: it decodes with ``sigma_h_m = sigma_v_m = 0`` (not known)."""

MAX_PAYLOAD_BYTES: Final = 1024
"""Largest payload accepted (a version-1 state is about 250 bytes)."""

MIN_DRONE_ID, MAX_DRONE_ID = MAVLINK_SYSTEM_IDS
"""Drone ids are MAVLink system ids, 1 to 255 (``sitl.conventions``)."""

MAX_SEQ: Final = 2**53 - 1
"""Largest sequence number: the largest integer every JSON reader holds exactly."""

DEFAULT_SWARM: Final = "default"

_SESSION_RE: Final = re.compile(r"[0-9A-Za-z_-]{1,32}")
_ID_RE: Final = re.compile(r"[1-9][0-9]{0,2}")
_STATE_KEYS_V1: Final = frozenset(
    {"v", "kind", "id", "session", "seq", "stamp", "pos", "vel", "dest", "mode", "online"}
)
_STATE_KEYS: Final = _STATE_KEYS_V1 | {"sigma"}
_MEASUREMENT_KEYS: Final = frozenset(
    {"v", "kind", "id", "camera", "frame", "stamp", "px", "size", "sigma_px"}
)
_STATUS_KEYS: Final = frozenset({"v", "kind", "id", "session", "stamp", "online"})
_MODES: Final = ", ".join(m.value for m in Mode)

TopicKind = Literal["state", "status"]

MAX_SIGMA_M: Final = 1.0e4
"""Largest position uncertainty on the wire (m): anything larger is no position at all."""


class DropReason(enum.StrEnum):
    """Why a received message was refused (one counter per reason in ``BusStats``)."""

    OVERSIZED = "oversized"  # longer than MAX_PAYLOAD_BYTES
    MALFORMED = "malformed"  # not UTF-8 JSON, not an object, a field missing/extra/mistyped
    NON_FINITE = "non_finite"  # NaN or an infinity in a number
    VERSION = "version"  # a payload version other than WIRE_VERSION
    ID_MISMATCH = "id_mismatch"  # the payload's drone id is not the one in its topic
    BAD_TOPIC = "bad_topic"  # a topic outside the grammar above
    STALE_SEQ = "stale_seq"  # an old or duplicate sequence number of a known session


class WireError(ValueError):
    """A payload, topic or value that the wire format refuses; ``reason`` says which rule."""

    def __init__(self, reason: DropReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True, slots=True)
class StateMessage:
    """A decoded state payload: the drone's state and the run (session) that sent it."""

    state: DroneState
    session: str


@dataclass(frozen=True, slots=True)
class MeasurementMessage:
    """A decoded camera measurement payload."""

    measurement: CameraMeasurement


@dataclass(frozen=True, slots=True)
class StatusMessage:
    """A decoded status payload: a drone's run says it is online, or its will says offline.

    ``stamp`` is the sender's clock when the marker was made; a last will is made at connect
    time, so its stamp is older than every state the same run publishes afterwards.
    """

    drone_id: int
    session: str
    stamp: float
    online: bool


# --- topics --------------------------------------------------------------------------------


def _check_topic_level(name: str, value: str) -> None:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{name} must be a non-empty string, got {value!r}")
    bad = set(value) & {"/", "+", "#", "\x00"}
    if bad:
        raise ValueError(
            f"{name} {value!r} may not contain {''.join(sorted(bad))!r} "
            "(one MQTT topic level, no wildcards)"
        )


def default_prefix(swarm: str = DEFAULT_SWARM) -> str:
    """The topic prefix of a swarm: ``vlc/<swarm>``."""
    _check_topic_level("swarm name", swarm)
    return f"vlc/{swarm}"


def check_prefix(prefix: str) -> str:
    """Return ``prefix`` if it is a valid topic prefix, else raise ValueError saying why."""
    if not isinstance(prefix, str) or not prefix:
        raise ValueError(f"topic prefix must be a non-empty string, got {prefix!r}")
    if prefix.startswith("/") or prefix.endswith("/") or "//" in prefix:
        raise ValueError(
            f"topic prefix {prefix!r} must not start or end with '/' nor hold an empty level"
        )
    bad = set(prefix) & {"+", "#", "\x00"}
    if bad:
        raise ValueError(f"topic prefix {prefix!r} may not contain {''.join(sorted(bad))!r}")
    if len(prefix.encode()) > 200:
        raise ValueError(f"topic prefix {prefix!r} is longer than 200 bytes")
    return prefix


def check_drone_id(drone_id: object) -> int:
    """Return ``drone_id`` if it is an int in 1..255, else raise ValueError naming it."""
    if (
        isinstance(drone_id, bool)
        or not isinstance(drone_id, int)
        or not MIN_DRONE_ID <= drone_id <= MAX_DRONE_ID
    ):
        raise ValueError(
            f"drone id must be an integer from {MIN_DRONE_ID} to {MAX_DRONE_ID} "
            f"(a MAVLink system id), got {drone_id!r}"
        )
    return drone_id


def topic(prefix: str, drone_id: int, kind: TopicKind) -> str:
    """The topic on which drone ``drone_id`` publishes its ``kind`` messages."""
    return f"{prefix}/drones/{check_drone_id(drone_id)}/{kind}"


def measurement_topic(prefix: str, drone_id: int) -> str:
    """The topic on which the edge server publishes its measurements of drone ``drone_id``."""
    return f"{prefix}/drones/{check_drone_id(drone_id)}/measurement"


def measurement_subscription(prefix: str, drone_id: int | None = None) -> str:
    """The topic filter of one drone's measurements (a runner), or of every drone's (None)."""
    if drone_id is None:
        return f"{prefix}/drones/+/measurement"
    return measurement_topic(prefix, drone_id)


def parse_measurement_topic(prefix: str, name: str) -> int:
    """The drone id of a measurement topic; raise WireError(BAD_TOPIC) otherwise."""
    head = f"{prefix}/drones/"
    rest = name[len(head) :].split("/") if name.startswith(head) else []
    if len(rest) != 2 or rest[1] != "measurement":
        raise WireError(
            DropReason.BAD_TOPIC, f"topic {name!r} is not {head}<id>/measurement"
        )
    if not _ID_RE.fullmatch(rest[0]) or not MIN_DRONE_ID <= int(rest[0]) <= MAX_DRONE_ID:
        raise WireError(
            DropReason.BAD_TOPIC,
            f"drone id {rest[0]!r} in topic {name!r} is not a decimal integer from "
            f"{MIN_DRONE_ID} to {MAX_DRONE_ID}",
        )
    return int(rest[0])


def subscriptions(prefix: str) -> tuple[str, str]:
    """The two topic filters a receiver subscribes to (every drone's state and status)."""
    return f"{prefix}/drones/+/state", f"{prefix}/drones/+/status"


def parse_topic(prefix: str, name: str) -> tuple[int, TopicKind]:
    """Split a received topic into (drone id, kind); raise WireError(BAD_TOPIC) otherwise."""
    head = f"{prefix}/drones/"
    if not name.startswith(head):
        raise WireError(DropReason.BAD_TOPIC, f"topic {name!r} is not under {head!r}")
    rest = name[len(head) :].split("/")
    if len(rest) != 2 or rest[1] not in ("state", "status"):
        raise WireError(
            DropReason.BAD_TOPIC, f"topic {name!r} is not {head}<id>/state or {head}<id>/status"
        )
    # Only the canonical spelling: "01" or "+1" would let two topics name one drone.
    if not _ID_RE.fullmatch(rest[0]) or not MIN_DRONE_ID <= int(rest[0]) <= MAX_DRONE_ID:
        raise WireError(
            DropReason.BAD_TOPIC,
            f"drone id {rest[0]!r} in topic {name!r} is not a decimal integer from "
            f"{MIN_DRONE_ID} to {MAX_DRONE_ID}",
        )
    kind: TopicKind = "state" if rest[1] == "state" else "status"
    return int(rest[0]), kind


# --- sessions ------------------------------------------------------------------------------


def new_session_id() -> str:
    """A fresh random name for one run of a sender (64 bits, hex)."""
    return secrets.token_hex(8)


def _check_session(session: object) -> str:
    if not isinstance(session, str) or not _SESSION_RE.fullmatch(session):
        raise WireError(
            DropReason.MALFORMED,
            f"session must be 1 to 32 characters of [0-9A-Za-z_-], got {session!r}",
        )
    return session


# --- encoding ------------------------------------------------------------------------------


_isfinite: Final = math.isfinite
_MODE_BY_VALUE: Final[dict[str, Mode]] = {m.value: m for m in Mode}


def _finite(name: str, value: object) -> float:
    # The common case first: every received state holds ten of these.
    if type(value) is float and math.isfinite(value):
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise WireError(DropReason.MALFORMED, f"{name} must be a number, got {value!r}")
    try:
        as_float = float(value)
    except OverflowError:
        raise WireError(DropReason.NON_FINITE, f"{name} is too large: {value!r}") from None
    if not math.isfinite(as_float):
        raise WireError(DropReason.NON_FINITE, f"{name} must be finite, got {value!r}")
    return as_float


def _vec3(name: str, value: object) -> Vec3:
    # The common case first, three finite floats, without a name built for each component:
    # every received state holds three of these, 160 states a second in an 8-drone swarm.
    if type(value) is list and len(value) == 3:
        a, b, c = value
        if (type(a) is float and type(b) is float and type(c) is float
                and _isfinite(a) and _isfinite(b) and _isfinite(c)):  # fmt: skip
            return (a, b, c)
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise WireError(DropReason.MALFORMED, f"{name} must be a list of 3 numbers, got {value!r}")
    return (
        _finite(f"{name}[0]", value[0]),
        _finite(f"{name}[1]", value[1]),
        _finite(f"{name}[2]", value[2]),
    )


def _sigma(name: str, value: object) -> float:
    sigma = _finite(name, value)
    if not 0.0 <= sigma <= MAX_SIGMA_M:
        raise WireError(
            DropReason.MALFORMED,
            f"{name} must be from 0 to {MAX_SIGMA_M:g} (metres), got {value!r}",
        )
    return sigma


def _sigmas(value: object) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise WireError(
            DropReason.MALFORMED,
            f"sigma must be a list of 2 numbers [horizontal, vertical] in metres, got {value!r}",
        )
    return _sigma("sigma[0]", value[0]), _sigma("sigma[1]", value[1])


def _pair_px(name: str, value: object, *, positive: bool) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise WireError(
            DropReason.MALFORMED, f"{name} must be a list of 2 numbers (pixels), got {value!r}"
        )
    a, b = _finite(f"{name}[0]", value[0]), _finite(f"{name}[1]", value[1])
    if positive and not (a > 0 and b > 0):
        raise WireError(DropReason.MALFORMED, f"{name} must be > 0 pixels, got {value!r}")
    return a, b


def _positive_px(name: str, value: object) -> float:
    v = _finite(name, value)
    if not v > 0:
        raise WireError(DropReason.MALFORMED, f"{name} must be > 0 pixels, got {value!r}")
    return v


def _camera_id(value: object) -> str:
    if not isinstance(value, str) or not _SESSION_RE.fullmatch(value):
        raise WireError(
            DropReason.MALFORMED,
            f"camera must be 1 to 32 characters of [0-9A-Za-z_-], got {value!r}",
        )
    return value


def _frame(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEQ:
        raise WireError(
            DropReason.MALFORMED, f"frame must be an integer from 0 to {MAX_SEQ}, got {value!r}"
        )
    return value


def _seq(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEQ:
        raise WireError(
            DropReason.MALFORMED, f"seq must be an integer from 0 to {MAX_SEQ}, got {value!r}"
        )
    return value


def _stamp(value: object) -> float:
    stamp = _finite("stamp", value)
    if stamp < 0.0:
        raise WireError(DropReason.MALFORMED, f"stamp must be >= 0 (seconds), got {value!r}")
    return stamp


def _mode(value: object) -> Mode:
    if isinstance(value, str):
        mode = _MODE_BY_VALUE.get(value)
        if mode is not None:
            return mode
    raise WireError(DropReason.MALFORMED, f"mode must be one of {_MODES}, got {value!r}")


def _wire_id(value: object) -> int:
    try:
        return check_drone_id(value)
    except ValueError as exc:
        raise WireError(DropReason.MALFORMED, str(exc)) from None


# json.dumps with options builds a new encoder for every call (each published state).
_ENCODE: Final = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode


def _dump(obj: dict[str, Any]) -> bytes:
    payload = _ENCODE(obj).encode()
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise WireError(
            DropReason.OVERSIZED,
            f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES} bytes",
        )
    return payload


def encode_state(state: DroneState, session: str) -> bytes:
    """The payload of ``state`` sent by run ``session``; WireError if a value is invalid."""
    if not isinstance(state.online, bool):
        raise WireError(DropReason.MALFORMED, f"online must be a bool, got {state.online!r}")
    return _dump(
        {
            "v": WIRE_VERSION,
            "kind": "state",
            "id": _wire_id(state.drone_id),
            "session": _check_session(session),
            "seq": _seq(state.seq),
            "stamp": _stamp(state.stamp),
            "pos": list(_vec3("position", state.position)),
            "vel": list(_vec3("velocity", state.velocity)),
            "dest": list(_vec3("destination", state.destination)),
            "mode": _mode(state.mode).value,
            "online": state.online,
            "sigma": list(_sigmas((state.sigma_h_m, state.sigma_v_m))),
        }
    )


def encode_measurement(measurement: CameraMeasurement) -> bytes:
    """The payload of one camera measurement; WireError if a value is invalid."""
    m = measurement
    return _dump(
        {
            "v": WIRE_VERSION,
            "kind": "measurement",
            "id": _wire_id(m.drone_id),
            "camera": _camera_id(m.camera_id),
            "frame": _frame(m.frame),
            "stamp": _stamp(m.stamp),
            "px": list(_pair_px("px", m.centre_px, positive=False)),
            "size": list(_pair_px("size", m.size_px, positive=True)),
            "sigma_px": _positive_px("sigma_px", m.sigma_px),
        }
    )


def encode_status(drone_id: int, session: str, stamp: float, *, online: bool) -> bytes:
    """The payload of a status marker (``online=False`` is the last will)."""
    return _dump(
        {
            "v": WIRE_VERSION,
            "kind": "status",
            "id": _wire_id(drone_id),
            "session": _check_session(session),
            "stamp": _stamp(stamp),
            "online": bool(online),
        }
    )


# --- decoding ------------------------------------------------------------------------------


def _refuse_constant(name: str) -> float:
    raise WireError(DropReason.NON_FINITE, f"JSON constant {name} is not a finite number")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise WireError(DropReason.MALFORMED, f"key {key!r} appears twice")
            seen.add(key)
    return obj


# One decoder for every payload: json.loads with these options would build a new one (and its
# scanner) for each of the 160 messages a second an 8-drone swarm brings.
_DECODER: Final = json.JSONDecoder(parse_constant=_refuse_constant, object_pairs_hook=_unique_keys)


def _check_keys(obj: dict[str, Any], expected: frozenset[str], kind: str) -> None:
    missing = expected - obj.keys()
    extra = obj.keys() - expected
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"missing {sorted(missing)}")
        if extra:
            parts.append(f"unknown {sorted(extra)}")
        raise WireError(DropReason.MALFORMED, f"{kind} payload: {', '.join(parts)}")


# The compact form encode_state writes, as one pattern over the bytes: a float field always
# has a fraction or an exponent there (repr), so the pattern leaves integer literals, which
# JSON reads as ints (and -0 as 0), to the general path.
_FLOAT_RE: Final = rb"(-?(?:0|[1-9][0-9]*)(?:\.[0-9]+(?:[eE][-+]?[0-9]+)?|[eE][-+]?[0-9]+))"
_INT_RE: Final = rb"(0|[1-9][0-9]*)"
_VEC_RE: Final = rb"\[" + _FLOAT_RE + rb"," + _FLOAT_RE + rb"," + _FLOAT_RE + rb"\]"
_COMPACT_STATE: Final = re.compile(
    rb'\{"v":2,"kind":"state","id":' + _INT_RE
    + rb',"session":"([0-9A-Za-z_-]{1,32})","seq":' + _INT_RE
    + rb',"stamp":' + _FLOAT_RE
    + rb',"pos":' + _VEC_RE + rb',"vel":' + _VEC_RE + rb',"dest":' + _VEC_RE
    + rb',"mode":"(' + b"|".join(re.escape(m.value.encode()) for m in Mode) + rb')"'
    + rb',"online":(true|false),"sigma":\[' + _FLOAT_RE + rb"," + _FLOAT_RE + rb"\]\}"
)  # fmt: skip


def _compact_state(payload: bytes | bytearray) -> StateMessage | None:
    """A version-2 state in exactly the form :func:`encode_state` writes it, with every value
    allowed, decoded without building the JSON objects; None for anything else (the general
    path then decides, and names the reason of a refusal). An 8-drone swarm brings 160 states
    a second to every runner: the general path cost about a tenth of a runner's CPU."""
    m = _COMPACT_STATE.fullmatch(payload)
    if m is None:
        return None
    g = m.groups()
    drone_id, seq = int(g[0]), int(g[2])
    f = [float(x) for x in g[3:13]]
    sigma_h, sigma_v = float(g[15]), float(g[16])
    if not (
        MIN_DRONE_ID <= drone_id <= MAX_DRONE_ID
        and seq <= MAX_SEQ
        and all(map(_isfinite, f))
        and f[0] >= 0.0
        and 0.0 <= sigma_h <= MAX_SIGMA_M
        and 0.0 <= sigma_v <= MAX_SIGMA_M
    ):
        return None  # out of range, or a literal too large for a float: refused there
    state = DroneState(
        drone_id=drone_id,
        seq=seq,
        stamp=f[0],
        position=(f[1], f[2], f[3]),
        velocity=(f[4], f[5], f[6]),
        destination=(f[7], f[8], f[9]),
        mode=_MODE_BY_VALUE[g[13].decode()],
        online=g[14] == b"true",
        sigma_h_m=sigma_h,
        sigma_v_m=sigma_v,
    )
    return StateMessage(state=state, session=g[1].decode())


def decode(payload: bytes) -> StateMessage | StatusMessage | MeasurementMessage:
    """Decode one payload; raise WireError (only) with the reason it is refused."""
    if not isinstance(payload, bytes | bytearray):
        raise WireError(
            DropReason.MALFORMED, f"payload must be bytes, got {type(payload).__name__}"
        )
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise WireError(
            DropReason.OVERSIZED,
            f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES} bytes",
        )
    compact = _compact_state(payload)
    if compact is not None:
        return compact
    return _decode_json(payload)


def _decode_json(  # noqa: C901 - one check per refusal reason, in the order the wire spec lists them
    payload: bytes | bytearray,
) -> StateMessage | StatusMessage | MeasurementMessage:
    """Any payload of at most MAX_PAYLOAD_BYTES, through the JSON parser and every check."""
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise WireError(DropReason.MALFORMED, f"payload is not UTF-8: {exc.reason}") from None
    try:
        obj = _DECODER.decode(text)
    except WireError:
        raise
    except (ValueError, RecursionError) as exc:
        # RecursionError: 1 KiB of "[[[[" nests deeper than the parser's recursion limit.
        raise WireError(DropReason.MALFORMED, f"payload is not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise WireError(
            DropReason.MALFORMED, f"payload must be a JSON object, got {type(obj).__name__}"
        )
    # The version is judged first so that a future format is counted as a version mismatch,
    # not as malformed, whatever else it changed.
    if "v" not in obj:
        raise WireError(DropReason.MALFORMED, "payload has no version field 'v'")
    version = obj["v"]
    if (
        isinstance(version, bool)
        or not isinstance(version, int)
        or version not in DECODED_VERSIONS
    ):
        raise WireError(
            DropReason.VERSION,
            f"payload version {version!r} is not one of {', '.join(map(str, DECODED_VERSIONS))}",
        )
    kind = obj.get("kind")
    if kind == "state":
        _check_keys(obj, _STATE_KEYS if version >= 2 else _STATE_KEYS_V1, "state")
        sigma_h, sigma_v = _sigmas(obj["sigma"]) if version >= 2 else (0.0, 0.0)
        session = _check_session(obj["session"])
        online = obj["online"]
        if not isinstance(online, bool):
            raise WireError(DropReason.MALFORMED, f"online must be true or false, got {online!r}")
        state = DroneState(
            drone_id=_wire_id(obj["id"]),
            seq=_seq(obj["seq"]),
            stamp=_stamp(obj["stamp"]),
            position=_vec3("pos", obj["pos"]),
            velocity=_vec3("vel", obj["vel"]),
            destination=_vec3("dest", obj["dest"]),
            mode=_mode(obj["mode"]),
            online=online,
            sigma_h_m=sigma_h,
            sigma_v_m=sigma_v,
        )
        return StateMessage(state=state, session=session)
    if kind == "status":
        _check_keys(obj, _STATUS_KEYS, "status")
        online = obj["online"]
        if not isinstance(online, bool):
            raise WireError(DropReason.MALFORMED, f"online must be true or false, got {online!r}")
        return StatusMessage(
            drone_id=_wire_id(obj["id"]),
            session=_check_session(obj["session"]),
            stamp=_stamp(obj["stamp"]),
            online=online,
        )
    if kind == "measurement" and version >= 2:
        _check_keys(obj, _MEASUREMENT_KEYS, "measurement")
        return MeasurementMessage(
            CameraMeasurement(
                drone_id=_wire_id(obj["id"]),
                camera_id=_camera_id(obj["camera"]),
                frame=_frame(obj["frame"]),
                stamp=_stamp(obj["stamp"]),
                centre_px=_pair_px("px", obj["px"], positive=False),
                size_px=_pair_px("size", obj["size"], positive=True),
                sigma_px=_positive_px("sigma_px", obj["sigma_px"]),
            )
        )
    raise WireError(
        DropReason.MALFORMED,
        f"kind must be 'state', 'status' or (from version 2) 'measurement', got {kind!r}",
    )


def decode_measurement(payload: bytes) -> CameraMeasurement:
    """Decode a payload received on a measurement topic; WireError unless it is a measurement."""
    message = decode(payload)
    if not isinstance(message, MeasurementMessage):
        kind = "state" if isinstance(message, StateMessage) else "status"
        raise WireError(DropReason.MALFORMED, f"a {kind} payload on a measurement topic")
    return message.measurement


# --- the camera's pose (its own payload, its own version) ----------------------------------

CAMERA_POSE_VERSION: Final = 1
"""Version of the camera-pose payload; a receiver ignores every other version."""

_CAMERA_KEYS: Final = frozenset(
    {"v", "kind", "lat_deg", "lon_deg", "alt_amsl_m", "heading_deg", "pitch_deg", "stamp"}
)


def camera_topic(prefix: str) -> str:
    """The retained topic of the camera's geodetic pose: ``<prefix>/camera/pose``."""
    return f"{check_prefix(prefix)}/camera/pose"


@dataclass(frozen=True, slots=True)
class CameraPoseMessage:
    """The camera's geodetic pose as the swarm shares it (``flight camera-pose``, the edge,
    ``flight demo``): optical centre in degrees and metres AMSL, optical-axis heading clockwise
    from north and pitch up, in degrees; ``stamp``: the publisher's wall clock."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    heading_deg: float
    pitch_deg: float
    stamp: float


def encode_camera_pose(pose: CameraPoseMessage) -> bytes:
    if not (-90 <= _finite("lat_deg", pose.lat_deg) <= 90):
        raise WireError(DropReason.MALFORMED, f"lat_deg {pose.lat_deg!r} is not in [-90, 90]")
    if not (-180 <= _finite("lon_deg", pose.lon_deg) <= 180):
        raise WireError(DropReason.MALFORMED, f"lon_deg {pose.lon_deg!r} is not in [-180, 180]")
    return _dump(
        {
            "v": CAMERA_POSE_VERSION,
            "kind": "camera_pose",
            "lat_deg": pose.lat_deg,
            "lon_deg": pose.lon_deg,
            "alt_amsl_m": _finite("alt_amsl_m", pose.alt_amsl_m),
            "heading_deg": _finite("heading_deg", pose.heading_deg),
            "pitch_deg": _finite("pitch_deg", pose.pitch_deg),
            "stamp": _stamp(pose.stamp),
        }
    )


def decode_camera_pose(payload: bytes) -> CameraPoseMessage:
    """Decode a camera-pose payload; WireError (only) with the reason it is refused."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise WireError(DropReason.OVERSIZED, f"payload of {len(payload)} bytes")
    try:
        obj = _DECODER.decode(payload.decode("utf-8"))
    except WireError:
        raise
    except (ValueError, RecursionError) as exc:  # UnicodeDecodeError is a ValueError
        raise WireError(DropReason.MALFORMED, f"camera pose is not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise WireError(DropReason.MALFORMED, "camera pose must be a JSON object")
    version = obj.get("v")
    if version != CAMERA_POSE_VERSION or isinstance(version, bool):
        raise WireError(DropReason.VERSION, f"camera pose version {version!r} is not 1")
    _check_keys(obj, _CAMERA_KEYS, "camera pose")
    if obj["kind"] != "camera_pose":
        raise WireError(DropReason.MALFORMED, f"kind must be 'camera_pose', got {obj['kind']!r}")
    return CameraPoseMessage(
        lat_deg=_finite("lat_deg", obj["lat_deg"]),
        lon_deg=_finite("lon_deg", obj["lon_deg"]),
        alt_amsl_m=_finite("alt_amsl_m", obj["alt_amsl_m"]),
        heading_deg=_finite("heading_deg", obj["heading_deg"]),
        pitch_deg=_finite("pitch_deg", obj["pitch_deg"]),
        stamp=_stamp(obj["stamp"]),
    )
