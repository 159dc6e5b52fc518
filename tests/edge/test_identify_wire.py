"""Who is who, and what goes on the wire: edge serve's pure parts."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from edge import PanelTransmitter, Receiver, Renderer, RenderSettings, camera_at
from edge._identify import Identifier, IdentityParams, TrackSeen, telemetry_id
from edge._live import LiveCore
from edge._wire import (
    DecodedMessage,
    EdgeWireStats,
    LinkReport,
    decode_edge,
    encode_link,
    encode_measurement,
    encode_message,
    link_topic,
    measurement_topic,
    messages_topic,
)
from flight._wire import DropReason, WireError
from flight.camera import Camera
from led_tx import Keying, Modulation, PanelLayout, choose_cell_layout, make_modulator


def telemetry(drone_id: int) -> bytes:
    """What flight run --led-port sends (flight/_led.py): cut at 48 bytes."""
    body = {"id": drone_id, "t": 1765432100.25, "p": [-12.25, 40.5, 6.75], "m": "CR"}
    return json.dumps(body, separators=(",", ":")).encode()[:48]


def test_telemetry_id_reads_the_cut_payload_of_flight_run() -> None:
    assert len(telemetry(7)) == 48  # cut: no longer JSON, the id still reads
    assert telemetry_id(telemetry(7)) == 7
    assert telemetry_id(telemetry(255)) == 255
    assert telemetry_id(b'{"id":null}') is None  # flight run before its first fix
    assert telemetry_id(b'{"id":0,') is None
    assert telemetry_id(b'{"id":300,') is None
    assert telemetry_id(b"\x07random bytes") is None


def test_the_id_alone_that_flight_run_sends_between_telemetry_names_the_drone() -> None:
    # flight run --led-port sends its id alone every other message: the edge server's
    # identification reads it as it reads the telemetry, in a third of the symbols.
    from flight import DroneState
    from flight._led import LedBeacon
    from flight._state import Mode

    state = DroneState(7, 1, 1765432100.25, (-12.25, 40.5, 6.75), (0.0, 0.0, 0.0),
                       (0.0, 40.0, 6.0), Mode.CRUISE)  # fmt: skip
    beacon = LedBeacon("P", "telemetry", Camera.simulation(), lambda: state)
    short, long = beacon._identification(), beacon._telemetry()
    assert telemetry_id(short) == 7 and telemetry_id(long) == 7
    nrz = make_modulator(Modulation.NRZ)
    assert 3 * len(nrz.encode(short)) < 2 * len(nrz.encode(long))
    assert LedBeacon("P", "telemetry", Camera.simulation(), lambda: None)._identification() == (
        b'{"id": null}'
    )


def test_until_the_camera_has_measured_it_a_drone_sends_its_id_alone() -> None:
    from flight import DroneState
    from flight._led import LedBeacon
    from flight._state import Mode

    state = DroneState(7, 1, 1765432100.25, (-12.25, 40.5, 6.75), (0.0, 0.0, 0.0),
                       (0.0, 40.0, 6.0), Mode.CRUISE)  # fmt: skip
    seen = [False]
    beacon = LedBeacon("P", "telemetry", Camera.simulation(), lambda: state,
                       identified=lambda: seen[0])  # fmt: skip
    short, long = beacon._identification(), beacon._telemetry()
    assert [beacon.next_payload(k, []) for k in range(4)] == [short] * 4
    seen[0] = True  # named: telemetry and the id by turns, as without camera feedback
    assert [beacon.next_payload(k, []) for k in range(4)] == [long, short, long, short]
    unknown = LedBeacon("P", "telemetry", Camera.simulation(), lambda: state)
    assert [unknown.next_payload(k, []) for k in range(2)] == [long, short]
    # A file's chunks go out as they are, whatever the camera knows.
    assert [beacon.next_payload(k, [b"a", b"b"]) for k in range(3)] == [b"a", b"b", b"a"]


A = TrackSeen(1, (100.0, 100.0), 5.0)
B = TrackSeen(2, (300.0, 100.0), 5.0)


def test_two_telemetry_messages_identify_a_track_with_no_shared_state() -> None:
    ident = Identifier()
    ident.update([A, B])
    ident.message(1, telemetry(3))
    assert ident.drone_of(1) is None
    ident.update([A, B])
    ident.message(1, telemetry(3))
    assert ident.drone_of(1) == 3 and ident.identified() == {1: 3}


def test_a_shared_state_near_the_track_makes_one_message_enough() -> None:
    ident = Identifier()
    ident.message(1, telemetry(3))
    ident.update([A, B], {3: (110.0, 95.0)})
    assert ident.drone_of(1) == 3


def test_a_shared_state_alone_never_identifies_a_track() -> None:
    ident = Identifier()
    for _ in range(50):
        ident.update([A, B], {3: (100.0, 100.0), 4: (300.0, 100.0)})
    assert ident.identified() == {}


def test_a_wrong_association_cannot_confirm_a_track_as_another_drone() -> None:
    """Drone 4's GNSS puts it on track 1, whose LEDs say 3: track 1 is 3, never 4; and
    drone 4's state near track 1 does not speed up a claim of 3."""
    ident = Identifier()
    ident.message(1, telemetry(3))
    ident.update([A, B], {4: (100.0, 100.0)})
    assert ident.identified() == {}
    ident.message(1, telemetry(3))
    ident.update([A, B], {4: (100.0, 100.0)})
    assert ident.identified() == {1: 3}


