"""Drone positioning for visible light communication with drone-mounted LEDs and one camera."""

from flight._state import PLANNER_MODES, DroneState, Mode, Peer, Vec3

__all__ = ["PLANNER_MODES", "DroneState", "Mode", "Peer", "Vec3"]
