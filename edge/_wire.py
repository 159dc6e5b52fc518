"""What ``edge serve`` puts on MQTT: topics and payloads (pure: values in, bytes out, and back).

Beside the swarm's topics (``flight._wire``, docs/mqtt.md), under the same ``<prefix>``::

    <prefix>/drones/<id>/measurement   not retained, QoS 0: drone <id>'s image in one frame
    <prefix>/edge/<camera>/link/<id>   retained, QoS 0: the LED link of drone <id>, once a second
    <prefix>/edge/<camera>/messages    not retained, QoS 1: every message decoded, as it arrives

The measurement payload is the swarm's version 2 camera measurement (issue 11), made by
``flight._wire.encode_measurement`` itself::

    {"v":2,"kind":"measurement","id":1,"camera":"cam0","frame":1234,
     "stamp":1765432100.100,"px":[1012.5,433.0],"size":[24.0,23.5],"sigma_px":1.0}

The edge server's own payloads are version 1 of the ``edge`` family::

    {"v":1,"kind":"link","camera":"cam0","id":3,"stamp":1765432100.1,"track":7,
     "goodput_bps":81.7,"ber":0.0,"messages":12,"crc_failures":0,"window_s":10.0}
    {"v":1,"kind":"message","camera":"cam0","id":3,"track":7,"frame":1234,
     "stamp":1765432100.1,"data":"eyJpZCI6Mywi..."}

(``id`` null in a message: a track not identified yet; ``ber`` null: nothing to estimate
from yet; ``data`` the payload in base64). Decoding (:func:`decode_edge`) is as strict as the
swarm's: unknown or missing keys, a key given twice, a wrong type, NaN or infinities, a payload
over 1024 bytes, another version, a topic that does not match its payload: each raises
:class:`flight._wire.WireError` with its :class:`flight._wire.DropReason`, which
:class:`EdgeWireStats` counts.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any, Final, Literal

from flight._state import CameraMeasurement
from flight._wire import MAX_PAYLOAD_BYTES, MAX_SEQ, DropReason, WireError, check_drone_id
from flight._wire import encode_measurement as _encode_measurement
from flight._wire import measurement_topic as _measurement_topic

MEASUREMENT_VERSION: Final = 2
"""The swarm's payload version that carries camera measurements (issue 11)."""
EDGE_VERSION: Final = 1
"""Version of the edge server's own payloads (link, message)."""

_CAMERA_RE: Final = re.compile(r"[0-9A-Za-z_-]{1,32}")
_LINK_KEYS: Final = frozenset(
    {
        "v",
        "kind",
        "camera",
        "id",
        "stamp",
        "track",
        "goodput_bps",
        "ber",
        "messages",
        "crc_failures",
        "window_s",
    }
)
_MESSAGE_KEYS: Final = frozenset({"v", "kind", "camera", "id", "track", "frame", "stamp", "data"})


def check_camera_id(camera: object) -> str:
    """A camera id: 1 to 32 characters of ``[0-9A-Za-z_-]``; ValueError otherwise."""
    if not isinstance(camera, str) or not _CAMERA_RE.fullmatch(camera):
        raise ValueError(f"camera id must be 1 to 32 characters of [0-9A-Za-z_-], got {camera!r}")
    return camera


def measurement_topic(prefix: str, drone_id: int) -> str:
    """The topic of drone ``drone_id``'s camera measurements (``flight._wire``'s)."""
    return _measurement_topic(prefix, drone_id)


def link_topic(prefix: str, camera: str, drone_id: int) -> str:
    return f"{prefix}/edge/{check_camera_id(camera)}/link/{check_drone_id(drone_id)}"


def messages_topic(prefix: str, camera: str) -> str:
    return f"{prefix}/edge/{check_camera_id(camera)}/messages"


def _dump(obj: dict[str, Any]) -> bytes:
    payload = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise WireError(
            DropReason.OVERSIZED, f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}"
        )
    return payload


