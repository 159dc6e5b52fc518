"""The stand-in against PX4 SIH's recorded responses (tests/data/px4, made by flight.record_px4).

The stand-in's vehicle model flies the very scripts PX4 flew (sitl.calibration.MANOEUVRES), in
simulated time, and :func:`sitl.calibration.figures` turns both into the same figures. Each
figure the runner relies on must agree within the tolerance named below.
"""

from __future__ import annotations

import json
import math
import statistics

import pytest

from sitl.calibration import DATA_DIR, figures, figures_file, load, simulate

SEEDS = (0, 1, 2, 3)
"""The stand-in's noise is seeded: its figures are the median over these seeds, as one PX4
recording is one draw of PX4's noise too."""

# name: (relative tolerance, absolute tolerance); a figure passes within the larger of the two.
# The relative ones follow from how much PX4 itself varied between two recordings on the same
# build and machine (hover p95 0.43 against 0.52 m, stop overshoot 0.94 against 1.21 m, takeoff
# reach 12.1 against 12.9 s, land detection 4.4 against 5.2 s after touchdown): about 20 %
# between runs, so 30 % leaves room for the stand-in's own seed-to-seed spread; the absolute
# ones are for figures near zero or quantised by the 20 Hz sampling and PX4's 1 Hz heartbeat.
TOLERANCES: dict[str, tuple[float, float]] = {
    # Sway: what every position tolerance of the SITL suite is derived from.
    "hover_sway_median_m": (0.30, 0.0),
    "hover_sway_p95_m": (0.30, 0.0),
    "hover_sway_vertical_p95_m": (0.40, 0.05),  # a few cm: 40 % or 5 cm
    "hover_velocity_p95_mps": (0.30, 0.0),
    "hover_sway_correlation_s": (0.50, 0.0),  # how slow the sway is: within a factor 1.5
    # Velocity steps: the response time the runner's approach must live with.
    "velocity_step_rise_s": (0.30, 0.3),
    "velocity_step_overshoot_frac": (0.0, 0.10),  # PX4: a few %
    "velocity_stop_settle_s": (0.50, 1.0),  # PX4 took 1.0 and 3.4 s in two runs
    "velocity_stop_overshoot_m": (0.35, 0.0),
    "velocity_stop_creep_mps": (0.40, 0.05),
    "direction_change_settle_s": (0.40, 0.5),
    "direction_change_overshoot_m": (0.40, 0.0),
    # A moving point with its velocity as feed-forward: how the runner flies. The hold after
    # the point stopped is one 6 s draw of PX4's slow sway (PX4 0.46 m; the stand-in's seeds
    # 0.16 to 0.39 m): 0.2 m, about the hover sway's median.
    "point_line_follow_median_m": (0.30, 0.05),
    "point_line_follow_p95_m": (0.30, 0.05),
    "point_line_lag_median_m": (0.0, 0.15),
    "point_line_hold_median_m": (0.30, 0.20),
    "point_line_hold_p95_m": (0.30, 0.10),
    # HOLD commanded at speed: where the vehicle comes to rest.
    "hold_at_speed_stop_distance_m": (0.35, 0.2),
    # Takeoff and land: timing the runner waits for.
    "takeoff_start_s": (0.0, 0.6),  # includes arming and MAVSDK's round trips on PX4
    "takeoff_climb_mps": (0.25, 0.0),
    "takeoff_reach_s": (0.25, 0.0),
    "takeoff_final_error_m": (0.0, 0.10),
    "land_descent_mps": (0.20, 0.0),
    "land_detect_after_touchdown_s": (0.0, 1.0),  # PX4: 4.4 and 5.2 s
    "land_to_disarm_s": (0.0, 0.3),  # COM_DISARM_LAND = 2 s, plus the 20 Hz sampling
    # The estimate on the ground, before the first takeoff.
    "ground_before_takeoff_height_m": (0.0, 0.10),
    "ground_estimate_error_horizontal_m": (0.50, 0.05),
}


@pytest.fixture(scope="module")
def recorded() -> dict[str, float]:
    return figures(load())


@pytest.fixture(scope="module")
def stand_in() -> dict[str, float]:
    runs = [figures(simulate(seed=s)) for s in SEEDS]
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


def test_figures_file_is_what_the_recordings_give() -> None:
    stored = json.loads((DATA_DIR / "figures.json").read_text())
    assert stored == json.loads(json.dumps(figures_file(load())))


def test_recordings_are_small_and_say_how_they_were_made() -> None:
    total = sum(p.stat().st_size for p in DATA_DIR.iterdir())
    assert total < 1_000_000
    for name, rec in load().items():
        assert rec.header["manoeuvre"] == name
        assert rec.header["px4"].startswith("v1.16")
        # The recorder was sitl.record_px4 when these were made; flight.record_px4 since.
        assert rec.header["made_by"].split()[2] in {"sitl.record_px4", "flight.record_px4"}
        assert len(rec.records) > 100


@pytest.mark.parametrize("name", list(TOLERANCES))
def test_stand_in_meets_px4(
    name: str, recorded: dict[str, float], stand_in: dict[str, float]
) -> None:
    rel, absolute = TOLERANCES[name]
    px4, mine = recorded[name], stand_in[name]
    assert math.isfinite(px4), f"{name}: PX4's figure is {px4}"
    limit = max(rel * abs(px4), absolute)
    assert abs(mine - px4) <= limit, (
        f"{name}: stand-in {mine:.3f}, PX4 SIH {px4:.3f}: differs by {abs(mine - px4):.3f}"
        f" > {limit:.3f} (tolerance {rel:.0%} or {absolute:g})"
    )


def test_noise_off_stand_in_is_still_exact() -> None:
    from sitl import NoiseSpec

    recs = simulate(noise=NoiseSpec.off())
    for rec in recs.values():
        for r in rec.records:
            assert r.pos == r.truth and r.vel == r.tvel