def test_a_track_whose_leds_name_another_id_loses_its_identity() -> None:
    ident = Identifier(IdentityParams(confirm_messages=1))
    ident.message(1, telemetry(3))
    assert ident.drone_of(1) == 3
    ident.message(1, telemetry(5))  # the tracker swapped drones: trust the newest, once
    assert ident.drone_of(1) == 5 and ident.stats.switches == 1


def test_an_id_seen_on_two_tracks_is_trusted_on_neither_until_said_again() -> None:
    ident = Identifier()
    for _ in range(2):
        ident.message(1, telemetry(3))
    assert ident.drone_of(1) == 3
    ident.message(2, telemetry(3))
    assert ident.identified() == {} and ident.stats.conflicts == 1
    ident.message(2, telemetry(3))
    assert ident.identified() == {2: 3}


def test_touching_bodies_lose_their_identities() -> None:
    ident = Identifier(IdentityParams(confirm_messages=1))
    ident.message(1, telemetry(3))
    ident.message(2, telemetry(4))
    ident.update([A, B])
    assert ident.identified() == {1: 3, 2: 4}
    ident.update([A, TrackSeen(2, (111.0, 100.0), 5.0)])  # 1 px apart: may swap
    assert ident.identified() == {} and ident.stats.touches == 2


def test_an_ended_track_takes_its_identity_with_it() -> None:
    ident = Identifier(IdentityParams(confirm_messages=1))
    ident.message(1, telemetry(3))
    ident.update([B])
    assert ident.identified() == {} and ident.stats.ended == 1


@pytest.mark.parametrize(
    ("field", "value"), [("confirm_messages", 0), ("confirm_messages", True), ("touch_px", -1.0)]
)
def test_identity_params_refuse_bad_values_by_name(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        IdentityParams(**{field: value})  # type: ignore[arg-type]


def test_the_measurement_payload_is_issue_11s_version_2() -> None:
    """docs/mqtt.md's example (issue 11), byte for byte."""
    payload = encode_measurement(1, "cam0", 1234, 1765432100.1, (1012.5, 433.0), (24.0, 23.5), 1.0)
    assert payload == (
        b'{"v":2,"kind":"measurement","id":1,"camera":"cam0","frame":1234,'
        b'"stamp":1765432100.1,"px":[1012.5,433.0],"size":[24.0,23.5],"sigma_px":1.0}'
    )
    assert measurement_topic("vlc/default", 1) == "vlc/default/drones/1/measurement"
    with pytest.raises(WireError, match="sigma_px"):
        encode_measurement(1, "cam0", 1, 1.0, (1.0, 1.0), (2.0, 2.0), 0.0)
    with pytest.raises(WireError, match="size"):
        encode_measurement(1, "cam0", 1, 1.0, (1.0, 1.0), (0.0, 2.0), 1.0)


def test_link_and_message_payloads_round_trip() -> None:
    link = LinkReport("cam0", 3, 1765432100.5, 7, 81.7, 0.0, 12, 0, 10.0)
    assert decode_edge(encode_link(link)) == link
    msg = DecodedMessage("cam0", None, 7, 99, 1765432100.5, telemetry(3))
    assert decode_edge(encode_message(msg)) == msg
    assert link_topic("vlc/default", "cam0", 3) == "vlc/default/edge/cam0/link/3"
    assert messages_topic("vlc/default", "cam0") == "vlc/default/edge/cam0/messages"


GOOD_LINK = encode_link(LinkReport("cam0", 3, 1.0, 7, 81.7, None, 12, 0, 10.0)).decode()


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xff", DropReason.MALFORMED),
        (b"[1]", DropReason.MALFORMED),
        (GOOD_LINK.replace('"v":1', '"v":2').encode(), DropReason.VERSION),
        (
            GOOD_LINK.replace('"goodput_bps":81.7', '"goodput_bps":NaN').encode(),
            DropReason.NON_FINITE,
        ),
        (
            GOOD_LINK.replace('"goodput_bps":81.7', '"goodput_bps":1e999').encode(),
            DropReason.NON_FINITE,
        ),
        (GOOD_LINK.replace('"messages":12', '"messages":true').encode(), DropReason.MALFORMED),
        (GOOD_LINK.replace('"track":7', '"track":7,"track":8').encode(), DropReason.MALFORMED),
        (GOOD_LINK.replace('"track":7', '"extra":1,"track":7').encode(), DropReason.MALFORMED),
        (b" " * 1025, DropReason.OVERSIZED),
    ],
)
def test_malformed_edge_payloads_are_refused_with_their_reason(
    payload: bytes, reason: DropReason
) -> None:
    with pytest.raises(WireError) as exc:
        decode_edge(payload)
    assert exc.value.reason is reason