def _number(name: str, value: object, *, low: float = -math.inf, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise WireError(DropReason.MALFORMED, f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise WireError(DropReason.NON_FINITE, f"{name} is too large: {value!r}") from None
    if not math.isfinite(v):
        raise WireError(DropReason.NON_FINITE, f"{name} must be finite, got {value!r}")
    if v < low or (positive and not v > 0):
        bound = "> 0" if positive else f">= {low:g}"
        raise WireError(DropReason.MALFORMED, f"{name} must be {bound}, got {value!r}")
    return v


def _count(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEQ:
        raise WireError(
            DropReason.MALFORMED, f"{name} must be an integer from 0 to {MAX_SEQ}, got {value!r}"
        )
    return value


def _id(value: object, *, nullable: bool = False) -> int | None:
    if value is None and nullable:
        return None
    try:
        return check_drone_id(value)
    except ValueError as exc:
        raise WireError(DropReason.MALFORMED, str(exc)) from None


def _camera(value: object) -> str:
    try:
        return check_camera_id(value)
    except ValueError as exc:
        raise WireError(DropReason.MALFORMED, str(exc)) from None


def _pair(name: str, value: object, *, positive: bool) -> list[float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise WireError(
            DropReason.MALFORMED, f"{name} must be a list of 2 numbers (pixels), got {value!r}"
        )
    return [_number(f"{name}[{i}]", v, positive=positive) for i, v in enumerate(value)]


def encode_measurement(
    drone_id: int,
    camera: str,
    frame: int,
    stamp: float,
    centre_px: tuple[float, float],
    size_px: tuple[float, float],
    sigma_px: float,
) -> bytes:
    """The swarm's measurement payload: ``flight._wire.encode_measurement`` of a
    :class:`flight._state.CameraMeasurement` with these fields; WireError if a value is
    invalid."""
    return _encode_measurement(
        CameraMeasurement(drone_id, camera, frame, stamp, centre_px, size_px, sigma_px)
    )


@dataclass(frozen=True)
class LinkReport:
    """The LED link of one identified drone, over the last ``window_s`` seconds."""

    camera: str
    drone_id: int
    stamp: float
    track_id: int
    goodput_bps: float
    ber: float | None  # estimated from CRC failures; None before any frame ended
    messages: int  # good messages in the window
    crc_failures: int  # in the window
    window_s: float


@dataclass(frozen=True)
class DecodedMessage:
    """One message a track decoded (``drone_id`` None: not identified yet)."""

    camera: str
    drone_id: int | None
    track_id: int
    frame: int
    stamp: float
    data: bytes


def encode_link(r: LinkReport) -> bytes:
    return _dump(
        {
            "v": EDGE_VERSION,
            "kind": "link",
            "camera": _camera(r.camera),
            "id": _id(r.drone_id),
            "stamp": _number("stamp", r.stamp, low=0.0),
            "track": _count("track", r.track_id),
            "goodput_bps": _number("goodput_bps", r.goodput_bps, low=0.0),
            "ber": None if r.ber is None else _number("ber", r.ber, low=0.0),
            "messages": _count("messages", r.messages),
            "crc_failures": _count("crc_failures", r.crc_failures),
            "window_s": _number("window_s", r.window_s, positive=True),
        }
    )


def encode_message(m: DecodedMessage) -> bytes:
    return _dump(
        {
            "v": EDGE_VERSION,
            "kind": "message",
            "camera": _camera(m.camera),
            "id": _id(m.drone_id, nullable=True),
            "track": _count("track", m.track_id),
            "frame": _count("frame", m.frame),
            "stamp": _number("stamp", m.stamp, low=0.0),
            "data": base64.b64encode(m.data).decode("ascii"),
        }
    )


def _unique(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise WireError(DropReason.MALFORMED, f"key {k!r} given twice")
        out[k] = v
    return out


def _refuse_constant(name: str) -> float:
    raise WireError(DropReason.NON_FINITE, f"{name} is not a number JSON allows")


def _keys(obj: dict[str, Any], expected: frozenset[str], kind: str) -> None:
    missing, extra = expected - obj.keys(), obj.keys() - expected
    if missing or extra:
        raise WireError(
            DropReason.MALFORMED,
            f"a {kind} needs exactly {sorted(expected)}: missing {sorted(missing)}, "
            f"unknown {sorted(extra)}",
        )


EdgeKind = Literal["link", "message"]


def parse_edge_topic(prefix: str, name: str) -> tuple[str, EdgeKind, int | None]:
    """(camera, kind, drone id or None) of an edge topic; WireError(BAD_TOPIC) otherwise."""
    head = f"{prefix}/edge/"
    parts = name[len(head) :].split("/") if name.startswith(head) else []
    try:
        if len(parts) == 2 and parts[1] == "messages":
            return check_camera_id(parts[0]), "message", None
        if len(parts) == 3 and parts[1] == "link" and str(int(parts[2])) == parts[2]:
            return check_camera_id(parts[0]), "link", check_drone_id(int(parts[2]))
    except ValueError:
        pass
    raise WireError(
        DropReason.BAD_TOPIC,
        f"topic {name!r} is not {head}<camera>/messages or {head}<camera>/link/<id>",
    )


def decode_edge(payload: bytes) -> LinkReport | DecodedMessage:
    """Decode a link or message payload; WireError (with its reason) for anything else."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise WireError(
            DropReason.OVERSIZED, f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}"
        )
    try:
        obj = json.loads(
            payload.decode("utf-8"),
            object_pairs_hook=_unique,
            parse_constant=_refuse_constant,
        )
    except UnicodeDecodeError:
        raise WireError(DropReason.MALFORMED, "payload is not UTF-8") from None
    except json.JSONDecodeError as exc:
        raise WireError(DropReason.MALFORMED, f"payload is not JSON: {exc.msg}") from None
    if not isinstance(obj, dict):
        raise WireError(DropReason.MALFORMED, f"payload must be a JSON object, got {obj!r:.40}")
    version = obj.get("v")
    if version != EDGE_VERSION or isinstance(version, bool):
        raise WireError(
            DropReason.VERSION, f"edge payload version {version!r}, this receiver reads 1"
        )
    kind = obj.get("kind")
    if kind == "link":
        _keys(obj, _LINK_KEYS, "link")
        drone_id = _id(obj["id"])
        assert drone_id is not None
        return LinkReport(
            camera=_camera(obj["camera"]),
            drone_id=drone_id,
            stamp=_number("stamp", obj["stamp"], low=0.0),
            track_id=_count("track", obj["track"]),
            goodput_bps=_number("goodput_bps", obj["goodput_bps"], low=0.0),
            ber=None if obj["ber"] is None else _number("ber", obj["ber"], low=0.0),
            messages=_count("messages", obj["messages"]),
            crc_failures=_count("crc_failures", obj["crc_failures"]),
            window_s=_number("window_s", obj["window_s"], positive=True),
        )
    if kind == "message":
        _keys(obj, _MESSAGE_KEYS, "message")
        data = obj["data"]
        if not isinstance(data, str):
            raise WireError(DropReason.MALFORMED, f"data must be base64 text, got {data!r:.40}")
        try:
            raw = base64.b64decode(data.encode("ascii"), validate=True)
        except (binascii.Error, UnicodeEncodeError):
            raise WireError(DropReason.MALFORMED, f"data is not base64: {data!r:.40}") from None
        return DecodedMessage(
            camera=_camera(obj["camera"]),
            drone_id=_id(obj["id"], nullable=True),
            track_id=_count("track", obj["track"]),
            frame=_count("frame", obj["frame"]),
            stamp=_number("stamp", obj["stamp"], low=0.0),
            data=raw,
        )
    raise WireError(DropReason.MALFORMED, f"kind must be 'link' or 'message', got {kind!r}")


@dataclass
class EdgeWireStats:
    """Counters of a subscriber to the edge topics; every message lands in exactly one."""

    received: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: {r.value: 0 for r in DropReason})

    def handle(self, prefix: str, topic: str, payload: bytes) -> LinkReport | DecodedMessage | None:
        """Decode one received message, counting it; never raises."""
        try:
            camera, kind, drone_id = parse_edge_topic(prefix, topic)
            m = decode_edge(bytes(payload))
            expected: EdgeKind = "link" if isinstance(m, LinkReport) else "message"
            if expected != kind or m.camera != camera:
                raise WireError(DropReason.MALFORMED, f"a {expected} payload on {topic!r}")
            if isinstance(m, LinkReport) and m.drone_id != drone_id:
                raise WireError(
                    DropReason.ID_MISMATCH, f"link of drone {m.drone_id} on the topic of {drone_id}"
                )
        except WireError as exc:
            self.dropped[exc.reason.value] += 1
            return None
        self.received += 1
        return m
