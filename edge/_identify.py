"""Which drone a track is (pure: tracks, decoded messages and shared states in, ids out).

A track becomes drone N by the id its own LEDs send: the telemetry payload of
``flight run --led-port P --led-data telemetry`` (:mod:`flight._led`), a JSON object that
begins ``{"id":N,`` (cut at 48 bytes, so only its beginning is read). Only a message whose
CRC-32 was good reaches here, so one such message proves that the panel the track follows
shows N at that moment. The swarm's shared states help: if drone N's shared position,
projected into the image, lies near the track (``assoc_gate_px`` plus the track's radius),
one message confirms it; otherwise ``confirm_messages`` messages naming N are needed.

A shared state alone never identifies a track, so a wrong association (a drone whose GNSS is
off, or two drones near one line of sight) cannot make the edge server publish one drone's
image as another's; and every rule that could attach a drone to the wrong track drops the
identity instead, until the LEDs confirm it again:

* a track whose LEDs name another id loses its identity (counted in ``switches``);
* an id decoded on a second track leaves the first (``conflicts``): two panels cannot both be
  drone N, so neither is trusted until one of them says it again;
* two tracks whose bodies come within ``touch_px`` of touching lose their identities
  (``touches``): the tracker may swap them as they cross;
* a track that ends takes its identity with it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field

_TELEMETRY_ID = re.compile(rb'\A\{"id":([0-9]{1,3})[,}]')


def telemetry_id(payload: bytes) -> int | None:
    """The drone id a ``flight run`` telemetry payload carries (1 to 255), else None."""
    m = _TELEMETRY_ID.match(payload)
    if m is None:
        return None
    value = int(m.group(1))
    return value if 1 <= value <= 255 else None


@dataclass(frozen=True)
class IdentityParams:
    """How much evidence makes a track drone N."""

    confirm_messages: int = 2
    """Telemetry messages naming N that confirm a track with no shared state near it."""
    assoc_gate_px: float = 40.0
    """A shared state projected this close to the track (plus its radius) is associated."""
    touch_px: float = 2.0
    """Bodies closer than this to touching lose their identities."""

    def __post_init__(self) -> None:
        if isinstance(self.confirm_messages, bool) or not (
            isinstance(self.confirm_messages, int) and 1 <= self.confirm_messages <= 100
        ):
            raise ValueError(
                f"confirm_messages must be an integer from 1 to 100, got {self.confirm_messages!r}"
            )
        for name in ("assoc_gate_px", "touch_px"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 <= value < math.inf):
                raise ValueError(f"{name} must be a finite number >= 0 px, got {value!r}")


@dataclass(frozen=True)
class TrackSeen:
    """A live confirmed track in one frame (pixels)."""

    track_id: int
    centre_px: tuple[float, float]
    radius_px: float


@dataclass
class IdentityStats:
    claims: int = 0  # telemetry messages naming an id, on some track
    confirmed: int = 0  # times a track became a drone
    switches: int = 0  # a confirmed or claimed track whose LEDs named another id
    conflicts: int = 0  # an id claimed on a second track
    touches: int = 0  # identities dropped because two bodies touched
    ended: int = 0  # identities that ended with their track


@dataclass
class _Claim:
    drone_id: int
    votes: int = 0
    associated: bool = False
    confirmed: bool = False


@dataclass
class Identifier:
    """Track ids to drone ids; see the module docstring."""

    params: IdentityParams = field(default_factory=IdentityParams)
    stats: IdentityStats = field(default_factory=IdentityStats)
    _claims: dict[int, _Claim] = field(default_factory=dict)

    def drone_of(self, track_id: int) -> int | None:
        """The confirmed drone id of a track, or None."""
        c = self._claims.get(track_id)
        return c.drone_id if c is not None and c.confirmed else None

    def identified(self) -> dict[int, int]:
        """Confirmed track id -> drone id."""
        return {t: c.drone_id for t, c in self._claims.items() if c.confirmed}

    def message(self, track_id: int, payload: bytes) -> int | None:
        """A message a track decoded; returns the id it names (if a telemetry payload)."""
        drone_id = telemetry_id(payload)
        if drone_id is None:
            return None
        self.stats.claims += 1
        held = self._claims.get(track_id)
        if held is not None and held.drone_id != drone_id:
            self.stats.switches += 1
            held = None
        for other, c in list(self._claims.items()):
            if other != track_id and c.drone_id == drone_id:
                self.stats.conflicts += 1
                del self._claims[other]
                held = None  # neither is trusted until it says so again
        if held is None:
            held = _Claim(drone_id)
            self._claims[track_id] = held
        held.votes += 1
        self._settle(held)
        return drone_id

    def update(
        self,
        tracks: list[TrackSeen],
        shared_px: Mapping[int, tuple[float, float]] | None = None,
    ) -> None:
        """One frame's live confirmed tracks and, per drone id, where its shared state
        projects in the image (pixels), if known. Tracks not listed have ended."""
        live = {t.track_id: t for t in tracks}
        for track_id in [t for t in self._claims if t not in live]:
            if self._claims.pop(track_id).confirmed:
                self.stats.ended += 1
        touch = self.params.touch_px
        for i, a in enumerate(tracks):
            for b in tracks[i + 1 :]:
                gap = math.dist(a.centre_px, b.centre_px) - a.radius_px - b.radius_px
                if gap < touch:
                    for t in (a.track_id, b.track_id):
                        if self._claims.pop(t, None) is not None:
                            self.stats.touches += 1
        shared = shared_px or {}
        for track_id, claim in self._claims.items():
            seen = live[track_id]
            at = shared.get(claim.drone_id)
            claim.associated = (
                at is not None
                and self._nearest(at, tracks) == track_id
                and (math.dist(at, seen.centre_px) <= self.params.assoc_gate_px + seen.radius_px)
            )
            self._settle(claim)

    @staticmethod
    def _nearest(at: tuple[float, float], tracks: list[TrackSeen]) -> int:
        return min(tracks, key=lambda t: math.dist(at, t.centre_px)).track_id

    def _settle(self, claim: _Claim) -> None:
        need = 1 if claim.associated else self.params.confirm_messages
        if not claim.confirmed and claim.votes >= need:
            claim.confirmed = True
            self.stats.confirmed += 1
