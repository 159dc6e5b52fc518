"""Position tolerances of the SITL suite, from what real PX4 SIH was recorded doing.

``tests/data/px4/figures.json`` holds the figures of PX4 v1.16 SIH's own recorded responses
(``python -m flight.record_px4``; docs/sitl.md says how they were made). A position assertion
after a flight allows the runner's arrival tolerance plus what PX4's own position hold does in
that situation, so the same assertion holds on PX4 and on the stand-in (calibrated to the same
recordings), and a stand-in that holds perfectly cannot hide a runner that does not.
"""

from __future__ import annotations

import json
from pathlib import Path

from flight.planner import PlannerParams
from flight.runner import flight_params

FIGURES_PATH = Path(__file__).resolve().parents[1] / "data" / "px4" / "figures.json"
FIGURES: dict[str, float] = {
    k: float(v)
    for k, v in json.loads(FIGURES_PATH.read_text(encoding="utf-8"))["figures"].items()
    if isinstance(v, int | float)
}

ARRIVAL_TOLERANCE_M = flight_params(PlannerParams(), 20.0).arrival_tolerance_m

AT_DESTINATION_M = ARRIVAL_TOLERANCE_M + FIGURES["hover_sway_max_m"]
"""A vehicle holding its destination (or left in HOLD there): within the arrival tolerance
where the hold began, plus PX4's own hover sway at its largest (the distance from its mean;
its p95 moved from 0.44 to 0.52 m between two recordings, the stand-in's is 0.52 m)."""

LANDED_BELOW_M = (
    ARRIVAL_TOLERANCE_M + FIGURES["land_touchdown_drift_m"] + FIGURES["hover_sway_max_m"]
)
"""Horizontal distance of a touchdown from the destination: the arrival tolerance, the sway
while settling, and the drift PX4's own LAND adds on the way down."""

STILL_HOVERING_M = 2.0 * FIGURES["hover_sway_max_m"]
"""Peak-to-peak of a hovering vehicle's position (a vehicle told to hover, not to move)."""

MODE_REPORTED_S = 2.5
"""PX4 reports its mode in a heartbeat once a second: a mode change is seen within this."""