def test_a_subscriber_counts_every_refusal_and_never_raises() -> None:
    stats = EdgeWireStats()
    prefix = "vlc/default"
    good = encode_link(LinkReport("cam0", 3, 1.0, 7, 81.7, None, 12, 0, 10.0))
    assert stats.handle(prefix, link_topic(prefix, "cam0", 3), good) is not None
    assert stats.handle(prefix, link_topic(prefix, "cam0", 4), good) is None  # id mismatch
    assert stats.handle(prefix, messages_topic(prefix, "cam0"), good) is None  # kind mismatch
    assert stats.handle(prefix, "vlc/default/edge/cam0/link/03", good) is None  # bad topic
    assert stats.handle(prefix, link_topic(prefix, "cam0", 3), b"{") is None
    assert stats.received == 1
    assert stats.dropped["id_mismatch"] == 1
    assert stats.dropped["bad_topic"] == 1
    assert stats.dropped["malformed"] == 2


@pytest.mark.parametrize("in_wire_camera", [False, True], ids=["frame-pixels", "swarm-camera"])
def test_live_core_publishes_a_drone_only_once_its_leds_named_it(
    poc: Camera, in_wire_camera: bool
) -> None:
    """Frame by frame through the live server's step (no I/O): drone 3 has a true shared
    state, drone 4 none, and drone 5's wrong one lies on top of drone 4. Nothing is measured
    before a track's LEDs named its drone; then every frame, within 3 sigma of the truth;
    drone 5 never. With the swarm's camera model given (its own image size, larger than the
    stream's), the measurements are in its pixels: where that model projects the drone."""
    size = (1280, 720)
    cam = camera_at(poc, *size)
    layout = PanelLayout()
    where = {3: (-0.6, 6.0, 0.9), 4: (0.8, 8.0, 1.2)}
    ids = sorted(where)
    pos = np.array([where[i] for i in ids])
    txs = [
        PanelTransmitter(
            i,
            make_modulator(
                "nrz",
                layout,
                choose_cell_layout(float(np.linalg.norm(p)), cam.intrinsics.fx_px, layout),
                Keying.OOK,
            ),
            payload_for=lambda k, t, i=i: telemetry(i),
        )
        for i, p in zip(ids, pos, strict=True)
    ]
    renderer = Renderer(cam, settings=RenderSettings(seed=2))
    rx = Receiver(frame_size=size, keying=Keying.OOK, modulation=Modulation.NRZ)
    core = LiveCore(rx, cam, wire_camera=poc if in_wire_camera else None)
    shared = {3: where[3], 5: where[4]}
    in_poc = {i: poc.project(np.array(where[i]), 0.12)[0] for i in ids}
    first_named: dict[int, int] = {}
    measured: dict[int, list[int]] = {3: [], 4: []}
    for k in range(420):
        frame = renderer.render(k, pos, txs)
        step = core.step(frame.image, k, 1765432100.0 + k / 60, shared)
        for m in step.messages:
            named = telemetry_id(m.data)
            assert named in (3, 4)
            first_named.setdefault(named, k)
        truth = {i: d.centre_px for i, d in zip(ids, frame.drones, strict=True)}
        if in_wire_camera:
            truth = {i: tuple(map(float, in_poc[i])) for i in ids}
        for o in step.outgoing:
            if not o.topic.endswith("/measurement"):
                continue
            body = json.loads(o.payload)
            drone = body["id"]
            assert o.topic == f"vlc/default/drones/{drone}/measurement"
            assert drone in first_named and k >= first_named[drone]
            assert math.dist(body["px"], truth[drone]) <= 3 * math.sqrt(2) * body["sigma_px"]
            measured[drone].append(k)
    assert measured[3] and measured[4]
    # Drone 3 (its shared state near) with its first message; drone 4 with its second.
    assert measured[3][0] == first_named[3]
    assert measured[4][0] > first_named[4]
    # From then on, every frame.
    assert measured[3] == list(range(measured[3][0], 420))
    assert core.identifier.stats.conflicts == core.identifier.stats.switches == 0
